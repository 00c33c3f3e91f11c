"""Shared fixtures: a free port per test, a zenoh router in the test process, services as real processes."""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from swarmlight import procs as procsmod
from swarmlight.bus import Bus, BusConfig
from swarmlight.procs import free_port  # noqa: F401  (the tests' free port is up's)

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = (ROOT.parent / "shared" / "data" / "swarmbot-2017")


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def hub(endpoint):
    """A router session in the test process that every spawned service connects to."""
    with Bus(BusConfig(mode="router", listen=[endpoint], multicast=False), "test") as bus:
        yield bus


def bus_args(endpoint: str) -> list[str]:
    return ["--mode", "peer", "--connect", endpoint, "--no-multicast"]


class Procs:
    """Processes started by a test; all of them are stopped (TERM, then KILL) when it ends."""

    def __init__(self, tmp: Path):
        self.tmp, self.procs = tmp, []

    def start(self, *argv: str, name: str | None = None) -> subprocess.Popen:
        log = open(self.tmp / f"{name or Path(argv[0]).name}-{len(self.procs)}.log", "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen([sys.executable, *argv], stdout=log, stderr=subprocess.STDOUT, env=env,
                             cwd=ROOT, start_new_session=True)
        p.log_path = log.name
        self.procs.append(p)
        return p

    def swarmlight(self, *args: str, name: str | None = None) -> subprocess.Popen:
        return self.start("-m", "swarmlight.cli", *args, name=name or args[0])

    def stop(self, p: subprocess.Popen, sig=signal.SIGTERM, timeout: float = 10) -> int:
        return procsmod.stop(p, timeout, sig)

    def output(self, p: subprocess.Popen) -> str:
        return Path(p.log_path).read_text(errors="replace")

    def close(self) -> None:
        for p in self.procs:
            self.stop(p)


@pytest.fixture
def procs(tmp_path):
    ps = Procs(tmp_path)
    yield ps
    ps.close()


def wait_until(cond, timeout: float = 15.0, every: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout}s waiting for {what}")


def process_gone(pid: int) -> bool:
    """The process has exited (a zombie waiting to be reaped counts as gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split()[2] == "Z"


def write_mjpg(path, frames, fps: float) -> None:
    """A MJPG .avi of the given BGR frames; fails the test where this OpenCV cannot write one."""
    import cv2
    first = frames[0]
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (first.shape[1], first.shape[0]))
    if not w.isOpened():
        pytest.fail("this OpenCV build cannot write MJPG video (opencv-python-headless can: is it installed?)")
    for f in frames:
        w.write(f)
    w.release()


@pytest.fixture
def xvfb():
    """A real X server (Xvfb, 1024x768) on a display number it picks itself (swarmlight/xvfb.py), so tests run side
    by side; yields the DISPLAY value (':N') and stops the server after the test."""
    from swarmlight.xvfb import start_xvfb, stop
    p, display = start_xvfb()
    try:
        yield display
    finally:
        stop(p)


@pytest.fixture(scope="session")
def firmware_build():
    """The robot firmware (firmware/build: the ELFs, link_gen.h, the simavr shim), built when stale: `make` in
    firmware/ is a no-op when everything is up to date."""
    import fcntl
    with open(ROOT / "firmware" / ".build.lock", "w") as lock:     # test workers side by side build it once
        fcntl.flock(lock, fcntl.LOCK_EX)
        p = subprocess.run(["make", "-C", str(ROOT / "firmware"), f"PYTHON={sys.executable}"], capture_output=True,
                           text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    return ROOT / "firmware" / "build"


@pytest.fixture(scope="session")
def firmware_build_bitplanes(firmware_build):
    """The firmware built for bit-plane mode (firmware/build-bitplanes: 1,440 slots a second), when stale."""
    import fcntl
    with open(ROOT / "firmware" / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        p = subprocess.run(["make", "-C", str(ROOT / "firmware"), f"PYTHON={sys.executable}", "B=build-bitplanes",
                            "CONFIG=../config/bitplanes.toml"], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr
    return ROOT / "firmware" / "build-bitplanes"


def start_up(tmp: Path, robots: int, seed: int, *extra: str):
    """`swarmlight up --robots N --seed K` on its own tcp/ endpoint, waited for until it sees its N robots
    (swarmlight.procs.start_up, which tools/goto_bench.py uses too). Returns (endpoint, process, its output so far
    as a function); the caller stops it (procsmod.stop)."""
    return procsmod.start_up(tmp, robots, seed, *extra)


def rewrite(src, dst, change) -> None:
    """A copy of a recording with change(topic, msg) applied to every message: it returns the message to write, or
    None to leave it out."""
    from swarmlight import messages, recording
    w = recording.RecordingWriter(str(dst))
    for m in recording.read(str(src)):
        msg = change(m.topic, m.message())
        if msg is not None:
            w.write(m.topic, messages.pack(msg), m.log_time_ns, m.publish_time_ns, msg.get("seq", 0))
    w.close()


@contextlib.contextmanager
def up_with_truth(tmp: Path, robots: int, seed: int, truth_cls, *args: str):
    """`swarmlight up --sim` (start_up) and a TRUTH_CLS(endpoint) listening to its ground truth: (endpoint, truth);
    both stopped after."""
    from swarmlight import procs as procsmod
    ep, p, _ = start_up(tmp, robots, seed, *args)
    truth = truth_cls(ep)
    try:
        yield ep, truth
    finally:
        procsmod.stop(p, 60)
        truth.bus.close()
