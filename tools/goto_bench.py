"""Go-to-pose and formations on the simulated arena, measured against its ground truth (issue 15's figures).

    .venv/bin/python tools/goto_bench.py --robots 16 --goals 100 --json recordings/goto_bench.json

Starts `swarmlight up --no-mission` (lockstep, real processes over zenoh), then, through swarmlight.Swarm:
1. a formation: every robot from its random start to a grid place chosen here (tol 2 cm), timed in simulated s;
2. go-to-pose: each robot, whenever its last goal ended, gets a new random goal on the floor (kept a body and a
X --goals goals have ended.
Every error is the TRUE distance (swarm/arena/truth at the stamp the goal ended) to the goal; collisions and robots
off the floor are the arena's own counts (truth `collisions`, `off_floor`); every move went through the link
(swarm/app/command -> protocol -> projector -> the robots' receivers), counted from the link's events.
"""
from __future__ import annotations

import argparse
import json
import math
import random
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from swarmlight import Swarm, SwarmError  # noqa: E402
from swarmlight.bus import Bus, BusConfig  # noqa: E402
from swarmlight import procs  # noqa: E402
sys.path.insert(0, str(ROOT / "examples"))
from formation import grid  # noqa: E402


class Truth:
    """The arena's ground truth, by stamp, with its collision and off-floor counts."""

    def __init__(self, bus: Bus):
        self.by_stamp: dict[int, dict] = {}
        self.collisions: set = set()
        self.collision_events = 0
        self.off_floor = 0
        self.executed = 0
        self.lock = threading.Lock()
        self.counting = False
        bus.subscribe("swarm/arena/truth", self.on)
        self.acked = 0
        bus.subscribe("swarm/protocol/link", self.on_link)

    def on(self, _t, m):
        with self.lock:
            self.by_stamp[m["stamp_ns"]] = {r["id"]: (r["x_m"], r["y_m"]) for r in m["robots"]}
            while len(self.by_stamp) > 600:
                self.by_stamp.pop(min(self.by_stamp))
            if self.counting:
                self.collision_events += len(m.get("collisions", []))
                self.collisions |= {(m["stamp_ns"], tuple(p)) for p in m.get("collisions", [])}
                self.off_floor += len(m.get("off_floor", []))
                self.executed += sum(1 for e in m.get("events", []) if e["kind"] == "executed")

    def on_link(self, _t, m):
        if (self.counting and m["event"] == "acked" and not m.get("sync")
                and str(m.get("command_id")).startswith("goto-")):
            with self.lock:
                self.acked += 1

    def at(self, stamp: int, robot: int, wait_s: float = 5.0):
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with self.lock:
                if stamp in self.by_stamp:
                    return self.by_stamp[stamp].get(robot)
            time.sleep(0.02)
        return None


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * (len(xs) - 1) + 0.5))] if xs else None


def summary(xs):
    return {"n": len(xs), "median": pct(xs, 0.5), "p90": pct(xs, 0.9), "max": max(xs) if xs else None,
            "mean": sum(xs) / len(xs) if xs else None}


def hist(xs, step=0.1):
    """Counts of move lengths in bins of `step` m: {"0.0-0.1": n, ...}."""
    out: dict = {}
    for x in xs:
        k = int(x / step)
        out[k] = out.get(k, 0) + 1
    return {f"{k * step:.1f}-{(k + 1) * step:.1f}": out[k] for k in sorted(out)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=16)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--goals", type=int, default=100)
    p.add_argument("--tol", type=float, default=0.02)
    p.add_argument("--timeout", type=float, default=90.0, help="simulated s a goal may take")
    p.add_argument("--no-formation", action="store_true")
    p.add_argument("--wall-limit", type=float, default=0.0, help="wall s after which no new goal starts (0: none)")
    p.add_argument("--json", metavar="PATH")
    p.add_argument("--set", action="append", default=[])
    a = p.parse_args(argv)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))     # stop `up` on the way out (finally)
    logs = Path(tempfile.mkdtemp(prefix="goto-bench-"))
    out: dict = {"robots": a.robots, "seed": a.seed, "tol_m": a.tol, "logs": str(logs)}
    wall0 = time.monotonic()
    try:
        ep, up, _ = procs.start_up(logs, a.robots, a.seed, "--no-mission", "--no-view",
                                   *sum((["--set", s] for s in a.set), []), timeout_s=300)
    except RuntimeError as e:
        print(e, file=sys.stderr)
        return 1
    try:
        with Bus(BusConfig(mode="peer", connect=[ep], multicast=False), "bench") as bus, \
                Swarm(connect=ep, sets=a.set, wait_s=30) as swarm:
            truth = Truth(bus)
            out["arena_frame"] = {"rms_m": swarm.frame.rms_m, "points": swarm.frame.points,
                                  "floor_m": list(swarm.frame.floor)}
            # the arena frame against the truth: every robot's pose now (once the truth is flowing to us too)
            wait = time.monotonic() + 30
            while not truth.by_stamp and time.monotonic() < wait:
                time.sleep(0.05)
            time.sleep(0.5)
            poses = swarm.poses()
            errs = []
            for r, pose in poses.items():
                t = truth.at(pose.stamp_ns, r)
                if t:
                    errs.append(math.hypot(pose.x_m - t[0], pose.y_m - t[1]))
            out["pose_error_m"] = summary(errs)
            rng = random.Random(a.seed)
            x0, y0, x1, y1 = swarm.frame.floor
            r_body = swarm.body_radius_m
            margin = r_body + swarm.plant().wall_margin_m     # where the planner lets a body stand (Planner.inside)
            truth.counting = True
            if not a.no_formation:
                robots = sorted(poses)
                places = grid(swarm.frame.floor, len(robots), r_body * 1.3)
                t0 = max(p.stamp_ns for p in poses.values())
                w0 = time.monotonic()
                try:
                    reached = swarm.formation(places, tol=a.tol, timeout_s=a.timeout, robots=robots).result()
                    assigned = {}
                    for r, pose in reached.items():
                        t = truth.at(pose.stamp_ns, r)
                        assigned[r] = t
                    # the places each robot was given are the ones nearest its final pose
                    ferr = []
                    for r, pose in reached.items():
                        goal = min(places, key=lambda g: math.hypot(g[0] - pose.x_m, g[1] - pose.y_m))
                        t = assigned[r]
                        ferr.append(math.hypot(t[0] - goal[0], t[1] - goal[1]))
                    out["formation"] = {"ok": True, "sim_s": (max(p.stamp_ns for p in reached.values()) - t0) / 1e9,
                                        "wall_s": time.monotonic() - w0, "true_error_m": summary(ferr)}
                except SwarmError as e:
                    out["formation"] = {"ok": False, "error": f"{type(e).__name__}: {e}",
                                        "wall_s": time.monotonic() - w0}
                out["formation"]["collisions"] = truth.collision_events
                out["formation"]["off_floor"] = truth.off_floor
                print("formation:", json.dumps(out["formation"]), flush=True)
            # go-to-pose: random goals, each robot a new one when its last ended
            running: dict[int, tuple] = {}
            results = []
            started = 0

            def pick(robot, now):
                """A goal drawn uniformly from the free floor: the floor less a body's margin, and clear (by two
                bodies, so the bodies do not overlap) of every other robot's current body and pending goal."""
                taken = [(p.x_m, p.y_m) for k, p in now.items() if k != robot]
                taken += [g for k, (_, g, _) in running.items() if k != robot]
                for _ in range(2000):
                    g = (rng.uniform(x0 + margin, x1 - margin), rng.uniform(y0 + margin, y1 - margin))
                    if all(math.hypot(g[0] - o[0], g[1] - o[1]) > 2 * r_body for o in taken):
                        return g
                return None
            robots = sorted(swarm.poses())
            def out_of_time():
                return a.wall_limit and time.monotonic() - wall0 > a.wall_limit
            while len(results) < a.goals and not out_of_time():
                for r in robots:
                    if r in running or started >= a.goals:
                        continue
                    now = swarm.poses()
                    p0 = now.get(r)
                    if p0 is None:
                        continue
                    g = pick(r, now)
                    if g is None:
                        continue
                    running[r] = (swarm.go_to(r, g[0], g[1], tol=a.tol, timeout_s=a.timeout), g, p0)
                    started += 1
                for r, (f, g, p0) in list(running.items()):
                    if not f.done():
                        continue
                    del running[r]
                    try:
                        pose = f.result()
                        t = truth.at(pose.stamp_ns, r)
                        results.append({"robot": r, "ok": True, "true_error_m": math.hypot(t[0] - g[0], t[1] - g[1]),
                                        "sim_s": (pose.stamp_ns - p0.stamp_ns) / 1e9,
                                        "distance_m": math.hypot(g[0] - p0.x_m, g[1] - p0.y_m),
                                        "goal": g, "from": (p0.x_m, p0.y_m, p0.stamp_ns), "to": (pose.x_m, pose.y_m)})
                    except SwarmError as e:
                        results.append({"robot": r, "ok": False, "error": type(e).__name__, "reason": str(e),
                                        "distance_m": math.hypot(g[0] - p0.x_m, g[1] - p0.y_m), "goal": g})
                    print(json.dumps(results[-1]), flush=True)
                    if len(results) % 10 == 0:
                        print(f"{len(results)} goals ended, {sum(x['ok'] for x in results)} reached "
                              f"({time.monotonic() - wall0:.0f} s wall)", flush=True)
                time.sleep(0.05)
            unfinished = len(running) if out_of_time() else 0
            for f, _, _ in running.values():
                if unfinished:
                    f.cancel()
                    continue
                try:
                    f.result()
                except SwarmError:
                    pass
            ok = [x for x in results if x["ok"]]
            out["goto"] = {"goals": len(results), "reached": len(ok), "unfinished_at_wall_limit": unfinished,
                           "failed": {k: sum(1 for x in results if not x["ok"] and x["error"] == k)
                                      for k in sorted({x["error"] for x in results if not x["ok"]})},
                           "true_error_m": summary([x["true_error_m"] for x in ok]),
                           "within_tol": sum(1 for x in ok if x["true_error_m"] <= a.tol),
                           "within_3cm": sum(1 for x in ok if x["true_error_m"] <= 0.03),
                           "sim_s": summary([x["sim_s"] for x in ok]),
                           "distance_m": summary([x["distance_m"] for x in ok]),
                           "distance_all_m": summary([x["distance_m"] for x in results]),
                           "distance_hist_m": hist([x["distance_m"] for x in results]),
                           "failures": [x for x in results if not x["ok"]][:10]}
            # the arena frame again, out of sample: the robots are elsewhere than where it was fitted
            errs = []
            for r, pose in swarm.poses().items():
                t = truth.at(pose.stamp_ns, r)
                if t:
                    errs.append(math.hypot(pose.x_m - t[0], pose.y_m - t[1]))
            out["pose_error_after_m"] = summary(errs)
            out["collisions"] = truth.collision_events
            out["off_floor"] = truth.off_floor
            out["moves_acked_by_the_link"] = truth.acked
            out["moves_executed_by_the_robots"] = truth.executed
            out["wall_s"] = time.monotonic() - wall0
    finally:
        procs.stop(up, 60)
    text = json.dumps(out, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
