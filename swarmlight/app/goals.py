"""Goals before they are driven to, pure: which robot takes which place of a formation, and whether a goal can be
reached at all, said at once with a named reason (never found out by a timeout).

- `assign`: robots to places with the least total squared distance (scipy's linear_sum_assignment, the Hungarian
  method): paths cross less, and no robot is sent the long way round another's place.
- `check`: a goal off the floor (the body and the safety margin would not fit), two goals of one request nearer
  than two bodies and the margin, a goal a robot that will not move stands on (GoalTaken: or that robot is sent
  aside, when it is the application's and idle), a goal no body can reach past robots that will not move
  (GoalWalledIn: the shortest path on a 2 cm grid of the floor, swarmlight/app/paths.py)."""
from __future__ import annotations

import math

import numpy as np

from swarmlight.safety import SafetyConfig

from . import paths
from .errors import GoalTaken, GoalUnreachable, GoalWalledIn


def assign(robots: list[int], places: list[tuple[float, float]], poses: dict) -> dict[int, tuple[float, float]]:
    """robot -> its place; each robot a place of its own (ValueError with more robots than places). poses: robot ->
    a Pose (x_m, y_m) or an (x, y, ...) sequence."""
    if len(robots) > len(places):
        raise ValueError(f"{len(robots)} robots for {len(places)} places")
    if not robots:
        return {}
    xy = np.array([[p.x_m, p.y_m] if hasattr(p, "x_m") else [p[0], p[1]] for p in (poses[r] for r in robots)],
                  float)
    pl = np.array(places, float).reshape(-1, 2)
    cost = ((xy[:, None, :] - pl[None, :, :]) ** 2).sum(-1)
    from scipy.optimize import linear_sum_assignment   # here: scipy.optimize costs every command 0.65 s to load
    rows, cols = linear_sum_assignment(cost)
    return {robots[i]: tuple(places[j]) for i, j in zip(rows, cols)}


def check(goals: dict[int, tuple[float, float]], poses: dict, standing: dict, cfg: SafetyConfig,
          movable: set | frozenset = frozenset()) -> dict[int, tuple[float, float]]:
    """Raises the GoalUnreachable (GoalTaken, GoalWalledIn) of the first goal that cannot be reached, else returns
    the robots to send aside first: {robot: spot}, for each robot of MOVABLE that stands on a goal. GOALS: robot ->
    (x, y); POSES: where the robots with goals are; STANDING: robot -> (x, y, ...) of every other robot seen that
    is not driving to a goal of its own. MOVABLE: those of STANDING that are the application's (sent aside when on
    a goal; not taken for walls: they may be given goals of their own); the rest will not move."""
    D = cfg.min_distance_m
    x0, y0, x1, y1 = cfg.floor
    for r, (x, y) in goals.items():
        if not cfg.inside(x, y):
            raise GoalUnreachable(f"robot {r}: ({x:.3f}, {y:.3f}) is off the floor for a body: its centre must be "
                                  f"{cfg.keep_m:.3f} m inside each edge of ({x0:.2f}, {y0:.2f}, {x1:.2f}, {y1:.2f})")
    rs = sorted(goals)
    for i, a in enumerate(rs):
        for b in rs[i + 1:]:
            d = math.dist(goals[a], goals[b])
            if d < D:
                raise GoalUnreachable(f"the places of robots {a} and {b} are {d:.3f} m apart: two bodies and the "
                                      f"safety margin need {D:.3f} m")
    aside: dict[int, tuple[float, float]] = {}
    for r in rs:
        for s, p in sorted(standing.items()):
            d = math.dist(goals[r], p[:2])
            if d >= D or s in aside:
                continue
            if s not in movable:
                raise GoalTaken(f"robot {r}: robot {s} stands {d:.3f} m from its goal ({goals[r][0]:.3f}, "
                                f"{goals[r][1]:.3f}) and will not move (two bodies need {D:.3f} m)")
            spot = aside_spot(s, standing, goals, poses, aside, cfg)
            if spot is None:
                raise GoalTaken(f"robot {r}: robot {s} stands {d:.3f} m from its goal and there is no free spot "
                                f"near it to send it to")
            aside[s] = spot
    walls = {s: tuple(p[:2]) for s, p in standing.items() if s not in movable}
    regions = [(p, p) for p in walls.values()]
    for r in rs:
        if regions and paths.find_path(tuple(poses[r][:2]), goals[r], regions, cfg.floor, cfg.keep_m, D, D,
                                       0.0) is None:
            near = sorted((math.dist(goals[r], p), s) for s, p in walls.items())[:4]
            raise GoalWalledIn(f"robot {r}: no way for a body to its goal ({goals[r][0]:.3f}, {goals[r][1]:.3f}) "
                               f"past the robots that will not move (nearest: "
                               f"{', '.join(f'{s} at {d:.2f} m' for d, s in near)})")
    return aside


def aside_spot(robot: int, standing: dict, goals: dict, poses: dict, taken: dict, cfg: SafetyConfig,
               rings: int = 6, per_ring: int = 16):
    """The free spot nearest ROBOT (standing) that keeps two bodies and the margin (and 10 % more) from every goal,
    every other robot and every spot already taken, on the floor; None when none is within `rings` diameters."""
    D, keep = cfg.min_distance_m * 1.1, cfg.keep_m
    x0, y0, x1, y1 = cfg.floor
    here = np.array(standing[robot][:2], float)
    avoid = [np.array(g, float) for g in goals.values()] + [np.array(p[:2], float) for p in poses.values()]
    avoid += [np.array(p[:2], float) for s, p in standing.items() if s != robot]
    avoid += [np.array(p, float) for p in taken.values()]
    for k in range(1, rings + 1):
        for a in np.arange(per_ring) * 2 * math.pi / per_ring:
            c = here + k * 0.5 * D * np.array([math.cos(a), math.sin(a)])
            if not (x0 + keep <= c[0] <= x1 - keep and y0 + keep <= c[1] <= y1 - keep):
                continue
            if all(np.linalg.norm(c - q) >= D for q in avoid):
                return float(c[0]), float(c[1])
    return None
