"""Swarm.set_wheels against a running `up --no-mission` whose robots run the streamed firmware ([link] layout
"setpoint"): the setpoints asked at the camera's rate reach every robot seen and drive it (the truth says it moved
as the wheel speeds say and ran the setpoints it was sent, nothing else), a robot that is not seen is said so on
on_status, a speed the link cannot send and a hold it has not are CommandRejected, and a robot no longer asked for
stops by itself after its hold."""
from __future__ import annotations

import math
import threading
import time

import pytest

from swarmlight import CommandRejected, Swarm
from swarmlight.bus import Bus, BusConfig

from conftest import up_with_truth, wait_until


class Truth:
    def __init__(self, ep: str):
        self.bus = Bus(BusConfig(mode="peer", connect=[ep], multicast=False), "test-truth")
        self.poses: dict = {}
        self.ran: dict[int, list] = {}
        self.moving: dict[int, bool] = {}
        self.lock = threading.Lock()
        self.bus.subscribe("swarm/arena/truth", self.on)

    def on(self, _t, m):
        with self.lock:
            self.poses = {r["id"]: (r["x_m"], r["y_m"], r["heading_rad"]) for r in m["robots"]}
            self.moving = {r["id"]: bool(r["moving"]) for r in m["robots"]}
            for e in m.get("events", []):
                if e.get("kind") == "setpoint":
                    self.ran.setdefault(e["robot"], []).append(e["command"])


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    with up_with_truth(tmp_path_factory.mktemp("wheels"), 4, 3, Truth, "--no-mission", "--no-view",
                       "--set", 'link.layout="setpoint"') as live:
        yield live


@pytest.mark.integration
def test_set_wheels_streams_every_robot_seen_and_a_robot_left_alone_stops(live):
    ep, truth = live
    heard = []
    with Swarm(connect=ep, multicast=False) as swarm:
        wait_until(lambda: len(swarm.poses()) == 4 if swarm.frame else False, 60, 0.2, "four robots seen")
        swarm.on_status(lambda r, s: heard.append((r, s)))
        level = swarm.wheel_level_mps
        with pytest.raises(CommandRejected, match="not a wheel speed"):
            swarm.set_wheels({0: (level * 1.5, 0.0)})
        with pytest.raises(CommandRejected, match="hold"):
            swarm.set_wheels({0: (level, level)}, hold=0.7)
        start = dict(truth.poses)
        wheels = {0: (6 * level, 6 * level), 1: (-6 * level, -6 * level), 2: (4 * level, -4 * level),
                  3: (8 * level, 4 * level), 99: (level, level)}
        t_end = time.monotonic() + 6.0
        while time.monotonic() < t_end:          # at about the camera's rate, as a controller would
            assert sorted(swarm.set_wheels(wheels, hold=0.5)) == [0, 1, 2, 3]
            time.sleep(1 / 30)
        assert (99, "not seen: no setpoint") in heard
        moved = dict(truth.poses)
    with truth.lock:
        for r in range(4):
            ran = truth.ran.get(r, [])
            asked = (round(wheels[r][0] / level), round(wheels[r][1] / level))
            assert len(ran) >= 5, f"robot {r} ran {len(ran)} setpoints"
            assert {(c["left"], c["right"], c["hold_ms"]) for c in ran} == {(*asked, 500)}, ran   # nothing else
    # forward and back went their ways, the spinner turned on the spot
    def along(r):
        x0, y0, h0 = start[r]
        x1, y1, _ = moved[r]
        return (x1 - x0) * math.cos(h0) + (y1 - y0) * math.sin(h0)
    assert along(0) > 0.05 and along(1) < -0.05
    assert math.hypot(moved[2][0] - start[2][0], moved[2][1] - start[2][1]) < 0.03
    # nobody asks any more: each robot stops by itself within its hold (0.5 s) and a frame
    wait_until(lambda: not any(truth.moving.values()), 30, 0.2, "every robot stopped after its hold")
