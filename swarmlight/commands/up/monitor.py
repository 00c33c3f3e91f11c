"""What `swarmlight up` shows while it runs: the status line, gathered from the bus by up's own session."""
from __future__ import annotations

import time
from collections import Counter

from ... import topics
from ...tiles import parse_instance
from ...bus import Bus


class Monitor:
    """What `up` shows: gathered from the bus by its own session."""

    def __init__(self, bus: Bus, keep: bool, data_bits: int = 8):
        self.data_bits = data_bits          # a packet's data bits, in the configured layout
        self.keep = keep
        self.msgs: list[tuple[str, dict]] = []
        self.sim_ns = 0
        self.links: Counter = Counter()
        self.states: dict[int, str] = {}
        self.robots_seen: set[int] = set()
        self.lost: set[int] = set()         # robots no camera saw for a second (swarm/protocol/status `lost`)
        self.times: dict[str, dict] = {}
        self.last_msg = time.monotonic()
        self.spots = 0                      # robot-frames of bits shown: the bits clocked out
        self.open: set[str] = set()         # commands the link queued and has not decided (acked or failed) yet
        self.pace_from: tuple[float, float] | None = None   # (wall, simulated s) the pace is measured from
        for k in (topics.PROTOCOL_LINK, topics.PROTOCOL_STATUS, topics.ARENA_TRUTH, topics.APP_COMMAND,
                  topics.PROJECT_FRAME, topics.PROTOCOL_SCHEDULE, "swarm/telemetry/*",
                  f"{topics.TILE_PREFIX}*/project/frame"):           # a tiled arena's projectors
            bus.subscribe(k, self.on)

    def on(self, topic: str, msg: dict) -> None:
        if not topic.startswith(topics.TELEMETRY_PREFIX):
            self.last_msg = time.monotonic()
        if topic == topics.ARENA_TRUTH:
            self.sim_ns = max(self.sim_ns, msg["sim_time_ns"])
        elif topic == topics.PROTOCOL_LINK and msg.get("stream"):       # Link 2: a setpoint stream's frames
            self.links["streamed"] += msg["event"] == "streamed"
        elif topic == topics.PROTOCOL_LINK and not msg.get("sync"):     # a sync carries no application data
            self.links[msg["event"]] += 1
            if msg["event"] == "queued":
                self.open.add(msg["command_id"])
            elif msg["event"] in ("acked", "failed"):
                self.open.discard(msg["command_id"])
        elif topic == topics.PROTOCOL_STATUS:
            for r in msg.get("robots", []):   # a stale robot (no status pulse for two periods) is not counted
                if r.get("stale"):
                    self.states.pop(r["robot"], None)
                    self.robots_seen.discard(r["robot"])
                else:
                    self.states[r["robot"]] = r.get("link_state", "?")
                    self.robots_seen.add(r["robot"])
                (self.lost.add if r.get("lost") else self.lost.discard)(r["robot"])
        elif topics.untile(topic) == topics.PROJECT_FRAME:
            self.spots += len(msg.get("spots", []))
        elif topic.startswith(topics.TELEMETRY_PREFIX):
            self.times[topic.rsplit("/", 1)[1]] = msg.get("times_ms", {})
            return
        if self.keep and not topic.startswith(topics.TELEMETRY_PREFIX):
            self.msgs.append((topic, msg))

    def line(self, duration: float | None, wall0: float, lockstep: bool = True) -> str:
        """The status line. It names the clock --duration counts (simulated seconds in lockstep, wall seconds
        else) and, in lockstep, the pace against the wall clock: measured from the first simulated time seen
        and shown once a wall second has passed since (before that, one frame's simulated time over a few ms
        read as thousands of times real time)."""
        sim = self.sim_ns / 1e9
        now = time.monotonic()
        t = sim if lockstep else now - wall0
        bar = ""
        if duration:
            done = min(1.0, t / duration)
            bar = "[" + "#" * int(done * 20) + "." * (20 - int(done * 20)) + f"] {done * 100:3.0f}% "
        if self.pace_from is None and sim > 0:
            self.pace_from = (now, sim)
        pace = ""
        if lockstep and self.pace_from and now - self.pace_from[0] >= 1.0:
            pace = f" ({(sim - self.pace_from[1]) / (now - self.pace_from[0]):4.2f}x real time)"
        clock = f"{'simulated' if lockstep else 'wall'} {t:6.1f}" + (f" of {duration:g}" if duration else "") + " s"
        if len(self.states) <= 10:          # a small swarm: each robot's link state
            st = " ".join(f"{r}:{v}" for r, v in sorted(self.states.items()))
        else:
            st = " ".join(f"{k}:{v}" for k, v in sorted(Counter(self.states.values()).items()))
        bps = self.spots / sim if sim else 0.0     # bits clocked to all robots per second (1 frame a bit)
        data = self.data_bits * self.links["acked"] / max(sim, 1e-9) if sim else 0.0
        det = max((v.get("step_ms") or 0 for k, v in self.times.items() if parse_instance(k)[0] == "detect"),
                  default=None)             # the slowest detect (a tiled arena runs one a camera)
        proto = self.times.get("protocol", {}).get("step_ms")
        streamed = f" setpoint frames {self.links['streamed']}" if self.links["streamed"] else ""
        lost = f" ({len(self.lost)} lost: {' '.join(map(str, sorted(self.lost)[:8]))})" if self.lost else ""
        return (f"{bar}{clock}{pace} | robots {len(self.robots_seen)}{lost} | "
                f"sent {self.links['sent']} acked {self.links['acked']} retried {self.links['retried']} "
                f"failed {self.links['failed']}{streamed} | {bps:.0f} bit/s out, {data:.0f} data bit/s acked | {st} | "
                f"detect {det or 0:.1f} ms protocol {proto or 0:.1f} ms")
