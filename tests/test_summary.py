"""The session summary's rates, from a hand-made message stream whose answer is known."""
from __future__ import annotations

import pytest

from swarmlight.summary import STEADY_AFTER_S, STEADY_BEFORE_END_S, summarise

S = 1_000_000_000


def session(ack_times_s: list[float], end_s: float) -> list[tuple[str, dict]]:
    """One robot; a packet acked at each of ack_times_s; the arena's clock runs 0 .. end_s."""
    msgs = [("swarm/arena/truth", {"sim_time_ns": int(t * S), "robots": [], "events": []})
            for t in (0.0, end_s)]
    for i, t in enumerate(ack_times_s):
        cid = f"m0-{i}"
        msgs.append(("swarm/app/command", {"stamp_ns": int((t - 0.3) * S), "source": "test", "seq": i,
                                           "commands": [{"robot": 0, "left": 1, "right": 1, "duration_ms": 100,
                                                         "request_id": cid}]}))
        msgs.append(("swarm/protocol/link", {"stamp_ns": int((t - 0.25) * S), "robot": 0, "command_id": cid,
                                             "event": "sent", "attempt": 1}))
        msgs.append(("swarm/protocol/link", {"stamp_ns": int(t * S), "robot": 0, "command_id": cid,
                                             "event": "acked", "attempt": 1}))
    return msgs


def test_steady_rate_leaves_out_the_start_up_and_the_end():
    # a slow start (one packet in the first 1.5 s), then one packet every 0.25 s (32 data bps), then the
    # session ends with the last packets in flight (none acked in its last 0.6 s)
    acks = [1.0] + [STEADY_AFTER_S + 0.125 + 0.25 * k for k in range(12)]      # 1.625 .. 4.375 s
    t = summarise(session(acks, 5.0))["total"]
    assert t["packets_acked"] == 13
    assert t["data_bps_aggregate"] == pytest.approx(8 * 13 / 5.0)
    window = 5.0 - STEADY_AFTER_S - STEADY_BEFORE_END_S                          # 1.5 .. 4.5 s: 12 acks
    assert t["data_bps_steady"] == pytest.approx(8 * 12 / window) == 32.0


def test_steady_rate_needs_a_session_long_enough_to_have_one():
    assert summarise(session([0.5, 1.0], 2.9))["total"]["data_bps_steady"] is None


def on_hardware(ack_times_s: list[float], end_s: float) -> list[tuple[str, dict]]:
    """The session without the truth, as `up` records it on hardware: each ACK's checksum event names its frame
    (ACK at frame 1000 + i), and the projector says when that frame went on screen (0.1 s before the yellow's
    stamp, one frame a bit)."""
    msgs = [(t, m) for t, m in session(ack_times_s, end_s) if t != "swarm/arena/truth"]
    for i, t in enumerate(ack_times_s):
        msgs.append(("swarm/protocol/link", {"stamp_ns": int((t - 0.15) * S), "robot": 0, "command_id": f"m0-{i}",
                                             "event": "checksum", "attempt": 1, "ack_frame": 1000 + i * 100,
                                             "frames_per_bit": 1}))
        msgs.append(("swarm/project/frame", {"stamp_ns": int((t - 0.1) * S), "frame_index": 1000 + i * 100,
                                             "presented_ns": int((t - 0.1) * S), "spots": []}))
    return sorted(msgs, key=lambda tm: tm[1]["stamp_ns"])


def test_on_hardware_the_figures_are_the_base_stations_and_what_needs_the_truth_is_null():
    t = summarise(on_hardware([1.0, 2.0, 3.0], 4.0))["total"]
    assert t["ground_truth"] is False
    assert t["commands_wrong"] is None and t["commands_right"] is None
    assert (t["packets_sent"], t["packets_acked"]) == (3, 3)
    # the request to the robot's start, as the truth measures it: the ACK's frame going on screen (its rising edge)
    assert t["latency_s"]["median"] == pytest.approx(0.2)
    assert t["confirmed_latency_s"]["median"] == pytest.approx(0.3)   # ... and to the yellow's camera frame
    assert t["duration_s"] == pytest.approx(2.25)                  # first link event to the last
    # an ACK frame the recording lost: the nearest one before it, and its frames since
    lost = [(tp, m) for tp, m in on_hardware([1.0], 4.0) if tp != "swarm/project/frame"]
    lost.append(("swarm/project/frame", {"stamp_ns": int(0.88 * S), "frame_index": 998, "presented_ns": int(0.88 * S)}))
    assert summarise(lost)["total"]["latency_s"]["median"] == pytest.approx(0.88 + 2 / 60 - 0.7)
    r = summarise(session([1.0], 4.0))["total"]
    assert r["ground_truth"] is True and r["commands_wrong"] == 0


def executed(t_s: float, left: int, seq: int, kind: str = "executed") -> tuple[str, dict]:
    return ("swarm/arena/truth", {"sim_time_ns": int(t_s * S), "robots": [], "events": [
        {"robot": 0, "kind": kind, "t_ns": int(t_s * S), "seq_bit": seq,
         "command": {"left": left, "right": left, "duration_ms": 100}}]})


def test_a_command_run_twice_is_wrong_and_a_sync_is_no_command():
    """A retry that the robot ran again (its yellow missed, no seq) is a wrong command, though it is the
    command asked for; the base station's sync (a stop) is counted apart; a repeat the robot confirmed without
    running it is counted as such."""
    msgs = session([1.0], 3.0)
    sync = {"robot": 0, "command_id": "sync:0:1", "attempt": 1, "seq_bit": 0, "sync": True}
    msgs[:0] = [("swarm/protocol/link", {**sync, "stamp_ns": int(0.2 * S), "event": "sent",
                                         "command": {"left": 0, "right": 0, "duration_ms": 100}}),
                ("swarm/protocol/link", {**sync, "stamp_ns": int(0.5 * S), "event": "acked"})]
    msgs += [executed(0.4, 0, 0), executed(0.8, 1, None), executed(1.5, 1, None), executed(1.7, 1, None, "repeat")]
    t = summarise(msgs)["total"]
    assert (t["commands_right"], t["commands_wrong"], t["commands_repeated"]) == (1, 1, 1)
    assert (t["syncs_executed"], t["syncs_sent"], t["repeats_confirmed"]) == (1, 1, 1)
    assert t["packets_sent"] == 1 and t["packets_acked"] == 1         # the sync is not a packet of the application


def test_setpoint_streams_are_summed_up_by_the_truth_and_a_setpoint_never_sent_is_wrong():
    from swarmlight.summary import summarise_streams
    sp = {"left": 3, "right": 3, "hold_ms": 1000, "counter": 1}
    other = {"left": -3, "right": 3, "hold_ms": 1000, "counter": 2}
    msgs = [("swarm/protocol/link", {"stamp_ns": 0, "robot": 4, "event": "streamed", "stream": True, "setpoint": sp}),
            ("swarm/arena/truth", {"sim_time_ns": 5 * 10**8, "events": [
                {"kind": "setpoint", "robot": 4, "t_ns": 5 * 10**8, "command": sp},
                {"kind": "discarded", "robot": 4, "t_ns": 6 * 10**8, "reason": "CRCError: ..."},
                {"kind": "setpoint", "robot": 4, "t_ns": 7 * 10**8, "command": other}]})]
    s = summarise_streams(msgs, 10**9)
    assert s["robots"]["4"] == {"frames_streamed": 1, "executed": 2, "executed_per_s": 2.0, "distinct_sent": 1,
                                "confirmed": 0, "wrong": 1}
    assert s["total"]["wrong"] == 1 and s["total"]["discarded"] == {"CRCError": 1}
    assert summarise_streams([("swarm/arena/truth", {"sim_time_ns": 0, "events": []})], 0) is None
    hw = summarise_streams(msgs[:1], 10**9)          # no ground truth: only what the base station knows
    assert hw["total"]["executed"] is None and hw["robots"]["4"]["frames_streamed"] == 1


def test_clearance_by_the_truth_counts_its_contacts_and_by_the_camera_what_it_saw():
    from swarmlight.summary import summarise_clearance

    def truth(t, xs, collisions=(), off=()):
        return ("swarm/arena/truth", {"sim_time_ns": t, "floor_m": [1.0, 0.5], "body_radius_m": 0.05,
                                      "robots": [{"id": i, "x_m": x, "y_m": 0.25} for i, x in enumerate(xs)],
                                      "collisions": [list(c) for c in collisions], "off_floor": list(off)})
    # the physics pushes touching bodies apart within its step: the poses show 0.1 m, its contacts say they touched
    msgs = [truth(0, [0.2, 0.5]), truth(1, [0.3, 0.4], [(0, 1)]), truth(2, [0.3, 0.4], [(0, 1)]),
            truth(3, [0.2, 0.5]), truth(4, [0.3, 0.4], [(1, 0)]), truth(5, [0.3, 0.96], off=[1])]
    c = summarise_clearance(msgs)
    assert c["source"] == "truth" and c["collisions"] == 2 and c["edge_violations"] == 1    # episodes, not frames
    assert c["least_robot_distance_m"] == pytest.approx(0.1) and c["least_edge_distance_m"] == pytest.approx(0.04)
    assert c["robots"]["0"] == {"robot_m": pytest.approx(0.1), "edge_m": pytest.approx(0.2)}
    assert c["diameter_m"] == pytest.approx(0.1)
    s = summarise(msgs)
    assert s["total"]["clearance"]["collisions"] == 2 and s["robots"]["1"]["clearance"]["edge_m"] == pytest.approx(0.04)

    # no truth: the camera's poses through the arena frame's mapping, with the radius and floor the caller knows
    det = [("swarm/detect/markers", {"stamp_ns": 0, "markers": [{"id": 3, "x": 0.5}, {"id": 4, "x": 0.58}]})]
    poses = lambda m: {k["id"]: (k["x"], 0.25) for k in m["markers"]}     # noqa: E731
    c = summarise_clearance(det, 0.05, (0.0, 0.0, 1.0, 0.5), poses)
    assert c["source"] == "camera" and c["collisions_seen"] == 1 and c["edge_violations_seen"] == 0
    assert c["least_robot_distance_m"] == pytest.approx(0.08)
    assert summarise_clearance(det) is None and summarise_clearance(det, 0.05) is None    # nothing to go on


def test_in_bit_plane_mode_the_acks_slot_is_a_plane_of_its_refresh():
    # the protocol counts slots (24 a refresh), the projector refreshes: the ACK's slot 24 x 1000 + 6 is plane 6 of
    # refresh 1000, on screen 6/24 of a refresh after it
    msgs = [(t, m) for t, m in session([1.0], 4.0) if t != "swarm/arena/truth"]
    msgs += [("swarm/protocol/link", {"stamp_ns": int(0.85 * S), "robot": 0, "command_id": "m0-0", "event": "checksum",
                                      "attempt": 1, "ack_frame": 24 * 1000 + 6, "frames_per_bit": 1}),
             ("swarm/project/frame", {"stamp_ns": int(0.8 * S), "frame_index": 1000, "presented_ns": int(0.8 * S),
                                      "planes": 24, "spots": []})]
    t = summarise(sorted(msgs, key=lambda tm: tm[1]["stamp_ns"]))["total"]
    assert t["latency_s"]["median"] == pytest.approx(0.8 + 6 / 24 / 60 - 0.7)
