"""The bus: validation at the boundary, liveliness, QoS table, config."""
from __future__ import annotations

import json
import random
import time

import msgpack
import pytest

from swarmlight import messages
from swarmlight.bus import QOS, Bus, BusConfig, qos_for

from conftest import bus_args, wait_until

GOOD = {
    "swarm/protocol/link": {"seq": 0, "stamp_ns": 1, "source": "x", "robot": 3, "event": "acked"},
    "swarm/app/command": {"seq": 0, "stamp_ns": 1, "source": "x",
                          "commands": [{"robot": 1, "left": 3, "right": 3, "duration_ms": 200}]},
}


def test_bad_payloads_are_counted_and_dropped_subscriber_keeps_running(procs, endpoint, hub):
    sub = procs.start("tests/subscriber.py", endpoint, name="sub")
    wait_until(lambda: any(r["service"] == "sub" for r in hub.alive(0.3)), what="subscriber alive")
    time.sleep(0.3)
    rng = random.Random(7)
    topics = list(messages.TOPICS)
    sent_bad = 0
    for topic in topics:
        pub = hub.publisher(topic)
        for i in range(1000):
            kind = i % 4
            if kind == 0:
                payload = rng.randbytes(rng.randint(0, 64))                      # garbage
            elif kind == 1:
                payload = msgpack.packb([1, 2, 3])                               # not a map
            elif kind == 2:
                payload = msgpack.packb({"seq": -1, "stamp_ns": "x", "source": 5})  # wrong types
            else:
                payload = msgpack.packb({"seq": i, "stamp_ns": i, "source": "t"})   # required body missing
            pub.put_raw(payload)
            sent_bad += 1
    for topic, msg in GOOD.items():
        hub.publisher(topic).put_raw(messages.pack(msg))
    time.sleep(1.0)
    assert sub.poll() is None, "the subscriber died"
    procs.stop(sub)
    counts = json.loads(procs.output(sub).strip().splitlines()[-1])
    # garbage that happens to decode as a valid message is impossible here: every kind violates the schema
    assert sum(counts["rejected"].values()) == sent_bad
    assert all(counts["rejected"][t] == 1000 for t in topics)
    assert counts["good"] == {t: 1 for t in GOOD}


def test_validation_errors_say_what_is_wrong():
    with pytest.raises(messages.MessageError, match="required property"):
        messages.validate("swarm/protocol/link", {"seq": 0, "stamp_ns": 0, "source": "x"})
    with pytest.raises(messages.MessageError, match="binary"):
        messages.validate("swarm/capture/frame", {"seq": 0, "stamp_ns": 0, "source": "x", "frame_index": 0,
                                                  "width": 1, "height": 1, "encoding": "mono8", "data": "text"})
    with pytest.raises(messages.MessageError, match="no message type"):
        messages.schema_name("swarm/nowhere")
    assert messages.schema_name("swarm/telemetry/detect") == "telemetry"
    assert messages.schema_name("swarm/detect/config") == "service_config"


def test_every_topic_has_a_versioned_schema_and_a_qos():
    for topic, name in messages.TOPICS.items():
        s = messages.load_schema(name)
        assert s.version >= 1 and s.title
        assert topic in QOS and QOS[topic].why
    assert qos_for("swarm/capture/frame").congestion == "drop"
    assert qos_for("swarm/capture/frame", lossless=True).congestion == "block"
    for t in ("swarm/protocol/schedule", "swarm/protocol/link", "swarm/project/frame", "swarm/app/command"):
        assert qos_for(t).congestion == "block"


def test_liveliness_lists_services_with_host_and_uptime(endpoint, hub):
    with Bus(BusConfig(connect=[endpoint], multicast=False), "detect") as b:
        b.announce("detect")
        live = wait_until(lambda: [r for r in hub.alive(0.3) if r["service"] == "detect"], what="token")
        assert live[0]["host"] and live[0]["uptime_s"] >= 0
    wait_until(lambda: not [r for r in hub.alive(0.3) if r["service"] == "detect"], what="token gone")


def test_status_command(procs, endpoint, hub):
    hub.announce("record")
    p = procs.swarmlight("status", "--json", *bus_args(endpoint), name="status")
    assert p.wait(30) == 0
    rows = json.loads(procs.output(p))
    assert any(r["service"] == "record" for r in rows)


def test_zenoh_config_file_and_bad_mode(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } } }')
    cfg = BusConfig(config_file=str(f), multicast=False).zenoh_config()
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    with pytest.raises(ValueError, match="mode"):
        BusConfig(mode="broker").zenoh_config()


def test_inbox_keeps_only_the_newest_frame_and_counts_the_skipped():
    from swarmlight.bus import Inbox
    box = Inbox(latest_only=("swarm/capture/frame",))
    for i in range(5):
        box.push("swarm/capture/frame", {"seq": i})
    box.push("swarm/protocol/link", {"seq": 0})
    box.push("swarm/protocol/link", {"seq": 1})
    assert box.get(0) == ("swarm/capture/frame", {"seq": 4})
    assert box.get(0) == ("swarm/protocol/link", {"seq": 0})
    assert box.get(0) == ("swarm/protocol/link", {"seq": 1})
    assert box.get(0) is None
    assert box.skipped["swarm/capture/frame"] == 4


def test_the_boundary_rejects_nan_huge_and_deep_payloads_cheaply_and_says_what():
    link = dict(GOOD["swarm/protocol/link"], attempt=1)
    for v, shown in ((float("nan"), "nan"), (float("inf"), "inf"), (float("-inf"), "-inf")):
        with pytest.raises(messages.MessageError, match=rf"swarm/protocol/link: extra/1/x: {shown} is not a finite"):
            messages.decode("swarm/protocol/link", msgpack.packb(dict(link, extra=[1.0, {"x": v}])))
        with pytest.raises(messages.MessageError, match="is not a finite"):     # float32 too
            messages.decode("swarm/protocol/link", msgpack.packb(dict(link, extra=v), use_single_float=True))
    assert messages.decode("swarm/protocol/link", msgpack.packb(dict(link, extra=[1.5, -0.0, 1e308])))
    # a camera frame: its JPEG's bytes look like NaN and are not one; a NaN beside them is
    frame = {"seq": 0, "stamp_ns": 0, "source": "x", "frame_index": 0, "width": 1, "height": 1, "encoding": "jpeg",
             "data": b"\xcb\x7f\xf8" * 1000 + b"\xca\xff\x80"}
    assert messages.decode("swarm/capture/frame", msgpack.packb(frame, use_bin_type=True))["data"] == frame["data"]
    with pytest.raises(messages.MessageError, match="swarm/capture/frame: exposure: nan is not a finite"):
        messages.decode("swarm/capture/frame", msgpack.packb(dict(frame, exposure=float("nan")), use_bin_type=True))
    with pytest.raises(messages.MessageError, match="over the topic's limit of 4194304"):
        messages.decode("swarm/protocol/link", b"\x00" * (messages.MAX_PAYLOAD_BYTES + 1))
    t0 = time.perf_counter()
    with pytest.raises(messages.MessageError, match="exceeds max_array_len"):
        messages.decode("swarm/protocol/link", msgpack.packb(dict(link, extra=[0] * 1_000_000)))
    assert time.perf_counter() - t0 < 5      # rejected at the header, not after a million integers
    with pytest.raises(messages.MessageError, match="not msgpack"):
        messages.decode("swarm/protocol/link", b"\x81\xa1x" + b"\x91" * 100_000 + b"\xc0")
