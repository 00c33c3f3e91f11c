"""The robot's receiver driven with sampled comparator levels (the scheduled bit of each projector frame)."""
import pytest
from hypothesis import given, settings, strategies as st

from services.arena.firmware import Firmware
from swarmlight import colours, link

T = link.LinkTiming()
F0 = 6


def drive(slots, clock_error=0.0, phase=0.0, ack_frame=None, layout="motion8", frames=None, skip=False):
    fw = Firmware(0, T, layout=layout, clock_error=clock_error, phase_s=phase)
    seq = {F0 + i: b for i, b in enumerate(slots)}
    if ack_frame is not None:
        seq[F0 + ack_frame] = 1
    end = T.frame_start_ns(frames or F0 + len(slots) + 90)
    evs, leds, moving = [], [], False
    while fw.next_wake_ns() < end:
        t = fw.next_wake_ns()
        if skip and seq.get(T.frame_of(t), 0) == 0:
            nxt = min([T.frame_start_ns(f) for f in seq if T.frame_start_ns(f) > t] + [end])
            evs += fw.skip_polls_until(nxt, 0)
            continue
        evs += fw.wake(t, seq.get(T.frame_of(t), 0))
        leds.append(fw.led(t))
        moving |= fw.wheels(t) != (0, 0)
    return fw, evs, leds, moving


def kinds(evs):
    return [e["kind"] for e in evs]


@settings(max_examples=150, deadline=None)
@given(st.integers(-7, 7), st.integers(-7, 7), st.sampled_from(link.DURATIONS_MS),
       st.floats(-0.05, 0.05), st.floats(0.0, 1.0), st.sampled_from(["motion8", "wheels11"]))
def test_decodes_at_60bps_any_clock_error_and_phase(left, right, ms, err, phase, layout):
    if layout == "motion8":
        right = left if right % 2 else -left
    cmd = link.Command(left, right, ms)
    slots = link.encode(cmd, layout)
    fw, evs, leds, _ = drive(slots, err, phase * T.bit_s, ack_frame=len(slots) + 4, layout=layout)
    dec = [e for e in evs if e["kind"] == "decoded"]
    assert len(dec) == 1 and dec[0]["bits"] == slots and dec[0]["command"] == cmd.as_dict()
    ex = [e for e in evs if e["kind"] == "executed"]
    assert len(ex) == 1 and ex[0]["command"] == cmd.as_dict()
    assert colours.checksum_colour(link.data_bits(cmd, layout)) in leds and "yellow" in leds
    assert kinds(evs)[-1] == "finished"


def test_broken_header_is_rejected_and_robot_does_not_move():
    slots = link.encode(link.Command(2, 2, 300))
    _, evs, _, moving = drive([1, 1] + slots[2:], ack_frame=20)
    assert kinds(evs)[0] == "discarded" and "header" in evs[0]["reason"] and not moving
    assert "executed" not in kinds(evs)


def test_parity_error_is_rejected_and_robot_does_not_move():
    slots = link.encode(link.Command(2, 2, 300))
    slots[5] ^= 1
    _, evs, leds, moving = drive(slots, 0.03, 0.004)
    assert kinds(evs) == ["discarded"] and "ParityError" in evs[0]["reason"] and not moving
    assert not set(leds) & set(colours.CHECKSUM_PALETTE)


def test_a_lone_flash_then_another_is_no_frame_and_no_ack():
    """A lone 1 reads as a header, then zeros: good parity, but no 1 in its data (link.NoData). Every command sent
    holds a 1 there, so the robot discards it: the next flash is not taken for its ACK."""
    _, evs, leds, moving = drive([1], ack_frame=15)
    assert set(kinds(evs)) == {"discarded"} and "NoData" in evs[0]["reason"] and not moving   # the flash: another
    assert not set(leds) & set(colours.CHECKSUM_PALETTE)
    with pytest.raises(link.NoData):
        link.decode([1, 0] + [0] * 8 + [1, 1])          # a lone seq bit is no command either


def test_missing_ack_discards_and_robot_does_not_move():
    cmd = link.Command(-3, 3, 500)
    _, evs, leds, moving = drive(link.encode(cmd), -0.04, 0.011)
    assert kinds(evs) == ["decoded", "discarded"] and "no ACK" in evs[1]["reason"] and not moving
    assert evs[1]["command"] == cmd.as_dict()


def test_ack_after_the_timeout_is_not_taken():
    slots = link.encode(link.Command(1, 1, 100))
    late = T.retry_frame(0, 12)
    _, evs, _, moving = drive(slots, 0.05, 0.0, ack_frame=late)
    assert "executed" not in kinds(evs)


def test_new_command_replaces_motion_and_status_pulse():
    fw = Firmware(0, T, clock_error=0.01, pulse_phase_s=0.0)
    assert fw.led(int(0.5e9)) == "green" and fw.led(int(2.5e9)) is None
    a, b = link.encode(link.Command(7, 7, 800), seq=0), link.encode(link.Command(-7, -7, 800), seq=1)
    seq = {}
    for f0, s in ((6, a), (40, b)):
        seq.update({f0 + i: x for i, x in enumerate(s)})
        seq[f0 + 15] = 1
    evs = []
    while fw.next_wake_ns() < T.frame_start_ns(120):
        t = fw.next_wake_ns()
        evs += fw.wake(t, seq.get(T.frame_of(t), 0))
    assert kinds(evs) == ["decoded", "executed", "decoded", "finished", "executed", "finished"]
    assert evs[3]["reason"] == "replaced" and evs[5]["reason"] == "done"


def test_skip_polls_equals_polling():
    slots = link.encode(link.Command(4, -4, 600))
    _, e1, _, _ = drive(slots, 0.02, 0.003, ack_frame=16)
    _, e2, _, _ = drive(slots, 0.02, 0.003, ack_frame=16, skip=True)
    assert e1 == e2 and kinds(e1) == ["decoded", "executed", "finished"]


def every_command(layout):
    for left in range(-7, 8):
        for right in range(-7, 8):
            for ms in link.DURATIONS_MS:
                try:
                    link.encode(link.Command(left, right, ms), layout)
                    yield link.Command(left, right, ms)
                except link.CommandError:
                    pass


def test_every_command_decodes_at_the_clock_error_corners():
    """The corners hypothesis found once: frames whose data run ten slots without an edge (stops) drift half
    a bit at 5 %; stops are sent with a 1 (wheels11 "-0", motion8 a reverse at speed 0), so none is left.
    Every command with both seqs (a fresh robot executes either), the seq alternating over the corners."""
    bad = []
    for layout in ("motion8", "wheels11", "motion8crc"):
        for n, cmd in enumerate(every_command(layout)):
            for i, err in enumerate((-0.05, 0.05)):
                for j, phase in enumerate((0.0, 0.5, 1.0)):
                    slots = link.encode(cmd, layout, seq=(n + i + j) % 2)
                    _, evs, _, _ = drive(slots, err, phase * T.bit_s, ack_frame=len(slots) + 4, layout=layout,
                                         skip=True)
                    ex = [e for e in evs if e["kind"] == "executed"]
                    if not (len(ex) == 1 and ex[0]["bits"] == slots and ex[0]["command"] == cmd.as_dict()):
                        bad.append((layout, cmd, err, phase))
    assert not bad, f"{len(bad)} frames misread, e.g. {bad[:3]}"


def run(frames, clock_error=0.01, phase=0.002, end_frame=None):
    """Frames [(first_frame, slots, ack_frame or None)] on one robot's comparator; its events and its LED by
    projector frame."""
    fw = Firmware(0, T, clock_error=clock_error, phase_s=phase, pulse_phase_s=2.5)     # no status pulse early
    seq = {}
    for f0, slots, ack in frames:
        seq.update({f0 + i: b for i, b in enumerate(slots)})
        if ack is not None:
            seq[ack] = 1
    evs, led = [], {}
    while fw.next_wake_ns() < T.frame_start_ns(end_frame or max(seq) + 60):
        t = fw.next_wake_ns()
        evs += fw.wake(t, seq.get(T.frame_of(t), 0))
        led.setdefault(T.frame_of(t), fw.led(t))
    return fw, evs, led


def test_a_repeat_is_confirmed_yellow_but_not_driven():
    """The base station missed the yellow and sends the same frame (same seq) again: the robot shows yellow
    after the ACK, as long as its ACK wait would have lasted, and does not drive again."""
    a = link.encode(link.Command(3, 3, 100), seq=0)
    fw, evs, led = run([(6, a, 22), (60, a, 76)])
    assert kinds(evs) == ["decoded", "executed", "finished", "decoded", "repeat"]
    assert evs[4]["seq"] == 0 and "not driven" in evs[4]["reason"]
    ack_wait_end = 60 + T.ack_deadline_bits(12)[0]
    assert all(led[f] == "yellow" for f in range(78, int(ack_wait_end)))     # the confirmation the camera sees
    assert led[int(ack_wait_end) + 3] != "yellow" and fw.wheels(T.frame_start_ns(80)) == (0, 0)


def test_a_repeat_while_still_driving_does_not_restart_the_motion():
    a = link.encode(link.Command(5, -5, 800), seq=1)
    _, evs, led = run([(6, a, 22), (40, a, 56)])
    assert kinds(evs) == ["decoded", "executed", "decoded", "repeat", "finished"]
    assert evs[4]["reason"] == "done" and evs[4]["t_ns"] < T.frame_start_ns(22 + 49)     # 800 ms from the first ACK


def test_the_next_seq_executes_and_a_fresh_robot_executes_either():
    c0, c1 = link.encode(link.Command(1, 1, 100), seq=1), link.encode(link.Command(-2, -2, 100), seq=0)
    _, evs, _ = run([(6, c0, 22), (50, c1, 66), (100, c1, 116)])
    assert kinds(evs) == ["decoded", "executed", "finished", "decoded", "executed", "finished", "decoded", "repeat"]
    assert [e["seq"] for e in evs if e["kind"] == "executed"] == [1, 0]


def test_a_frame_without_its_ack_is_not_remembered():
    """Only an executed command sets the seq: a frame discarded for want of the ACK leaves it, so the same seq
    executes when it comes with its ACK."""
    a, b = link.encode(link.Command(2, 2, 100), seq=0), link.encode(link.Command(4, 4, 100), seq=1)
    _, evs, _ = run([(6, a, 22), (50, b, None), (120, b, 136)])     # the wait for b's ACK over by 108 (retry_frame)
    assert kinds(evs) == ["decoded", "executed", "finished", "decoded", "discarded", "decoded", "executed",
                          "finished"]
    assert evs[6]["command"] == {"left": 4, "right": 4, "duration_ms": 100} and evs[6]["seq"] == 1


def drive_by_runs(slots, clock_error, phase, ack_frame=None, frames=120):
    """As drive, but the comparator given run by run (a frame's level at once), as the arena does."""
    fw = Firmware(0, T, clock_error=clock_error, phase_s=phase)
    seq = {F0 + i: b for i, b in enumerate(slots)}
    if ack_frame is not None:
        seq[F0 + ack_frame] = 1
    evs, wakes, wake = [], [0], fw.wake

    def counted(*a):
        wakes[0] += 1
        return wake(*a)
    fw.wake = counted
    for f in range(frames):
        evs += fw.skip_polls_until(T.frame_start_ns(f + 1), seq.get(f, 0))
    return evs, wakes[0]


@pytest.mark.parametrize("ack_frame", [16, None, 40])
def test_skipping_quiet_polls_in_every_state_equals_polling(ack_frame):
    """The fast path skips polls that change nothing in the frame, the ACK wait and while driving, not only while
    hunting: the same events, to the ns, as a poll every millisecond (executed, no ACK, an ACK too late)."""
    slots = link.encode(link.Command(4, -4, 600))
    _, polled, _, _ = drive(slots, 0.02, 0.003, ack_frame=ack_frame, frames=120)
    runs, wakes = drive_by_runs(slots, 0.02, 0.003, ack_frame)
    assert runs == polled and "decoded" in kinds(polled)
    assert wakes < 150        # of 2000 polls: the edges, the samples, the deadline and the ends of runs


def test_every_setpoint_back_to_back_at_the_clock_error_corners():
    """Every pair of wheel levels (the hold and counter turning) in one stream of frames with no dark slot between
    them, at clock errors -5 and +5 % and two phases: each frame runs once, in order, with its values; the first is
    due after the dark line, every later one after the frame before."""
    sps = [link.Setpoint(a, b, link.HOLDS_MS[k % 4], k // 4 % 4) for k, (a, b) in
           enumerate((a, b) for a in range(-14, 15) for b in range(-14, 15))]
    slots = [s for sp in sps for s in link.encode_setpoint(sp)]
    for err in (-0.05, 0.05):
        for phase in (0.0, 0.5):
            fw = Firmware(0, T, layout="setpoint", clock_error=err, phase_s=phase * T.bit_s)
            evs, level = [], 0
            for k, s in enumerate(slots + [0] * 4):
                evs += fw.skip_polls_until(T.frame_start_ns(F0 + k), level)
                level = s
            got = [e["command"] for e in evs if e["kind"] == "setpoint"]
            assert got == [sp.as_dict() for sp in sps], (err, phase, [e for e in evs if e["kind"] == "discarded"][:3])


# ---------------------------------------------------------------- the fit in integers (the firmware's arithmetic)
def _exact_fit(edges, pp, k):
    """The same least squares in exact rationals: y = C + (j - 1/2) P + s a, the prior rho (P - pp)^2, no prior on a."""
    from fractions import Fraction as Fr
    rho = Fr(k.rpn, 2 ** k.rq)
    rows = [(Fr(1), Fr(2 * j - 1, 2), Fr(s), Fr(y)) for y, s, j in edges]
    A = [[sum(r[i] * r[c] for r in rows) for c in range(3)] for i in range(3)]
    b = [sum(r[i] * r[3] for r in rows) for i in range(3)]
    A[1][1] += rho / 4
    b[1] += rho / 4 * Fr(pp, 2 ** k.f)
    M = [A[i] + [b[i]] for i in range(3)]
    for c in range(3):                      # Gauss-Jordan, exact
        p = next(r for r in range(c, 3) if M[r][c] != 0)
        M[c], M[p] = M[p], M[c]
        for r in range(3):
            if r != c:
                f = M[r][c] / M[c][c]
                M[r] = [x - f * y for x, y in zip(M[r], M[c])]
    C, P = M[0][3] / M[0][0], M[1][3] / M[1][1]
    return C, P


@pytest.mark.parametrize("bitplanes", [False, True])
def test_the_integer_fit_is_the_least_squares_fit_to_a_tick(bitplanes):
    """fit_fixed (the firmware's fit, quotient for quotient) against the exact rational solution of the same normal
    equations, over random clean frames at clock errors to +-5 % with a front end's asymmetry: every sample time
    C + kP of the frame within (|k - hbar| + 1) / 2^f counts, hbar the edges' mean slot index (so under 27 / 2^f:
    0.11 count, 0.8 us, at 1,440 slots a second, f = 8; 0.21 count at 60, f = 7; a tick is 8 us)."""
    import random
    from services.arena import conformance
    from services.arena.firmware import FitConstants, fit_fixed
    t = conformance.bitplanes_timing() if bitplanes else link.LinkTiming()
    k = FitConstants(t)
    rnd = random.Random(5)
    pn = t.bit_s * 1e6 / 8
    worst = 0.0
    for _ in range(300):
        slots = link.encode_setpoint(link.Setpoint(rnd.randint(-14, 14), rnd.randint(-14, 14)))
        err, asym, c0 = rnd.uniform(-0.05, 0.05), rnd.uniform(-0.1, 0.1) * pn, rnd.uniform(0, 0.2) * pn
        p = pn * (1 + err)
        edges = [(0, -1, 0)]
        for j in range(1, len(slots)):
            if slots[j] != slots[j - 1]:
                s = 1 if slots[j - 1] else -1
                edges.append((round(c0 + j * p + s * asym), s, j))
        edges = [(y - edges[0][0], s, j) for y, s, j in edges]
        pp = k.pn_f
        groups = [[0] * 5, [0] * 5]
        for n, (y, s, j) in enumerate(edges, 1):
            h = 2 * j - 1
            r = min(max(2 * y - h * k.pref, -k.rmax), k.rmax)
            g = groups[s > 0]
            for i, v in enumerate((1, h, h * h, r, h * r)):
                g[i] += v
            if n < 3 or s > 0:
                continue
            c, pf = fit_fixed(groups, pp, k)
            ce, pe = _exact_fit(edges[:n], pp, k)
            if not (k.p_lo_f <= pe * 2 ** k.f <= k.p_hi_f):
                continue                    # clamped: not the exact solution by design
            hbar = (groups[0][1] / groups[0][0] + groups[1][1] / groups[1][0]) / 4
            for slot in range(len(slots)):
                e = abs((c + slot * pf) / 2 ** k.f - float(ce + slot * pe))
                worst = max(worst, e)
                assert e < (abs(slot - hbar) + 1) / 2 ** k.f < 27 / 2 ** k.f, (n, slot, e)
    assert worst > 0


def test_the_header_edges_fit_in_closed_form():
    """The firmware's closed forms for the header's rise (C = pp / 2) and fall (C = y / 2) are fit_fixed's answers."""
    from services.arena import conformance
    from services.arena.firmware import FitConstants, fit_fixed
    for t in (link.LinkTiming(), conformance.bitplanes_timing()):
        k = FitConstants(t)
        for pp in (k.p_lo_f, k.pn_f, k.p_hi_f):
            for y in range(k.pref // 2, 2 * k.pref):
                r0, r1 = k.pref, 2 * y - k.pref
                c, p = fit_fixed([[1, -1, 1, r0, -r0], [1, 1, 1, r1, r1]], pp, k)
                assert (c, p) == (y << (k.f - 1), pp)
