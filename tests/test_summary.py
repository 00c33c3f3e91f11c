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


def test_on_hardware_the_figures_are_the_base_stations_and_what_needs_the_truth_is_null():
    msgs = [(t, m) for t, m in session([1.0, 2.0, 3.0], 4.0) if t != "swarm/arena/truth"]
    t = summarise(msgs)["total"]
    assert t["ground_truth"] is False
    assert t["commands_wrong"] is None and t["commands_right"] is None
    assert (t["packets_sent"], t["packets_acked"]) == (3, 3)
    assert t["latency_s"]["median"] == pytest.approx(0.3)          # request to the yellow after the ACK
    assert t["duration_s"] == pytest.approx(2.25)                  # first link event to the last
    r = summarise(session([1.0], 4.0))["total"]
    assert r["ground_truth"] is True and r["commands_wrong"] == 0
