"""The real-time loop, recorded, and checked replay of it: every core fed again from the recording (its input log
and its ticks), a tampered copy caught, what-if (--set) and --write, a truncated file checked up to where it ends."""
from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import pytest

from swarmlight import recording
from swarmlight.cli import main
from swarmlight.replaycheck import check_recording

from conftest import ROOT, rewrite

pytestmark = [pytest.mark.integration, pytest.mark.realtime]   # the recording is of the real-time loop

CORES = {"capture", "detect", "mission", "protocol", "project", "arena"}


@pytest.fixture
def swarmlight(capsys):
    """The CLI in this process (each command in a subprocess would cost its imports again)."""
    def run(*args):
        code = main([str(a) for a in args])
        out = capsys.readouterr()
        return SimpleNamespace(returncode=code, stdout=out.out, stderr=out.err)
    return run


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rt")
    rec, summ = tmp / "rt.mcap", tmp / "rt.json"
    p = subprocess.run([sys.executable, "-m", "swarmlight.cli", "up", "--realtime", "--robots", "2", "--seed", "4",
                        "--duration", "10", "--record", str(rec), "--summary", str(summ), "--no-view",
                        "--logs", str(tmp / "logs")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    return tmp, rec, json.loads(summ.read_text())["total"]


def test_realtime_mode_runs_the_loop(realtime):
    """--realtime: the projector clocks frames out at its refresh and everything follows the wall clock. On a
    loaded machine late bits are dropped and retried, so this checks that the loop acks, never a rate."""
    t = realtime[2]
    # packets acked and nothing wrong executed (a real-time rate is the benchmark's, never asserted here)
    assert t["packets_acked"] >= 1 and t["commands_wrong"] == 0, t


def test_every_core_of_a_realtime_recording_checks(realtime, swarmlight):
    _, rec, _ = realtime
    p = swarmlight("replay", str(rec), "--check")
    assert p.returncode == 0, p.stdout + p.stderr
    rep = check_recording(str(rec))
    assert set(rep["cores"]) == CORES and rep["ok"], rep["cores"]
    for name, r in rep["cores"].items():
        assert r["input_log"] and r["mismatch"] is None and not r["stopped"], (name, r)
    assert rep["cores"]["project"]["outputs"] > 100            # a frame a tick: the clock, replayed from the log


def test_a_tampered_copy_names_core_topic_seq_and_field(realtime, swarmlight):
    tmp, rec, _ = realtime
    bad = tmp / "tampered.mcap"

    def change(topic, msg):
        if topic == "swarm/project/frame" and msg["seq"] == 7:      # a frame a tick: there is always a 7th
            msg["frame_index"] += 1
        return msg
    rewrite(rec, bad, change)
    p = swarmlight("replay", str(bad), "--check")
    assert p.returncode == 1
    assert "project: DIVERGES at swarm/project/frame seq 7, field frame_index" in p.stdout, p.stdout


def test_what_if_reports_where_outputs_change_and_writes_a_session_that_checks(realtime, swarmlight):
    """A detect threshold no tag passes: detect finds nothing, so the mission sends nothing and the protocol plans
    no packet; the report names each change; the written session checks, and diff and export take it."""
    tmp, rec, _ = realtime
    out = tmp / "whatif.mcap"
    p = swarmlight("replay", str(rec), "--check", "--set", "detect.aruco.minMarkerPerimeterRate=0.3",
                   "--write", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    lines = {ln.split(":")[0]: ln for ln in p.stdout.splitlines()}
    assert "swarm/detect/markers: " in lines["detect"] and "first at seq 0, field markers (length 2 vs 0)" in \
        lines["detect"], p.stdout
    assert "swarm/protocol/status: " in lines["protocol"] and "messages changed" in lines["protocol"], p.stdout
    assert "swarm/capture/frame: unchanged" in lines["capture"], p.stdout
    assert "replayed as recorded" in lines["arena"]
    p = swarmlight("replay", str(out), "--check")
    assert p.returncode == 0, p.stdout + p.stderr
    assert "arena: not checked: the world of a what-if session" in p.stdout, p.stdout
    rep = check_recording(str(out))
    assert rep["configs"]["detect"]["detect"]["aruco"]["minMarkerPerimeterRate"] == 0.3
    assert all(not m["markers"] for m in (x.message() for x in recording.read(str(out)))
               if "markers" in m)
    p = swarmlight("diff", str(rec), str(out))
    assert p.returncode == 1 and p.stdout.startswith("first difference: topic "), p.stdout
    assert swarmlight("export", str(out), "--foxglove", str(tmp / "fox.mcap")).returncode == 0
    p = swarmlight("replay", str(rec), "--check", "--set", "detect.no_such_key=1")
    assert p.returncode == 2 and "no_such_key" in p.stderr


def test_a_truncated_recording_is_checked_up_to_where_it_ends(realtime, swarmlight):
    tmp, rec, _ = realtime
    cut = tmp / "cut.mcap"
    data = rec.read_bytes()
    cut.write_bytes(data[:len(data) * 3 // 5])
    p = swarmlight("replay", str(cut), "--check")
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith("recording truncated: the file ends at byte "), p.stdout
    assert "DIVERGES" not in p.stdout and "checked what is there" in p.stdout


def _twice(rec, dst, configs_again: bool) -> None:
    """The session, then the same session again after it: every service as if started again (its seqs from 0),
    with or without the config each sends at its start."""
    msgs = list(recording.read(str(rec)))
    span = msgs[-1].log_time_ns - msgs[0].log_time_ns + 1
    w = recording.RecordingWriter(str(dst))
    for again in (0, 1):
        for m in msgs:
            if again and not configs_again and m.topic.endswith("/config"):
                continue
            w.write(m.topic, m.payload, m.log_time_ns + again * span, m.publish_time_ns + again * span,
                    m.message().get("seq", 0))
    w.close()


def test_a_service_started_again_is_checked_a_lifetime_at_a_time_and_one_whose_config_was_lost_is_named(realtime):
    tmp, rec, _ = realtime
    both, lost = tmp / "twice.mcap", tmp / "twice-no-config.mcap"
    _twice(rec, both, configs_again=True)
    rep = check_recording(str(both))
    assert set(rep["cores"]) == CORES | {f"{c}#1" for c in CORES} and rep["ok"], \
        {n: c.get("mismatch") for n, c in rep["cores"].items()}
    _twice(rec, lost, configs_again=False)
    rep = check_recording(str(lost))
    assert set(rep["cores"]) == CORES and not rep["ok"]
    for name in CORES:
        assert "no config of that lifetime" in rep["cores"][name]["mismatch"]["field"], (name, rep["cores"][name])
