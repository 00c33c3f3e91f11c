"""The hardware path end to end with no hardware: Xvfb, `swarmlight emulate` (an MJPEG camera over HTTP, the
projector's light grabbed from the screen), and `swarmlight up --camera http://.../camera.mjpg --display window`
with no projector calibration, so up makes its own (tools/emulated_run.py, the script the figures come from).

Real time: the test holds what must be true on any machine that runs the suite (up calibrates itself well, packets
are acked, nothing wrong is executed, the summary has no ground truth); the rates and latencies are measured by the
script, not asserted here."""
import importlib.util
import json
import pytest

from conftest import ROOT

pytestmark = pytest.mark.realtime   # paced by the wall clock: run alone (make test), never beside other tests

spec = importlib.util.spec_from_file_location("emulated_run", ROOT / "tools" / "emulated_run.py")
emulated_run = importlib.util.module_from_spec(spec)
spec.loader.exec_module(emulated_run)


def test_up_on_an_emulated_camera_and_projector_calibrates_itself_and_runs_the_loop(tmp_path):
    res = emulated_run.run(robots=4, seed=3, duration=15, out=tmp_path)
    logs = res["up_log"][-4000:] + "\n" + res["emulate_log"][-2000:]
    assert res["up_exit"] == 0, logs
    assert "no projector calibration at" in res["up_log"] and "projector calibration: RMS" in res["up_log"], logs
    assert "measured latency" in res["up_log"], logs
    report, total = res["report"], res["summary"]
    assert report["robots"] == 4
    assert report["calibration_error_px"] is not None and report["calibration_error_px"] <= 1.5, report
    assert report["projector"]["frames_seen"] > 0, report
    # the loop runs on the emulated devices: packets planned for the robots the camera sees, put on the floor by the
    # window, their checksum colours read back by the camera and acked; nothing executed that was not sent
    assert total["bits_sent"] > 0 and total["packets_acked"] >= 1, (total, logs)
    assert report["commands_right"] >= 1, report
    # the world's judge: every executed command is one the light on that robot's panel could have carried (no
    # shifted bit, no neighbour's spot)
    assert report["commands_wrong"] == 0, report["wrong_commands"]
    assert total["ground_truth"] is False and total["commands_wrong"] is None
    # latency to the robot's start (its confirmed ACK's light on screen, the projector's presented times), before
    # the camera could show its yellow
    assert 0 < total["latency_s"]["median"] < total["confirmed_latency_s"]["median"], total
    # the hardware session replays exactly: each core fed its input log again, the protocol its clock readings
    # too, detect its LEDs message before each frame's detections
    from swarmlight import recording
    from swarmlight.replaycheck import check_recording
    rec = str(tmp_path / "S.mcap")
    rep = check_recording(rec)
    assert rep["ok"], rep["cores"]
    for name in ("detect", "mission", "protocol", "project"):
        r = rep["cores"][name]
        assert r["input_log"] and r["mismatch"] is None and not r["stopped"], (name, r)
    n = {"swarm/detect/leds": 0, "swarm/detect/markers": 0, "clock": 0}
    for m in recording.read(rec):
        if m.topic in n:
            n[m.topic] += 1
        elif m.topic == "swarm/protocol/inputs":
            n["clock"] += sum(e["topic"] == "swarm/protocol/clock" for e in m.message()["inputs"])
    assert n["swarm/detect/leds"] == n["swarm/detect/markers"] > 0 and n["clock"] > 0, n
    saved = json.loads((tmp_path / "projector.json").read_text())
    assert len(saved["homography_cam_to_proj"]) == 3
    # a second run reuses the calibration and says so
    again = emulated_run.run(robots=4, seed=3, duration=3, out=tmp_path, keep_calibration=True)
    assert "reusing the projector calibration" in again["up_log"], again["up_log"][-3000:]


def test_bit_plane_mode_through_the_emulated_hardware_carries_every_plane(tmp_path):
    # the window's RGB pixels are 24 slots a refresh: the emulator reads every plane off the grabbed screen, and the
    # robots built for 1,440 slots a second answer; what must hold anywhere: the path changed no plane, the loop
    # acks, nothing is executed that the light did not carry, the latency counts in the ACK's own slot
    both = ("--set", "projector.mode=bitplanes")
    res = emulated_run.run(robots=4, seed=3, duration=15, out=tmp_path, up_args=both, world_args=both)
    logs = res["up_log"][-4000:] + "\n" + res["emulate_log"][-2000:]
    assert res["up_exit"] == 0, logs
    report, total = res["report"], res["summary"]
    assert report["projector"]["frames_seen"] > 0 and report["projector"]["plane_errors"] == 0, report
    assert total["packets_acked"] >= 1 and report["commands_right"] >= 1, (total, report)
    assert report["commands_wrong"] == 0, report["wrong_commands"]
    assert 0 < total["latency_s"]["median"] < total["confirmed_latency_s"]["median"], total
