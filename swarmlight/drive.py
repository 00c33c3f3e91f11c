"""Velocity control for the differential drive: unicycle (v m/s, omega rad/s, counter-clockwise) to wheel speeds
and back, through the arena's drive parameters ([arena] wheel_speed_mps per unit of wheel speed, wheel_base_m;
services/arena/motion.py drives by the same equations), and the nearest quantised move for the paper's layouts.

  left = v - omega b / 2,  right = v + omega b / 2;  v = (left + right) / 2,  omega = (right - left) / b

A wheel speed the link carries is an integer unit -7..7 (link.MAX_SPEED): `units` rounds, and a (v, omega) past the
top speed is scaled down whole, so the robot keeps the curvature it was asked for (its path), only slower. A robot's
own calibration (each motor's measured speed over the nominal one, `gains`) divides in before rounding.

motion8 carries no arcs and no streamed speeds, only a straight move or a spin on the spot of 100..800 ms:
`nearest_move` is the one whose pose change, when it has ended, is nearest the pose change of (v, omega) held for
the period asked (the look-ahead point's displacement: position error and lookahead x heading error, squared)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from swarmlight import link as linkmod


@dataclass(frozen=True)
class Drive:
    wheel_speed_mps: float = 0.02             # one unit of wheel speed
    wheel_base_m: float = 0.15
    gains: dict = field(default_factory=dict)  # robot -> (left, right): measured speed / nominal (calibration)

    @classmethod
    def from_config(cls, config: dict, gains: dict | None = None) -> "Drive":
        a = config["arena"]
        return cls(float(a["wheel_speed_mps"]), float(a["wheel_base_m"]), dict(gains or {}))

    @property
    def top_mps(self) -> float:
        return linkmod.MAX_SPEED * self.wheel_speed_mps

    def wheels(self, v: float, omega: float) -> tuple[float, float]:
        """Wheel speeds, m/s."""
        return v - omega * self.wheel_base_m / 2, v + omega * self.wheel_base_m / 2

    def unicycle(self, left_mps: float, right_mps: float) -> tuple[float, float]:
        return (left_mps + right_mps) / 2, (right_mps - left_mps) / self.wheel_base_m

    def units(self, v: float, omega: float, robot: int | None = None) -> tuple[int, int]:
        """The link's integer wheel speeds (-7..7) nearest (v, omega) for ROBOT (its calibration), scaled down
        whole when a wheel would pass the top speed."""
        gl, gr = self.gains.get(robot, (1.0, 1.0))
        left, right = self.wheels(v, omega)
        ul, ur = left / (self.wheel_speed_mps * gl), right / (self.wheel_speed_mps * gr)
        over = max(abs(ul), abs(ur)) / linkmod.MAX_SPEED
        if over > 1:
            ul, ur = ul / over, ur / over
        return _round(ul), _round(ur)


def _round(u: float) -> int:
    return int(max(-linkmod.MAX_SPEED, min(linkmod.MAX_SPEED, math.floor(u + 0.5))))


def arc(v: float, omega: float, t: float) -> tuple[float, float, float]:
    """The pose change (dx, dy in the robot's start frame, dheading) of (v, omega) held for t seconds."""
    th = omega * t
    if abs(omega) < 1e-12:
        return v * t, 0.0, 0.0
    return v / omega * math.sin(th), v / omega * (1 - math.cos(th)), th


def motion8_moves(drive: Drive):
    """Every motion8 move as (left, right, duration_ms, its pose change): straight moves and spins, and the stop."""
    yield 0, 0, linkmod.DURATIONS_MS[0], (0.0, 0.0, 0.0)
    for s in range(1, linkmod.MAX_SPEED + 1):
        for ms in linkmod.DURATIONS_MS:
            for left, right in ((s, s), (-s, -s), (s, -s), (-s, s)):
                yield left, right, ms, arc(*drive.unicycle(left * drive.wheel_speed_mps,
                                                           right * drive.wheel_speed_mps), ms / 1000)


def nearest_move(drive: Drive, v: float, omega: float, period_s: float,
                 lookahead_m: float = 0.05, allowed=None) -> tuple[int, int, int]:
    """(left, right, duration_ms) of the motion8 move nearest (v, omega) held for PERIOD_S (see the module's doc:
    nearest by the look-ahead point's pose change; ties go to the shorter, slower move, the stop first).
    ALLOWED ((left, right, duration_ms) -> bool, optional): the nearest of the moves it allows (the safety
    filter's swept check of a quantised move: swarmlight/safety.py MoveFilter); the stop when it allows none."""
    want = arc(v, omega, period_s)

    def cost(move):
        dx, dy, dh = move[3]
        return (dx - want[0]) ** 2 + (dy - want[1]) ** 2 + (lookahead_m * (dh - want[2])) ** 2
    if allowed is None:
        best = min(motion8_moves(drive), key=cost)
        return best[0], best[1], best[2]
    stop = next(motion8_moves(drive))
    for move in sorted(motion8_moves(drive), key=cost):          # stable: the ties' order as above
        if move[:3] == stop[:3] or allowed(move[:3]):
            return move[0], move[1], move[2]
    return stop[0], stop[1], stop[2]
