"""The base station's setpoint stream to one robot (Link 2, docs/protocol.md "Link 2"): the latest setpoint an
application asked for, sent in frames back to back, no ACK, for as long as it is asked for.

An application asks again and again (each camera frame, say): a request holds for its `hold_ms` after its stamp,
and the stream ends when no request renews it; the robot then stops by itself `hold_ms` after the last frame it
decoded. A request whose wheel speeds or hold differ from the setpoint being sent is a new setpoint: the next
counter (0..3), whose colour the robot's LED shows while it runs it, so the camera tells which setpoint a robot
runs; the same values again change nothing on the robot (its hold runs on). Frames go out only to a robot seen
clear of the others (the caller decides): a spot on two panels would hand one robot's setpoint to another, and a
setpoint carries no address. Pure: frame indices and stamps, no clock.
"""
from __future__ import annotations

import math

from swarmlight import colours
from swarmlight import link as linkmod

SETPOINT_COLOURS = frozenset(colours.CHECKSUM_PALETTE)
MISSED_TO_RESYNC = 2    # frames in a row not shown: the robot may have lost the frame boundaries
SEEN_AFTER_FRAMES = 2   # a frame's setpoint shows on the LED in a camera frame this long after its end


class RobotStream:
    def __init__(self, robot: int, timing: linkmod.LinkTiming, layout: str = linkmod.SETPOINT_LAYOUT):
        self.robot, self.t, self.layout = robot, timing, linkmod.get_layout(layout)
        self.want: linkmod.Setpoint | None = None
        self.until_ns = 0              # frame time: the last request's stamp + its hold
        self.next_frame = 0            # the frame after the last one scheduled: the next frame starts here
        self.frames_sent = 0
        self.setpoints = 0             # distinct setpoints asked for (each a new counter)
        self.shown: int | None = None  # the counter of the setpoint the camera saw confirmed last
        self.ends: list[tuple[int, linkmod.Setpoint]] = []   # (end frame, setpoint) of frames not judged yet
        self.missed = 0                # frames in a row whose setpoint the robot's LED did not show after
        self.resync = False            # the next frame after a dark gap the robot locks on by
        self.resyncs = 0
        # dark slots a robot that lost the stream locks on after: link.IDLE_SLOTS by its clock, at any clock error
        # a frame's setpoint shows on the LED in a camera frame a camera period (at least 2 slots) after its end
        self.seen_after = max(SEEN_AFTER_FRAMES, math.ceil(timing.slot_hz / timing.camera_fps))
        self.gap_frames = (math.ceil(linkmod.IDLE_SLOTS * (1 + timing.clock_tolerance)) + 1) * timing.frames_per_bit

    def ask(self, request: dict, stamp_ns: int) -> dict | None:
        """A batch's request {left, right, hold_ms (1000)}; returns its link event: "queued" for a new setpoint,
        "failed" with why (a field missing, a value the layout cannot send: never clamped), None for the same
        setpoint asked again (its hold renewed)."""
        try:
            left, right, hold_ms = request["left"], request["right"], request.get("hold_ms", 1000)
        except KeyError as e:
            return self._event("failed", None, f"rejected: no {e} in the request")
        counter = self.want.counter if self.want is not None else 3
        same = self.want is not None and (self.want.left, self.want.right, self.want.hold_ms) == (left, right, hold_ms)
        sp = linkmod.Setpoint(left, right, hold_ms, counter if same else (counter + 1) % 4)
        try:
            linkmod.encode_setpoint(sp, self.layout)
        except (linkmod.CommandError, TypeError) as e:
            return self._event("failed", None, f"rejected: {e}")
        if not same:
            self.setpoints += 1
        self.want, self.until_ns = sp, max(self.until_ns, stamp_ns + hold_ms * 1_000_000)
        return None if same else self._event("queued", sp, f"setpoint {self.setpoints} asked for")

    def active(self, now_ns: int) -> bool:
        return self.want is not None and now_ns < self.until_ns

    def may_show(self, now_ns: int) -> str | None:
        """The setpoint colour the robot may show now: the streamed setpoint's while it is asked for or its last
        frame's hold may run on (the robot stops by itself a hold after the last frame it decoded)."""
        if self.want is None:
            return None
        last_end_ns = self.t.frame_start_ns(self.next_frame) if self.frames_sent else 0
        holding = now_ns < last_end_ns + self.want.hold_ms * 1_000_000
        return linkmod.setpoint_colour(self.want) if self.active(now_ns) or holding else None

    def recolour(self, avoid: str) -> dict:
        """The setpoint being streamed, under the next counter whose colour is not `avoid` (a command's checksum
        colour): the robot takes it as a new setpoint (its wheels the same, its hold from this frame) and shows the
        new colour. Returns its "queued" event."""
        for k in range(1, 5):
            sp = linkmod.Setpoint(self.want.left, self.want.right, self.want.hold_ms, (self.want.counter + k) % 4)
            if linkmod.setpoint_colour(sp) != avoid:
                break
        self.want = sp
        self.setpoints += 1
        return self._event("queued", sp, f"setpoint {self.setpoints}: counter {sp.counter}, its colour not the "
                                         f"next command's checksum colour {avoid}")

    def busy_until(self) -> int:
        """No other frame (a command's) may start before this frame: the stream's frame in flight ends here."""
        return self.next_frame

    def step(self, now_ns: int, horizon: int, clear: bool, not_before: int = 0) -> tuple[list[dict], list[dict]]:
        """The next frames, while the one in flight ends before the next camera frame's horizon could start one:
        so frames follow each other with no dark slot while the robot stays clear (one a camera frame at 60 slots a
        second; in bit-plane mode a camera period holds several). not_before: the robot's link is busy until this
        frame (a command's exchange)."""
        t = self.t
        per_camera = max(1, round(t.slot_hz / t.camera_fps))
        until = horizon + per_camera
        if t.planes > 1:
            # a horizon is a refresh's first slot: at 120 fps two camera frames share one and the next jumps a whole
            # refresh, so frames go out up to the next camera frame's horizon (at most this: its stamp is at most a
            # camera period on), or the slots between the last frame and it stay dark and the robot's next frame is
            # not due (7,672 Unsynchronised of 48,668 in a 16-robot 60 s run at 120 fps)
            until = max(until, t.refresh_slot_at_or_after(now_ns + 2 * t.camera_period_ns - 1))
        entries, events = [], []
        while clear and self.active(now_ns) and max(self.next_frame, not_before) < until:
            start = max(self.next_frame, not_before)
            if self.frames_sent and not_before > self.next_frame:
                # after a command's exchange (the link busy past this stream's last frame): the robot's next frame
                # is not due after a command frame, so it goes after a dark gap, due, rather than one to lock on by
                start = not_before + self.gap_frames
            if self.resync:      # after a dark gap: the robot's next frame is due however it lost the last ones
                start += self.gap_frames
                self.resync, self.resyncs = False, self.resyncs + 1
            f0 = max(horizon, start)
            if self.frames_sent and self.next_frame < f0 < self.next_frame + self.gap_frames:
                f0 = self.next_frame + self.gap_frames   # after a shorter gap a frame is not due: the robot skips it
            bits = linkmod.encode_setpoint(self.want, self.layout)
            self.next_frame = f0 + len(bits) * t.frames_per_bit
            self.frames_sent += 1
            self.ends.append((self.next_frame, self.want))
            cid = f"sp:{self.robot}:{self.frames_sent}"
            entries.append({"robot": self.robot, "first_frame": f0, "frames_per_bit": t.frames_per_bit, "bits": bits,
                            "kind": "setpoint", "command_id": cid})
            events.append({**self._event("streamed", self.want, f"frames {f0}..{self.next_frame - 1}", cid),
                           "first_frame": f0, "end_frame": self.next_frame})
        return entries, events

    def seen(self, colour: str | None, sure: bool, now_frame: int) -> list[dict]:
        """The LED in a camera frame, judged against the frames that ended long enough before it: showing the last
        one's setpoint colour confirms that setpoint (once); not showing it is a frame missed. MISSED_TO_RESYNC in a
        row, or the robot showing no setpoint at all (it stopped), and the next frame goes after a dark gap."""
        if not sure or not self.ends or self.ends[0][0] + self.seen_after > now_frame:
            return []
        sp = None
        while self.ends and self.ends[0][0] + self.seen_after <= now_frame:
            sp = self.ends.pop(0)[1]
        shows = colour in SETPOINT_COLOURS and colour == linkmod.setpoint_colour(sp)
        self.missed = 0 if shows else self.missed + 1
        if self.missed >= MISSED_TO_RESYNC or colour not in SETPOINT_COLOURS:
            self.resync, self.missed = True, 0
        if not shows or self.shown == sp.counter:
            return []
        self.shown = sp.counter
        return [self._event("confirmed", sp, f"the LED shows setpoint {sp.counter}'s colour", seen=colour)]

    def _event(self, event: str, sp: linkmod.Setpoint | None, reason: str, cid: str | None = None,
               seen: str | None = None) -> dict:
        return {"robot": self.robot, "command_id": cid, "event": event, "attempt": 0,
                "expected": linkmod.setpoint_colour(sp) if sp is not None else None, "seen": seen, "reason": reason,
                "seq_bit": None, "sync": False, "stream": True, **({"setpoint": sp.as_dict()} if sp else {})}
