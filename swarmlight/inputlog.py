"""The input log: in real time, what a core took and when, as messages, so its outputs are a function of the
recording.

A lockstep core's outputs do not depend on when its inputs arrived (it joins them by stamp). In real time they do:
a slow detect skips stale frames, protocol takes a command between two detections or after them, project's
refresh tick (a clock reading) decides which frame index goes out and which schedules are in by then. So a
real-time shell logs every input it hands its core, in order: a bus message by its envelope (topic, source, seq),
and a clock reading as the message the core is given (project's `swarm/project/tick`, `{frame_index}`). The log
goes out on `swarm/<service>/inputs` (schemas/input_log.json) before the outputs of the step that ends it, so a
recording holds, for every output, the inputs that made it; `swarmlight replay --check` feeds the core exactly
that sequence (swarmlight/replaycheck.py). A lockstep core that joins tiles logs too (`lockstep: true`): when a dead
tile drops out of its join depends on arrival (swarmlight.tiles.Join)."""
from __future__ import annotations

import time

from . import topics


class InputLog:
    """Collects a core's inputs; `publish` sends them (if any) as one input_log message."""

    def __init__(self, bus, service: str):
        self.bus, self.service, self.topic = bus, service, topics.inputs(service)
        self.lockstep = bool(bus.config.lossless)
        self.entries: list[dict] = []

    def took(self, topic: str, msg: dict) -> None:
        """A bus message handed to the core."""
        self.entries.append({"topic": topic, "source": str(msg.get("source", "")), "seq": int(msg.get("seq", 0))})

    def tick(self, topic: str, body: dict) -> dict:
        """A clock reading handed to the core as a message of `topic` (returned, to step the core with)."""
        self.entries.append({"topic": topic, "tick": dict(body)})
        return body

    def publish(self) -> None:
        if self.entries:
            body = {"stamp_ns": time.time_ns(), "service": self.service, "inputs": self.entries}
            self.bus.put(self.topic, {**body, "lockstep": True} if self.lockstep else body)
            self.entries = []
