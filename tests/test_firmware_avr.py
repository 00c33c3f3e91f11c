"""The robot firmware (firmware/swarmbot.c) as built: sizes, the generated link header, the ELF under simavr
driven by a harness that is not the arena, the differential test against the Python model, and the arena and
the closed loop running the ELF for every robot."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from services.arena import conformance
from services.arena.avr import AvrFirmware
from services.arena.firmware import Firmware
from swarmlight import colours, link

from conftest import ROOT
from test_arena_link import Projector, make, send

sys.path.insert(0, str(ROOT / "firmware"))
import gen_link  # noqa: E402

T = link.LinkTiming()
F0 = 6
FLASH_MAX, RAM_MAX = 5310, 400


@pytest.fixture(autouse=True)
def _built(firmware_build):
    return firmware_build


def sizes(elf) -> tuple[int, int]:
    out = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sec = {ln.split()[0]: int(ln.split()[1]) for ln in out.splitlines() if ln.startswith(".")}
    return sec.get(".text", 0) + sec.get(".data", 0), sec.get(".data", 0) + sec.get(".bss", 0) + sec.get(".noinit", 0)


def test_every_layout_builds_within_the_trinkets_flash_and_ram(firmware_build, firmware_build_bitplanes):
    for build in (firmware_build, firmware_build_bitplanes):
        for name in [*link.LAYOUTS, *link.DUAL_RECEIVERS]:        # the dual receiver too (6,208 B once)
            flash, ram = sizes(build / f"swarmbot-{name}.elf")
            assert 1000 < flash <= FLASH_MAX and 0 < ram <= RAM_MAX, (build.name, name, flash, ram)
    assert (firmware_build / "swarmbot.hex").read_text().startswith(":")
    meta = json.loads((firmware_build / "link_gen.json").read_text())
    assert meta["timing"] == gen_link.timing_from_config().as_dict()


# ---------------------------------------------------------------- the harness: an ideal comparator stream
def drive(slots, ack_frame, err, layout="motion8", frames=130, elf=None):
    """The ELF fed one frame (slot per projector frame from F0) and an ACK; its LED changes and servo pulses."""
    log: list = []
    fw = AvrFirmware(0, T, layout=layout, clock_error=err, phase_s=0.004, pulse_phase_s=2.004, elf=elf, log=log)
    lit = {F0 + i: b for i, b in enumerate(slots)}
    if ack_frame is not None:
        lit[F0 + ack_frame] = 1
    changes, level = [], 0
    for f in range(frames):
        if lit.get(f, 0) != level:
            level = lit.get(f, 0)
            changes.append((T.frame_start_ns(f), level))
    events = fw.feed(T.frame_start_ns(frames), changes)
    leds = [(t, v) for k, t, v in log if k == 0 and t >= 0]        # from t = 0 (the robot ran before)
    pulses = {w: [(t, us) for k, t, us in log if k == 3 + w and t >= 0] for w in (0, 1)}
    return events, leds, pulses


def servo_us(speed: int, wheel: int) -> float:
    return 1500 + 70 * speed if wheel == 0 else 1500 - 70 * speed


@pytest.mark.parametrize("err", [-0.04, 0.04])
@pytest.mark.parametrize("layout,cmd", [("motion8", link.Command(-5, -5, 700)), ("motion8", link.Command(7, -7, 300)),
                                        ("wheels11", link.Command(6, -2, 400)), ("wheels11", link.Command(-7, 0, 200))])
def test_a_frame_shows_its_checksum_colour_then_yellow_and_drives_for_its_duration(layout, cmd, err):
    slots = link.encode(cmd, layout)
    ack = len(slots) + 5
    events, leds, pulses = drive(slots, ack, err, layout)
    t_ack = T.frame_start_ns(F0 + ack)
    t_end = t_ack + cmd.duration_ms * 1e6 / (1 + err)          # the robot times the duration by its own clock
    want = colours.checksum_colour(link.check_frame(slots, layout))
    lit = [(t, v) for t, v in leds if v is not None]
    assert [v for _, v in lit][:2] == [want, "yellow"], leds
    assert T.frame_start_ns(F0 + len(slots) - 1) < lit[0][0] < t_ack < lit[1][0] < t_ack + 3e6
    assert abs(next(t for t, v in leds if t > lit[1][0] and v != "yellow") - t_end) < 3e6
    for w in (0, 1):
        speed = cmd.left if w == 0 else cmd.right
        during = [us for t, us in pulses[w] if t_ack + 6e6 < t < t_end]
        before = [us for t, us in pulses[w] if t < t_ack]
        after = [us for t, us in pulses[w] if t > t_end + 25e6]
        assert len(during) >= cmd.duration_ms / 20 - 2
        assert all(abs(us - servo_us(speed, w)) <= 3 for us in during), (w, during)
        assert before and after and all(abs(us - 1500) <= 3 for us in before + after)
        gaps = [b - a for (a, _), (b, _) in zip(pulses[w], pulses[w][1:]) if a > t_end + 25e6]
        assert all(abs(g / 1e6 * (1 + err) - 20) < 0.1 for g in gaps)        # 50 Hz by its clock
    assert [e["kind"] for e in events] == ["decoded", "executed", "finished"]
    assert events[1]["command"] == cmd.as_dict()


@pytest.mark.parametrize("err", [-0.04, 0.04])
def test_bad_parity_or_no_ack_never_drives(err):
    cmd = link.Command(4, 4, 500)
    bad = link.encode(cmd)
    bad[-1] ^= 1
    t_ack = T.frame_start_ns(F0 + len(bad) + 5)
    for slots, ack, colour in ((bad, len(bad) + 5, False), (link.encode(cmd), None, True)):
        events, leds, pulses = drive(slots, ack, err)
        assert all(abs(us - 1500) <= 3 for w in (0, 1) for _, us in pulses[w])
        assert "yellow" not in [v for _, v in leds] and "executed" not in [e["kind"] for e in events]
        shown = [v for t, v in leds if v in colours.CHECKSUM_PALETTE and t < t_ack]
        assert shown == ([colours.checksum_colour(link.check_frame(slots))] if colour else []), shown
        # bad parity: discarded at once (the ACK then reads as a lone header 1: an all-zero frame, never ACKed)
        assert events[0]["kind"] == ("decoded" if colour else "discarded") and events[-1]["kind"] == "discarded"


# ---------------------------------------------------------------- the model and the ELF decide alike
def test_the_elf_decides_as_the_model_does():
    """A sample of the full differential run (`python -m services.arena.conformance`: over 10,000 frames)."""
    r = conformance.run(list(link.LAYOUTS), (-0.05, 0.0, 0.05), (0.3,), list(conformance.SKEWS), sample=8)
    assert r.frames >= 120 and r.mismatches == [], r.mismatches[:5]
    assert r.executed >= 8 * 12 and r.discarded >= 2 * 12


def test_the_elf_decides_as_the_model_does_at_1440_slots_a_second(firmware_build_bitplanes):
    """The same at the bit-plane rate (`python -m services.arena.conformance --bitplanes`: the fast robot's timing and
    firmware/build-bitplanes): every layout at -5, 0, +5 %, phase 0 ideal and 1/2 bit through the skewed front end.
    Before the fit was in integers the ELF fell behind its edges (143 mismatches in 168 frames)."""
    r = conformance.run(list(link.LAYOUTS), (-0.05, 0.0, 0.05), (0.0, 0.5), list(conformance.SKEWS), sample=30,
                        timing=conformance.bitplanes_timing(), pairs=True)
    assert r.frames >= 800 and r.mismatches == [], r.mismatches[:5]
    assert r.executed >= 500 and r.discarded >= 100


# ---------------------------------------------------------------- the generator follows the layout table
def seq_layout(name="motion8"):
    """The layout with a seq: the table's own (the exactly-once protocol), else one made for the test."""
    base = link.LAYOUTS[name]
    if any(f.name == "seq" for f in getattr(base, "control", ())):
        return base
    return link.Layout(name, base.header, base.fields + (link.Field("seq", 1),), base.mapping)


def test_the_generated_header_follows_the_field_table_and_a_seq_field_gives_exactly_once(tmp_path, monkeypatch):
    """A layout with one more 1-bit field `seq` (after the data, under the parity): the generator needs no change,
    and the firmware built from it executes a command once: an ACKed repeat of the last seq shows yellow but does
    not drive; the next seq drives again."""
    cmd = link.Command(3, 3, 100)
    data = link.data_bits(cmd, "motion8")
    lay = seq_layout()
    monkeypatch.setitem(link.LAYOUTS, "motion8", lay)
    if lay.data_bits not in colours.CHECKSUM_COLUMNS:       # the seq made a field of the test's layout
        monkeypatch.setitem(colours.CHECKSUM_COLUMNS, 9, colours.CHECKSUM_COLUMNS[8] + (1,))
    text = gen_link.header_text(T)
    assert "#define FIELD_SEQ_POS 10" in text and "#define FRAME_SLOTS 12" in text
    assert "#define PARITY_MASK 0x7fc" in text            # data and seq
    (tmp_path / "link_gen.h").write_text(text)
    elf = tmp_path / "seq.elf"
    fw_dir = ROOT / "firmware"
    subprocess.run(["avr-gcc", "-mmcu=attiny85", "-DF_CPU=8000000UL", "-Os", "-std=gnu99", "-Wall", "-Werror",
                    f"-I{tmp_path}", f"-I{fw_dir}", "-DLAYOUT_ID=LAYOUT_MOTION8", "-o", str(elf),
                    str(fw_dir / "swarmbot.c"), "-lm"], check=True)
    assert sizes(elf)[0] <= FLASH_MAX

    def frame(seq):
        d = data + [seq]
        return list(lay.header) + d + [sum(d) & 1]

    log: list = []
    fw = AvrFirmware(0, T, layout=lay, clock_error=0.03, phase_s=0.002, pulse_phase_s=2.002, elf=elf, log=log)
    gap, ack = 60, 17
    lit = {}
    for k, seq in enumerate((0, 0, 1)):
        lit.update({F0 + k * gap + i: b for i, b in enumerate(frame(seq))})
        lit[F0 + k * gap + ack] = 1
    changes, level = [], 0
    for f in range(F0 + 3 * gap):
        if lit.get(f, 0) != level:
            level = lit.get(f, 0)
            changes.append((T.frame_start_ns(f), level))
    events = fw.feed(T.frame_start_ns(F0 + 3 * gap), changes)
    assert [e["kind"] for e in events if e["kind"] != "decoded"] == ["executed", "finished", "repeat", "executed",
                                                                      "finished"]
    assert all(e["command"] == cmd.as_dict() for e in events)
    assert [e["seq"] for e in events if e["kind"] != "finished"] == [0, 0, 0, 0, 1, 1]
    moving = [(t, v) for k, t, v in log if k == 1 and t >= 0]
    starts = [t for t, v in moving if v == 3]
    assert len(starts) == 2 and starts[1] > T.frame_start_ns(F0 + 2 * gap)     # the repeat did not drive
    yellow = [(t, v) for k, t, v in log if k == 0 and t >= 0]
    on = [t for t, v in yellow if v == "yellow"]
    assert len(on) == 3                                                          # ... but confirmed it
    off = next(t for t, v in yellow if t > on[1] and v != "yellow")
    wait_end = T.frame_start_ns(F0 + gap) + T.ack_deadline_bits(lay.frame_slots)[0] * T.bit_s * 1e9
    assert abs(off - wait_end) < 0.07 * T.bit_s * 1e9 * (lay.frame_slots + T.ack_timeout_bits)  # until the wait's end


# ---------------------------------------------------------------- the arena runs the ELF for every robot
def test_the_arena_runs_the_elf_a_packet_drives_only_its_robot_and_two_runs_agree():
    runs = []
    for _ in range(2):
        core = make("arena.firmware=avr", "arena.robots=3")
        assert all(isinstance(fw, AvrFirmware) for fw in core.robots.fw)
        p = Projector(core)
        p.dark(20)
        cmd = link.Command(4, 4, 300)
        x0, y0 = core.x[1], core.y[1]
        send(p, 1, cmd)
        p.dark(30)
        ev = p.events(1)
        assert [e["kind"] for e in ev] == ["decoded", "executed", "finished"] and ev[1]["command"] == cmd.as_dict()
        assert p.events(0) == [] and p.events(2) == []
        assert ((core.x[1] - x0) ** 2 + (core.y[1] - y0) ** 2) ** 0.5 > 0.01
        runs.append((p.truths, core.x.tolist(), core.y.tolist()))
    assert runs[0] == runs[1]


@pytest.mark.parametrize("firmware", ["model", "avr"])
def test_a_projector_stalled_on_a_lit_frame_then_a_flash_drives_no_robot(firmware):
    """Through the front end's RC high-pass a light held on reads 1 0 0 0 ...: a frame with no 1 in its data, which
    the base station never sends. Before the firmware refused it, the header light of a first-contact sync held by
    an X server that stalled, then the next flash, drove a 100 ms stop on every robot lit (an emulated run)."""
    for held, gap in ((1, 15), (2, 5), (15, 10), (30, 2)):
        core = make(f"arena.firmware={firmware}", "arena.robots=3")
        p = Projector(core)
        p.dark(20)
        for _ in range(held):
            p.show({0: 1, 1: 1})
        p.dark(gap)
        p.show({0: 1, 1: 1})
        p.dark(40)
        ev = p.events()
        assert "executed" not in [e["kind"] for e in ev] and "decoded" not in [e["kind"] for e in ev], (held, gap, ev)
        assert any("NoData" in (e["reason"] or "") for e in ev), (held, gap, ev)
        assert p.events(2) == []


def test_an_unknown_firmware_is_a_named_config_error():
    with pytest.raises(ValueError, match="firmware"):
        make("arena.firmware=arduino")


# ---------------------------------------------------------------- the closed loop with the ELF for every robot
@pytest.mark.integration
def test_the_closed_loop_runs_on_the_elf_and_replay_checks_it(tmp_path):
    """`swarmlight up --firmware avr`: real services over real zenoh, every robot the ELF under simavr; checked
    replay re-runs the arena (the ELFs with it) on the recorded inputs and must give every recorded output."""
    from swarmlight.replaycheck import check_recording
    from test_closed_loop import run_up

    rec, s, err = run_up(tmp_path, "avr", "--firmware", "avr", robots=3, seconds=5)
    t = s["total"]
    assert t["commands_right"] >= 6 and t["commands_wrong"] == 0, (t, err)
    assert t["packets_acked"] >= t["packets_sent"] - t["packets_in_flight"] - 1
    rep = check_recording(str(rec))
    assert "arena" in rep["cores"] and rep["ok"], rep


def test_an_elf_built_for_another_link_timing_is_refused():
    with pytest.raises(ValueError, match="ack_timeout_bits 40 \\(built\\) vs 20"):
        AvrFirmware(0, link.LinkTiming(ack_timeout_bits=20))


# ---------------------------------------------------------------- the dual receiver: setpoints and commands
def test_the_dual_receiver_elf_decides_as_the_model_does(firmware_build):
    """setpoint+motion8crc (`make -C firmware dual`; the full run: `python -m services.arena.conformance --dual`):
    the stream with a motion8crc exchange after every third frame, -5, 0, +5 %, both front ends."""
    p = subprocess.run(["make", "-C", str(ROOT / "firmware"), f"PYTHON={sys.executable}", "dual"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    r = conformance.run([conformance.DUAL], (-0.05, 0.0, 0.05), (0.0, 0.5), list(conformance.SKEWS), sample=24,
                        pairs=True)
    assert r.frames >= 150 and r.mismatches == [], r.mismatches[:5]
    assert r.executed >= 100 and r.discarded >= 20


def test_a_command_mid_stream_overrides_the_setpoint_for_its_duration_then_the_setpoint_resumes():
    """The model's rule (services/arena/firmware.py): the ACKed command drives (yellow) for its duration while the
    stream's setpoint holds on behind it; then the setpoint's wheels and colour come back until its hold ends."""
    t = link.LinkTiming.from_config({"layout": conformance.DUAL})
    sp = link.Setpoint(10, 10, 2000, 1)
    cmd = link.Command(-3, -3, 300)
    ex = conformance.plan_dual([sp, sp], [cmd], t, run=2)[:3]
    changes = conformance.stream(ex, t, (0, 0))
    fw = Firmware(0, t, layout=conformance.DUAL)
    go = ex[2].ack
    evs = conformance.run_model(fw, changes, t.frame_start_ns(go + 3))
    assert [e["kind"] for e in evs if e["kind"] != "finished"] == ["setpoint", "setpoint", "decoded", "executed"]
    start = next(e["t_ns"] for e in evs if e["kind"] == "executed")
    assert fw.wheels(start + 1) == (-3, -3) and fw.led(start + 1) == "yellow"
    fw.skip_polls_until(start + 350_000_000, 0)
    assert fw.wheels(start + 350_000_000) == (5.0, 5.0) and fw.led(start + 350_000_000) == link.setpoint_colour(1)
