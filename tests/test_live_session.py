"""A running `swarmlight up`, used the way a person would: `send` a command, calibrate the projector live
through the project service, then stop it with SIGTERM and find no process left behind."""
from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from swarmlight import calibration as cal
from swarmlight.bus import Bus, BusConfig

from conftest import ROOT, free_port, process_gone, wait_until

pytestmark = pytest.mark.integration


def test_send_calibrate_and_stop_cleanly(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    bus = ["--connect", ep, "--no-multicast"]
    up = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", "up", "--robots", "3", "--seed", "2",
                           "--listen", ep, "--no-record", "--logs", str(tmp_path / "logs")],
                          cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with Bus(BusConfig(connect=[ep], multicast=False), "test") as b:
            live = wait_until(lambda: (lambda r: r if {x["service"] for x in r} >= {"arena", "detect", "protocol",
                                       "project", "capture", "mission"} else None)(b.alive(0.5)), 90,
                              what="all services")
            pids = [r["pid"] for r in live if r["service"] != "test"]
            seen = []
            b.subscribe("swarm/detect/markers", lambda t, m: seen.append({k["id"] for k in m["markers"]}))
            wait_until(lambda: seen and 0 in seen[-1], 60, what="robot 0 seen")
        send = subprocess.run([sys.executable, "-m", "swarmlight.cli", "send", "0", "--left", "3", "--right", "3",
                               "--ms", "300", "--timeout", "30", *bus], cwd=ROOT, capture_output=True, text=True,
                              timeout=120)
        assert send.returncode == 0, send.stdout + send.stderr
        assert "robot 0: acked after" in send.stdout
        bad = subprocess.run([sys.executable, "-m", "swarmlight.cli", "send", "0", "--left", "3", "--right", "5",
                              "--ms", "300", "--timeout", "30", *bus], cwd=ROOT, capture_output=True, text=True,
                             timeout=120)
        assert bad.returncode == 1 and "failed" in bad.stdout and "wheels11" in bad.stdout, bad.stdout

        out = tmp_path / "live.json"
        c = subprocess.run([sys.executable, "-m", "swarmlight.cli", "calibrate", "projector", "-o", str(out),
                            "--frames", "3", *bus], cwd=ROOT, capture_output=True, text=True, timeout=180)
        assert c.returncode == 0, c.stdout + c.stderr
        live_h = np.array(json.loads(out.read_text())["homography_proj_to_cam"])
        sim_h = cal.load_projector_calibration(tmp_path / "logs" / "projector.json").proj_to_cam
        assert cal.homography_grid_rms(live_h, sim_h, (1024, 768)) < 1.5, c.stdout + c.stderr
        assert json.loads(out.read_text())["rms_px"] < 1.5

        up.send_signal(signal.SIGTERM)
        text, _ = up.communicate(timeout=120)
    finally:
        if up.poll() is None:
            up.kill()      # its services die with it (PR_SET_PDEATHSIG): nothing is left behind
    assert up.returncode == 0, text
    wait_until(lambda: all(process_gone(p) for p in pids), 20, what="every service to be gone")
