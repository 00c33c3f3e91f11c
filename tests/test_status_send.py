"""`swarmlight status` and `swarmlight send` against a running `up` (4 robots, its own tcp/ endpoint): status lists
every service every time, and send to a robot that is not seen says so at once, with the robots that are."""
from __future__ import annotations

import json
import re
import time

import pytest

from swarmlight.cli import main

from swarmlight import procs as procsmod
from conftest import start_up

SERVICES = {"arena", "capture", "detect", "protocol", "project", "mission"}


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    ep, p, _ = start_up(tmp_path_factory.mktemp("live"), 4, 3)
    try:
        yield ep
    finally:
        procsmod.stop(p, 60)


def test_status_lists_every_service_in_20_calls_of_20(live, capsys):
    answers = []
    for _ in range(20):
        assert main(["status", "--connect", live, "--no-multicast", "--json", "--timeout", "0.5"]) == 0
        answers.append({r["service"] for r in json.loads(capsys.readouterr().out)})
    assert [a >= SERVICES for a in answers] == [True] * 20, answers


def test_send_to_a_robot_not_seen_says_so_at_once(live, capsys):
    t0 = time.monotonic()
    assert main(["send", "9", "--left", "3", "--right", "3", "--ms", "300", "--connect", live,
                 "--no-multicast"]) == 2
    err = capsys.readouterr().err
    assert time.monotonic() - t0 < 8          # not the 10 s outcome timeout
    assert re.search(r"send: robot 9 is not seen; the robots seen are 0, 1, 2, 3\b", err), err
    assert main(["send", "2", "--left", "3", "--right", "3", "--ms", "300", "--connect", live,
                 "--no-multicast"]) == 0
    assert "robot 2: acked" in capsys.readouterr().out
