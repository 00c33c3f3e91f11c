"""Two hosts on one machine (tests/netns.py): a Pi namespace and a PC namespace joined by a veth pair, zenoh
over TCP between them. Where network namespaces cannot be made, each test fails with the reason (tests/netns.py)."""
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
    print(f"link cut, lease {lease_ms} ms: published {published}, recorded {len(seqs)}, "
          f"lost {lost} in {len(gaps)} gap(s) {gaps}")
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


def _up(net, host, role, endpoint_opt, tmp, name, seconds, *extra):
    return net.swarmlight(host, "up", "--role", role, *endpoint_opt, "--robots", "4", "--seed", "3",
                          "--duration", str(seconds), "--logs", str(tmp / name), *extra)


def _closed_loop_two_hosts(tmp_path, seconds, cut_at=None):
    with TwoHosts(tmp_path) as net:
        ep = f"tcp/{net.ip['pi']}:{topology.ROUTER_PORT}"
        rec, summ = tmp_path / "pc.mcap", tmp_path / "pc.json"
        pi = _up(net, "pi", "pi", ["--listen", ep], tmp_path, "pi", seconds, "--no-record")
        pc = _up(net, "pc", "pc", ["--connect", ep], tmp_path, "pc", seconds, "--record", str(rec),
                 "--summary", str(summ))
        if cut_at is not None:
            wait_until(lambda: "services live" in net.output(pc) or pc.poll() is not None, 120, 0.2,
                       what="the PC side")
            time.sleep(cut_at)
            net.cut(2.0)
        assert pc.wait(600) == 0, net.output(pc)
        assert pi.wait(120) == 0, net.output(pi)
        import json
        return rec, json.loads(summ.read_text()), net.output(pc)


def test_closed_loop_across_two_hosts_matches_one_machine(tmp_path):
    """Pi side (arena, capture, project) in one namespace, PC side (detect, protocol, recorder, mission) in the
    other, over zenoh TCP: the lockstep loop gives the same figures as on one machine, to the message."""
    import json
    import subprocess
    import sys
    from conftest import ROOT
    from swarmlight.compare import diff_recordings
    rec2, s2, _ = _closed_loop_two_hosts(tmp_path, 8)
    one = tmp_path / "one"
    one.mkdir()
    p = subprocess.run([sys.executable, "-m", "swarmlight.cli", "up", "--robots", "4", "--seed", "3", "--duration",
                        "8", "--record", str(one / "r.mcap"), "--summary", str(one / "s.json"), "--logs", str(one)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    s1 = json.loads((one / "s.json").read_text())
    t1, t2 = s1["total"], s2["total"]
    print("one machine:", t1, "\ntwo hosts:", t2)
    assert t2["commands_wrong"] == 0 and t2["packets_acked"] > 0
    for k in ("packets_acked", "bits_sent"):
        assert abs(t2[k] - t1[k]) <= 0.1 * t1[k]
    assert abs(t2["latency_s"]["median"] - t1["latency_s"]["median"]) <= 0.1 * t1["latency_s"]["median"]
    assert diff_recordings(str(one / "r.mcap"), str(rec2)) is None   # lockstep: the same messages


def test_closed_loop_survives_a_link_cut(tmp_path):
    """The link between Pi and PC cut for 2 s mid-run: the sessions ride it out (or reconnect), the loop
    carries on, and the recorder keeps everything: no wrong command, the run completes."""
    rec, s, out = _closed_loop_two_hosts(tmp_path, 8, cut_at=2.0)
    t = s["total"]
    assert t["commands_wrong"] == 0 and t["packets_acked"] >= 10, t
    log = (tmp_path / "pc" / "record.log").read_text()
    assert "; 0 missing by seq" in log, log          # the recorder lost nothing across the cut
    assert recorded(rec)["swarm/arena/truth"] >= 8 * 30  # every camera interval of the run


STATUS_20 = """
import json, sys
from contextlib import redirect_stdout
from io import StringIO
from swarmlight.cli import main
for _ in range(20):
    out = StringIO()
    with redirect_stdout(out):
        main(["status", "--connect", sys.argv[1], "--no-multicast", "--json", "--timeout", "0.5"])
    print(json.dumps(sorted({r["service"] for r in json.loads(out.getvalue())})), flush=True)
"""


def test_status_lists_every_service_from_either_side(tmp_path):
    """`up --role pi` in one namespace, `up --role pc` in the other: status from each side, 20 calls, lists
    every service (the recorder and the PC's live view too) every time."""
    import json
    every = sorted(topology.services("pi") + topology.services("pc") + (["view"] if topology.runs_view("pc") else []))
    with TwoHosts(tmp_path) as net:
        ep = f"tcp/{net.ip['pi']}:{topology.ROUTER_PORT}"
        pc_ep = f"tcp/127.0.0.1:{topology.ROUTER_PORT + 1}"
        _up(net, "pi", "pi", ["--listen", ep], tmp_path, "pi", 0, "--no-record")
        pc = _up(net, "pc", "pc", ["--connect", ep, "--listen", pc_ep], tmp_path, "pc", 0,
                 "--record", str(tmp_path / "pc.mcap"))
        wait_until(lambda: "services live" in net.output(pc) or pc.poll() is not None, 180, 0.5, what="the PC side")
        assert pc.poll() is None, net.output(pc)
        probes = {"pi": net.start("pi", "-c", STATUS_20, ep, name="status"),
                  "pc": net.start("pc", "-c", STATUS_20, pc_ep, name="status")}
        for side, p in probes.items():
            assert p.wait(120) == 0, net.output(p)
            answers = [json.loads(line) for line in net.output(p).splitlines() if line.startswith("[")]
            assert answers == [every] * 20, (side, answers)
