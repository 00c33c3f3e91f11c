"""`swarmlight packet encode --left L --right R --ms D [--layout L]` prints the slots and the checksum colour;
`swarmlight packet decode BITS [--layout L]` prints the fields of a frame or precisely what is wrong."""
from __future__ import annotations

import sys

from .. import colours, link


def encode_text(left: int, right: int, ms: int, layout: str = link.DEFAULT_LAYOUT, seq: int = 0) -> str:
    lay = link.get_layout(layout)
    slots = link.encode(link.Command(left, right, ms), lay, seq)
    values = link.field_values(link.Command(left, right, ms), lay)
    fields = " ".join(f"{f.name}={values[f.name]}" for f in lay.fields) + f" seq={seq}"
    return (f"{link.render(slots, lay)}\nlayout {lay.name} ({lay.slots} slots), {fields}\n"
            f"checksum colour {link.expected_colour(link.Command(left, right, ms), lay, seq)}")


def decode_text(bits: str, layout: str | None = None) -> str:
    slots = link.parse_slots(bits)
    if layout is None:
        by_len = {lay.frame_slots: name for name, lay in link.LAYOUTS.items()}
        if len(slots) not in by_len:
            raise link.WrongLength(f"{len(slots)} slots: a frame before the ACK has "
                                   + " or ".join(f"{n} ({name})" for n, name in sorted(by_len.items())))
        layout = by_len[len(slots)]
    lay = link.get_layout(layout)
    data, control = link.read_frame(slots, lay)
    cmd = link.command_from_bits(data, lay)
    values = {**link.values_from_bits(data, lay), **control}
    fields = " ".join(f"{f.name}={values[f.name]}" for f in lay.fields + lay.control)
    return (f"layout {lay.name}: {fields}\nleft={cmd.left} right={cmd.right} duration_ms={cmd.duration_ms}\n"
            f"checksum colour {colours.checksum_colour(data, control.get('seq'))}")


def _encode(args) -> int:
    try:
        print(encode_text(args.left, args.right, args.ms, args.layout, args.seq))
    except link.CommandError as e:
        print(f"swarmlight packet encode: {e}", file=sys.stderr)
        return 1
    return 0


def _decode(args) -> int:
    try:
        print(decode_text(" ".join(args.bits), args.layout))
    except link.FrameError as e:
        print(f"swarmlight packet decode: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("packet", help="encode or decode one downlink frame")
    sub = p.add_subparsers(dest="packet_command", metavar="encode|decode", required=True)
    e = sub.add_parser("encode", help="the slots of a command and its checksum colour")
    e.add_argument("--left", type=int, required=True, help="left wheel speed -7..7")
    e.add_argument("--right", type=int, required=True, help="right wheel speed -7..7")
    e.add_argument("--ms", type=int, required=True, help="duration 100..800 ms in steps of 100")
    e.add_argument("--layout", default=link.DEFAULT_LAYOUT, choices=sorted(link.LAYOUTS),
                   help="the frame's layout: motion8 (straight moves and spins), wheels11 (each wheel, arcs)")
    e.add_argument("--seq", type=int, default=0, choices=(0, 1), help="the sequence bit (default 0)")
    e.set_defaults(func=_encode)
    d = sub.add_parser("decode", help="the fields of a frame (header, data, seq, parity), or what is wrong")
    d.add_argument("bits", nargs="+", help="slots, e.g. '10 01101011 0 1' (a final A is ignored)")
    d.add_argument("--layout", default=None, choices=sorted(link.LAYOUTS), help="default: from the length")
    d.set_defaults(func=_decode)
