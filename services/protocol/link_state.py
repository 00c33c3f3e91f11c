"""The base station's link to one robot: a queue of commands and the exchange in progress.

idle -> sending (the packet's slots are on the projector) -> awaiting_checksum (a window of camera frames
for the checksum colour) -> ack_sent (confirm the robot turned yellow before it could have given up) ->
idle; any failure -> retry (after every robot has given up on the ACK, plus a bounded back-off) or, after max_attempts,
failed. The checksum window counts the camera frames that came (real time drops some: see step). Every time is a
projector frame index or a detections stamp: pure, no clock.

Exactly once (docs/protocol.md "Exactly once"): every frame carries a seq bit, and the robot does not run a
frame whose seq is that of the command it executed last. The link keeps `robot_seq`, the seq the robot
remembers as far as a yellow confirmation has shown it (None: not known). A new command gets the other seq.
A yellow after the ACK means the robot holds the frame's seq (it executed it now or before). A command whose
ACK never went out was never executed: it fails after max_attempts and the seq stays. A command whose ACK
went out but whose yellow was never seen may have been executed: it is sent again, with the same seq (a repeat
the robot confirms without driving), until a yellow resolves it (at most `resolve_attempts` more tries, then
it fails as unconfirmed and robot_seq is unknown). While robot_seq is unknown (first contact, a restarted base
station, an unresolved command) the next command is preceded by a sync: a 100 ms stop with seq 0, sent until
its yellow shows that the robot holds seq 0 (it stops an idle robot for nothing).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

from swarmlight import colours
from swarmlight import link as linkmod

CHECKSUM = frozenset(colours.CHECKSUM_PALETTE)


SYNC_COMMAND = linkmod.Command(0, 0, 100)    # the sync frame's command: a stop, harmless to an idle robot
SYNC_SEQ = 0


@dataclass
class Pending:
    command_id: str
    command: linkmod.Command
    layout: linkmod.Layout
    expected: str
    sync: bool = False
    seq: int | None = None     # chosen when it becomes the exchange in progress
    slots: list[int] = field(default_factory=list)
    acks_sent: int = 0         # attempts whose ACK went out: the robot may have executed it
    not_after_ns: int | None = None     # frame time: no attempt starts after this (the request's expires_ns)


@dataclass
class Attempt:
    number: int
    first_frame: int
    end_ns: int                # the packet's last slot ends
    window_end_ns: int         # checksum colour must show in a camera frame stamped before this
    last_ack_end: int          # frame by which the ACK slot must have ended
    retry_frame: int           # every robot has given up on the ACK by this frame
    confirm_until_ns: int      # a robot that missed the ACK still shows the checksum colour until here
    ack_frame: int | None = None
    ack_end_ns: int = 0
    matches: int = 0
    seen: list = field(default_factory=list)
    frames_after: int = 0      # camera frames (detections) stamped after the packet, judged so far


class RobotLink:
    def __init__(self, robot: int, timing: linkmod.LinkTiming, checksum_frames: int = 1,
                 min_confidence: float = 0.3, resolve_attempts: int = 16, settle_frames: int = 0):
        self.robot = robot
        # frames after a robot stops before its spot is back on its panel: the camera sees it stand, detect
        # places the spot there (a spot lags a moving panel by that much)
        self.settle_frames = settle_frames
        self.t = timing
        self.checksum_frames = checksum_frames
        self.min_confidence = min_confidence
        self.queue: deque[Pending] = deque()
        self.current: Pending | None = None
        self.attempt: Attempt | None = None
        self.attempts_done = 0
        self.next_free_frame = 0           # no new header before this frame
        self.last_outcome = "idle"
        self.resolve_attempts = resolve_attempts
        self.robot_seq: int | None = None  # the seq the robot remembers, as its yellow showed; None = not known
        self.syncs = 0

    # ------------------------------------------------------------ helpers
    def _event(self, event: str, p: Pending | None, attempt: int = 0, seen=None, reason=None) -> dict:
        ev = {"robot": self.robot, "command_id": p.command_id if p else None, "event": event,
              "attempt": attempt, "expected": p.expected if p else None, "seen": seen, "reason": reason,
              "seq_bit": p.seq if p else None, "sync": bool(p and p.sync)}
        if p is not None and event == "sent":
            ev["command"] = p.command.as_dict()
        return ev

    def enqueue(self, p: Pending) -> list[dict]:
        self.queue.append(p)
        c = p.command
        return [self._event("queued", p, reason=f"left {c.left} right {c.right} {c.duration_ms} ms in {p.layout.name} "
                                                f"({len(self.queue)} queued)")]

    def _next(self) -> Pending:
        """The next exchange: a sync while the robot's seq is unknown, else the next command, with the seq
        the robot does not hold."""
        if self.robot_seq is None:
            self.syncs += 1
            lay = self.queue[0].layout
            p = Pending(f"sync:{self.robot}:{self.syncs}", SYNC_COMMAND, lay, "", sync=True, seq=SYNC_SEQ)
        else:
            p = self.queue.popleft()
            p.seq = 1 - self.robot_seq
        p.slots = linkmod.encode(p.command, p.layout, p.seq)
        p.expected = linkmod.expected_colour(p.command, p.layout, p.seq)     # the seq is in the colour too
        return p

    def next_expected(self) -> str | None:
        """The checksum colour the next attempt will wait for (the current command's, a retry's, or what _next would
        choose: a sync's, or the queue's head with the seq the robot does not hold); None: nothing to send."""
        if self.current is not None:
            return self.current.expected
        if not self.queue:
            return None
        lay = self.queue[0].layout
        if self.robot_seq is None:
            return linkmod.expected_colour(SYNC_COMMAND, lay, SYNC_SEQ)
        return linkmod.expected_colour(self.queue[0].command, lay, 1 - self.robot_seq)

    def state(self, now_frame: int) -> str:
        a = self.attempt
        if a is not None:
            if a.ack_frame is not None:
                return "ack_sent"
            if now_frame < a.first_frame:
                return "retry" if a.number > 1 else "sending"
            return "sending" if now_frame < a.first_frame + len(self.current.slots) * self.t.frames_per_bit \
                else "awaiting_checksum"
        return "idle" if self.current is None and not self.queue else ("retry" if self.current else "idle")

    def _start(self, number: int, horizon: int) -> tuple[list, list]:
        t, p = self.t, self.current
        f0 = max(horizon, self.next_free_frame)
        n = len(p.slots)
        end_frame = f0 + n * t.frames_per_bit
        end_ns = t.frame_start_ns(end_frame)
        early_bits = t.ack_deadline_bits(n)[0]
        self.attempt = Attempt(
            number=number, first_frame=f0, end_ns=end_ns,
            window_end_ns=end_ns + t.checksum_window_frames * t.camera_period_ns,
            last_ack_end=t.last_ack_end_frame(f0, n), retry_frame=t.retry_frame(f0, n),
            confirm_until_ns=t.frame_start_ns(f0) + int(early_bits * t.bit_s * 1e9))
        entry = {"robot": self.robot, "first_frame": f0, "frames_per_bit": t.frames_per_bit, "bits": list(p.slots),
                 "kind": "packet", "command_id": p.command_id}
        ev = self._event("sent", p, number, reason=f"frames {f0}..{end_frame - 1}")
        return [entry], [ev]

    def _fail(self, reason: str) -> list[dict]:
        a, p = self.attempt, self.current
        self.attempt = None
        self.next_free_frame = max(self.next_free_frame, a.retry_frame + self.t.backoff_frames(a.number + 1))
        if a.ack_frame is not None:
            # the ACK went out: the robot may be driving the command now, its panel moving away from a spot that
            # follows the camera; a retry lit on a moving panel loses bits (parity and the checksum colour pass
            # a double error by chance), so none until the motion is over and the spot is back on the panel
            motion = math.ceil(p.command.duration_ms * self.t.slot_hz / 1000)
            self.next_free_frame = max(self.next_free_frame, a.ack_frame + self.t.frames_per_bit + motion
                                       + self.settle_frames)
        self.attempts_done = a.number
        if a.number < self.t.max_attempts:
            return [self._event("retried", p, a.number, reason=reason)]
        unresolved = p.acks_sent > 0 and not p.sync
        if unresolved and a.number < self.t.max_attempts + self.resolve_attempts:
            return [self._event("retried", p, a.number, reason=f"unconfirmed: the ACK went out {p.acks_sent} time(s) "
                                f"and no yellow was seen, so the robot may have executed it; sent again with the "
                                f"same seq {p.seq} until it confirms (a repeat is not driven); last: {reason}")]
        self.current = None
        self.last_outcome = "failed"
        self.next_free_frame = max(self.next_free_frame, a.retry_frame)
        if p.sync:       # the command waiting behind the sync was never sent
            head = self.queue.popleft()
            return [self._event("failed", p, a.number, reason=f"sync: {a.number} attempts; last: {reason}"),
                    self._event("failed", head, 0, reason=f"not sent: the robot did not answer the sync "
                                                          f"({a.number} attempts; last: {reason})")]
        if unresolved:
            self.robot_seq = None        # the robot may hold either seq: sync before the next command
            return [self._event("failed", p, a.number, reason=f"unconfirmed after {a.number} attempts: the robot may "
                                                              f"have executed it (once at most); last: {reason}")]
        return [self._event("failed", p, a.number, reason=f"{a.number} attempts, no ACK sent: not executed; "
                                                          f"last: {reason}")]

    # ------------------------------------------------------------ one detections message
    def step(self, now_ns: int, horizon: int, colour: str | None, confidence: float,
             detected: bool, stretched=()) -> tuple[list[dict], list[dict]]:
        """stretched: frames k before which the projector missed a refresh (frame k - 1 stayed on longer)."""
        entries: list[dict] = []
        events: list[dict] = []
        a, p, t = self.attempt, self.current, self.t
        sure = colour is not None and confidence >= self.min_confidence
        if a is not None and a.ack_frame is None and now_ns >= a.end_ns:
            # the window: checksum_window_frames camera frames after the packet. Real time drops camera frames a
            # loaded machine cannot make or read: then it lasts until that many have come, as long as the robot
            # still shows the colour (it gives up on the ACK at confirm_until_ns at the earliest)
            in_window = self._in_window(now_ns)
            a.frames_after += 1
            if sure and colour in CHECKSUM and in_window:
                a.seen.append(colour)
                if colour != p.expected:
                    events.append(self._event("checksum", p, a.number, colour, "mismatch: no ACK"))
                    events += self._fail(f"checksum colour {colour}, expected {p.expected}")
                elif (k := self._stretched_at(stretched)) is not None:
                    events.append(self._event("checksum", p, a.number, colour, "bits stretched: no ACK"))
                    events += self._fail(f"the projector missed a refresh inside the packet (frame {k - 1} stayed "
                                         f"on screen longer): its bits were stretched")
                else:
                    a.matches += 1
                    if a.matches >= self.checksum_frames:
                        fa = self._ack_frame(horizon)
                        if fa + t.frames_per_bit > a.last_ack_end:
                            events.append(self._event("checksum", p, a.number, colour, "too late for the ACK"))
                            events += self._fail(f"checksum colour seen too late: the ACK would end at frame "
                                                 f"{fa + t.frames_per_bit}, the robot may give up at {a.last_ack_end}")
                        else:
                            e, v = self._ack(fa, colour)
                            entries += e
                            events += v
            elif not in_window:
                last = a.seen[-1] if a.seen else colour
                events.append(self._event("checksum", p, a.number, last, "no checksum colour in the window"))
                events += self._fail(f"no checksum colour within {t.checksum_window_frames} camera frames "
                                     f"(last seen: {colour})")
        elif a is not None and a.ack_frame is not None:
            if now_ns >= a.ack_end_ns and sure and colour == "yellow" and now_ns < a.confirm_until_ns:
                events.append(self._event("acked", p, a.number, colour, f"yellow after the ACK, attempt {a.number}"
                                          + (f": the robot holds seq {p.seq}" if p.sync else
                                             f" (executed once: seq {p.seq})")))
                self.robot_seq = p.seq
                self.next_free_frame = max(self.next_free_frame, a.ack_frame + 2 * t.frames_per_bit)
                self.attempt, self.current, self.last_outcome = None, None, "acked"
            elif now_ns >= a.confirm_until_ns:
                events += self._fail(f"robot did not turn yellow after the ACK (seen: {colour})")
        if detected:
            e, v = self.start(horizon, now_ns)
            entries += e
            events += v
        return entries, events

    def _in_window(self, now_ns: int) -> bool:
        """A camera frame at now_ns is in the attempt's checksum window (see step)."""
        a, t = self.attempt, self.t
        return now_ns < a.window_end_ns or (a.frames_after < t.checksum_window_frames and now_ns < a.confirm_until_ns)

    def _stretched_at(self, stretched) -> int | None:
        """A frame inside the attempt's packet before which the projector missed a refresh, or None."""
        a, t = self.attempt, self.t
        return next((k for k in stretched if a.first_frame < k < a.first_frame + len(self.current.slots) *
                     t.frames_per_bit), None)

    def _ack_frame(self, horizon: int) -> int:
        """The frame the ACK goes out in: the horizon, and after the packet's last slot."""
        a, t = self.attempt, self.t
        return max(horizon, a.first_frame + len(self.current.slots) * t.frames_per_bit + t.frames_per_bit)

    def _ack(self, fa: int, colour: str) -> tuple[list[dict], list[dict]]:
        a, p, t = self.attempt, self.current, self.t
        a.ack_frame = fa
        p.acks_sent += 1
        a.ack_end_ns = t.frame_start_ns(fa + t.frames_per_bit)
        return ([{"robot": self.robot, "first_frame": fa, "frames_per_bit": t.frames_per_bit, "bits": [1],
                  "kind": "ack", "command_id": p.command_id}],
                [{**self._event("checksum", p, a.number, colour, f"match: ACK at frame {fa}"), "ack_frame": fa,
                  "frames_per_bit": t.frames_per_bit}])

    def early_checksum(self, now_ns: int, horizon: int, colour: str | None, confidence: float,
                       stretched=()) -> tuple[list[dict], list[dict]]:
        """An LED read before the frame's tags were (detect's LEDs message): the ACK now when it is the checksum
        colour expected, sure, in the window, of a packet no missed refresh stretched and in time for the robot,
        on a protocol of one matching frame (checksum_frames = 1); anything else is left to the frame's detections,
        which `step` judges as ever (a mismatch read here, from where the tag was expected, fails nothing)."""
        a, p, t = self.attempt, self.current, self.t
        if (a is None or a.ack_frame is not None or now_ns < a.end_ns or self.checksum_frames != 1
                or colour is None or confidence < self.min_confidence or colour != p.expected):
            return [], []
        if not self._in_window(now_ns) or self._stretched_at(stretched) is not None:
            return [], []
        fa = self._ack_frame(horizon)
        if fa + t.frames_per_bit > a.last_ack_end:
            return [], []
        a.seen.append(colour)
        a.matches += 1
        return self._ack(fa, colour)

    def start(self, horizon: int, now_ns: int) -> tuple[list[dict], list[dict]]:
        """The next attempt, when none is in progress: a retry of the current command, or the next command in
        the queue, of those not expired by now_ns (frame time). The caller knows the robot is seen clear of the
        others now."""
        if self.attempt is not None:
            return [], []
        gone = self._expire(now_ns)
        if self.current is not None:
            entries, events = self._start(self.attempts_done + 1, horizon)
        elif self.queue:
            self.current = self._next()
            self.attempts_done = 0
            entries, events = self._start(1, horizon)
        else:
            entries, events = [], []
        return entries, gone + events

    def _expire(self, now_ns: int) -> list[dict]:
        """Commands whose sender set a time no attempt may start after, and it has passed: failed, never sent late.
        A move is planned from the poses of its time; started late it drives where the planner has put others
        since (a tile host down for 10 s: a move queued before, retried when it came back, drove into a robot)."""
        def late(q: Pending) -> bool:
            return q.not_after_ns is not None and now_ns > q.not_after_ns
        out, p = [], self.current
        if p is not None and not p.sync and late(p):
            self.current, self.last_outcome = None, "failed"
            n = self.attempts_done
            if p.acks_sent:
                self.robot_seq = None        # the robot may hold either seq: sync before the next command
                out.append(self._event("failed", p, n, reason=f"expired after {n} attempt(s): the ACK went out, so "
                                                              f"the robot may have executed it (once at most)"))
            else:
                out.append(self._event("failed", p, n, reason=f"expired after {n} attempt(s), no ACK sent: not "
                                                              f"executed"))
        out += [self._event("failed", q, 0, reason="expired before it was sent") for q in self.queue if late(q)]
        self.queue = deque(q for q in self.queue if not late(q))
        if p is not None and p.sync and not self.queue:     # the sync was for a command that expired
            self.current = None
        return out
