"""The robot firmware's receiver, as the ATtiny85 runs it: pure, no I/O, one per robot.

Its clock is its own: local = true_t * (1 + clock_error) + phase. A timer of [link] poll_ms (by its clock) reads the
comparator: 1 ms for the paper's robot at 60 slots a second, 8 us (its edges stamped by Timer0) for the fast robot at
1,440 (docs/projector.md). Hunting, it waits for a 0 -> 1 (the header 1); then it times every edge of the frame
against a grid it fits as it goes (eye centre C, bit period P, and the front end's edge asymmetry a: a pulse through
the panel, RC high-pass and comparator rises late by less than it falls, so its width lies but its centre
does not; the fit is in integers, as the firmware computes it: fit_fixed). It samples each slot at the fitted eye
centre C + k P: slot 1 must be 0 (the header's 0), then
the data, seq and parity. Parity fails, or no data bit is 1 (never sent: a light held on), discard. Passes:
show the checksum colour and wait, on its own clock, (frame_slots - 0.5 + ack_wait_bits) nominal bits from
the header centre for a 0 then a 1: the ACK. With it: if the frame's seq is the seq of the last command it executed
(none after reset), the frame is a repeat (a retry whose yellow the base station missed): it shows yellow until its ACK
wait would have ended and does not drive; otherwise it drives for the duration (LED yellow; a new ACKed command replaces
the motion; it keeps listening while driving) and remembers the seq. Without the ACK, discard. After an ACK or a discard
it waits for the line to read 0 before hunting.

The streamed setpoint layout (link.LAYOUTS["setpoint"]) has no ACK: a frame whose CRC checks is executed at once
(truth event `setpoint`), replacing the setpoint or command before; the wheels run at its levels (L/2 in command
speed units) until `hold` after that check, then stop by themselves, unless another setpoint came; the LED shows its
counter's colour meanwhile. A frame ends on its trailer 0, so the robot hunts again at once and takes the next
frame's header 1, right after it, as that frame's start: frames back to back, no dark slot. In a stream the robot
carries its clock over: the fit's prior on the bit period is the last checked frame's, not the nominal one (a frame
may hold eight dark slots in its data: long to coast on a clock 5 % off). Synchronisation: a frame is *due* when its
header rises within the slot after the trailer sample of the frame before (checked, or itself due), or after an
idle line (dark for link.IDLE_SLOTS); a checking frame that was not due is `Unsynchronised`: it makes the next one
due but is not executed (a robot hunting in the middle of a stream would otherwise run 1 in 256 of the frames it
cuts out of two).

The dual receiver (link.DUAL_RECEIVERS: "setpoint+motion8crc") takes both: a frame starts as a setpoint's; slot 1
read 1 makes it a command's (header 1 1 0; its length, CRC and trailer from then on), and the stream's next frame is
then not due. A setpoint frame follows the setpoint rules, a command frame motion8crc's (checksum colour, ACK wait,
seq). An ACKed command drives for its duration over the setpoint; setpoints that check meanwhile are taken (their
events, their repeats) and wait behind it, their hold running; at the command's end the last setpoint resumes if its
hold has not run out (its wheels, its colour), else the robot stops. During the ACK wait a setpoint's header 1 is
taken for the ACK, as in motion8crc: the base station does not stream to the robot then.

API for the arena: next_wake_ns() (true ns of its next poll or sample), wake(t_ns, comparator) -> events,
led(t_ns) -> colour name or None, wheels(t_ns) -> (left, right); skip_polls_until(t_ns, level) is an
optional fast path equal to calling wake at every poll before t_ns with that level.
"""
from __future__ import annotations

import math

from swarmlight import colours
from swarmlight import link as linkmod

HUNT, FRAME, WAIT_LOW, ACK_LOW, ACK_HIGH = "hunt", "frame", "wait_low", "ack_low", "ack_high"

SIGMA_EDGE_POLLS = 0.5      # edge time noise, in polls
SIGMA_PERIOD = 0.04         # prior on the bit period: nominal +- 4 %


COUNT_US = 8                # Timer0's count (firmware/config.h US_PER_COUNT): the fit's unit of time
FIT_EDGES_MAX = 28          # edges a frame's fit takes (a clean frame has at most 26); later ones are not fitted
FIT_H_MAX = 49              # |h| = |2j - 1| at most: j, the slots sampled before an edge, is under 26


class FitConstants:
    """The fit's integer constants for a timing: the firmware's (firmware/gen_link.py writes them into link_gen.h)
    and the model's, one table.

    Times are Timer0 counts (8 us) from the header's rise. C, P and the period prior carry f fraction bits: 8, or
    fewer where the sums would not fit 32 bits (60 slots a second: 7). pref: the nominal bit period rounded to counts
    (the residuals' grid); pn_f: the nominal period x 2^f; rq, rpn: the period prior's weight
    rho = 4 (sigma_edge / (SIGMA_PERIOD Pn))^2 (an edge's is 1) as rpn / 2^rq, rq the fewest fraction bits (at most 8)
    that give it within 1.5 % (1,440 slots/s: 21/256 for 0.0829; 60: 9/4, exact); p_lo_f, p_hi_f: the period's clamp
    (nominal -+ 3 SIGMA_PERIOD), d_lo_f, d_hi_f the same as corrections to pref, qb their bits; rmax: the residual
    clamp (6 bit periods; a clean frame's stay under 4 at a 5 % clock error); idle: IDLE_SLOTS nominal bits in
    counts. The bounds that keep every sum and product of the firmware in 32 bits are checked here."""

    def __init__(self, timing):
        pn = timing.bit_s * 1e6 / COUNT_US
        sigma_edge = SIGMA_EDGE_POLLS * timing.poll_ms * 1e3 / COUNT_US
        rho = 4 * (sigma_edge / (SIGMA_PERIOD * pn)) ** 2
        self.rq = next(q for q in range(9) if q == 8 or abs(round(rho * 2 ** q) - rho * 2 ** q) <= 0.015 * rho * 2 ** q)
        self.rpn = max(1, round(rho * 2 ** self.rq))
        self.pref = round(pn)
        self.rmax = 6 * self.pref
        n, h = FIT_EDGES_MAX, FIT_H_MAX
        for f in range(8, 3, -1):
            self.f = f
            self.pn_f = round(pn * 2 ** f)
            self.p_lo_f = round(pn * (1 - 3 * SIGMA_PERIOD) * 2 ** f)
            self.p_hi_f = round(pn * (1 + 3 * SIGMA_PERIOD) * 2 ** f)
            self.d_lo_f, self.d_hi_f = self.p_lo_f - (self.pref << f), self.p_hi_f - (self.pref << f)
            dmax = max(-self.d_lo_f, self.d_hi_f)
            # C's numerator: 2 n_r n_f (n rmax 2^f + n h dmax) over groups of n edges, n_r n_f <= (n/2)^2
            if 2 * (n // 2) ** 2 * (self.rmax << f) + 2 * (n // 2) ** 2 * h * dmax < 2 ** 31:
                break
        self.qb = dmax.bit_length()
        self.idle = (linkmod.IDLE_SLOTS * self.pn_f) >> self.f
        # the rest, independent of f: W <= (h + 1)^2 / 4 n^2, the denominator x 2^rq under 2^30 (the long division's
        # remainder), X and the numerator <= 25 rmax n_r n_f (n_r + n_f)
        assert ((h + 1) ** 2 // 4 * (n // 2) ** 2 * n << self.rq) + self.rpn * (n // 2) ** 2 < 2 ** 30
        assert 25 * self.rmax * (n // 2) ** 2 * n < 2 ** 31 and n * n * h * self.rmax < 2 ** 31
        assert self.rpn * (n // 2) ** 2 * dmax < 2 ** 31
        # the firmware's period_correction splits num 2^(rq + f) + e at bit qb into 32-bit words: num's bound (X's,
        # above) shifted up by the bits of rq + f over qb, and e's (the prior's term) plus 2^qb, in 31 bits
        emax, s = self.rpn * (n // 2) ** 2 * dmax, self.rq + self.f
        assert (25 * self.rmax * (n // 2) ** 2 * n << max(0, s - self.qb)) + (emax >> self.qb) < 2 ** 31
        assert emax + 2 ** self.qb < 2 ** 31 and self.qb <= 15

    def ack_span2(self, frame_slots: int, ack_bits: int) -> int:
        """Twice the counts from the header 1's centre to the end of the ACK wait: (frame - 1/2 + ack) nominal bits."""
        return ((2 * frame_slots - 1 + 2 * ack_bits) * self.pn_f) >> self.f


def fit_fixed(groups, pp_f: int, k: FitConstants) -> tuple[int, int]:
    """The receiver's fit in integers, as the firmware computes it (firmware/swarmbot.c fit(), quotient for
    quotient): weighted least squares of the edge times y = C + (j - 1/2) P + s a (s = -1 a rise, +1 a fall, a the
    front end's asymmetry) with the prior P ~ pp (weight rho), the asymmetry's prior taken to its limit 0 (its weight
    was 1/676 of an edge's at 1,440 slots a second, 1/25 at 60). groups: per rises and falls (at least one each),
    [n, sum h, sum h^2, sum r, sum h r] with h = 2j - 1 and the residual r = 2y - h pref (counts); pp_f: the prior, x
    2^f. With the rises' line y = u + hP/2 and the falls' y = v + hP/2 (C = (u + v)/2, a = (v - u)/2) the normal
    equations give P = pref + d in closed form,
        d (n_f W_r + n_r W_f + rho n_r n_f) = n_f X_r + n_r X_f + rho n_r n_f (pp - pref),
        W = n sum h^2 - (sum h)^2,  X = n sum hr - sum h sum r  (per group),
    d clamped to P's 3 sigma, then u = (sum_r r - d sum_r h) / 2 n_r and v likewise, so
        C = (n_f (sum_r r - d sum_r h) + n_r (sum_f r - d sum_f h)) / 4 n_r n_f.
    Exact integers up to two floored quotients, d and C, each to 2^-f count; d's error reaches C times the edges' mean
    index hbar, so C + kP, the sample time of slot k, is off the exact solution (for these weights) by under
    (|k - hbar| + 1) / 2^f counts: under 27 / 2^f in a 26-slot frame, 0.11 count (0.8 us; a tick is 8 us) at 1,440
    slots a second (f = 8), 0.21 count at 60 (f = 7; tests/test_firmware.py checks it against exact rationals).
    Returns (C, P), counts x 2^f."""
    (nr, shr, shhr, srr, shrr), (nf, shf, shhf, srf, shrf) = groups
    f = k.f
    wr, wf = nr * shhr - shr * shr, nf * shhf - shf * shf
    xr, xf = nr * shrr - shr * srr, nf * shrf - shf * srf
    pi = nr * nf
    num = ((nf * xr + nr * xf) << (k.rq + f)) + k.rpn * (pp_f - (k.pref << f)) * pi
    den = ((nf * wr + nr * wf) << k.rq) + k.rpn * pi
    d = min(max(num // den, k.d_lo_f), k.d_hi_f)
    c = (nf * ((srr << f) - shr * d) + nr * ((srf << f) - shf * d)) // (4 * pi)
    return c, (k.pref << f) + d


class Firmware:
    def __init__(self, robot_id: int, timing, layout="motion8", clock_error: float = 0.0, phase_s: float = 0.0,
                 status: str = "idle", pulse_phase_s: float = 0.0):
        self.robot_id = int(robot_id)
        self.timing = timing if isinstance(timing, linkmod.LinkTiming) else linkmod.LinkTiming.from_config(timing)
        name = layout if isinstance(layout, str) else linkmod.get_layout(layout).name
        self.dual = name in linkmod.DUAL_RECEIVERS      # the stream's setpoints and stop-and-wait commands, one ELF
        kinds = [linkmod.get_layout(n) for n in linkmod.receiver_layouts(name)]
        self.sp_layout, self.cmd_layout = (kinds[0], kinds[1]) if self.dual else (kinds[0], kinds[0])
        self.layout = kinds[0]                  # the frame being received's layout (a dual receiver: its slot 1's)
        self.k_ratio = 1.0 + float(clock_error)
        if self.k_ratio <= 0:
            raise ValueError(f"robot {robot_id}: clock_error = {clock_error} must be > -1")
        self.phase = float(phase_s)
        self.status_colour = colours.status_colour(status)
        self.pulse_phase = float(pulse_phase_s)
        t = self.timing
        self.Pn = t.bit_s                       # nominal bit period, as its clock counts it
        self.fk = FitConstants(t)               # the fit's integer constants (the firmware's, link_gen.h)
        self.count_s = COUNT_US * 1e-6
        self.poll = t.poll_ms * 1e-3
        self.n = self.layout.frame_slots
        self.k = max(0, math.ceil(self.phase / self.poll - 1e-9))     # next poll index
        while self._true_ns(self.k * self.poll) < 0:
            self.k += 1
        self.state = HUNT
        self.prev_level: int | None = None
        self.prev_L: float | None = None
        self.motion: tuple[int, int] = (0, 0)
        self.motion_start_ns = 0
        self.motion_end_ns: int | None = None
        self.motion_cmd: dict | None = None
        self.checksum: str | None = None
        self.sample_ns: int | None = None
        self.last_seq: int | None = None        # seq of the last command executed; none after reset
        self.pending_seq: int | None = None
        self.repeat_yellow_until_ns = 0         # a repeat's ACK: yellow (no motion) until then
        self.streamed = self.layout.mapping == "setpoint"
        self.cmd_end_ns: int | None = None      # dual: a command drives until then, over the stream's setpoint
        self.sp_saved: tuple | None = None      # dual: the setpoint a command overrides (wheels, values, start, end,
        #                                         led)
        self.Pp = self.fk.pn_f                  # the fit's prior on the bit period (x 2^f): nominal, or carried
        self.next_rise: float | None = None     # streamed: local time the next due frame's header rises
        self.last_high = -math.inf              # local time the line last fell (the edge's estimate)
        self.due = False                        # the frame being received began where a frame was due
        self.motion_led = "yellow"              # the LED while driving: yellow, or a setpoint's counter colour
        self._reset_frame()

    # ---------------------------------------------------------- clocks
    def _local(self, t_ns: int) -> float:
        return t_ns * 1e-9 * self.k_ratio + self.phase

    def _true_ns(self, local: float) -> int:
        return math.ceil((local - self.phase) / self.k_ratio * 1e9 - 1e-3)

    # ---------------------------------------------------------- the frame grid
    def _reset_frame(self) -> None:
        self.origin = 0.0                       # local time of the header's rise: frame times count from it
        self.nedges = 0
        self.groups = [[0, 0, 0, 0, 0], [0, 0, 0, 0, 0]]   # rises, falls: n, sum h, sum h^2, sum r, sum h r
        self.bits: list[int] = []
        self.C, self.P = 0, self.Pp             # counts x 2^f
        self.c0x2 = 0                           # twice the header 1's centre, counts
        self.sample_at = 0                      # counts after origin
        self.sample_ns = None
        self.deadline = math.inf

    def _counts(self, local: float) -> int:
        """A local time as Timer0 counts after the frame's origin (edges and origin are poll midpoints: an integer)."""
        return round((local - self.origin) / self.count_s)

    def _add_edge(self, y: int, s: int) -> None:
        """Edge y (counts after origin), s (+1 fall, -1 rise) into the fit's sums, at the boundary j before the slot
        sampled next (the edges are at most one a slot, the samples mid-slot). The header's rise alone gives
        C = pp / 2, P = pp, its fall C = y / 2 (fit_fixed's own answers for them); after them every rise refits
        (fit_fixed): once a pulse, and a rise's sample is half a slot on, where a fall's comes the front end's fall
        delay sooner (the firmware's fit has the time)."""
        self.nedges += 1
        if self.nedges > FIT_EDGES_MAX:
            return
        k = self.fk
        h = 2 * len(self.bits) - 1
        r = min(max(2 * y - h * k.pref, -k.rmax), k.rmax)
        g = self.groups[s > 0]
        g[0] += 1
        g[1] += h
        g[2] += h * h
        g[3] += r
        g[4] += h * r
        if self.nedges == 1:
            self.C, self.P = self.Pp >> 1, self.Pp
        elif self.nedges == 2:                  # the header's 1 (1 1 in motion8crc) ended at y
            self.C = (y << (k.f - 1)) >> self._header_shift()
        elif s < 0:
            self.C, self.P = fit_fixed(self.groups, self.Pp, k)

    def _kind(self, lay) -> None:
        """Dual: the frame being received is of this layout (a setpoint's header 1 0, a command's 1 1 0)."""
        self.layout, self.n, self.streamed = lay, lay.frame_slots, lay.mapping == "setpoint"

    def _header_shift(self) -> int:
        """log2 of the header pulse's slots at its fall (the firmware's: a constant of its layout, or the slot the
        fall came after in a dual receiver)."""
        return len(self.bits) - 1 if self.dual else len(self.layout.header) - 2

    def _schedule_sample(self) -> None:
        self.sample_at = (self.C + len(self.bits) * self.P) >> self.fk.f
        self.sample_ns = self._true_ns(self.origin + self.sample_at * self.count_s)

    # ---------------------------------------------------------- API
    def next_wake_ns(self) -> int:
        t = self._true_ns(self.k * self.poll)
        if self.state == FRAME and self.sample_ns is not None:
            t = min(t, self.sample_ns)
        return t

    def _ev(self, kind: str, t_ns: int, command=None, reason=None, seq=None) -> dict:
        return {"kind": kind, "t_ns": int(t_ns), "bits": list(self.bits), "command": command, "reason": reason,
                "seq": seq}

    def wake(self, t_ns: int, comparator: int) -> list[dict]:
        t_ns = int(t_ns)
        level = 1 if comparator else 0
        L = self._local(t_ns)
        ev: list[dict] = []
        if self.motion_end_ns is not None and t_ns >= self.motion_end_ns:
            ev.append({"kind": "finished", "t_ns": self.motion_end_ns, "bits": None, "command": self.motion_cmd,
                       "reason": "done"})
            end = self.motion_end_ns
            self.motion, self.motion_end_ns, self.motion_cmd = (0, 0), None, None
            if self.cmd_end_ns is not None:     # dual: the command's end; the stream's setpoint resumes if it holds
                self.cmd_end_ns, saved, self.sp_saved = None, self.sp_saved, None
                if saved is not None and saved[3] > end:
                    self.motion, self.motion_cmd, _, self.motion_end_ns, self.motion_led = saved
                    self.motion_start_ns = end
                    if t_ns >= self.motion_end_ns:
                        ev.append({"kind": "finished", "t_ns": self.motion_end_ns, "bits": None,
                                   "command": self.motion_cmd, "reason": "done"})
                        self.motion, self.motion_end_ns, self.motion_cmd = (0, 0), None, None
        while self._true_ns(self.k * self.poll) <= t_ns:
            self.k += 1
        getattr(self, "_" + self.state)(t_ns, L, level, ev)
        if not level and self.prev_level:
            self.last_high = (self.prev_L + L) / 2
        self.prev_level, self.prev_L = level, L
        return ev

    def skip_polls_until(self, t_ns: int, level: int) -> list[dict]:
        """Same as waking at every poll before t_ns with the comparator at `level`; polls that cannot change
        anything (the line as it was, no sample, deadline or motion end due) are skipped in O(1)."""
        ev: list[dict] = []
        while self.next_wake_ns() < t_ns:
            until = self._quiet_until(level)
            if until is not None:
                stop = min(t_ns, until) if self.motion_end_ns is None else min(t_ns, until, self.motion_end_ns)
                k = max(self.k, math.floor(self._local(stop) / self.poll) - 1)
                while self._true_ns(k * self.poll) < stop:
                    k += 1
                if k > self.k:                      # polls k_old .. k-1 read `level` and change nothing
                    self.k, self.prev_L = k, self._local(self._true_ns((k - 1) * self.poll))
                    continue
            ev += self.wake(self.next_wake_ns(), level)
        return ev

    def _quiet_until(self, level: int) -> float | int | None:
        """With the line at `level` as at the last poll: until when (true ns) polls change nothing, else None."""
        if self.prev_level is None or level != self.prev_level:
            return None
        if self.state in (HUNT, WAIT_LOW):
            return math.inf if (self.state == HUNT or level) else None
        if self.state == FRAME:
            return self.sample_ns if self.sample_ns is not None else None
        if (self.state == ACK_LOW) == bool(level):   # waiting for the ACK's 0 (ACK_LOW) or its 1 (ACK_HIGH)
            return self._true_ns(self.deadline) if math.isfinite(self.deadline) else None
        return None

    def led(self, t_ns: int) -> str | None:
        if self.state in (ACK_LOW, ACK_HIGH):
            return self.checksum
        if self.motion_end_ns is not None and self.motion_start_ns <= t_ns < self.motion_end_ns:
            return self.motion_led
        if t_ns < self.repeat_yellow_until_ns:
            return "yellow"
        t = self.timing
        if (self._local(t_ns) - self.pulse_phase) % t.status_period_s < t.status_on_s:
            return self.status_colour
        return None

    def wheels(self, t_ns: int) -> tuple[float, float]:
        """The wheel speeds in command units (-7..7; a setpoint's level L is L * MAX_SPEED / SETPOINT_MAX = L/2)."""
        if self.motion_end_ns is not None and self.motion_start_ns <= t_ns < self.motion_end_ns:
            return self.motion
        return (0, 0)

    # ---------------------------------------------------------- states
    def _hunt(self, t_ns, L, level, ev) -> None:
        if level and self.prev_level == 0:
            self._reset_frame()
            R = (self.prev_L + L) / 2
            if self.dual:                 # a setpoint's header until slot 1 says otherwise
                self._kind(self.sp_layout)
            if self.streamed:         # in counts, as the firmware: within a slot of the due rise, or after idle
                k = self.fk
                d = None if self.next_rise is None else round((R - self.next_rise) / self.count_s)
                self.due = (d is not None and 0 < d < k.pn_f >> self.fk.f) or \
                    (self.last_high == -math.inf or round((R - self.last_high) / self.count_s) > k.idle)
            self.origin = R
            self.bits = []
            self._add_edge(0, -1)
            self.bits = [1]
            self._schedule_sample()
            self.state = FRAME

    def _frame(self, t_ns, L, level, ev) -> None:
        if level != self.prev_level:
            y = self._counts((self.prev_L + L) / 2)
            s = 1 if level == 0 else -1
            if self.nedges == 1 and y << (self.fk.f + 1) < self.fk.pn_f:
                ev.append(self._ev("discarded", t_ns, reason=f"header: the 1 lasted {y * COUNT_US / 1e3:.3f} ms, under "
                                                           f"half a bit: a glitch"))
                self.state = HUNT
                return
            self._add_edge(y, s)
            if self.nedges == 2:
                self.c0x2 = y >> self._header_shift()
        if self.sample_ns is not None and t_ns >= self.sample_ns:
            self.bits.append(level)
            if self.dual and len(self.bits) == 2 and level:
                self._kind(self.cmd_layout)     # 1 1 0: a command; the stream's next frame is not due after it
                self.next_rise = None
            if len(self.bits) <= len(self.layout.header) and level != self.layout.header[len(self.bits) - 1]:
                ev.append(self._ev("discarded", t_ns, reason=f"header: slot {len(self.bits)} read {level}, expected "
                                                           f"{1 - level}"))
                if self.streamed:       # the next frame is not due: it locks the robot on again
                    self.next_rise = None
                self.state = WAIT_LOW
                return
            if len(self.bits) == self.n:
                self._end_frame(t_ns, level, ev)
                return
        self._schedule_sample()

    def _end_frame(self, t_ns, level, ev) -> None:
        self.sample_ns = None
        try:
            if self.streamed:
                self._end_streamed(t_ns, level, ev)
                return
            data, control = linkmod.read_frame(self.bits, self.layout)
        except linkmod.FrameError as e:
            ev.append(self._ev("discarded", t_ns, reason=f"{type(e).__name__}: {e}"))
            self.state = WAIT_LOW if level else HUNT
            return
        cmd = linkmod.command_from_bits(data, self.layout)
        self.pending = cmd
        self.pending_seq = control["seq"]
        self.checksum = colours.checksum_colour(data, control.get("seq"))
        if self.nedges < 2:
            self.c0x2 = (2 * self.C) >> self.fk.f
        self.deadline = self.origin + ((self.c0x2 + self.fk.ack_span2(self.n, self.timing.ack_wait_bits)) >> 1) * \
            self.count_s
        ev.append(self._ev("decoded", t_ns, command=cmd.as_dict(), reason=f"checksum colour {self.checksum}",
                           seq=self.pending_seq))
        self.state = ACK_LOW if level else ACK_HIGH

    def _end_streamed(self, t_ns, level, ev) -> None:
        """A streamed frame's end: the next frame's header is due where this one's trailer ends, if this one was
        due or checks; a checking frame runs if it was due (else it only locks the robot on)."""
        self.state = WAIT_LOW if level else HUNT
        last_sample = self.origin + self.sample_at * self.count_s   # the trailer's: the next header rises within a slot
        try:
            sp = linkmod.setpoint_from_frame(self.bits, self.layout)
        except linkmod.FrameError:
            self.next_rise = last_sample if self.due else None
            raise
        self.Pp = self.P
        self.next_rise = last_sample
        if not self.due:
            raise linkmod.Unsynchronised("the frame checks but no frame was due where it began: taken to lock on")
        self._setpoint(t_ns, sp, ev)

    def _setpoint(self, t_ns: int, sp, ev) -> None:
        """Execute a setpoint whose frame checked: replace whatever runs, hold it `hold_ms` on this robot's clock."""
        k = linkmod.MAX_SPEED / linkmod.SETPOINT_MAX
        wheels = (sp.left * k, sp.right * k)
        if self.cmd_end_ns is not None:         # dual: a command drives; the setpoint waits behind it, its hold running
            s = self.sp_saved
            repeat = s is not None and s[3] > t_ns and s[1] == sp.as_dict()
            end = self._true_ns(self._local(t_ns) + sp.hold_ms * 1e-3)
            self.sp_saved = (wheels, sp.as_dict(), s[2] if repeat else t_ns, end, linkmod.setpoint_colour(sp))
            ev.append(self._ev("setpoint", t_ns, command=sp.as_dict(), reason="repeat" if repeat else "new"))
            return
        running = self.motion_end_ns is not None and self.motion_start_ns <= t_ns < self.motion_end_ns
        repeat = running and self.motion_cmd == sp.as_dict()
        if running and not repeat:
            ev.append({"kind": "finished", "t_ns": t_ns, "bits": None, "command": self.motion_cmd,
                       "reason": "replaced"})
        if not repeat:
            self.motion, self.motion_cmd, self.motion_start_ns = wheels, sp.as_dict(), t_ns
        self.motion_led = linkmod.setpoint_colour(sp)
        self.motion_end_ns = self._true_ns(self._local(t_ns) + sp.hold_ms * 1e-3)
        ev.append(self._ev("setpoint", t_ns, command=sp.as_dict(), reason="repeat" if repeat else "new"))

    def _ack_low(self, t_ns, L, level, ev) -> None:
        if L >= self.deadline:
            self._no_ack(t_ns, level, ev)
        elif not level:
            self.state = ACK_HIGH

    def _ack_high(self, t_ns, L, level, ev) -> None:
        if L >= self.deadline:
            self._no_ack(t_ns, level, ev)
        elif level and self.pending_seq == self.last_seq:
            # a repeat: the base station missed our yellow and sent the command again; confirm, do not drive
            self.repeat_yellow_until_ns = self._true_ns(self.deadline)
            ev.append(self._ev("repeat", t_ns, command=self.pending.as_dict(), seq=self.pending_seq,
                               reason=f"ACK of a repeat: seq {self.pending_seq} was executed last; not driven"))
            self.checksum = None
            self.state = WAIT_LOW
        elif level:
            cmd = self.pending.as_dict()
            self.last_seq = self.pending_seq
            if self.dual and self.cmd_end_ns is None and self.motion_end_ns is not None and \
                    self.motion_start_ns <= t_ns < self.motion_end_ns:
                # a setpoint runs: the command overrides it for its duration, its hold running on
                self.sp_saved = (self.motion, self.motion_cmd, self.motion_start_ns, self.motion_end_ns,
                                 self.motion_led)
            if self.motion_end_ns is not None:
                ev.append({"kind": "finished", "t_ns": t_ns, "bits": None, "command": self.motion_cmd,
                           "reason": "replaced"})
            self.motion = (self.pending.left, self.pending.right)
            self.motion_led = "yellow"
            self.motion_cmd = cmd
            self.motion_start_ns = t_ns
            self.motion_end_ns = self._true_ns(L + self.pending.duration_ms * 1e-3)
            if self.dual:
                self.cmd_end_ns = self.motion_end_ns
            ev.append(self._ev("executed", t_ns, command=cmd, reason="ACK", seq=self.pending_seq))
            self.checksum = None
            self.state = WAIT_LOW

    def _no_ack(self, t_ns, level, ev) -> None:
        ev.append(self._ev("discarded", t_ns, command=self.pending.as_dict(), seq=self.pending_seq,
                           reason=f"no ACK within {self.timing.ack_wait_bits} bit periods"))
        self.checksum = None
        self.state = WAIT_LOW if level else HUNT

    def _wait_low(self, t_ns, L, level, ev) -> None:
        if not level:
            self.state = HUNT
