"""What an edge costs the firmware: cycles from taking an edge off the queue to done with it (on_edge), measured under
simavr on a probe build of firmware/swarmbot.c (-DPROBE: a GPIOR0 write before and after each on_edge call; nothing
else changes), fed the conformance test's frames (every command of a layout, or setpoints back to back).

    python tools/edge_cycles.py [--bitplanes] [--layouts motion8 setpoint] [--frames 40]

Builds the probe ELFs into a temporary directory from the generated header of firmware/build (or build-bitplanes:
run `make firmware` first) and prints, per layout, the edges measured and their cycles (mean, max) at 8 MHz,
against the slot's cycles.
"""
from __future__ import annotations

import argparse
import ctypes
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.arena import avr, conformance  # noqa: E402
from swarmlight import link as linkmod  # noqa: E402

PROBE_BEGIN, PROBE_END, FIT_BEGIN, FIT_END = 0xF8, 0xF0, 0xE8, 0xE0


def probe_elf(layout: str, build: Path, out: Path) -> Path:
    elf = out / f"probe-{layout}.elf"
    flags = subprocess.run(["make", "-s", "-C", str(ROOT / "firmware"), "cflags"], capture_output=True, text=True,
                           check=True).stdout.split()       # the ELFs' own: -Os and the size flags
    subprocess.run(["avr-gcc", "-mmcu=attiny85", "-DF_CPU=8000000UL", *flags, "-std=gnu99", "-ffunction-sections",
                    "-fdata-sections", f"-I{ROOT / 'firmware'}", f"-I{build}", "-DPROBE",
                    f"-DLAYOUT_ID=LAYOUT_{layout.upper()}", "-o", str(elf), str(ROOT / "firmware" / "swarmbot.c"),
                    "-Wl,--gc-sections", "-lm"], check=True)
    return elf


def measure(layout: str, timing, frames: int, elf: Path) -> tuple[list[int], list[int]]:
    """Cycles of each on_edge call, and of each fit() in them, over `frames` frames of the layout (the conformance
    test's, skewed front end)."""
    if conformance.streamed(layout):
        ex = conformance.plan_stream(conformance.every_setpoint(frames))
    else:
        cmds = list(conformance.every_command(layout))
        ex = conformance.plan(layout, [cmds[(i * 37) % len(cmds)] for i in range(frames)], timing)
    changes = conformance.stream(ex, timing, conformance.skew("frontend", timing))
    lib = avr.shim()
    freq = 8_000_000
    h = lib.shim_new(str(elf).encode(), freq, 800)
    cyc = [t * freq // 10 ** 9 for t, _ in changes]
    lev = [v for _, v in changes]
    n = len(cyc)
    end = timing.frame_start_ns(ex[-1].end) * freq // 10 ** 9
    if lib.shim_run(h, n, (ctypes.c_uint64 * n)(*cyc), (ctypes.c_uint8 * n)(*lev), end) != 0:
        raise RuntimeError("the core stopped")
    recs = (avr._Rec * 4096)()
    out, fits, begin, fbegin = [], [], None, None
    while True:
        k = lib.shim_take(h, recs, len(recs))
        for r in recs[:k]:
            if r.kind != avr.REC_TRACE:
                continue
            if r.a == PROBE_BEGIN:
                begin = r.cycle
            elif r.a == PROBE_END and begin is not None:
                out.append(r.cycle - begin)
                begin = None
            elif r.a == FIT_BEGIN:
                fbegin = r.cycle
            elif r.a == FIT_END and fbegin is not None:
                fits.append(r.cycle - fbegin)
                fbegin = None
        if k < len(recs):
            break
    lib.shim_free(h)
    return out, fits


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bitplanes", action="store_true", help="the fast robot's timing and firmware/build-bitplanes")
    ap.add_argument("--layouts", nargs="*", default=list(linkmod.LAYOUTS))
    ap.add_argument("--frames", type=int, default=40)
    a = ap.parse_args(argv)
    timing = conformance.bitplanes_timing() if a.bitplanes else linkmod.LinkTiming()
    build = avr.build_dir(timing)
    slot = round(timing.bit_s * 8e6)
    with tempfile.TemporaryDirectory() as d:
        for layout in a.layouts:
            c, f = measure(layout, timing, a.frames, probe_elf(layout, build, Path(d)))
            print(f"{layout}: {len(c)} edges, cycles an edge mean {sum(c) / len(c):.0f}, max {max(c)} "
                  f"({max(c) / 8:.0f} us at 8 MHz; a slot is {slot} cycles)" +
                  (f"; {len(f)} fits, mean {sum(f) / len(f):.0f}, max {max(f)}" if f else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
