"""Goals before they are driven to (swarmlight/app/goals.py): the assignment, and every goal that cannot be reached
said at once with its named reason; and the steering core's own contract (swarmlight/app/steer.py)."""
import itertools
import math

import numpy as np
import pytest

from swarmlight import config as configmod
from swarmlight.app import goals
from swarmlight.app.errors import GoalError, GoalTaken, GoalUnreachable, GoalWalledIn
from swarmlight.app.steer import Steering
from swarmlight.app.steer_sim import Sim, SimConfig
from swarmlight.safety import SafetyConfig, SafetyFilter

FLOOR = (0.0, 0.0, 1.2, 0.9)
CFG = SafetyConfig.from_config(configmod.load(), FLOOR, latency_s=0.1)


def test_assignment_is_the_least_total_squared_distance():
    rng = np.random.default_rng(1)
    for _ in range(20):
        poses = {r: tuple(rng.uniform(0, 1, 2)) for r in range(5)}
        places = [tuple(p) for p in rng.uniform(0, 1, (6, 2))]
        got = goals.assign(list(poses), places, poses)
        cost = sum(math.dist(poses[r], got[r]) ** 2 for r in poses)
        best = min(sum(math.dist(poses[r], places[p[r]]) ** 2 for r in poses)
                   for p in itertools.permutations(range(6), 5))
        assert len(set(got.values())) == 5 and cost == pytest.approx(best)
    with pytest.raises(ValueError):
        goals.assign([0, 1], [(0.5, 0.5)], {0: (0, 0), 1: (1, 1)})


def test_off_the_floor_and_places_too_near_are_refused_at_once():
    with pytest.raises(GoalUnreachable, match="off the floor"):
        goals.check({0: (0.05, 0.45)}, {0: (0.6, 0.45)}, {}, CFG)
    with pytest.raises(GoalUnreachable, match="0.150 m apart"):
        goals.check({0: (0.5, 0.45), 1: (0.65, 0.45)}, {0: (0.3, 0.3), 1: (0.9, 0.6)}, {}, CFG)


def test_a_robot_that_will_not_move_on_the_goal_is_named():
    """The README's `goto 3 0.5 0.4` with robot 2 standing 0.145 m from it: said at once, not a timeout."""
    with pytest.raises(GoalTaken, match="robot 2 stands 0.145 m"):
        goals.check({3: (0.5, 0.4)}, {3: (0.9, 0.7)}, {2: (0.645, 0.4, 0.0)}, CFG)


def test_an_idle_robot_of_ours_on_the_goal_is_sent_aside():
    aside = goals.check({3: (0.5, 0.4)}, {3: (0.9, 0.7)}, {2: (0.645, 0.4, 0.0)}, CFG, movable={2})
    spot = aside[2]
    assert math.dist(spot, (0.5, 0.4)) >= CFG.min_distance_m and math.dist(spot, (0.9, 0.7)) >= CFG.min_distance_m
    keep = CFG.radius_m + CFG.margin_m
    assert keep <= spot[0] <= 1.2 - keep and keep <= spot[1] <= 0.9 - keep


def test_a_goal_walled_in_is_named():
    big = SafetyConfig.from_config(configmod.load(), (0.0, 0.0, 1.6, 1.2))
    ring = {10 + k: (0.8 + 0.21 * math.cos(a), 0.6 + 0.21 * math.sin(a), 0.0)
            for k, a in enumerate(np.arange(8) * math.pi / 4)}
    with pytest.raises(GoalWalledIn, match="no way for a body"):
        goals.check({0: (0.8, 0.6)}, {0: (0.15, 0.15)}, ring, big)
    del ring[10], ring[11], ring[12]             # a gap a body fits through
    goals.check({0: (0.8, 0.6)}, {0: (0.15, 0.15)}, ring, big)


def test_a_robot_with_a_goal_is_not_given_another():
    s = Steering(SafetyFilter(CFG))
    s.add({0: (0.5, 0.5)}, 0.02, "a", {0: (0.2, 0.2, 0.0)}, {})
    with pytest.raises(GoalError, match="has a goal already"):
        s.add({0: (0.7, 0.5)}, 0.02, "b", {0: (0.2, 0.2, 0.0)}, {})


def test_a_goal_called_off_stops_its_robot():
    """A goal cancelled (a request's timeout) is told (0, 0) at the next step, once: it drove on at its last
    setpoint before, outside the filter (robot 4 of 200 goals, seed 3, crossed the edge and hit robot 7)."""
    sim = Sim(1, FLOOR, SimConfig(), 3, np.array([[0.3, 0.45, 0.0]]))
    seen = sim.seen()
    sim.steering.add({0: (0.9, 0.45)}, 0.02, "g", {0: seen[0]}, {})
    for _ in range(30):
        sim.frame()
    assert sim.pose[0, 0] > 0.35                             # under way
    sim.steering.cancel("g")
    assert sim.steering.halt == {0}
    sim.frame()
    assert sim.steering.halt == set() and sim.steering.step(sim.t, sim.seen(), {}) == ({}, [])    # told once
    for _ in range(10):                                              # the stop's latency
        sim.frame()
    x = sim.pose[0, 0]
    for _ in range(30):
        sim.frame()
    assert abs(sim.pose[0, 0] - x) < 1e-6                    # stopped


def _near_the_edge_with_the_margin_grown(grown_for_s: float) -> tuple:
    """One robot driving to a place 4 mm inside the filter's keep of the right edge; the filter's margin then grown
    by a latency spread of 0.2 s (2.8 cm at top speed) for GROWN_FOR_S. Returns (sim, goal, the goal's end)."""
    from dataclasses import replace
    sim = Sim(1, FLOOR, SimConfig(), 3, np.array([[0.4, 0.45, 0.0]]))
    keep = sim.safety_cfg.radius_m + sim.safety_cfg.margin_m
    goal = (FLOOR[2] - keep - 0.004, 0.45)
    seen = sim.seen()
    sim.steering.add({0: goal}, 0.02, "g", {0: seen[0]}, {})
    f = sim.steering.safety
    before, f.cfg = f.cfg, replace(f.cfg, jitter_s=0.2)
    assert sim.steering._off_floor(goal, 0.01) is not None and sim.steering._off_floor(goal, 0.03) is None
    for k in range(30 * 30):
        if k == round(30 * grown_for_s):
            f.cfg = before
        ended = [e for e in sim.frame() if e.group == "g"]
        if ended:
            return sim, goal, ended[0]
    return sim, goal, None


def test_a_place_the_grown_margin_puts_off_the_floor_is_said_at_once():
    """A place near an edge, accepted at the start, comes to lie where the filter lets no body stand (its margin grew
    with the latency measured: the emulated hardware at 60 Hz, a robot 1.7 cm from its place for 30 s, GoalStalled):
    said as GoalUnreachable once it has lain there, and the robot made no progress, for off_s (10 s: a margin grown
    by a few late frames goes back sooner), naming the keep."""
    sim, _, end = _near_the_edge_with_the_margin_grown(60.0)
    assert end is not None and isinstance(end.error, GoalUnreachable), end
    assert "is off the floor for a body now: the filter keeps centres" in str(end.error)
    assert 10 <= sim.t < 20 and sim.clear.edge_violations == 0


def test_a_margin_grown_a_while_only_delays_the_place():
    """The same place, the margin grown for 9 s (a few late frames in the latency measured), then back: reached."""
    sim, _, end = _near_the_edge_with_the_margin_grown(9.0)
    assert end is not None and end.error is None and sim.t > 9, end


def test_the_standing_robot_is_moved_aside_then_the_goal_is_driven_to():
    """Robot 1, idle and ours, stands on robot 0's goal: it is sent aside, then robot 0 drives there."""
    sim = Sim(2, FLOOR, SimConfig(), 3, np.array([[0.25, 0.25, 0.0], [0.6, 0.45, 1.0]]))
    seen = sim.seen()
    sim.steering.add({0: (0.62, 0.45)}, 0.02, "g", {0: seen[0]}, {1: seen[1]}, movable={1})
    assert set(sim.steering.tracks) == {1}                  # robot 1 first
    for _ in range(600):
        done = [e for e in sim.frame() if e.group == "g"]
        if done:
            break
    assert done and done[0].error is None and done[0].robot == 0
    assert sim.true_error(0, (0.62, 0.45)) <= 0.02 and sim.clear.collisions == 0


def test_the_steering_is_deterministic():
    def run():
        sim = Sim(4, FLOOR, SimConfig(), 5)
        seen = sim.seen()
        sim.formation(goals.assign(sorted(seen), [(0.3, 0.3), (0.9, 0.3), (0.3, 0.6), (0.9, 0.6)], seen))
        return sim.pose.copy()
    assert np.array_equal(run(), run())


def test_the_outer_places_of_a_grid_wait_for_the_enclosed_ones_next_to_them():
    """A 4 x 4 grid 0.2 m apart: the inner four are enclosed (no way in between their neighbours), go at once; each
    outer place waits for the inner ones beside it (edge: two, corner: one). A 3 x 2 grid and a ring: none wait."""
    from swarmlight.app.steer import gates
    places = {j * 4 + i: (i * 0.2, j * 0.2) for j in range(4) for i in range(4)}
    w = gates(places, 0.1945)
    inner = {5, 6, 9, 10}
    assert not inner & set(w)
    assert set(w) == set(places) - inner
    assert w[0] == (5,) and w[15] == (10,) and set(w[1]) == {5, 6} and set(w[4]) == {5, 9}
    assert gates({j * 3 + i: (i * 0.2, j * 0.2) for j in range(2) for i in range(3)}, 0.1945) == {}
    ring = {k: (0.4 * math.cos(k * math.pi / 4), 0.4 * math.sin(k * math.pi / 4)) for k in range(8)}
    assert gates(ring, 0.1945) == {}
