"""Go-to-pose in a few lines: `python examples/goto.py tcp/127.0.0.1:7447 3 0.5 0.4` (the same as
`swarmlight goto 3 0.5 0.4 --connect tcp/127.0.0.1:7447`)."""
import sys

from swarmlight import Swarm

endpoint, robot, x, y = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
with Swarm(connect=endpoint) as swarm:
    pose = swarm.go_to(robot, x, y, tol=0.02).result()     # raises a SwarmError with the reason, never hangs
    print(f"robot {robot} at ({pose.x_m:.3f}, {pose.y_m:.3f}) m")
