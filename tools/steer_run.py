"""Issue 29's figures through the real system: an application (swarmlight.Swarm) against a running `swarmlight up`
(lockstep, the real services over zenoh, the simulated arena), measured by the arena's ground truth.

    .venv/bin/python tools/steer_run.py --connect tcp/127.0.0.1:7447 grid --cols 3 --rows 2 --spacing 0.2
    .venv/bin/python tools/steer_run.py --connect ... swap
    .venv/bin/python tools/steer_run.py --connect ... goto 3 0.5 0.4

or with --up "ARGS" it starts `swarmlight up --no-mission --no-view ARGS` itself (swarmlight.procs.start_up) and
stops it after. Prints one JSON object: the request's outcome and simulated time, each robot's true distance to
its place when it ended, the truth's clearance over the run (swarmlight/clearance.py: collisions as episodes of
bodies nearer than a diameter, least distances) and the arena's own collision count, and the camera-to-wheels
latency of the setpoints: each change of a robot's setpoint, from the stamp of the camera frame whose detections
the Swarm answered with it, to the truth's event of the robot running it."""
from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from swarmlight import Swarm, SwarmError  # noqa: E402
from swarmlight import procs  # noqa: E402
from swarmlight.bus import Bus, BusConfig  # noqa: E402
from swarmlight.clearance import SessionClearance  # noqa: E402


class Watch:
    """The truth (poses, collisions, the setpoints the robots ran) and the setpoints the Swarm sent."""

    def __init__(self, ep: str):
        self.bus = Bus(BusConfig(mode="peer", connect=[ep], multicast=False), "steer-run")
        self.lock = threading.Lock()
        self.poses: dict = {}
        self.stamp = 0
        self.det_stamp = 0
        self.clear: SessionClearance | None = None
        self.collisions = 0
        self.touches: list = []
        self.frames = self.missed = 0        # camera frames while measuring, robots missing from them (summed)
        self.sent: dict[int, list] = {}      # robot -> [(detections stamp, (left, right))] at each change
        self.ran: dict[int, list] = {}       # robot -> [(t_ns, (left, right))] at each new setpoint run
        self.bus.subscribe("swarm/arena/truth", self.on_truth)
        self.bus.subscribe("swarm/detect/markers", self.on_det)
        self.bus.subscribe("swarm/app/command", self.on_cmd)
        self.streamed: dict[int, list] = {}  # robot -> [(stamp, (left, right))] each time a frame's setpoint changed
        self.bus.subscribe("swarm/protocol/link", self.on_link)
        self.clock = None
        self.predicted: list = []            # (robot, decided at, (left, right), predicted run s) each change sent
        self.goals: dict = {}                # robot -> its place (as Steering was given it), once the request is in
        self.t0 = 0                          # the truth's stamp when the request went in
        self.within: dict = {}               # robot -> the truth's stamp it last came within tol of its place
        self.tol = 0.02

    def on_link(self, _t, m):
        sp = m.get("setpoint")
        if m.get("event") != "streamed" or not sp:
            return
        with self.lock:
            if self.clock is not None and m.get("end_frame") is not None:
                self.clock.streamed(m["robot"], m["end_frame"])
            past = self.streamed.setdefault(m["robot"], [])
            lr = (sp["left"], sp["right"])
            if not past or past[-1][1] != lr:
                past.append((int(m["stamp_ns"]), lr))

    def on_det(self, _t, m):
        with self.lock:
            self.det_stamp = max(self.det_stamp, int(m["stamp_ns"]))
            if self.clear is not None:
                self.frames += 1
                self.missed += max(0, len(self.poses) - len({mk["id"] for mk in m.get("markers", [])
                                                              if mk.get("corners")}))

    def on_cmd(self, _t, m):
        with self.lock:
            for s in m.get("setpoints", []):
                lr = (s["left"], s["right"])
                past = self.sent.setdefault(s["robot"], [])
                if not past or past[-1][1] != lr:
                    past.append((self.det_stamp, lr))
                    if self.clock is not None:
                        p = self.clock.effect_s(s["robot"], self.det_stamp)
                        if p is not None:
                            self.predicted.append((s["robot"], self.det_stamp, lr, p))

    def on_truth(self, _t, m):
        with self.lock:
            self.stamp = int(m["stamp_ns"])
            self.poses = {r["id"]: (r["x_m"], r["y_m"], r["heading_rad"]) for r in m["robots"]}
            for r, g in self.goals.items():
                p = self.poses.get(r)
                if p is None:
                    continue
                if math.dist(p[:2], g) > self.tol:
                    self.within.pop(r, None)
                elif r not in self.within:
                    self.within[r] = self.stamp
            if self.clear is not None:
                before = self.clear.collisions
                self.clear.add(self.poses)
                if self.clear.collisions > before and len(self.touches) < 20:
                    self.touches.append((round(self.stamp / 1e9, 2), sorted(self.clear._touching)))
                self.collisions += len(m.get("collisions", []))
            for e in m.get("events", []):
                if e.get("kind") == "setpoint" and e.get("reason") != "repeat":
                    c = e["command"]
                    self.ran.setdefault(e["robot"], []).append((int(e["t_ns"]), (c["left"], c["right"])))

    def prediction_errors(self) -> list[float]:
        """For each new setpoint a stream carried: the truth's run of it less the run the Swarm predicted when it
        decided it (its latest change at or before the frame's planning), s. Decisions overtaken before a frame
        carried them are not counted."""
        out = []
        with self.lock:
            by_robot: dict[int, list] = {}
            for r, s, lr, p in self.predicted:
                by_robot.setdefault(r, []).append((s, lr, p))
            for r, streamed in self.streamed.items():
                mine, ran = by_robot.get(r, []), self.ran.get(r, [])
                for sigma, lr in streamed:
                    last = max((x for x in mine if x[0] <= sigma), default=None, key=lambda x: x[0])
                    if last is None or last[1] != lr:
                        continue
                    t = next((t for t, x in ran if t >= sigma and x == lr), None)
                    if t is not None:
                        out.append(t / 1e9 - last[2])
        return sorted(out)

    def latencies(self) -> list[float]:
        """Camera stamp to wheels, per setpoint that went out: each time a robot's stream began sending other wheel
        speeds (the protocol's "streamed" event, at the detections it planned the frame on), from the stamp of the
        detections the Swarm decided those speeds on (its latest change to them before) to the truth's first run
        of them after (s). Changes overtaken before a frame carried them are not counted."""
        out = []
        with self.lock:
            for r, streamed in self.streamed.items():
                sent, ran = self.sent.get(r, []), self.ran.get(r, [])
                for sigma, lr in streamed:
                    s = max((s for s, x in sent if s <= sigma and x == lr), default=None)
                    t = next((t for t, x in ran if t >= sigma and x == lr), None)
                    if s is not None and t is not None:
                        out.append((t - s) / 1e9)
        return sorted(out)


def grid_places(cols, rows, spacing, floor):
    x0, y0, x1, y1 = floor
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return [(cx + (i - (cols - 1) / 2) * spacing, cy + (j - (rows - 1) / 2) * spacing)
            for j in range(rows) for i in range(cols)]


def goals_run(a, w: Watch, swarm, floor) -> dict:
    """A stream of random goals: each robot, when its goal ended, a new one drawn uniformly from the free floor (a
    body and the margin in from each edge, two bodies and the margin and a centimetre from every robot and every
    pending goal), until A.goals ended. Per goal: the outcome, the simulated time from its request to its end, the
    truth's distance to it one second after the last."""
    import random
    rng = random.Random(a.seed)
    sc = swarm.safety
    keep, D = sc.radius_m + (sc.min_distance_m - 2 * sc.radius_m) + 0.01, sc.min_distance_m + 0.01
    x0, y0, x1, y1 = floor
    pending, done, issued = {}, [], 0        # robot -> (future, goal, stamp issued)
    t_end = time.monotonic() + a.timeout * a.goals
    while (issued < a.goals or pending) and time.monotonic() < t_end:
        with w.lock:
            now, poses = w.stamp, dict(w.poses)
        for r in sorted(poses):
            if r in pending or issued >= a.goals:
                continue
            taken = [p[:2] for p in poses.values()] + [g for _, g, _ in pending.values()]
            goal = next(((gx, gy) for gx, gy in ((rng.uniform(x0 + keep, x1 - keep), rng.uniform(y0 + keep, y1 - keep))
                                                for _ in range(2000))
                         if all(math.dist((gx, gy), q) >= D for q in taken)), None)
            if goal is None:
                continue
            issued += 1
            try:
                pending[r] = (swarm.go_to(r, goal[0], goal[1], tol=a.tol, timeout_s=a.timeout), goal, now)
            except SwarmError as e:
                done.append({"robot": r, "outcome": type(e).__name__, "why": str(e)[:120]})
        time.sleep(0.05)
        with w.lock:
            now, poses = w.stamp, dict(w.poses)
        for r, (fut, goal, t0) in list(pending.items()):
            if fut.done():
                del pending[r]
                try:
                    fut.result(0)
                    out = "reached"
                except SwarmError as e:
                    out = type(e).__name__
                done.append({"robot": r, "outcome": out, "s": round((now - t0) / 1e9, 2),
                             "error_m": round(math.dist(poses[r][:2], goal), 4) if r in poses else None})
    reached = [g for g in done if g["outcome"] == "reached"]
    times = sorted(g["s"] for g in reached)
    errs = sorted(g["error_m"] for g in reached if g["error_m"] is not None)
    with w.lock:
        clear = {k: w.clear.summary()[k] for k in ("collisions", "edge_violations", "least_robot_distance_m",
                                                   "diameter_m")}
        arena = w.collisions
    return {"case": "goals", "goals": len(done), "reached": len(reached),
            "within_tol": sum(e <= a.tol for e in errs),
            "failed": {k: sum(g["outcome"] == k for g in done)
                       for k in sorted({g["outcome"] for g in done}) if k != "reached"},
            "failures": [g for g in done if g["outcome"] != "reached"][:5],
            "time_s": {"median": times[len(times) // 2] if times else None,
                       "p90": times[int(0.9 * len(times))] if times else None},
            "error_m": {"median": errs[len(errs) // 2] if errs else None, "max": errs[-1] if errs else None},
            "clearance": clear, "arena_collisions": arena,
            "filter": {"enabled": sc.enabled, "latency_s": round(sc.latency_s, 4),
                       "min_distance_m": round(sc.min_distance_m, 4)}}


def run(a, ep: str) -> dict:
    w = Watch(ep)
    try:
        with Swarm(connect=ep, multicast=False, safety=False if a.no_safety else None, wait_s=30,
                   sets=a.set) as swarm:
            t_end = time.monotonic() + 60
            while (not swarm.frame or len(swarm.poses()) < a.robots) and time.monotonic() < t_end:
                time.sleep(0.2)
            floor = swarm.frame.floor
            if swarm.core.clock is not None:
                from swarmlight.velocity import StreamClock
                with w.lock:
                    w.clock = StreamClock(swarm.core.clock.t)
                    w.clock.lags = swarm.core.clock.lags        # as the Swarm observes them
            with w.lock:
                w.clear = SessionClearance(tuple(floor), swarm.body_radius_m)
            if a.case == "goals":
                return goals_run(a, w, swarm, floor)
            if a.case == "grid":
                places = grid_places(a.cols, a.rows, a.spacing, floor)
                targets = None
            elif a.case == "swap":
                # each robot to the place opposite it on a ring round the centre: all through the centre
                x0, y0, x1, y1 = floor
                cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
                rad = min(x1 - x0, y1 - y0) / 2 - 0.14
                ring = [(cx + rad * math.cos(2 * math.pi * k / a.robots),
                         cy + rad * math.sin(2 * math.pi * k / a.robots)) for k in range(a.robots)]
                fut = swarm.formation(ring, tol=a.tol, timeout_s=a.timeout)
                first = fut.result(a.timeout * 4 + 60)
                targets = {r: ring[(min(range(a.robots), key=lambda k: math.dist(ring[k], (first[r].x_m,
                                                                                           first[r].y_m)))
                                    + a.robots // 2) % a.robots] for r in first}
                with w.lock:
                    w.clear = SessionClearance(tuple(floor), swarm.body_radius_m)
                    w.collisions = 0
                places = None
            else:
                targets = {a.robot: (a.x, a.y)}
                places = None
            with w.lock:
                s0, starts = w.stamp, {r: [round(v, 4) for v in p] for r, p in w.poses.items()}
            t0 = time.monotonic()
            try:
                if a.case == "goto":
                    fut = swarm.go_to(a.robot, a.x, a.y, tol=a.tol, timeout_s=a.timeout)
                else:
                    fut = swarm.formation(targets if targets is not None else places, tol=a.tol,
                                          timeout_s=a.timeout)
                with w.lock, swarm._lock:
                    st = swarm.core.steering
                    w.goals = {r: tr.goal for r, tr in st.tracks.items()} if st is not None else {}
                    w.t0, w.tol = s0, a.tol
                got = fut.result(a.timeout * 4 + 60)
                outcome = "reached"
            except SwarmError as e:
                got, outcome = None, f"{type(e).__name__}: {e}"
            wall = time.monotonic() - t0
            time.sleep(1.0)
            with w.lock:
                s1, truth = w.stamp, dict(w.poses)
            if got is not None and not isinstance(got, dict):
                got = {a.robot: got}
            goals = targets if targets is not None else (
                {r: min(places, key=lambda p: math.dist(p, (got[r].x_m, got[r].y_m))) for r in got} if got else {})
            errs = {r: round(math.dist(truth[r][:2], goals[r]), 4) for r in goals if r in truth} if got else {}
            sc = swarm.safety
            res = {"case": a.case, "outcome": outcome, "sim_s": round((s1 - s0) / 1e9 - 1.0, 2),
                   "wall_s": round(wall, 1), "true_error_m": errs,
                   "max_error_m": max(errs.values()) if errs else None,
                   "within_tol": sum(e <= a.tol for e in errs.values()),
                   "filter": {"enabled": sc.enabled, "latency_s": round(sc.latency_s, 4),
                              "min_distance_m": round(sc.min_distance_m, 4)}}
        with w.lock:
            res["clearance"] = {k: w.clear.summary()[k] for k in ("collisions", "edge_violations",
                                                                  "least_robot_distance_m", "diameter_m")}
            res["arena_collisions"] = w.collisions
            res["touches"] = w.touches
            res["robots_missed_in_frames"] = {"frames": w.frames, "missed": w.missed}
            res["floor"] = list(floor)
            # when each robot came within tol of its place for good (by the truth), s from the request
            res["arrived_s"] = {r: round((w.within[r] - w.t0) / 1e9, 2) if r in w.within else None
                                for r in sorted(w.goals)}
            res["starts"] = starts
        with w.lock, swarm._lock:
            w.predicted = [x for x in swarm.core.predicted if x[3] is not None]
        pe = w.prediction_errors()
        if pe:
            res["run_minus_predicted_s"] = {"n": len(pe), "p10": round(pe[int(0.1 * len(pe))], 4),
                                            "median": round(pe[len(pe) // 2], 4),
                                            "p90": round(pe[int(0.9 * len(pe))], 4),
                                            "late_by_a_frame": sum(x > 0.2 for x in pe)}
        with w.lock:
            res["setpoint_changes"] = {"asked": sum(len(v) for v in w.sent.values()),
                                       "carried_by_a_frame": sum(len(v) for v in w.streamed.values())}
        ge = getattr(swarm.core, "gain_est", None)
        if ge is not None:          # each robot's wheel gains as the Swarm estimated them from its motion
            res["gains_estimated"] = {r: [round(g, 4) for g in ge.gains(r)] for r in sorted(ge.sums)}
        res["swarm_step_ms"] = swarm.step_ms()
        res["stream_lag_frames"] = dict(swarm.core.clock.lags) if swarm.core.clock is not None else None
        lat = w.latencies()
        if lat:
            res["latency_s"] = {"n": len(lat), "min": round(lat[0], 4), "median": round(lat[len(lat) // 2], 4),
                                "p90": round(lat[int(0.9 * len(lat))], 4), "max": round(lat[-1], 4)}
        return res
    finally:
        w.bus.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", help="a running system's endpoint")
    ap.add_argument("--up", help="start `swarmlight up --no-mission --no-view` with these arguments instead")
    ap.add_argument("--robots", type=int, default=6)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--tol", type=float, default=0.02)
    ap.add_argument("--timeout", type=float, default=90.0)
    ap.add_argument("--no-safety", action="store_true")
    ap.add_argument("--set", action="append", default=[], help="the Swarm's config (as up's --set)")
    sub = ap.add_subparsers(dest="case", required=True)
    g = sub.add_parser("grid")
    g.add_argument("--cols", type=int, default=3)
    g.add_argument("--rows", type=int, default=2)
    g.add_argument("--spacing", type=float, default=0.2)
    sub.add_parser("swap")
    gl = sub.add_parser("goals")
    gl.add_argument("--goals", type=int, default=200)
    t = sub.add_parser("goto")
    t.add_argument("robot", type=int)
    t.add_argument("x", type=float)
    t.add_argument("y", type=float)
    a = ap.parse_args(argv)
    if a.up:
        up = shlex.split(a.up)
        a.set = a.set + [up[k + 1] for k, x in enumerate(up[:-1]) if x == "--set"]
        tmp = Path(tempfile.mkdtemp(prefix="steer-run-"))
        ep, p, _ = procs.start_up(tmp, a.robots, a.seed, "--no-mission", "--no-view", *shlex.split(a.up))
        try:
            res = run(a, ep)
        finally:
            procs.stop(p, 60)
    else:
        res = run(a, a.connect)
    print(json.dumps(res))
    return 0 if res.get("outcome", "reached") == "reached" else 1


if __name__ == "__main__":
    sys.exit(main())
