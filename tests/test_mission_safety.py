"""The mission's moves through the safety filter: MoveFilter's swept check of a quantised move (pure), the floor
frame from the arena's truth, the mission core choosing smaller moves or waits; and through the real system
(lockstep, `swarmlight up`), no collision by the truth with the filter, collisions without it on the same seed."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from services.mission.core import MissionCore
from swarmlight.floor import FloorFrame, apply, tag_corners_on_floor
from swarmlight.drive import Drive, nearest_move
from swarmlight.replaycheck import check_recording
from swarmlight.safety import MoveFilter, Region, SafetyConfig, path_distance

from conftest import ROOT

CFG = SafetyConfig(radius_m=0.096, floor=(0.0, 0.0, 1.0, 0.8), wheel_max_mps=0.14, wheel_base_m=0.15)
D = CFG.min_distance_m
DRIVE = Drive()
MF = MoveFilter(CFG, 0.02)


def end_distance(pose, move, other):
    reg, end = MF.region(pose, move)
    return path_distance(reg.points, np.array([other])) - reg.pad_m, end


def test_a_move_that_would_close_on_a_robot_becomes_the_longest_that_keeps_D_over_its_whole_path():
    other = (0.7, 0.4)
    for d0 in (0.22, 0.25, 0.3, 0.35):
        pose = (0.7 - d0, 0.4, 0.0)                                 # facing the other
        move = MF.safe(pose, (7, 7, 800), [Region(np.array([other]))], DRIVE)
        d, _ = end_distance(pose, move, other)
        assert d >= D - 1e-9, (d0, move)
        if move != (0, 0, 100):
            assert move[0] == move[1] > 0                           # still forwards, only less of it
        assert MF.safe(pose, (-7, -7, 800), [Region(np.array([other]))], DRIVE) == (-7, -7, 800)   # away: as asked
        assert MF.safe(pose, (7, -7, 800), [Region(np.array([other]))], DRIVE) == (7, -7, 800)     # a spin on the spot


def test_a_move_crossing_anothers_path_is_checked_against_the_whole_path_not_its_first_instant():
    # the other stands 0.5 m away now but was sent a move that sweeps across this robot's way
    other_path = Region(np.array([[0.5, 0.1], [0.5, 0.7]]), 0.005)
    pose = (0.25, 0.4, 0.0)
    move = MF.safe(pose, (7, 7, 800), [Region(np.array([[0.5, 0.1]])), other_path], DRIVE)
    reg, _ = MF.region(pose, move)
    assert path_distance(reg.points, other_path.points) - reg.pad_m - other_path.pad_m >= D - 1e-9
    assert move != (7, 7, 800)


def test_the_floor_edge_bounds_a_move_and_a_pair_inside_D_may_only_part():
    keep = CFG.radius_m + CFG.margin_m
    move = MF.safe((0.2, 0.4, math.pi), (7, 7, 800), [], DRIVE)
    reg, end = MF.region((0.2, 0.4, math.pi), move)
    assert end[0] - reg.pad_m >= keep - 1e-9 and move[2] * move[0] > 0
    # pushed together (0.19 m: inside D): closing is a wait, parting is allowed
    other = [Region(np.array([[0.69, 0.4]]))]
    assert MF.safe((0.5, 0.4, 0.0), (3, 3, 200), other, DRIVE) == (0, 0, 100)
    assert MF.safe((0.5, 0.4, 0.0), (-3, -3, 200), other, DRIVE) == (-3, -3, 200)
    # placed touching the edge (the arena's start): driving off it is allowed, and a spin only so small that its
    # drift keeps the body on the floor within the pose error (a robot placed along the edge must turn away from it:
    # when every spin was a wait, 2 of 64 robots were never served); a full spin would drift too far
    at_edge = (0.5, CFG.radius_m, math.pi / 2)
    spin = MF.safe(at_edge, (7, -7, 800), [], DRIVE)
    reg, _ = MF.region(at_edge, spin)
    assert spin[0] == -spin[1] > 0 and spin != (7, -7, 800) and reg.pad_m <= CFG.pose_error_m, spin
    assert not MF.clear(at_edge, (7, -7, 800), [])
    assert MF.safe(at_edge, (5, 5, 400), [], DRIVE) == (5, 5, 400)
    assert MF.safe(at_edge, (-5, -5, 400), [], DRIVE) == (0, 0, 100)


def test_the_filter_off_passes_every_move():
    off = MoveFilter(SafetyConfig(**{**CFG.__dict__, "enabled": False}), 0.02)
    assert off.safe((0.5, 0.4, 0.0), (7, 7, 800), [Region(np.array([[0.6, 0.4]]))], DRIVE) == (7, 7, 800)


def test_nearest_move_allowed_is_the_nearest_of_the_allowed_and_the_stop_when_none():
    assert nearest_move(DRIVE, 0.1, 0.0, 0.5, allowed=lambda m: True) == nearest_move(DRIVE, 0.1, 0.0, 0.5)
    assert nearest_move(DRIVE, 0.1, 0.0, 0.5, allowed=lambda m: False) == (0, 0, 100)
    short = nearest_move(DRIVE, 0.14, 0.0, 0.8, allowed=lambda m: abs(m[0]) * m[2] <= 2000)
    assert short[0] == short[1] > 0 and short[0] * short[2] <= 2000


H_TRUE = np.array([[900.0, 30.0, 100.0], [-20.0, -880.0, 700.0], [0.02, 0.01, 1.0]])   # floor m -> "pixels"


def markers(poses, tag_m=0.04):
    Hi = np.linalg.inv(H_TRUE)
    out = []
    for r, (x, y, h) in poses.items():
        px = apply(np.linalg.inv(Hi), tag_corners_on_floor(x, y, h, tag_m))
        out.append({"id": r, "corners": px.tolist()})
    return out


def truth(stamp, poses, floor=(1.0, 0.8)):
    return {"stamp_ns": stamp, "floor_m": list(floor),
            "robots": [{"id": r, "x_m": x, "y_m": y, "heading_rad": h} for r, (x, y, h) in poses.items()]}


def test_the_floor_frame_from_the_truth_gives_the_poses_back():
    poses = {0: (0.3, 0.4, 0.5), 1: (0.7, 0.2, -2.0)}
    f = FloorFrame.from_truth(markers(poses), truth(0, poses), 0.04)
    assert f.floor == (0.0, 0.0, 1.0, 0.8)
    got = f.poses(markers({2: (0.55, 0.6, 2.5)}))
    assert np.allclose(got[2], (0.55, 0.6, 2.5), atol=1e-6)


def mission(poses, safety=True, n=300, mode="commands"):
    """The mission over n frames of robots that stand where POSES puts them (the commands are not driven, nor
    confirmed: the next goes confirm_timeout_s later, from where the robot stands)."""
    config = {"mission": {"seed": 5, "confirm_timeout_s": 0.3, "settle_s": 0.1,
                          "min_sightings": 1, "window": 1, "mode": mode},
              "link": {"layout": "motion8" if mode == "commands" else "setpoint"}, "safety": {"enabled": safety},
              "arena": {"robot_type": "swarmbot", "wheel_speed_mps": 0.02, "wheel_base_m": 0.15},
              "robot_types": {"swarmbot": {"body_radius": 2.4, "tag_size_m": 0.04}}}
    m = MissionCore(config)
    sent = []
    for i in range(n):
        s = i * 33_333_334
        m.step("swarm/arena/truth", truth(s, poses))
        for _, msg in m.step("swarm/detect/markers", {"stamp_ns": s, "markers": markers(poses)}):
            sent.extend(msg["commands"] if mode == "commands" else msg["setpoints"])
    return m, sent


def test_the_mission_sends_only_moves_that_keep_clear_and_waits_when_none_does():
    poses = {0: (0.35, 0.4, 0.0), 1: (0.56, 0.4, math.pi)}       # face to face, 0.21 m apart
    m, sent = mission(poses)
    assert m.guard is not None and sent
    for c in sent:                                            # no move of either closes the pair (nor leaves the floor)
        p, q = (poses[0], poses[1]) if c["robot"] == 0 else (poses[1], poses[0])
        reg, end = m.guard.region(p, (c["left"], c["right"], c["duration_ms"]))
        assert math.hypot(end[0] - q[0], end[1] - q[1]) - reg.pad_m >= m.guard.cfg.min_distance_m - 1e-9, c
    assert m.filtered["smaller"] + m.filtered["waits"] > 0
    _, unfiltered = mission(poses, safety=False)
    assert any(c["left"] == c["right"] > 0 for c in unfiltered)   # the same seed, unfiltered: some close in
    assert mission(poses)[1] == sent                          # pure: the same inputs, the same commands


def first_setpoints(poses, **kw):
    m, sent = mission(poses, mode="setpoints", n=200, **kw)
    first = {}
    for q in sent:
        first.setdefault(q["robot"], q)
    return m, sent, {r: m.drive.unicycle(q["left"] * m.level_mps, q["right"] * m.level_mps)[0]
                     for r, q in first.items()}


def test_the_setpoint_mission_streams_its_setpoints_through_the_barrier_filter():
    """The setpoint mode through the barrier filter (the Swarm's, its latency the link's): two robots 0.21 m apart
    (inside D at 60 Hz's latency), each turned so that its first setpoint unfiltered drives it at the other, are
    first streamed setpoints that do not close them. (The loop closed through the arena:
    test_the_setpoint_mission_through_the_arena_keeps_every_pair_apart.)"""
    poses = {0: (0.35, 0.4, 0.0), 1: (0.56, 0.4, math.pi)}
    _, unfiltered, v = first_setpoints(poses, safety=False)
    # facing the other when its first setpoint is forwards, away when it is backwards: either way it closes in
    poses = {r: (x, y, h if v[r] > 0 else h + math.pi) for r, (x, y, h) in poses.items()}
    assert all(abs(x) > 0.01 for x in v.values())
    m, sent, v = first_setpoints(poses)
    assert m.barrier is not None and len(sent) > 100
    assert math.dist(poses[0][:2], poses[1][:2]) < m.barrier.cfg.min_distance_m
    to_other = {r: math.atan2(poses[1 - r][1] - poses[r][1], poses[1 - r][0] - poses[r][0]) for r in v}
    closing = {r: v[r] * math.cos(poses[r][2] - to_other[r]) for r in v}
    assert all(x <= 1e-9 for x in closing.values()), closing        # none closes the pair
    assert m.filtered["smaller"] > 0 and m.filtered["sent"] > 0
    assert first_setpoints(poses)[1] == sent                         # pure: the same inputs, the same setpoints


def test_the_setpoint_mission_through_the_arena_keeps_every_pair_apart():
    """Every core in one process, lockstep (swarmlight.inprocess): the setpoint mission on a crowded floor, by the
    arena's truth: with the filter no collision and no edge violation, each robot still streamed >= 2 setpoints a
    second; on the same seed without it the robots collide."""
    from swarmlight.bench import link as linkbench
    sets = ["mission.mode=setpoints", 'link.layout="setpoint"', "arena.seed=3", "arena.floor_fill=0.5"]
    on = linkbench.session(sets, 8, 6.0)[0]["total"]
    assert on["clearance"]["collisions"] == 0 and on["clearance"]["edge_violations"] == 0, on["clearance"]
    assert on["setpoints"]["executed_per_s_min"] >= 2 and on["setpoints"]["wrong"] == 0, on["setpoints"]
    off = linkbench.session(sets + ["safety.enabled=false"], 8, 6.0)[0]["total"]
    assert off["clearance"]["collisions"] > 0, off["clearance"]


def run_up(tmp, name, *extra):
    rec, summ = tmp / f"{name}.mcap", tmp / f"{name}.json"
    cmd = [sys.executable, "-m", "swarmlight.cli", "up", "--robots", "8", "--seed", "1", "--duration", "10",
           "--record", str(rec), "--summary", str(summ), "--logs", str(tmp / name), "--no-view", *extra]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stdout + p.stderr
    return rec, json.loads(summ.read_text())["total"]


@pytest.mark.integration
def test_through_the_real_system_the_filter_leaves_no_collision_and_without_it_there_are(tmp_path):
    rec, t = run_up(tmp_path, "on")
    c = t["clearance"]
    assert c["source"] == "truth"
    assert c["collisions"] == 0 and c["edge_violations"] == 0, c
    assert c["least_robot_distance_m"] >= c["diameter_m"]
    decided = t["packets_sent"] - t["packets_in_flight"]
    assert t["acked_within_3"] >= 0.99 * decided and t["commands_wrong"] == 0, t
    rep = check_recording(str(rec))
    assert rep["ok"], rep
    _, off = run_up(tmp_path, "off", "--no-record", "--set", "safety.enabled=false")
    assert off["clearance"]["collisions"] + off["clearance"]["edge_violations"] > 0, off["clearance"]


def test_a_confirmed_move_is_anchored_where_the_robot_is_seen_to_start_it():
    from swarmlight import colours, link
    poses = {0: (0.3, 0.4, 0.0), 1: (0.75, 0.4, math.pi)}
    m, _ = mission(poses, n=0)
    cmd, i = None, 0
    while cmd is None:
        s = i * 33_333_334
        m.step("swarm/arena/truth", truth(s, poses))
        out = m.step("swarm/detect/markers", {"stamp_ns": s, "markers": markers(poses)})
        cmd = next((c for _, msg in out for c in msg["commands"] if c["robot"] == 0), None)
        i += 1
    seen = {**poses, 0: (0.301, 0.4, 0.0)}                  # where the camera sees it as it starts
    c = link.Command(cmd["left"], cmd["right"], cmd["duration_ms"])
    for colour in (colours.checksum_colour(link.data_bits(c), 0), colours.STATUS_COLOURS["doing_action"]):
        i += 1
        mk = markers(seen)
        mk[0]["led"] = {"colour": colour, "confidence": 0.9}
        m.step("swarm/detect/markers", {"stamp_ns": i * 33_333_334, "markers": mk})
    anchored = m.moves[0][-1]
    assert len(m.moves[0]) == 2 and anchored[4] == (cmd["left"], cmd["right"], cmd["duration_ms"])
    assert np.allclose(anchored[0].points[0], (0.301, 0.4), atol=1e-6)
    travel = max(abs(cmd["left"]), abs(cmd["right"])) * 0.02 * cmd["duration_ms"] / 1000
    assert anchored[0].pad_m <= m.guard.cfg.move_error * travel + 0.14 * 0.07 + 1e-9   # its own error, not a chain's


def test_a_pose_inside_a_robot_seen_since_is_forgotten_so_a_false_decode_does_not_wall_a_robot_in():
    """A camera's false decode read off robot 0's own tag (id 9, 2.5 cm from it, one frame): its pose, kept, stood
    beside robot 0 as an obstacle for good. A robot unseen elsewhere (5, behind the dead tile) is kept."""
    poses = {0: (0.5, 0.4, 0.0), 5: (0.15, 0.15, 0.0)}
    config = {"mission": {"seed": 5, "confirm_timeout_s": 0.3, "settle_s": 0.1, "min_sightings": 1, "window": 1},
              "link": {"layout": "motion8"}, "safety": {"enabled": True},
              "arena": {"robot_type": "swarmbot", "wheel_speed_mps": 0.02, "wheel_base_m": 0.15},
              "robot_types": {"swarmbot": {"body_radius": 2.4, "tag_size_m": 0.04}}}
    m = MissionCore(config)
    m.step("swarm/arena/truth", truth(0, poses))
    m.step("swarm/detect/markers", {"stamp_ns": 0, "markers": markers(poses)})
    m.step("swarm/detect/markers", {"stamp_ns": 33_333_334, "markers": markers({**poses, 9: (0.525, 0.4, 1.8)})})
    assert set(m.pose) == {0, 5, 9}
    m.step("swarm/detect/markers", {"stamp_ns": 66_666_668, "markers": markers({0: poses[0]})})
    assert set(m.pose) == {0, 5} and m.forgotten == 1


def test_a_robot_ringed_just_inside_D_may_spin_on_the_spot_but_not_drift_into_contact():
    """Three robots round it 0.197 m off (D 0.1968 m): no translation keeps clear of all three, and a spin's drift
    (its pad) took it under D, so it waited for good (robot 23 of the 256-robot run: 17 commands in 60 s). A spin
    may drift while it keeps two radii and the pose error."""
    pose = (0.5, 0.4, 0.0)
    ring = [Region(np.array([[0.5 + 0.197 * math.cos(a), 0.4 + 0.197 * math.sin(a)]])) for a in (0.3, 2.4, 4.4)]
    assert MF.safe(pose, (3, -3, 200), ring, DRIVE) == (3, -3, 200)
    assert MF.safe(pose, (7, 7, 400), ring, DRIVE)[:2] != (7, 7)          # a translation still may not close in
    touching = [Region(np.array([[0.5 + 2 * CFG.radius_m + CFG.pose_error_m / 2, 0.4]]))]
    assert not MF.clear(pose, (7, -7, 800), touching)                    # a spin pressed to a body: its drift waits
