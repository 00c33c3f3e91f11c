"""Go-to-pose in a few lines: `python examples/goto.py tcp/127.0.0.1:7447 3 0.5 0.4` (the same as
`swarmlight goto 3 0.5 0.4 --connect tcp/127.0.0.1:7447`).

Prints where the robot ended. A request that cannot succeed ends in a SwarmError naming the reason (the robot not
seen, the goal off the floor, no system on that endpoint, ...), never a hang: it is printed, exit 1."""
import sys

from swarmlight import Swarm, SwarmError

try:
    endpoint, robot, x, y = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
except (IndexError, ValueError):
    print("usage: python examples/goto.py ENDPOINT ROBOT X Y   (e.g. tcp/127.0.0.1:7447 3 0.5 0.4: metres)",
          file=sys.stderr)
    sys.exit(2)
try:
    with Swarm(connect=endpoint) as swarm:
        pose = swarm.go_to(robot, x, y, tol=0.02).result()     # raises a SwarmError with the reason, never hangs
except SwarmError as e:
    print(f"goto: {type(e).__name__}: {e}", file=sys.stderr)
    sys.exit(1)
print(f"robot {robot} at ({pose.x_m:.3f}, {pose.y_m:.3f}) m")
