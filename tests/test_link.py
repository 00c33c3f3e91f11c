"""Frames as data: round trips, parity, precise errors, the shared timing budget."""
from itertools import combinations

import pytest
from hypothesis import given, settings, strategies as st

from swarmlight import colours, link
from swarmlight.link import Command

speeds = st.integers(-7, 7)
durations = st.sampled_from(link.DURATIONS_MS)


@given(speeds, speeds, durations)
def test_wheels11_round_trip(left, right, ms):
    c = Command(left, right, ms)
    slots = link.encode(c, "wheels11")
    assert len(slots) == 15 and link.decode(slots, "wheels11") == c


@given(speeds, st.booleans(), durations, st.integers(0, 1))
def test_motion8_round_trip(v, spin, ms, seq):
    c = Command(v, -v if spin else v, ms)
    slots = link.encode(c, "motion8", seq=seq)
    assert len(slots) == 12 and link.decode(slots, "motion8") == c
    assert link.read_frame(slots, "motion8") == (link.data_bits(c, "motion8"), {"seq": seq})


def test_seq_is_a_field_of_every_layout_after_the_data_and_under_parity():
    for name, lay in ((n, link.LAYOUTS[n]) for n in ("motion8", "wheels11")):     # the paper's parity layouts
        assert [f.name for f in lay.control] == ["seq"] and lay.control_bits == 1
        assert lay.frame_slots == len(lay.header) + lay.data_bits + 2
        c = Command(0, 0, 100)
        a, b = link.encode(c, lay, seq=0), link.encode(c, lay, seq=1)
        n = len(lay.header) + lay.data_bits           # the seq slot
        assert [i for i in range(len(a)) if a[i] != b[i]] == [n, n + 1]       # seq and parity differ
    assert link.LAYOUTS["motion8"].data_bits == 8 and link.LAYOUTS["motion8"].slots == 13
    assert link.LAYOUTS["wheels11"].data_bits == 11 and link.LAYOUTS["wheels11"].slots == 16
    with pytest.raises(link.OutOfRange, match="seq=2"):
        link.encode(Command(1, 1, 100), seq=2)


@pytest.mark.parametrize("layout", ["motion8", "wheels11"])
def test_every_single_bit_error_is_caught_by_parity(layout):
    lay = link.get_layout(layout)
    n = lay.data_bits + lay.control_bits
    for d in range(2 ** n):
        data = [(d >> i) & 1 for i in range(n)]
        slots = list(lay.header) + data + [link.parity_bit(data)]
        if any(data[:lay.data_bits]):
            link.check_frame(slots, layout)
        else:                    # no 1 in the data: never sent (a light held on reads so), refused
            with pytest.raises(link.NoData):
                link.check_frame(slots, layout)
        for i in range(2, len(slots)):
            bad = slots.copy()
            bad[i] ^= 1
            with pytest.raises(link.ParityError):
                link.check_frame(bad, layout)


def test_paper_example_and_render():
    s = link.encode(Command(-5, -5, 700))
    assert link.render(s) == "10 01101011 0 1 A"
    assert link.parse_slots("10 01101011 0 1 A") == s
    assert link.render(link.encode(Command(-5, -5, 700), seq=1)) == "10 01101011 1 0 A"


def test_precise_errors():
    with pytest.raises(link.WrongLength, match=r"12 slots .*data 8 \+ seq 1 \+ parity 1"):
        link.decode([1, 0, 1])
    with pytest.raises(link.BadHeader, match="header is 11"):
        link.decode([1, 1] + [0] * 10)
    with pytest.raises(link.ParityError):
        link.decode([1, 0, 1] + [0] * 9)
    with pytest.raises(link.ParityError, match="data and seq bits"):
        link.decode([1, 0] + [0] * 8 + [1, 0])        # the seq bit is under the parity
    with pytest.raises(link.NotExpressible, match="use wheels11"):
        link.encode(Command(3, 5, 200))
    with pytest.raises(link.OutOfRange, match="left=8"):
        link.encode(Command(8, 8, 200), "wheels11")
    with pytest.raises(link.OutOfRange, match="duration_ms=250"):
        link.encode(Command(1, 1, 250))
    assert issubclass(link.BadHeader, link.FrameError) and issubclass(link.ParityError, link.FrameError)


def test_timing_budget_keeps_retries_after_every_ack_wait():
    t = link.LinkTiming()
    for n in (12, 15):
        early, late = t.ack_deadline_bits(n)
        assert t.last_ack_end_frame(0, n) <= early < late < t.retry_frame(0, n)
    with pytest.raises(ValueError, match="ack_timeout_bits"):
        link.LinkTiming.from_config({"ack_timeout_bits": 6})


@settings(max_examples=200)
@given(st.integers(0, 10**12))
def test_frame_index_of_a_stamp(t_ns):
    t = link.LinkTiming()
    k = t.frame_of(t_ns)
    assert k == (t_ns * 60) // 10**9
    assert t.frame_start_ns(k) <= t_ns < t.frame_start_ns(k + 1)


# ---------------------------------------------------------------- the CRC layouts and the streamed setpoint
levels = st.integers(-link.SETPOINT_MAX, link.SETPOINT_MAX)
setpoints = st.builds(link.Setpoint, levels, levels, st.sampled_from(link.HOLDS_MS), st.integers(0, 3))


@given(speeds, st.booleans(), durations, st.integers(0, 1))
def test_motion8crc_round_trip_carries_motion8s_data_seq_and_colour(v, spin, ms, seq):
    c = Command(v, -v if spin else v, ms)
    slots = link.encode(c, "motion8crc", seq=seq)
    assert len(slots) == 21 and slots[:3] == [1, 1, 0] and slots[-1] == 1 and link.decode(slots, "motion8crc") == c
    assert slots[3:12] == link.encode(c, "motion8", seq=seq)[2:11]         # motion8's data and seq
    assert link.expected_colour(c, "motion8crc", seq) == link.expected_colour(c, "motion8", seq)


@given(setpoints)
def test_setpoint_round_trip_and_the_line_code_sends_at_most_half_the_slots_lit(sp):
    slots = link.encode_setpoint(sp)
    assert len(slots) == 26 and slots[:2] == [1, 0] and slots[-1] == 0
    assert link.decode_setpoint(slots) == sp
    assert sum(slots) <= 13                          # the invert slot's choice: the front end's duty cycle


def test_the_setpoint_line_code_bounds_duty_and_dark_runs_over_every_setpoint():
    """Every setpoint: at most 13 of 26 slots lit, no dark run over 15 slots (link.IDLE_SLOTS is 18), and each
    wheel field holds an edge as sent (never 00000 or 11111), so the receiver's clock has edges from slot 2."""
    worst, run = 0, 0
    for a in range(-14, 15):
        for b in range(-14, 15):
            for hold in link.HOLDS_MS:
                f = link.encode_setpoint(link.Setpoint(a, b, hold, (a + b) % 4))
                worst = max(worst, sum(f))
                run = max(run, max(len(z) for z in "".join(map(str, f)).split("1")))
                assert 0 < sum(f[2:7]) < 5 and 0 < sum(f[7:12]) < 5
    assert worst <= 13 and run <= 15 < link.IDLE_SLOTS


def test_setpoints_out_of_range_are_refused_not_clamped():
    for bad, match in ((link.Setpoint(15, 0), "left=15"), (link.Setpoint(0, -15), "right=-15"),
                       (link.Setpoint(1, 1, 700), "hold_ms=700"), (link.Setpoint(1, 1, 500, 4), "counter=4")):
        with pytest.raises(link.OutOfRange, match=match):
            link.encode_setpoint(bad)
    with pytest.raises(link.NotExpressible):
        link.encode(Command(1, 1, 100), "setpoint")


@pytest.mark.parametrize("layout", ["motion8crc", "setpoint"])
def test_every_error_of_one_two_or_three_slots_anywhere_in_the_frame_is_caught(layout):
    """By enumeration, for a sample of messages: every pattern of 1, 2 or 3 slots flipped (header, data, control,
    CRC, trailer) raises a FrameError (or reads as the same setpoint: never here). The CRC's Hamming distance over
    data + control + check is 4 (setpoint) and 5 (motion8crc)."""
    lay = link.get_layout(layout)
    frames = [link.encode_setpoint(link.Setpoint(a, b, h, c)) for a, b, h, c in
              ((0, 0, 500, 0), (-14, 14, 2000, 3), (7, -3, 1000, 1))] if layout == "setpoint" else \
        [link.encode(Command(v, v, 100 * k), layout, k % 2) for v, k in ((0, 1), (-7, 8), (4, 3))]
    for f in frames:
        for w in (1, 2, 3):
            for pos in combinations(range(len(f)), w):
                bad = list(f)
                for i in pos:
                    bad[i] ^= 1
                with pytest.raises(link.FrameError):
                    link.read_frame(bad, lay)


def test_crc_hamming_distance_over_the_code_itself():
    """The codewords of each CRC layout (every covered word with its check): the fewest differing slots between two
    is the polynomial's Hamming distance at this length (Koopman: 0xeb HD 5 up to 9 bits, 0x9b HD 4 up to 118)."""
    for layout, n, hd in (("motion8crc", 9, 5), ("setpoint", 15, 4)):
        lay = link.get_layout(layout)
        zero = link.check_slots_of(lay, [0] * n)          # the CRC is affine (init 0xFF): weights of differences
        w = min(sum(c := [(x >> i) & 1 for i in range(n)]) +
                sum(a != b for a, b in zip(link.check_slots_of(lay, c), zero)) for x in range(1, 1 << n))
        assert w == hd, layout


def test_a_corrupted_crc_frame_names_its_error():
    f = link.encode_setpoint(link.Setpoint(3, -4, 1000, 2))
    for i, err in ((20, link.CRCError), (25, link.BadTrailer), (1, link.BadHeader)):
        bad = list(f)
        bad[i] ^= 1
        with pytest.raises(err):
            link.decode_setpoint(bad)
    with pytest.raises(link.WrongLength):
        link.decode_setpoint(f[:-1])
    dark = [1, 0] + [0] * 23 + [0]                   # a light held on, through the high-pass: never sent
    cov = dark[2:17]
    with pytest.raises(link.NoData):
        link.read_frame(dark[:17] + link.check_slots_of(link.LAYOUTS["setpoint"], cov) + [0], "setpoint")


@given(st.lists(setpoints, min_size=1, max_size=6), st.lists(st.integers(0, 1), max_size=40))
@settings(max_examples=60)
def test_the_stream_decoder_cuts_back_to_back_frames_and_locks_on_after_garbage(sps, junk):
    """Frames back to back, no dark slot: every one is read. After garbage (a robot that came in mid-stream) it
    reads only frames that were sent; after a frame's length of dark (a frame begun on the garbage has ended, and
    the line was dark for IDLE_SLOTS) every frame again."""
    stream = [s for sp in sps for s in link.encode_setpoint(sp)]
    dec = link.StreamDecoder()
    assert [v for s in stream for k, v in dec.push(s) if k == "setpoint"] == sps
    dec = link.StreamDecoder()
    out = [v for s in junk + stream * 3 for k, v in dec.push(s) if k == "setpoint"]
    assert all(v in sps for v in out)
    dec = link.StreamDecoder()
    out = [v for s in junk + [0] * len(stream[:26]) + stream for k, v in dec.push(s) if k == "setpoint"]
    assert out[-len(sps):] == sps


def test_setpoint_colour_is_the_counters_and_never_a_status_colour():
    names = [link.setpoint_colour(c) for c in range(4)]
    assert len(set(names)) == 4 and not set(names) & set(colours.STATUS_RGB)
    assert link.setpoint_colour(link.Setpoint(1, 1, 500, 2)) == names[2]


def test_packet_encode_and_decode_the_new_layouts():
    from swarmlight.commands import packet
    text = packet.encode_setpoint_text(-5, 12, 1000, 2)
    slots = text.splitlines()[0]
    assert "chartreuse" in text and link.decode_setpoint(link.parse_slots(slots)) == link.Setpoint(-5, 12, 1000, 2)
    assert "left=-5 right=12 hold_ms=1000 counter=2" in packet.decode_text(slots)          # found by its length
    crc = packet.encode_text(-5, -5, 700, "motion8crc", 1).splitlines()[0]
    assert crc == "110 01101011 1 11000011 1 A" and "duration_ms=700" in packet.decode_text(crc)
    with pytest.raises(link.CRCError):
        packet.decode_text("110 01101011 1 11000111 1")
    with pytest.raises(link.BadTrailer):
        packet.decode_text("110 01101011 1 11000011 0")


def test_the_ack_budget_is_checked_for_the_paper_layouts_and_the_configured_one():
    """16 bits of ACK wait fit motion8 and wheels11 but not motion8crc's 21-slot frame: refused only where it is the
    layout in use (a streamed setpoint has no ACK at all)."""
    link.LinkTiming.from_config({"ack_timeout_bits": 16})
    link.LinkTiming.from_config({"ack_timeout_bits": 16, "layout": "setpoint"})
    with pytest.raises(ValueError, match="ack_timeout_bits = 16 is too short"):
        link.LinkTiming.from_config({"ack_timeout_bits": 16, "layout": "motion8crc"})
