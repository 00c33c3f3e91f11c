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

import cv2
import numpy as np

CELL_M = 0.02


def clearance(xs: np.ndarray, ys: np.ndarray, regions: list) -> np.ndarray:
    """The distance from each point (xs, ys) to the nearest of the regions' segments ((x, y), (x, y))."""
    if not regions:
        return np.full(np.shape(xs), np.inf)
    seg = np.asarray(regions, float).reshape(len(regions), 4)
    ax, ay, bx, by = (seg[:, k].reshape((-1,) + (1,) * np.ndim(xs)) for k in range(4))
    ex, ey = xs - ax, ys - ay
    dx, dy = bx - ax, by - ay
    L = dx * dx + dy * dy
    if L.any():             # segments (else points, the robots where they stand: the planner's every ask)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(L == 0, 0.0, np.clip((ex * dx + ey * dy) / np.where(L == 0, 1.0, L), 0.0, 1.0))
        ex, ey = ex - t * dx, ey - t * dy
    return np.sqrt((ex * ex + ey * ey).min(axis=0))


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
    # a move is to a free neighbour, a diagonal one only past two free cells: what A* can reach is the 4-connected
    # part of the free cells. Most asks have no path (a goal walled in by robots, asked again every replan_s):
    # told here, in C, instead of by a search of every cell that can be reached
    _, part = cv2.connectedComponents(free.view(np.uint8), connectivity=4)
    if part[s] != part[g]:
        return None
    # A* over flat indices of the grid with a blocked border (no bounds checks): the index orders cells as (i, j)
    # tuples do, so ties break as they would over tuples
    W = ny + 2
    pad = np.zeros((nx + 2, W), bool)
    pad[1:-1, 1:-1] = free
    ok = pad.ravel().tolist()
    dx, dy = (x1 - x0) / nx, (y1 - y0) / ny
    steps = [(i * W + j, i * W, j, math.hypot(i * dx, j * dy)) for i in (-1, 0, 1) for j in (-1, 0, 1) if i or j]
    start, end = (s[0] + 1) * W + s[1] + 1, (g[0] + 1) * W + g[1] + 1
    gi, gj = divmod(end, W)
    inf = math.inf
    best = [inf] * len(ok)
    came = [-1] * len(ok)
    best[start] = 0.0
    todo = [(0.0, 0.0, start)]
    pop, push, hypot = heapq.heappop, heapq.heappush, math.hypot
    while todo:
        _, d, c = pop(todo)
        if c == end:
            break
        if d > best[c]:
            continue
        for k, ki, kj, w in steps:
            n = c + k
            if not ok[n]:
                continue
            if ki and kj and not (ok[c + ki] and ok[c + kj]):
                continue                  # no corner cutting between two blocked cells
            nd = d + w
            if nd < best[n]:
                best[n], came[n] = nd, c
                ni, nj = divmod(n, W)
                push(todo, (nd + hypot((gi - ni) * dx, (gj - nj) * dy), nd, n))
    if best[end] == inf:
        return None
    path = [end]
    while path[-1] != start:
        path.append(came[path[-1]])
    path = [divmod(c, W) for c in path]
    path = [(i - 1, j - 1) for i, j in path]
    pts = [(float(cx[i]), float(cy[j])) for i, j in reversed(path)]
    return [tuple(here)] + pts[1:-1] + [tuple(goal)]
