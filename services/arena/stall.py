"""The arena's tick source in lockstep (swarmlight/loop.py): bus messages, and when no projector frame came for
stall_s wall seconds (a service died and is being restarted) its last camera frame again, so the loop picks up
where it stopped. Never after the run's end. A tiled arena's frames waiting for a projector whose host died go on
without it first (swarmlight.loop.Stalls: the stall tick)."""
from __future__ import annotations

import time

from swarmlight import logs, topics


class Resend:
    def __init__(self, first: list, stall_s: float, stalls=None):
        self.last, self.stall_s, self.stalls = list(first), stall_s, stalls
        self.t, self.resent = time.monotonic(), 0

    def turn(self, loop) -> None:
        item = loop.inbox.get(timeout=0.1)
        if item is not None and self.stalls is not None:
            self.stalls.seen()
        # the stall tick first, timed from the arena's last output as the resend is: timed from the last input, a
        # resend's own answers (the live tiles' projector frames, 0.1-1 s on) put it off past the next resend, for
        # good (a five-host run with a tile host killed stood still at 20.1 s, resending every 5 s)
        outs = loop.take(*item) if item is not None else \
            (self.stalls is not None and self.stalls.check(loop, self.t)) or self.idle(loop.core.end_ns)
        frames = [(t, m) for t, m in outs if topics.untile(t) == topics.ARENA_FRAME]   # a tiled arena: every camera's
        if outs:
            self.t = time.monotonic()
        if frames:                  # the newest camera frame (of every camera)
            newest = max(m["stamp_ns"] for _, m in frames)
            self.last = [(t, m) for t, m in frames if m["stamp_ns"] == newest]
        loop.publish(outs)

    def idle(self, end_ns: int | None) -> list:
        ended = end_ns is not None and self.last and self.last[0][1]["stamp_ns"] >= end_ns
        if ended or time.monotonic() - self.t <= self.stall_s:
            return []
        self.t = time.monotonic()
        self.resent += 1
        logs.get("arena").warning("no projector frame for %ss: sending camera frame again (%d times)",
                                  self.stall_s, self.resent)
        return list(self.last)

    def telemetry(self) -> tuple[dict, dict]:
        more = self.stalls.telemetry()[0] if self.stalls is not None else {}
        return {"resent": self.resent, **more}, {}
