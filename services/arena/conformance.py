"""The differential test of the robot's receiver: the Python model (services/arena/firmware.py) and the real
firmware (the ELF under simavr, services/arena/avr.py) fed the same comparator streams must decide the same.

One robot pair per (layout, clock error, phase, front end) receives a stream of frames, one after another with
the base station's spacing (the next header after every robot has given up on the ACK): every command of the
layout (each with the other seq, where the layout has one), and, after every fourth, a corrupted exchange in turn:
bad parity, a missing ACK, a stray 1 while idle (one slot: it reads as a valid all-zero frame, never ACKed), a
glitch (a 1 of 3 ms), and with a seq a repeat (the last frame again, ACKed: confirmed, not driven). The front end
is ideal (levels switch at the projector frame) or skewed as the arena's (rises 0.5 ms late, falls 2.9 ms late).

Per exchange both must give the same decisions (decoded / executed / discarded, the same command), the ELF's
LED on PB1 must show exactly the model's checksum colour, the ELF must start within one slot of the model, and
its servo pulses must carry the command's wheel speeds.

The streamed setpoint layout is fed frames back to back (plan_stream): setpoints, and after every fourth a
corruption in turn: a CRC slot flipped, a data slot flipped, the header's 1 lost (the robot starts on a later
edge and must lock on again), an idle frame (dark: the next is due), a repeat. Both must take the same decisions
(setpoint / discarded, the same values), the ELF's wheels and LED (the counter's colour) must follow.

`python -m services.arena.conformance` runs the full set (every command of the command layouts and 841 setpoints
at clock errors -5, 0 and +5 %, at phase 0 with the ideal front end and at phase 1/2 bit with the skewed one) and
prints the tally; the test suite runs a sample. `--corrupt N` feeds the ELF N frames with 1-3 slots flipped
(every such error is within the CRC layouts' Hamming distance): each command frame ACKed, as if its colour had
matched, setpoints back to back; it counts the wrong executions (there must be none).
"""
from __future__ import annotations

import argparse
import sys
import time
from bisect import bisect_right
from dataclasses import dataclass, field

from swarmlight import colours
from swarmlight import link as linkmod

from .avr import AvrFirmware
from .firmware import Firmware

CORRUPTIONS = ("parity", "no_ack", "stray", "glitch", "repeat")   # repeat: only in a layout with a seq
SKEWS = {"ideal": (0, 0), "frontend": (500_000, 2_900_000)}     # (rise, fall) delays, ns


def skew(name: str, timing: linkmod.LinkTiming) -> tuple[int, int]:
    """A front end's (rise, fall) delays at the timing's slot rate: the paper's at 60 slots a second, the fast
    robot's (its high-pass scaled by the slot rate, docs/projector.md) the same share of a slot in bit-plane mode."""
    return tuple(round(d / timing.planes) for d in SKEWS[name])
F_FIRST = 6


def has_seq(layout) -> bool:
    return any(f.name == "seq" for f in getattr(linkmod.get_layout(layout), "control", ()))


def encode(cmd, layout, seq: int) -> list[int]:
    return linkmod.encode(cmd, layout, seq=seq) if has_seq(layout) else linkmod.encode(cmd, layout)


def streamed(layout) -> bool:
    return linkmod.get_layout(layout).mapping == "setpoint"


def every_setpoint(n: int | None = None):
    """Every (left, right) pair of levels, the hold and counter turning; n: an even sample of them."""
    m = linkmod.SETPOINT_MAX
    pairs = [(a, b) for a in range(-m, m + 1) for b in range(-m, m + 1)]
    if n:
        pairs = [pairs[(i * len(pairs)) // n] for i in range(n)]
    return [linkmod.Setpoint(a, b, linkmod.HOLDS_MS[k % 4], (k // 4) % 4) for k, (a, b) in enumerate(pairs)]


STREAM_CORRUPTIONS = ("crc", "data", "header", "idle", "repeat")


def plan_stream(setpoints, turn: int = 0) -> list["Exchange"]:
    """Setpoint frames back to back, a corruption after every fourth (in turn, from STREAM_CORRUPTIONS[turn])."""
    n = linkmod.LAYOUTS[linkmod.SETPOINT_LAYOUT].frame_slots
    out, f = [], F_FIRST
    for k, sp in enumerate(setpoints):
        slots = linkmod.encode_setpoint(sp)
        out.append(Exchange("setpoint", sp, f, slots, None, f + n))
        f += n
        if k % 4 == 3:
            bad = STREAM_CORRUPTIONS[(k // 4 + turn) % len(STREAM_CORRUPTIONS)]
            s = list(slots)
            if bad == "crc":
                s[n - 3] ^= 1
            elif bad == "data":
                s[5] ^= 1
            elif bad == "header":
                s[0] = 0
            elif bad == "idle":
                s = [0] * n
            out.append(Exchange(bad, sp, f, s, None, f + n))
            f += n
    return out


DUAL = "setpoint+motion8crc"


def plan_dual(setpoints, commands, timing: linkmod.LinkTiming, turn: int = 0, run: int = 3) -> list["Exchange"]:
    """A dual receiver's traffic: the stream (plan_stream's setpoints and corruptions, back to back) with a
    motion8crc exchange (plan's commands and corruptions) after every `run` frames, right after the last frame's
    trailer (a command mid-stream); the stream resumes after the exchange's gap (an idle line: due), and its
    setpoints arrive while the command drives (the command overrides them for its duration)."""
    sp = plan_stream(setpoints, turn)
    cmd_layout = linkmod.DUAL_RECEIVERS[DUAL][1]
    cmds = plan(cmd_layout, commands, timing, turn)
    out, f, i = [], F_FIRST, 0
    for k, ex in enumerate(sp):
        out.append(Exchange(ex.kind, ex.command, f, ex.slots, None, f + len(ex.slots)))
        f += len(ex.slots)
        if k % run == run - 1 and i < len(cmds):
            c = cmds[i]
            i += 1
            ack = None if c.ack is None else c.ack - c.first + f
            # after an ACK the stream resumes once the line was idle (IDLE_SLOTS, and 8 more for a 5 % clock: due),
            # while the command drives; without one, after the exchange's gap (every robot has given up on the ACK)
            end = f + (c.end - c.first) if ack is None else ack + 1 + linkmod.IDLE_SLOTS + 8
            out.append(Exchange(c.kind, c.command, f, c.slots, ack, end))
            f = end
    return out


def _run_both(layout, clock_error, phase_s, skew_name, exchanges, timing, elf, t_end=None):
    """The same light into the model and the ELF under simavr, to T_END (the last exchange's end): (the model's
    events, the ELF's, the ELF's pin log, its LED's changes, where this run stands for a message)."""
    changes = stream(exchanges, timing, skew(skew_name, timing))
    t_end = timing.frame_start_ns(exchanges[-1].end) if t_end is None else t_end
    model = Firmware(0, timing, layout=layout, clock_error=clock_error, phase_s=phase_s, pulse_phase_s=phase_s)
    log: list = []
    avr = AvrFirmware(0, timing, layout=layout, clock_error=clock_error, phase_s=phase_s, pulse_phase_s=phase_s,
                      elf=elf, log=log)
    em, ea = run_model(model, changes, t_end), run_elf(avr, changes, t_end)
    leds = [(t, v) for k, t, v in log if k == 0]
    return em, ea, log, leds, f"{layout} clock {clock_error:+.0%} phase {phase_s * 1e3:.1f} ms {skew_name}"


def _frame(tally, ex, em, ea, timing) -> tuple[list, list, list]:
    """Exchange EX counted: the model's and the ELF's events within it, and the first difference (their decisions)."""
    tally.frames += 1
    a, b = timing.frame_start_ns(ex.first), timing.frame_start_ns(ex.end)
    wm = [e for e in em if a <= e["t_ns"] < b]
    wa = [e for e in ea if a <= e["t_ns"] < b]
    why = [] if _decisions(wm) == _decisions(wa) else [f"decisions: model {_decisions(wm)}, ELF {_decisions(wa)}"]
    return wm, wa, why


def compare_dual(clock_error, phase_s, skew_name, exchanges, timing, elf=None) -> "Tally":
    """The dual receiver: per exchange (a setpoint frame or a command's exchange) the same decisions, the same
    checksum colours on the ELF's LED."""
    tally = Tally()
    em, ea, log, leds, where = _run_both(DUAL, clock_error, phase_s, skew_name, exchanges, timing, elf)

    def at(hist, t):
        i = bisect_right([h[0] for h in hist], t) - 1
        return hist[i][1] if i >= 0 else None
    for ex in exchanges:
        wm, wa, why = _frame(tally, ex, em, ea, timing)
        # the checksum colour on the ELF's LED just after its decision (a setpoint's counter colour may be the same:
        # the LED need not change)
        want = [e["reason"].split()[-1] for e in wm if e["kind"] == "decoded"]
        shown = [at(leds, e["t_ns"] + 2_000_000) for e in wa if e["kind"] == "decoded"]
        if want != shown:
            why.append(f"checksum colour: model {want}, ELF's LED {shown}")
        ran = [e for e in wm if e["kind"] in ("executed", "setpoint")]
        tally.judge(where, ex, bool(ran) and bool([e for e in wa if e["kind"] in ("executed", "setpoint")]),
                    bool(ran), why)
    return tally


def compare_stream(layout, clock_error, phase_s, skew_name, exchanges, timing, elf=None) -> "Tally":
    """The model and the ELF fed the same stream: per frame the same decisions; each setpoint the ELF runs starts
    within a slot of the model's, its servos carry the levels, its LED the counter's colour."""
    tally = Tally()
    # past the last frame: 4 slots, and at least the 8 ms after its start the servo check reads plus a servo period
    t_end = max(timing.frame_start_ns(exchanges[-1].end + 4), timing.frame_start_ns(exchanges[-1].end) + 30_000_000)
    em, ea, log, _, where = _run_both(layout, clock_error, phase_s, skew_name, exchanges, timing, elf, t_end)
    hist = {k: [(t, v) for kk, t, v in log if kk == k] for k in (0, 1, 2)}
    bit_ns = timing.bit_s * 1e9
    scale = linkmod.MAX_SPEED / linkmod.SETPOINT_MAX

    def at(h, t):
        i = bisect_right([x[0] for x in h], t) - 1
        return h[i][1] if i >= 0 else 0

    for ex in exchanges:
        wm, wa, why = _frame(tally, ex, em, ea, timing)
        xm = [e for e in wm if e["kind"] == "setpoint"]
        xa = [e for e in wa if e["kind"] == "setpoint"]
        if xm and xa:
            tm, ta, c = xm[0]["t_ns"], xa[0]["t_ns"], xm[0]["command"]
            if abs(tm - ta) > bit_ns:
                why.append(f"start: model {tm / 1e6:.1f} ms, ELF {ta / 1e6:.1f} ms")
            got = (at(hist[1], ta + 8_000_000), at(hist[2], ta + 8_000_000))
            if got != (c["left"] * scale if c["left"] else 0, c["right"] * scale if c["right"] else 0):
                why.append(f"servo pulses give {got}, the setpoint {c}")
            if at(hist[0], ta + 8_000_000) != linkmod.setpoint_colour(c["counter"]):
                why.append(f"LED {at(hist[0], ta + 8_000_000)}, the counter's colour "
                           f"{linkmod.setpoint_colour(c['counter'])}")
        tally.judge(where, ex, bool(xm and xa), bool(xm), why)
    return tally


def every_command(layout: str):
    for left in range(-7, 8):
        for right in range(-7, 8):
            for ms in linkmod.DURATIONS_MS:
                cmd = linkmod.Command(left, right, ms)
                try:
                    linkmod.encode(cmd, layout)
                except linkmod.CommandError:
                    continue
                yield cmd


@dataclass
class Exchange:
    kind: str                  # "command" or a corruption
    command: linkmod.Command | None
    first: int                 # projector frame of the first slot
    slots: list[int]           # projected from `first`, one a frame
    ack: int | None            # projector frame of the ACK
    end: int                   # the next exchange starts here


@dataclass
class Tally:
    frames: int = 0
    executed: int = 0
    discarded: int = 0
    mismatches: list = field(default_factory=list)

    def judge(self, where: str, ex, both_ran: bool, model_ran: bool, why: list[str]) -> None:
        """One exchange: executed by both, discarded by the model, and what the two did differently."""
        if both_ran:
            self.executed += 1
        elif not model_ran:
            self.discarded += 1
        if why:
            self.mismatches.append(f"{where} frame {ex.first} {ex.kind} {ex.command}: " + "; ".join(why))


def plan(layout: str, commands, timing: linkmod.LinkTiming, turn: int = 0) -> list[Exchange]:
    """The exchanges for the commands, a corrupted one after every fourth (in turn, starting at CORRUPTIONS[turn])."""
    lay = linkmod.get_layout(layout)
    n = lay.frame_slots
    gap = timing.retry_frame(0, n) + 3                  # every robot has given up on the ACK by then
    ack_last = timing.last_ack_end_frame(0, n) - 1      # the latest ACK the base station sends
    out, f = [], F_FIRST
    kinds = CORRUPTIONS if has_seq(lay) else CORRUPTIONS[:-1]
    for k, cmd in enumerate(commands):
        slots = encode(cmd, lay, k % 2)        # each command the other seq: each is new
        ack = n + 4 + k % max(1, min(4, ack_last - n - 3))
        out.append(Exchange("command", cmd, f, slots, f + ack, f + gap))
        f += gap
        if k % 4 == 3:
            bad = kinds[(k // 4 + turn) % len(kinds)]
            if bad == "parity":
                s = list(slots)
                s[-1] ^= 1
                out.append(Exchange(bad, cmd, f, s, None, f + gap))   # the base station sees no colour: no ACK
            elif bad == "no_ack":
                out.append(Exchange(bad, cmd, f, slots, None, f + gap))
            elif bad == "stray":
                out.append(Exchange(bad, None, f, [1], None, f + gap))
            elif bad == "glitch":
                out.append(Exchange(bad, None, f, [], None, f + gap))
            else:                              # the same frame again, ACKed: the base station missed the yellow
                out.append(Exchange(bad, cmd, f, slots, f + ack, f + gap))
            f += gap
    return out


def stream(exchanges: list[Exchange], timing: linkmod.LinkTiming, skew: tuple[int, int]) -> list[tuple[int, int]]:
    """The comparator's changes (t_ns, level) for the exchanges."""
    rise, fall = skew
    out: list[tuple[int, int]] = []
    level = 0
    for ex in exchanges:
        lit = {ex.first + i: b for i, b in enumerate(ex.slots)}
        if ex.ack is not None:
            lit[ex.ack] = 1
        for fr in range(ex.first, ex.end):
            v = lit.get(fr, 0)
            if v != level:
                t = timing.frame_start_ns(fr)
                out.append((t + (rise if v else fall), v))
                level = v
        if ex.kind == "glitch":
            t = timing.frame_start_ns(ex.first) + timing.frame_start_ns(1) // 3
            out += [(t + rise, 1), (t + 3_000_000 + fall, 0)]
    return out


def run_model(fw: Firmware, changes, t_end: int) -> list[dict]:
    ev, level = [], 0
    for t, v in changes:
        ev += fw.skip_polls_until(t, level)
        level = v
    return ev + fw.skip_polls_until(t_end, level)


def run_elf(fw: AvrFirmware, changes, t_end: int, chunk_ns: int = 100_000_000) -> list[dict]:
    ev, i = [], 0
    t = 0
    while t < t_end:
        t = min(t + chunk_ns, t_end)
        j = bisect_right([c[0] for c in changes[i:i + 200]], t - 1) + i
        ev += fw.feed(t, changes[i:j])
        i = j
    return ev


def _decisions(evs: list[dict]) -> list[tuple]:
    return [(e["kind"], None if e["kind"] == "discarded" and e["command"] is None else
             tuple(sorted((e["command"] or {}).items()))) for e in evs if e["kind"] != "finished"]


def compare(layout, clock_error, phase_s, skew_name, exchanges, timing, elf=None) -> Tally:
    tally = Tally()
    em, ea, log, leds, where = _run_both(layout, clock_error, phase_s, skew_name, exchanges, timing, elf)
    wheels = {1: [(t, v) for k, t, v in log if k == 1], 2: [(t, v) for k, t, v in log if k == 2]}
    bit_ns = timing.bit_s * 1e9

    def window(evs, ex):
        a, b = timing.frame_start_ns(ex.first), timing.frame_start_ns(ex.end)
        return [e for e in evs if a <= e["t_ns"] < b]

    def at(hist, t):
        i = bisect_right([h[0] for h in hist], t) - 1
        return hist[i][1] if i >= 0 else 0

    for ex in exchanges:
        tally.frames += 1
        wm, wa = window(em, ex), window(ea, ex)
        why = []
        if _decisions(wm) != _decisions(wa):
            why.append(f"decisions: model {_decisions(wm)}, ELF {_decisions(wa)}")
        dec = [e for e in wm if e["kind"] == "decoded"]
        a, b = timing.frame_start_ns(ex.first), timing.frame_start_ns(ex.end)
        shown = [v for t, v in leds if a <= t < b and v in colours.CHECKSUM_PALETTE]
        want = [e["reason"].split()[-1] for e in dec]
        if shown != want:
            why.append(f"checksum colour: model {want}, ELF's LED {shown}")
        xm = [e for e in wm if e["kind"] == "executed"]
        xa = [e for e in wa if e["kind"] == "executed"]
        if xm and xa:
            tm, ta = xm[0]["t_ns"], xa[0]["t_ns"]
            yellow = [t for t, v in leds if t >= ta - bit_ns and v == "yellow"]
            if abs(tm - ta) > bit_ns or not yellow or abs(yellow[0] - tm) > bit_ns:
                why.append(f"start: model {tm / 1e6:.1f} ms, ELF {ta / 1e6:.1f} ms, yellow from "
                           f"{yellow[0] / 1e6 if yellow else None} ms")
            c = xm[0]["command"]
            got = (at(wheels[1], ta + 8_000_000), at(wheels[2], ta + 8_000_000))
            if got != (c["left"], c["right"]):
                why.append(f"servo pulses give {got}, the command {c}")
        tally.judge(where, ex, bool(xm and xa), bool(xm), why)
    return tally


def run(layouts, clock_errors, phases, skews, sample: int | None = None, timing=None, elf=None,
        out=None, pairs=False) -> Tally:
    """Every (layout, clock error, phase, front end), or with pairs=True the phases and front ends paired."""
    timing = timing or linkmod.LinkTiming()
    total = Tally()
    for layout in layouts:
        dual = layout in linkmod.DUAL_RECEIVERS
        cmds = every_setpoint() if dual or streamed(layout) else list(every_command(layout))
        cmd_all = list(every_command(linkmod.DUAL_RECEIVERS[layout][1])) if dual else []
        for ci, err in enumerate(clock_errors):
            for pi, ph in enumerate(phases):
                for si, skew in enumerate(skews):
                    if pairs and pi != si:
                        continue
                    chosen, cmd_chosen = cmds, cmd_all
                    k = ci * 7 + pi * 3 + si
                    if sample:
                        chosen = [cmds[(k + i * (len(cmds) // sample)) % len(cmds)] for i in range(sample)]
                        cmd_chosen = cmd_all and [cmd_all[(k + i * (len(cmd_all) // sample)) % len(cmd_all)]
                                                  for i in range(sample)]
                    t0 = time.perf_counter()
                    if dual:                    # a command after every third frame: every command, the setpoints
                        run_len = max(1, len(chosen) // max(1, len(cmd_chosen)))   # spread over the stream
                        ex = plan_dual(chosen, cmd_chosen, timing, turn=ci + pi + si, run=min(3, run_len))
                        r = compare_dual(err, ph * timing.bit_s, skew, ex, timing, elf)
                    elif streamed(layout):
                        ex = plan_stream(chosen, turn=ci + pi + si)
                        r = compare_stream(layout, err, ph * timing.bit_s, skew, ex, timing, elf)
                    else:
                        ex = plan(layout, chosen, timing, turn=ci + pi + si)
                        r = compare(layout, err, ph * timing.bit_s, skew, ex, timing, elf)
                    total.frames += r.frames
                    total.executed += r.executed
                    total.discarded += r.discarded
                    total.mismatches += r.mismatches
                    if out:
                        print(f"{layout} {err:+.0%} phase {ph:.2f} bit {skew}: {r.frames} frames, "
                              f"{r.executed} executed, {r.discarded} discarded, {len(r.mismatches)} mismatches "
                              f"({time.perf_counter() - t0:.1f} s)", file=out, flush=True)
    return total


def corrupt_run(layout: str, n: int, seed: int = 1, clock_error: float = 0.03, chunk: int = 2000,
                out=None) -> dict:
    """n frames of `layout`, each with 1..3 of its slots flipped at random, fed to the ELF under simavr (skewed
    front end). Commands: each corrupted frame followed by a frame's length of dark and more (the base station
    starts no header before the ACK wait is over, far longer); a frame the robot decodes is counted (the CRC missed
    it), and counted wrong if the checksum colour it shows is the one the base station expects for the frame it
    sent (it would send the ACK: a wrong execution). Setpoints: back to back, each corrupted frame followed by a
    clean one; any setpoint run that is not the clean frame's is wrong. Returns the counts."""
    import random
    lay = linkmod.get_layout(layout)
    rnd = random.Random(seed)
    timing = linkmod.LinkTiming()
    m = linkmod.SETPOINT_MAX
    wrong = fed = clean_run = clean = decoded = 0
    fw = AvrFirmware(0, timing, layout=layout, clock_error=clock_error, phase_s=0.3 * timing.bit_s,
                     pulse_phase_s=0.3 * timing.bit_s)
    t0 = time.perf_counter()
    f, done = F_FIRST, 0
    while done < n:
        exs = []
        for _ in range(min(chunk, n - done)):
            if streamed(lay):
                sp = linkmod.Setpoint(rnd.randint(-m, m), rnd.randint(-m, m), rnd.choice(linkmod.HOLDS_MS),
                                      rnd.randint(0, 3))
                slots = linkmod.encode_setpoint(sp, lay)
            else:
                while True:
                    cmd = linkmod.Command(rnd.randint(-7, 7), rnd.randint(-7, 7), rnd.choice(linkmod.DURATIONS_MS))
                    try:
                        seq = rnd.randint(0, 1)
                        slots = linkmod.encode(cmd, lay, seq)
                        sp = (cmd, seq)
                        break
                    except linkmod.CommandError:
                        continue
            bad = list(slots)
            for i in rnd.sample(range(len(bad)), rnd.randint(1, 3)):
                bad[i] ^= 1
            span = len(bad) if streamed(lay) else 2 * len(bad) + 2
            exs.append(Exchange("corrupt", sp, f, bad, None, f + span))
            f += span
            if streamed(lay):
                exs.append(Exchange("setpoint", sp, f, slots, None, f + len(slots)))
                f += len(slots)
            done += 1
        t_end = timing.frame_start_ns(exs[-1].end)
        evs = fw.feed(t_end, stream(exs, timing, SKEWS["frontend"]))
        starts = [timing.frame_start_ns(e.first) for e in exs]
        for e in evs:
            ex = exs[max(0, bisect_right(starts, e["t_ns"]) - 1)]
            if e["kind"] == "setpoint":
                ok = ex.kind == "setpoint" and e["command"] == ex.command.as_dict()
                wrong += not ok
                clean_run += ok
            elif e["kind"] == "decoded":
                decoded += 1
                cmd, seq = ex.command
                wrong += e["reason"].split()[-1] == linkmod.expected_colour(cmd, lay, seq)
        fed += sum(e.kind == "corrupt" for e in exs)
        clean += sum(e.kind == "setpoint" for e in exs)
        if out:
            print(f"{layout}: {fed} corrupted frames fed, {wrong} wrong" +
                  ("" if streamed(lay) else f", {decoded} decoded (the CRC missed them; the colour did not)") +
                  (f", {clean_run}/{clean} clean setpoints run" if streamed(lay) else "") +
                  f" ({time.perf_counter() - t0:.0f} s)", file=out, flush=True)
    return {"layout": layout, "corrupted": fed, "wrong": wrong, "decoded": decoded, "clean": clean,
            "clean_run": clean_run}


def bench(seconds: float, robots: int = 8, layout: str = "motion8", out=sys.stdout) -> dict:
    """The cost of a robot's receiver, the ELF under simavr beside the model: `robots` robots each receiving
    commands back to back at the base station's pace (every exchange ACKed) for `seconds` simulated seconds, fed
    by projector frame as the arena does. CPU time per simulated second per robot, and what one core keeps up with
    at real-time pace (lockstep runs slower than real time, so at least that many there)."""
    timing = linkmod.LinkTiming()
    cmds = list(every_command(layout))
    per_ex = plan(layout, cmds[:1], timing)[0].end - F_FIRST
    n_ex = int(seconds * timing.refresh_hz / per_ex) + 1
    res = {}
    for kind in ("avr", "model"):
        fws, streams = [], []
        for i in range(robots):
            err, ph = (i / max(1, robots - 1) - 0.5) * 0.06, (i % 4) / 4 * timing.bit_s
            ex = plan(layout, [cmds[(i * 37 + k * 11) % len(cmds)] for k in range(n_ex)], timing)
            ex = [e for e in ex if e.kind == "command"]
            streams.append(stream(ex, timing, SKEWS["frontend"]))
            fws.append(AvrFirmware(i, timing, layout, err, ph, pulse_phase_s=ph) if kind == "avr" else
                       Firmware(i, timing, layout, err, ph, pulse_phase_s=ph))
        steps0 = sum(fw.steps for fw in fws) if kind == "avr" else 0
        frames = int(seconds * timing.refresh_hz)
        idx = [0] * robots
        levels = [0] * robots
        executed = 0
        c0 = time.process_time()
        for f in range(frames):
            t1 = timing.frame_start_ns(f + 1)
            for i, fw in enumerate(fws):
                ch, j = streams[i], idx[i]
                k = j
                while k < len(ch) and ch[k][0] < t1:
                    k += 1
                if kind == "avr":
                    ev = fw.feed(t1, ch[j:k])
                else:
                    ev = []
                    for t, v in ch[j:k]:
                        ev += fw.skip_polls_until(t, levels[i])
                        levels[i] = v
                    ev += fw.skip_polls_until(t1, levels[i])
                idx[i] = k
                executed += sum(e["kind"] == "executed" for e in ev)
        cpu = time.process_time() - c0
        per = cpu / seconds / robots
        res[kind] = {"cpu_s_per_sim_s_per_robot": round(per, 5), "robots_per_core_real_time": round(1 / per, 1),
                     "executed": executed}
        if kind == "avr":
            res[kind]["steps_per_sim_ms"] = round((sum(fw.steps for fw in fws) - steps0) / seconds / 1e3 / robots, 1)
        print(f"{kind}: {robots} robots x {seconds:g} s: {cpu:.2f} s CPU, {per * 1e3:.2f} ms CPU per simulated s per "
              f"robot, {1 / per:.0f} robots per core at real-time pace, {executed} commands executed"
              + (f", {res[kind]['steps_per_sim_ms']} simavr steps per simulated ms" if kind == "avr" else ""),
              file=out, flush=True)
    return res


def bitplanes_timing() -> linkmod.LinkTiming:
    """The link timing of bit-plane mode, as `up --set projector.mode=bitplanes` and the fast firmware build have it."""
    from swarmlight import config
    cfg = config.load(sets=["projector.mode=bitplanes"])
    return linkmod.LinkTiming.from_config(cfg["link"], cfg["projector"]["refresh_hz"], cfg["camera"]["fps"],
                                          linkmod.slots_per_refresh(cfg["projector"]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", type=float, metavar="SECONDS", help="measure the cost instead (simulated seconds)")
    ap.add_argument("--sample", type=int, help="commands per robot (default: every command)")
    ap.add_argument("--phases", type=float, nargs=2, default=[0.0, 0.5],
                    help="robot phases in bits, for the ideal and the skewed front end")
    ap.add_argument("--corrupt", type=int, metavar="N", help="feed the ELF N frames with 1-3 slots flipped, per CRC "
                    "layout, and count the wrong executions instead")
    ap.add_argument("--dual", action="store_true", help="the dual receivers only (setpoints and commands in one ELF: "
                    "`make firmware` builds it with the others)")
    ap.add_argument("--bitplanes", action="store_true", help="at 1,440 slots a second: the fast robot's timing "
                    "(config/bitplanes.toml) and its ELFs (firmware/build-bitplanes)")
    a = ap.parse_args(argv)
    if a.corrupt:
        bad = 0
        for name, lay in linkmod.LAYOUTS.items():
            if lay.check == "crc8":
                bad += corrupt_run(name, a.corrupt, out=sys.stdout)["wrong"]
        return 1 if bad else 0
    if a.bench:
        bench(a.bench)
        return 0
    t0 = time.perf_counter()
    timing = bitplanes_timing() if a.bitplanes else None
    layouts = list(linkmod.DUAL_RECEIVERS) if a.dual else list(linkmod.LAYOUTS)
    r = run(layouts, (-0.05, 0.0, 0.05), a.phases, list(SKEWS), a.sample, timing=timing, out=sys.stdout,
            pairs=True)
    for m in r.mismatches[:20]:
        print("MISMATCH", m)
    print(f"{r.frames} frames: {r.executed} executed, {r.discarded} discarded, {len(r.mismatches)} mismatches "
          f"({time.perf_counter() - t0:.0f} s)")
    return 1 if r.mismatches else 0


if __name__ == "__main__":
    sys.exit(main())
