"""The closed loop on the simulated arena: `swarmlight up` as real processes over real zenoh, in lockstep."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from swarmlight import recording
from swarmlight.bus import Bus, BusConfig
from swarmlight.compare import diff_recordings
from swarmlight.replaycheck import check_recording

from conftest import ROOT, free_port, process_gone, rewrite, wait_until

pytestmark = pytest.mark.integration

ROBOTS, SECONDS = 6, 12


def run_up(tmp, name, *extra, seed=3, robots=ROBOTS, seconds=SECONDS, timeout=400):
    rec, summ = tmp / f"{name}.mcap", tmp / f"{name}.json"
    cmd = [sys.executable, "-m", "swarmlight.cli", "up", "--robots", str(robots), "--seed", str(seed),
           "--duration", str(seconds), "--record", str(rec), "--summary", str(summ), "--logs", str(tmp / name),
           *extra]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stdout + p.stderr
    return rec, json.loads(summ.read_text()), p.stderr


def detect_once_acking(bus) -> tuple[int, list]:
    """detect's pid, once the loop on this bus has acked its first packets; and the acked events, still growing."""
    det = wait_until(lambda: [r for r in bus.alive(0.5) if r["service"] == "detect"], timeout=90, what="detect alive")
    acked: list = []
    bus.subscribe("swarm/protocol/link", lambda t, m: acked.append(m) if m["event"] == "acked" else None)
    wait_until(lambda: len(acked) >= 3, timeout=120, what="first acks")
    return det[0]["pid"], acked


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loop")
    return tmp, *run_up(tmp, "a")


def test_link_figures(session):
    tmp, rec, s, err = session
    t = s["total"]
    assert set(s["robots"]) == {str(i) for i in range(ROBOTS)}, err
    assert t["raw_bps_per_robot"] == pytest.approx(60.0, rel=0.01)
    assert t["packets_sent"] >= 5 * ROBOTS
    decided = t["packets_sent"] - t["packets_in_flight"]      # the run may end during an exchange
    assert t["packets_in_flight"] <= ROBOTS
    assert t["acked_within_3"] >= 0.99 * decided, t
    assert t["commands_wrong"] == 0
    assert t["latency_s"]["median"] <= 0.35
    for key in ("bits_sent", "packets_sent", "packets_acked", "packets_retried", "packets_failed", "commands_right",
                "commands_wrong", "latency_s", "raw_bps_per_robot", "data_bps_aggregate"):
        assert key in t and key in s["robots"]["0"]
    assert t["restarts"] == 0


def test_exactly_once_with_the_camera_missing_leds(tmp_path):
    """The camera misses each robot's LED in half of its frames ([arena] led_miss = 0.5): retries are common,
    many after a yellow the camera missed from a robot that had driven, and still no command runs twice or
    wrong; every acked command ran exactly once."""
    # the robots' ACK wait as short as the checks allow (16 bits): the camera then misses the colour or the yellow
    # often enough for retries to be common (at the default 40 bits it has time to see them: 2 retries of 34)
    # and the mission sends a command every 0.55 s whatever it saw (waiting for each yellow, it sent fewer, with
    # 2 retries in 33); the mission's safety filter off: its waits in crowds spaced the commands out, 4 retries in 48
    # (the link's exactly-once is under test here, not the moves)
    _, s, err = run_up(tmp_path, "miss", "--set", "arena.led_miss=0.5", "--set", "link.ack_timeout_bits=16",
                       "--set", "mission.follow_motion=false", "--set", "mission.exchange_s=0.55",
                       "--set", "safety.enabled=false", robots=4, seconds=8, seed=2)
    t = s["total"]
    decided = t["packets_sent"] - t["packets_in_flight"]
    assert decided >= 30 and t["packets_retried"] >= 0.1 * decided, t
    assert t["repeats_confirmed"] >= 1, t                  # retries that would have run again without the seq
    assert t["commands_wrong"] == 0 and t["commands_repeated"] == 0, t
    assert t["packets_acked"] <= t["commands_right"] <= t["packets_acked"] + t["packets_in_flight"], t
    assert t["syncs_executed"] <= t["syncs_sent"] and t["syncs_sent"] >= 4, t


def test_lockstep_is_deterministic_and_replay_checks(session):
    """The same run again, this time with detect frozen for longer than the arena's stall_s half way (as a
    machine so loaded that nothing moves would): the arena heals the stall by sending its frame again, every core
    answers its latest stamp again, and the run is still the same run, message by message, and checks."""
    tmp, rec_a, _, _ = session
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec_b, summ_b = tmp / "b.mcap", tmp / "b.json"
    p = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", "up", "--robots", str(ROBOTS), "--seed", "3",
                          "--duration", str(SECONDS), "--record", str(rec_b), "--summary", str(summ_b), "--listen", ep,
                          "--logs", str(tmp / "b")], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True)
    try:
        with Bus(BusConfig(connect=[ep], multicast=False), "test") as bus:
            pid, _ = detect_once_acking(bus)
            os.kill(pid, signal.SIGSTOP)
            try:
                wait_until(lambda: "again" in (tmp / "b" / "arena.log").read_text(), timeout=30,
                           what="the arena to send its frame again")
            finally:
                os.kill(pid, signal.SIGCONT)
        out, _ = p.communicate(timeout=400)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, out
    assert diff_recordings(str(rec_a), str(rec_b)) is None
    rep = check_recording(str(rec_b))
    assert set(rep["cores"]) >= {"detect", "protocol", "project", "arena", "mission", "capture"}
    assert rep["ok"], rep


def test_a_session_stopped_by_ctrl_c_checks_though_its_last_frames_never_reached_the_recorder(session):
    """Ctrl-C stops the recorder and the services together: the project's answer to the last camera frame (its
    frames up to the horizon) may never be recorded. That tail is counted as after the recording's end, not a
    divergence; a frame missing before it, or more missing than the last answer held, still diverges."""
    tmp, rec, _, _ = session
    frames = [m.message()["seq"] for m in recording.read(str(rec)) if m.topic == "swarm/project/frame"]
    last = max(frames)

    def without(seqs):
        out = tmp / f"cut{min(seqs)}-{len(seqs)}.mcap"
        rewrite(rec, out, lambda t, m: None if t == "swarm/project/frame" and m["seq"] in seqs else m)
        return check_recording(str(out))

    rep = without({last - 1, last})                     # the last camera frame's two projector frames
    assert rep["ok"], rep["cores"]["project"]
    assert rep["cores"]["project"]["topics"]["swarm/project/frame"]["after_end"] == 2
    assert not without({last - 2, last - 1, last})["ok"]     # more than the last answer held
    assert not without({last - 10})["ok"]                    # a frame lost inside the session


def test_sigkill_one_service_and_the_session_recovers(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    summ = tmp_path / "k.json"
    cmd = [sys.executable, "-m", "swarmlight.cli", "up", "--robots", "4", "--seed", "5", "--duration", "14",
           "--listen", ep, "--no-record", "--summary", str(summ), "--logs", str(tmp_path / "logs")]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with Bus(BusConfig(connect=[ep], multicast=False), "test") as bus:
            pid, acked = detect_once_acking(bus)
            os.kill(pid, signal.SIGKILL)
            n_at_kill = len(acked)
            wait_until(lambda: len(acked) >= n_at_kill + 5, timeout=120, what="acks after the restart")
        out, _ = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, out
    assert "detect died" in out and "restarting" in out
    s = json.loads(summ.read_text())
    assert s["total"]["restarts"] == 1
    assert s["total"]["commands_wrong"] == 0


def test_services_die_with_a_killed_up(tmp_path):
    """Even `up` killed with SIGKILL (no chance to clean up) leaves no service behind."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", "up", "--robots", "2", "--listen", ep,
                          "--no-record", "--logs", str(tmp_path / "logs")], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with Bus(BusConfig(connect=[ep], multicast=False), "test") as bus:
            live = wait_until(lambda: (lambda r: r if len({x["service"] for x in r}) >= 6 else None)(bus.alive(0.5)),
                              90, what="the services")
        pids = [r["pid"] for r in live]
    finally:
        p.kill()
        p.wait()
    wait_until(lambda: all(process_gone(pid) for pid in pids), 20, what="every service to be gone")


def test_a_shutdown_that_hangs_still_ends_the_process():
    """A stop request always ends a service: when its clean shutdown hangs past the grace period, the watchdog
    prints where it hung and ends the process."""
    code = ("import time; from swarmlight.service import Stop; Stop(grace_s=1.0).install(); "
            "print('ready', flush=True)\n"
            "while True: time.sleep(0.1)   # a shutdown that never finishes\n")
    p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().strip() == "ready"
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode != 0
    assert err.startswith("Timeout") and 'File "<string>", line 2' in err, err   # where it hung
