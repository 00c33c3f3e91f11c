"""The protocol core: detections + command requests -> bit schedule, link events, robot status (pure).

One `RobotLink` per robot, all independent: each robot has its own spot, so a hundred exchanges run in
the same projector frames. Per detections message (stamp S, the stamp of its camera frame) it emits one
`swarm/protocol/schedule` (possibly with no entries), the link events that happened, and one
`swarm/protocol/status`. New bits start at or after `horizon_frame` = the projector frame of the next camera
frame's stamp (plus `lead_frames` in real time, until the projector's frames say where it is): frames before it
are final.

Lockstep (config `lockstep`): detections stamped S are processed only together with the command batch whose
`tick_stamp_ns` is S, whichever arrives first; batches with a null tick are applied as they arrive. Without a
mission (`join_commands` false) an application may join the same way: a batch with `join` (its name) and a tick
is applied at once, and from the next camera frame on each waits for that application's batch ticked with its
stamp (so its answers land on the frame they answer, whatever the machine's load), until a batch with `join` and
`leave` releases them; any other application's batches (and a second joiner's) are applied as they arrive.

Real time, `projector_clock` "presented" (hardware: camera stamps are wall-clock times, the light is what the
screen really showed): each `swarm/project/frame` says when it went on screen and how many refreshes the display
missed before it. A camera stamp is placed on the frames' timeline through the latest presented frame (so frames
follow the panel's own refresh and the missed refreshes, not a fixed 60 Hz from an epoch), and a packet inside
which a refresh was missed (a bit stretched, the rest shifted) gets no ACK: it is retried. "frames" (the simulated
arena, lit by the frame messages, its stamps in frame time): frame index and time are the same thing.

Real time, either clock: the projector's own frames also say where it is now, and no new bit is planned before
the latest frame it presented + the margin (the schedule's way to the projector: `projector_margin_frames`, wider
by a frame each time the projector counts an entry late, up to `projector_margin_max_frames`), however old the
detections are, and no later: the camera's horizon + `lead_frames` (the lead makes up for a camera frame's
detections coming after its stamp) is where bits start only until the projector is heard from. Both at once would
put every bit a lead beyond the present and every ACK past the robot's deadline; from the camera alone a loaded
machine's entries would reach the projector late (docs/realtime.md "The protocol's horizon").
Real time, once the projector is heard from, a command to an idle robot seen clear in the latest detections starts
as it arrives (the mission answers a detections message: waiting for the next would cost a camera period).
`round_trip_s` (measured by `up` on hardware: a pattern on screen to the first camera frame stamped showing it) is
how much older than its stamp the light in a camera frame is: stamps are moved back by it, so the checksum window
is judged on the light the robot really showed.
"""
from __future__ import annotations

import math

from swarmlight import colours
from swarmlight import config as configmod
from swarmlight import link as linkmod
from swarmlight import tiles, topics

from .link_state import CHECKSUM as CHECKSUM_COLOURS, Pending, RobotLink
from .owners import Owners
from .stream import RobotStream

DETECTIONS = topics.DETECT_MARKERS
LEDS = topics.DETECT_LEDS       # real time: the LEDs of a camera frame, before its detections
COMMANDS = topics.APP_COMMAND
SCHEDULE = topics.PROTOCOL_SCHEDULE
LINK = topics.PROTOCOL_LINK
STATUS = topics.PROTOCOL_STATUS
PROJECTED = topics.PROJECT_FRAME
CLOCK = topics.PROTOCOL_CLOCK   # real time, presented: the wall clock, a reading the shell hands the core before each
                                 # detections, LEDs and commands message (logged: replay --check hands the same)
KEEP_STRETCHED_FRAMES = 3600     # missed refreshes remembered this many frames back (a minute at 60 Hz)
STATUS_OF_COLOUR = {c: s for s, c in colours.STATUS_COLOURS.items()}

# the margin narrows by a frame after this many projector frames with no entry late (10 s at 60 Hz)
MARGIN_CALM_FRAMES = 600
# a schedule made now reaches the projector in time for a frame presented at least this long from now: the
# protocol's step and the bus (1-2 ms), the projector building the frame before it is due (2-5 ms), to spare
REACH_NS = 8_000_000
PROTOCOL_DEFAULTS = {"lead_frames": 3, "projector_margin_frames": 2, "projector_margin_max_frames": 8,
                     "round_trip_s": 0.0, "min_confidence": 0.3, "checksum_frames": 1, "queue_limit": 32,
                     "resolve_attempts": 16, "confirm_sightings": 1}


class ProtocolCore:
    name = "protocol"
    inputs = (DETECTIONS, COMMANDS)
    outputs = (SCHEDULE, LINK, STATUS)

    def __init__(self, config: dict):
        proj, cam = config.get("projector", {}), config.get("camera", {})
        link = config.get("link", {})
        prot = {**PROTOCOL_DEFAULTS, **config.get("protocol", {})}
        self.timing = linkmod.LinkTiming.from_config(link, proj.get("refresh_hz", 60.0), cam.get("fps", 30.0),
                                                     linkmod.slots_per_refresh(proj))
        self.planes = self.timing.planes    # the project service's frame k holds slots k x planes ..
        # the commands' layout: a dual receiver's ("setpoint+motion8crc") is its command layout; its stream's frames
        # are the setpoint layout's (stream.py)
        self.layout = linkmod.command_layout(str(link.get("layout", linkmod.DEFAULT_LAYOUT)))
        self.lockstep = bool(config.get("lockstep", prot.get("lockstep", False)))
        # lockstep: each camera frame waits for the mission's batch answering it; false (`up --no-mission`): no
        # batch answers the frames, an application's commands are applied as they arrive
        self.join = self.lockstep and bool(prot.get("join_commands", True))
        self.lead = 0 if self.lockstep else int(prot["lead_frames"])
        # the schedule's way to the projector: from projector_margin_frames, a frame wider each time the projector
        # says an entry came late (its frames count them), a frame narrower after MARGIN_CALM_FRAMES without one
        self.margin_min = self.margin = int(prot["projector_margin_frames"])
        self.margin_max = max(self.margin_min, int(prot["projector_margin_max_frames"]))
        self.late_seen: int | None = None
        self.calm_since = 0
        self.min_conf = float(prot["min_confidence"])
        self.checksum_frames = int(prot["checksum_frames"])
        self.queue_limit = int(prot["queue_limit"])
        self.resolve_attempts = int(prot["resolve_attempts"])
        self.spot_margin = float(prot.get("spot_margin", 1.0))
        # a tag is a robot to send to once seen in this many consecutive detections, each within a tag side of
        # where it was in the one before: a false tag (a frame's misreading) never gets a packet
        self.confirm_sightings = int(prot["confirm_sightings"])
        self.sightings: dict[int, tuple[int, tuple[float, float]]] = {}   # robot -> (run length, last centre)
        self.links: dict[int, RobotLink] = {}
        self.streams: dict[int, RobotStream] = {}   # robots an application streams setpoints to (Link 2)
        self.clear: set[int] = set()             # robots seen clear of the others in the latest detections
        self.robots: dict[int, dict] = {}        # robot -> {first_seen_ns, last_pulse_ns, status}
        self.pending_dets: dict[int, dict] = {}  # lockstep: detections waiting for their batch
        self.pending_cmds: dict[int, dict] = {}  # lockstep: batches waiting for their detections
        self.app: str | None = None              # lockstep, no mission: the application the frames wait for
        self.n_commands = 0
        self.last_stamp = None
        self.repeated = 0                        # lockstep inputs whose stamp was answered already
        self.last_schedule: list = []
        clock = config.get("projector_clock", "frames")
        if clock not in ("frames", "presented"):
            raise ValueError(f"protocol: projector_clock {clock!r}: expected frames or presented")
        self.follow_presented = clock == "presented" and not self.lockstep
        if not self.lockstep:     # the projector's frames only when they matter (256 spots at 60 Hz otherwise)
            self.inputs = (DETECTIONS, COMMANDS, PROJECTED, LEDS)
        # the shell's clock readings (swarmlight/service.py run_core): (their topic, the inputs they come before)
        self.clock = (CLOCK, (DETECTIONS, COMMANDS, LEDS)) if self.follow_presented else None
        self.now_ns: int | None = None
        self.round_trip_ns = 0 if self.lockstep else int(round(float(prot["round_trip_s"]) * 1e9))
        # a robot that stopped is seen standing, and its spot placed there, after a camera frame, the light's way
        # to the camera (round_trip) and its detections' (the lead)
        self.settle_frames = self.lead * self.planes + math.ceil((self.timing.camera_period_ns + self.round_trip_ns)
                                                   * self.timing.slot_hz / 1e9)
        self.presented_ref: tuple[int, int] | None = None   # (frame index, wall ns it went on screen), latest
        self.projected: int | None = None                   # real time: the latest frame index the projector showed
        self.stretched: list[int] = []   # frames k whose previous frame stayed on screen longer (missed refreshes)
        self.owners = Owners(config)     # tiled arenas: each robot's tile, each entry its tile (docs/tiles.md)

    # ------------------------------------------------------------ the core interface
    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if topic == CLOCK:
            self.now_ns = int(msg["now_ns"])
            return []
        if topic == LEDS:
            return [] if self.lockstep or self.projected is None else self._leds(msg)
        if topic == PROJECTED:
            if not self.lockstep:     # in slots: the refresh's first
                k = int(msg["frame_index"]) * self.planes
                self.projected = max(k, self.projected if self.projected is not None else -1)
                self._adapt_margin(int(msg["frame_index"]), msg.get("late_entries"))
            if self.follow_presented:
                self._presented(msg)
            return []
        if topic == COMMANDS and msg.get("join") is not None:
            return self._joined(msg)
        if self.lockstep and self.last_stamp is not None:
            # a camera frame sent again after a restart: its stamp was answered already
            stamp = msg.get("tick_stamp_ns") if topic == COMMANDS else msg.get("stamp_ns")
            if stamp is not None and stamp <= self.last_stamp:
                self.repeated += 1
                # the latest camera frame sent again (a service was restarted): its schedule may never have
                # reached the projector, so send it again; the rest was answered already
                return list(self.last_schedule) if topic == DETECTIONS and stamp == self.last_stamp else []
        if topic == COMMANDS:
            tick = msg.get("tick_stamp_ns")
            if not self.join or tick is None:
                return self._commands(msg, self._now(msg))
            if tick in self.pending_dets:
                det = self.pending_dets.pop(tick)
                return self._commands(msg, tick) + self._detections(det)
            self.pending_cmds[tick] = msg
            return []
        if topic == DETECTIONS:
            stamp = int(msg["stamp_ns"])
            if not self.join:
                if self.last_stamp is not None and stamp <= self.last_stamp:
                    self.repeated += 1   # several detect workers: an older frame overtaken by a newer one
                    return []
                if self.app is not None:          # an application answers every frame: wait for its batch
                    if stamp in self.pending_cmds:
                        return self._commands(self.pending_cmds.pop(stamp), stamp) + self._detections(msg)
                    self.pending_dets[stamp] = msg
                    return []
                return self._detections(msg)
            if stamp in self.pending_cmds:
                return self._commands(self.pending_cmds.pop(stamp), stamp) + self._detections(msg)
            self.pending_dets[stamp] = msg
            return []
        return []

    def _joined(self, msg: dict) -> list[tuple[str, dict]]:
        """A batch of an application that joins the lockstep (see the module's doc)."""
        untick = {**msg, "tick_stamp_ns": None}
        if not self.lockstep or self.join:       # real time, or the mission answers the frames: as they arrive
            return self._commands(msg, self._now(untick))
        app, tick = str(msg["join"]), msg.get("tick_stamp_ns")
        if msg.get("leave"):
            out = self._commands(msg, self._now(untick))
            if self.app == app:
                self.app = None
                for s in sorted(self.pending_dets):
                    out += self._detections(self.pending_dets.pop(s))
                self.pending_cmds.clear()
            return out
        if self.app is None:
            self.app = app                       # the frames wait for it from the next one on
            return self._commands(msg, self._now(untick))
        if self.app != app or tick is None or (self.last_stamp is not None and int(tick) <= self.last_stamp):
            return self._commands(msg, self._now(untick))     # another application's, or its frame went on
        tick = int(tick)
        if tick in self.pending_dets:
            return self._commands(msg, tick) + self._detections(self.pending_dets.pop(tick))
        self.pending_cmds[tick] = msg
        return []

    # ------------------------------------------------------------ inputs
    def _adapt_margin(self, k: int, late: int | None) -> None:
        if late is None:
            return
        if self.late_seen is not None and late > self.late_seen:
            self.margin, self.calm_since = min(self.margin_max, self.margin + 1), k
        elif k - self.calm_since >= MARGIN_CALM_FRAMES:
            self.margin, self.calm_since = max(self.margin_min, self.margin - 1), k
        self.late_seen = late

    def _presented(self, msg: dict) -> None:
        k = int(msg["frame_index"]) * self.planes
        if msg.get("presented_ns") is not None:
            self.presented_ref = (k, int(msg["presented_ns"]))
        if msg.get("missed"):
            self.stretched.append(k)
        while self.stretched and self.stretched[0] < k - KEEP_STRETCHED_FRAMES:
            self.stretched.pop(0)

    def _horizon(self) -> int:
        """Real time: the first frame new bits may start in, the projector's present frame + the margin. With the
        clock (CLOCK), the first frame that goes on screen REACH_NS or more from now (by the latest presented frame's
        time), wider by as many frames as the margin has widened, and never more than a frame sooner than the
        present frame + the margin: the margin is for a schedule made late in a refresh, one made early in it is in
        time for the frame before (about half are), and one made from a present frame already old (the protocol
        behind its inputs) starts where the projector still is: the loop's first schedule, a sync for each of 8
        robots, reached the projector late in 2 of 4 emulated runs with the margin's frame alone, in none of 9
        since. Late all the same (a stall after the reading), the projector counts the entry late and the margin
        widens, as for any late entry."""
        P = self.planes                     # the margin counts refreshes, the horizon slots (a refresh's first)
        k = self.projected + self.margin * P
        ref = self.presented_ref
        if self.now_ns is None or ref is None:
            return k
        reach = ref[0] + P * math.ceil((self.now_ns + REACH_NS - ref[1]) * self.timing.refresh_hz / 1e9)
        return max(reach + (self.margin - self.margin_min) * P, k - P)

    def frame_time(self, stamp_ns: int) -> int:
        """A camera stamp on the frames' timeline (frame k starts at frame_start_ns(k)): the same in frame time;
        through the latest presented frame when following the screen."""
        if not self.follow_presented or self.presented_ref is None:
            return stamp_ns - self.round_trip_ns
        k, presented = self.presented_ref
        return self.timing.frame_start_ns(k) + (stamp_ns - self.round_trip_ns - presented)

    def _now(self, msg: dict) -> int:
        s = msg.get("tick_stamp_ns")
        return int(s if s is not None else (self.last_stamp if self.last_stamp is not None else msg.get("stamp_ns", 0)))

    def _link(self, robot: int) -> RobotLink:
        if robot not in self.links:
            self.links[robot] = RobotLink(robot, self.timing, self.checksum_frames, self.min_conf,
                                          self.resolve_attempts, self.settle_frames)
        return self.links[robot]

    def _setpoints(self, msg: dict, stamp: int) -> list[tuple[str, dict]]:
        """A batch's setpoints: each robot's stream asked to send it (services/protocol/stream.py)."""
        out = []
        for s in msg.get("setpoints", []):
            robot = int(s["robot"])
            if robot not in self.streams:
                self.streams[robot] = RobotStream(robot, self.timing)
            self._link(robot)
            ev = self.streams[robot].ask(s, self.frame_time(stamp))
            if ev is not None:
                out.append((LINK, {"stamp_ns": stamp, **ev}))
        return out

    def _commands(self, msg: dict, stamp: int) -> list[tuple[str, dict]]:
        out = self._setpoints(msg, stamp)
        for c in msg.get("commands", []):
            robot = int(c["robot"])
            self.n_commands += 1
            cid = c.get("request_id") or f"r{robot}-{self.n_commands}"
            rl = self._link(robot)
            try:
                lay = linkmod.get_layout(c.get("layout") or self.layout)
                cmd = linkmod.Command(c["left"], c["right"], c["duration_ms"])
                linkmod.encode(cmd, lay)           # raises if the layout cannot carry it
                self.timing.validate(lay.frame_slots)   # ... or if its frame is too long for the [link] timing
            except (ValueError, KeyError) as e:
                out.append((LINK, {"stamp_ns": stamp, **rl._event("failed", None, reason=f"rejected: {e}"),
                                   "command_id": cid}))
                continue
            if len(rl.queue) >= self.queue_limit:
                out.append((LINK, {"stamp_ns": stamp, **rl._event("failed", None, reason=f"queue full "
                                   f"({self.queue_limit} commands)"), "command_id": cid}))
                continue
            p = Pending(cid, cmd, lay, "",      # its checksum colour once its seq is chosen (RobotLink._next)
                        not_after_ns=None if c.get("expires_ns") is None else self.frame_time(int(c["expires_ns"])))
            out += [(LINK, {"stamp_ns": stamp, **e}) for e in rl.enqueue(p)]
        if self.projected is not None:
            # real time, the projector heard from: a command to an idle robot seen clear in the latest detections
            # starts now, at the projector's present frame + the margin, not a camera frame later (the mission
            # answers a detections message: the next is a whole camera period away)
            horizon = self._horizon()
            entries = []
            # (a streamed robot's command waits for its detections: the stream's frame in flight, its colour)
            for robot in sorted({int(c["robot"]) for c in msg.get("commands", [])} & self.clear - set(self.streams)):
                e, ev = self.links[robot].start(horizon, self.frame_time(stamp))
                entries += e
                out += [(LINK, {"stamp_ns": stamp, **x}) for x in ev]
            if entries:
                out.append((SCHEDULE, {"stamp_ns": stamp, "based_on_stamp_ns": self.last_stamp,
                                       "horizon_frame": horizon, "entries": self.owners.tag(entries)}))
        return out

    def _leds(self, msg: dict) -> list[tuple[str, dict]]:
        """Detect's LEDs of a camera frame, before its detections: a robot showing the checksum colour expected
        gets its ACK now (RobotLink.early_checksum), a tag pass sooner; the rest waits for the detections."""
        S = int(msg["stamp_ns"])
        T, horizon = self.frame_time(S), self._horizon()
        entries, out = [], []
        for led in msg.get("leds", []):
            rl = self.links.get(int(led["id"]))
            if rl is None:
                continue
            e, ev = rl.early_checksum(T, horizon, led.get("colour"), float(led.get("confidence") or 0.0),
                                      self.stretched)
            entries += e
            out += [(LINK, {"stamp_ns": S, **x}) for x in ev]
        if entries:
            out.append((SCHEDULE, {"stamp_ns": S, "based_on_stamp_ns": self.last_stamp, "horizon_frame": horizon,
                                   "entries": self.owners.tag(entries)}))
        return out

    def _detections(self, msg: dict) -> list[tuple[str, dict]]:
        t = self.timing
        S = int(msg["stamp_ns"])
        self.last_stamp = S
        T = self.frame_time(S)
        # the first frame that starts at or after the next camera frame (within the period's rounding): the frames
        # before it light that camera frame, so they are final now, or a camera faster than the projector would
        # wait for a frame whose schedule waits for it
        horizon = t.refresh_slot_at_or_after(T + t.camera_period_ns - 1) + self.lead * self.planes
        if self.projected is not None:     # real time: the projector says where it is: its present frame + the margin
            horizon = self._horizon()
        seen: dict[int, tuple[str | None, float]] = {}
        for m in msg.get("markers", []):
            led = m.get("led") or {}
            name, conf = led.get("colour"), float(led.get("confidence") or 0.0)
            if name is None and led.get("rgb") is not None:
                name, conf = colours.classify(led["rgb"])
            seen[int(m["id"])] = (name, conf)
            r = self.robots.setdefault(int(m["id"]), {"first_seen_ns": S, "last_pulse_ns": None, "status": "unknown"})
            r["last_seen_ns"] = S
            if name in STATUS_OF_COLOUR and conf >= self.min_conf:
                r["last_pulse_ns"], r["status"] = S, STATUS_OF_COLOUR[name]
            self._link(int(m["id"]))
        self._sighted(msg.get("markers", []))
        self.owners.update(msg, horizon, lambda r: self.links[r].attempt is not None)
        crowded = overlapping_spots(msg.get("markers", []), self.spot_margin)
        entries, out = [], []
        self.clear = set()
        for robot in sorted(self.links):
            colour, conf = seen.get(robot, (None, 0.0))
            rl, st = self.links[robot], self.streams.get(robot)
            # a new frame only to a robot seen now, steady, whose spot lights no other robot's panel
            alone = (robot in seen and robot not in crowded
                     and self.sightings.get(robot, (0,))[0] >= self.confirm_sightings)
            # ... and no packet to one showing a checksum colour we are not waiting for: it is waiting for an ACK
            # (of a frame it made out of stray light) and would take our header's 1 for it; a streamed robot shows
            # those colours for the setpoint it runs
            waiting = (colour in CHECKSUM_COLOURS and conf >= self.min_conf and rl.attempt is None
                       and st is None)
            clear = alone and not waiting
            if clear:
                self.clear.add(robot)
            may_start = True
            if st is not None:
                sure = conf >= self.min_conf
                out += [(LINK, {"stamp_ns": S, **x}) for x in st.seen(colour, sure, t.frame_of(T))]
                if colour in CHECKSUM_COLOURS and sure and robot in self.robots:
                    self.robots[robot]["running_ns"] = S     # running a setpoint: alive, its status pulse waits
                may_start = self._clash_free(rl, st, T, colour if sure else None, out, S)
                if rl.attempt is not None or (may_start and (rl.current is not None or rl.queue)):
                    # a command first, after the frame in flight; no setpoint frame until its exchange is over (a
                    # setpoint's header in the ACK wait would be taken for the ACK) or its retry time
                    rl.next_free_frame = max(rl.next_free_frame, st.busy_until())
                else:
                    e, ev = st.step(T, horizon, alone, rl.next_free_frame)
                    entries += e
                    out += [(LINK, {"stamp_ns": S, **x}) for x in ev]
            e, ev = rl.step(T, horizon, colour, conf, clear and may_start, self.stretched)
            entries += e
            out += [(LINK, {"stamp_ns": S, **x}) for x in ev]
        sched = {"stamp_ns": S, "based_on_stamp_ns": S, "horizon_frame": horizon, "entries": self.owners.tag(entries)}
        self.last_schedule = [(SCHEDULE, sched)]
        return [(SCHEDULE, sched)] + out + [(STATUS, self._status(S))]

    def _clash_free(self, rl: RobotLink, st: RobotStream, T: int, colour: str | None, out: list, S: int) -> bool:
        """A streamed robot's next exchange may start: the robot shows no setpoint colour that is the command's
        checksum colour (it would read as the checksum of a command the robot missed: an ACK to a robot that never
        decoded it). A clash with the setpoint being streamed gives it the next counter that does not clash
        (RobotStream.recolour); the exchange then waits until the robot is seen showing neither."""
        if rl.attempt is not None:
            return True
        expected = rl.next_expected()
        if expected is None:
            return True
        if st.active(T) and linkmod.setpoint_colour(st.want) == expected:
            out.append((LINK, {"stamp_ns": S, **st.recolour(expected)}))
        return colour != expected and st.may_show(T) != expected

    def _sighted(self, markers: list[dict]) -> None:
        """Each tag's run of consecutive sightings at a steady place (within its own side of the last centre)."""
        runs = {}
        for m in markers:
            rid, c = int(m["id"]), m.get("centre") or [0.0, 0.0]
            cs = m.get("corners") or [c, c]
            side = max(1.0, ((cs[1][0] - cs[0][0]) ** 2 + (cs[1][1] - cs[0][1]) ** 2) ** 0.5)
            n, last = self.sightings.get(rid, (0, None))
            steady = last is not None and ((c[0] - last[0]) ** 2 + (c[1] - last[1]) ** 2) ** 0.5 <= side
            runs[rid] = ((n + 1) if steady else 1, (float(c[0]), float(c[1])))
        self.sightings = runs

    def _status(self, S: int) -> dict:
        period = int(self.timing.status_period_s * 1e9)
        now_frame = self.timing.frame_of(self.frame_time(S))
        robots = []
        for robot in sorted(set(self.robots) | set(self.links)):
            r = self.robots.get(robot, {"first_seen_ns": S, "last_pulse_ns": None, "status": "unknown"})
            ref = max(r["last_pulse_ns"] if r["last_pulse_ns"] is not None else r["first_seen_ns"],
                      r.get("running_ns") or 0)
            rl, st = self.links.get(robot), self.streams.get(robot)
            state = rl.state(now_frame) if rl else "idle"
            if st is not None and st.active(self.frame_time(S)) and state == "idle":
                state = "streaming"
            robots.append({"robot": robot, "status": r["status"], "link_state": state,
                           "stale": S - ref > 2 * period, "last_pulse_ns": r["last_pulse_ns"],
                           "lost": S - r.get("last_seen_ns", S) > LOST_AFTER_NS,
                           "queued": len(rl.queue) + (rl.current is not None and not rl.current.sync) if rl else 0,
                           **({"setpoint": {**st.want.as_dict(), "shown": st.shown,
                                            "frames_sent": st.frames_sent}} if st is not None and st.want else {})})
        return {"stamp_ns": S, "robots": robots}


LOST_AFTER_NS = 1_000_000_000   # a robot no camera saw for this long is reported lost (a tile host that died, a
#                                 robot carried off the floor); the camera seeing it again ends it


def core_config(cfg: dict, realtime: bool = False, epoch: str = "unix") -> dict:
    """The core's config from the whole configuration and the shell's options: lockstep unless --realtime; in real
    time on wall-clock stamps (--epoch unix: a camera) it follows the frames the projector presented."""
    conf = configmod.core_sections(cfg, ("projector", "camera", "link", "protocol"))
    if tiles.layout_of(cfg):        # [tiles] only where it changes anything: the default config as it was
        conf["tiles"] = dict(tiles.section(cfg))
    conf["lockstep"] = not realtime
    conf["projector_clock"] = "presented" if realtime and epoch == "unix" else "frames"
    return conf


def overlapping_spots(markers: list[dict], margin: float = 1.0) -> set[int]:
    """Ids whose spot would light another robot's panel: a bit meant for one would light the other's panel, so
    it gets no new packet until they are apart (a false tag detection between robots is the usual culprit).

    Where detect gives the panel's radius (spot.panel_radius, camera px; detect clips each spot off the other
    robots' panels, so robots that touch still get their packets), a spot is crowded when its outline comes
    within panel_radius x margin of another robot's panel centre; without it, when the discs around two spot
    outlines (their radius x margin) touch."""
    import cv2
    import numpy as np
    ids, cs, rs, outs, prs = [], [], [], [], []
    for m in markers:
        spot = m.get("spot")
        if spot and spot.get("outline"):
            o = np.asarray(spot["outline"], float)
            c = o.mean(axis=0)
            ids.append(int(m["id"]))
            cs.append(np.asarray(spot.get("centre") or c, float))
            rs.append(float(np.sqrt(((o - c) ** 2).sum(axis=1)).max()))
            outs.append(o.astype(np.float32))
            prs.append(spot.get("panel_radius"))
    if len(ids) < 2:
        return set()
    c = np.asarray(cs)
    d = np.sqrt(((c[:, None, :] - c[None, :, :]) ** 2).sum(axis=2))
    if all(p is not None for p in prs):
        pr = np.asarray(prs, float) * margin
        near = d < np.asarray(rs)[:, None] + pr[None, :]
        np.fill_diagonal(near, False)
        hit = set()
        for i, j in np.argwhere(near):
            # signed distance of panel j's centre to spot i's outline (> 0 inside)
            if cv2.pointPolygonTest(outs[i], (float(c[j, 0]), float(c[j, 1])), True) > -pr[j]:
                hit.add(ids[i])
        return hit
    r = np.asarray(rs) * margin
    hit = d < (r[:, None] + r[None, :])
    np.fill_diagonal(hit, False)
    return {ids[i] for i in np.nonzero(hit.any(axis=1))[0]}
