"""Processes this one starts: stopped one way everywhere (up's children, the tests, tools/goto_bench.py), and a
whole `swarmlight up` started and waited for until its camera sees its robots."""
from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc: subprocess.Popen | None, timeout: float = 10.0, sig: int = signal.SIGTERM) -> int | None:
    """SIG (TERM), up to TIMEOUT s for it to end, then KILL, to its process group when it leads one (started
    with start_new_session: its own children go too). Returns its exit code."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            try:
                if os.getpgid(proc.pid) == proc.pid:
                    os.killpg(proc.pid, signal.SIGKILL)
                else:
                    proc.kill()
            except ProcessLookupError:
                pass
            proc.wait()
    return proc.returncode


def start_up(tmp: Path, robots: int, seed: int, *extra: str, timeout_s: float = 180.0):
    """`swarmlight up --robots N --seed K --no-record` on its own tcp/ endpoint, its log in TMP/up.log and the
    services' in TMP/logs, waited for until it sees its N robots. Returns (endpoint, process, its output so far
    as a function); the caller stops it (stop). Raises RuntimeError with the log's end if it did not come up."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    tmp = Path(tmp)
    log = open(tmp / "up.log", "wb")
    p = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", "up", "--robots", str(robots), "--seed", str(seed),
                          "--listen", ep, "--no-record", "--logs", str(tmp / "logs"), *extra], cwd=ROOT, stdout=log,
                         stderr=subprocess.STDOUT, start_new_session=True)
    text = lambda: (tmp / "up.log").read_text(errors="replace")   # noqa: E731
    deadline = time.monotonic() + timeout_s
    while not re.search(rf"robots {robots} \|", text()):
        if p.poll() is not None or time.monotonic() > deadline:
            why = f"exited ({p.returncode})" if p.poll() is not None else f"did not see its {robots} robots within " \
                f"{timeout_s:.0f} s"
            stop(p, 60)
            raise RuntimeError(f"up {why}; its log ends:\n{text()[-2000:]}")
        time.sleep(0.5)
    return ep, p, text
