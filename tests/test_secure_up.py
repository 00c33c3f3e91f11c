"""`swarmlight up --secure KEYS`: the hub listens on TLS only with the router's keys, every service joins as a
client with its own identity; probed from outside the project's code (tests/probe_secure.py, raw zenoh) on
every port up's processes listen on (the hub's and the live view's, whose page needs a token), for one machine
and for `--role pi` and `--role pc` apart."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from typing import Callable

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


def start_up(tmp_path, name: str, *argv: str) -> tuple[subprocess.Popen, Callable[[], str]]:
    log = open(tmp_path / f"{name}.log", "wb")
    up = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", "up", "--robots", "2", *argv,
                           "--logs", str(tmp_path / f"{name}-logs")],
                          cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    return up, lambda: (tmp_path / f"{name}.log").read_text(errors="replace")


def probe(keys, ups: list[tuple[subprocess.Popen, Callable[[], str]]], hub: int) -> tuple[dict, int]:
    """Run tests/probe_secure.py on every TCP port the UPS' process trees listen on, which must be the hub's
    and the live view's and nothing else. Returns what the probe got, a port, and the view's port."""
    ports = set().union(*(listening_ports(tree(up.pid)) for up, _ in ups))
    views = [re.search(r"up: live view at http://127\.0\.0\.1:(\d+)/\?token=(\S+)", text()) for _, text in ups]
    view = next(m for m in views if m)                      # secured: the page needs a token
    assert ports == {hub, int(view.group(1))}, (ports, hub, view.group(0))   # every port up opens is probed
    out = subprocess.run([sys.executable, "tests/probe_secure.py", str(keys), "--view-token", view.group(2),
                          *map(str, sorted(ports))], cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    return {int(k): v for k, v in json.loads(out.stdout.splitlines()[-1]).items()}, int(view.group(1))


def check(got: dict, hub: int, view: int, rec) -> None:
    """Nothing for the probe on any port; the legitimate identities (status on the bus, the page with its
    token) get what they ask for."""
    print(json.dumps(got, indent=1))
    for p, r in got.items():
        assert not r["plain client"]["session"], (p, r)
        assert not r["plain client with a password"]["session"], (p, r)
        assert not r["tls without certificate"]["session"], (p, r)
        peer = r["plain peer"]
        assert not peer["session"] or (peer["samples"], peer["alive"]) == (0, 0), (p, r)
        assert all(v == 401 or str(v).startswith("no answer") for v in r["http without token"].values()), (p, r)
    legit = got[hub]["status identity"]
    assert legit["session"] and legit["samples"] > 0 and legit["alive"] >= 6, legit   # a legitimate identity does
    page = got[view]["http with the view's token"]
    assert page["GET /"] == page["GET /api/robots"] == 200 and 401 not in page.values(), page
    msgs = [(m.topic, m.message()) for m in recording.read(str(rec))]
    schedules_from = {m["source"] for t, m in msgs if t == "swarm/protocol/schedule"}
    assert schedules_from == {"protocol"}                          # none of the app's 20 schedules
    assert any(t == "swarm/app/command" and m["source"] == "probe-app" for t, m in msgs)   # its command: yes


def test_up_secure_gives_nothing_to_a_plain_or_certificate_less_client_or_the_app_on_the_schedule(keys, tmp_path):
    port = free_port()
    rec = tmp_path / "secure.mcap"
    up, text = start_up(tmp_path, "up", "--secure", str(keys), "--listen", f"tls/127.0.0.1:{port}", "--record",
                        str(rec))
    try:
        wait_until(lambda: up.poll() is not None or re.search(r"robots 2 \|", text()), 180, 0.5, what="up --secure")
        assert up.poll() is None, text()
        got, view = probe(keys, [(up, text)], port)
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(60)
    check(got, port, view, rec)


def test_up_secure_split_in_pi_and_pc_gives_nothing_either(keys, tmp_path):
    """`up --role pi --secure K --listen tls/...` hosts the router; `up --role pc --secure K --connect tls/...`
    joins it as the client `up` (listening nowhere but its live view): probed on every port of both."""
    port = free_port()
    rec = tmp_path / "pc.mcap"
    pi = start_up(tmp_path, "pi", "--role", "pi", "--secure", str(keys), "--listen", f"tls/127.0.0.1:{port}",
                  "--no-record")
    pc = start_up(tmp_path, "pc", "--role", "pc", "--secure", str(keys), "--connect", f"tls/127.0.0.1:{port}",
                  "--record", str(rec))
    try:
        wait_until(lambda: pi[0].poll() is not None or pc[0].poll() is not None or
                   re.search(r"robots 2 \|", pc[1]()), 180, 0.5, what="up --role pi|pc --secure")
        assert pi[0].poll() is None and pc[0].poll() is None, pi[1]() + pc[1]()
        got, view = probe(keys, [pi, pc], port)
    finally:
        for up, _ in (pc, pi):
            up.send_signal(signal.SIGTERM)
            up.wait(60)
    check(got, port, view, rec)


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
