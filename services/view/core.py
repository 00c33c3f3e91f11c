"""The live view's core: what the page shows, from the bus's messages (pure: no clock, no I/O).

It follows the detections (tag outlines, ids, spots, the LED colour the camera read), the protocol's robot status
and link events (each robot's link state and its sent / acked / retried / failed packets, last command, latency),
the command requests (the last command of each robot) and the projector frames (the spots shown), and keeps the
link rate and latency of the last minute. `command` checks a command from the page exactly as `swarmlight packet
encode` does (swarmlight.link.encode) and turns it into the same request `swarmlight send` publishes.

Times are the messages' stamps (simulated time on the simulated arena, else wall clock), never the view's clock.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from swarmlight import clearance as clearancemod
from swarmlight.floor import FloorFrame
from swarmlight import link as linkmod
from swarmlight.summary import layout_data_bits
from swarmlight import topics

DETECTIONS = topics.DETECT_MARKERS
STATUS = topics.PROTOCOL_STATUS
LINK = topics.PROTOCOL_LINK
COMMANDS = topics.APP_COMMAND
PROJECTOR = topics.PROJECT_FRAME
FRAME = topics.CAPTURE_FRAME
TRUTH = topics.ARENA_TRUTH
WINDOW_NS = 60 * 1_000_000_000            # the plots: the last minute
OUTCOMES_KEPT = 256                       # the outcomes of the page's own commands, newest kept
COUNTED = {"sent": "sent", "acked": "acked", "retried": "retried", "failed": "failed"}


class BadRequest(ValueError):
    """A command from the page that is not sent: the reason is for the operator."""


@dataclass
class Robot:
    id: int
    status: str | None = None
    link_state: str = "idle"
    sent: int = 0
    acked: int = 0
    streamed: int = 0                 # Link 2: setpoint frames streamed to it
    retried: int = 0
    failed: int = 0
    last_command: dict | None = None
    latency_s: float | None = None
    clearance: dict | None = None     # now: the least centre distance to another robot and to the floor's edge, m
    stale: bool = False
    outcome: str | None = None        # the last packet's end (acked / failed), until the next is sent

    def ring(self) -> str:
        """The link state the camera overlay shows: the exchange in progress, else how the last one ended."""
        return self.link_state if self.link_state != "idle" else (self.outcome or "idle")

    def row(self) -> dict:
        return {"id": self.id, "status": self.status, "link_state": self.link_state, "sent": self.sent,
                "streamed": self.streamed,
                "acked": self.acked, "retried": self.retried, "failed": self.failed,
                "last_command": self.last_command, "latency_s": self.latency_s, "clearance": self.clearance}


class ViewCore:
    name = "view"
    inputs = (DETECTIONS, STATUS, LINK, COMMANDS, PROJECTOR, TRUTH)
    outputs = (COMMANDS,)

    def __init__(self, config: dict):
        self.layout = linkmod.command_layout(str(config.get("link", {}).get("layout", linkmod.DEFAULT_LAYOUT)))
        a = config.get("arena", {})
        rt = config.get("robot_types", {}).get(a.get("robot_type", "swarmbot"), {})
        # the clearance: by the truth on the simulated arena (its floor and radius), else by the camera's tags mapped
        # through the arena frame ([view] arena_frame: the file's content, the shell's reading) with the robot
        # type's radius; neither: none (detect's own pose is the camera's frame, not the floor's)
        radius = float(rt["body_radius"]) * float(rt["tag_size_m"]) if "body_radius" in rt else None
        af = config.get("view", {}).get("arena_frame")
        self.floor_frame = FloorFrame.from_arena_frame(af) if af else None
        self.clearance = (clearancemod.SessionClearance(self.floor_frame.floor, radius)
                          if radius and self.floor_frame else None)
        self.clearance_source: str | None = None
        self.robots: dict[int, Robot] = {}
        self.markers: dict = {"stamp_ns": None, "width": 0, "height": 0, "markers": []}
        self.projector: dict = {"width": 0, "height": 0, "spots": []}
        self.now_ns = 0
        self.queued_at: dict[str, int] = {}          # command_id -> stamp of its `queued` event
        self.request_layout: dict[str, str] = {}     # request_id -> layout (a packet's data bits)
        self.outcomes: dict[str, dict] = {}          # request_id -> its last link event (the page's own commands)
        self.acks: deque[tuple[int, int]] = deque()  # (stamp, data bits) of every ack in the window
        self.latencies: deque[tuple[int, float]] = deque()

    def robot(self, rid: int) -> Robot:
        if rid not in self.robots:
            self.robots[rid] = Robot(rid)
        return self.robots[rid]

    # ------------------------------------------------------------ messages in
    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        stamp = int(msg.get("stamp_ns") or 0)
        if topic == DETECTIONS:
            self.markers = {"stamp_ns": stamp, "frame_index": msg.get("frame_index"), "width": msg.get("width", 0),
                            "height": msg.get("height", 0), "markers": [_marker(m) for m in msg.get("markers", [])]}
            if self.clearance_source != "truth" and self.floor_frame is not None:
                self._clear({r: (x, y) for r, (x, y, _) in self.floor_frame.poses(msg.get("markers", [])).items()},
                            source="camera")
            self._advance(stamp)
        elif topic == TRUTH:
            if self.clearance_source != "truth":       # the truth knows better: start over by it
                sc = clearancemod.for_truth(msg, self.clearance.radius if self.clearance else None)
                if sc is None:
                    return []
                self.clearance = sc
            self._clear(*clearancemod.from_truth(msg), source="truth")
        elif topic == STATUS:
            for r in msg.get("robots", []):
                rob = self.robot(int(r["robot"]))
                rob.status, rob.link_state = r.get("status"), r.get("link_state", "idle")
                rob.stale = bool(r.get("stale"))
            self._advance(stamp)
        elif topic == LINK:
            self._link(msg, stamp)
        elif topic == COMMANDS:
            for c in msg.get("commands", []):
                rob = self.robot(int(c["robot"]))
                rob.last_command = {"left": c["left"], "right": c["right"], "ms": c["duration_ms"]}
                if c.get("request_id"):
                    self.request_layout[c["request_id"]] = c.get("layout") or self.layout.name
        elif topic == PROJECTOR:
            self.projector = {"frame_index": msg.get("frame_index"), "width": msg.get("width", 0),
                              "height": msg.get("height", 0),
                              "spots": [{"robot": s["robot"], "level": s["level"], "outline": s["outline"]}
                                        for s in msg.get("spots", [])]}
        return []

    def _link(self, msg: dict, stamp: int) -> None:
        rob, event, cid = self.robot(int(msg["robot"])), msg["event"], msg.get("command_id")
        if msg.get("stream"):        # Link 2: a setpoint stream's events are not packets
            rob.streamed += event == "streamed"
            return
        if event in COUNTED:
            setattr(rob, COUNTED[event], getattr(rob, COUNTED[event]) + 1)
        if event == "sent":
            rob.outcome = None
        elif event in ("acked", "failed"):
            rob.outcome = event
        if event == "queued" and cid:
            self.queued_at[cid] = stamp
        if event == "acked":
            bits = layout_data_bits(self.request_layout.get(cid, self.layout.name))
            self.acks.append((stamp, bits))
            t0 = self.queued_at.get(cid)
            if t0 is not None:
                rob.latency_s = (stamp - t0) / 1e9
                self.latencies.append((stamp, rob.latency_s))
        if event in ("acked", "failed") and cid:
            self.queued_at.pop(cid, None)
            self.request_layout.pop(cid, None)
        if cid in self.outcomes:
            self.outcomes[cid] = {"event": event, "attempt": msg.get("attempt"), "reason": msg.get("reason")}
        self._advance(stamp)

    def _clear(self, poses: dict, contacts: set | None = None, outside: set | None = None, *, source: str) -> None:
        if self.clearance is None or not poses:
            return
        self.clearance_source = source
        self.clearance.add(poses, contacts, outside)
        for rid, (dr, de) in clearancemod.least_distances(poses, self.clearance.floor).items():
            self.robot(rid).clearance = {"robot_m": clearancemod.finite(dr), "edge_m": clearancemod.finite(de)}

    def _advance(self, stamp: int) -> None:
        if stamp < self.now_ns - WINDOW_NS:          # time went back a minute or more: a replay started over
            self.acks.clear()
            self.latencies.clear()
            self.now_ns = stamp
        self.now_ns = max(self.now_ns, stamp)
        edge = self.now_ns - WINDOW_NS
        for q in (self.acks, self.latencies):
            while q and q[0][0] < edge:
                q.popleft()

    # ------------------------------------------------------------ what the page reads
    def table(self) -> list[dict]:
        """One row a robot seen and not stale (GET /api/robots)."""
        return [r.row() for _, r in sorted(self.robots.items()) if not r.stale]

    def overlay(self) -> dict:
        """What is drawn over the camera image: the detections with each robot's link state."""
        states = {rid: r.ring() for rid, r in self.robots.items()}
        return {**self.markers, "markers": [{**m, "link_state": states.get(m["id"], "idle")}
                                            for m in self.markers["markers"]]}

    def plots(self) -> dict:
        """The last minute: data bits acked per second (1 s bins) and every packet's latency, time in s before now."""
        n = WINDOW_NS // 1_000_000_000
        bins = [0] * n
        for t, bits in self.acks:
            i = int((self.now_ns - t) // 1_000_000_000)
            if 0 <= i < n:
                bins[n - 1 - i] += bits
        return {"now_s": self.now_ns / 1e9, "rate_bps": bins,
                "latency": [[round((t - self.now_ns) / 1e9, 3), round(v, 3)] for t, v in self.latencies],
                "clearance": self.session_clearance()}

    def session_clearance(self) -> dict | None:
        """The session's least distances, collisions and edge violations so far (by the truth, or by the camera
        through the arena frame, as `source` says)."""
        if self.clearance is None or self.clearance_source is None:
            return None
        return {"source": self.clearance_source,
                **{k: v for k, v in self.clearance.summary().items() if k != "robots"}}

    # ------------------------------------------------------------ commands out
    def command(self, body, request_id: str, stamp_ns: int) -> tuple[str, dict]:
        """A command from the page -> the request to publish, or BadRequest with the reason (nothing sent)."""
        if not isinstance(body, dict):
            raise BadRequest("the body must be a JSON object {\"robot\", \"left\", \"right\", \"ms\"}")
        missing = [k for k in ("robot", "left", "right", "ms") if k not in body]
        if missing:
            raise BadRequest(f"missing {', '.join(missing)}")
        for k in ("robot", "left", "right", "ms"):
            if not isinstance(body[k], int) or isinstance(body[k], bool):
                raise BadRequest(f"{k} must be an integer, not {body[k]!r}")
        robot = body["robot"]
        if robot not in self.robots or self.robots[robot].stale:
            seen = ", ".join(str(r["id"]) for r in self.table()) or "none"
            raise BadRequest(f"unknown robot {robot} (robots seen: {seen})")
        try:
            linkmod.encode(linkmod.Command(body["left"], body["right"], body["ms"]), self.layout)
        except linkmod.CommandError as e:
            raise BadRequest(f"{type(e).__name__}: {e}") from None
        self.outcomes[request_id] = {"event": "requested", "attempt": 0, "reason": None}
        while len(self.outcomes) > OUTCOMES_KEPT:
            self.outcomes.pop(next(iter(self.outcomes)))      # the oldest
        return COMMANDS, {"stamp_ns": stamp_ns, "tick_stamp_ns": None, "commands": [
            {"robot": robot, "left": body["left"], "right": body["right"], "duration_ms": body["ms"],
             "layout": self.layout.name, "request_id": request_id}]}


def _marker(m: dict) -> dict:
    led = m.get("led") or {}
    spot = m.get("spot") or {}
    return {"id": int(m["id"]), "corners": m["corners"], "centre": m["centre"],
            "spot": {"outline": spot["outline"]} if spot.get("outline") else None,
            "led": {"rgb": led.get("rgb"), "colour": led.get("colour")}}
