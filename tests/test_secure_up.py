"""`swarmlight up --secure KEYS`: the hub listens on TLS only with the router's keys, every service joins as a
client with its own identity; probed from outside the project's code (tests/probe_secure.py, raw zenoh) on
every port up's processes listen on."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys

import pytest

from swarmlight import recording
from swarmlight.cli import main

from conftest import ROOT, free_port, wait_until


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    assert main(["keys", "make", str(d), "--host", "localhost", "--host", "127.0.0.1"]) == 0
    return d


def tree(pid: int) -> set[int]:
    """PID and every process below it."""
    out, todo = {pid}, [pid]
    while todo:
        p = todo.pop()
        for task in os.listdir(f"/proc/{p}/task"):
            try:
                kids = open(f"/proc/{p}/task/{task}/children").read().split()
            except FileNotFoundError:
                continue
            for k in map(int, kids):
                if k not in out:
                    out.add(k)
                    todo.append(k)
    return out


def listening_ports(pids: set[int]) -> set[int]:
    """The TCP ports (v4 and v6) any of PIDS listens on, from /proc."""
    inodes = set()
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except (FileNotFoundError, PermissionError):
            continue
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in open(table).read().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:          # LISTEN
                ports.add(int(f[1].rsplit(":", 1)[1], 16))
    return ports


def test_up_secure_gives_nothing_to_a_plain_or_certificate_less_client_or_the_app_on_the_schedule(keys, tmp_path):
    port = free_port()
    rec = tmp_path / "secure.mcap"
    log = open(tmp_path / "up.log", "wb")
    up = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", "up", "--secure", str(keys), "--robots", "2",
                           "--listen", f"tls/127.0.0.1:{port}", "--record", str(rec), "--logs", str(tmp_path / "logs")],
                          cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    text = lambda: (tmp_path / "up.log").read_text(errors="replace")   # noqa: E731
    try:
        wait_until(lambda: up.poll() is not None or re.search(r"robots 2 \|", text()), 180, 0.5, what="up --secure")
        assert up.poll() is None, text()
        ports = listening_ports(tree(up.pid))
        assert port in ports, ports
        probe = subprocess.run([sys.executable, "tests/probe_secure.py", str(keys), *map(str, sorted(ports))],
                               cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert probe.returncode == 0, probe.stderr
        got = {int(k): v for k, v in json.loads(probe.stdout.splitlines()[-1]).items()}
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(60)
    print(json.dumps(got, indent=1))
    for p, r in got.items():
        assert not r["plain client"]["session"], (p, r)
        assert not r["tls without certificate"]["session"], (p, r)
        peer = r["plain peer"]
        assert not peer["session"] or (peer["samples"], peer["alive"]) == (0, 0), (p, r)
    legit = got[port]["status identity"]
    assert legit["session"] and legit["samples"] > 0 and legit["alive"] >= 6, legit   # a legitimate identity does
    msgs = [(m.topic, m.message()) for m in recording.read(str(rec))]
    schedules_from = {m["source"] for t, m in msgs if t == "swarm/protocol/schedule"}
    assert schedules_from == {"protocol"}                          # none of the app's 20 schedules
    assert any(t == "swarm/app/command" and m["source"] == "probe-app" for t, m in msgs)   # its command: yes


@pytest.mark.parametrize("argv, message", [
    (["--listen", "tcp/127.0.0.1:7"], "--secure: tcp/127.0.0.1:7 is not a tls/ endpoint"),
    (["--listen", "tls/127.0.0.1:7", "--connect", "tls/127.0.0.1:8"], "not both: a secured bus has one router"),
    (["--listen", "tls/pi.example:7"], "router.pem is not valid for pi.example"),
])
def test_up_secure_refuses_a_plain_endpoint_or_keys_that_do_not_fit(keys, argv, message, capsys):
    assert main(["up", "--secure", str(keys), "--no-record", *argv]) == 2
    assert message in capsys.readouterr().err


def test_up_secure_refuses_a_keys_folder_missing_what_it_needs(keys, tmp_path, capsys):
    assert main(["up", "--secure", str(tmp_path / "none"), "--no-record"]) == 2
    assert f"--secure {tmp_path / 'none'}: no such keys folder" in capsys.readouterr().err
    part = tmp_path / "part"
    part.mkdir()
    for f in keys.iterdir():
        if f.name not in ("router-key.pem", "detect.secret"):
            (part / f.name).write_bytes(f.read_bytes())
    assert main(["up", "--secure", str(part), "--no-record"]) == 2
    assert f"--secure {part}: missing router-key.pem, detect.secret" in capsys.readouterr().err
    assert main(["up", "--role", "pc", "--secure", str(part), "--connect", "tls/127.0.0.1:7", "--record",
                 str(tmp_path / "r.mcap")]) == 2
    assert f"--secure {part}: missing detect.secret" in capsys.readouterr().err
