"""Hosts on one machine: network namespaces joined by veth pairs (iproute2); two directly, more through a bridge.

    with TwoHosts() as net:            # fails the test (pytest.fail) with the reason where the machine cannot
        p = net.start("pi", "-m", "swarmlight.cli", "router", "--listen", f"tcp/{net.ip['pi']}:7447")
        net.cut(2.0)                   # the link down for 2 s, then up again
    with Hosts(tmp, ("pc", "tile0", "tile1")) as net:    # three hosts on one switch
        net.kill_host("tile1")         # every process in it SIGKILLed: a host that lost its power

Everything is removed at the end (processes, then both namespaces and with them the veth pair), also when the
test fails. `python tests/netns.py pace ENDPOINT SECONDS HZ` is a paced publisher for the link-cut test.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SUBNET = "10.231.{}.{}"


def unavailable() -> str | None:
    """Why two namespaces cannot be made here, or None."""
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "creating network namespaces needs root (run the tests as root, or in a privileged container)"
    if shutil.which("ip") is None:
        return "iproute2 (the `ip` command) is not installed: apt-get install iproute2"
    probe = f"slprobe{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` is not permitted here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


class Hosts:
    """Network namespaces, one a host (ip addresses in .ip), joined by veth pairs: two hosts directly ("pi" and
    "pc"), more through a bridge in a namespace of its own (a switch); processes started in them."""

    def __init__(self, tmp: Path | None = None, names: tuple[str, ...] = ("pi", "pc")):
        self.roles = tuple(names)
        tag = f"{os.getpid() % 10000}"
        self.ns = {n: f"sl{tag}{n}" for n in names}
        self.dev = {n: f"slv{tag}{i}" for i, n in enumerate(names)}
        self.switch = f"sl{tag}sw" if len(names) > 2 else None
        net = os.getpid() % 200 + 20
        self.ip = {n: SUBNET.format(net, i + 1) for i, n in enumerate(names)}
        self.tmp = Path(tmp) if tmp else None
        self.procs: list[subprocess.Popen] = []

    # -- set up / tear down
    def __enter__(self) -> "Hosts":
        why = unavailable()
        if why:
            import pytest
            pytest.fail(f"hosts need network namespaces (run as root, iproute2): {why}")
        try:
            for n in self.roles:
                self._ip("netns", "add", self.ns[n])
            if self.switch is None:
                a, b = self.roles
                self._ip("link", "add", self.dev[a], "netns", self.ns[a], "type", "veth",
                         "peer", "name", self.dev[b], "netns", self.ns[b])
            else:
                self._ip("netns", "add", self.switch)
                self._ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
                self._ip("-n", self.switch, "link", "set", "br0", "up")
                for i, n in enumerate(self.roles):
                    port = f"slp{i}"
                    self._ip("link", "add", self.dev[n], "netns", self.ns[n], "type", "veth",
                             "peer", "name", port, "netns", self.switch)
                    self._ip("-n", self.switch, "link", "set", port, "master", "br0")
                    self._ip("-n", self.switch, "link", "set", port, "up")
            for n in self.roles:
                self._ip("-n", self.ns[n], "addr", "add", f"{self.ip[n]}/24", "dev", self.dev[n])
                self._ip("-n", self.ns[n], "link", "set", self.dev[n], "up")
                self._ip("-n", self.ns[n], "link", "set", "lo", "up")
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        for p in self.procs:
            self.stop(p)
        for n in self.roles:
            self.kill_host(n)
            subprocess.run(["ip", "netns", "del", self.ns[n]], capture_output=True)
        if self.switch is not None:
            subprocess.run(["ip", "netns", "del", self.switch], capture_output=True)

    def kill_host(self, host: str) -> int:
        """Every process in HOST's namespace killed at once (SIGKILL), as a host that loses its power: returns how
        many there were."""
        r = subprocess.run(["ip", "netns", "pids", self.ns[host]], capture_output=True, text=True)
        pids = [int(p) for p in r.stdout.split()] if r.returncode == 0 else []
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for p in self.procs:
            if getattr(p, "host", None) == host:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    pass
        return len(pids)


    def _ip(self, *args: str) -> None:
        r = subprocess.run(["ip", *args], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")

    # -- processes
    def start(self, host: str, *argv: str, name: str | None = None, env: dict | None = None) -> subprocess.Popen:
        """python ARGV in namespace HOST, output to a log file (p.log_path)."""
        log_dir = self.tmp or Path("/tmp")
        log = open(log_dir / f"{host}-{name or Path(argv[0]).name}-{len(self.procs)}.log", "wb")
        e = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        p = subprocess.Popen(["ip", "netns", "exec", self.ns[host], sys.executable, *argv], stdout=log,
                             stderr=subprocess.STDOUT, env=e, cwd=ROOT, start_new_session=True)
        p.log_path, p.host = log.name, host
        self.procs.append(p)
        return p

    def swarmlight(self, host: str, *args: str, **kw) -> subprocess.Popen:
        return self.start(host, "-m", "swarmlight.cli", *args, name=kw.pop("name", args[0]), **kw)

    @staticmethod
    def stop(p: subprocess.Popen, timeout: float = 15) -> int:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)      # the whole session: `ip netns exec` and its python
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        return p.returncode

    @staticmethod
    def output(p: subprocess.Popen) -> str:
        return Path(p.log_path).read_text(errors="replace")

    # -- the link
    def link(self, up: bool) -> None:
        for n in self.roles:
            self._ip("-n", self.ns[n], "link", "set", self.dev[n], "up" if up else "down")

    def cut(self, seconds: float = 2.0) -> None:
        """The link down for SECONDS, then up again."""
        self.link(False)
        try:
            time.sleep(seconds)
        finally:
            self.link(True)


TwoHosts = Hosts      # the two-host tests' name: "pi" and "pc" joined directly


def simulated_s(text: str) -> float:
    """The last simulated time `up`'s status line showed."""
    import re
    got = re.findall(r"simulated\s+([\d.]+)", text)
    return float(got[-1]) if got else 0.0


def _until(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.5)


def tile_hosts(tmp: Path, robots: int = 16, seed: int = 1, duration: float = 24, layout: str = "2x2",
               kill: tuple[int, float, float] | None = None, timeout_s: float = 900) -> tuple[Path, Path]:
    """A tiled arena over hosts: `up --role pc` in namespace pc, `up --role tile:K` in tileK, on one bridge, zenoh
    over TCP. KILL (tile, at_s, back_after_s): every process of that tile's namespace SIGKILLed once the run
    reaches at_s simulated seconds, its `up` started again once the loop went back_after_s simulated seconds on
    without it. Returns (the pc's recording, its summary); raises with the host's output where one fails."""
    tiles = int(layout.split("x")[0]) * int(layout.split("x")[1])
    with Hosts(tmp, ("pc", *(f"tile{k}" for k in range(tiles)))) as net:
        ep = f"tcp/{net.ip['pc']}:7447"
        common = ["up", "--sim", "--tiles", layout, "--robots", str(robots), "--seed", str(seed), "--duration",
                  str(duration), "--no-view"]
        rec, summ = tmp / "pc.mcap", tmp / "pc.json"
        pc = net.swarmlight("pc", *common, "--role", "pc", "--listen", ep, "--record", str(rec),
                            "--summary", str(summ), "--logs", str(tmp / "pc"), name="pc")

        def tile(k: int, run: int = 0):
            return net.swarmlight(f"tile{k}", *common, "--role", f"tile:{k}", "--connect", ep, "--no-record",
                                  "--logs", str(tmp / f"tile{k}-{run}"), name=f"tile{k}-{run}")
        hosts = {k: tile(k) for k in range(tiles)}
        if kill is not None:
            k, at_s, after_s = kill
            _until(lambda: simulated_s(net.output(pc)) >= at_s or pc.poll() is not None, timeout_s,
                   f"{at_s} simulated s")
            if pc.poll() is not None:
                raise RuntimeError(f"the pc side ended before the kill:\n{net.output(pc)[-3000:]}")
            if net.kill_host(f"tile{k}") < 3:
                raise RuntimeError(f"tile {k}'s host had not its processes running")
            killed = simulated_s(net.output(pc))
            _until(lambda: simulated_s(net.output(pc)) >= killed + after_s or pc.poll() is not None, timeout_s,
                   "the loop going on without the dead tile")
            hosts[k] = tile(k, 1)
        try:
            rc = pc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"the pc side did not end in {timeout_s:.0f} s:\n{net.output(pc)[-3000:]}") from None
        if rc != 0:
            raise RuntimeError(f"the pc side exited {rc}:\n{net.output(pc)[-3000:]}")
        for k, h in hosts.items():
            if h.wait(120) != 0:
                raise RuntimeError(f"tile {k}'s host exited {h.returncode}:\n{net.output(h)[-3000:]}")
    return rec, summ


def pace(endpoint: str, seconds: float, hz: float) -> None:
    """Publish link events at HZ for SECONDS (after the recorder is alive), then print how many."""
    from swarmlight.bus import Bus, BusConfig
    from swarmlight.service import Stop
    stop = Stop().install()
    cfg = BusConfig(connect=[endpoint], multicast=False, lossless=True,
                    config_file=os.environ.get("SWARM_ZENOH_CONFIG"))
    with Bus(cfg, "pace") as bus:
        bus.announce("pace")
        if bus.wait_for(["record"], 30):
            sys.exit("never saw the recorder")
        time.sleep(0.3)
        print("publishing", flush=True)
        n, t0 = 0, time.monotonic()
        while not stop and time.monotonic() - t0 < seconds:
            bus.put("swarm/protocol/link", {"stamp_ns": time.time_ns(), "robot": n % 7, "command_id": f"c{n}",
                                            "event": "sent", "attempt": 1, "expected": None, "seen": None,
                                            "reason": None})
            n += 1
            stop.wait(max(0.0, t0 + n / hz - time.monotonic()))
        time.sleep(0.5)
    print(f"published {n}", flush=True)


def main(argv: list[str]) -> int:
    import argparse
    import json
    p = argparse.ArgumentParser(prog="python tests/netns.py")
    sub = p.add_subparsers(dest="what", required=True)
    q = sub.add_parser("pace", help="a paced publisher for the link-cut test")
    q.add_argument("endpoint")
    q.add_argument("seconds", type=float)
    q.add_argument("hz", type=float)
    q = sub.add_parser("tiles", help="a tiled arena over hosts (namespaces), its figures (inspect --tiles) printed")
    q.add_argument("out", type=Path, help="a folder for the recording, the summary and every host's logs")
    q.add_argument("--robots", type=int, default=16)
    q.add_argument("--seed", type=int, default=1)
    q.add_argument("--duration", type=float, default=24)
    q.add_argument("--layout", default="2x2")
    q.add_argument("--kill", nargs=3, type=float, metavar=("TILE", "AT_S", "BACK_AFTER_S"))
    q.add_argument("--timeout", type=float, default=900, help="wall seconds for the run")
    a = p.parse_args(argv)
    if a.what == "pace":
        pace(a.endpoint, a.seconds, a.hz)
        return 0
    a.out.mkdir(parents=True, exist_ok=True)
    kill = None if a.kill is None else (int(a.kill[0]), a.kill[1], a.kill[2])
    t0 = time.monotonic()
    rec, summ = tile_hosts(a.out, a.robots, a.seed, a.duration, a.layout, kill, a.timeout)
    from swarmlight import recording, topics
    from swarmlight.tilesummary import session_figures
    msgs = [(m.topic, m.message()) for m in recording.read(str(rec))
            if topics.untile(m.topic) not in topics.FRAME_TOPICS]
    print(json.dumps({"wall_s": round(time.monotonic() - t0, 1), "summary": json.loads(summ.read_text())["total"],
                      "tiles": session_figures(msgs)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
