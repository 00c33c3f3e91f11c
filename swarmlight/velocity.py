"""Velocity control through the link, pure: unicycle (v m/s, omega rad/s) a robot, through the safety filter, to what
the link carries. Used by SwarmCore (swarmlight/app/swarm_core.py) each detections message, for
`Swarm.set_velocities` and for go_to/formation on Steering, and by the mission's setpoint mode (services/mission);
deterministic over its inputs (the poses, the stamps), so it runs as it ran in a replay.

- Link 2 (a layout whose mapping is "setpoint"): each robot's (v, omega) to its two wheel speeds (drive.py), scaled
  down whole past the top speed (the curvature kept), rounded to whole setpoint levels (`[arena] wheel_speed_mps`
  x 7 / SETPOINT_MAX: 0.01 m/s) up to SETPOINT_MAX levels either way; streamed by the protocol (the same values
  again renew the hold: no new counter).
- The paper's layouts (motion8, wheels11: no streamed speeds): the nearest quantised move (drive.nearest_move) held
  for a command's period, sent through today's stop-and-wait path, one command at a time a robot.

The camera-to-wheels latency, per mode (`link_latency_s`): the detections of a camera frame stamped S reach the
application, whose setpoint reaches the protocol before the next frame's detections; the protocol plans new frames
from the camera frame after that one's stamp (its horizon, S + 2 camera periods), a robot's stream sends the
setpoint in the first frame that starts then (half a frame's wait, on average, behind the one in flight) and the
robot runs it at that frame's end: 2 camera periods + 1.5 setpoint frames. 0.72 s at 60 slots a second (a 26-slot
frame is 0.433 s of light), 0.094 s in bit-plane mode (1,440 slots a second); measured by the truth in
docs/control.md."""
from __future__ import annotations

import math

import numpy as np

from swarmlight import link as linkmod
from swarmlight.drive import Drive, nearest_move
from swarmlight.safety import SafetyConfig, SafetyFilter

MOTION8_PERIOD_S = 0.4       # a quantised move stands for (v, omega) held this long


def streams(layout: str) -> bool:
    """Whether LAYOUT carries streamed setpoints (Link 2), or only the paper's commands."""
    return linkmod.get_layout(layout).mapping == "setpoint"


def link_timing(config: dict) -> linkmod.LinkTiming:
    proj, cam, link = config.get("projector", {}), config.get("camera", {}), config.get("link", {})
    return linkmod.LinkTiming.from_config(link, proj.get("refresh_hz", 60.0), cam.get("fps", 30.0),
                                          linkmod.slots_per_refresh(proj))


def frame_slots(t: linkmod.LinkTiming) -> int:
    """A setpoint frame's length in slots."""
    return len(linkmod.encode_setpoint(linkmod.Setpoint(0, 0), linkmod.get_layout(linkmod.SETPOINT_LAYOUT))) \
        * t.frames_per_bit


def link_latency_s(config: dict) -> float:
    """The expected camera-stamp-to-wheels latency of a setpoint in this configuration (see the module's doc)."""
    t = link_timing(config)
    return 2 / t.camera_fps + 1.5 * frame_slots(t) / t.slot_hz


class StreamClock:
    """When a setpoint decided on the camera frame stamped S runs on a robot whose stream is going: the protocol plans
    a robot's frames back to back (services/protocol/stream.py), each as its start comes within the next camera
    frame's horizon and a camera period; the Swarm's answer to S reaches it before the next camera frame's
    detections (or with S's own, when the application joins the lockstep: `lag`, as observed), so it goes in the
    first frame of the robot's grid (its frames' starts, from the last one planned: the protocol's "streamed"
    events) not planned before, and the robot runs it at that frame's end (the trailer's sample). Pure; camera
    stamps in frame time (the simulated arena: [safety] stream_timing)."""

    def __init__(self, timing: linkmod.LinkTiming):
        self.t, self.n = timing, frame_slots(timing)
        self.end: dict[int, int] = {}          # robot -> the slot after its last frame planned
        # camera periods from a decision to the protocol's planning that takes it, as seen (`observe`): 1 when the
        # answer reaches the protocol before the next frame's detections; 0 when the application joins the lockstep
        # (its answer to S is taken with S's detections)
        self.lags: dict[int, int] = {}

    @property
    def lag(self) -> int:
        return max(self.lags, key=lambda k: (self.lags[k], -k)) if self.lags else 1

    def observe(self, decided_ns: int, planned_ns: int) -> None:
        """A new setpoint decided on the frame stamped decided_ns went out first in frames planned at planned_ns."""
        k = round((planned_ns - decided_ns) / self.t.camera_period_ns)
        if 0 <= k <= 3:
            self.lags[k] = self.lags.get(k, 0) + 1

    def streamed(self, robot: int, end_frame: int) -> None:
        self.end[robot] = max(int(end_frame), self.end.get(robot, 0))

    def planned_until(self, stamp_ns: int) -> int:
        """The slot up to which the protocol has planned frames at the camera frame stamped stamp_ns."""
        t = self.t
        until = t.refresh_slot_at_or_after(stamp_ns + t.camera_period_ns - 1) + max(1, round(t.slot_hz / t.camera_fps))
        if t.planes > 1:
            until = max(until, t.refresh_slot_at_or_after(stamp_ns + 2 * t.camera_period_ns - 1))
        return until

    def effect_s(self, robot: int, stamp_ns: int) -> float | None:
        """When the setpoint decided at stamp_ns runs on ROBOT (s); None when its stream is not going (a gap: the
        first frame waits for the robot to lock on, not modelled here)."""
        e = self.end.get(robot)
        until = self.planned_until(stamp_ns + (self.lag - 1) * self.t.camera_period_ns)
        if e is None or e < until - 2 * self.n:
            return None
        f = e if e >= until else e + -(-(until - e) // self.n) * self.n
        return (f + self.n - 0.5) / self.t.slot_hz


def held_s(config: dict) -> float:
    """How long a robot holds the velocities it runs: a camera period, or a setpoint frame where that is longer
    (0.433 s at 60 slots a second: a stream's frames are what change a robot's wheels)."""
    t = link_timing(config)
    return max(1 / t.camera_fps, frame_slots(t) / t.slot_hz)


def safety_config(config: dict, floor, enabled: bool | None = None, timed: bool = False) -> SafetyConfig:
    """[safety] for FLOOR, its latency this mode's (link_latency_s) unless [safety] latency_from_link is false;
    ENABLED (None: [safety] enabled) turns the filter off only when said. TIMED (each setpoint's run known from its
    stream, StreamClock): the margin keeps [safety] unpredicted_timed of the travel over the latency, not
    unpredicted (what is left to miss is the motors' gain errors, not when the wheels change)."""
    s = config.get("safety", {})
    over = {}
    if timed and "unpredicted_timed" in s:
        over["unpredicted"] = float(s["unpredicted_timed"])
    # a velocity held HELD s: the barriers' gains x HELD below 0.8, so a pair allowed to close at gain x (d - D)
    # cannot pass D before the next velocity runs (the certificate in discrete time)
    h = held_s(config)
    for k in ("gain", "wall_gain"):
        over[k] = min(float(s.get(k, 3.0)), 0.8 / h)
    if bool(s.get("latency_from_link", True)):
        over["latency_s"] = link_latency_s(config)
    if enabled is not None:
        over["enabled"] = bool(enabled)
    return SafetyConfig.from_config(config, tuple(floor), **over)


class SeenLag:
    """Where no stream says when a setpoint runs (StreamClock needs camera stamps in frame time; a real camera's are
    wall clock): the latency the camera itself shows. Each new setpoint decided on the camera frame stamped S is
    confirmed by the protocol when the camera first sees the robot's LED show its counter's colour, in the frame
    stamped S2: S2 - S is its run's latency, late by at most a camera period (so never short). The estimate is the
    QUANTILE of the last N samples, once there are MIN_SAMPLES; its spread, how far the 90th percentile lies beyond the
    median (what a prediction at the estimate may miss)."""

    def __init__(self, n: int = 32, quantile: float = 0.75, min_samples: int = 5):
        self.samples: list[float] = []
        self._sorted: list[float] = []
        self.n, self.quantile, self.min_samples = n, quantile, min_samples

    def add(self, lag_s: float) -> None:
        if lag_s >= 0:
            self.samples = (self.samples + [float(lag_s)])[-self.n:]
            self._sorted = sorted(self.samples)

    def _q(self, q: float) -> float:
        """numpy's default (linear) quantile of the samples, on the list sorted once an add: np.quantile, three
        times an add, was a seventh of the Swarm's step through the emulated hardware."""
        xs = self._sorted
        pos = q * (len(xs) - 1)
        lo = int(pos)
        hi = min(lo + 1, len(xs) - 1)
        return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)

    def value_s(self) -> float | None:
        if len(self.samples) < self.min_samples:
            return None
        return self._q(self.quantile)

    def spread_s(self) -> float:
        if len(self.samples) < self.min_samples:
            return 0.0
        return self._q(0.9) - self._q(0.5)


class Velocities:
    """The velocities an application asked for (`set_velocities`), filtered and turned into link requests once a
    camera frame. Robots are steered by one caller at a time: a robot with a goal is not here."""

    def __init__(self, safety: SafetyFilter, drive: Drive, level_mps: float):
        self.safety, self.drive, self.level_mps = safety, drive, level_mps
        self.want: dict[int, tuple[float, float, float]] = {}    # robot -> (v, omega, until t_s)

    def ask(self, t_s: float, velocities: dict, hold_s: float) -> None:
        for r, (v, w) in velocities.items():
            if not (math.isfinite(v) and math.isfinite(w)):
                raise ValueError(f"robot {r}: ({v!r}, {w!r}) is not a velocity")
            self.want[int(r)] = (float(v), float(w), t_s + hold_s)

    def drop(self, robots) -> None:
        for r in robots:
            self.want.pop(r, None)

    def step(self, t_s: float, poses: dict, standing: dict,
             effect_s: dict | None = None) -> tuple[dict[int, tuple[float, float]], list[int]]:
        """(robot -> the safe (v, omega) of each robot asked for and seen, the robots whose request ran out: told
        to stop once). POSES: every robot seen at t_s (x, y, heading); STANDING: those that are obstacles here."""
        ended = sorted(r for r, (_, _, until) in self.want.items() if until < t_s)
        for r in ended:
            del self.want[r]
        ids = sorted(r for r in self.want if r in poses)
        if not ids:
            return {}, ended
        P = np.array([poses[r][:3] for r in ids], float)
        want = np.array([self.want[r][:2] for r in ids], float)
        obst = np.array([p[:2] for r, p in standing.items() if r not in self.want], float).reshape(-1, 2)
        safe = self.safety.step(t_s, P, want, ids, obst, effect_s=effect_s)
        return {r: (float(v), float(w)) for r, (v, w) in zip(ids, safe)}, ended


def wheel_levels(drive: Drive, v: float, omega: float, level_mps: float, robot: int | None = None,
                 max_level: int = linkmod.SETPOINT_MAX, safe: bool = False) -> tuple[int, int]:
    """The setpoint levels (whole levels of level_mps, |level| <= max_level) nearest (v, omega) for ROBOT (its
    calibration divided in), scaled down whole when a wheel would pass the top speed (the path kept).

    SAFE (after the safety filter): the nearest whose forward speed lies between 0 and v, so rounding never adds
    to the speed the filter allowed along the heading (a pair's barrier bounds exactly that): of each wheel's two
    nearest levels, the pair nearest in (v, lookahead x omega) with such a speed; none: the stop."""
    gl, gr = drive.gains.get(robot, (1.0, 1.0))
    left, right = drive.wheels(v, omega)
    ul, ur = left / (level_mps * gl), right / (level_mps * gr)
    over = max(abs(ul), abs(ur)) / max_level
    if over > 1:
        ul, ur = ul / over, ur / over
    if not safe:
        return _round(ul, max_level), _round(ur, max_level)
    vq = v / over if over > 1 else v
    best, cost = (0, 0), math.inf
    for a in {math.floor(ul), math.ceil(ul)}:
        for b in {math.floor(ur), math.ceil(ur)}:
            a, b = int(max(-max_level, min(max_level, a))), int(max(-max_level, min(max_level, b)))
            vv, ww = drive.unicycle(a * level_mps * gl, b * level_mps * gr)
            if not (min(0.0, vq) - 1e-9 <= vv <= max(0.0, vq) + 1e-9):
                continue
            c = (vv - vq) ** 2 + (0.05 * (ww - omega / (over if over > 1 else 1))) ** 2
            if c < cost - 1e-15:
                best, cost = (a, b), c
    return best


def _round(u: float, top: int) -> int:
    """Half away from zero (a spin's wheels stay equal and opposite), within +-top."""
    return int(max(-top, min(top, math.copysign(math.floor(abs(u) + 0.5 + 1e-9), u))))


def setpoint_requests(drive: Drive, velocities: dict, level_mps: float, hold_ms: int,
                      safe: bool = True) -> list[dict]:
    """Link 2's requests for robot -> (v, omega) (SAFE: see wheel_levels)."""
    out = []
    for r, (v, w) in sorted(velocities.items()):
        left, right = wheel_levels(drive, v, w, level_mps, r, safe=safe)
        out.append({"robot": int(r), "left": left, "right": right, "hold_ms": int(hold_ms)})
    return out


def sent_velocities(drive: Drive, requests: list[dict], level_mps: float) -> dict[int, tuple[float, float]]:
    """The (v, omega) each request drives its robot at (nominal: the robot's calibration is its own)."""
    return {q["robot"]: drive.unicycle(q["left"] * level_mps, q["right"] * level_mps) for q in requests}


def motion8_move(drive: Drive, v: float, omega: float, period_s: float = MOTION8_PERIOD_S) -> tuple[int, int, int]:
    """(left, right, duration_ms): the paper's nearest move to (v, omega) held for period_s."""
    return nearest_move(drive, v, omega, period_s)
