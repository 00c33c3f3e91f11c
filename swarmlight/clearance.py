"""Clearance metrics over poses, pure: per robot the least centre distance to any other robot (a collision below
the robots' diameter) and from its centre to the floor's nearest edge (off the floor below its radius); a session's
least of each, and its collisions and edge violations counted as episodes (a pair that touches for 10 frames is one
collision; it counts again only after it parted). On the simulated arena the truth's poses give the real figures;
the camera's poses give what an application can know."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def least_distances(poses: dict, floor: tuple[float, float, float, float]) -> dict[int, tuple[float, float]]:
    """robot -> (least centre distance to another robot (inf alone), centre distance to the nearest floor edge).
    POSES: robot -> (x, y, ...) in metres; FLOOR: x0, y0, x1, y1."""
    ids = sorted(poses)
    if not ids:
        return {}
    xy = np.array([[float(poses[r][0]), float(poses[r][1])] for r in ids])
    d = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    np.fill_diagonal(d, np.inf)
    x0, y0, x1, y1 = floor
    edge = np.min(np.stack([xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]], 1), 1)
    return {r: (float(d[k].min()), float(edge[k])) for k, r in enumerate(ids)}


def touching(poses: dict, radius: float) -> set[tuple[int, int]]:
    """Pairs (a < b) whose bodies overlap: centres nearer than the diameter."""
    ids = sorted(poses)
    return {(a, b) for i, a in enumerate(ids) for b in ids[i + 1:]
            if np.hypot(poses[a][0] - poses[b][0], poses[a][1] - poses[b][1]) < 2 * radius}


def off_floor(poses: dict, floor: tuple[float, float, float, float], radius: float) -> set[int]:
    """Robots whose body reaches past an edge."""
    return {r for r, (_, edge) in least_distances(poses, floor).items() if edge < radius}


def from_truth(msg: dict) -> tuple[dict, set, set]:
    """The simulated arena's truth message (swarm/arena/truth) as SessionClearance.add takes it: the poses, the pairs
    that touched and the robots past an edge since the last one (its physics' own)."""
    return ({int(b["id"]): (b["x_m"], b["y_m"]) for b in msg.get("robots", []) if "x_m" in b},
            {tuple(sorted(map(int, p))) for p in msg.get("collisions", [])}, set(map(int, msg.get("off_floor", []))))


def for_truth(msg: dict, radius_m: float | None = None) -> "SessionClearance | None":
    """A session's clearance by the truth, its floor and body radius from the truth's first message (RADIUS_M for
    a recording from before the truth named it); None when the message names no floor or no radius is known."""
    r = msg.get("body_radius_m", radius_m)
    if r is None or not msg.get("floor_m"):
        return None
    w, h = msg["floor_m"]
    return SessionClearance((0.0, 0.0, float(w), float(h)), float(r))


@dataclass
class SessionClearance:
    """The least distances and the episodes of a session, folded over its poses (`add`, one pose set a frame)."""
    floor: tuple[float, float, float, float]
    radius: float
    robot_m: dict[int, float] = field(default_factory=dict)
    edge_m: dict[int, float] = field(default_factory=dict)
    collisions: int = 0
    edge_violations: int = 0
    _touching: set = field(default_factory=set)
    _off: set = field(default_factory=set)

    def add(self, poses: dict, contacts: set | None = None, outside: set | None = None) -> None:
        """CONTACTS, OUTSIDE: the pairs (a < b) that touched and the robots past an edge since the last frame, where
        a physics knows them (the simulated arena's truth: it pushes bodies apart within a step, so its poses alone
        would show few); else both are read off the poses."""
        for r, (dr, de) in least_distances(poses, self.floor).items():
            self.robot_m[r] = min(self.robot_m.get(r, np.inf), dr)
            self.edge_m[r] = min(self.edge_m.get(r, np.inf), de)
        now = touching(poses, self.radius) if contacts is None else contacts
        off = off_floor(poses, self.floor, self.radius) if outside is None else outside
        self.collisions += len(now - self._touching)
        self.edge_violations += len(off - self._off)
        self._touching, self._off = now, off

    def summary(self) -> dict:
        """The figures for a session's summary: the least over all robots, and each robot's."""
        return {"least_robot_distance_m": finite(min(self.robot_m.values(), default=np.inf)),
                "least_edge_distance_m": finite(min(self.edge_m.values(), default=np.inf)),
                "diameter_m": 2 * self.radius, "collisions": self.collisions,
                "edge_violations": self.edge_violations,
                "robots": {str(r): {"robot_m": finite(self.robot_m[r]), "edge_m": finite(self.edge_m[r])}
                           for r in sorted(self.robot_m)}}


def finite(v: float) -> float | None:
    """inf (a robot alone) as None: JSON has no infinity."""
    return None if not np.isfinite(v) else float(v)
