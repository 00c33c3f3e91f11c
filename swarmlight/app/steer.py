"""Steering: go-to and formations under velocity control at the camera's rate, through the safety filter. Pure:
`Steering.step` is a function of the poses and times it is given and of its own state (the goals, the filter's
history); it reads no clock.

Each camera frame, for every robot with a goal, on the poses moved on over the latency (SafetyFilter.ahead, so the
delay does not make the loop ring):
- the position controller (the Robotarium's, on the look-ahead point): the point's velocity u = gain x (goal -
  centre), at most speed_mps; to (v, omega) forwards or backwards, whichever faces the way nearer (20 degrees of
  hysteresis), omega = turn_gain x the heading error;
- slide: u less the closing speed on each body that the filter would not let through, so the robot turns to a way
  it may take (the filter bounds only the speed along the heading: alone it stops a robot dead, facing a body);
- the right-hand rule as a field: a body ahead within ahead_m beyond the least distance bends the way to its right,
  so two robots head-on, or a ring swapping through the centre, pass like traffic on a roundabout;
- a way round: when the straight way passes within a body of another, the shortest path on the floor's 2 cm grid
  past the bodies (paths.find_path), planned again every replan_s;
- deadlock resolution: no progress (1 cm) for stall_s with a body near, 2 tol or more from the goal: for deflect_s
  the robot takes the way round, or backs off from the nearest body and to one side (right first, then
  alternating), or, pressing on robots once in place, drives straight at its goal while they make way aside from
  its way and come back after; no progress for give_up_s ends the goal with GoalStalled, naming the robots around,
  and a goal where the filter's margin (grown with the latency it measures) has let no body stand for off_s, with
  no progress for as long, ends with GoalUnreachable (a margin grown by a few late frames goes back in seconds);
- the safety filter over all of them at once, the robots that are not steered standing as obstacles, those in place
  weighing holding_weight (the others go round them rather than push them).
A goal is reached within reached_frac x tol (room for the camera's error), or within 0.75 tol when its neighbours
hold it there for stall_s; a request (a formation, a go_to) ends when all its robots are, the ones in place holding
theirs meanwhile. `add` says at once why a goal cannot be reached (swarmlight/app/goals.py), or first sends aside
an idle robot of the application's that stands on one."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmlight.safety import SafetyFilter, heading_vectors
from swarmlight.velocity import held_s

from . import goals as goalsmod, paths
from .errors import GoalError, GoalStalled, GoalUnreachable, RobotLost

PROGRESS_M = 0.01
DETOUR_SHORT_M = 0.12       # the straight way's last part is not checked: places may stand a body apart
YIELD_M = 0.08              # a robot in place makes way for a stalled one this near (beyond the least distance)


@dataclass(frozen=True)
class SteerConfig:
    gain: float = 1.5                 # 1/s
    speed_mps: float = 0.14           # the controller's top speed (the filter keeps each wheel within the drive's)
    reached_frac: float = 0.5
    hold_frac: float = 0.25           # within this part of tol the robot is told to stand (no hunting on the spot)
    ahead_m: float = 0.12
    pass_right: float = 1.5           # the right-hand rule's bend at its strongest (1.5: ~56 degrees)
    stall_s: float = 1.5
    deflect_s: float = 2.0
    give_up_s: float = 30.0
    lost_s: float = 2.0               # a robot with a goal not seen this long: RobotLost
    turn_gain: float = 3.0            # 1/s: omega per radian of heading error (the filter keeps the wheels' limit)
    yield_mps: float = 0.05           # how fast a robot in place makes way
    replan_s: float = 0.5             # the way round planned again this often (the others move)
    holding_weight: float = 10.0      # a robot in place weighs this much more in the filter (the others go round)
    gate_s: float = 10.0              # a place next to an enclosed one waits for it at most this long (see `gates`)
    off_s: float = 10.0               # a goal the filter's grown margin puts off the floor this long, and no
                                      #   progress this long: GoalUnreachable (a margin grown a while goes back)


@dataclass
class Track:
    goal: tuple[float, float]
    tol: float
    group: str
    progress_d: float = math.inf      # the nearest it has been, to PROGRESS_M
    progress_t: float | None = None   # when it last got PROGRESS_M nearer
    deflect_until: float = -math.inf
    stall_d: float = math.inf         # likewise, since the last deflection ended (stalled: deflect again)
    stall_t: float | None = None
    detour: list | None = None        # the way round: its waypoints still ahead
    detour_t: float = -math.inf
    deflections: int = 0              # how often it stalled (the back-off's side alternates: right first)
    backwards: bool = False           # driving backwards to the way (the robot's tail first)
    reached: bool = False
    placed: bool = False              # reached once: it makes way for a stalled robot, then comes back
    seen_t: float | None = None
    after: tuple = ()                 # robots whose (enclosed) places this one's waits for: see `gates`
    gate_t: float | None = None       # when it began waiting
    inside: bool = False              # within the ring round its place once (those waiting for it may go)
    ring: tuple | None = None         # (centre x, y, radius): the request's centre, its place's distance + D / 2
    off_t: float | None = None        # since when its goal has lain off the floor for the filter's margin now


@dataclass(frozen=True)
class Ended:
    robot: int
    group: str
    error: GoalError | None = None    # None: reached
    pose: tuple | None = None


class Steering:
    def __init__(self, safety: SafetyFilter, cfg: SteerConfig = SteerConfig()):
        self.safety, self.cfg = safety, cfg
        self.tracks: dict[int, Track] = {}
        self.after: dict[str, dict] = {}     # aside group -> the goals of the request that waits for it
        self.halt: set[int] = set()          # robots whose goals were called off: told (0, 0) at the next step

    # ------------------------------------------------------------------ goals
    def add(self, goals: dict[int, tuple[float, float]], tol: float, group: str, poses: dict,
            standing: dict, movable=frozenset()) -> None:
        """GROUP's goals. Raises the GoalUnreachable of one that cannot be reached (goals.check), or a GoalError
        for a robot that has a goal already. POSES: the robots of GOALS; STANDING: every other robot seen.
        An idle robot of MOVABLE on a goal is sent aside first; the request's goals start when it is there."""
        busy = [r for r in goals if r in self.tracks]
        if busy:
            raise GoalError(f"robot {busy[0]} has a goal already")
        standing = {r: p for r, p in standing.items() if r not in self.tracks}      # those driving will move
        aside = goalsmod.check(goals, poses, standing, self.safety.cfg, movable)
        if aside:
            self.after[f"aside-{group}"] = {"goals": dict(goals), "tol": tol, "group": group}
            goals = aside
            group, tol = f"aside-{group}", max(tol, 0.03)
        D = self.safety.cfg.min_distance_m
        after = gates(goals, D) if not aside else {}
        inner = {s for w in after.values() for s in w}
        c = np.mean([g for g in goals.values()], 0) if goals else np.zeros(2)
        for r, g in goals.items():
            ring = (float(c[0]), float(c[1]), math.dist(c, g) + 0.5 * D) if r in inner else None
            self.tracks[r] = Track((float(g[0]), float(g[1])), float(tol), group, after=after.get(r, ()), ring=ring)

    def cancel(self, group: str) -> None:
        """GROUP's goals called off: its robots are told (0, 0) at the next step (each would else drive on at its
        last setpoint, outside the filter, until the link's hold time ran out: for good in the simulator)."""
        for r in [r for r, t in self.tracks.items() if t.group == group]:
            del self.tracks[r]
            self.halt.add(r)

    # ------------------------------------------------------------------ a camera frame
    def step(self, t_s: float, poses: dict, standing: dict,
             effect_s: dict | None = None) -> tuple[dict[int, tuple[float, float]], list[Ended]]:
        """POSES: robot -> (x, y, heading) seen at t_s, the steered robots among them; STANDING: robot -> pose of
        the others (obstacles). Returns (robot -> (v, omega) to take effect at t_s + latency, or at EFFECT_S's time
        for a robot the link says it of (SafetyFilter.step), the goals that ended). A robot whose request ended this
        step, or whose goal was called off since the last (`cancel`), is told (0, 0) once."""
        cfg, ended = self.cfg, []
        halt, self.halt = self.halt, set()
        for r, tr in list(self.tracks.items()):
            if r in poses:
                tr.seen_t = t_s
            elif tr.seen_t is None:
                tr.seen_t = t_s
            elif t_s - tr.seen_t > cfg.lost_s:
                ended += self._fail(tr.group, r, RobotLost(f"robot {r}: not seen for {t_s - tr.seen_t:.1f} s while "
                                                           f"driving to ({tr.goal[0]:.3f}, {tr.goal[1]:.3f})"))
        ids = sorted(r for r in self.tracks if r in poses)
        if not ids:
            return {r: (0.0, 0.0) for r in halt - set(self.tracks)}, ended
        P = np.array([poses[r][:3] for r in ids], float)
        ahead = self.safety.ahead(t_s, P, ids, effect_s)
        obst = np.array([p[:2] for p in standing.values()], float).reshape(-1, 2)
        want = np.array([self._way(t_s, r, ahead[k], ahead, ids, obst) for k, r in enumerate(ids)]).reshape(-1, 2)
        desired = self._unicycle(ahead, want, [self.tracks[r] for r in ids])
        weights = np.array([cfg.holding_weight if self.tracks[r].reached else 1.0 for r in ids])
        safe = self.safety.step(t_s, P, desired, ids, obst, weights, effect_s)
        out = {r: (float(v), float(w)) for r, (v, w) in zip(ids, safe)}
        stop: set[int] = set()
        ended += self._progress(t_s, ids, P, standing, stop)
        for r in stop | {x.robot for x in ended} | (halt - set(self.tracks)):
            out[r] = (0.0, 0.0)
        self.halt -= {x.robot for x in ended}         # a failed request's robots: told already
        return out, ended

    def _unicycle(self, poses: np.ndarray, u: np.ndarray, tracks: list) -> np.ndarray:
        """The way (a point velocity) to (v, omega): forwards or backwards (the robot is the same both ways round),
        whichever faces it nearer, kept until the other is nearer by 20 degrees (no flapping between the two on a
        way that turns); v the way's part along the heading, omega turning to it at turn_gain."""
        e = heading_vectors(poses)[0]
        bearing = np.arctan2(u[:, 1], u[:, 0]) - poses[:, 2]
        err = np.arctan2(np.sin(bearing), np.cos(bearing))
        for k, tr in enumerate(tracks):
            if np.hypot(*u[k]) > 0 and abs(err[k]) > (math.pi / 2 + 0.35 if not tr.backwards else math.pi / 2 - 0.35):
                tr.backwards = True
            elif np.hypot(*u[k]) > 0:
                tr.backwards = False
        back = np.array([tr.backwards for tr in tracks], bool)
        err = np.where(back, np.arctan2(np.sin(err + math.pi), np.cos(err + math.pi)), err)
        v = np.sum(e * u, 1)                      # e.u: negative when the way is behind
        w = np.where(np.hypot(u[:, 0], u[:, 1]) > 0, self.cfg.turn_gain * err, 0.0)
        return np.stack([v, w], 1)

    def _way(self, t_s, r, here, ahead, ids, obst) -> np.ndarray:
        """The look-ahead point's velocity robot R's controller wants, before the filter."""
        cfg, tr = self.cfg, self.tracks[r]
        to = np.array(tr.goal) - here[:2]
        d = float(np.hypot(*to))
        if tr.placed or self._gated(t_s, tr):
            # in place once (for this request): it makes way for a stalled robot that presses on it (a ring of
            # places is a wall to the one robot left outside it), aside from that one's way, and comes back after
            for k, s in enumerate(ids):
                if s != r and self._stalled(t_s, self.tracks[s]):
                    q = ahead[k, :2] - here[:2]
                    dq = float(np.hypot(*q))
                    if dq < self.safety.cfg.min_distance_m + YIELD_M:
                        # aside from the stalled one's way (a door opening), not along it ahead of it
                        way = np.array(self.tracks[s].goal) - ahead[k, :2]
                        way = way / max(float(np.hypot(*way)), 1e-9)
                        side = -q - (-q @ way) * way
                        if np.hypot(*side) < 0.2 * dq:
                            side = _right(way, math.pi / 2)
                        return cfg.yield_mps * side / max(float(np.hypot(*side)), 1e-9)
        if self._gated(t_s, tr):
            # waiting: off the places still to be taken (a robot standing where another's body must go)
            D = self.safety.cfg.min_distance_m
            push = np.zeros(2)
            for s, o in self.tracks.items():
                q = here[:2] - np.array(o.goal)
                dq = float(np.hypot(*q))
                if s != r and not o.reached and dq < D + 0.02:
                    push += q / max(dq, 1e-9)
            n = float(np.hypot(*push))
            return np.zeros(2) if n == 0 else cfg.speed_mps * push / n
        if d < cfg.hold_frac * tr.tol:
            return np.zeros(2)
        u = cfg.gain * to
        if np.hypot(*u) > cfg.speed_mps:
            u = u * cfg.speed_mps / np.hypot(*u)
        others = np.vstack([ahead[[k for k, s in enumerate(ids) if s != r], :2], obst])
        rel = others - here[:2]
        dist = np.hypot(rel[:, 0], rel[:, 1])
        near = dist < self.safety.cfg.min_distance_m + cfg.ahead_m
        way = self._detour(t_s, tr, here[:2], others)
        if way is not None:
            u = min(cfg.speed_mps, cfg.gain * d) * way
        holding = [self.tracks[s].placed or self._gated(t_s, self.tracks[s]) for s in ids if s != r] + \
            [False] * len(obst)
        if way is None and t_s < tr.deflect_until and np.any(near) and holding[int(np.argmin(dist))]:
            return u                      # pressing on robots in place, straight at the goal: they make way
        if way is None and t_s < tr.deflect_until and np.any(near):
            # stalled with no way round: back off from the nearest body and to the right of the way (pressing on
            # a robot in its place instead: that one makes way)
            j = int(np.argmin(dist))
            away = -rel[j] / max(dist[j], 1e-9)
            w = away + _right(to / max(d, 1e-9), math.pi / 2 if tr.deflections % 2 else -math.pi / 2)
            w = self._off_edges(here[:2], w / max(float(np.hypot(*w)), 1e-9))
            return cfg.speed_mps * w / max(float(np.hypot(*w)), 1e-9)
        u = self._slide(u, rel, dist)
        if np.any(near) and d > 0.5 * cfg.ahead_m:
            # the right-hand rule as a field: each body ahead within ahead_m beyond the least distance bends the
            # way to the right of it, the more the nearer and the more straight ahead it is
            speed, dirn = float(np.hypot(*u)), u / max(float(np.hypot(*u)), 1e-9)
            bend = np.zeros(2)
            for q, dq in zip(rel[near], dist[near]):
                ahead_cos = float(q @ dirn) / max(dq, 1e-9)
                if ahead_cos > 0:
                    closeness = min(1.0, (self.safety.cfg.min_distance_m + cfg.ahead_m - dq) / cfg.ahead_m)
                    bend += cfg.pass_right * closeness * ahead_cos * _right(q / max(dq, 1e-9), math.pi / 2)
            w = dirn + bend
            return self._slide(speed * w / max(float(np.hypot(*w)), 1e-9), rel, dist)
        return u

    def _off_edges(self, here: np.ndarray, u: np.ndarray) -> np.ndarray:
        """U less its part into each edge of the floor the body stands at (within 2 cm of the filter's keep): a
        robot backing off from a body slides along the edge instead. Backing straight into an edge, the filter
        stops it dead, and it stayed there (robot 1 of 200 goals, seed 1, 30 s in a corner: GoalStalled, and a
        neighbour whose goal it stood on stalled with it)."""
        c = self.safety.cfg
        keep = c.keep_m + 0.02
        x0, y0, x1, y1 = c.floor
        u = np.array(u, float)
        if (here[0] < x0 + keep and u[0] < 0) or (here[0] > x1 - keep and u[0] > 0):
            u[0] = 0.0
        if (here[1] < y0 + keep and u[1] < 0) or (here[1] > y1 - keep and u[1] > 0):
            u[1] = 0.0
        return u

    def _slide(self, u: np.ndarray, rel: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """U less the part of its closing speed on each body that the filter would not let through: the way slides
        along that body, so the robot turns to a way the filter lets it drive, where the filter alone (it bounds
        only the speed along the heading) would stop it dead, facing a way it may not take."""
        c = self.safety.cfg
        for q, dq in zip(rel, dist):
            n = q / max(dq, 1e-9)
            allowed = max(0.0, c.gain * (dq - c.min_distance_m))    # the closing speed the filter lets through
            if n @ u > allowed:
                u = u - (n @ u - allowed) * n
        return u

    def _gated(self, t_s: float, tr: Track) -> bool:
        """Waiting for the enclosed places next to its own (`gates`): until their robots are in place, at most
        gate_s."""
        if not tr.after or tr.placed:
            return False
        if tr.gate_t is None:
            tr.gate_t = t_s
        if t_s - tr.gate_t > self.cfg.gate_s or all(
                s not in self.tracks or self.tracks[s].reached or self.tracks[s].inside for s in tr.after):
            tr.after = ()
            return False
        return True

    def _stalled(self, t_s: float, tr: Track) -> bool:
        """Deflecting (no progress for stall_s, a body near, 2 tol or more from its goal): a robot in place makes way
        for such a one."""
        return not tr.reached and t_s < tr.deflect_until

    def _detour(self, t_s, tr: Track, here: np.ndarray, others: np.ndarray) -> np.ndarray | None:
        """The unit direction of the way round when the straight way to the goal passes within a body (and 1 cm) of
        another: the shortest path on the floor's 2 cm grid past the bodies where they are (paths.find_path),
        planned again every replan_s, followed to a point 10 cm on. None: the straight way (clear, or no path)."""
        c, D = self.safety.cfg, self.safety.cfg.min_distance_m
        to = np.array(tr.goal) - here
        d = float(np.hypot(*to))
        short = tuple(here + to * max(0.0, d - DETOUR_SHORT_M) / max(d, 1e-9))   # the last bit: beside neighbours
        if d <= DETOUR_SHORT_M or len(others) == 0 or \
                paths.clearance(others[:, 0], others[:, 1], [(tuple(here), short)]).min() >= D + 0.01:
            tr.detour = None
            return None
        if tr.detour is None or t_s - tr.detour_t >= self.cfg.replan_s:
            way = paths.find_path(tuple(here), tr.goal, [(tuple(b), tuple(b)) for b in others], c.floor,
                                  c.keep_m, D + 0.02, D, 0.0)
            tr.detour, tr.detour_t = (None if way is None else [tuple(w) for w in way[1:]]), t_s
        if not tr.detour:
            return None
        while len(tr.detour) > 1 and math.dist(tr.detour[0], here) < 0.1:
            tr.detour.pop(0)
        w = np.array(tr.detour[0]) - here
        n = float(np.hypot(*w))
        return None if n < 1e-6 else w / n

    def _progress(self, t_s, ids, P, standing, stop: set) -> list[Ended]:
        cfg, ended = self.cfg, []
        for k, r in enumerate(ids):
            tr = self.tracks.get(r)
            if tr is None:
                continue
            d = math.dist(tr.goal, P[k, :2])
            tr.inside = tr.inside or d < 0.5 * self.safety.cfg.min_distance_m or (
                tr.ring is not None and math.dist(tr.ring[:2], P[k, :2]) < tr.ring[2])
            if self._gated(t_s, tr):
                tr.progress_t = tr.stall_t = t_s          # waiting is not stalling
                tr.progress_d, tr.stall_d = d, d
                continue
            tr.reached = d <= cfg.reached_frac * tr.tol or (tr.reached and d <= tr.tol)
            tr.placed = tr.placed or tr.reached
            if tr.progress_t is None or d < tr.progress_d - PROGRESS_M or tr.reached:
                tr.progress_d, tr.progress_t = min(d, tr.progress_d), t_s
            if t_s >= tr.deflect_until and (tr.stall_t is None or d < tr.stall_d - PROGRESS_M or tr.reached):
                tr.stall_d, tr.stall_t = d, t_s          # progress since the last deflection ended
            if d <= 0.75 * tr.tol and t_s - tr.stall_t > cfg.stall_s:
                tr.reached = True                        # within tol and held there by its neighbours: in place
            near = sorted((math.dist(P[k, :2], p[:2]), s) for s, p in
                          [*((s, P[j]) for j, s in enumerate(ids) if s != r), *standing.items()])
            idle = t_s - tr.progress_t
            off = self._off_floor(tr.goal, cfg.reached_frac * tr.tol)
            tr.off_t = None if off is None else (t_s if tr.off_t is None else tr.off_t)
            if off is not None and t_s - tr.off_t >= cfg.off_s and idle >= cfg.off_s:
                ended += self._fail(tr.group, r, GoalUnreachable(
                    f"robot {r}: ({tr.goal[0]:.3f}, {tr.goal[1]:.3f}) is off the floor for a body now: the filter "
                    f"keeps centres {off:.3f} m inside each edge, its margin grown with the latency it measured "
                    f"({self.safety.cfg.latency_s:.3f} s, {self.safety.cfg.jitter_s:.3f} s spread); it stands "
                    f"{d:.3f} m from it"))
            elif idle > cfg.give_up_s:
                ended += self._fail(tr.group, r, GoalStalled(
                    f"robot {r}: no progress for {idle:.0f} s, {d:.3f} m from ({tr.goal[0]:.3f}, {tr.goal[1]:.3f}); "
                    f"nearest robots: {', '.join(f'{s} at {x:.2f} m' for x, s in near[:3])}"))
            elif (t_s >= tr.deflect_until and t_s - tr.stall_t > cfg.stall_s and near
                  and (d > 2 * tr.tol or self._goal_taken(tr, P, ids, r, standing))
                  and near[0][0] < self.safety.cfg.min_distance_m + cfg.ahead_m):
                tr.deflect_until = t_s + cfg.deflect_s        # stalled by a body: the way round a while
                tr.deflections += 1
                tr.stall_d = math.inf
                tr.detour = None                              # and a way round planned anew
        for group in sorted({t.group for t in self.tracks.values()}):
            mine = [r for r, t in self.tracks.items() if t.group == group]
            if all(self.tracks[r].reached for r in mine):
                for r in mine:
                    del self.tracks[r]
                    stop.add(r)
                    ended.append(Ended(r, group, None, tuple(P[ids.index(r)]) if r in ids else None))
                nxt = self.after.pop(group, None)
                if nxt is not None:
                    for r, g in nxt["goals"].items():
                        self.tracks[r] = Track((float(g[0]), float(g[1])), float(nxt["tol"]), nxt["group"])
                    ended = [x for x in ended if x.group != group]
        return ended

    def _off_floor(self, goal, slack: float) -> float | None:
        """The keep (m inside each edge) when GOAL now lies more than SLACK outside it (so no body can come within
        SLACK of it): the filter's margin grows with the latency it measures, so a place accepted at the start
        (goals.check) can come to lie where no body may stand."""
        c = self.safety.cfg
        return None if not c.enabled or c.inside(goal[0], goal[1], slack) else c.keep_m

    def _goal_taken(self, tr: Track, P, ids, r, standing) -> bool:
        """A body stands so near TR's goal that it cannot be reached (within D less reached_frac x tol of it): near
        its goal but stalled, the robot backs off like one stalled on its way, for that body may be boxed in by it
        (robot 3 of 200 goals, seed 1: 3 cm from its goal, pressing robot 1 into the corner its goal's room was
        in; both GoalStalled after 30 s)."""
        reach = self.safety.cfg.min_distance_m - self.cfg.reached_frac * tr.tol
        return any(math.dist(tr.goal, p[:2]) < reach for p in
                   [*(P[j] for j, s in enumerate(ids) if s != r), *standing.values()])

    def _fail(self, group: str, robot: int, err: GoalError) -> list[Ended]:
        """A goal failed: its whole request ends with it (the others of it are called off)."""
        mine = [r for r, t in self.tracks.items() if t.group == group]
        self.cancel(group)
        self.after.pop(group, None)
        return [Ended(robot, group, err)] + [Ended(r, group, err) for r in mine if r != robot]


def gates(goals: dict, D: float, near: float = 1.5, gap_rad: float = 2.1) -> dict[int, tuple]:
    """Which robots wait for which (robot -> the robots of its enclosed neighbour places): a place is enclosed when
    the places within NEAR x D of it leave no way in wider than GAP_RAD round it (a body cannot pass between two
    neighbours a grid apart: a 4 x 4 grid's inner four); a place next to an enclosed one that lies farther from the
    request's centre waits until that one's robot is in place, so the outer ring does not wall out a robot still
    driving to the inside (the 16-robot grid's queue)."""
    rs = sorted(goals)
    if len(rs) < 5:
        return {}
    P = np.array([goals[r] for r in rs], float)
    c = P.mean(0)
    enclosed = []
    for i in range(len(rs)):
        q = P - P[i]
        dist = np.hypot(q[:, 0], q[:, 1])
        nb = (dist > 1e-9) & (dist < near * D)
        if nb.sum() < 3:
            enclosed.append(False)
            continue
        a = np.sort(np.arctan2(q[nb, 1], q[nb, 0]))
        widest = max(np.max(np.diff(a)), a[0] + 2 * math.pi - a[-1])
        enclosed.append(widest < gap_rad)
    rc = np.hypot(*(P - c).T)
    out = {}
    for i, r in enumerate(rs):
        w = tuple(rs[j] for j in range(len(rs)) if j != i and enclosed[j] and rc[j] < rc[i] - 1e-6
                  and math.dist(P[i], P[j]) < near * D)
        if w:
            out[r] = w
    return out


def _right(u: np.ndarray, angle: float) -> np.ndarray:
    """U turned ANGLE clockwise (to the right)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * u[0] + s * u[1], -s * u[0] + c * u[1]])


def steer_config(config: dict) -> SteerConfig:
    """Steering's gains for this mode: a loop that holds each velocity HELD s keeps gain x HELD below 0.8 (a
    discrete loop's stability: the position and the turn do not overshoot from one velocity to the next)."""
    d, h = SteerConfig(), held_s(config)
    return SteerConfig(gain=min(d.gain, 0.8 / h), turn_gain=min(d.turn_gain, 0.8 / h))
