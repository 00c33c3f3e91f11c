"""Issue 29 through the real system: `swarmlight up --no-mission` (lockstep, every service its own process over
zenoh, the simulated arena) with robots on the streamed firmware in bit-plane mode, and an application driving them
through swarmlight.Swarm: go_to/formation on Steering, set_velocities through the safety filter, judged by the
arena's ground truth (not by what the Swarm believes)."""
from __future__ import annotations

import math
import threading
import time

import pytest

from swarmlight import Swarm
from swarmlight.app.errors import CommandRejected, GoalUnreachable
from swarmlight.bus import Bus, BusConfig
from swarmlight.clearance import SessionClearance
from conftest import up_with_truth, wait_until

SETS = ['link.layout="setpoint"', "projector.mode=bitplanes", "arena.floor_width_m=1.2", "arena.floor_height_m=0.9"]


class Truth:
    def __init__(self, ep: str):
        self.bus = Bus(BusConfig(mode="peer", connect=[ep], multicast=False), "test-truth")
        self.lock = threading.Lock()
        self.poses: dict = {}
        self.stamp = 0
        self.clear: SessionClearance | None = None
        self.bus.subscribe("swarm/arena/truth", self.on)

    def on(self, _t, m):
        with self.lock:
            self.stamp = int(m["stamp_ns"])
            self.poses = {r["id"]: (r["x_m"], r["y_m"], r["heading_rad"]) for r in m["robots"]}
            if self.clear is not None:
                self.clear.add(self.poses)

    def watch(self, floor, radius) -> None:
        with self.lock:
            self.clear = SessionClearance(tuple(floor), radius)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    sets = sum((["--set", s] for s in SETS), [])
    with up_with_truth(tmp_path_factory.mktemp("steer"), 6, 7, Truth, "--no-mission", "--no-view", *sets) as live:
        yield live


@pytest.mark.integration
def test_six_robots_to_a_3x2_grid_at_the_centre_each_within_2cm_by_the_truth_without_a_touch(live):
    ep, truth = live
    with Swarm(connect=ep, multicast=False, sets=SETS, wait_s=30) as swarm:
        wait_until(lambda: len(swarm.poses()) == 6 if swarm.frame else False, 60, 0.2, "six robots seen")
        assert swarm.safety.enabled and swarm.safety.latency_s == pytest.approx(0.094, abs=0.001)
        x0, y0, x1, y1 = swarm.frame.floor
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        places = [(cx + i * 0.2, cy + j * 0.2) for j in (-0.5, 0.5) for i in (-1, 0, 1)]
        # narrower than two bodies and the margin: said at once, nothing moves
        with pytest.raises(GoalUnreachable, match="apart: two bodies and the safety margin need"):
            swarm.formation([(cx + i * 0.15, cy) for i in (-1, 0, 1)]).result(1)
        truth.watch(swarm.frame.floor, swarm.body_radius_m)
        with truth.lock:
            t0 = truth.stamp
        # asked within 1.5 cm (Steering holds a place reached within tol): the truth is to have each within 2 cm
        got = swarm.formation(places, tol=0.015, timeout_s=30).result(240)
        with truth.lock:
            took = (truth.stamp - t0) / 1e9
        time.sleep(1.0)
        with truth.lock:
            end = dict(truth.poses)
            clear = truth.clear.summary()
    assert sorted(got) == list(range(6))
    for r, pose in got.items():
        place = min(places, key=lambda p: math.dist(p, (pose.x_m, pose.y_m)))
        assert math.dist(end[r][:2], place) <= 0.02, (r, end[r], place)
    assert len({min(places, key=lambda p: math.dist(p, end[r][:2])) for r in got}) == 6
    assert clear["collisions"] == 0 and clear["edge_violations"] == 0, clear
    assert took <= 15.0, took


@pytest.mark.integration
def test_set_velocities_head_on_the_filter_stops_them_short_of_touching(live):
    ep, truth = live
    with Swarm(connect=ep, multicast=False, sets=SETS, wait_s=30) as swarm:
        wait_until(lambda: len(swarm.poses()) == 6 if swarm.frame else False, 60, 0.2, "six robots seen")
        x0, y0, x1, y1 = swarm.frame.floor
        # two robots on a line along the top edge, facing each other (there by a formation, turned by
        # set_velocities), the other four in a row along the bottom, clear of them (whatever ran before)
        a, b = 0, 1
        y = y1 - 0.14
        rest = {r: (x0 + (x1 - x0) * (k + 1) / 5, y0 + 0.25) for k, r in enumerate(sorted(set(swarm.poses()) - {a, b}))}
        swarm.formation({a: (x0 + 0.2, y), b: (x1 - 0.2, y), **rest}, tol=0.02, timeout_s=60).result(300)
        truth.watch(swarm.frame.floor, swarm.body_radius_m)

        def wrap(x):
            return math.atan2(math.sin(x), math.cos(x))
        for _ in range(600):             # turned to face each other, on the spot
            p = swarm.poses()
            ea, eb = wrap(0.0 - p[a].heading_rad), wrap(math.pi - p[b].heading_rad)
            if abs(ea) < 0.1 and abs(eb) < 0.1:
                break
            swarm.set_velocities({a: (0.0, 2 * ea), b: (0.0, 2 * eb)}, hold=0.5)
            time.sleep(0.05)
        with pytest.raises(CommandRejected, match="not a velocity"):
            swarm.set_velocities({a: (float("inf"), 0.0)})
        # both at full speed at each other, through the filter, for 4 s of the system's time (0.8 m apart: they
        # would meet within 3 s)
        with truth.lock:
            t_end = truth.stamp + 4_000_000_000
        while True:
            with truth.lock:
                if truth.stamp >= t_end:
                    break
            assert sorted(swarm.set_velocities({a: (0.14, 0.0), b: (0.14, 0.0)}, hold=0.5)) == [a, b]
            time.sleep(0.03)
        with truth.lock:
            ends = dict(truth.poses)
            clear = truth.clear.summary()
        assert clear["collisions"] == 0, clear
        # they drove (the filter lets them close) and stopped short of touching, within a centimetre of the least
        # distance the filter keeps
        gap = math.dist(ends[a][:2], ends[b][:2])
        assert swarm.safety.min_distance_m - 0.005 <= gap <= swarm.safety.min_distance_m + 0.01, gap
