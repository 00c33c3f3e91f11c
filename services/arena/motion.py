"""Robot bodies on the floor: placement without overlap, differential drive, collisions, floor bounds."""
from __future__ import annotations

import math

import numpy as np


def place(n: int, width: float, height: float, radius: float, rng: np.random.Generator, keep_out=None):
    """n non-overlapping discs of `radius` inside the floor: at random (rejection sampling), or, on a crowded
    floor, on randomly chosen sites of a jittered hexagonal grid; none within `keep_out` ((x, y, r): a disc no
    body may overlap, e.g. the charging zone) if given. Returns x, y, heading."""
    def clear(x, y):
        return keep_out is None or (x - keep_out[0]) ** 2 + (y - keep_out[1]) ** 2 >= (keep_out[2] + radius) ** 2
    if n == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    gap = 0.25 * radius
    xs: list[float] = []
    ys: list[float] = []
    for _ in range(n):
        for _ in range(2000):
            x = rng.uniform(radius, width - radius)
            y = rng.uniform(radius, height - radius)
            if clear(x, y) and all((x - a) ** 2 + (y - b) ** 2 >= (2 * radius + gap) ** 2 for a, b in zip(xs, ys)):
                xs.append(x)
                ys.append(y)
                break
        else:
            break
    if len(xs) < n:
        step = 2 * radius + gap
        sites = [(x, y) for j, y in enumerate(np.arange(radius, height - radius + 1e-9, step * math.sqrt(3) / 2))
                 for x in np.arange(radius + (step / 2 if j % 2 else 0), width - radius + 1e-9, step)
                 if clear(x, y)]
        if len(sites) < n:
            raise ValueError(f"arena: cannot place {n} robots of body radius {radius:.3f} m on a "
                             f"{width:.2f} x {height:.2f} m floor (room for {len(sites)}); make the floor larger")
        pick = rng.choice(len(sites), n, replace=False)
        jit = rng.uniform(-gap / 2.5, gap / 2.5, (n, 2))
        pos = np.array([sites[i] for i in pick]) + jit
        xs, ys = list(np.clip(pos[:, 0], radius, width - radius)), list(np.clip(pos[:, 1], radius, height - radius))
    return np.array(xs), np.array(ys), rng.uniform(-math.pi, math.pi, n)


def drive(x, y, h, v_left, v_right, wheel_base: float, dt: float):
    """Exact differential-drive motion over dt with constant wheel speeds (m/s). Returns new x, y, heading."""
    v = 0.5 * (v_left + v_right)
    w = (v_right - v_left) / wheel_base
    turning = np.abs(w) > 1e-12
    ws = np.where(turning, w, 1.0)
    h1 = h + w * dt
    dx = np.where(turning, v / ws * (np.sin(h1) - np.sin(h)), v * np.cos(h) * dt)
    dy = np.where(turning, -v / ws * (np.cos(h1) - np.cos(h)), v * np.sin(h) * dt)
    return x + dx, y + dy, np.arctan2(np.sin(h1), np.cos(h1))


def separate(x, y, radius: float, iterations: int = 3):
    """Push overlapping bodies apart (each moves half the overlap along the line of centres)."""
    n = len(x)
    if n < 2:
        return x, y
    for _ in range(iterations):
        dx = x[:, None] - x[None, :]
        dy = y[:, None] - y[None, :]
        d = np.hypot(dx, dy)
        np.fill_diagonal(d, np.inf)
        over = 2 * radius - d
        if not np.any(over > 0):
            break
        over = np.clip(over, 0, None)
        dd = np.where(d > 1e-12, d, 1.0)
        x = x + 0.5 * np.sum(over * dx / dd, axis=1)
        y = y + 0.5 * np.sum(over * dy / dd, axis=1)
    return x, y


def touching(x, y, radius: float) -> set[tuple[int, int]]:
    """Pairs (i < j) of robots whose bodies overlap: a collision (separate() then pushes them apart)."""
    if len(x) < 2:
        return set()
    d = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    i, j = np.nonzero(np.triu(d < 2 * radius, 1))
    return {(int(a), int(b)) for a, b in zip(i, j)}


def outside(x, y, width: float, height: float, radius: float) -> set[int]:
    """Robots whose body reaches past the floor's edge (keep_inside() then puts them back)."""
    out = (x < radius) | (x > width - radius) | (y < radius) | (y > height - radius)
    return {int(i) for i in np.nonzero(out)[0]}


def keep_inside(x, y, width: float, height: float, radius: float):
    return np.clip(x, radius, width - radius), np.clip(y, radius, height - radius)
