"""Two hosts on one machine (tests/netns.py): a Pi namespace and a PC namespace joined by a veth pair, zenoh
over TCP between them. Skipped, with the reason, where network namespaces cannot be made."""
from __future__ import annotations

import re
import time
from collections import Counter

import pytest

from swarmlight import recording, topology

from conftest import wait_until
from netns import TwoHosts


def recorded(path) -> Counter:
    return Counter(m.topic for m in recording.read(str(path)))


def record_summary(text: str) -> tuple[int, int]:
    m = re.search(r"record: received (\d+), written (\d+) messages", text)
    assert m, f"no summary from the recorder:\n{text[-2000:]}"
    return int(m.group(1)), int(m.group(2))


def test_bus_across_namespaces(tmp_path):
    """The router and a publisher on the Pi, the recorder on the PC: every message arrives."""
    n = 300
    with TwoHosts(tmp_path) as net:
        endpoint = f"tcp/{net.ip['pi']}:{topology.ROUTER_PORT}"
        router = net.swarmlight("pi", "router", "--listen", endpoint, "--no-multicast")
        wait_until(lambda: "listening on" in net.output(router) or router.poll() is not None, 20,
                   what="the router")
        assert router.poll() is None, net.output(router)
        out = tmp_path / "pc.mcap"
        rec = net.swarmlight("pc", "record", str(out), "--mode", "peer", "--connect", endpoint, "--no-multicast",
                             "--lossless")
        pub = net.start("pi", "tests/publisher.py", endpoint, str(n), "record", name="publisher")
        assert pub.wait(60) == 0, net.output(pub)
        assert net.stop(rec) == 0, net.output(rec)
        received, written = record_summary(net.output(rec))
        assert net.stop(router) == 0 and "router stopped" in net.output(router)
    got = recorded(out)
    assert got["swarm/protocol/link"] == n
    assert got["swarm/protocol/schedule"] == n
    assert got["swarm/capture/frame"] == n // 10
    assert received == written == sum(got.values())


@pytest.mark.parametrize("lease_ms", [10000, 1000])
def test_link_cut_sessions_reconnect_and_the_recorder_keeps_what_it_received(tmp_path, lease_ms):
    """The link down for 2 s. With zenoh's default lease (10 s) the sessions ride it out and nothing is lost
    (TCP retransmits). With a 1 s lease the sessions really drop: they come back by themselves, messages
    published after the cut arrive again (those published while no session existed are gone), and the recorder
    writes every message it received."""
    lease = tmp_path / "lease.json5"
    lease.write_text(f"{{ transport: {{ link: {{ tx: {{ lease: {lease_ms}, keep_alive: 4 }} }} }} }}")
    hz, seconds = 50.0, 8.0
    with TwoHosts(tmp_path) as net:
        endpoint = f"tcp/{net.ip['pi']}:{topology.ROUTER_PORT}"
        env = {"SWARM_ZENOH_CONFIG": str(lease)}
        router = net.swarmlight("pi", "router", "--listen", endpoint, "--no-multicast", env=env)
        wait_until(lambda: "listening on" in net.output(router), 20, what="the router")
        out = tmp_path / "pc.mcap"
        rec = net.swarmlight("pc", "record", str(out), "--mode", "peer", "--connect", endpoint, "--no-multicast",
                             "--lossless", env=env)
        pub = net.start("pi", "tests/netns.py", "pace", endpoint, str(seconds), str(hz), name="pace", env=env)
        wait_until(lambda: "publishing" in net.output(pub) or pub.poll() is not None, 30, 0.1,
                   what="the publisher to start")
        time.sleep(2.0)                                          # ~100 messages through, then the cut
        net.cut(2.0)
        assert pub.wait(60) == 0, net.output(pub)
        published = int(re.search(r"published (\d+)", net.output(pub)).group(1))
        assert net.stop(rec) == 0, net.output(rec)
        received, written = record_summary(net.output(rec))
        net.stop(router)
    seqs = sorted(m.message()["seq"] for m in recording.read(str(out)) if m.topic == "swarm/protocol/link")
    assert received == written == len(seqs)                      # kept everything it received
    assert len(seqs) == len(set(seqs)) and seqs[-1] == published - 1   # ... including the last, after the cut
    gaps = [(a, b) for a, b in zip(seqs, seqs[1:]) if b != a + 1]
    lost = published - len(seqs)
    print(f"link cut, lease {lease_ms} ms: published {published}, recorded {len(seqs)}, lost {lost} in {len(gaps)} gap(s) {gaps}")
    assert seqs[0] == 0                                          # what came before the cut
    if lease_ms > 2000:
        assert lost == 0 and not gaps
    else:
        assert len(gaps) == 1 and 0 < lost <= 5 * hz             # one hole at the cut, no more than ~5 s of it


def test_router_announces_itself_and_stops_cleanly_on_sigterm(procs, endpoint):
    """`swarmlight router` on loopback (no namespaces needed): zenoh's router mode, a "router" token, SIGTERM."""
    from swarmlight.bus import Bus, BusConfig
    router = procs.swarmlight("router", "--listen", endpoint, "--no-multicast", name="router")
    wait_until(lambda: "listening on" in procs.output(router) or router.poll() is not None, 20, what="the router")
    with Bus(BusConfig(mode="client", connect=[endpoint], multicast=False), "status") as bus:
        live = wait_until(lambda: [r for r in bus.alive(0.5) if r["service"] == "router"], 10, what="its token")
        assert live[0]["pid"] > 0
    assert procs.stop(router) == 0
    assert "router stopped" in procs.output(router)
