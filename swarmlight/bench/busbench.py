"""The bus: camera-frame latency through zenoh between two processes (50th, 99th percentile) for raw and JPEG
frames, and the recorder's sustained throughput with every topic of a session, and what it dropped.

The parent process listens on a local TCP endpoint; a child process (`python -m swarmlight.bench.busbench`)
connects and publishes. Latency = receive time - the stamp taken just before publishing (one machine, one
clock): it includes packing, validation, the transport and decoding. The recorder test replays a session's
messages (every topic) from the child as fast as the bus takes them (lossless: block, never drop), into the
real Recorder (swarmlight/recorder.py) in the parent, and compares what was published, received, written
and missing by seq.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import msgpack

from swarmlight.frames import encode_frame
from swarmlight import config as configmod
from swarmlight import messages
from swarmlight.bus import Bus, BusConfig
from swarmlight.procs import free_port
from swarmlight.recorder import Recorder

from .common import scene
from .. import topics


def _child(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "swarmlight.bench.busbench", *args], cwd=configmod.ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def frame_latency(size: tuple[int, int], encoding: str, count: int, rate_hz: float = 30.0) -> dict:
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    lat: list[float] = []
    got = threading.Event()
    with Bus(BusConfig(listen=[ep], multicast=False, lossless=True), "bench-sub") as bus:
        def on(topic, msg):
            lat.append((time.time_ns() - msg["stamp_ns"]) / 1e6)
            if len(lat) >= count:
                got.set()
        bus.subscribe(topics.CAPTURE_FRAME, on)
        p = _child(["pub-frames", "--connect", ep, "--size", f"{size[0]}x{size[1]}", "--encoding", encoding,
                    "--count", str(count + 5), "--rate", str(rate_hz)])
        got.wait(timeout=30 + count / rate_hz * 3)
        out, err = p.communicate(timeout=60)
    lat = lat[5:] if len(lat) > 10 else lat            # the first frames include connection set-up
    xs = sorted(lat)

    def pct(q):
        return round(xs[min(len(xs) - 1, int(q * (len(xs) - 1)))], 3) if xs else None
    info = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    return {"size": list(size), "encoding": encoding, "frames": len(xs), "bytes": info.get("bytes"),
            "p50_ms": pct(0.5), "p99_ms": pct(0.99), "max_ms": round(xs[-1], 3) if xs else None,
            "child_error": err.strip()[-300:] if p.returncode else None}


def recorder_throughput(msgs: list[tuple[str, dict]], repeat: int = 1) -> dict:
    """Republish msgs (topic, message) from a child process into the real Recorder; counts and rates."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        src = os.path.join(tmp, "session.msgpack")
        with open(src, "wb") as f:
            f.write(msgpack.packb([[t, messages.strip_envelope(m) if hasattr(messages, "strip_envelope") else m]
                                   for t, m in msgs], use_bin_type=True))
        path = os.path.join(tmp, "bench.mcap")
        with Bus(BusConfig(listen=[ep], multicast=False, lossless=True), "bench-record") as bus:
            rec = Recorder(bus, path, ["swarm/**"]).start()
            p = _child(["pub-session", "--connect", ep, "--file", src, "--repeat", str(repeat)])
            out, err = p.communicate(timeout=600)
            info = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
            t_end = time.monotonic() + 10
            while rec.received < info.get("published", 0) and time.monotonic() < t_end:
                time.sleep(0.05)
            rec.stop()
        size = os.path.getsize(path)
    pub_s = info.get("seconds") or 0.0
    return {"topics": sorted({t for t, _ in msgs}), "published": info.get("published"), "received": rec.received,
            "written": rec.writer.written, "missing_by_seq": int(sum(rec.gaps.values())),
            "dropped": (info.get("published") or 0) - rec.writer.written, "seconds": round(pub_s, 3),
            "msgs_per_s": round(rec.writer.written / pub_s, 1) if pub_s else None,
            "mb_per_s": round(rec.writer.bytes / 1e6 / pub_s, 2) if pub_s else None,
            "payload_mb": round(rec.writer.bytes / 1e6, 2), "mcap_mb": round(size / 1e6, 2),
            "child_error": err.strip()[-300:] if p.returncode else None}


# ---------------------------------------------------------------------------------------------- the child
def _pub_frames(a) -> int:
    w, h = (int(v) for v in a.size.split("x"))
    sc = scene(8, w, h, frames=2)
    img = next(iter(sc.images()))
    with Bus(BusConfig(connect=[a.connect], multicast=False, lossless=True), "bench-pub") as bus:
        pub = bus.publisher(topics.CAPTURE_FRAME)
        time.sleep(0.5)                                   # let the subscription reach us
        nbytes = 0
        period = 1.0 / a.rate
        t0 = time.monotonic()
        for k in range(a.count):
            msg = encode_frame(img, 0, k, a.encoding, 90)
            nbytes = len(msg["data"])
            msg["stamp_ns"] = time.time_ns()
            pub.put(msg)
            delay = t0 + (k + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        time.sleep(0.3)
    print(json.dumps({"published": a.count, "bytes": nbytes}))
    return 0


def _pub_session(a) -> int:
    with open(a.file, "rb") as f:
        msgs = msgpack.unpackb(f.read(), raw=False)
    with Bus(BusConfig(connect=[a.connect], multicast=False, lossless=True), "bench-session") as bus:
        time.sleep(0.5)
        n = 0
        t0 = time.monotonic()
        for _ in range(a.repeat):
            for topic, m in msgs:
                bus.put(topic, m)
                n += 1
        dt = time.monotonic() - t0
        time.sleep(0.5)
    print(json.dumps({"published": n, "seconds": dt}))
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m swarmlight.bench.busbench")
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("pub-frames")
    f.add_argument("--connect", required=True)
    f.add_argument("--size", default="640x480")
    f.add_argument("--encoding", default="bgr8")
    f.add_argument("--count", type=int, default=100)
    f.add_argument("--rate", type=float, default=30.0)
    s = sub.add_parser("pub-session")
    s.add_argument("--connect", required=True)
    s.add_argument("--file", required=True)
    s.add_argument("--repeat", type=int, default=1)
    a = p.parse_args(argv)
    return _pub_frames(a) if a.cmd == "pub-frames" else _pub_session(a)


if __name__ == "__main__":
    raise SystemExit(main())
