"""The recorder: every message on the bus (or the key expressions given) into an MCAP file, what it received,
wrote and found missing by seq counted. `swarmlight record` runs it as a process of its own; the bench's bus test
runs the same class in-process."""
from __future__ import annotations

import queue
import threading
import time
from collections import Counter

from . import messages
from .bus import Bus
from .recording import RecordingWriter
from .topics import RECORDER, telemetry

OWN_TELEMETRY = telemetry(RECORDER)
CONFIG_SUFFIX = "/config"


class Recorder:
    """Subscribes (raw) and hands every sample to one writer thread; counts what it received, wrote, and the
    gaps in each publisher's seq (messages lost before they reached us)."""

    def __init__(self, bus: Bus, path: str, topics: list[str]):
        self.bus, self.writer = bus, RecordingWriter(path)
        self.q: "queue.Queue" = queue.Queue()
        self.received = 0
        self.gaps: Counter[str] = Counter()
        self._last_seq: dict[tuple[str, str], int] = {}
        self._lives: set[tuple[str, bytes]] = set()     # (config topic, lifetime) written
        self.repeats = 0        # configs sent again (to a recorder that came later) that this one had
        self._thread = threading.Thread(target=self._write_loop, daemon=True)
        self._done = threading.Event()
        for k in topics:
            bus.subscribe(k, self._on_sample, raw=True)

    def _on_sample(self, topic: str, payload: bytes, sample) -> None:
        if topic == OWN_TELEMETRY:      # the recorder's own counters: on the bus for others, not in its file
            return
        self.received += 1
        att = sample.attachment if topic.endswith(CONFIG_SUFFIX) else None
        self.q.put((topic, payload, time.time_ns(), att.to_bytes() if att is not None else None))

    def _write_loop(self) -> None:
        while not (self._done.is_set() and self.q.empty()):
            try:
                topic, payload, recv_ns, life = self.q.get(timeout=0.2)
            except queue.Empty:
                self.writer.tick(time.time_ns())
                continue
            if life is not None:        # a config: one per lifetime (service.publish_config sends it again)
                if (topic, life) in self._lives:
                    self.repeats += 1
                    continue
                self._lives.add((topic, life))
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
