"""The downlink frame (paper Fig. 9, DESIGN.md "The link protocol"): header, data, seq, even parity, ACK.

A layout is data: a header, a table of the command's data fields (name, width; each sent least significant
bit first, in the order of the table), the name of the mapping between field values and a `Command`, and a
table of the link's own control fields sent after the data (`seq`, the alternating sequence bit: the robot
does not run a frame again whose seq is the one it ran last; docs/protocol.md "Exactly once"). Even parity
covers the data and control bits. One generic `encode` / `decode` serves every layout. `encode` gives the
slots the projector shows BEFORE the ACK (header + data + seq + parity); the ACK slot is sent alone, later,
once the checksum colour matched.

Link 2 (docs/protocol.md "Link 2"): a layout's check may be a CRC-8 (`check="crc8"`, its polynomial from
Koopman's tables) in place of parity, and a trailer may follow it. `motion8crc` is motion8 with a CRC (a
command, stop-and-wait, exactly once). `setpoint` is a velocity setpoint streamed back to back with no ACK: its
`invert` control slot is the line code (the data sent inverted when that lights fewer slots: the robot's
AC-coupled front end needs the duty cycle bounded), `Setpoint` / `encode_setpoint` / `decode_setpoint` /
`StreamDecoder` / `setpoint_colour` its API.

`LinkTiming` is the one timing configuration the robot firmware and the base station share: the base
station must never start a retry while a robot may still be waiting for an ACK (a header 1 would be taken
for the ACK), and must only send an ACK that ends before the robot can have given up.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields as dc_fields

from . import colours


# ---------------------------------------------------------------- errors
class FrameError(ValueError):
    """A received frame that is not a valid packet."""


class WrongLength(FrameError):
    pass


class BadSlot(FrameError):
    pass


class BadHeader(FrameError):
    pass


class ParityError(FrameError):
    pass


class CRCError(FrameError):
    """The frame's CRC-8 does not match its data and control bits (layouts with `check="crc8"`)."""


class Unsynchronised(FrameError):
    """A streamed frame that checks but began where no frame was due (neither right after the frame before nor
    after an idle line): a robot that hunted for the stream takes it only to lock on, not as a setpoint. A
    frame cut out of the middle of two passes its CRC 1 time in 256; two in a row at that offset almost never."""


class BadTrailer(FrameError):
    """The frame's last slot (the stream's stop slot, a 0 before the next frame's header 1) is not as sent."""


class NoData(FrameError):
    """Good parity, but no 1 in the data: the base station never sends that (every command's data holds a 1, see
    _sign_magnitude), and it is what a light held on or a lone flash reads as through a robot's front end (its
    RC high-pass turns a held 1 into 1 0 0 0 ...): a projector stalled on a lit frame, then any later flash as
    the "ACK", would drive a stop no one sent (four robots at once, in an emulated run whose X server stalled)."""


class CommandError(ValueError):
    """A command that cannot be sent in a layout: never clamped, never rounded."""


class OutOfRange(CommandError):
    pass


class NotExpressible(CommandError):
    pass


# ---------------------------------------------------------------- commands and layouts
@dataclass(frozen=True)
class Command:
    left: int          # wheel speeds -7..7
    right: int
    duration_ms: int   # 100..800 in steps of 100

    def as_dict(self) -> dict:
        return {"left": self.left, "right": self.right, "duration_ms": self.duration_ms}


@dataclass(frozen=True)
class Field:
    name: str
    width: int


@dataclass(frozen=True)
class Layout:
    name: str
    header: tuple[int, ...]
    fields: tuple[Field, ...]     # the command's data fields
    mapping: str                  # "motion" (kind, direction, speed) or "wheels" (sign-magnitude L, R)
    control: tuple[Field, ...]    # the link's own fields, after the data: seq, invert
    parity: str = "even"          # over the data and control bits (check "parity")
    check: str = "parity"         # "parity" (1 slot) or "crc8" (8 slots: CRC-8 of the data and control bits)
    poly: int = 0                 # crc8: the generator, explicit form with x^8 (0x1d7 = x^8+x^7+x^6+x^4+x^2+x+1)
    crc_init: int = 0xFF          # crc8: the register's initial value (not 0: see crc8)
    trailer: tuple[int, ...] = () # slots after the check (the stream's stop slot 0), before any ACK
    ack: bool = True              # an ACK slot follows (commands); streamed setpoints have none

    @property
    def check_slots(self) -> int:
        return 8 if self.check == "crc8" else 1

    @property
    def data_bits(self) -> int:
        """The command's data bits (8 in motion8): what a packet carries for the application."""
        return sum(f.width for f in self.fields)

    @property
    def control_bits(self) -> int:
        return sum(f.width for f in self.control)

    @property
    def frame_slots(self) -> int:
        """Slots before the ACK: header + data + control (seq) + check (parity or CRC) + trailer."""
        return len(self.header) + self.data_bits + self.control_bits + self.check_slots + len(self.trailer)

    @property
    def slots(self) -> int:
        """All slots, the ACK included (motion8: 13, wheels11: 16, motion8crc: 22, setpoint: 26)."""
        return self.frame_slots + int(self.ack)


DURATION = Field("duration", 3)      # code 0..7 = 100..800 ms, both layouts
SEQ = Field("seq", 1)                # the alternating sequence bit, both layouts
INVERT = Field("invert", 1)          # the setpoint's line code: 1 = the data fields are sent inverted
MOTION8_FIELDS = (Field("kind", 1), Field("direction", 1), Field("speed", 3), DURATION)
# CRC-8 generators (explicit form, x^8 included), from Koopman's tables (users.ece.cmu.edu/~koopman/crc), each
# the best for its layout's covered length (docs/protocol.md "CRC layouts"):
CRC8_F5 = 0x1d7      # Koopman 0xeb, CRC-8F/5: HD=5 up to 9 data bits (motion8crc covers 9: data 8 + seq)
CRC8_F6 = 0x137      # Koopman 0x9b, CRC-8F/6: HD=4 up to 118 data bits, every odd error (setpoint covers 15: data
#                      14 + invert); of the HD=4 polynomials in the tables, the one whose setpoint frames send the
#                      fewest 1s (at most 13 of 26 with the invert slot: the front end's duty cycle)
LAYOUTS: dict[str, Layout] = {
    "motion8": Layout("motion8", (1, 0), MOTION8_FIELDS, mapping="motion", control=(SEQ,)),
    "wheels11": Layout("wheels11", (1, 0), (Field("left", 4), Field("right", 4), DURATION), mapping="wheels",
                       control=(SEQ,)),
    # motion8's moves and seq, checked by a CRC-8 (HD 5) instead of parity; stop-and-wait with the colour ACK. The
    # trailer 1: a robot that missed the header's 1 starts on a later edge, and its frame then ends in the dark
    # after the frame (BadTrailer), where the CRC alone passed 1 such read in 256 (1 wrong in 2,000 frames with 1-3
    # slots flipped, fed to the ELF, the colour matching by chance)
    # The header 1 1 0 (a setpoint's is 1 0): a receiver of both (DUAL_RECEIVERS) tells them apart at slot 1
    "motion8crc": Layout("motion8crc", (1, 1, 0), MOTION8_FIELDS, mapping="motion", control=(SEQ,), check="crc8",
                         poly=CRC8_F5, trailer=(1,)),
    # a velocity setpoint, streamed back to back: no seq, no ACK; the trailer 0 gives the next header its edge
    "setpoint": Layout("setpoint", (1, 0), (Field("left", 5), Field("right", 5), Field("hold", 2),
                                            Field("counter", 2)),
                       mapping="setpoint", control=(INVERT,), check="crc8", poly=CRC8_F6, trailer=(0,), ack=False),
}
COMMAND_LAYOUTS = tuple(n for n, lay in LAYOUTS.items() if lay.mapping != "setpoint")
# receivers of two layouts in one ELF ([link] layout = "setpoint+motion8crc"): the stream and stop-and-wait commands,
# told apart by slot 1 of their headers (docs/protocol.md "One robot, both kinds of frame")
DUAL_RECEIVERS: dict[str, tuple[str, str]] = {"setpoint+motion8crc": ("setpoint", "motion8crc")}


def receiver_layouts(name: str) -> tuple[str, ...]:
    """The frame layouts a receiver (a [link] layout name) takes: itself, or a dual receiver's (stream, command)."""
    if name in DUAL_RECEIVERS:
        return DUAL_RECEIVERS[name]
    get_layout(name)
    return (name,)


def command_layout(name: str) -> Layout:
    """The layout a receiver (a [link] layout name) takes stop-and-wait commands in: its own, or a dual receiver's
    command layout (its stream's is receiver_layouts(name)[0])."""
    return get_layout(receiver_layouts(name)[-1])
DEFAULT_LAYOUT = "motion8"
MAX_SPEED = 7
DURATIONS_MS = tuple(range(100, 801, 100))


def get_layout(layout: str | Layout) -> Layout:
    if isinstance(layout, Layout):
        return layout
    try:
        return LAYOUTS[layout]
    except KeyError:
        raise ValueError(f"unknown layout {layout!r}: the layouts are {', '.join(LAYOUTS)}") from None


def crc8(bits, poly: int, init: int = 0xFF) -> int:
    """CRC-8 of `bits` (in slot order, the first taken as the highest power), register starting at `init`, no final
    XOR. Sent highest bit first after the covered bits: the covered bits and the check are then a codeword of the
    polynomial's cyclic code offset by a constant, so its Hamming distance holds over data, control and check
    together. init 0xFF, not 0: with 0 a slipped slot (the covered bits and check shifted by one) read as a codeword
    whenever the slot lost was a 0 (a cyclic code's shift is a codeword): 7 % of slips passed in motion8crc, 0 with
    0xFF (python -m swarmlight.bench.linkcheck)."""
    r = init
    for b in bits:
        fb = (r >> 7 & 1) ^ (b & 1)
        r = (r << 1) & 0xFF
        if fb:
            r ^= poly & 0xFF
    return r


def crc_slots(bits, poly: int, init: int = 0xFF) -> list[int]:
    c = crc8(bits, poly, init)
    return [c >> (7 - i) & 1 for i in range(8)]


def check_slots_of(lay: Layout, covered: list[int]) -> list[int]:
    """The check slots of a layout for its covered (data + control) bits: even parity, or the CRC-8."""
    return crc_slots(covered, lay.poly, lay.crc_init) if lay.check == "crc8" else [parity_bit(covered)]


def _duration_code(ms, layout: Layout) -> int:
    if not isinstance(ms, int) or ms not in DURATIONS_MS:
        raise OutOfRange(f"duration_ms={ms!r} is not expressible in {layout.name}: 100..800 ms in steps of 100")
    return ms // 100 - 1


def _speed(v, name: str) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or not -MAX_SPEED <= v <= MAX_SPEED:
        raise OutOfRange(f"{name}={v!r} is out of range: wheel speeds are integers -7..7")
    return v


def _sign_magnitude(v: int) -> int:
    """4-bit sign-magnitude; 0 is sent as "-0" (1000), so every wheel field holds a 1: the receiver then sees
    a rising edge in each of the slots 2..5 and 6..9 to time its clock by, and a frame of stops cannot run ten
    slots without an edge (at a 5 % clock error that drifts half a bit: it would sample the wrong slot)."""
    return (8 if v <= 0 else 0) | abs(v)


def _from_sign_magnitude(x: int) -> int:
    return -(x & 7) if x & 8 else x & 7          # "-0" (1000) reads as 0, as the firmware would


def field_values(cmd: Command, layout: str | Layout = DEFAULT_LAYOUT) -> dict[str, int]:
    """The value of every field of `layout` for `cmd`; CommandError if it cannot be sent."""
    lay = get_layout(layout)
    left, right = _speed(cmd.left, "left"), _speed(cmd.right, "right")
    values = {"duration": _duration_code(cmd.duration_ms, lay)}
    if lay.mapping == "wheels":
        values.update(left=_sign_magnitude(left), right=_sign_magnitude(right))
    elif lay.mapping == "setpoint":
        raise NotExpressible(f"{lay.name} carries setpoints, not commands: use encode_setpoint")
    elif lay.mapping == "motion":
        # the direction of a speed 0 is "reverse", as wheels11's sign (_sign_magnitude): a stop's data then holds
        # a 1, an edge for the receiver's clock, where a forward stop's would run ten slots without one
        if left == right:                       # straight (a stop: a reverse at speed 0)
            values.update(kind=0, direction=int(left <= 0), speed=abs(left))
        elif left == -right:                    # spin on the spot: left forward = clockwise
            values.update(kind=1, direction=int(left < 0), speed=abs(left))
        else:
            raise NotExpressible(f"left={left}, right={right} is an arc: {lay.name} sends only straight "
                                 f"(left == right) or spin (left == -right) motions; use wheels11")
    else:
        raise ValueError(f"layout {lay.name}: unknown mapping {lay.mapping!r}")
    return values


def command_from_values(values: dict[str, int], layout: str | Layout = DEFAULT_LAYOUT) -> Command:
    lay = get_layout(layout)
    if lay.mapping == "setpoint":
        raise NotExpressible(f"{lay.name} carries setpoints, not commands: use setpoint_from_values")
    ms = (values["duration"] + 1) * 100
    if lay.mapping == "wheels":
        return Command(_from_sign_magnitude(values["left"]), _from_sign_magnitude(values["right"]), ms)
    sign = -1 if values["direction"] else 1
    left = sign * values["speed"]
    right = left if values["kind"] == 0 else -left
    return Command(left, right + 0, ms)  # +0: no -0


def _bits(values: dict[str, int], fields: tuple[Field, ...]) -> list[int]:
    bits: list[int] = []
    for f in fields:
        bits += [(values[f.name] >> i) & 1 for i in range(f.width)]
    return bits


def _values(bits: list[int], fields: tuple[Field, ...]) -> dict[str, int]:
    out, pos = {}, 0
    for f in fields:
        out[f.name] = sum(b << i for i, b in enumerate(bits[pos:pos + f.width]))
        pos += f.width
    return out


def data_bits(cmd: Command, layout: str | Layout = DEFAULT_LAYOUT) -> list[int]:
    """The command's data bits (the checksum colour is a function of these alone)."""
    lay = get_layout(layout)
    return _bits(field_values(cmd, lay), lay.fields)


def values_from_bits(bits: list[int], layout: str | Layout = DEFAULT_LAYOUT) -> dict[str, int]:
    return _values(bits, get_layout(layout).fields)


def control_bits(lay: Layout, seq: int) -> list[int]:
    """The control fields' bits (seq) after the data."""
    if seq not in (0, 1) or isinstance(seq, bool):
        raise OutOfRange(f"seq={seq!r}: the sequence bit is 0 or 1")
    return _bits({"seq": seq}, lay.control)


def command_from_bits(bits: list[int], layout: str | Layout = DEFAULT_LAYOUT) -> Command:
    return command_from_values(values_from_bits(bits, layout), layout)


def parity_bit(bits) -> int:
    """Even parity: the bit that makes the number of 1s even."""
    return sum(bits) & 1


def encode(cmd: Command, layout: str | Layout = DEFAULT_LAYOUT, seq: int = 0) -> list[int]:
    """The slots to project before the ACK: header, data (LSB first per field), seq, check over data + seq
    (parity, or the CRC-8 highest bit first)."""
    lay = get_layout(layout)
    d = data_bits(cmd, lay) + control_bits(lay, seq)
    return list(lay.header) + d + check_slots_of(lay, d) + list(lay.trailer)


def expected_colour(cmd: Command, layout: str | Layout = DEFAULT_LAYOUT, seq: int | None = 0) -> str:
    """The checksum colour a robot shows for this command sent with this seq (ignored by a layout without one)."""
    lay = get_layout(layout)
    return colours.checksum_colour(data_bits(cmd, lay), seq if lay.control else None)


def read_frame(slots, layout: str | Layout = DEFAULT_LAYOUT) -> tuple[list[int], dict[str, int]]:
    """The data bits and the control values ({"seq": 0|1}, {"invert": 0|1}) of a received frame (header + data +
    control + check + trailer), or the precise FrameError. The data bits are as sent on the line (an inverted
    setpoint's are inverted: setpoint_from_frame undoes it)."""
    lay = get_layout(layout)
    slots = list(slots)
    if len(slots) != lay.frame_slots:
        ctl = "".join(f" + {f.name} {f.width}" for f in lay.control)
        trl = f" + trailer {len(lay.trailer)}" if lay.trailer else ""
        raise WrongLength(f"{lay.name} frame has {lay.frame_slots} slots{' before the ACK' if lay.ack else ''} "
                          f"(header {len(lay.header)} + data {lay.data_bits}{ctl} + {lay.check} "
                          f"{lay.check_slots}{trl}), got {len(slots)}")
    bad = [i for i, s in enumerate(slots) if s not in (0, 1)]
    if bad:
        raise BadSlot(f"slot {bad[0]} is {slots[bad[0]]!r}: every slot is 0 or 1")
    h = len(lay.header)
    if tuple(slots[:h]) != lay.header:
        raise BadHeader(f"header is {''.join(map(str, slots[:h]))}, expected {''.join(map(str, lay.header))}")
    n = lay.data_bits + lay.control_bits
    covered, check = slots[h:h + n], slots[h + n:h + n + lay.check_slots]
    trailer = slots[h + n + lay.check_slots:]
    if lay.check == "crc8":
        if check_slots_of(lay, covered) != check:
            raise CRCError(f"CRC-8 (0x{lay.poly:x}) of the {n} data and control bits is "
                           f"{''.join(map(str, check_slots_of(lay, covered)))}, the frame holds "
                           f"{''.join(map(str, check))}")
    elif parity_bit(covered) != check[0]:
        raise ParityError(f"parity bit is {check[0]} but the {len(covered)} data and seq bits hold {sum(covered)} "
                          f"ones (even parity wants {parity_bit(covered)})")
    if tuple(trailer) != lay.trailer:
        raise BadTrailer(f"trailer is {''.join(map(str, trailer))}, expected {''.join(map(str, lay.trailer))}")
    if lay.mapping == "setpoint" and not any(covered):
        raise NoData(f"the {n} data and control bits are all 0: no frame is sent so (a light held on, or a lone "
                     f"flash)")
    if lay.mapping != "setpoint" and not any(covered[:lay.data_bits]):
        raise NoData(f"the {lay.data_bits} data bits are all 0: no command is sent so (a light held on, or a lone "
                     f"flash)")
    return covered[:lay.data_bits], _values(covered[lay.data_bits:], lay.control)


def check_frame(slots, layout: str | Layout = DEFAULT_LAYOUT) -> list[int]:
    """The data bits of a received frame, or the precise FrameError (read_frame gives its seq too)."""
    return read_frame(slots, layout)[0]


def decode(slots, layout: str | Layout = DEFAULT_LAYOUT) -> Command:
    lay = get_layout(layout)
    return command_from_bits(check_frame(slots, lay), lay)


def render(slots, layout: str | Layout = DEFAULT_LAYOUT, ack: bool = True) -> str:
    """`10 01101011 0 1 A`: header, data, seq, parity, ACK slot."""
    lay = get_layout(layout)
    s = "".join(map(str, slots))
    h, n, c, k = len(lay.header), lay.data_bits, lay.control_bits, lay.check_slots
    parts = [s[:h], s[h:h + n], s[h + n:h + n + c], s[h + n + c:h + n + c + k], s[h + n + c + k:]]
    return " ".join(p for p in parts if p) + (" A" if ack and lay.ack else "")


def parse_slots(text: str) -> list[int]:
    """Slots from text such as `10 01101011 0 1 A` (spaces, _ and a trailing ACK mark `A` are ignored)."""
    t = text.replace(" ", "").replace("_", "").replace(",", "")
    if t[-1:] in ("A", "a"):
        t = t[:-1]
    bad = [c for c in t if c not in "01"]
    if bad or not t:
        raise BadSlot(f"{text!r}: slots are 0 or 1 (spaces and a final A allowed), found {bad[0]!r}"
                      if bad else f"{text!r}: no slots")
    return [int(c) for c in t]


# ---------------------------------------------------------------- velocity setpoints, streamed
SETPOINT_LAYOUT = "setpoint"
SETPOINT_MAX = 14                          # wheel levels -14..14; level 14 is full speed, as command speed 7
HOLDS_MS = (500, 1000, 1500, 2000)         # hold code 0..3: the robot stops this long after the frame's end
# A line dark this many slots is idle: the next frame is due (a robot locks on at once). No stream of setpoint
# frames holds a dark run longer than 15 slots (tests/test_link.py enumerates them), and a frame's length of dark
# (26 slots) is more than 18 at any clock error within LinkTiming.clock_tolerance.
IDLE_SLOTS = 18


@dataclass(frozen=True)
class Setpoint:
    """Both wheels' speeds in levels -14..14 (level L drives a wheel at L/14 of full speed, half a command speed
    step a level: the servo at 1500 +- 35 L us, the arena at L/2 * [arena] wheel_speed_mps m/s, so level 14 is
    command speed 7),
    the hold (ms; the robot stops by itself that long after the frame's last slot unless another setpoint comes),
    and a counter 0..3 whose colour (`setpoint_colour`) the LED shows while the setpoint runs."""
    left: int
    right: int
    hold_ms: int = 1000
    counter: int = 0

    def as_dict(self) -> dict:
        return {"left": self.left, "right": self.right, "hold_ms": self.hold_ms, "counter": self.counter}


def setpoint_values(sp: Setpoint) -> dict[str, int]:
    """The setpoint layout's data field values; OutOfRange if it cannot be sent (never clamped)."""
    for name in ("left", "right"):
        v = getattr(sp, name)
        if not isinstance(v, int) or isinstance(v, bool) or not -SETPOINT_MAX <= v <= SETPOINT_MAX:
            raise OutOfRange(f"{name}={v!r} is out of range: setpoint wheel levels are integers -14..14")
    if not isinstance(sp.hold_ms, int) or isinstance(sp.hold_ms, bool) or sp.hold_ms not in HOLDS_MS:
        raise OutOfRange(f"hold_ms={sp.hold_ms!r}: a setpoint holds one of {', '.join(map(str, HOLDS_MS))} ms")
    if not isinstance(sp.counter, int) or isinstance(sp.counter, bool) or not 0 <= sp.counter <= 3:
        raise OutOfRange(f"counter={sp.counter!r}: the setpoint counter is 0..3")
    # 5-bit sign-magnitude, magnitude first; 0 as "-0" (00001), as wheels11 does. With |L| <= 14 no wheel field is
    # 00000 or 11111, so each holds an edge as sent, inverted or not: the receiver's clock gets edges early in the
    # frame (at -15, inverted to 00000, a stream's first frame ran ten dark slots on the nominal clock and misread)
    return {"left": (16 if sp.left <= 0 else 0) | abs(sp.left), "right": (16 if sp.right <= 0 else 0) | abs(sp.right),
            "hold": HOLDS_MS.index(sp.hold_ms), "counter": sp.counter}


def setpoint_from_values(values: dict[str, int]) -> Setpoint:
    def level(x: int) -> int:
        return -(x & 15) if x & 16 else x & 15       # "-0" reads as 0
    return Setpoint(level(values["left"]), level(values["right"]), HOLDS_MS[values["hold"]], values["counter"])


def encode_setpoint(sp: Setpoint, layout: str | Layout = SETPOINT_LAYOUT) -> list[int]:
    """The setpoint's frame: header 1 0, the data (inverted when that sends fewer 1s: the invert slot says so),
    the CRC-8 of data and invert slot, the trailer 0. Frames go back to back; fewer 1s keep the front end's
    AC-coupled level up (docs/protocol.md "The line code": the fewest-ones choice bounds a frame's duty cycle)."""
    lay = get_layout(layout)
    d = _bits(setpoint_values(sp), lay.fields)
    best = None
    for inv in (0, 1):
        cov = [b ^ inv for b in d] + [inv]
        frame = list(lay.header) + cov + check_slots_of(lay, cov) + list(lay.trailer)
        if best is None or sum(frame) < sum(best):
            best = frame
    return best


def setpoint_from_frame(slots, layout: str | Layout = SETPOINT_LAYOUT) -> Setpoint:
    """The setpoint of a received frame (the invert slot undone), or the precise FrameError."""
    lay = get_layout(layout)
    data, control = read_frame(slots, lay)
    inv = control.get("invert", 0)
    return setpoint_from_values(_values([b ^ inv for b in data], lay.fields))


decode_setpoint = setpoint_from_frame


def setpoint_colour(counter: int | Setpoint) -> str:
    """The colour the LED shows while running a setpoint with this counter: the checksum palette (cyan, rose,
    chartreuse, white), disjoint from the status colours; a streamed robot awaits no checksum, so no clash."""
    c = counter.counter if isinstance(counter, Setpoint) else counter
    return colours.CHECKSUM_PALETTE[c]


class StreamDecoder:
    """A slot stream (one slot per call, as a robot that samples its slots perfectly would read them) cut into
    frames by the robot's rules (services/arena/firmware.py): hunting, a 0 -> 1 starts a frame; its second slot must
    be the header's 0 (else wait for a 0 and hunt again); after frame_slots slots the frame is checked and the
    decoder hunts again (after a 0). A frame is *due* if it starts in the slot right after the frame before (which
    checked or was itself due) or after IDLE_SLOTS dark slots; a checking frame that is not due is Unsynchronised
    (it only locks on). `push` returns [] or one (kind, value): kind "setpoint" (a Setpoint) or "error" (the
    FrameError)."""

    def __init__(self, layout: str | Layout = SETPOINT_LAYOUT):
        self.layout = get_layout(layout)
        self.buf: list[int] | None = None
        self.prev = 0
        self.wait_low = False
        self.dark = IDLE_SLOTS + 1          # dark slots in a row (as if idle before the first)
        self.since_end: int | None = None   # slots since the end of a frame after which the next is due
        self.due = False

    def push(self, slot: int) -> list[tuple[str, object]]:
        slot = 1 if slot else 0
        out: list[tuple[str, object]] = []
        if self.since_end is not None:
            self.since_end += 1
        if self.buf is not None:
            self.buf.append(slot)
            if len(self.buf) == 2 and slot != self.layout.header[1]:
                out.append(("error", BadHeader(f"header is {self.buf[0]}{slot}: slot 1 read 1")))
                self.buf, self.wait_low, self.since_end = None, True, None
            elif len(self.buf) == self.layout.frame_slots:
                try:
                    sp = setpoint_from_frame(self.buf, self.layout)
                    self.since_end = 0
                    if not self.due:
                        raise Unsynchronised("the frame checks but no frame was due where it began")
                    out.append(("setpoint", sp))
                except FrameError as e:
                    self.since_end = 0 if self.due else self.since_end
                    out.append(("error", e))
                self.buf, self.wait_low = None, bool(slot)
        elif self.wait_low:
            self.wait_low = bool(slot)
        elif slot and not self.prev:
            self.due = self.since_end == 1 or self.dark >= IDLE_SLOTS
            self.buf = [1]
        self.dark = 0 if slot else self.dark + 1
        self.prev = slot
        return out


# ---------------------------------------------------------------- timing shared by robot and base station
def slots_per_refresh(projector: dict | None) -> int:
    """Slots a projector refresh carries: 1 in video mode, [projector] planes (24) in bit-plane mode."""
    p = projector or {}
    return int(p.get("planes", 24)) if p.get("mode", "video") == "bitplanes" else 1


@dataclass(frozen=True)
class LinkTiming:
    """Counts in slots and seconds. A slot is one projector refresh in video mode (planes 1) and one bit-plane of a
    refresh in bit-plane mode (planes 24: a DLP module's 1-bit patterns): slot_hz = refresh_hz x planes. Every
    "frame" index below (frame_of, first_frame, horizon) is a slot index; the ACK wait may be given in seconds
    (ack_timeout_s), and the windows follow from the camera period (validate)."""
    refresh_hz: float = 60.0            # projector refresh
    planes: int = 1                     # slots a refresh: 1 (video), 24 (bit-planes)
    camera_fps: float = 30.0
    frames_per_bit: int = 1             # bit period in projector frames
    poll_ms: float = 1.0                # robot: comparator poll period (its own clock)
    clock_tolerance: float = 0.06       # largest robot clock error the budgets allow, +-fraction
    ack_timeout_bits: int = 40          # robot: waits this long after the parity slot for the ACK
    ack_timeout_s: float = 0.0          # > 0: the wait in seconds instead, in bits at the slot rate (ack_wait_bits)
    checksum_window_frames: int = 3     # base: camera frames after the packet for the checksum colour
    confirm_frames: int = 2             # base: camera frames after the ACK that must fit before the timeout
    max_attempts: int = 4
    backoff_bits: int = 2               # extra gap before attempt k >= 2: backoff_bits * 2**(k-2) ...
    backoff_max_bits: int = 16          # ... at most this
    status_period_s: float = 5.0        # robot status pulse: on status_on_s every status_period_s
    status_on_s: float = 1.0

    @classmethod
    def from_config(cls, link: dict | None = None, refresh_hz: float | None = None,
                    camera_fps: float | None = None, planes: int | None = None) -> "LinkTiming":
        """From the [link] section (`layout` names the robots' layout; other unknown keys are ignored) and the
        system's rates (planes: slots_per_refresh of the [projector] section). Validated for the paper's layouts (a
        command may ask for either) and the configured one: a longer frame (motion8crc's 21 slots) needs a longer ACK
        wait only where it is the layout in use."""
        names = {f.name for f in dc_fields(cls)} - {"planes"}
        kw = {k: v for k, v in (link or {}).items() if k in names}
        if planes is not None:
            kw["planes"] = int(planes)
        if refresh_hz is not None:
            kw["refresh_hz"] = float(refresh_hz)
        if camera_fps is not None:
            kw["camera_fps"] = float(camera_fps)
        t = cls(**kw)
        for name in {"motion8", "wheels11", *DUAL_RECEIVERS.get(str((link or {}).get("layout", DEFAULT_LAYOUT)), ()),
                     str((link or {}).get("layout", DEFAULT_LAYOUT))}:
            lay = LAYOUTS.get(name)
            if lay is not None and lay.ack:
                t.validate(lay.frame_slots)
        return t

    def as_dict(self) -> dict:
        return asdict(self)

    # -- units
    @property
    def slot_hz(self) -> float:
        """Slots a second: the refresh in video mode, refresh x 24 in bit-plane mode."""
        return self.refresh_hz * self.planes

    @property
    def bit_s(self) -> float:
        return self.frames_per_bit / self.slot_hz

    @property
    def ack_wait_bits(self) -> int:
        """The robot's ACK wait after the frame, in bit periods: ack_timeout_bits, or ack_timeout_s at this rate."""
        return math.ceil(self.ack_timeout_s / self.bit_s - 1e-9) if self.ack_timeout_s > 0 else self.ack_timeout_bits

    @property
    def camera_period_ns(self) -> int:
        """One camera frame, rounded up: S + this lands in the next camera frame's projector frame."""
        return math.ceil(1e9 / self.camera_fps)

    def frame_of(self, t_ns: int) -> int:
        """Slot index of a time: floor(t * slot_hz / 1e9) (the projector frame in video mode)."""
        return math.floor(t_ns * self.slot_hz / 1e9)

    def refresh_slot_at_or_after(self, t_ns: int) -> int:
        """The first slot of the first refresh that starts at or after t_ns: a projector frame is shown whole, so
        what is final ends on a refresh (frame_at_or_after in video mode)."""
        k = self.frame_at_or_after(t_ns)
        return -(-k // self.planes) * self.planes

    def frame_at_or_after(self, t_ns: int) -> int:
        """The first projector frame that starts at or after t_ns."""
        k = self.frame_of(t_ns)
        return k if self.frame_start_ns(k) >= t_ns else k + 1

    def frame_start_ns(self, k: int) -> int:
        """The first ns of projector frame k."""
        t = math.ceil(k * 1e9 / self.slot_hz)
        while self.frame_of(t) < k:
            t += 1
        while self.frame_of(t - 1) >= k:
            t -= 1
        return t

    # -- the robot's ACK window, in bit periods after the first header slot begins
    def ack_deadline_bits(self, frame_slots: int) -> tuple[float, float]:
        """(earliest, latest) true time, in bits from the packet's first slot, at which a robot whose clock
        is off by at most clock_tolerance gives up waiting for the ACK. The robot times its wait on its own
        clock from the centre of the header 1: (frame_slots - 0.5 + ack_wait_bits) nominal bits."""
        span = frame_slots - 0.5 + self.ack_wait_bits
        m = self.clock_tolerance
        slack = (3 * self.poll_ms / 1e3) / self.bit_s          # edge detection and front-end delay
        return 0.5 + span / (1 + m), 0.5 + span / (1 - m) + slack

    def last_ack_end_frame(self, first_frame: int, frame_slots: int) -> int:
        """The ACK slot must end (exclusive frame index) by this frame."""
        return first_frame + math.floor(self.ack_deadline_bits(frame_slots)[0] * self.frames_per_bit)

    def retry_frame(self, first_frame: int, frame_slots: int) -> int:
        """First frame at which a new header may begin: every robot has given up on the ACK by then."""
        return first_frame + math.ceil(self.ack_deadline_bits(frame_slots)[1] * self.frames_per_bit) + \
            self.frames_per_bit

    def backoff_frames(self, attempt: int) -> int:
        """Extra wait before attempt `attempt` (2, 3, ...)."""
        if attempt < 2:
            return 0
        return min(self.backoff_bits * 2 ** (attempt - 2), self.backoff_max_bits) * self.frames_per_bit

    def validate(self, frame_slots: int = 12) -> None:
        """Raise ValueError naming the [link] key when the timing cannot work."""
        if self.frames_per_bit < 1:
            raise ValueError(f"[link] frames_per_bit = {self.frames_per_bit}: at least 1")
        if not 0 <= self.clock_tolerance < 0.3:
            raise ValueError(f"[link] clock_tolerance = {self.clock_tolerance}: within 0 .. 0.3")
        if self.max_attempts < 1:
            raise ValueError(f"[link] max_attempts = {self.max_attempts}: at least 1")
        if self.poll_ms * 1e-3 * 4 > self.bit_s:
            raise ValueError(f"[link] poll_ms = {self.poll_ms}: the robot needs at least 4 polls a bit "
                             f"({self.bit_s * 1e3:.2f} ms)")
        cam = self.slot_hz / self.camera_fps                     # slots per camera frame
        # worst case: colour seen in the last window frame, ACK one camera frame later, then confirm frames
        ack_end = frame_slots * self.frames_per_bit + cam * (self.checksum_window_frames + 1) + \
            self.frames_per_bit + 1
        need = ack_end + cam * self.confirm_frames
        have = self.last_ack_end_frame(0, frame_slots)
        if need > have:
            wait = f"ack_timeout_s = {self.ack_timeout_s}" if self.ack_timeout_s > 0 else \
                f"ack_timeout_bits = {self.ack_timeout_bits}"
            raise ValueError(f"[link] {wait} is too short: a checksum seen in "
                             f"the last of checksum_window_frames = {self.checksum_window_frames} camera frames "
                             f"and confirm_frames = {self.confirm_frames} need the robot to wait until frame "
                             f"{need:.1f} of the packet, but with clock_tolerance = {self.clock_tolerance} it may "
                             f"give up at frame {have}")
