"""Recording: real processes over real zenoh on loopback, real MCAP files."""
from __future__ import annotations

import json
import re
import signal
import time

from mcap.reader import make_reader

from swarmlight import messages, recording
from swarmlight.commands.recordings import inspect_recording
from swarmlight.compare import diff_recordings
from swarmlight.recording import RecordingWriter

from conftest import bus_args, wait_until

N = 300


def _record_while_publishing(procs, endpoint, hub, path, n=N):
    rec = procs.swarmlight("record", str(path), *bus_args(endpoint), name="record")
    wait_until(lambda: any(r["service"] == "record" for r in hub.alive(0.3)), what="recorder alive")
    pub = procs.start("tests/publisher.py", endpoint, str(n), "record", name="pub")
    assert pub.wait(60) == 0, procs.output(pub)
    return rec


def test_record_reads_back_whole(procs, endpoint, hub, tmp_path):
    path = tmp_path / "s.mcap"
    rec = _record_while_publishing(procs, endpoint, hub, path)
    assert procs.stop(rec) == 0
    out = procs.output(rec)
    assert f"received {2 * N + N // 10}" in out and f"written {2 * N + N // 10}" in out, out
    msgs = [m for m in recording.read(str(path)) if m.topic.startswith("swarm/protocol/") or m.topic.endswith("frame")]
    by_topic = {}
    for m in msgs:
        by_topic.setdefault(m.topic, []).append(m.message())
    assert [x["seq"] for x in by_topic["swarm/protocol/link"]] == list(range(N))
    assert len(by_topic["swarm/protocol/schedule"]) == N
    assert len(by_topic["swarm/capture/frame"]) == N // 10
    # publish time is the message's stamp; the schema is the schema file's text
    first = next(m for m in msgs if m.topic == "swarm/protocol/link")
    assert first.publish_time_ns == first.message()["stamp_ns"]
    r = recording.read(str(path))
    list(r)
    assert json.loads(r.schemas["swarm/protocol/link"])["title"] == "LinkEvent"
    assert not r.truncated


def test_recording_is_valid_for_reference_reader(procs, endpoint, hub, tmp_path):
    path = tmp_path / "s.mcap"
    rec = _record_while_publishing(procs, endpoint, hub, path, n=100)
    procs.stop(rec)
    with open(path, "rb") as f:  # mcap's own reader: summary section, chunk indexes, CRCs
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        chans = {c.topic: c for c in summary.channels.values()}
        assert chans["swarm/protocol/link"].message_encoding == "msgpack"
        assert summary.schemas[chans["swarm/protocol/link"].schema_id].encoding == "jsonschema"
        n = sum(1 for _ in reader.iter_messages())
        assert n == summary.statistics.message_count
        assert n >= 210


def test_sigkilled_recorder_file_reads_up_to_last_chunk(procs, endpoint, hub, tmp_path):
    path = tmp_path / "killed.mcap"
    rec = procs.swarmlight("record", str(path), *bus_args(endpoint), name="record")
    wait_until(lambda: any(r["service"] == "record" for r in hub.alive(0.3)), what="recorder alive")
    pub = procs.start("tests/publisher.py", endpoint, "400", "record", name="pub")
    assert pub.wait(60) == 0
    time.sleep(1.6)  # more than one chunk period after the last message
    rec.send_signal(signal.SIGKILL)
    rec.wait()
    info = inspect_recording(str(path))
    assert info["truncated"] is True
    # everything published more than a second before the kill was in a closed chunk
    assert info["topics"]["swarm/protocol/link"]["count"] == 400


def truncated_recording(tmp_path):
    """A recording of 20 link events, a chunk each, and a copy of it cut inside the 11th message's chunk."""
    path = tmp_path / "t.mcap"
    w = RecordingWriter(str(path), chunk_seconds=0.0)  # a chunk a message
    sizes = []
    for i in range(20):
        msg = {"seq": i, "stamp_ns": i, "source": "t", "robot": 1, "event": "sent"}
        w.write("swarm/protocol/link", messages.pack(msg), i, i, i)
        w.flush()
        sizes.append(path.stat().st_size)
    w.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: (sizes[9] + sizes[10]) // 2])
    return path, cut


def test_truncated_file_is_read_up_to_where_it_breaks(tmp_path):
    _, cut = truncated_recording(tmp_path)
    r = recording.read(str(cut))
    got = [m.message()["seq"] for m in r]
    assert r.truncated and r.error
    assert 3 <= len(got) < 20 and got == list(range(len(got)))


def _write(path, msgs):
    w = RecordingWriter(str(path))
    for i, (t, m) in enumerate(msgs):
        w.write(t, messages.pack(m), 10_000 + i * 7, m["stamp_ns"], m["seq"])
    w.close()


def test_diff_finds_one_changed_field(tmp_path):
    base = [("swarm/protocol/link", {"seq": i, "stamp_ns": i, "source": "protocol", "robot": i, "event": "sent",
                                     "expected": "cyan"}) for i in range(50)]
    changed = [(t, dict(m)) for t, m in base]
    changed[37][1]["expected"] = "magenta"
    _write(tmp_path / "a.mcap", base)
    _write(tmp_path / "b.mcap", base)
    _write(tmp_path / "c.mcap", changed)
    assert diff_recordings(str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap")) is None
    d = diff_recordings(str(tmp_path / "a.mcap"), str(tmp_path / "c.mcap"))
    assert d == {"topic": "swarm/protocol/link", "source": "protocol", "seq": 37, "field": "expected"}


def test_diff_leaves_out_a_stalled_loops_resends(tmp_path):
    """A lockstep loop that stalled sends its latest messages again under new seqs (one message, or a block of
    them): still the same run. Another message with a stamp already seen, or the same content with another
    stamp, is content."""
    def link(seq, stamp, robot):
        return ("swarm/protocol/link", {"seq": seq, "stamp_ns": stamp, "source": "protocol", "robot": robot,
                                        "event": "sent"})
    _write(tmp_path / "a.mcap", [link(0, 10, 1), link(1, 20, 2), link(2, 20, 4), link(3, 30, 3)])
    _write(tmp_path / "b.mcap", [link(0, 10, 1), link(1, 20, 2), link(2, 20, 4), link(3, 20, 2), link(4, 20, 4),
                                 link(5, 30, 3)])
    _write(tmp_path / "c.mcap", [link(0, 10, 1), link(1, 20, 2), link(2, 20, 4), link(3, 20, 5), link(4, 30, 3)])
    _write(tmp_path / "d.mcap", [link(0, 10, 1), link(1, 20, 2), link(2, 20, 4), link(3, 25, 4), link(4, 30, 3)])
    assert diff_recordings(str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap")) is None
    assert diff_recordings(str(tmp_path / "a.mcap"), str(tmp_path / "c.mcap"))["seq"] == 3
    assert diff_recordings(str(tmp_path / "a.mcap"), str(tmp_path / "d.mcap"))["seq"] == 3


def test_inspect_json(tmp_path):
    msgs = [("swarm/protocol/link", {"seq": i, "stamp_ns": i * 100_000_000, "source": "p", "robot": 1, "event": "sent"})
            for i in range(11)]
    _write(tmp_path / "a.mcap", msgs)
    info = inspect_recording(str(tmp_path / "a.mcap"))
    t = info["topics"]["swarm/protocol/link"]
    assert t == {"schema": "swarmlight.LinkEvent", "count": 11, "first_stamp_ns": 0,
                 "last_stamp_ns": 1_000_000_000, "rate_hz": 10.0, "clock": "simulated"}
    assert info["truncated"] is False


def test_missing_files_are_clear_errors(tmp_path, capsys):
    from swarmlight.cli import main
    assert main(["inspect", str(tmp_path / "none.mcap")]) == 2
    assert "none.mcap does not exist" in capsys.readouterr().err
    assert main(["diff", str(tmp_path / "a.mcap"), str(tmp_path / "b.mcap")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("[arena\n")
    assert main(["up", "--config", str(bad), "--duration", "1"]) == 2
    assert "bad.toml is not valid TOML" in capsys.readouterr().err


def test_a_file_that_is_not_mcap_is_an_error_in_every_command(tmp_path, capsys):
    from swarmlight.cli import main
    empty, text, magic_only = tmp_path / "empty.mcap", tmp_path / "garbage.mcap", tmp_path / "short.mcap"
    empty.write_bytes(b"")
    text.write_bytes(b"time,robot,event\n0,1,sent\n")
    magic_only.write_bytes(recording.MAGIC[:5])
    good = tmp_path / "good.mcap"
    _write(good, [("swarm/protocol/link", {"seq": i, "stamp_ns": i, "source": "t", "robot": 1, "event": "sent"})
                  for i in range(5)])
    why = {empty: "is empty (0 bytes)", text: "is not MCAP: it starts with b'time,rob'", magic_only: "ends within"}
    for bad, what in why.items():
        for argv in (["inspect", str(bad)], ["export", str(bad), "--foxglove", str(tmp_path / "out.mcap")],
                     ["diff", str(bad), str(good)], ["diff", str(good), str(bad)], ["replay", str(bad), "--check"],
                     ["replay", str(bad), "--max", "--no-multicast"]):
            assert main(argv) == 2, argv
            err = capsys.readouterr().err
            assert f"recording {bad} {what}" in err, (argv, err)


def test_a_truncated_file_is_read_and_said_so_by_every_command(tmp_path, capsys):
    from swarmlight.cli import main
    path, cut = truncated_recording(tmp_path)
    assert main(["inspect", str(cut)]) == 0
    assert "truncated: read up to byte" in capsys.readouterr().out
    assert main(["export", str(cut), "--foxglove", str(tmp_path / "out.mcap")]) == 0
    assert f"recording {cut} is truncated: read " in capsys.readouterr().err
    assert main(["diff", str(cut), str(path)]) == 1           # fewer messages: a count difference
    out = capsys.readouterr()
    assert "(count:" in out.out and f"recording {cut} is truncated" in out.err


def test_a_recorder_that_comes_later_gets_each_config_once_per_lifetime(procs, endpoint, hub, tmp_path):
    """A service sends its config at its start, when a recorder on a host not yet linked cannot hear it (CI: the
    Pi side of two hosts started first, and the PC's recording had no capture config). It sends it again to each
    recorder it sees, those there before it and those that come later; every recording holds one config per
    lifetime, however many copies came."""
    from swarmlight.bus import Bus, BusConfig
    from swarmlight.service import publish_config
    seen = []
    hub.subscribe("swarm/protocol/config", lambda t, m: seen.append(m["config"]))
    cfg = BusConfig(mode="peer", connect=[endpoint], multicast=False)

    def recorder(name):
        p = procs.swarmlight("record", str(tmp_path / f"{name}.mcap"), *bus_args(endpoint), name=name)
        wait_until(lambda: "recording" in procs.output(p), 30, what=f"recorder {name}")
        return p
    with Bus(cfg, "protocol") as first:
        wait_until(lambda: first.publisher("swarm/protocol/config").wait_matched(0.1), 10, what="the hub")
        publish_config(first, "protocol", {"life": 1}, wait_s=0.1)            # no recorder yet
        wait_until(lambda: len(seen) == 1, 10, what="the config")
        a = recorder("a")
        wait_until(lambda: len(seen) == 2, 20, what="the config sent again to recorder a")
        b = recorder("b")
        wait_until(lambda: len(seen) == 3, 20, what="the config sent again to recorder b")
        with Bus(cfg, "protocol") as second:        # the next lifetime, its recorders there before it
            publish_config(second, "protocol", {"life": 2})
            # its first put can go before every subscriber is known here (CI: the hub missed it); each recorder
            # already alive is sent it again once its token is seen
            wait_until(lambda: seen.count({"life": 2}) >= 2, 15, what="the second lifetime's config, again")
            time.sleep(0.5)
    assert procs.stop(a) == 0 and procs.stop(b) == 0
    dropped = {n: re.search(r"(\d+) config\(s\) sent again that it had, dropped", procs.output(p))
               for n, p in (("a", a), ("b", b))}
    # a: life 1's copy for b, then life 2's for the other recorder and its first put (if that reached a)
    assert dropped["a"] and 2 <= int(dropped["a"][1]) <= 3, procs.output(a)
    assert dropped["b"] and 1 <= int(dropped["b"][1]) <= 2, procs.output(b)
    for name in "ab":
        got = [m.message() for m in recording.read(str(tmp_path / f"{name}.mcap")) if m.topic.endswith("/config")]
        assert [m["config"] for m in got] == [{"life": 1}, {"life": 2}], name
        assert [m["seq"] for m in got] == [0, 0]
    assert seen[:3] == [{"life": 1}] * 3 and seen[3:] in ([{"life": 2}] * 2, [{"life": 2}] * 3), seen
