"""What the live view costs: its process's CPU time over a minute while one headless chromium watches the page.

    .venv/bin/python tools/view_cpu.py [--fps 30] [--seconds 60] [--jpeg QUALITY] [--robots 4] [--profile OUT]

Records a short lockstep session of the simulated arena (`up --record`: camera frames as the arena makes them,
JPEG by default ([arena] camera_encoding), or as capture re-encodes them with --jpeg; the first line says which),
replays its camera frames, detections, link events, status and projector frames on a router of its own at FPS
camera frames a second (`swarmlight replay --loop --speed`), starts `swarmlight view` on it and a watcher (a
headless chromium on the page, or a websocket client asking for pictures as the page does, at FPS at most), and
after a warm-up reads the view's utime + stime from /proc over SECONDS. Beside it runs a plain bus subscriber of the
same topics (tests/subscriber.py: validates and counts), the floor the bus sets on this machine. Prints the CPU
share of one core of both, the camera frames in, the pictures sent and the JPEGs the view encoded a second.
--profile OUT samples the view with py-spy (dev dependency) over the same seconds: where its time goes.
"""
from __future__ import annotations

import argparse
import asyncio
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from swarmlight import recording  # noqa: E402
from swarmlight.procs import free_port  # noqa: E402

TOPICS = ["swarm/capture/frame", "swarm/detect/markers", "swarm/protocol/*", "swarm/project/frame", "swarm/app/*"]


def stats(port: int) -> dict | None:
    import json
    import urllib.request
    try:
        return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/api/stats", timeout=5).read())
    except OSError:
        return None


def cpu_s(pid: int) -> float:
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def profile(pid: int, seconds: float, path: str) -> list[subprocess.Popen]:
    """py-spy on the view over the measured seconds, its samples as collapsed stacks (one line a stack and its
    count; idle stacks left out). It reads the view's memory from outside: the view's own CPU time is not raised."""
    spy = shutil.which("py-spy", path=str(Path(sys.executable).parent)) or "py-spy"
    return [subprocess.Popen([spy, "record", "--pid", str(pid), "--duration", str(int(seconds)), "--rate", "100",
                              "--nonblocking", "--threads", "--format", "raw", "--output", path],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]


def sl(*args, log: Path, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "swarmlight.cli", *args], cwd=ROOT, stdout=open(log, "wb"),
                            stderr=subprocess.STDOUT, start_new_session=True, **kw)


class Chromium:
    def __init__(self, port: int, tmp: Path, fps: float):
        from browser import chromium
        self.d = chromium(tmp)
        self.d.get(f"http://127.0.0.1:{port}/")

    def drawn(self) -> int:
        return self.d.execute_script("return window.viewStats.drawn")

    def repeated(self) -> int:
        return self.d.execute_script("return window.viewStats.repeated")

    def close(self) -> None:
        self.d.quit()


class WsClient:
    """The page's picture loop ({"after": seq} -> the newest picture), paced to fps at most, in a thread."""

    def __init__(self, port: int, tmp: Path, fps: float):
        import threading
        self.url, self.period, self.n, self.rep, self.stop = f"http://127.0.0.1:{port}/ws", 1 / fps, 0, 0, False
        self.t = threading.Thread(target=self.run, daemon=True)
        self.t.start()

    def run(self) -> None:
        try:
            asyncio.run(self.loop())
        except Exception as e:
            print(f"ws client: {type(e).__name__}: {e}", file=sys.stderr)

    async def loop(self) -> None:
        import json

        import aiohttp
        last = 0
        async with aiohttp.ClientSession() as s, s.ws_connect(self.url) as ws:
            while not self.stop:
                t = time.monotonic()
                await ws.send_json({"after": last})
                m = await ws.receive_bytes()
                meta = json.loads(m[4:4 + int.from_bytes(m[:4], "big")])
                self.rep += meta["seq"] <= last
                last, self.n = meta["seq"], self.n + 1
                await asyncio.sleep(max(0.0, self.period - (time.monotonic() - t)))

    def drawn(self) -> int:
        return self.n

    def repeated(self) -> int:
        return self.rep

    def close(self) -> None:
        self.stop = True
        self.t.join(5)


class Nobody:
    def __init__(self, *_):
        pass

    def drawn(self) -> int:
        return 0

    def repeated(self) -> int:
        return 0

    def close(self) -> None:
        pass


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--jpeg", type=int, help="record the camera frames as JPEG (the view passes them on)")
    p.add_argument("--robots", type=int, default=4)
    p.add_argument("--duration", type=float, default=4.0, help="simulated seconds recorded (looped)")
    p.add_argument("--client", choices=("chromium", "ws", "none"), default="chromium",
                   help="who watches: a headless chromium on the page, a websocket client pulling pictures as the "
                        "page does but at --fps at most (what a browser drawing at that rate asks), or nobody")
    p.add_argument("--keep", metavar="PATH.mcap", help="record here once and reuse it on the next runs")
    p.add_argument("--profile", metavar="PATH", help="also sample the view with py-spy over the measured seconds "
                   "into PATH (collapsed stacks, one line a stack: `sort -t' ' -k2 -n` shows the costliest)")
    a = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="view-cpu-"))
    procs: list[subprocess.Popen] = []
    try:
        rec = Path(a.keep) if a.keep else tmp / "session.mcap"
        if rec.exists():
            r = subprocess.CompletedProcess([], 0, "", "")
        else:
            r = subprocess.run([sys.executable, "-m", "swarmlight.cli", "up", "--robots", str(a.robots),
                                "--duration", str(a.duration), "--record", str(rec), "--no-view",
                                *(["--jpeg", str(a.jpeg)] if a.jpeg else [])],
                               cwd=ROOT, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-2000:]
        frames, encoding = [], None
        for m in recording.read(str(rec)):
            if m.topic == "swarm/capture/frame":
                frames.append(m.log_time_ns)
                encoding = encoding or m.message()["encoding"]
        rec_fps = (len(frames) - 1) / ((frames[-1] - frames[0]) / 1e9)
        ep = f"tcp/127.0.0.1:{free_port()}"
        bus = ["--connect", ep, "--no-multicast"]
        procs.append(sl("router", "--listen", ep, log=tmp / "router.log"))
        port = free_port()
        view = sl("view", "--port", str(port), *bus, log=tmp / "view.log")
        procs.append(view)
        # beside it, the floor the bus sets: a subscriber that only validates and counts the same messages
        floor = subprocess.Popen([sys.executable, str(ROOT / "tests" / "subscriber.py"), ep], cwd=ROOT,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        procs.append(floor)
        deadline = time.monotonic() + 60
        while stats(port) is None:
            assert time.monotonic() < deadline and view.poll() is None, (tmp / "view.log").read_text()
            time.sleep(0.2)
        procs.append(sl("replay", str(rec), "--loop", "--speed", f"{a.fps / rec_fps:.4f}", "--topics", *TOPICS, *bus,
                        log=tmp / "replay.log"))
        watcher = {"chromium": Chromium, "ws": WsClient, "none": Nobody}[a.client](port, tmp, a.fps)
        try:
            time.sleep(10)                                           # warm-up
            spy = profile(view.pid, a.seconds, a.profile) if a.profile else []
            c0, f0, n0, s0, t0 = cpu_s(view.pid), cpu_s(floor.pid), watcher.drawn(), stats(port), time.monotonic()
            time.sleep(a.seconds)
            for sp in spy:
                sp.wait(60)
            c1, f1, n1, s1, t1 = cpu_s(view.pid), cpu_s(floor.pid), watcher.drawn(), stats(port), time.monotonic()
            repeated = watcher.repeated()
        finally:
            watcher.close()
        wall, cpu = t1 - t0, c1 - c0
        d = {k: s1[k] - s0[k] for k in s0}
        print(f"camera frames {encoding} (as recorded; the view encodes "
              f"{'none' if encoding == 'jpeg' else 'each it sends'}), {a.robots} robots, replayed for {a.fps:.0f} fps; "
              f"watcher {a.client}, {wall:.0f} s:\n"
              f"  view CPU {cpu:.2f} s = {100 * cpu / wall:.1f} % of one core; camera frames in "
              f"{d['frames_in'] / wall:.1f}/s, pictures sent {d['sent'] / wall:.1f}/s (drawn {(n1 - n0) / wall:.1f}/s, "
              f"none twice: {repeated == 0}), JPEGs encoded {d['encoded'] / wall:.1f}/s "
              f"({1e3 * d['encode_cpu_s'] / max(1, d['encoded']):.2f} ms CPU each)\n"
              f"  per camera frame in {1e3 * cpu / max(1, d['frames_in']):.2f} ms CPU; beside it a bus subscriber "
              f"that only counts the same messages: {100 * (f1 - f0) / wall:.1f} % "
              f"({1e3 * (f1 - f0) / max(1, d['frames_in']):.2f} ms a camera frame)")
        view.terminate()
        view.wait(15)
        print((tmp / "view.log").read_text().strip().splitlines()[-1])
    finally:
        for pr in reversed(procs):
            pr.terminate()
            try:
                pr.wait(15)
            except subprocess.TimeoutExpired:
                pr.kill()
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
