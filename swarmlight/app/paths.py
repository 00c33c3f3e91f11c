"""A way round the other robots: the shortest path on a grid over the floor (pure, no clock).

The go-to planner (control.py) drives straight at the goal while that is clear. When it is not, the robot that
only tries directions around the goal's bearing can be caught: a goal beside a robot that stands, where the
straight line passes nearer to it than the goal is, or a way out that starts away from the goal. Then it asks
for a path: A* over cells of the floor whose centre keeps a body plus the margin from every other robot's
region (the capsules of control.py) and from the walls, the goal's neighbourhood with the smaller margin the
planner keeps there. The robot heads for the farthest point of that path it can reach in one straight move.
"""
from __future__ import annotations

import heapq
import math

import numpy as np

CELL_M = 0.02


def clearance(xs: np.ndarray, ys: np.ndarray, regions: list) -> np.ndarray:
    """The distance from each point (xs, ys) to the nearest of the regions' segments ((x, y), (x, y))."""
    out = np.full(xs.shape, np.inf)
    for (ax, ay), (bx, by) in regions:
        dx, dy = bx - ax, by - ay
        L = dx * dx + dy * dy
        t = np.zeros(xs.shape) if L == 0 else np.clip(((xs - ax) * dx + (ys - ay) * dy) / L, 0.0, 1.0)
        out = np.minimum(out, np.hypot(xs - ax - t * dx, ys - ay - t * dy))
    return out


def find_path(here, goal, regions: list, floor, wall_m: float, need_m: float, need_close_m: float,
              close_m: float, cell_m: float = CELL_M) -> list[tuple[float, float]] | None:
    """Waypoints (floor m) from HERE to GOAL through cells that keep need_m from every region (need_close_m
    within close_m of the goal) and wall_m from the floor's edges; None when there is no such path. The cells
    the robot stands in and the goal's are free whatever their clearance (it may stand nearer than the margin)."""
    x0, y0, x1, y1 = floor
    nx, ny = max(2, int((x1 - x0) / cell_m)), max(2, int((y1 - y0) / cell_m))
    cx, cy = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx, y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    X, Y = np.meshgrid(cx, cy, indexing="ij")
    clear = clearance(X, Y, regions)
    need = np.where(np.hypot(X - goal[0], Y - goal[1]) < close_m, need_close_m, need_m)
    free = (clear >= need) & (X >= x0 + wall_m) & (X <= x1 - wall_m) & (Y >= y0 + wall_m) & (Y <= y1 - wall_m)

    def cell(p):
        return (min(nx - 1, max(0, int((p[0] - x0) / (x1 - x0) * nx))),
                min(ny - 1, max(0, int((p[1] - y0) / (y1 - y0) * ny))))
    s, g = cell(here), cell(goal)
    free[s] = free[g] = True
    dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
    steps = [(i, j, math.hypot(i * dx, j * dy)) for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j]
    best = {s: 0.0}
    came: dict = {}
    todo = [(0.0, 0.0, s)]
    while todo:
        _, d, c = heapq.heappop(todo)
        if c == g:
            break
        if d > best.get(c, math.inf):
            continue
        for i, j, w in steps:
            n = (c[0] + i, c[1] + j)
            if not (0 <= n[0] < nx and 0 <= n[1] < ny) or not free[n]:
                continue
            if i and j and not (free[c[0] + i, c[1]] and free[c[0], c[1] + j]):
                continue                  # no corner cutting between two blocked cells
            nd = d + w
            if nd < best.get(n, math.inf):
                best[n], came[n] = nd, c
                heapq.heappush(todo, (nd + math.hypot((g[0] - n[0]) * dx, (g[1] - n[1]) * dy), nd, n))
    if g not in best:
        return None
    path = [g]
    while path[-1] != s:
        path.append(came[path[-1]])
    pts = [(float(cx[i]), float(cy[j])) for i, j in reversed(path)]
    return [tuple(here)] + pts[1:-1] + [tuple(goal)]
