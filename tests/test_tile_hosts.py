"""A tiled arena over five hosts (tests/netns.py: network namespaces on one switch): `up --role pc` in one,
`up --role tile:K` in each of four, zenoh over TCP between them. One tile host dies (every process in its
namespace SIGKILLed) in the middle of the run and is started again: the rest are served throughout, its robots
are reported lost while it is gone and come back with it. Where network namespaces cannot be made, the test fails
with the reason."""
from __future__ import annotations

import json
import re
import time

import pytest

from swarmlight import recording, topology
from swarmlight.replaycheck import check_recording
from swarmlight.tilesummary import outages

from conftest import wait_until
from netns import Hosts

pytestmark = pytest.mark.integration

TILES = 4
DEAD = 2


def simulated_s(text: str) -> float:
    """The last simulated time up's status line showed."""
    got = re.findall(r"simulated\s+([\d.]+)", text)
    return float(got[-1]) if got else 0.0


def test_a_tile_host_that_dies_leaves_the_rest_served_and_its_robots_come_back_with_it(tmp_path):
    names = ("pc", *(f"tile{k}" for k in range(TILES)))
    with Hosts(tmp_path, names) as net:
        ep = f"tcp/{net.ip['pc']}:{topology.ROUTER_PORT}"
        common = ["up", "--sim", "--tiles", "2x2", "--robots", "16", "--seed", "1", "--duration", "24", "--no-view"]
        rec, summ = tmp_path / "pc.mcap", tmp_path / "pc.json"
        pc = net.swarmlight("pc", *common, "--role", "pc", "--listen", ep, "--record", str(rec),
                            "--summary", str(summ), "--logs", str(tmp_path / "pc"), name="pc")

        def tile(k: int, run: int = 0):
            return net.swarmlight(f"tile{k}", *common, "--role", f"tile:{k}", "--connect", ep, "--no-record",
                                  "--logs", str(tmp_path / f"tile{k}-{run}"), name=f"tile{k}-{run}")
        hosts = [tile(k) for k in range(TILES)]
        wait_until(lambda: simulated_s(net.output(pc)) >= 6 or pc.poll() is not None, 400, 0.5, "6 simulated s")
        assert pc.poll() is None, net.output(pc)
        assert net.kill_host(f"tile{DEAD}") >= 3            # up and its capture, detect and project
        killed_at = simulated_s(net.output(pc))
        # the rest go on without it: simulated time moves on
        wait_until(lambda: simulated_s(net.output(pc)) >= killed_at + 4 or pc.poll() is not None, 240, 0.5,
                   "the loop going on without the dead tile")
        back = tile(DEAD, 1)
        assert pc.wait(900) == 0, net.output(pc)[-3000:]
        for h in [*hosts[:DEAD], back, *hosts[DEAD + 1:]]:
            assert h.wait(120) == 0, net.output(h)[-3000:]
        time.sleep(0.1)
    total = json.loads(summ.read_text())["total"]
    assert total["commands_wrong"] == 0, total
    msgs = [(m.topic, m.message()) for m in recording.read(str(rec))]
    out = outages(msgs)
    assert [o["tiles"] for o in out] == [[DEAD]], out
    o = out[0]
    assert o["robots_lost"] >= 1, o                          # tile 2's own robots: out of every other camera's sight
    assert o["robots_seen_again"] == o["robots_lost"], o     # ... back with their host
    assert o["robots_acked_again"] == o["robots_lost"], o    # ... and served again
    assert o["robots_acked_during"] >= 8, o                  # the rest served while it was gone
    report = check_recording(str(rec))        # each lifetime of tile 2's services checked as a core of its own
    assert {f"detect-{DEAD}", f"detect-{DEAD}#1", f"project-{DEAD}#1", "fuse", "arena"} <= set(report["cores"])
    assert report["ok"], {n: c.get("mismatch") for n, c in report["cores"].items()}
