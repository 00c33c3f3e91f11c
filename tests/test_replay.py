"""Replay: live (republish on zenoh) and the Foxglove export."""
from __future__ import annotations

import base64
import json

import cv2
import numpy as np
from mcap.reader import make_reader

from swarmlight import messages, recording
from swarmlight.commands.recordings import export_foxglove
from swarmlight.compare import diff_recordings
from swarmlight.recording import RecordingWriter

from conftest import bus_args, wait_until


def _session(path, n=200, size=(64, 48), noise=False):
    w = RecordingWriter(str(path))
    rng = np.random.default_rng(1)
    for i in range(n):
        link = {"seq": i, "stamp_ns": i * 1_000_000, "source": "protocol", "robot": i % 5, "event": "sent"}
        w.write("swarm/protocol/link", messages.pack(link), 5_000_000 + i * 1_000_000, link["stamp_ns"], i)
        if i % 4 == 0:
            img = (rng.integers(0, 256, (size[1], size[0]), np.uint8) if noise
                   else np.full((size[1], size[0]), i % 256, np.uint8))
            fr = {"seq": i // 4, "stamp_ns": i * 1_000_000, "source": "capture", "frame_index": i // 4,
                  "width": size[0], "height": size[1], "encoding": "mono8", "data": img.tobytes()}
            w.write("swarm/capture/frame", messages.pack(fr), 5_000_000 + i * 1_000_000 + 1, fr["stamp_ns"], i // 4)
            det = {"seq": i // 4, "stamp_ns": i * 1_000_000, "source": "detect", "frame_index": i // 4,
                   "markers": [{"id": 3, "corners": [[1, 1], [9, 1], [9, 9], [1, 9]], "centre": [5, 5],
                                "heading_rad": 0.0, "spot": {"centre": [5, 20], "outline": [[3, 18], [7, 18], [7, 22]]},
                                "led": {"rgb": [0, 250, 0], "colour": "green", "confidence": 0.9}}]}
            w.write("swarm/detect/markers", messages.pack(det), 5_000_000 + i * 1_000_000 + 2, det["stamp_ns"], i // 4)
    w.close()


def test_replay_max_delivers_every_message_in_order(procs, endpoint, hub, tmp_path):
    """Full-size frames as fast as they go, into a recorder in another process, with no extra flag on either
    side: every one arrives (a replay's camera frames block rather than drop), in order."""
    src, dst = tmp_path / "src.mcap", tmp_path / "dst.mcap"
    _session(src, n=800, size=(640, 480), noise=True)
    rec = procs.swarmlight("record", str(dst), *bus_args(endpoint), name="record")
    wait_until(lambda: any(r["service"] == "record" for r in hub.alive(0.3)), what="recorder alive")
    rp = procs.swarmlight("replay", str(src), "--max", *bus_args(endpoint), name="replay")
    assert rp.wait(60) == 0, procs.output(rp)
    wait_until(lambda: "published 1200" in procs.output(rp), what="replay done")
    import time
    time.sleep(0.5)
    procs.stop(rec, timeout=60)
    assert "0 missing by seq" in procs.output(rec), procs.output(rec)
    assert diff_recordings(str(src), str(dst)) is None
    got = [m.message()["seq"] for m in recording.read(str(dst)) if m.topic == "swarm/protocol/link"]
    assert got == list(range(800))


def test_replay_topic_filter_and_window(procs, endpoint, hub, tmp_path):
    src, dst = tmp_path / "src.mcap", tmp_path / "dst.mcap"
    _session(src)
    rec = procs.swarmlight("record", str(dst), *bus_args(endpoint), name="record")
    wait_until(lambda: any(r["service"] == "record" for r in hub.alive(0.3)), what="recorder alive")
    rp = procs.swarmlight("replay", str(src), "--speed", "4", "--topics", "swarm/protocol/*", "--start", "0.05",
                          "--end", "0.1", *bus_args(endpoint), name="replay")
    assert rp.wait(60) == 0, procs.output(rp)
    import time
    time.sleep(0.5)
    procs.stop(rec)
    topics = {m.topic for m in recording.read(str(dst))}
    assert topics == {"swarm/protocol/link"}
    seqs = [m.message()["seq"] for m in recording.read(str(dst))]
    assert seqs == list(range(50, 101))


def test_foxglove_export(tmp_path):
    src, out = tmp_path / "src.mcap", tmp_path / "fox.mcap"
    _session(src, n=20)
    r = export_foxglove(str(src), str(out))
    assert r["written"] > 20
    with open(out, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        seen = {}
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            seen.setdefault(schema.name, json.loads(message.data))
    img = seen["foxglove.CompressedImage"]
    assert img["format"] == "png" and img["timestamp"] == {"sec": 0, "nsec": 0}
    dec = cv2.imdecode(np.frombuffer(base64.b64decode(img["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
    assert dec.shape == (48, 64)
    ann = seen["foxglove.ImageAnnotations"]
    assert ann["points"][0]["type"] == 2 and len(ann["points"][0]["points"]) == 4
    assert ann["texts"][0]["text"] == "3"
    assert seen["swarmlight.LinkEvent"]["event"] == "sent"
