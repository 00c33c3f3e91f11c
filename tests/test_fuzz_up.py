"""The bus boundary under fuzz: a running `up` (4 robots, lockstep) gets N malformed or schema-violating payloads
on every topic (tests/fuzz.py: random bytes, truncated msgpack, wrong types, NaN, huge arrays, deep nesting,
over the size limit): no service dies or restarts, every service counts in its telemetry exactly the bad
payloads sent on each of its inputs, and the loop's figures hold: no packet failed, no wrong command, and
`replay --check` finds every core's outputs again from the valid inputs recorded (the recorder drops the bad
ones too), so the garbage changed nothing."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

from services.arena.core import ArenaCore
from services.capture.core import CaptureCore
from services.detect.core import DetectCore
from services.mission.core import MissionCore
from services.project.core import ProjectCore
from services.protocol.core import ProtocolCore
from swarmlight import messages
from swarmlight.bus import Bus, BusConfig
from swarmlight.replaycheck import check_recording

from conftest import ROOT, free_port, wait_until

# bad payloads a topic; the measured run: SWARM_FUZZ_N=10000 SWARM_FUZZ_SECONDS=... (docs/benchmarks.md)
N = int(os.environ.get("SWARM_FUZZ_N", "100"))
# simulated: a bound on the run, which is stopped as a user stops it (Ctrl-C) once the fuzz is counted (3-6 s of wall
# time); the recording's tail cut by the stop is the replay check's `after_end`, not a divergence
SECONDS = float(os.environ.get("SWARM_FUZZ_SECONDS", "300"))
INPUTS = {c.name: c.inputs for c in (ArenaCore, CaptureCore, DetectCore, MissionCore, ProjectCore, ProtocolCore)}
INPUTS["record"] = tuple(messages.TOPICS)


def test_fuzz_every_topic_of_a_running_up(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec, summ = tmp_path / "fuzz.mcap", tmp_path / "fuzz.json"
    log = open(tmp_path / "up.log", "wb")
    up = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", "up", "--robots", "4", "--seed", "3", "--listen", ep,
                           "--duration", str(SECONDS), "--record", str(rec), "--summary", str(summ),
                           "--logs", str(tmp_path / "logs")],
                          cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    text = lambda: (tmp_path / "up.log").read_text(errors="replace")   # noqa: E731
    counters: dict[str, dict] = {}
    lock = threading.Lock()

    def on_telemetry(topic: str, msg: dict) -> None:
        if msg["ref_stamp_ns"] is None:
            with lock:
                counters[topic.rsplit("/", 1)[1]] = msg["counters"]

    def uncounted() -> dict:
        with lock:
            return {(s, t): counters.get(s, {}).get(f"rejected:{t}") for s, ins in INPUTS.items() for t in ins
                    if counters.get(s, {}).get(f"rejected:{t}") != N}

    def all_counted() -> bool:
        return not uncounted()
    try:
        wait_until(lambda: up.poll() is not None or "services live" in text(), 180, 0.5, what="up")
        assert up.poll() is None, text()
        with Bus(BusConfig(connect=[ep], multicast=False), "test") as bus:
            bus.subscribe("swarm/telemetry/*", on_telemetry)
            fuzz = subprocess.run([sys.executable, "tests/fuzz.py", ep, str(N)], cwd=ROOT, capture_output=True,
                                  text=True, timeout=300 + N)
            assert fuzz.returncode == 0, fuzz.stderr
            report = json.loads(fuzz.stdout.splitlines()[-1])
            assert report["sent"] == {t: N for t in messages.TOPICS}
            try:
                wait_until(all_counted, 60 + N / 50, 0.5, what="every bad payload counted in telemetry")
            except AssertionError as e:
                ended = "" if up.poll() is None else f" (up ended first, exit {up.returncode}: the run was over)"
                raise AssertionError(f"{e}{ended}: not counted {N} times (service, topic): counted {uncounted()}") \
                    from None
            with lock:
                got = {s: {t: counters[s].get(f"rejected:{t}") for t in ins} for s, ins in INPUTS.items()}
        assert up.poll() is None, text()                      # it outlived the fuzz ...
        up.send_signal(signal.SIGINT)                          # ... and stops cleanly at Ctrl-C
        assert up.wait(120) == 0, text()
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGTERM)
            up.wait(120)
    print(json.dumps(report), json.dumps(got))
    assert got == {s: {t: N for t in ins} for s, ins in INPUTS.items()}   # every one counted, by every service
    assert "died" not in text(), text()
    s = json.loads(summ.read_text())["total"]
    assert s["restarts"] == 0 and s["packets_failed"] == 0 and s["commands_wrong"] == 0 and s["packets_acked"] > 0, s
    check = check_recording(str(rec))
    assert check["ok"] and set(check["cores"]) >= {"arena", "detect", "protocol", "project", "mission"}, check
