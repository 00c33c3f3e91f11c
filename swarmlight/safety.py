"""The safety filter: barrier certificates that keep every pair of robots apart and every robot on the floor, by
construction, between any controller and the link (the Robotarium's filter, for swarmlight's robots and camera).

Each step takes the velocities a controller wants, unicycle (v m/s, omega rad/s) a robot, and returns the nearest
ones (least squares in the look-ahead point's velocity) that keep, to first order,
- every pair's centre distance d from falling faster than `gain` x (d - D), D = the robots' diameter + margin,
- every robot's body inside the floor, its distance to each edge likewise (`wall_gain`),
- both wheels within the drive's speed limit (so nothing clips them after the filter and breaks the certificate).

The decision variables are each robot's two wheel speeds (box bounds: the drive's top speed); the objective is the
velocity of its look-ahead point q = p + l e (heading e, l = lookahead_m), as the Robotarium maps a unicycle to a
single integrator: |(v, l omega) - (v*, l omega*)|^2. The barriers are written on the body centres p themselves
(p' = e v, linear in the wheels), not on q as the Robotarium does: its pad of 2 l on the safety distance would make
places a body and a bit apart (a 0.2 m grid of 0.192 m bodies) unreachable. Every hard row's bound is >= 0 (a pair
inside D may not come closer), so standing still is always feasible: the QP never fails for want of a solution; a
soft row (met when it can be) parts such a pair, so noise and quantisation cannot ratchet it together.

The camera's latency: poses are what the camera saw `latency_s` before the velocities take effect. The filter moves
them on by the velocities it gave over that time (it keeps them: `step` is a pure function of its inputs and of its
own past outputs), and keeps a margin for what that prediction misses: pose_error_m (the camera's error) plus
unpredicted x latency_s x the top wheel speed (the wheels' gain errors, the wheel speeds' quantisation, a setpoint
held a frame longer). Rows that cannot bind at any wheel speeds (pairs farther than D + 2 x top / gain, edges
farther than top / wall_gain) are left out, and robots no row couples are solved apart.

Quantised moves (`MoveFilter`: the paper's stop-and-wait layouts, motion8, whose moves run 0.1-0.8 s each after
an exchange): a barrier's first instant says nothing of a whole held move, so each candidate move's swept path (the
centre's path over the whole move, padded by move_error of its wheels' travel) is checked against every other
robot's region (where it stands, or the whole swept path of a move it has been sent and may still be driving) and
the floor; the move sent is the nearest quantised move (drive.nearest_move) the check allows, the stop (a wait)
when it allows none. A pair (or a body and an edge) already inside D may move only so as not to come closer.

Solver: DAQP (a dual active-set solver, dense, exact to its tolerance, with soft constraints), chosen by measurement
over OSQP and quadprog at 16, 64 and 256 robots (docs/control.md, `python -m swarmlight.bench.safety_qp`)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmlight import link as linkmod


@dataclass(frozen=True)
class SafetyConfig:
    radius_m: float                           # a body's radius
    floor: tuple[float, float, float, float]  # x0, y0, x1, y1: the floor's edges in the arena frame, metres
    wheel_max_mps: float                      # the top speed of a wheel
    wheel_base_m: float
    latency_s: float = 0.1                    # camera pose to velocity in effect (exposure, detect, the link)
    lookahead_m: float = 0.05
    gain: float = 3.0                         # 1/s: a pair may close at most gain x (d - D)
    wall_gain: float = 3.0
    pose_error_m: float = 0.002
    unpredicted: float = 0.2                  # the part of the travel over the latency the prediction may miss
    enabled: bool = True                      # False: the filter passes the velocities through (explicit)
    move_error: float = 0.06                  # a quantised move's swept path: the part of its wheels' travel the
                                              #   motors' gain errors may stray (+-3 %), beyond the margin
    jitter_s: float = 0.0                     # how far the latency strays beyond latency_s (a real camera's, measured:
                                              #   swarmlight/velocity.py SeenLag): its travel at top speed is kept too

    @property
    def margin_m(self) -> float:
        """Kept beyond touching, between two bodies and between a body and an edge."""
        return self.pose_error_m + (self.unpredicted * self.latency_s + self.jitter_s) * self.wheel_max_mps

    @property
    def min_distance_m(self) -> float:
        return 2 * self.radius_m + self.margin_m

    @property
    def keep_m(self) -> float:
        """How far inside each edge of the floor a body's centre is kept."""
        return self.radius_m + self.margin_m

    def inside(self, x: float, y: float, slack: float = 0.0) -> bool:
        """A centre at (x, y) is within keep_m of no edge, less SLACK (a body may stand there, or come SLACK near)."""
        keep = self.keep_m - slack
        x0, y0, x1, y1 = self.floor
        return x0 + keep <= x <= x1 - keep and y0 + keep <= y <= y1 - keep

    @classmethod
    def from_config(cls, config: dict, floor: tuple[float, float, float, float], **over) -> "SafetyConfig":
        """The arena's robot type and drive ([arena], [robot_types]), the floor in the arena frame (the caller's:
        the simulated arena's floor_m, or the arena frame's), [safety] for the rest; OVER wins over both."""
        a = config.get("arena", {})
        rt = config.get("robot_types", {}).get(a.get("robot_type", "swarmbot"), {})
        s = dict(config.get("safety", {}))
        kw = {"radius_m": float(rt["body_radius"]) * float(rt["tag_size_m"]),
              "wheel_max_mps": linkmod.MAX_SPEED * float(a["wheel_speed_mps"]),
              "wheel_base_m": float(a["wheel_base_m"]), "floor": tuple(float(v) for v in floor)}
        names = {f for f in cls.__dataclass_fields__}
        kw.update({k: (bool(v) if k == "enabled" else float(v)) for k, v in s.items() if k in names})
        kw.update(over)
        return cls(**kw)


def heading_vectors(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """e (along the heading) and e_perp (90 degrees to its left) of each pose (x, y, heading), (N, 2) each."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.stack([c, s], 1), np.stack([-s, c], 1)


def to_lookahead(poses: np.ndarray, vw: np.ndarray, lookahead_m: float) -> np.ndarray:
    """Unicycle (v, omega) -> the velocity of the look-ahead point: v e + l omega e_perp."""
    e, ep = heading_vectors(poses)
    return vw[:, :1] * e + lookahead_m * vw[:, 1:] * ep


def from_lookahead(poses: np.ndarray, u: np.ndarray, lookahead_m: float) -> np.ndarray:
    """The look-ahead point's velocity -> unicycle (v, omega): the inverse of to_lookahead."""
    e, ep = heading_vectors(poses)
    return np.stack([np.sum(e * u, 1), np.sum(ep * u, 1) / lookahead_m], 1)


def predict(poses: np.ndarray, history: list[tuple[float, np.ndarray]], t_s: float, horizon_s: float) -> np.ndarray:
    """POSES (seen at t_s) moved on to t_s + horizon_s by the unicycle velocities of HISTORY: (from time, (N, 2)),
    each in effect from its time to the next one's (the last one to the end). Exact arcs, as the arena drives."""
    x, y, h = poses[:, 0].copy(), poses[:, 1].copy(), poses[:, 2].copy()
    end = t_s + horizon_s
    for k, (t0, vw) in enumerate(history):
        t1 = history[k + 1][0] if k + 1 < len(history) else end
        a, b = max(t0, t_s), min(t1, end)
        if b <= a:
            continue
        dt, v, w = b - a, vw[:, 0], vw[:, 1]
        turning = np.abs(w) > 1e-9
        ws = np.where(turning, w, 1.0)
        h1 = h + w * dt
        x = x + np.where(turning, v / ws * (np.sin(h1) - np.sin(h)), v * np.cos(h) * dt)
        y = y + np.where(turning, -v / ws * (np.cos(h1) - np.cos(h)), v * np.sin(h) * dt)
        h = h1
    return np.stack([x, y, np.arctan2(np.sin(h), np.cos(h))], 1)


@dataclass
class QP:
    """min 1/2 w'Hw + f'w  s.t.  A w <= b,  -top <= w <= top, over w = each robot's wheel speeds (L0, R0, L1, ...)."""
    H: np.ndarray
    f: np.ndarray
    A: np.ndarray
    b: np.ndarray
    top: float
    soft: np.ndarray          # per row: True for a row that parts a pair (or a body and an edge) inside the margin


def wheel_map(cfg: SafetyConfig) -> np.ndarray:
    """(v, l omega) = M (L, R): the look-ahead point's velocity in the body frame, from the wheel speeds."""
    k = cfg.lookahead_m / cfg.wheel_base_m
    return np.array([[0.5, 0.5], [-k, k]])


def build_qp(cfg: SafetyConfig, poses: np.ndarray, desired: np.ndarray, obstacles: np.ndarray | None = None,
             weights: np.ndarray | None = None) -> QP:
    """The step's QP: the look-ahead velocity nearest DESIRED's, subject to the pairs' and the walls' rows.
    OBSTACLES (M, 2 or 3): bodies of the same radius that stand (robots not ours). WEIGHTS (N): how dearly each
    robot's change counts (a robot holding its place weighs more: the others go round it rather than push it).
    The rows of pairs and walls that cannot bind at any wheel speeds are left out."""
    n = len(poses)
    e = heading_vectors(poses)[0]
    p = poses[:, :2]
    D, top = cfg.min_distance_m, cfg.wheel_max_mps
    M = wheel_map(cfg)
    wt = np.ones(n) if weights is None else np.asarray(weights, float)
    H = np.kron(np.diag(wt), M.T @ M)
    target = np.stack([desired[:, 0], cfg.lookahead_m * desired[:, 1]], 1)      # (v, l omega) wanted
    f = -((target @ M) * wt[:, None]).ravel()
    rows, rhs, soft = [], [], []
    # pairs: d' = n.(e_i v_i - e_j v_j) >= -gain (d - D), n the unit vector from j to i, v = (L + R) / 2
    others = p if obstacles is None or len(obstacles) == 0 else np.vstack([p, np.asarray(obstacles)[:, :2]])
    diff = p[:, None, :] - others[None, :, :]
    d = np.hypot(diff[..., 0], diff[..., 1])
    near = (d < D + 2 * top / cfg.gain) & (np.arange(len(others))[None, :] > np.arange(n)[:, None])
    for i, j in zip(*np.nonzero(near)):
        nij = diff[i, j] / max(d[i, j], 1e-9)
        row = np.zeros(2 * n)
        row[2 * i:2 * i + 2] = -0.5 * (nij @ e[i])
        if j < n:
            row[2 * j:2 * j + 2] = 0.5 * (nij @ e[j])
        _rows(rows, rhs, soft, row, cfg.gain * (d[i, j] - D))
    # walls: the room to each edge, less the radius and the margin, falls at most wall_gain x itself
    x0, y0, x1, y1 = cfg.floor
    keep = cfg.keep_m
    room = np.stack([p[:, 0] - x0, x1 - p[:, 0], p[:, 1] - y0, y1 - p[:, 1]], 1)
    toward = np.stack([-e[:, 0], e[:, 0], -e[:, 1], e[:, 1]], 1)        # the centre's speed to that edge, per v
    for i, k in zip(*np.nonzero(room < keep + top / cfg.wall_gain)):
        row = np.zeros(2 * n)
        row[2 * i:2 * i + 2] = 0.5 * toward[i, k]
        _rows(rows, rhs, soft, row, cfg.wall_gain * (room[i, k] - keep))
    return QP(H, f, np.array(rows).reshape(-1, 2 * n), np.array(rhs), top, np.array(soft, bool))


def _rows(rows: list, rhs: list, soft: list, row: np.ndarray, b: float) -> None:
    """ROW w <= B; inside the margin (B < 0) that row is soft (met when it can be: the pair parts at the gain), and a
    hard row keeps them from coming closer (B = 0: standing still always meets it), so the QP is always feasible and
    noise, quantisation and a push cannot ratchet a pair together over a long jam."""
    rows.append(row)
    rhs.append(max(b, 0.0))
    soft.append(False)
    if b < 0:
        rows.append(row)
        rhs.append(b)
        soft.append(True)


def components(A: np.ndarray, n: int) -> list[np.ndarray]:
    """The robots in groups that no row couples: each group's QP is solved alone (the objective is separable)."""
    parent = list(range(n))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i
    for row in A:
        who = np.unique(np.nonzero(row)[0] // 2)
        for j in who[1:]:
            parent[root(int(j))] = root(int(who[0]))
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(root(i), []).append(i)
    return [np.array(g) for g in groups.values()]


class QPFailed(RuntimeError):
    """The solver gave no solution (it should not: standing still is always one)."""


def solve_qp(qp: QP, solver: str = "daqp", split: bool = True) -> np.ndarray:
    """The QP's solution: whole, or (SPLIT) group by group (`components`)."""
    n = len(qp.f) // 2
    if not split:
        return _solve(qp.H, qp.f, qp.A, qp.b, qp.top, qp.soft, solver)
    w = np.zeros(2 * n)
    for g in components(qp.A, n):
        cols = np.stack([2 * g, 2 * g + 1], 1).ravel()
        rows = np.nonzero(np.any(qp.A[:, cols] != 0, axis=1))[0]
        w[cols] = _solve(qp.H[np.ix_(cols, cols)], qp.f[cols], qp.A[np.ix_(rows, cols)], qp.b[rows], qp.top,
                         qp.soft[rows], solver)
    return w


def _solve(H, f, A, b, top, soft, solver):
    m = len(f)
    if solver == "daqp":
        import daqp
        hi = np.concatenate([np.full(m, top), b])
        lo = np.concatenate([np.full(m, -top), np.full(len(b), -1e30)])
        sense = np.concatenate([np.zeros(m, np.int32), np.where(soft, 8, 0).astype(np.int32)])
        x, _, flag, _ = daqp.solve(H, f, np.ascontiguousarray(A), hi, lo, sense)
        if flag < 1 and soft.any():       # the soft rows (pairs parting inside the margin) out of DAQP's reach
            # (exit -1, infeasible, seen through the emulated hardware): the hard rows alone, always feasible
            return _solve(H, f, A[~soft], b[~soft], top, soft[~soft], solver)
        if flag < 1:                      # 1: solved; 2: solved with a soft row unmet
            raise QPFailed(f"daqp exit flag {flag}")
        return np.asarray(x)
    A, b = A[~soft], b[~soft]             # the comparison solvers (the bench) take the hard rows only
    G = np.vstack([A, np.eye(m), -np.eye(m)])
    h = np.concatenate([b, np.full(2 * m, top)])
    if solver == "quadprog":
        import quadprog
        return quadprog.solve_qp(H, -f, -G.T, -h)[0]
    if solver == "osqp":
        import osqp
        from scipy import sparse
        qp = osqp.OSQP()
        qp.setup(sparse.csc_matrix(np.triu(H)), f, sparse.csc_matrix(G), np.full(len(h), -np.inf), h,
                 verbose=False, eps_abs=1e-6, eps_rel=1e-6, polishing=True)
        r = qp.solve()
        if r.info.status_val not in (1, 2):
            raise QPFailed(f"osqp: {r.info.status}")
        return r.x
    raise ValueError(f"safety: solver {solver!r}: daqp, quadprog or osqp")


def unicycle(cfg: SafetyConfig, w: np.ndarray) -> np.ndarray:
    """Wheel speeds (L0, R0, ...) -> (N, 2) unicycle (v, omega)."""
    lr = w.reshape(-1, 2)
    return np.stack([lr.sum(1) / 2, (lr[:, 1] - lr[:, 0]) / cfg.wheel_base_m], 1)


class SafetyFilter:
    """The filter of one session: step it once a camera frame with the poses seen and the velocities wanted.
    Robots are named by IDS (default: the row numbers), so rows may come and go between steps.

    EFFECT_S (optional, robot -> time): when the velocities decided now take effect for that robot, where the link
    says so (a setpoint stream's frames: swarmlight/velocity.py); the others at t_s + latency_s. Each robot runs
    the latest velocities decided whose time has come (a later decision may take effect before an earlier guess)."""

    def __init__(self, cfg: SafetyConfig, solver: str = "daqp"):
        self.cfg, self.solver = cfg, solver
        # (time in effect, {robot: (v, omega) given then}, {robot: its own time in effect} or None)
        self.history: list[tuple[float, dict, dict | None]] = []

    def ahead(self, t_s: float, poses: np.ndarray, ids=None, effect_s: dict | None = None) -> np.ndarray:
        """POSES seen at t_s, moved on by the velocities given (a robot never given any: stands) to when the next
        velocities take effect (t_s + latency_s, or EFFECT_S's time for that robot)."""
        poses = np.asarray(poses, float).reshape(-1, 3)
        ids = list(range(len(poses))) if ids is None else list(ids)
        if not effect_s and all(e[2] is None for e in self.history):
            hist = [(t, np.array([vw.get(r, (0.0, 0.0)) for r in ids], float).reshape(-1, 2))
                    for t, vw, _ in self.history]
            return predict(poses, hist, t_s, self.cfg.latency_s)
        out = np.empty_like(poses)
        for k, r in enumerate(ids):
            horizon = (effect_s or {}).get(r, t_s + self.cfg.latency_s) - t_s
            out[k] = predict(poses[k:k + 1], self._timeline(r), t_s, max(0.0, horizon))[0]
        return out

    def _timeline(self, r) -> list[tuple[float, np.ndarray]]:
        """Robot R's velocities in time order: at each entry's time the latest decided of those begun runs."""
        starts = sorted(((times or {}).get(r, t), k) for k, (t, _, times) in enumerate(self.history))
        out, current = [], -1
        for t0, k in starts:
            if k > current:
                current = k
                out.append((t0, np.array([self.history[k][1].get(r, (0.0, 0.0))], float)))
        return out

    def step(self, t_s: float, poses: np.ndarray, desired: np.ndarray, ids=None,
             obstacles: np.ndarray | None = None, weights: np.ndarray | None = None,
             effect_s: dict | None = None) -> np.ndarray:
        """POSES (N, 3: x, y, heading) seen at t_s; DESIRED (N, 2: v, omega) to take effect at t_s + latency_s (or
        EFFECT_S's times). Returns the safe (N, 2) (DESIRED itself when the filter is off). OBSTACLES (M, 2 or 3):
        bodies that stand (robots not ours: at their last pose). WEIGHTS: see build_qp."""
        poses, desired = np.asarray(poses, float).reshape(-1, 3), np.asarray(desired, float).reshape(-1, 2)
        ids = list(range(len(poses))) if ids is None else list(ids)
        cfg = self.cfg
        if not cfg.enabled or len(poses) == 0:
            safe = desired.copy()
        else:
            obs = None if obstacles is None or len(obstacles) == 0 else np.atleast_2d(np.asarray(obstacles, float))
            qp = build_qp(cfg, self.ahead(t_s, poses, ids, effect_s), desired, obs, weights)
            safe = unicycle(cfg, solve_qp(qp, self.solver))
        # kept: what is in effect from t_s on (the last entry begun by t_s for every robot, and every later one)
        if all(e[2] is None for e in self.history) and not effect_s:
            first = max([k for k, (t, _, _) in enumerate(self.history) if t <= t_s] or [0])
        else:
            first = max([k for k, (t, _, times) in enumerate(self.history)
                         if max([t, *(times or {}).values()]) <= t_s] or [0])
        self.history = self.history[first:] + [(t_s + cfg.latency_s, {r: tuple(v) for r, v in zip(ids, safe)},
                                                dict(effect_s) if effect_s else None)]
        return safe

    def replace(self, velocities: dict) -> None:
        """The velocities the robots were really sent at the last step (robot -> (v, omega): the link's whole
        levels), in its place in the history, so the prediction moves them on as they drive."""
        if self.history:
            t, vw, times = self.history[-1]
            self.history[-1] = (t, {**vw, **{r: tuple(map(float, x)) for r, x in velocities.items() if r in vw}},
                                times)


# -- quantised moves: the swept path of a whole stop-and-wait move (the mission on motion8) -----------------------

def move_path(pose, left_mps: float, right_mps: float, t_s: float, wheel_base_m: float,
              step_m: float = 0.01) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The centre's path over a move of wheel speeds (left, right) held t_s from POSE (x, y, heading): a polyline
    (K, 2) (one point for a spin on the spot, two for a straight move, an arc sampled every step_m) and the end
    pose. Exact arcs, as services/arena/motion.py drives."""
    x, y, h = (float(v) for v in pose[:3])
    v, w = (left_mps + right_mps) / 2, (right_mps - left_mps) / wheel_base_m
    length = abs(v) * t_s
    if length < 1e-12:
        return np.array([[x, y]]), (x, y, h + w * t_s)
    k = 1 if abs(w) < 1e-12 else max(1, int(np.ceil(length / step_m)))
    ts = np.linspace(0.0, t_s, k + 1)
    if abs(w) < 1e-12:
        xs, ys, hs = x + v * np.cos(h) * ts, y + v * np.sin(h) * ts, np.full_like(ts, h)
    else:
        hs = h + w * ts
        xs, ys = x + v / w * (np.sin(hs) - np.sin(h)), y - v / w * (np.cos(hs) - np.cos(h))
    return np.stack([xs, ys], 1), (float(xs[-1]), float(ys[-1]), float(hs[-1]))


def _seg_point(ax: float, ay: float, bx: float, by: float, px: float, py: float) -> float:
    abx, aby = bx - ax, by - ay
    L = abx * abx + aby * aby
    t = 0.0 if L < 1e-18 else min(1.0, max(0.0, ((px - ax) * abx + (py - ay) * aby) / L))
    return math.hypot(ax + t * abx - px, ay + t * aby - py)


def _seg_seg(a0, a1, b0, b1) -> float:
    """The least distance between segments a0-a1 and b0-b1 (2D): 0 when they cross, else an end to the other."""
    def orient(p, q, r):
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
    d1, d2, d3, d4 = orient(a0, a1, b0), orient(a0, a1, b1), orient(b0, b1, a0), orient(b0, b1, a1)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0
    return min(_seg_point(*a0, *a1, *b0), _seg_point(*a0, *a1, *b1), _seg_point(*b0, *b1, *a0),
               _seg_point(*b0, *b1, *a1))


def path_distance(P, Q) -> float:
    """The least distance between two polylines (K, 2) and (M, 2) (a single point is a polyline)."""
    P = [tuple(map(float, p)) for p in np.asarray(P, float).reshape(-1, 2)]
    Q = [tuple(map(float, q)) for q in np.asarray(Q, float).reshape(-1, 2)]
    Ps = [(P[i], P[min(i + 1, len(P) - 1)]) for i in range(max(1, len(P) - 1))]
    Qs = [(Q[i], Q[min(i + 1, len(Q) - 1)]) for i in range(max(1, len(Q) - 1))]
    return min(_seg_seg(a0, a1, b0, b1) for a0, a1 in Ps for b0, b1 in Qs)


@dataclass(frozen=True)
class Region:
    """Where a robot's centre may be for a while: a polyline (where it stands: one point; a move it may be
    driving: that move's swept path), padded by pad_m."""
    points: np.ndarray
    pad_m: float = 0.0


def within(point, regions: list[Region], distance: float) -> list[Region]:
    """The regions whose padded polyline comes nearer POINT than DISTANCE: path_distance(point, o.points) - o.pad_m
    < distance, exactly; the distance to each one's box (never more than to its points) first, in one pass, so
    that only the near ones are measured (1,024 robots: 7 M path_distance calls in 2 s of a run, 60 % of its time)."""
    if not regions:
        return []
    x, y = float(point[0]), float(point[1])
    pts = [np.asarray(o.points, float).reshape(-1, 2) for o in regions]
    first = np.cumsum([0] + [len(q) for q in pts[:-1]])
    allp = np.concatenate(pts)
    lo, hi = np.minimum.reduceat(allp, first, axis=0), np.maximum.reduceat(allp, first, axis=0)
    pad = np.array([o.pad_m for o in regions])
    dx = np.maximum(np.maximum(lo[:, 0] - x, x - hi[:, 0]), 0.0)
    dy = np.maximum(np.maximum(lo[:, 1] - y, y - hi[:, 1]), 0.0)
    near = np.flatnonzero(np.hypot(dx, dy) - pad < distance)
    start = np.array([x, y])
    return [regions[i] for i in near if path_distance(start, regions[i].points) - regions[i].pad_m < distance]


class MoveFilter:
    """The safety filter for quantised moves (stop-and-wait: a (left, right, duration) move at a time a robot).
    `safe` gives the nearest quantised move to the one wanted whose whole swept path keeps the robot D (two bodies
    and the margin) from every other robot's region and radius + margin inside the floor, or the stop (a wait).
    Pure: a function of its arguments."""

    def __init__(self, cfg: SafetyConfig, wheel_speed_mps: float):
        self.cfg, self.unit = cfg, float(wheel_speed_mps)

    def region(self, pose, move, start_pad: float = 0.0,
               heading_error: float = 0.0) -> tuple[Region, tuple[float, float, float]]:
        """MOVE (left, right, duration_ms in the link's units) from POSE: its swept Region and its end pose.
        START_PAD, HEADING_ERROR (rad): how far off POSE may be (a pose predicted at the end of a move still
        driven, motion8crc's overlap: that move's error and its turn's)."""
        left, right, ms = move
        t = ms / 1000.0
        pts, end = move_path(pose, left * self.unit, right * self.unit, t, self.cfg.wheel_base_m)
        travel = max(abs(left), abs(right)) * self.unit * t if (left or right) else 0.0
        return Region(pts, start_pad + (self.cfg.move_error + heading_error) * travel), end

    def clear(self, pose, move, others, start_pad: float = 0.0, heading_error: float = 0.0) -> bool:
        """Whether MOVE from POSE keeps clear of OTHERS (Regions) and the floor over its whole path: its path
        padded by its error keeps D from each (the radius and the margin from each edge); where it starts nearer
        (the arena's start, a push), its path may not come nearer and its end, with its error, not either. A spin
        on the spot may drift nearer (the motors' gain errors) while it keeps two radii and the pose error: the
        margin beyond that is for a translation's unpredicted travel, which a spin has not."""
        cfg = self.cfg
        reg, end = self.region(pose, move, start_pad, heading_error)
        start, end = np.asarray(pose[:2], float), np.asarray(end[:2], float)
        D, pad = cfg.min_distance_m, reg.pad_m
        spin = len(reg.points) == 1     # a spin on the spot: its path the start alone, its drift its pad
        for o in others:
            d0 = path_distance(start, o.points) - o.pad_m
            d = path_distance(reg.points, o.points) - o.pad_m
            if spin and path_distance(end, o.points) - o.pad_m - pad >= 2 * cfg.radius_m + cfg.pose_error_m:
                continue    # its drift keeps the bodies apart by the camera's error (as at an edge, below): a robot
                # ringed by others just inside D could turn no way and waited a minute (robot 23, 256 robots)
            if d0 >= D:
                if d - pad < D - 1e-9:
                    return False
            elif d < d0 - 1e-9 or path_distance(end, o.points) - o.pad_m - pad < d0 - 1e-9:
                return False
        x0, y0, x1, y1 = cfg.floor
        keep = cfg.keep_m

        def room(p):
            p = np.asarray(p, float).reshape(-1, 2)
            return float(np.min(np.stack([p[:, 0] - x0, x1 - p[:, 0], p[:, 1] - y0, y1 - p[:, 1]], 1)))
        r0, r = room(start), room(reg.points)
        if r0 >= keep:
            return r - pad >= keep - 1e-9
        if r >= r0 - 1e-9 and room(end) - pad >= r0 - 1e-9:
            return True
        # a spin inside the margin (its path the start alone): allowed while its drift keeps the body on the floor
        # within the pose error, or drifts no more than the pose error itself (the camera cannot place the start
        # closer: a robot pressed along an edge, seen 4 mm over it, could never turn away from it and waited forever)
        return len(reg.points) == 1 and (pad <= cfg.pose_error_m or room(end) - pad >= cfg.radius_m - cfg.pose_error_m)

    def safe(self, pose, move, others, drive, start_pad: float = 0.0,
             heading_error: float = 0.0) -> tuple[int, int, int]:
        """The move to send for MOVE wanted from POSE: MOVE itself when clear (or the filter is off), else the
        nearest quantised move (drive.nearest_move: by the look-ahead point's pose change) that is, else the stop."""
        if not self.cfg.enabled:
            return tuple(move)
        # only the regions a move could reach matter (the longest move's travel and its error)
        reach = linkmod.MAX_SPEED * self.unit * max(linkmod.DURATIONS_MS) / 1000 * (1 + self.cfg.move_error)
        others = within(pose[:2], others, self.cfg.min_distance_m + reach + 1e-6)
        if self.clear(pose, move, others, start_pad, heading_error):
            return tuple(move)
        from swarmlight.drive import nearest_move
        left, right, ms = move
        v, w = drive.unicycle(left * self.unit, right * self.unit)
        seen: dict = {}

        def allowed(m):
            # a straight move or a spin's path and error depend on its direction and its wheels' travel only
            key = (m[0] > 0, m[1] > 0, abs(m[0]) * m[2]) if abs(m[0]) == abs(m[1]) else tuple(m)
            if key not in seen:
                seen[key] = self.clear(pose, m, others, start_pad, heading_error)
            return seen[key]
        return nearest_move(drive, v, w, ms / 1000.0, self.cfg.lookahead_m, allowed=allowed)
