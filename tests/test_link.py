"""Frames as data: round trips, parity, precise errors, the shared timing budget."""
import pytest
from hypothesis import given, settings, strategies as st

from swarmlight import link
from swarmlight.link import Command

speeds = st.integers(-7, 7)
durations = st.sampled_from(link.DURATIONS_MS)


@given(speeds, speeds, durations)
def test_wheels11_round_trip(left, right, ms):
    c = Command(left, right, ms)
    slots = link.encode(c, "wheels11")
    assert len(slots) == 14 and link.decode(slots, "wheels11") == c


@given(speeds, st.booleans(), durations)
def test_motion8_round_trip(v, spin, ms):
    c = Command(v, -v if spin else v, ms)
    slots = link.encode(c, "motion8")
    assert len(slots) == 11 and link.decode(slots, "motion8") == c


@pytest.mark.parametrize("layout", ["motion8", "wheels11"])
def test_every_single_bit_error_is_caught_by_parity(layout):
    lay = link.get_layout(layout)
    for d in range(2 ** lay.data_bits):
        data = [(d >> i) & 1 for i in range(lay.data_bits)]
        slots = list(lay.header) + data + [link.parity_bit(data)]
        link.check_frame(slots, layout)
        for i in range(2, len(slots)):
            bad = slots.copy()
            bad[i] ^= 1
            with pytest.raises(link.ParityError):
                link.check_frame(bad, layout)


def test_paper_example_and_render():
    s = link.encode(Command(-5, -5, 700))
    assert link.render(s) == "10 01101011 1 A"
    assert link.parse_slots("10 01101011 1 A") == s


def test_precise_errors():
    with pytest.raises(link.WrongLength, match="11 slots"):
        link.decode([1, 0, 1])
    with pytest.raises(link.BadHeader, match="header is 11"):
        link.decode([1, 1] + [0] * 9)
    with pytest.raises(link.ParityError):
        link.decode([1, 0, 1] + [0] * 8)
    with pytest.raises(link.NotExpressible, match="use wheels11"):
        link.encode(Command(3, 5, 200))
    with pytest.raises(link.OutOfRange, match="left=8"):
        link.encode(Command(8, 8, 200), "wheels11")
    with pytest.raises(link.OutOfRange, match="duration_ms=250"):
        link.encode(Command(1, 1, 250))
    assert issubclass(link.BadHeader, link.FrameError) and issubclass(link.ParityError, link.FrameError)


def test_timing_budget_keeps_retries_after_every_ack_wait():
    t = link.LinkTiming()
    for n in (11, 14):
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
