"""`swarmlight goto ROBOT X Y`: drive one robot of a running system to (X, Y) m in the arena frame, closed loop
over the link (swarmlight.Swarm.go_to), and say where it ended or why it could not."""
from __future__ import annotations

import math
import sys

from .. import config as configmod
from ..bus import add_bus_args


def cmd_goto(a) -> int:
    from ..app import BusGone, GoalError, NoArenaFrame, RobotNotSeen, Swarm, SwarmError
    try:
        with Swarm.from_args(a, wait_s=a.wait, safety=False if a.no_safety else None) as swarm:
            pose = swarm.go_to(a.robot, a.x, a.y, tol=a.tol, timeout_s=a.timeout).result()
    except (BusGone, RobotNotSeen, NoArenaFrame) as e:
        print(f"goto: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    except (GoalError, SwarmError) as e:
        print(f"goto: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    err = math.hypot(pose.x_m - a.x, pose.y_m - a.y)
    print(f"robot {a.robot}: reached ({pose.x_m:.3f}, {pose.y_m:.3f}) m, {err * 1000:.1f} mm from the goal, "
          f"heading {math.degrees(pose.heading_rad):.0f} deg, at {pose.stamp_ns / 1e9:.2f} s")
    return 0


def register(sub) -> None:
    p = sub.add_parser("goto", help="drive a robot of a running system to a place on the floor (arena frame, m)")
    p.add_argument("robot", type=int, help="the robot's id (its tag id)")
    p.add_argument("x", type=float, help="metres, arena frame")
    p.add_argument("y", type=float, help="metres, arena frame")
    p.add_argument("--tol", type=float, default=0.02, help="metres (default 0.02)")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds of the system's time (simulated seconds "
                   "on the simulated arena)")
    p.add_argument("--wait", type=float, default=5.0, help="seconds to wait for the protocol service")
    p.add_argument("--no-safety", action="store_true", help="the safety filter off (on by default: no pair of "
                   "robots nearer than two bodies and a margin, every body on the floor; docs/control.md)")
    configmod.add_config_args(p)
    add_bus_args(p)
    p.set_defaults(func=cmd_goto)
