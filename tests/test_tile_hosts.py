"""A tiled arena over five hosts (tests/netns.py: network namespaces on one switch): `up --role pc` in one,
`up --role tile:K` in each of four, zenoh over TCP between them. One tile host dies (every process in its
namespace SIGKILLed) in the middle of the run and is started again: the rest are served throughout, its robots
are reported lost while it is gone and come back with it. Where network namespaces cannot be made, the test fails
with the reason."""
from __future__ import annotations

import json

import pytest

from swarmlight import recording
from swarmlight.replaycheck import check_recording
from swarmlight.tilesummary import outages

from netns import tile_hosts

pytestmark = pytest.mark.integration

DEAD = 2


def test_a_tile_host_that_dies_leaves_the_rest_served_and_its_robots_come_back_with_it(tmp_path):
    rec, summ = tile_hosts(tmp_path, robots=16, seed=1, duration=24, kill=(DEAD, 6, 4))
    total = json.loads(summ.read_text())["total"]
    assert total["commands_wrong"] == 0, total
    msgs = [(m.topic, m.message()) for m in recording.read(str(rec))]
    out = outages(msgs)
    assert [o["tiles"] for o in out] == [[DEAD]], out
    o = out[0]
    assert o["robots_lost"] >= 1, o                          # tile 2's own robots: out of every other camera's sight
    assert o["robots_reported_lost"] == o["robots_lost"], o  # ... said so (swarm/protocol/status: lost)
    assert o["robots_seen_again"] == o["robots_lost"], o     # ... back with their host
    assert o["robots_acked_again"] == o["robots_lost"], o    # ... and served again
    assert o["robots_acked_during"] >= 8, o                  # the rest served while it was gone
    report = check_recording(str(rec))        # each lifetime of tile 2's services checked as a core of its own
    assert {f"detect-{DEAD}", f"detect-{DEAD}#1", f"project-{DEAD}#1", "fuse", "arena"} <= set(report["cores"])
    assert report["ok"], {n: c.get("mismatch") for n, c in report["cores"].items()}
