"""The default mission: an application that sends every robot it sees a stream of varied motion commands.

It answers each detections message with one command batch (possibly empty) stamped with the detections'
stamp, so in lockstep the protocol can join the two and a run is the same on every replay. Each robot's
commands come from its own seeded generator, so the stream does not depend on which robots are seen when.
A robot's next command waits until it was seen confirming the last one (the command's checksum colour, then
yellow, as the protocol sees them: a yellow alone may be a sync's) and driving it out (follow_motion): the link
takes what it takes (0.3 s in lockstep, most of a second through a real camera and projector), and requests never queue
up behind a slow link. A robot seen showing the low-battery status (red) is left alone until it is seen idle (green)
again: it is the base station's to charge (the keep-alive policy, swarmlight/apps/keep_alive.py), and back to its
task after.

[mission] mode = "setpoints" streams instead (Link 2): every robot seen gets a wheel setpoint, a new one every
setpoint_period_s from its own generator (a random arc, then the same arc backwards: robots stay near where they
started), asked again in every batch so its stream holds. mode = "both" (a dual receiver, [link] layout =
"setpoint+motion8crc"): every robot gets the stream and the commands, each paced as in its own mode; a command
drives over the running setpoint, which resumes after it (docs/protocol.md "One robot, both kinds of frame").

The safety filter (on by default; `[safety] enabled = false` turns it off, as for every controller): each
command's move goes through swarmlight/safety.py MoveFilter before it is sent: the nearest quantised move whose
whole swept path keeps the robot two bodies and the margin from every other robot (where it stands, or the whole
path of a move it was sent and may still be driving, until the camera saw it confirm and the move's time is out)
and inside the floor; none: the robot waits and its next command is drawn a gap later. The poses and the floor in
metres: swarmlight/floor.py (on the simulated arena fitted once from the arena's truth, the floor's tape
measure; on hardware the arena frame file). No floor frame: the moves go unfiltered, said once. In the setpoint mode
each batch's setpoints go through the barrier-certificate filter (swarmlight/safety.py SafetyFilter, the Swarm's own:
swarmlight/velocity.py, its latency the link's) as velocities: the nearest safe ones, as whole setpoint levels.
"both" (the dual receiver's link test: commands over a stream) is not filtered.
"""
from __future__ import annotations

import random

import numpy as np

from swarmlight import colours
from swarmlight import logs
from swarmlight import link as linkmod
from swarmlight.drive import Drive
from swarmlight.lockstep import LatestAnswer
from swarmlight import safety
from swarmlight import topics
from swarmlight import velocity

from swarmlight.floor import FloorFrame

# Varied motion8-expressible commands: straight forward/back and spins both ways, every speed and duration.
KINDS = ("forward", "reverse", "spin_cw", "spin_ccw")


class MissionCore:
    name = "mission"
    inputs = (topics.DETECT_MARKERS, topics.ARENA_TRUTH)
    outputs = (topics.APP_COMMAND,)

    def __init__(self, config: dict):
        m = config.get("mission", {})
        self.seed = int(m.get("seed", config.get("arena", {}).get("seed", 0)))
        self.settle_ns = int(float(m.get("settle_s", 0.3)) * 1e9)     # wait after a robot is first seen
        self.exchange_ns = int(float(m.get("exchange_s", 0.35)) * 1e9)  # follow_motion off: a command this often
        # follow_motion: no yellow seen within this after a command (a failed packet, a missed confirmation): the
        # robot's next command goes as if it had been confirmed then
        self.confirm_timeout_ns = int(float(m.get("confirm_timeout_s", 6.0)) * 1e9)
        self.gap_ns = int(float(m.get("gap_s", 0.15)) * 1e9)
        # follow_motion: the next command after the last motion ends (robots act out every command); off: a
        # command every exchange_s whatever the robots do (a saturated link, for the link benchmark)
        self.follow_motion = bool(m.get("follow_motion", True))
        # follow_motion with a layout whose check catches every 1-3 slot error (a CRC): the next command is sent
        # while the robot still drives the last, to arrive as it ends (a frame lit on a moving panel may fail, never
        # pass wrong; parity lets 18 % of double errors through, so the paper's layouts wait for the motion's end)
        lay = linkmod.command_layout(str(config.get("link", {}).get("layout", "motion8")))   # a dual's: its command one
        self.overlap = lay.check != "parity" and bool(m.get("overlap_motion", True))
        if str(m.get("mode", "commands")) == "both":
            self.overlap = False     # the stream's time is between an exchange and the next: none while one overlaps
        refresh = float(config.get("projector", {}).get("refresh_hz", 60.0))
        fps = float(config.get("camera", {}).get("fps", 30.0))
        self.exchange_est_ns = int(((lay.slots if lay.ack else lay.frame_slots) / refresh + 2 / fps) * 1e9)
        self.min_speed = int(m.get("min_speed", 2))
        # a tag must be seen in min_sightings of the last `window` camera frames to count as a robot: a false
        # detection between robots comes and goes, a robot stays
        self.min_sightings = int(m.get("min_sightings", 10))
        self.window = int(m.get("window", 15))
        self.recent: list[set[int]] = []
        self.layout = lay.name
        self.next_ns: dict[int, int] = {}
        self.count: dict[int, int] = {}
        self.last_kind: dict[int, str] = {}
        self.latest = LatestAnswer()
        self.leave_low = bool(m.get("leave_low_battery", True))
        self.min_conf = float(config.get("protocol", {}).get("min_confidence", 0.3))
        self.left_alone: set[int] = set()        # robots seen red, not yet seen green again
        # robot -> [stamp of its last command, its motion ns, its checksum colours (either seq), one seen since]
        self.awaiting: dict[int, list] = {}
        # "commands": stop-and-wait moves; "setpoints": wheel setpoints streamed to every robot (Link 2), a new one
        # every setpoint_period_s, asked again each camera frame so the stream holds; "both": the two to every robot
        self.mode = str(m.get("mode", "commands"))
        if self.mode not in ("commands", "setpoints", "both"):
            raise ValueError(f"[mission] mode = {self.mode!r}: commands, setpoints or both")
        self.setpoint_ns = int(float(m.get("setpoint_period_s", 0.5)) * 1e9)
        # the stream's own pacing and generator ("both": apart from the commands'; "setpoints": the same dicts)
        self.sp_next_ns = self.next_ns if self.mode == "setpoints" else {}
        self.sp_count = self.count if self.mode == "setpoints" else {}
        self.hold_ms = int(m.get("setpoint_hold_ms", 1000))
        self.wheels: dict[int, tuple[int, int]] = {}
        # the safety filter of the moves ([safety] enabled), on the floor frame (swarmlight/floor.py)
        self.config = config
        self.filter_on = bool(config.get("safety", {}).get("enabled", True)) and self.mode != "both"
        a = config.get("arena", {})
        rt = config.get("robot_types", {}).get(a.get("robot_type", "swarmbot"), {})
        self.tag_m = float(rt.get("tag_size_m", 0.04))
        self.unit = float(a.get("wheel_speed_mps", 0.02))
        self.drive = Drive(self.unit, float(a.get("wheel_base_m", 0.15)))
        self.frame: FloorFrame | None = None
        self.guard: safety.MoveFilter | None = None           # commands: each move's swept path
        self.barrier: safety.SafetyFilter | None = None        # setpoints: the velocities of every robot at once
        self.level_mps = 7 * self.unit / linkmod.SETPOINT_MAX  # a setpoint level, m/s
        if self.filter_on and m.get("arena_frame"):
            self._use(FloorFrame.from_arena_frame(m["arena_frame"]))
        self.first_stamp: int | None = None            # the first detections with tags: the frame is fitted on it
        self.first_markers: list | None = None
        self.truths: dict[int, dict] = {}
        self.pose: dict[int, tuple[float, float, float]] = {}     # each robot's last pose seen, metres
        self._standing: dict[int, tuple] = {}      # robot -> (its pose, the Region where it stands)
        self.forgotten = 0                          # poses dropped: inside the body of a robot seen since
        # robot -> its moves sent that it may still be driving: [Region, until_ns, end pose, end heading error, move]
        self.moves: dict[int, list] = {}
        self.slack_ns = int(2 / fps * 1e9)              # a confirmed move is over this long after its time
        self.turn_late_s = 3 / fps                      # a confirmed move may have turned this long already
        self.said_unfiltered = False
        self.filtered = {"sent": 0, "smaller": 0, "waits": 0}

    def _use(self, frame: FloorFrame) -> None:
        self.frame = frame
        if self.mode == "setpoints":
            self.barrier = safety.SafetyFilter(velocity.safety_config(self.config, frame.floor))
        else:
            self.guard = safety.MoveFilter(safety.SafetyConfig.from_config(self.config, frame.floor), self.unit)

    def _unfiltered(self) -> None:
        if not self.said_unfiltered:
            self.said_unfiltered = True
            logs.get(self.name).warning("mission: no floor frame (no arena truth, no [mission] arena_frame): "
                                        "its moves go unfiltered")

    def _truth(self, msg: dict) -> None:
        """The arena's ground truth (the simulated arena only): the floor frame, fitted once on the first
        detections with tags (whichever of the two messages comes second)."""
        if self.frame is not None or not self.filter_on:
            return
        if self.first_stamp is None:
            if len(self.truths) < 8:
                self.truths[msg["stamp_ns"]] = msg
            return
        if msg["stamp_ns"] == self.first_stamp:
            self._fit(msg)

    def _fit(self, truth: dict) -> None:
        frame = FloorFrame.from_truth(self.first_markers or [], truth, self.tag_m)
        if frame is not None:
            self._use(frame)
        self.truths.clear()

    def _first(self, msg: dict) -> None:
        if self.first_stamp is not None or not msg.get("markers") or not self.filter_on or self.frame is not None:
            return
        self.first_stamp, self.first_markers = msg["stamp_ns"], msg["markers"]
        if msg["stamp_ns"] in self.truths:
            self._fit(self.truths[msg["stamp_ns"]])
        else:
            self.truths.clear()

    def _anchor(self, rid: int, mv: list) -> None:
        """The move MV, confirmed now, from where the camera sees the robot start it (a camera frame late at
        most: padded by its speed over 2 camera periods): a move sent after it starts from its end, so errors do
        not add up over a chain of moves (motion8crc sends each while the robot drives the last)."""
        if self.guard is None or rid not in self.pose:
            return
        move = mv[4]
        late = abs(move[0] + move[1]) / 2 * self.unit * self.slack_ns / 1e9
        reg, end = self.guard.region(self.pose[rid], move, late)
        # ... and as far turned: a spin seen mid-way is predicted to turn its whole angle again from there (robot 66
        # of a 256-robot run, its action colour seen 3 frames into the spin: 0.16 rad too far, and its next 800 ms
        # forward drove into robot 151)
        spun = abs(move[1] - move[0]) * self.unit / self.drive.wheel_base_m * self.turn_late_s
        turn = abs(end[2] - self.pose[rid][2]) * self.guard.cfg.move_error / 2 + spun
        self.moves[rid].append([reg, mv[1], end, turn, move])

    def _forget_inside(self, seen: dict) -> None:
        """A pose kept of a robot not seen now whose centre lies inside the body of one seen now is no robot's (two
        bodies cannot overlap): a false decode of a tag, next to the robot it was read off, stood there for good as
        an obstacle and hemmed that robot in (robot 221 of the 256-robot run: 17 commands in 60 s)."""
        radius = self._radius()
        if not seen or radius is None:
            return
        now = np.array([p[:2] for p in seen.values()], float)
        for r in [r for r in self.pose if r not in seen]:
            if float(np.min(np.hypot(*(now - np.asarray(self.pose[r][:2], float)).T))) < radius:
                del self.pose[r]
                self.moves.pop(r, None)
                self._standing.pop(r, None)
                self.forgotten += 1

    def _radius(self) -> float | None:
        cfg = self.guard.cfg if self.guard is not None else getattr(self.barrier, "cfg", None)
        return None if cfg is None else float(cfg.radius_m)

    def _regions(self, now: int, robot: int) -> list:
        """Every other robot's region: where it was last seen, and the moves it may still be driving."""
        out = []
        for r, p in self.pose.items():
            if r == robot:
                continue
            stand = self._standing.get(r)
            if stand is None or stand[0] != p:          # made once a pose: a robot's regions are asked for each move
                stand = self._standing[r] = (p, safety.Region(np.array([p[:2]], float)))
            out.append(stand[1])
            out.extend(mv[0] for mv in self.moves.get(r, []) if mv[1] > now)
        return out

    def _guard(self, now: int, rid: int, cmd: dict) -> dict | None:
        """CMD through the safety filter: itself, a smaller move, or None (a wait)."""
        if self.guard is None:
            self._unfiltered()
            return cmd
        live = [mv for mv in self.moves.get(rid, []) if mv[1] > now]
        self.moves[rid] = live
        start = live[-1][2] if live else self.pose.get(rid)
        if start is None:
            return None
        # overlap (motion8crc): from the end of the move it still drives, as far off as that move's error and turn
        pad, herr = (live[-1][0].pad_m, live[-1][3]) if live else (0.0, 0.0)
        want = (cmd["left"], cmd["right"], cmd["duration_ms"])
        move = self.guard.safe(start, want, self._regions(now, rid), self.drive, pad, herr)
        if move[0] == 0 and move[1] == 0:
            self.filtered["waits"] += 1
            return None
        self.filtered["smaller" if tuple(move) != want else "sent"] += 1
        reg, end = self.guard.region(start, move, pad, herr)
        turn = abs(end[2] - start[2]) * self.guard.cfg.move_error / 2     # the motors' gain error on its turn
        # until: the next command's time unless the camera sees it confirmed first (then its time is out). Its
        # region covers a move started by then less its time: the protocol starts none later (expires_ns)
        start_by = now + (self.confirm_timeout_ns + self.gap_ns if self.follow_motion else
                          self.exchange_est_ns + self.slack_ns)
        self.moves[rid].append([reg, start_by + move[2] * 1_000_000, end, herr + turn, tuple(move)])
        return {**cmd, "left": move[0], "right": move[1], "duration_ms": move[2], "expires_ns": start_by}

    def _rng(self, robot: int, count: dict | None = None) -> random.Random:
        return random.Random(f"{self.seed}:{robot}:{(self.count if count is None else count).get(robot, 0)}")

    def command(self, robot: int) -> tuple[dict, int]:
        rng = self._rng(robot)
        prev = self.last_kind.get(robot)
        # undo the previous motion half the time, so robots wander but stay near where they started
        undo = {"forward": "reverse", "reverse": "forward", "spin_cw": "spin_ccw", "spin_ccw": "spin_cw"}
        kind = undo[prev] if prev and rng.random() < 0.5 else rng.choice(KINDS)
        speed = rng.randint(self.min_speed, 7)
        ms = rng.randint(1, 8) * 100
        left, right = {"forward": (speed, speed), "reverse": (-speed, -speed),
                       "spin_cw": (speed, -speed), "spin_ccw": (-speed, speed)}[kind]
        self.last_kind[robot] = kind
        n = self.count.get(robot, 0)
        self.count[robot] = n + 1
        return {"robot": robot, "left": left, "right": right, "duration_ms": ms, "layout": self.layout,
                "request_id": f"m{robot}-{n}"}, ms

    def setpoint(self, robot: int) -> tuple[int, int]:
        """The next wheel levels: a random arc (every level of the layout in use), then the same arc backwards, so
        a robot comes back to where it started (a differential drive retraces an arc run backwards for as long) and
        robots that start apart stay apart."""
        n = self.sp_count.get(robot, 0)
        self.sp_count[robot] = n + 1
        if n % 2:
            left, right = self.wheels[robot]
            return -left, -right
        rng = self._rng(robot, self.sp_count)
        speed = rng.randint(2 * self.min_speed, linkmod.SETPOINT_MAX)
        turn = rng.randint(-speed // 2, speed // 2)
        left, right = min(speed + turn, linkmod.SETPOINT_MAX), min(speed - turn, linkmod.SETPOINT_MAX)
        return (left, right) if rng.random() < 0.5 else (-left, -right)

    def _setpoints(self, ids: list[int], now: int) -> list[dict]:
        out = []
        for rid in ids:
            if rid not in self.sp_next_ns:
                self.sp_next_ns[rid] = now + self.settle_ns
            if now < self.sp_next_ns[rid]:
                continue
            if rid not in self.wheels or now >= self.sp_next_ns[rid] + self.setpoint_ns:
                self.wheels[rid] = self.setpoint(rid)
                self.sp_next_ns[rid] = now
            left, right = self.wheels[rid]
            out.append({"robot": rid, "left": left, "right": right, "hold_ms": self.hold_ms})
        return self._filter_setpoints(out, now) if self.filter_on else out

    def _filter_setpoints(self, wanted: list[dict], now: int) -> list[dict]:
        """WANTED through the barrier filter as velocities (every robot streamed at once; the others stand in the
        way where they were last seen): the nearest safe ones as whole levels; one with no pose yet: the stop."""
        if self.barrier is None:
            self._unfiltered()
            return wanted
        ids = [q["robot"] for q in wanted if q["robot"] in self.pose]
        want = {q["robot"]: self.drive.unicycle(q["left"] * self.level_mps, q["right"] * self.level_mps)
                for q in wanted}
        standing = np.array([p[:2] for r, p in sorted(self.pose.items()) if r not in want], float)
        safe = {}
        if ids:
            out = self.barrier.step(now / 1e9, np.array([self.pose[r] for r in ids], float),
                                    np.array([want[r] for r in ids], float), ids, standing.reshape(-1, 2))
            safe = {r: (float(v), float(w)) for r, (v, w) in zip(ids, out)}
        reqs = velocity.setpoint_requests(self.drive, {r: safe.get(r, (0.0, 0.0)) for r in want}, self.level_mps,
                                          self.hold_ms)
        self.barrier.replace(velocity.sent_velocities(self.drive, [q for q in reqs if q["robot"] in safe],
                                                      self.level_mps))
        wheels = {q["robot"]: (q["left"], q["right"]) for q in wanted}
        for q in reqs:
            self.filtered["sent" if (q["left"], q["right"]) == wheels[q["robot"]] else "smaller"] += 1
        return reqs

    def _statuses(self, markers: list[dict], now: int) -> None:
        for mk in markers:
            led = mk.get("led") or {}
            if float(led.get("confidence") or 0.0) < self.min_conf:
                continue
            rid = int(mk["id"])
            w = self.awaiting.get(rid)
            if w is not None and now > w[0]:
                if led.get("colour") in w[2]:
                    w[3] = True
                elif led.get("colour") == colours.STATUS_COLOURS["doing_action"] and w[3]:
                    del self.awaiting[rid]          # confirmed: the next command once the motion is out
                    if self.moves.get(rid):         # driving now: its region until the move's time is out, an
                        # exchange later (a sync's colours before a robot's first command can pass for its own:
                        # then the move starts an exchange after this)
                        mv = self.moves[rid][-1]
                        mv[1] = min(mv[1], now + w[1] + self.exchange_est_ns + self.slack_ns)
                        self._anchor(rid, mv)
                    self.next_ns[rid] = now + (max(0, w[1] - self.exchange_est_ns) if self.overlap else
                                               w[1] + self.gap_ns)
            if not self.leave_low:
                continue
            if led.get("colour") == colours.STATUS_COLOURS["low_battery"]:
                self.left_alone.add(int(mk["id"]))
            elif led.get("colour") == colours.STATUS_COLOURS["idle"]:
                if int(mk["id"]) in self.left_alone:
                    self.left_alone.discard(int(mk["id"]))
                    self.next_ns.pop(int(mk["id"]), None)       # settles again before its next command

    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if topic == topics.ARENA_TRUTH:
            self._truth(msg)
            return []
        now = msg["stamp_ns"]
        if (again := self.latest.again(now)) is not None:
            return again
        cmds = []
        ids = {mk["id"] for mk in msg.get("markers", [])}
        self._first(msg)
        if self.frame is not None:
            seen = self.frame.poses(msg.get("markers", []))
            self.pose.update(seen)
            self._forget_inside(seen)
        self._statuses(msg.get("markers", []), now)
        self.recent = (self.recent + [ids])[-self.window:]
        setpoints = None
        if self.mode != "commands":
            robots = [r for r in sorted(ids) if sum(r in f for f in self.recent) >= self.min_sightings
                      and r not in self.left_alone]
            setpoints = self._setpoints(robots, now)
        if self.mode == "setpoints":
            return self.latest.answered(now, [(topics.APP_COMMAND, {
                "stamp_ns": now, "commands": [], "setpoints": setpoints, "tick_stamp_ns": now})])
        for rid in sorted(ids):
            if sum(rid in f for f in self.recent) < self.min_sightings or rid in self.left_alone:
                continue
            if rid not in self.next_ns:
                self.next_ns[rid] = now + self.settle_ns
            if now >= self.next_ns[rid]:
                cmd, ms = self.command(rid)
                if self.filter_on:
                    cmd = self._guard(now, rid, cmd)
                    if cmd is None:                 # no safe move: wait, and draw another a gap later
                        self.next_ns[rid] = now + self.gap_ns
                        continue
                    ms = cmd["duration_ms"]
                cmds.append(cmd)
                if self.follow_motion:
                    c = linkmod.Command(cmd["left"], cmd["right"], cmd["duration_ms"])
                    cs = {linkmod.expected_colour(c, self.layout, seq) for seq in (0, 1)}   # whichever seq it gets
                    self.awaiting[rid] = [now, ms * 1_000_000, cs, False]
                    self.next_ns[rid] = now + self.confirm_timeout_ns + ms * 1_000_000 + self.gap_ns
                else:
                    self.next_ns[rid] = now + self.exchange_ns
        return self.latest.answered(now, [(topics.APP_COMMAND, {"stamp_ns": now, "commands": cmds,
                                                                **({"setpoints": setpoints} if setpoints is not None
                                                                   else {}), "tick_stamp_ns": now})])


def core_config(cfg: dict) -> dict:
    """The core's config: the sections of the whole configuration it reads."""
    proj = cfg.get("projector") or {}
    # the rates only (the slots a refresh: the setpoint frames' length, the filter's latency), no run's paths
    rates = {"projector": {k: proj[k] for k in ("refresh_hz", "mode", "planes") if k in proj},
             "camera": {"fps": (cfg.get("camera") or {}).get("fps", 30.0)}}
    return {**{k: cfg.get(k, {}) for k in ("mission", "arena", "link", "protocol", "safety", "robot_types")},
            **rates}
