"""A formation: the robots seen line up on a grid (or a circle) in the arena frame, without touching.

    swarmlight up --robots 16 --no-mission --listen tcp/127.0.0.1:7447 &
    python examples/formation.py --connect tcp/127.0.0.1:7447 --shape circle

Prints where each robot ended and how far from its place; exit 1 with the reason (the SwarmError's name and
message) if the formation failed or could not start.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

from swarmlight import Swarm, SwarmError
from swarmlight.app.goals import assign
from swarmlight.bus import add_bus_args
from swarmlight.clearance import least_distances
from swarmlight.config import add_config_args


def grid(floor, n: int, margin: float) -> list[tuple[float, float]]:
    """n places on a grid from edge to edge of the floor less margin (m), its columns and rows the ones that
    keep the places farthest apart."""
    x0, y0, x1, y1 = floor
    w, h = x1 - x0 - 2 * margin, y1 - y0 - 2 * margin

    def gap(cols):
        rows = math.ceil(n / cols)
        return min(w / (cols - 1) if cols > 1 else math.inf, h / (rows - 1) if rows > 1 else math.inf)
    cols = max(range(1, n + 1), key=gap)
    rows = math.ceil(n / cols)
    at = lambda i, k, L: L / 2 if k == 1 else L * i / (k - 1)   # noqa: E731
    return [(x0 + margin + at(i % cols, cols, w), y0 + margin + at(i // cols, rows, h)) for i in range(n)]


def circle(floor, n: int, margin: float) -> list[tuple[float, float]]:
    x0, y0, x1, y1 = floor
    cx, cy, r = (x0 + x1) / 2, (y0 + y1) / 2, min(x1 - x0, y1 - y0) / 2 - margin
    return [(cx + r * math.cos(2 * math.pi * k / n), cy + r * math.sin(2 * math.pi * k / n)) for k in range(n)]


def measure_latency(swarm: Swarm, robots, least_s: float = 4.0, most_s: float = 20.0) -> None:
    """Until the Swarm knows the latency the camera shows and the filter's keep has held within 5 mm for 2 s (at
    least LEAST_S, at most MOST_S of wall time): each robot clear of the edges turns on the spot, this way and that
    each second, so that every second brings it a new setpoint (a sample); then it stands. Through a real camera at
    60 Hz the margin grew from 0.118 to 0.150 m once measured, and places chosen before it lay off the floor for a
    body; measured once known, it still grew by 3.7 cm a second later in one run."""
    if swarm.latency_known:
        return
    # not those within a centimetre of touching an edge: a turn on the spot may drift a little (each wheel's gain
    # is its own)
    edge = least_distances({r: (p.x_m, p.y_m) for r, p in swarm.poses().items()}, swarm.frame.floor)
    robots = [r for r in robots if r in edge and edge[r][1] >= swarm.body_radius_m + 0.01]
    t0, keeps = time.monotonic(), []          # (when, the filter's keep): measured until it holds still 2 s
    while time.monotonic() - t0 < most_s:
        now = time.monotonic()
        keeps = [(t, k) for t, k in keeps if t > now - 2.0] + [(now, swarm.safety.keep_m)]
        if swarm.latency_known and now - t0 >= least_s and max(k for _, k in keeps) - min(k for _, k in keeps) < 0.005:
            break
        # each robot's turn changes at its own moment of the second (together, their samples all took the same
        # frames' wait, and one late frame was eight samples)
        swarm.set_velocities({r: (0.0, 0.8 if int(now - t0 + k / len(robots)) % 2 == 0 else -0.8)
                              for k, r in enumerate(robots)}, hold=0.5)
        time.sleep(0.05)
    swarm.set_velocities({r: (0.0, 0.0) for r in robots}, hold=0.5)
    time.sleep(0.5)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--shape", choices=("grid", "circle"), default="grid")
    p.add_argument("--place", type=float, nargs=2, action="append", metavar=("X", "Y"),
                   help="a place (m, arena frame), repeatable: these instead of a shape")
    p.add_argument("--tol", type=float, default=0.02)
    p.add_argument("--timeout", type=float, default=90.0, help="seconds of the system's time")
    add_config_args(p)
    add_bus_args(p)
    a = p.parse_args(argv)
    swarm = None
    try:        # opening too: no system on the endpoint, no arena frame, ... are SwarmErrors with their reason
        with Swarm.from_args(a) as swarm:
            poses = swarm.poses()
            robots = sorted(poses)
            if not robots:
                print("formation: no robot is seen", file=sys.stderr)
                return 1
            measure_latency(swarm, robots)
            # the filter keeps a body this far inside each edge (its margin grows with the latency: 60 Hz's more than
            # bit-planes'), and a little more for the latency's spread to come; else a place is refused at once, or
            # comes to lie off the floor for a body once the latency is measured (GoalUnreachable)
            safe = swarm.safety
            keep = swarm.body_radius_m if safe is None else safe.keep_m
            margin = max(swarm.body_radius_m + 0.02, keep + 0.02)
            places = [tuple(p) for p in a.place] if a.place else \
                (grid if a.shape == "grid" else circle)(swarm.frame.floor, len(robots), margin)
            # each robot's place, assigned as Swarm.formation assigns a list (least total squared distance)
            targets = assign(robots[:len(places)], places, poses)
            reached = swarm.formation(targets, tol=a.tol, timeout_s=a.timeout).result()
    except SwarmError as e:
        print(f"formation: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        if swarm is not None:       # how the Swarm's loop kept up: its step per camera frame, the frames it left
            print(f"swarm: a step {swarm.step_ms()} ms; {swarm.frames_skipped} camera frames left for newer ones",
                  file=sys.stderr)
    for r, pose in sorted(reached.items()):
        gx, gy = targets[r]
        off = math.hypot(pose.x_m - gx, pose.y_m - gy)
        print(f"robot {r}: ({pose.x_m:.3f}, {pose.y_m:.3f}) m at {pose.stamp_ns / 1e9:.1f} s, {off * 1000:.1f} mm "
              f"from its place ({gx:.3f}, {gy:.3f})")
    print(f"formation: {len(reached)} robots in place")
    return 0


if __name__ == "__main__":
    sys.exit(main())
