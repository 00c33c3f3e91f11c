"""Steering's closed loop without the link: robots as the arena drives them (services/arena/motion.py: exact
differential-drive arcs, each motor's gain error, bodies that touch pushed apart and counted, the floor's edges), a
camera that gives their poses late and a little wrong, and the steering core (swarmlight/app/steer.py: controller,
right-hand rule, deadlock resolution, safety filter) deciding each robot's wheel speeds at the setpoint rate, in
effect a link latency later and held until the next. Pure and seeded: the same arguments give the same figures.

`python -m swarmlight.app.steer_sim {grid,swap,goals} ...` prints the figures docs/control.md quotes.

What it leaves out, and the integration has to add: the link's losses (a setpoint whose check fails keeps the last
one until its hold time runs out), the camera losing a robot, detection's real pose errors (here Gaussian)."""
from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field, replace

import numpy as np

from services.arena import motion
from swarmlight import config as configmod
from swarmlight.clearance import SessionClearance
from swarmlight.drive import Drive, arc, nearest_move
from swarmlight.safety import SafetyConfig, SafetyFilter

from . import goals as goalsmod
from .errors import GoalError
from .steer import Steering, SteerConfig


# motion8: a move's heading change weighed as the look-ahead point of 0.1 m (twice the filter's) in the nearest move:
# at 0.05 m a straight move nearly always won over the turn the way needed, and the robot drove on along its old
# heading (one robot 0.78 m on an open floor: 16.2 s, 13.5 s at 0.1 m; bit-planes 6.8 s)
MOTION8_LOOKAHEAD_M = 0.1


@dataclass(frozen=True)
class SimConfig:
    camera_hz: float = 30.0
    camera_latency_s: float = 0.05    # exposure, transfer, detection: a pose reaches the steering this late
    link_latency_s: float = 0.05      # a setpoint decided is in effect this much later (its frame on the projector)
    setpoint_hz: float = 30.0         # how often a robot's wheel speeds can change (<= camera_hz)
    quantise: bool = True             # wheel speeds as the link's integer units (-7..7)
    gain_error: float = 0.03          # each motor's gain error, uniform +- (as [arena] wheel_gain_error)
    pose_noise_m: float = 0.001       # the camera's pose error (Gaussian, per axis)
    heading_noise_rad: float = 0.01
    substeps: int = 4                 # motion steps a camera frame
    safety: bool = True
    # the paper's motion8 (stop-and-wait): each decision the nearest quantised move (drive.nearest_move) of the safe
    # velocity held a setpoint interval, never farther along the heading than it; it runs link_latency_s later (the
    # exchange) for its duration, then the robot stops, unless the next move has replaced it (firmware: a new command
    # replaces the command); with setpoint_hz 1 / 0.3, one move an exchange
    motion8: bool = False


@dataclass
class Result:
    reached: int = 0
    failed: list = field(default_factory=list)       # (robot, error name, reason)
    times_s: list = field(default_factory=list)      # per goal (or per formation): issued to reached
    errors_m: list = field(default_factory=list)     # per goal: true distance to it when reached
    sim_s: float = 0.0
    clearance: dict = field(default_factory=dict)

    def summary(self) -> dict:
        e, t = sorted(self.errors_m), sorted(self.times_s)
        return {"reached": self.reached, "failed": len(self.failed), "failures": self.failed[:10],
                "within_2cm": sum(x <= 0.02 for x in e),
                "error_m": {"median": _q(e, 0.5), "p90": _q(e, 0.9), "max": e[-1] if e else None},
                "time_s": {"median": _q(t, 0.5), "p90": _q(t, 0.9), "max": t[-1] if t else None},
                "sim_s": round(self.sim_s, 2), **{k: self.clearance[k] for k in
                                                  ("collisions", "edge_violations", "least_robot_distance_m",
                                                   "least_edge_distance_m", "diameter_m")}}


def _q(xs, q):
    return None if not xs else round(xs[min(len(xs) - 1, int(q * len(xs)))], 4)


class Sim:
    """N robots on FLOOR (x0, y0, x1, y1) from STARTS ((N, 3)) or placed as the arena places them (seed)."""

    def __init__(self, n: int, floor, sim: SimConfig = SimConfig(), seed: int = 0, starts=None,
                 config: dict | None = None, steer: SteerConfig = SteerConfig()):
        self.config = config or configmod.load()
        self.sim, self.floor = sim, tuple(floor)
        self.rng = np.random.default_rng(seed)
        self.drive = Drive.from_config(self.config)
        latency = sim.camera_latency_s + sim.link_latency_s
        # a velocity held HELD s (a setpoint interval): the barriers' and the controller's gains x HELD at most 0.8,
        # as the system's own (velocity.safety_config, steer_config): at 3 setpoints a second the default gain 3
        # gave gain x held = 1, the certificate void in discrete time (a pair allowed to close at gain x (d - D)
        # reaches D in one held step; 3 contacts in 200 goals at 60 Hz, bodies at exactly their diameter)
        held = max(1 / sim.camera_hz, 1 / sim.setpoint_hz)
        gains = {k: min(float(self.config.get("safety", {}).get(k, 3.0)), 0.8 / held) for k in ("gain", "wall_gain")}
        self.safety_cfg = SafetyConfig.from_config(self.config, self.floor, latency_s=latency, enabled=sim.safety,
                                                   **gains)
        steer = replace(steer, gain=min(steer.gain, 0.8 / held), turn_gain=min(steer.turn_gain, 0.8 / held))
        r = self.safety_cfg.radius_m
        if starts is None:
            x, y, h = motion.place(n, floor[2] - floor[0], floor[3] - floor[1], r, self.rng)
            starts = np.stack([x + floor[0], y + floor[1], h], 1)
        self.pose = np.array(starts, float).reshape(-1, 3)
        self.n = len(self.pose)
        self.gain = 1 + self.rng.uniform(-sim.gain_error, sim.gain_error, (self.n, 2))
        self.steering = Steering(SafetyFilter(self.safety_cfg), steer)
        self.clear = SessionClearance(self.floor, r)
        self.t = 0.0
        self.k = 0
        self.wheels = np.zeros((self.n, 2))                 # in effect now, m/s (each motor's gain in it)
        self.until = np.full(self.n, np.inf)                # motion8: when the move in effect ends
        self.queue: list[tuple[float, dict]] = []           # (time in effect, {robot: (left, right) m/s})
        self.past: list[tuple[float, np.ndarray]] = [(0.0, self.pose.copy())]
        self.period = 1 / sim.camera_hz
        self.every = max(1, round(sim.camera_hz / sim.setpoint_hz))

    def seen(self) -> dict:
        """The poses the camera gives now: the truth camera_latency_s ago, with its noise."""
        when = self.t - self.sim.camera_latency_s
        pose = next((p for t, p in reversed(self.past) if t <= when + 1e-9), self.past[0][1])
        noise = self.rng.normal(0, 1, (self.n, 3)) * [self.sim.pose_noise_m, self.sim.pose_noise_m,
                                                      self.sim.heading_noise_rad]
        return {i: tuple(pose[i] + noise[i]) for i in range(self.n)}

    def frame(self) -> list:
        """One camera frame: the steering's step (on setpoint frames), then the motion to the next frame."""
        ended = []
        if self.k % self.every == 0:
            seen = self.seen()
            steered = set(self.steering.tracks)
            standing = {r: p for r, p in seen.items() if r not in steered}
            out, ended = self.steering.step(self.t - self.sim.camera_latency_s, seen, standing)
            cmd = {}
            if self.sim.motion8:
                cmd = self._moves(out)
            for r, (v, w) in ({} if self.sim.motion8 else out).items():
                if self.sim.quantise:
                    ul, ur = self.drive.units(v, w, r)
                    cmd[r] = (ul * self.drive.wheel_speed_mps, ur * self.drive.wheel_speed_mps)
                else:
                    cmd[r] = self.drive.wheels(v, w)
            self.queue.append((self.t + self.sim.link_latency_s, cmd))
        dt = self.period / self.sim.substeps
        for _ in range(self.sim.substeps):
            while self.queue and self.queue[0][0] <= self.t + 1e-9:
                t_on, lrs = self.queue.pop(0)
                for r, lr in lrs.items():
                    self.wheels[r] = np.array(lr[:2]) * self.gain[r]
                    if len(lr) > 2:
                        self.until[r] = t_on + lr[2] / 1000
            ended_moves = self.until <= self.t + 1e-9
            self.wheels[ended_moves] = 0.0
            self.until[ended_moves] = np.inf
            x, y, h = motion.drive(self.pose[:, 0], self.pose[:, 1], self.pose[:, 2], self.wheels[:, 0],
                                   self.wheels[:, 1], self.drive.wheel_base_m, dt)
            self.clear.add({i: (x[i], y[i]) for i in range(self.n)})
            r = self.safety_cfg.radius_m
            x, y = motion.separate(x - self.floor[0], y - self.floor[1], r)
            x, y = motion.keep_inside(x, y, self.floor[2] - self.floor[0], self.floor[3] - self.floor[1], r)
            self.pose = np.stack([x + self.floor[0], y + self.floor[1], h], 1)
            self.t += dt
            self.past.append((self.t, self.pose.copy()))
        self.past = self.past[-4 * self.sim.substeps * 30:]
        self.k += 1
        return ended

    def _moves(self, out: dict) -> dict:
        """motion8: robot -> (left, right m/s, duration ms), the nearest move to each safe (v, omega) held a setpoint
        interval that goes no farther along the heading than it (a move that ends sooner at a higher speed would
        pass where the filter certified); the filter's history then holds each move's mean over the interval (its
        prediction moves the robots on as they drive)."""
        period, u = self.every / self.sim.camera_hz, self.drive.wheel_speed_mps
        cmd, sent = {}, {}
        # a move longer than the interval (rounded up to the 100 ms a duration code is) is replaced before its end, so
        # none is offered: the nearest move compares whole moves (a slow 700 ms move for a fast 300 ms one: 30.9 s)
        longest = math.ceil(period * 10 - 1e-6) * 100
        for r, (v, w) in out.items():
            reach = v * period

            def allowed(move, reach=reach):
                if move[2] > longest:
                    return False
                ran = min(move[2] / 1000, period)
                x = arc(*self.drive.unicycle(move[0] * u, move[1] * u), ran)[0]
                return (0 <= x <= reach + 1e-9) if reach >= 0 else (reach - 1e-9 <= x <= 0)
            left, right, ms = nearest_move(self.drive, v, w, period, MOTION8_LOOKAHEAD_M, allowed=allowed)
            cmd[r] = (left * u, right * u, ms)
            ran = min(ms / 1000, period)
            vm, wm = self.drive.unicycle(left * u, right * u)
            sent[r] = (vm * ran / period, wm * ran / period)
        self.steering.safety.replace(sent)
        return cmd

    def true_error(self, robot: int, goal) -> float:
        return math.dist(self.pose[robot, :2], goal)

    def formation(self, targets: dict, tol: float = 0.02, timeout_s: float = 60.0, group: str = "form") -> Result:
        """Every robot of TARGETS (robot -> place) to its place; the figures when all are there (or the error)."""
        res, t0 = Result(), self.t
        seen = self.seen()
        try:
            self.steering.add(targets, tol, group, {r: seen[r] for r in targets},
                              {r: p for r, p in seen.items() if r not in targets})
        except GoalError as e:
            res.failed.append((None, type(e).__name__, str(e)))
            return self._done(res)
        while self.t - t0 < timeout_s:
            ended = self.frame()
            mine = [e for e in ended if e.group == group]
            if mine:
                bad = [e for e in mine if e.error is not None]
                if bad:
                    res.failed += [(e.robot, type(e.error).__name__, str(e.error)) for e in bad]
                else:
                    res.reached = len(mine)
                    res.times_s.append(self.t - t0)
                    res.errors_m = [self.true_error(r, targets[r]) for r in targets]
                return self._done(res)
        res.failed.append((None, "timeout", f"not all in place after {timeout_s:.0f} s"))
        return self._done(res)

    def goals(self, total: int, tol: float = 0.02, timeout_s: float = 90.0) -> Result:
        """A stream of goals: each robot, when its goal ended, a new one drawn uniformly from the free floor (the
        floor less a body and the margin, away from every robot and every pending goal), until TOTAL ended."""
        res, issued, pending = Result(), 0, {}          # robot -> (goal, group, issued at)
        while len(res.times_s) + len(res.failed) < total:
            for r in range(self.n):
                if r not in pending and issued < total:
                    goal = self._free_goal(pending)
                    if goal is None:
                        continue
                    group = f"goal-{issued}"
                    seen = self.seen()
                    try:
                        self.steering.add({r: goal}, tol, group, {r: seen[r]},
                                          {s: p for s, p in seen.items() if s != r}, movable=set(range(self.n)))
                    except GoalError as e:
                        res.failed.append((r, type(e).__name__, str(e)))
                        issued += 1
                        continue
                    pending[r] = (goal, group, self.t)
                    issued += 1
            for e in self.frame():
                if e.robot not in pending or pending[e.robot][1] != e.group:
                    continue
                goal, _, since = pending.pop(e.robot)
                if e.error is None:
                    res.reached += 1
                    res.times_s.append(self.t - since)
                    res.errors_m.append(self.true_error(e.robot, goal))
                else:
                    res.failed.append((e.robot, type(e.error).__name__, str(e.error)))
            for r, (goal, group, since) in list(pending.items()):
                if self.t - since > timeout_s:
                    self.steering.cancel(group)
                    pending.pop(r)
                    res.failed.append((r, "timeout", f"goal {goal} not reached in {timeout_s:.0f} s"))
        return self._done(res)

    def _free_goal(self, pending: dict) -> tuple[float, float] | None:
        """A goal a body fits on, away from every robot and pending goal; None when the floor has none now."""
        c = self.safety_cfg
        keep, D = c.keep_m + 0.01, c.min_distance_m + 0.01     # room for the camera's error
        taken = np.array([tuple(p[:2]) for p in self.pose] + [g for g, _, _ in pending.values()], float)
        x0, y0, x1, y1 = self.floor
        # the 2000 draws at once (the run's time went here), the generator then left as one draw at a time would
        # leave it: the first that fits and every draw before it taken, the rest given back (the same goals)
        state = self.rng.bit_generator.state
        g = self.rng.uniform((x0 + keep, y0 + keep), (x1 - keep, y1 - keep), (2000, 2))
        ok = np.flatnonzero(np.all(np.hypot(*(g[:, None, :] - taken[None, :, :]).transpose(2, 0, 1)) >= D, 1))
        if not len(ok):
            return None
        self.rng.bit_generator.state = state
        self.rng.uniform(size=2 * ok[0] + 2)
        return float(g[ok[0], 0]), float(g[ok[0], 1])

    def _done(self, res: Result) -> Result:
        res.sim_s = self.t
        res.clearance = self.clear.summary()
        return res


def grid(cols: int, rows: int, spacing: float, centre) -> list[tuple[float, float]]:
    return [(centre[0] + (i - (cols - 1) / 2) * spacing, centre[1] + (j - (rows - 1) / 2) * spacing)
            for j in range(rows) for i in range(cols)]


def default_floor(n: int, config: dict, fill: float | None = None) -> tuple[float, float, float, float]:
    """The floor the arena sizes for N robots ([arena] floor_fill of it covered by bodies, the camera's aspect)."""
    a, cam = config["arena"], config["camera"]
    rt = config["robot_types"][a["robot_type"]]
    r = float(rt["body_radius"]) * float(rt["tag_size_m"])
    aspect = float(cam["width"]) / float(cam["height"])
    w = max(math.sqrt(n * math.pi * r * r / float(fill or a["floor_fill"]) * aspect), 8 * r)
    return (0.0, 0.0, w, w / aspect)


def swap_starts(n: int, floor, margin: float) -> tuple[np.ndarray, dict]:
    """N robots on the largest circle of the floor, each facing the centre; each one's goal the point opposite."""
    cx, cy = (floor[0] + floor[2]) / 2, (floor[1] + floor[3]) / 2
    R = min(floor[2] - floor[0], floor[3] - floor[1]) / 2 - margin
    a = np.arange(n) * 2 * math.pi / n
    starts = np.stack([cx + R * np.cos(a), cy + R * np.sin(a), a + math.pi], 1)
    return starts, {i: (float(cx - R * math.cos(a[i])), float(cy - R * math.sin(a[i]))) for i in range(n)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="steering's closed loop on the arena's motion model, without the link")
    ap.add_argument("case", choices=["grid", "swap", "goals"])
    ap.add_argument("--robots", type=int, default=16)
    ap.add_argument("--cols", type=int, default=4)
    ap.add_argument("--rows", type=int, default=4)
    ap.add_argument("--spacing", type=float, default=0.24)
    ap.add_argument("--floor", type=float, nargs=2, metavar=("W", "H"), help="default: the arena's for --robots")
    ap.add_argument("--fill", type=float, help="the floor the arena sizes for --robots at this floor_fill")
    ap.add_argument("--goals", type=int, default=200)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--camera-latency", type=float, default=SimConfig.camera_latency_s)
    ap.add_argument("--link-latency", type=float, default=SimConfig.link_latency_s)
    ap.add_argument("--setpoint-hz", type=float, default=SimConfig.setpoint_hz)
    ap.add_argument("--no-safety", action="store_true", help="the safety filter off (to see what it prevents)")
    ap.add_argument("--motion8", action="store_true",
                    help="the paper's stop-and-wait moves: one quantised move an exchange (with --setpoint-hz 3.33 "
                         "--link-latency 0.27: the exchange's median)")
    ap.add_argument("--timeout", type=float, default=90.0)
    args = ap.parse_args(argv)
    config = configmod.load()
    floor = (0.0, 0.0, *args.floor) if args.floor else default_floor(args.robots, config, args.fill)
    sim_cfg = SimConfig(camera_latency_s=args.camera_latency, link_latency_s=args.link_latency,
                        setpoint_hz=args.setpoint_hz, safety=not args.no_safety, motion8=args.motion8)
    if args.case == "swap":
        c = SafetyConfig.from_config(config, floor)
        starts, targets = swap_starts(args.robots, floor, c.keep_m + 0.01)
        sim = Sim(args.robots, floor, sim_cfg, args.seed, starts, config)
        res = sim.formation(targets, timeout_s=args.timeout)
    else:
        sim = Sim(args.robots, floor, sim_cfg, args.seed, None, config)
        if args.case == "grid":
            centre = ((floor[0] + floor[2]) / 2, (floor[1] + floor[3]) / 2)
            seen = sim.seen()
            places = grid(args.cols, args.rows, args.spacing, centre)
            res = sim.formation(goalsmod.assign(sorted(seen)[:len(places)], places, seen), timeout_s=args.timeout)
        else:
            res = sim.goals(args.goals, timeout_s=args.timeout)
    out = {"case": args.case, "robots": args.robots, "floor_m": [round(v, 3) for v in floor], "seed": args.seed,
           "latency_s": sim.safety_cfg.latency_s, "setpoint_hz": args.setpoint_hz, "safety": not args.no_safety,
           "motion8": args.motion8,
           **res.summary()}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
