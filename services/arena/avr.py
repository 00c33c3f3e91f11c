"""The real robot firmware (firmware/build/swarmbot-<layout>.elf) on a simulated ATtiny85, one per robot.

simavr (Debian's libsimavr) runs the ELF through a small C shim (firmware/shim.c, built by `make firmware`),
loaded with ctypes. Each robot's core runs at its own clock, 8 MHz off by its clock error; its phase (when it
was powered up) is the model's: a robot whose model has poll phase `phase_s` and status pulse phase
`pulse_phase_s` has run (phase_s - pulse_phase_s) mod the status period before the arena's t = 0. PB2 follows
the arena's comparator output; what comes back is what the pins show: WS2812 frames on PB1 (the LED colour),
servo pulses on PB0 / PB4 (the wheel speeds: 1500 us stop, 70 us a speed step, measured by the robot's own
clock, as its servos are trimmed to it), and the firmware's decisions as it traces them to GPIOR0..2.

Same interface for the arena as the Python model (services/arena/firmware.py): led(t_ns), wheels(t_ns), and
feed(t_end, changes) in place of the model's per-poll wake: the comparator's level changes as (t_ns, level).
"""
from __future__ import annotations

import ctypes
import json
from bisect import bisect_right
from pathlib import Path

from swarmlight import colours
from swarmlight import link as linkmod

ROOT = Path(__file__).resolve().parents[2]
BUILD = ROOT / "firmware" / "build"
SHIM = BUILD / "libswarmshim.so"
F_NOMINAL = 8_000_000                # the Trinket's clock, Hz
SERVO_STOP_US, SERVO_US_PER_SPEED = 1500, 70
BATTERY_MV = {"idle": 4000, "low_battery": 3500}      # what the battery reads at boot for a status (a 3.7 V LiPo)
BATTERY_DIVIDER = 10 / 49                             # firmware/config.h: 39k over 10k
REC_LED, REC_SERVO, REC_TRACE = 1, 2, 3
EV_DECODED, EV_EXECUTED, EV_DISCARDED, EV_FINISHED, EV_REPEAT, EV_SETPOINT = 1, 2, 3, 4, 5, 6
# why a frame was discarded (firmware/swarmbot.c WHY_*), for the checks the trace word cannot show (a CRC's)
WHY_ERROR = {2: linkmod.BadHeader, 3: linkmod.ParityError, 5: linkmod.NoData, 6: linkmod.CRCError,
             7: linkmod.BadTrailer, 8: linkmod.Unsynchronised}
WHY_HEADER = {0: "header: the 1 lasted under half a bit: a glitch", 1: "header: slot 2 read 1, expected 0"}
HISTORY_NS = 500_000_000             # LED and wheel changes kept for queries this far back


class FirmwareMissing(RuntimeError):
    pass


class _Rec(ctypes.Structure):
    _fields_ = [("cycle", ctypes.c_uint64), ("value", ctypes.c_uint32), ("kind", ctypes.c_uint8),
                ("a", ctypes.c_uint8), ("pad", ctypes.c_uint16)]


_lib = None


def word_base(lay: linkmod.Layout) -> int:
    """The first slot of the firmware's 16-slot frame word: 0, or past the header where header and covered slots
    are more than 16 (the setpoint's: its CRC and trailer are checked as they are sampled, not kept)."""
    return 0 if len(lay.header) + lay.data_bits + lay.control_bits <= 16 else len(lay.header)


def build_dir(timing: linkmod.LinkTiming | None = None) -> Path:
    """Where the firmware for a timing is built: firmware/build, or firmware/build-bitplanes for bit-plane mode
    (`make -C firmware B=build-bitplanes CONFIG=../config/bitplanes.toml`: 1,440 slots a second)."""
    return BUILD if timing is None or timing.planes == 1 else BUILD.with_name("build-bitplanes")


def elf_path(layout: str, timing: linkmod.LinkTiming | None = None) -> Path:
    return build_dir(timing) / f"swarmbot-{layout}.elf"


def _need(path: Path) -> None:
    if not path.exists():
        raise FirmwareMissing(f"{path.relative_to(ROOT)} does not exist: run `make firmware` "
                              f"([arena] firmware = \"avr\" runs the real firmware under simavr)")


def shim():
    global _lib
    if _lib is None:
        _need(SHIM)
        lib = ctypes.CDLL(str(SHIM))
        lib.shim_new.restype = ctypes.c_void_p
        lib.shim_new.argtypes = [ctypes.c_char_p, ctypes.c_uint32, ctypes.c_uint32]
        lib.shim_run.restype = ctypes.c_int
        lib.shim_run.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(ctypes.c_uint64),
                                 ctypes.POINTER(ctypes.c_uint8), ctypes.c_uint64]
        lib.shim_take.restype = ctypes.c_int
        lib.shim_take.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Rec), ctypes.c_int]
        for f in ("shim_cycle", "shim_steps"):
            getattr(lib, f).restype = ctypes.c_uint64
            getattr(lib, f).argtypes = [ctypes.c_void_p]
        lib.shim_free.argtypes = [ctypes.c_void_p]
        lib.shim_set_adc3.argtypes = [ctypes.c_void_p, ctypes.c_uint32]
        lib.shim_record_size.restype = ctypes.c_int
        if lib.shim_record_size() != ctypes.sizeof(_Rec):
            raise RuntimeError(f"{SHIM}: record size {lib.shim_record_size()} != {ctypes.sizeof(_Rec)}: rebuild it")
        _lib = lib
    return _lib


def check_timing(timing: linkmod.LinkTiming) -> None:
    """The ELF was generated from a LinkTiming: refuse to run it against another."""
    meta = build_dir(timing) / "link_gen.json"
    _need(meta)
    built = json.loads(meta.read_text())["timing"]
    now = timing.as_dict()
    diff = {k: (built.get(k), v) for k, v in now.items() if built.get(k) != v}
    if diff:
        raise ValueError("the firmware was built for another link timing: " +
                         ", ".join(f"{k} {a} (built) vs {b}" for k, (a, b) in sorted(diff.items())) +
                         ": rebuild it for this timing (`make firmware CONFIG=your.toml`)")


_RGB_NAME = {v: k for k, v in colours.RGB.items()}
_RECS = (_Rec * 512)()


class AvrFirmware:
    def __init__(self, robot_id: int, timing, layout="motion8", clock_error: float = 0.0, phase_s: float = 0.0,
                 status: str = "idle", pulse_phase_s: float = 0.0, elf: str | Path | None = None,
                 log: list | None = None):
        self.robot_id = int(robot_id)
        self.timing = timing if isinstance(timing, linkmod.LinkTiming) else linkmod.LinkTiming.from_config(timing)
        name = layout if isinstance(layout, str) else linkmod.get_layout(layout).name
        self.dual = name in linkmod.DUAL_RECEIVERS          # setpoints and commands (the setpoint's frame word)
        kinds = [linkmod.get_layout(n) for n in linkmod.receiver_layouts(name)]
        self.layout, self.cmd_layout = kinds[0], kinds[-1]
        if status not in BATTERY_MV:
            raise ValueError(f"robot {robot_id}: status {status!r}: the firmware shows {', '.join(BATTERY_MV)}")
        path = Path(elf) if elf else elf_path(name, self.timing)
        _need(path)
        check_timing(self.timing)
        self.freq = round(F_NOMINAL * (1.0 + float(clock_error)))
        period = self.timing.status_period_s
        pulse_ms = round(float(pulse_phase_s) * 1e3) * 1e-3      # the firmware's status pulse starts on a tick
        self.pre = round(((float(phase_s) - pulse_ms) % period) * F_NOMINAL)   # cycles run before t = 0
        self.lib = shim()
        self.adc_mv = round(BATTERY_MV[status] * BATTERY_DIVIDER)
        self.h = self.lib.shim_new(str(path).encode(), self.freq, self.adc_mv)
        if not self.h:
            raise RuntimeError(f"simavr could not load {path}")
        self.level = 0
        self.fed_ns = 0
        # changes: times (true ns) and values, the LED's colour name (None = off) and each wheel's speed
        self.hist: list[tuple[list[int], list]] = [([-1], [None]), ([-1], [0]), ([-1], [0])]
        self.motion_cmd: dict | None = None
        # when a list: every change of the LED (k = 0), the left (1) and right (2) wheel speed, as (k, t, v), and
        # every servo pulse, left (3) and right (4), as (k, t at its end, width in us)
        self.log = log
        self._run([], self.pre)
        self._collect()          # boot: the LED's first frame, the first pulses

    def __del__(self):
        if getattr(self, "h", None):
            self.lib.shim_free(self.h)
            self.h = None

    def set_battery_v(self, volts: float) -> None:
        """The battery's voltage from now on, as its sense pin (ADC3, through the divider) reads it."""
        mv = max(0, round(volts * 1e3 * BATTERY_DIVIDER))
        if mv != self.adc_mv:
            self.adc_mv = mv
            self.lib.shim_set_adc3(self.h, mv)

    # ---------------------------------------------------------- clocks
    def cycle_of(self, t_ns: int) -> int:
        return self.pre - (-int(t_ns) * self.freq // 10 ** 9)

    def t_of(self, cycle: int) -> int:
        return (int(cycle) - self.pre) * 10 ** 9 // self.freq

    @property
    def steps(self) -> int:
        """simavr steps so far (instructions, and sleeps as one each)."""
        return int(self.lib.shim_steps(self.h))

    # ---------------------------------------------------------- running
    def _run(self, cycles: list[int], end: int, levels: list[int] | None = None) -> None:
        n = len(cycles)
        cs = (ctypes.c_uint64 * max(n, 1))(*cycles)
        ls = (ctypes.c_uint8 * max(n, 1))(*(levels or []))
        if self.lib.shim_run(self.h, n, cs, ls, end) != 0:
            raise RuntimeError(f"robot {self.robot_id}: the simulated ATtiny85 stopped (firmware crashed)")

    def feed(self, t_end: int, changes: list[tuple[int, int]]) -> list[dict]:
        """Run to t_end (true ns) with the comparator changing to each (t_ns, level), t_ns ascending; returns the
        firmware's events, as the model's."""
        cyc, lev = [], []
        for t, v in changes:
            v = 1 if v else 0
            if v != self.level and t < t_end:
                cyc.append(self.cycle_of(max(t, self.fed_ns)))
                lev.append(v)
                self.level = v
        self._run(cyc, self.cycle_of(t_end), lev)
        self.fed_ns = t_end
        return self._collect()

    def feed_levels(self, t_end: int, j0: int, dt_ns: int, row: list, before: int) -> list[dict]:
        """feed() from the front end's grid: row[j] is the comparator from (j0 + j) * dt_ns on, `before` its level
        before; the grid times from the last feed to t_end are taken."""
        lo = max(0, -(-self.fed_ns // dt_ns) - j0)
        hi = min(len(row), -(-t_end // dt_ns) - j0)
        changes = [] if before == self.level or lo > 0 else [(self.fed_ns, before)]
        v = before if lo == 0 else row[lo - 1]
        for j in range(lo, hi):
            if row[j] != v:
                v = row[j]
                changes.append(((j0 + j) * dt_ns, v))
        return self.feed(t_end, changes)

    def _collect(self) -> list[dict]:
        ev: list[dict] = []
        while True:
            k = self.lib.shim_take(self.h, _RECS, len(_RECS))
            for r in _RECS[:k]:
                t = self.t_of(r.cycle)
                if r.kind == REC_LED:
                    rgb = ((r.value >> 16) & 255, (r.value >> 8) & 255, r.value & 255)
                    if rgb != (0, 0, 0) and rgb not in _RGB_NAME:
                        raise RuntimeError(f"robot {self.robot_id}: the LED shows {rgb}, not a colour of "
                                           f"swarmlight.colours")
                    self._change(0, t, _RGB_NAME.get(rgb))
                elif r.kind == REC_SERVO:
                    us = r.value * 1e6 / F_NOMINAL
                    if self.log is not None:
                        self.log.append((3 + r.a, t, us))
                    speed = self._speed(us - SERVO_STOP_US)
                    self._change(1 + r.a, t, speed if r.a == 0 else -speed)
                elif r.kind == REC_TRACE:
                    ev.append(self._event(t, r.a & 7, r.a >> 3, r.value))
            if k < len(_RECS):
                break
        self._prune()
        return [e for e in ev if e is not None]

    def _speed(self, us: float):
        """A wheel's speed in the model's units from its pulse's offset: command speed (70 us a step), or for the
        setpoint layout its level (35 us a level: 70 x MAX_SPEED / SETPOINT_MAX) times MAX_SPEED / SETPOINT_MAX."""
        if self.layout.mapping != "setpoint":
            return round(us / SERVO_US_PER_SPEED)
        level = round(us * linkmod.SETPOINT_MAX / (SERVO_US_PER_SPEED * linkmod.MAX_SPEED))
        return level * (linkmod.MAX_SPEED / linkmod.SETPOINT_MAX) if level else 0

    def _bits(self, word: int, n: int) -> list[int]:
        """The frame's slots from a trace word. A CRC layout's word holds header and covered slots only: the
        check and trailer are what they must be for those (the firmware traces a decision, its reason the why)."""
        lay = self.layout
        if lay.check != "crc8":
            return [(word >> k) & 1 for k in range(n)]
        base, h = word_base(lay), len(lay.header)
        cov = [(word >> (k - base)) & 1 for k in range(h, h + lay.data_bits + lay.control_bits)]
        head = list(lay.header) if base else [(word >> k) & 1 for k in range(h)]
        return head + cov + linkmod.check_slots_of(lay, cov) + list(lay.trailer)

    def _event(self, t: int, kind: int, why: int, word: int) -> dict | None:
        if self.dual and (kind in (EV_DECODED, EV_EXECUTED, EV_REPEAT) or (kind == EV_DISCARDED and why == 4)):
            # a command frame: its word holds slots from the setpoint's WORD_BASE (2); as the command layout's (0)
            lay, self.layout = self.layout, self.cmd_layout
            try:
                return self._event1(t, kind, why, ((word << 2) | 3) & 0xFFFF)
            finally:
                self.layout = lay
        if self.dual and kind == EV_DISCARDED:             # which layout's frame, the trace does not say
            why_s = WHY_ERROR[why].__name__ if why in WHY_ERROR else WHY_HEADER.get(why, str(why))
            return _ev("discarded", t, [], None, f"{why_s} (the firmware's)")
        return self._event1(t, kind, why, word)

    def _event1(self, t: int, kind: int, why: int, word: int) -> dict | None:
        n = self.layout.frame_slots
        bits = self._bits(word, n)
        if kind == EV_SETPOINT:
            sp = linkmod.decode_setpoint(bits, self.layout).as_dict()
            self.motion_cmd = sp
            return _ev("setpoint", t, bits, sp, "repeat" if why else "new")
        if kind == EV_DISCARDED and self.layout.check == "crc8" and why in WHY_ERROR:
            cut = len(self.layout.header) + self.layout.data_bits + self.layout.control_bits
            return _ev("discarded", t, bits[:cut], None, f"{WHY_ERROR[why].__name__} (the firmware's)")

        def cmd():
            return linkmod.decode(bits, self.layout).as_dict()

        seq = frame_seq(bits, self.layout) if kind in (EV_DECODED, EV_EXECUTED, EV_REPEAT) or \
            (kind == EV_DISCARDED and why == 4) else None
        if kind == EV_DECODED:
            data = linkmod.check_frame(bits, self.layout)
            return _ev("decoded", t, bits, cmd(), f"checksum colour {colours.checksum_colour(data, seq)}", seq)
        if kind == EV_EXECUTED:
            self.motion_cmd = cmd()
            return _ev("executed", t, bits, self.motion_cmd, "ACK", seq)
        if kind == EV_REPEAT:
            return _ev("repeat", t, bits, cmd(), f"ACK of a repeat: seq {seq} was executed last; not driven", seq)
        if kind == EV_FINISHED:
            done, self.motion_cmd = self.motion_cmd, None
            return {"kind": "finished", "t_ns": t, "bits": None, "command": done,
                    "reason": "replaced" if why else "done", "seq": None}
        if kind == EV_DISCARDED:
            if why in WHY_HEADER:
                return _ev("discarded", t, bits[:why + 1], None, WHY_HEADER[why])
            if why == 4:
                return _ev("discarded", t, bits, cmd(), f"no ACK within {self.timing.ack_wait_bits} bit periods",
                           seq)
            try:
                linkmod.check_frame(bits, self.layout)
                reason = "discarded by the firmware"
            except linkmod.FrameError as e:
                reason = f"{type(e).__name__}: {e}"
            return _ev("discarded", t, bits, None, reason)
        raise RuntimeError(f"robot {self.robot_id}: unknown firmware trace {kind}/{why}")

    def _change(self, k: int, t: int, v) -> None:
        ts, vs = self.hist[k]
        if vs[-1] != v:
            ts.append(t)
            vs.append(v)
            if self.log is not None:
                self.log.append((k, t, v))

    def _prune(self) -> None:
        cut = self.fed_ns - HISTORY_NS
        for ts, vs in self.hist:
            i = bisect_right(ts, cut)
            if i > 1:
                del ts[:i - 1], vs[:i - 1]

    def _at(self, k: int, t_ns: int):
        ts, vs = self.hist[k]
        return vs[max(bisect_right(ts, int(t_ns)) - 1, 0)]

    # ---------------------------------------------------------- what the arena sees
    def led(self, t_ns: int) -> str | None:
        return self._at(0, t_ns)

    def wheels(self, t_ns: int) -> tuple[int, int]:
        return self._at(1, t_ns), self._at(2, t_ns)


def _ev(kind, t, bits, command, reason, seq=None) -> dict:
    return {"kind": kind, "t_ns": int(t), "bits": list(bits), "command": command, "reason": reason, "seq": seq}


def frame_seq(bits: list[int], layout: linkmod.Layout) -> int | None:
    """The frame's seq field, None for a layout without one."""
    pos = len(layout.header)
    for f in tuple(layout.fields) + tuple(getattr(layout, "control", ())):
        if f.name == "seq":
            return sum(b << i for i, b in enumerate(bits[pos:pos + f.width]))
        pos += f.width
    return None
