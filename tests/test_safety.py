"""The safety filter (swarmlight/safety.py): robots driven at each other and at the walls on the arena's own motion
model (services/arena/motion.py) never touch and never leave the floor with it, and do without it."""
import math

import numpy as np
import pytest

from services.arena import motion
from swarmlight import config as configmod
from swarmlight.safety import SafetyConfig, SafetyFilter, build_qp, predict, solve_qp, unicycle

FLOOR = (0.0, 0.0, 1.2, 0.9)
DT = 1 / 30


def cfg(**over):
    return SafetyConfig.from_config(configmod.load(), FLOOR, **over)


def run(filt: SafetyFilter | None, poses, want, steps, latency_s=0.0):
    """Closed loop at 30 Hz: the filter sees the poses of latency_s ago; its velocities act at once on the robots
    (so the loop's delay is the camera's, latency_s). Returns the least centre distance and edge room seen."""
    c = filt.cfg if filt else cfg()
    lag = max(0, round(latency_s / DT))
    seen = [poses.copy()] * (lag + 1)
    least_d, least_edge = math.inf, math.inf
    for k in range(steps):
        vw = want(poses)
        if filt is not None:
            vw = filt.step(k * DT - latency_s, seen[0], vw)
        left = vw[:, 0] - vw[:, 1] * c.wheel_base_m / 2
        right = vw[:, 0] + vw[:, 1] * c.wheel_base_m / 2
        x, y, h = motion.drive(poses[:, 0], poses[:, 1], poses[:, 2], left, right, c.wheel_base_m, DT)
        poses = np.stack([x, y, h], 1)
        seen = seen[1:] + [poses.copy()]
        d = np.hypot(x[:, None] - x[None], y[:, None] - y[None]) + np.diag(np.full(len(x), np.inf))
        least_d = min(least_d, d.min())
        least_edge = min(least_edge, (x - FLOOR[0]).min(), (FLOOR[2] - x).min(), (y - FLOOR[1]).min(),
                         (FLOOR[3] - y).min())
    return least_d, least_edge, poses


def full_ahead(poses):
    return np.tile([0.14, 0.0], (len(poses), 1))


def test_config_from_the_arena():
    c = cfg()
    assert c.radius_m == pytest.approx(0.096)       # 2.4 tag sides of 4 cm
    assert c.wheel_max_mps == pytest.approx(0.14) and c.wheel_base_m == pytest.approx(0.15)
    assert c.enabled
    assert cfg(latency_s=0.4).margin_m > cfg(latency_s=0.1).margin_m      # the margin grows with latency


@pytest.mark.parametrize("latency_s", [0.0, 0.1, 0.3])
def test_head_on_pair_never_touches(latency_s):
    poses = np.array([[0.3, 0.45, 0.0], [0.9, 0.45, math.pi]])
    f = SafetyFilter(cfg(latency_s=latency_s))
    d, _, _ = run(f, poses, full_ahead, 150, latency_s)
    assert 2 * f.cfg.radius_m < d, d
    d_off, _, _ = run(None, poses, full_ahead, 150)
    assert d_off < 2 * f.cfg.radius_m             # the same drive without the filter collides


@pytest.mark.parametrize("latency_s", [0.0, 0.2])
def test_crowd_to_the_centre_and_walls(latency_s):
    """16 robots at random, each driving full ahead whatever its heading: no pair touches, none leaves the floor."""
    c = cfg(latency_s=latency_s)
    x, y, h = motion.place(12, 1.2, 0.9, c.radius_m, np.random.default_rng(4))
    f = SafetyFilter(c)
    d, edge, _ = run(f, np.stack([x, y, h], 1), full_ahead, 200, latency_s)
    assert d > 2 * c.radius_m and edge > c.radius_m, (d, edge)


def test_disabled_is_explicit_and_passes_through():
    f = SafetyFilter(cfg(enabled=False))
    poses = np.array([[0.3, 0.45, 0.0], [0.4, 0.45, math.pi]])
    want = full_ahead(poses)
    assert np.array_equal(f.step(0.0, poses, want), want)


def test_far_apart_velocities_pass_unchanged():
    c = cfg(latency_s=0.0)
    poses = np.array([[0.3, 0.3, 0.0], [0.9, 0.6, 1.0]])
    want = np.array([[0.05, 0.3], [0.02, -0.4]])
    assert np.allclose(SafetyFilter(c).step(0.0, poses, want), want, atol=1e-9)


def test_standing_still_is_always_feasible():
    """Robots already inside the margin, even overlapping: the filter answers, and they do not come closer."""
    c = cfg(latency_s=0.0)
    poses = np.array([[0.5, 0.45, 0.0], [0.65, 0.45, math.pi], [0.58, 0.55, -math.pi / 2]])
    safe = unicycle(c, solve_qp(build_qp(c, poses, full_ahead(poses))))
    e = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], 1)
    for i in range(3):
        for j in range(i + 1, 3):
            n = (poses[i, :2] - poses[j, :2]) / np.linalg.norm(poses[i, :2] - poses[j, :2])
            assert n @ (e[i] * safe[i, 0] - e[j] * safe[j, 0]) >= -1e-9


def test_obstacles_that_stand_are_kept_clear():
    c = cfg(latency_s=0.0)
    obstacle = np.array([[0.7, 0.45]])
    f = SafetyFilter(c)
    poses = np.array([[0.3, 0.45, 0.0]])
    for k in range(150):
        vw = f.step(k * DT, poses, full_ahead(poses), obstacles=obstacle)
        x, y, h = motion.drive(poses[:, 0], poses[:, 1], poses[:, 2], vw[:, 0], vw[:, 0], c.wheel_base_m, DT)
        poses = np.stack([x, y, h], 1)
    assert 0.7 - poses[0, 0] > 2 * c.radius_m
    assert 0.7 - poses[0, 0] < 2 * c.radius_m + c.margin_m + 0.01       # and it got close: not a frozen robot


def test_prediction_follows_the_arena_motion():
    poses = np.array([[0.5, 0.5, 0.3]])
    vw = np.array([[0.1, 0.8]])
    ahead = predict(poses, [(0.0, vw)], 0.0, 0.5)
    left, right = 0.1 - 0.8 * 0.075, 0.1 + 0.8 * 0.075
    x, y, h = motion.drive(poses[:, 0], poses[:, 1], poses[:, 2], np.array([left]), np.array([right]), 0.15, 0.5)
    assert np.allclose(ahead[0], [x[0], y[0], h[0]])


def test_the_regions_within_a_distance_are_exactly_those_path_distance_puts_there():
    import numpy as np
    from swarmlight.safety import Region, path_distance, within
    rng = np.random.default_rng(4)
    regions = [Region(rng.uniform(0, 2, (int(rng.integers(1, 6)), 2)), float(rng.uniform(0, 0.05)))
               for _ in range(400)]
    for p in rng.uniform(0, 2, (20, 2)):
        for d in (0.05, 0.3, 1.0):
            want = [o for o in regions if path_distance(p, o.points) - o.pad_m < d]
            assert within(p, regions, d) == want
