"""`swarmlight record PATH [--topics KEYEXPR...]`: every message on the bus into an MCAP file."""
from __future__ import annotations

import queue
import sys
import threading
import time
from collections import Counter

from .. import messages
from ..bus import Bus, add_bus_args, bus_config_from_args
from ..recording import RecordingWriter
from ..service import Stop

OWN_TELEMETRY = "swarm/telemetry/record"


class Recorder:
    """Subscribes (raw) and hands every sample to one writer thread; counts what it received, wrote, and the
    gaps in each publisher's seq (messages lost before they reached us)."""

    def __init__(self, bus: Bus, path: str, topics: list[str]):
        self.bus, self.writer = bus, RecordingWriter(path)
        self.q: "queue.Queue" = queue.Queue()
        self.received = 0
        self.gaps: Counter[str] = Counter()
        self._last_seq: dict[tuple[str, str], int] = {}
        self._thread = threading.Thread(target=self._write_loop, daemon=True)
        self._done = threading.Event()
        for k in topics:
            bus.subscribe(k, self._on_sample, raw=True)

    def _on_sample(self, topic: str, payload: bytes, sample) -> None:
        if topic == OWN_TELEMETRY:      # the recorder's own counters: on the bus for others, not in its file
            return
        self.received += 1
        self.q.put((topic, payload, time.time_ns()))

    def _write_loop(self) -> None:
        while not (self._done.is_set() and self.q.empty()):
            try:
                topic, payload, recv_ns = self.q.get(timeout=0.2)
            except queue.Empty:
                self.writer.tick(time.time_ns())
                continue
            try:    # what is not a valid message is counted and dropped, as every service does
                m = messages.decode(topic, payload)
            except messages.MessageError as e:
                self.bus._reject(topic, str(e))
                continue
            stamp, seq = int(m["stamp_ns"]), int(m["seq"])
            key = (topic, str(m.get("source")))
            last = self._last_seq.get(key)
            if last is not None and seq > last + 1:
                self.gaps[topic] += seq - last - 1
            self._last_seq[key] = seq
            self.writer.write(topic, payload, recv_ns, stamp, seq)

    def start(self) -> "Recorder":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._done.set()
        self._thread.join()
        self.writer.close()


def run(args) -> int:
    stop = Stop(grace_s=25.0).install()   # writing out what is queued; `up` gives the recorder 30 s
    with Bus(bus_config_from_args(args), "record") as bus:
        rec = Recorder(bus, args.path, args.topics or ["swarm/**"]).start()
        bus.announce("record")
        print(f"recording {', '.join(args.topics or ['swarm/**'])} into {args.path}", file=sys.stderr, flush=True)
        t_end = time.monotonic() + args.duration if args.duration else None
        while not stop and (t_end is None or time.monotonic() < t_end):
            if not stop.wait(1.0):
                counters = {"received": rec.received, "written": rec.writer.written,
                            **{f"rejected:{k}": n for k, n in bus.rejected.items()}}
                bus.put(OWN_TELEMETRY, {"stamp_ns": time.time_ns(), "times_ms": {}, "ref_stamp_ns": None,
                                        "counters": counters})
        rec.stop()
    lost = sum(rec.gaps.values())
    print(f"record: received {rec.received}, written {rec.writer.written} messages "
          f"({rec.writer.bytes / 1e6:.1f} MB); {lost} missing by seq"
          + (f" ({dict(rec.gaps)})" if lost else "")
          + (f"; {sum(bus.rejected.values())} malformed, dropped ({dict(bus.rejected)})" if bus.rejected else ""),
          file=sys.stderr, flush=True)
    return 0


def register(sub) -> None:
    p = sub.add_parser("record", help="record the bus to MCAP")
    p.add_argument("path", help="the MCAP file to write")
    p.add_argument("--topics", nargs="+", metavar="KEYEXPR", help="key expressions (default swarm/**)")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    add_bus_args(p)
    p.set_defaults(func=run)
