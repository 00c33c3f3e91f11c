"""Velocity control through the link, its pure parts (swarmlight/velocity.py and SwarmCore's use of it): the
camera-to-wheels latency per mode, (v, omega) to setpoint levels, the filter between set_velocities and the link
(on by default, off only when said), a request that runs out told to stop once, go_to/formation on Steering refused
at once with the named reason, and the paper's layout sent the nearest quantised move a move at a time."""
from __future__ import annotations

import math
from dataclasses import replace
from concurrent.futures import Future

import numpy as np
import pytest

from swarmlight import config as configmod
from swarmlight import velocity
from swarmlight.app import control
from swarmlight.app.errors import CommandRejected, GoalUnreachable
from swarmlight.app.frame import ArenaFrame
from swarmlight.app.swarm_core import SwarmCore
from swarmlight.drive import Drive

S = 1_000_000_000
FLOOR = (0.0, 0.0, 1.2, 0.9)
STREAMED = configmod.load(None, ['link.layout="setpoint"'])


def frame() -> ArenaFrame:
    """Camera pixels are floor metres: the detections below give their poses as they are."""
    return ArenaFrame(np.eye(3), np.eye(3), np.zeros(5), (2000, 2000), FLOOR)


def det(stamp_s: float, poses: dict) -> dict:
    ms = []
    for r, (x, y, h) in poses.items():
        f, s = 0.02 * np.array([math.cos(h), math.sin(h)]), 0.02 * np.array([-math.sin(h), math.cos(h)])
        p = np.array([x, y])
        ms.append({"id": r, "corners": [list(p + f + s), list(p + f - s), list(p - f - s), list(p - f + s)]})
    return {"stamp_ns": int(round(stamp_s * S)), "markers": ms}


def core_with(config: dict, layout: str, poses: dict, safety=None) -> SwarmCore:
    core = SwarmCore("app-1", layout, config, safety)
    core.on_detections(det(1.0, poses))
    core.use_frame(frame(), control.Plant(floor=FLOOR))
    core.on_detections(det(1.0 + 1 / 30, poses))
    return core


def test_the_latency_is_the_modes_two_camera_periods_and_a_setpoint_frame_and_a_half():
    assert velocity.link_latency_s(configmod.load()) == pytest.approx(2 / 30 + 1.5 * 26 / 60)
    assert velocity.link_latency_s(configmod.load(None, ["projector.mode=bitplanes"])) == \
        pytest.approx(2 / 30 + 1.5 * 26 / 1440)
    sc = velocity.safety_config(configmod.load(None, ["projector.mode=bitplanes"]), FLOOR)
    assert sc.enabled and sc.latency_s == pytest.approx(0.09375)
    fixed = velocity.safety_config(configmod.load(None, ["safety.latency_from_link=false"]), FLOOR)
    assert fixed.latency_s == pytest.approx(0.1)
    assert not velocity.safety_config(configmod.load(), FLOOR, enabled=False).enabled


def test_velocities_to_setpoint_levels_round_and_scale_down_whole():
    d = Drive.from_config(configmod.load())
    level = 0.01
    assert velocity.wheel_levels(d, 0.1, 0.0, level) == (10, 10)
    assert velocity.wheel_levels(d, -0.05, 0.0, level) == (-5, -5)
    assert velocity.wheel_levels(d, 0.0, 1.0, level) == (-8, 8)           # 0.075 m/s each way: 7.5 -> 8
    left, right = velocity.wheel_levels(d, 0.3, 1.0, level)                 # past the top: scaled down whole
    assert right == 14 and left == round(14 * (0.3 - 0.075) / (0.3 + 0.075))
    assert velocity.setpoint_requests(d, {3: (0.1, 0.0)}, level, 1000) == \
        [{"robot": 3, "left": 10, "right": 10, "hold_ms": 1000}]


def test_set_velocities_is_filtered_streamed_each_frame_and_stopped_once_when_it_runs_out():
    head_on = {0: (0.40, 0.45, 0.0), 1: (0.62, 0.45, math.pi)}              # 0.22 m apart, facing each other
    core = core_with(STREAMED, "setpoint", head_on)
    assert core.set_velocities({0: (0.14, 0.0), 1: (0.14, 0.0), 7: (0.1, 0.0)}, 0.2) == [0, 1]   # 7: not seen
    _, sp, _ = core.on_detections(det(1.1, head_on))
    got = {s["robot"]: (s["left"], s["right"]) for s in sp}
    assert set(got) == {0, 1}
    # the filter lets them close at most gain x (d - D) together: far below 2 x 0.14 m/s
    D = core.safety_config.min_distance_m
    closing = sum(0.01 * (lr[0] + lr[1]) / 2 for lr in got.values())
    assert closing <= 3.0 * (0.22 - D) + 0.011
    # the hold runs out: each robot told to stop once, then nothing
    _, sp, _ = core.on_detections(det(1.4, head_on))
    assert sorted((s["robot"], s["left"], s["right"]) for s in sp) == [(0, 0, 0), (1, 0, 0)]
    assert core.on_detections(det(1.5, head_on))[1] == []
    # the filter off (explicit): the velocities go as asked
    off = core_with(STREAMED, "setpoint", head_on, safety=False)
    off.set_velocities({0: (0.14, 0.0), 1: (0.14, 0.0)}, 0.5)
    _, sp, _ = off.on_detections(det(1.1, head_on))
    assert {(s["left"], s["right"]) for s in sp} == {(14, 14)}
    with pytest.raises(CommandRejected, match="not a velocity"):
        off.set_velocities({0: (math.nan, 0.0)}, 0.5)


def test_on_motion8_a_velocity_is_the_nearest_move_one_at_a_time():
    core = core_with(configmod.load(), "motion8", {2: (0.6, 0.45, 0.0)})
    core.set_velocities({2: (0.1, 0.0)}, 5.0)
    cmds, sp, _ = core.on_detections(det(1.1, {2: (0.6, 0.45, 0.0)}))
    assert sp == [] and len(cmds) == 1
    c = cmds[0]
    assert (c["left"], c["right"]) == (5, 5) and c["duration_ms"] == 400      # 0.1 m/s for 0.4 s: 4 cm
    assert core.on_detections(det(1.2, {2: (0.6, 0.45, 0.0)}))[0] == []       # in flight: no other
    core.on_link({"command_id": c["request_id"], "event": "acked", "robot": 2, "stamp_ns": int(1.3 * S)})
    assert len(core.on_detections(det(1.4, {2: (0.64, 0.45, 0.0)}))[0]) == 1


def test_goals_on_steering_say_at_once_why_they_cannot_be_reached():
    poses = {0: (0.3, 0.3, 0.0), 1: (0.9, 0.6, 0.0)}
    core = core_with(STREAMED, "setpoint", poses)
    assert core.steering is not None
    fut: Future = Future()
    with pytest.raises(GoalUnreachable, match="0.150 m apart"):
        core.formation(fut, {0: (0.5, 0.45), 1: (0.65, 0.45)}, 0.02, 60, None, "formation")
    with pytest.raises(GoalUnreachable, match="off the floor"):
        core.formation(fut, {0: (1.19, 0.45)}, 0.02, 60, None, "goto")
    # a goal: velocities streamed from the next frame on; the robot's own set_velocities refused meanwhile
    assert core.formation(fut, {0: (0.6, 0.3)}, 0.02, 60, None, "goto") == []
    with pytest.raises(CommandRejected, match="driving to a goal"):
        core.set_velocities({0: (0.1, 0.0)}, 0.5)
    _, sp, _ = core.on_detections(det(1.1, poses))
    assert [s["robot"] for s in sp] == [0] and sp[0]["left"] > 0 and sp[0]["right"] > 0
    # there: the future resolves with its pose, the robot told to stop
    there = {0: (0.6, 0.3, 0.0), 1: poses[1]}
    _, sp, done = core.on_detections(det(1.2, there))
    assert [(s["left"], s["right"]) for s in sp] == [(0, 0)]
    assert len(done) == 1 and done[0][0] is fut and done[0][1].x_m == pytest.approx(0.6, abs=1e-6)


def test_rounding_after_the_filter_never_adds_forward_speed():
    d = Drive.from_config(configmod.load())
    rng = np.random.default_rng(3)
    for v, w in rng.uniform([-0.16, -2.5], [0.16, 2.5], (500, 2)):
        left, right = velocity.wheel_levels(d, v, w, 0.01, safe=True)
        vv, _ = d.unicycle(left * 0.01, right * 0.01)
        top = max(abs(x) for x in d.wheels(v, w)) / 0.14
        vmax = v / top if top > 1 else v
        assert min(0.0, vmax) - 1e-9 <= vv <= max(0.0, vmax) + 1e-9, (v, w, left, right)
    assert velocity.wheel_levels(d, 0.1, 0.0, 0.01, safe=True) == (10, 10)
    # (0.011, -0.009) m/s rounds to (1, -1) levels: v 0.001 would become 0; never (1, 0): v 0.005 > 0.001
    v, w = d.unicycle(0.011, -0.009)
    assert velocity.wheel_levels(d, v, w, 0.01, safe=True) in {(1, -1), (0, 0)}


def test_the_stream_clock_puts_a_setpoint_in_the_first_frame_not_planned_and_runs_it_at_that_frames_end():
    cfg = configmod.load(None, ['link.layout="setpoint"'])
    t = velocity.link_timing(cfg)
    clock = velocity.StreamClock(t)
    assert clock.n == 26 and clock.effect_s(0, S) is None          # no stream yet
    # 60 slots a second: at S = 1 s the protocol has planned up to slot 62 + 2 (the next camera frame and a period)
    assert clock.planned_until(S) == 64
    clock.streamed(0, 70)                                           # a frame planned to end at slot 70
    assert clock.effect_s(0, S) == pytest.approx((70 + 26 - 0.5) / 60)
    clock.streamed(0, 60)                                           # older news changes nothing
    assert clock.effect_s(0, S) == pytest.approx((70 + 26 - 0.5) / 60)
    # the grid continues past slots already planned: the first start at or after 64 + 26 x k
    assert clock.effect_s(0, int(1.5 * S)) == pytest.approx((96 + 26 - 0.5) / 60)
    assert clock.effect_s(0, 5 * S) is None                          # the stream stopped long ago


def test_the_filter_predicts_each_robot_to_its_own_time_in_effect():
    from swarmlight.safety import SafetyFilter
    sc = velocity.safety_config(STREAMED, FLOOR)
    f = SafetyFilter(sc)
    poses = np.array([[0.3, 0.3, 0.0], [0.9, 0.6, 0.0]])
    f.step(0.0, poses, np.array([[0.1, 0.0], [0.1, 0.0]]), [0, 1], effect_s={0: 0.2, 1: 0.5})
    ahead = f.ahead(0.0, poses, [0, 1], {0: 1.0, 1: 1.0})
    assert ahead[0, 0] == pytest.approx(0.3 + 0.1 * 0.8) and ahead[1, 0] == pytest.approx(0.9 + 0.1 * 0.5)
    # a later decision that runs before an earlier guess takes over from its own time
    f.step(0.1, poses, np.array([[0.0, 0.0], [0.0, 0.0]]), [0, 1], effect_s={0: 0.6, 1: 0.3})
    ahead = f.ahead(0.1, poses, [0, 1], {0: 1.0, 1: 1.0})
    assert ahead[0, 0] == pytest.approx(0.3 + 0.1 * 0.4) and ahead[1, 0] == pytest.approx(0.9)
    f.replace({0: (0.05, 0.0)})                      # what robot 0 was really sent last: 0.05 m/s from 0.6 on
    assert f.ahead(0.1, poses, [0, 1], {0: 1.0})[0, 0] == pytest.approx(0.3 + 0.1 * 0.4 + 0.05 * 0.4)


def test_a_formation_resolves_with_every_robot_even_one_the_last_frame_missed():
    poses = {0: (0.3, 0.3, 0.0), 1: (0.9, 0.6, 0.0)}
    core = core_with(STREAMED, "setpoint", poses)
    fut: Future = Future()
    core.formation(fut, {0: (0.35, 0.3), 1: (0.9, 0.6)}, 0.02, 60, None, "formation")
    assert core.on_detections(det(1.1, poses))[2] == []                # robot 1 in place, robot 0 not yet
    _, _, done = core.on_detections(det(1.2, {0: (0.35, 0.3, 0.0)}))   # robot 0 there; robot 1 missed
    assert len(done) == 1 and sorted(done[0][1]) == [0, 1]
    assert done[0][1][1].x_m == pytest.approx(0.9, abs=1e-6)           # where the camera had it last


def test_without_stream_timing_the_filters_latency_is_what_the_camera_sees_a_setpoint_take():
    """A real camera (stamps in wall time: [safety] stream_timing = false): each new setpoint's latency is from the
    frame it was decided on to the frame whose LED colour the protocol confirmed it by (SeenLag); the filters'
    latency becomes the estimate, never below the mode's own, and stays as said with latency_from_link = false."""
    lag = velocity.SeenLag(n=4, quantile=0.5, min_samples=3)
    for x in (0.2, 0.3):
        lag.add(x)
    assert lag.value_s() is None
    for x in (0.25, 1.0, 0.26):
        lag.add(x)
    assert lag.value_s() == pytest.approx(0.28)                    # the median of the last 4: 0.3, 0.25, 1.0, 0.26
    assert lag.spread_s() == pytest.approx(0.79 - 0.28)            # their 90th percentile beyond it
    cfg = configmod.load(None, ['link.layout="setpoint"', "projector.mode=bitplanes", "safety.stream_timing=false"])
    poses = {0: (0.3, 0.3, 0.0), 1: (0.9, 0.6, 0.0)}
    core = core_with(cfg, "setpoint", poses)
    base = core.velocities.safety.cfg.latency_s
    assert core.clock is None and core.lag is not None and base == pytest.approx(velocity.link_latency_s(cfg))
    assert not core.latency_known                 # to be measured: the margin may grow (Swarm.latency_known)
    t = 1.1
    for k in range(8):                        # a new velocity each frame; each seen running 0.25 s after it
        core.set_velocities({0: (0.02 * (k % 2 + 1), 0.0)}, 1.0)
        _, sps, _ = core.on_detections(det(t, poses))
        sp = next(q for q in sps if q["robot"] == 0)
        core.on_link({"robot": 0, "event": "confirmed", "stamp_ns": int(round((t + 0.25) * S)), "command_id": None,
                      "setpoint": {"left": sp["left"], "right": sp["right"], "hold_ms": sp["hold_ms"], "counter": k}})
        t += 0.3
    assert core.velocities.safety.cfg.latency_s == pytest.approx(0.25, abs=1e-6) and base < 0.2
    assert core.latency_known
    assert core.steering.safety.cfg.latency_s == pytest.approx(0.25, abs=1e-6)
    assert core.velocities.safety.cfg.margin_m > velocity.safety_config(cfg, FLOOR).margin_m
    assert core.velocities.safety.cfg.jitter_s == 0.0              # every one took 0.25 s: no spread
    jit = velocity.safety_config(cfg, FLOOR)
    assert replace(jit, jitter_s=0.05).margin_m == pytest.approx(jit.margin_m + 0.05 * jit.wheel_max_mps)
    fixed = core_with(configmod.load(None, ['link.layout="setpoint"', "safety.stream_timing=false",
                                            "safety.latency_from_link=false"]), "setpoint", poses)
    assert fixed.lag is None and fixed.latency_known                 # as said: nothing to measure
