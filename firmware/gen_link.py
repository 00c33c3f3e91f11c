"""Generate firmware/build/link_gen.h: the link as the robot firmware needs it, from the one source of truth.

Everything comes from the Python side of the link: the timing (`swarmlight.link.LinkTiming` from the [link],
[projector] and [camera] sections of the config), every layout of `swarmlight.link.LAYOUTS` (header, field
table, parity, the mapping of field values to wheel speeds and durations), the colours (`swarmlight.colours`)
and the receiver's fit priors (services/arena/firmware.py). Nothing is copied by hand: the generator walks
each layout's field table and asks the Python link itself what a frame means (which slots the parity covers,
which checksum colour a data bit flips, which wheel speeds and duration a field value gives), so a new layout
or a new field (such as `seq`) needs no change here.

Usage: python firmware/gen_link.py OUT_DIR [CONFIG.toml]  (writes link_gen.h, link_gen.json, layouts.mk; the
timing from config/swarmlight.toml, overridden by CONFIG.toml)
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from services.arena import firmware as model  # noqa: E402
from services.arena.avr import word_base  # noqa: E402
from swarmlight import colours, config, link  # noqa: E402

SPECIAL = ("duration", "seq")      # fields the firmware treats by name; every other field selects the wheel speeds
SETPOINT_SPECIAL = ("hold", "counter", "invert")   # the same for the streamed setpoint layout


def all_fields(lay: link.Layout) -> tuple:
    """The frame's fields in slot order: the command's data fields, then the link's control fields (seq)."""
    return tuple(lay.fields) + tuple(getattr(lay, "control", ()))


def covered_bits(lay: link.Layout) -> int:
    """The slots between the header and the check (data and control): what the parity or the CRC covers."""
    return lay.data_bits + lay.control_bits


class LayoutError(ValueError):
    pass


def timing_from_config(cfg: dict | None = None) -> link.LinkTiming:
    cfg = cfg if cfg is not None else config.load()
    return link.LinkTiming.from_config(cfg.get("link", {}), refresh_hz=cfg["projector"]["refresh_hz"],
                                       camera_fps=cfg["camera"]["fps"], planes=link.slots_per_refresh(cfg["projector"]))


def positions(lay: link.Layout) -> dict[str, tuple[int, int]]:
    """Field name -> (first slot, width), slots counted from the first header slot."""
    out, pos = {}, len(lay.header)
    for f in all_fields(lay):
        out[f.name] = (pos, f.width)
        pos += f.width
    return out


def _frame(lay: link.Layout, data: list[int], parity: int) -> list[int]:
    return list(lay.header) + data + [parity]


def parity_mask(lay: link.Layout) -> int:
    """The slots the parity bit covers: a data slot is covered if a frame with only it set fails parity."""
    h, mask, n = len(lay.header), 0, covered_bits(lay)
    for i in range(n):
        e = [int(k == i) for k in range(n)]
        try:
            link.check_frame(_frame(lay, e, 0), lay)
        except link.ParityError:
            mask |= 1 << (h + i)
    return mask


def _checked(lay: link.Layout, covered: list[int]) -> list[int]:
    """A frame of these covered slots with the right check (parity or CRC) and trailer."""
    return list(lay.header) + covered + link.check_slots_of(lay, covered) + list(lay.trailer)


def data_mask(lay: link.Layout) -> int:
    """The slots of which one must be 1 (the model's NoData): a slot is one if a frame with only it set (and its
    right check) is read without NoData."""
    h, mask, n = len(lay.header), 0, covered_bits(lay)
    for i in range(n):
        e = [int(k == i) for k in range(n)]
        try:
            link.read_frame(_checked(lay, e), lay)
            mask |= 1 << (h + i)
        except link.NoData:
            pass
    return mask


def check_defines(lay: link.Layout) -> list[str]:
    """The check (parity mask, or the CRC's polynomial and slots) and the trailer, from the layout."""
    h, n = len(lay.header), covered_bits(lay)
    if lay.check != "crc8":
        return ["#define CHECK_CRC8 0", f"#define PARITY_MASK 0x{parity_mask(lay):x}     /* the slots the even parity "
                "covers */"]
    out = ["#define CHECK_CRC8 1", f"#define CRC_POLY 0x{lay.poly & 0xFF:02x}     /* x^8 + this: 0x{lay.poly:x} */",
           f"#define CRC_INIT 0x{lay.crc_init:02x}",
           f"#define COVERED_POS {h}", f"#define COVERED_LEN {n}", f"#define CHECK_POS {h + n}   /* c7 first */"]
    if len(lay.trailer) > 1:
        raise LayoutError(f"{lay.name}: the firmware checks a trailer of one slot (the frame's last)")
    if lay.trailer:
        out.append(f"#define TRAILER_BIT {lay.trailer[0]}   /* the frame's last slot */")
    return out


def setpoint_defines(lay: link.Layout) -> list[str]:
    """The streamed setpoint layout: each wheel's level by its field's value (the link's own mapping), the holds,
    the data slots the invert slot inverts."""
    pos = positions(lay)
    zero = {f.name: 0 for f in lay.fields}
    out = ["#define STREAMED 1", f"#define IDLE_SLOTS {link.IDLE_SLOTS}   /* dark this long: the next frame is due */",
           f"#define MAX_SPEED {link.MAX_SPEED}", f"#define SETPOINT_MAX {link.SETPOINT_MAX}",
           "#define HOLDS_COUNTS {" + ", ".join(f"MS_COUNTS({h})" for h in link.HOLDS_MS) + "}   /* by the hold */",

           f"#define SETPOINT_DATA_SLOTS 0x{(1 << lay.data_bits) - 1:x}u   /* in the word, from WORD_BASE */"]
    tables = {}
    for w in ("left", "right"):
        first, width = pos[w]
        tables[w] = [getattr(link.setpoint_from_values({**zero, w: x}), w) for x in range(1 << width)]
        out += [f"#define {w.upper()}_POS {first}", f"#define {w.upper()}_WIDTH {width}"]
    if tables["left"] != tables["right"]:
        raise LayoutError(f"{lay.name}: the firmware has one table of wheel levels for both wheels")
    out.append("#define WHEEL_US_TABLE {" + ", ".join(f"LEVEL_US({v})" for v in tables["left"]) +
               "}  /* by the field's value */")
    return out


def checksum_masks(lay: link.Layout) -> tuple[int, int]:
    """The checksum colour index is linear over GF(2): bit b of the index is the parity of the frame's slots
    under mask b. Each slot's column is what the model's receiver shows for a frame with only that slot set."""
    h, n = len(lay.header), covered_bits(lay)
    masks = [0, 0]
    for i in range(n):
        e = [int(k == i) for k in range(n)]
        # a frame of one slot set is read as the firmware reads it, past the model's NoData (a lone seq bit)
        data, control = e[:lay.data_bits], link._values(e[lay.data_bits:], lay.control)
        idx = colours.CHECKSUM_PALETTE.index(colours.checksum_colour(data, control.get("seq")))
        for b in range(2):
            if idx >> b & 1:
                masks[b] |= 1 << (h + i)
    return masks[0], masks[1]


def wheel_tables(lay: link.Layout) -> dict[str, tuple[int, int, list[int]]]:
    """Per wheel: (first slot, width, table of its speed -7..7 by the value of those slots). The slots a wheel's
    speed depends on are found by flipping each slot of the fields other than duration and seq (the model's
    own mapping, `link.command_from_values`); they must be adjacent (motion8: left on direction and speed,
    right on kind too; wheels11: each on its own field)."""
    pos = positions(lay)
    sel = [f for f in lay.fields if f.name not in SPECIAL]
    slots = [(f, i) for f in sel for i in range(f.width)]

    def speeds(bits: dict[int, int]) -> tuple[int, int]:
        vals = {f.name: 0 for f in all_fields(lay)}
        for k, (f, i) in enumerate(slots):
            vals[f.name] |= bits.get(k, 0) << i
        c = link.command_from_values(vals, lay)
        return c.left, c.right

    n = len(slots)
    out = {}
    for w, name in enumerate(("left", "right")):
        dep = [k for k in range(n) if any(speeds({j: x >> j & 1 for j in range(n)})[w] !=
                                          speeds({j: (x ^ (1 << k)) >> j & 1 for j in range(n)})[w]
                                          for x in range(1 << n))]
        slot_of = [pos[f.name][0] + i for f, i in slots]
        ds = [slot_of[k] for k in dep]
        if ds != list(range(ds[0], ds[0] + len(ds))) if ds else False:
            raise LayoutError(f"{lay.name}: the {name} wheel depends on slots {ds}, which are not adjacent")
        first, width = (ds[0], len(ds)) if ds else (0, 0)
        table = []
        for x in range(1 << width):
            bits = {dep[j]: x >> j & 1 for j in range(width)}
            table.append(speeds(bits)[w] & 0xFF)
        out[name] = (first, width, table)
    return out


def duration_table(lay: link.Layout) -> list[int]:
    w = positions(lay)["duration"][1]
    return [link.command_from_values({**{f.name: 0 for f in all_fields(lay)}, "duration": c}, lay).duration_ms
            for c in range(1 << w)]


def _rgb(name: str) -> str:
    r, g, b = colours.rgb(name)
    return f"{{{r}, {g}, {b}}}"


def header_text(timing: link.LinkTiming, battery_low_v: float | None = None) -> str:
    t = timing
    fk = model.FitConstants(t)
    if battery_low_v is None:
        battery_low_v = float(config.load()["arena"]["battery_low_v"])
    L = ["/* GENERATED by firmware/gen_link.py from swarmlight/link.py, swarmlight/colours.py, the config and the",
         "   receiver model (services/arena/firmware.py). Do not edit: run `make firmware`. */",
         "#ifndef LINK_GEN_H", "#define LINK_GEN_H", "",
         "/* LinkTiming */",
         f"#define BIT_US {t.bit_s * 1e6:.6f}f              /* one bit period (slot) */",
         f"#define POLL_US {t.poll_ms * 1e3:.6f}f",
         f"#define ACK_TIMEOUT_BITS {t.ack_wait_bits}",
         f"#define STATUS_PERIOD_MS {round(t.status_period_s * 1e3)}",
         f"#define STATUS_ON_MS {round(t.status_on_s * 1e3)}",
         "", "/* the battery: the status is red below this ([arena] battery_low_v, services/arena/battery.py) */",
         f"#define BATTERY_LOW_MV {round(battery_low_v * 1e3)}UL",
         "", "/* the receiver's fit in integers (services/arena/firmware.py FitConstants, fit_fixed): times in Timer0",
         "   counts, C, P and the period prior x 2^FIT_F; every bound that keeps them in 32 bits is checked there */",
         f"#define FIT_F {fk.f}",
         f"#define FIT_EDGES_MAX {model.FIT_EDGES_MAX}",
         f"#define FIT_PREF {fk.pref}L               /* the nominal bit period rounded to counts */",
         f"#define FIT_PN_F {fk.pn_f}L             /* the nominal bit period, counts x 2^FIT_F */",
         f"#define FIT_RQ {fk.rq}",
         f"#define FIT_RPN {fk.rpn}                /* the period prior's weight, an edge's x 2^FIT_RQ */",
         f"#define FIT_D_LO_F ({fk.d_lo_f}L)        /* the period's clamp, as a correction to FIT_PREF x 2^FIT_F */",
         f"#define FIT_D_HI_F {fk.d_hi_f}L",
         f"#define FIT_QB {fk.qb}                  /* 2^FIT_QB > |FIT_D_LO_F|, FIT_D_HI_F */",
         f"#define FIT_RMAX {fk.rmax}L              /* the residual's clamp */",
         f"#define FIT_IDLE {fk.idle}L              /* IDLE_SLOTS nominal bits, counts */",
         "", "/* colours (RGB as the LED emits them) */"]
    for status, name in colours.STATUS_COLOURS.items():
        L.append(f"#define STATUS_RGB_{status.upper()} {_rgb(name)}    /* {name} */")
    L.append("#define CHECKSUM_RGB {" + ", ".join(_rgb(n) for n in colours.CHECKSUM_PALETTE) + "}    /* "
             + ", ".join(colours.CHECKSUM_PALETTE) + " */")
    L += ["", "/* layouts: slot k of a frame is bit k of a frame word; select one with -DLAYOUT_ID=n */"]
    names = list(link.LAYOUTS) + list(link.DUAL_RECEIVERS)
    for i, name in enumerate(names):
        L.append(f"#define LAYOUT_{macro(name)} {i}")
    L += ["#ifndef LAYOUT_ID", f"#define LAYOUT_ID LAYOUT_{link.DEFAULT_LAYOUT.upper()}", "#endif"]
    for i, name in enumerate(names):
        L += ["", f"#{'if' if i == 0 else 'elif'} LAYOUT_ID == LAYOUT_{macro(name)}", f"#define LAYOUT_NAME \"{name}\""]
        if name in link.DUAL_RECEIVERS:
            # a receiver of both: the stream's layout as itself, the command layout's defines as CMD_*, both in the
            # stream's frame word (its WORD_BASE): told apart by slot 1 (0: a setpoint, 1: a command's 1 1 0)
            sp, cmd = (link.LAYOUTS[n] for n in link.DUAL_RECEIVERS[name])
            if sp.header[:2] != (1, 0) or cmd.header != (1, 1, 0) or sp.mapping != "setpoint" or cmd.check != "crc8":
                raise LayoutError(f"{name}: the firmware's dual receiver takes a setpoint 1 0 and a CRC command 1 1 0")
            base = word_base(sp)
            L += ["#define DUAL 1"] + layout_lines(sp, t, fk, base) + layout_lines(cmd, t, fk, base, "CMD_")
        else:
            lay = link.LAYOUTS[name]
            L += layout_lines(lay, t, fk, word_base(lay))
    L += ["#else", "#error unknown LAYOUT_ID", "#endif", "", "#endif", ""]
    return "\n".join(L)


def macro(name: str) -> str:
    return name.upper().replace("+", "_")


def layout_lines(lay: link.Layout, t: link.LinkTiming, fk, base: int, prefix: str = "") -> list[str]:
    """One layout's defines, its frame word from slot `base` (positions as slots; a prefixed layout's, a dual
    receiver's command layout, as bits of the word: less base)."""
    if True:
        name = lay.name
        hdr = sum(b << k for k, b in enumerate(lay.header))
        pos = positions(lay)
        # the frame word: 16 slots from WORD_BASE (a longer frame's header is not kept: slot 0 is the 1 the frame
        # began on, slot 1 is checked as it is sampled)
        if base + 16 < len(lay.header) + covered_bits(lay):
            raise LayoutError(f"{name}: {covered_bits(lay)} covered slots do not fit the firmware's 16-slot word")
        rb = base if prefix else 0
        L = [f"#define FRAME_SLOTS {lay.frame_slots}          /* header + data + check + trailer, before any ACK */",
              f"#define HEADER_LEN {len(lay.header)}",
              f"#define HEADER_BITS 0x{hdr:x}", *check_defines(lay),
              f"#define FIT_ACK_SPAN2 {fk.ack_span2(lay.frame_slots, t.ack_wait_bits)}L   /* twice the counts from "
              "the header 1's centre to the ACK wait's end */",
              f"#define DATA_MASK 0x{data_mask(lay) >> base:x}u   /* one of these slots is 1 in every frame sent */"]
        if not prefix:
            L.append(f"#define WORD_BASE {base}")
        for f in all_fields(lay):
            L.append(f"#define FIELD_{f.name.upper()}_POS {pos[f.name][0] - rb}")
            L.append(f"#define FIELD_{f.name.upper()}_WIDTH {pos[f.name][1]}")
        if lay.mapping == "setpoint":
            return L + setpoint_defines(lay)
        m0, m1 = checksum_masks(lay)
        L += [f"#define CHECKSUM_MASK0 0x{m0 >> base:x}", f"#define CHECKSUM_MASK1 0x{m1 >> base:x}"]
        for name, (first, width, table) in wheel_tables(lay).items():
            L += [f"#define {name.upper()}_POS {first - rb}", f"#define {name.upper()}_WIDTH {width}",
                  f"#define {name.upper()}_TABLE {{" + ", ".join(str(v if v < 128 else v - 256) for v in table) +
                  "}  /* speed by the value of those slots */"]
        L.append("#define DURATIONS_COUNTS {" + ", ".join(f"MS_COUNTS({ms})" for ms in duration_table(lay)) +
                 "}   /* by the duration's value */")
        if prefix:
            L = [ln.replace("#define ", "#define " + prefix, 1) for ln in L]
        return L


def main(argv: list[str]) -> int:
    if len(argv) not in (1, 2):
        print("\n".join(__doc__.strip().splitlines()[-2:]), file=sys.stderr)
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    cfg = config.load(argv[1] if len(argv) == 2 and argv[1] else None)
    timing = timing_from_config(cfg)
    for name, lay in link.LAYOUTS.items():
        for f in (SETPOINT_SPECIAL if lay.mapping == "setpoint" else SPECIAL[:1]):
            if f not in positions(lay):
                raise LayoutError(f"{name}: the firmware needs a field named {f!r}")
    text = header_text(timing, float(cfg["arena"]["battery_low_v"]))
    p = out / "link_gen.h"
    if not p.exists() or p.read_text() != text:     # unchanged: keep its time stamp, make rebuilds nothing
        p.write_text(text)
    meta = json.dumps({"timing": timing.as_dict(), "layouts": list(link.LAYOUTS),
                       "default_layout": link.DEFAULT_LAYOUT}, indent=1, sort_keys=True) + "\n"
    q = out / "link_gen.json"
    if not q.exists() or q.read_text() != meta:
        q.write_text(meta)
    mk = (f"LAYOUTS := {' '.join(link.LAYOUTS)}\nDUAL_LAYOUTS := {' '.join(link.DUAL_RECEIVERS)}\n"
          f"DEFAULT_LAYOUT := {link.DEFAULT_LAYOUT}\n")
    r = out / "layouts.mk"
    if not r.exists() or r.read_text() != mk:
        r.write_text(mk)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
