"""The hardware path end to end on a machine with no hardware: Xvfb on a free display, `swarmlight emulate` (the
physical world: an MJPEG camera over HTTP, the projector's light grabbed from the screen), then `swarmlight up
--camera http://.../camera.mjpg --display window` on that display, with no projector calibration: up calibrates
the projector itself. Prints the emulator's report and up's summary, and the CPU each process used.

    .venv/bin/python tools/emulated_run.py --robots 8 --seed 4 --duration 60 --out out/emulated

With --app "SCRIPT ARGS" an application moves the robots instead of the mission: once up has measured its latency,
`swarmlight calibrate arena` fits the arena frame from where the world says the tags lie (its reference file, as a
tape measure would give it), then the script runs with the bus endpoint and that frame (its output in app.log);
up stops when it ends. The emulator's report then says the world's clearance by its truth (collisions, least
distances):

    .venv/bin/python tools/emulated_run.py --robots 8 --duration 120 --set-both projector.mode=bitplanes \
        --set-both 'link.layout="setpoint"' --app "examples/formation.py --shape circle"
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from swarmlight.bench.workers import process_cpu_s  # noqa: E402
from swarmlight.xvfb import start_xvfb, stop as stop_xvfb  # noqa: E402
from swarmlight.procs import free_port, stop as stop_proc  # noqa: E402
SWARMLIGHT = [sys.executable, "-m", "swarmlight.cli"]


def wait_for_camera(url: str, proc: subprocess.Popen, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise RuntimeError(f"emulate ended early (exit {proc.returncode})")
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200 and r.read(64):
                    return
        except OSError:
            time.sleep(0.3)
    raise RuntimeError(f"the emulated camera at {url} did not answer within {timeout}s")


def descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        q = todo.pop()
        kids = []
        for task in Path(f"/proc/{q}/task").glob("*"):
            try:
                kids += (task / "children").read_text().split()
            except OSError:
                pass
        out += [int(k) for k in kids]
        todo += [int(k) for k in kids]
    return out


def name_of(pid: int) -> str:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "?"
    words = [w.decode() for w in argv if w]
    if "service" in words:
        return words[words.index("service") + 1]
    for w in ("emulate", "up", "record"):
        if w in words:
            return w
    return Path(words[0]).name if words else "?"


class CpuWatch:
    """CPU seconds of each process of the run (sampled: a process's counters only grow)."""

    def __init__(self) -> None:
        self.cpu: dict[int, tuple[str, float]] = {}

    def sample(self, roots: list[int]) -> None:
        for pid in roots + [d for r in roots for d in descendants(r)]:
            try:
                c = process_cpu_s(pid)
            except OSError:
                continue
            if c == c:
                self.cpu[pid] = (self.cpu[pid][0] if pid in self.cpu else name_of(pid), c)

    def table(self, wall_s: float, since: dict | None = None) -> dict:
        """CPU per process name over wall_s; since: a snapshot() taken wall_s before, to count from it only."""
        per: dict[str, float] = {}
        for pid, (name, c) in self.cpu.items():
            per[name] = per.get(name, 0.0) + c - (since or {}).get(pid, 0.0)
        return {n: f"{c:.1f} s ({100 * c / max(wall_s, 1e-9):.0f} % of a core)" for n, c in sorted(per.items())}

    def snapshot(self) -> dict:
        return {pid: c for pid, (_, c) in self.cpu.items()}


def run(robots: int, seed: int, duration: float, out: Path, world_s: float | None = None,
        up_args: tuple[str, ...] = (), keep_calibration: bool = False, world_args: tuple[str, ...] = (),
        app: list[str] | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    calib = out / "projector.json"
    if not keep_calibration:
        calib.unlink(missing_ok=True)         # no calibration: up makes its own
    report, summary, record = out / "R.json", out / "S.json", out / "S.mcap"
    for p in (report, summary, record):
        p.unlink(missing_ok=True)
    port = free_port()
    url = f"http://127.0.0.1:{port}/camera.mjpg"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    reference, arena = out / "reference.json", out / "arena.json"
    if app:          # the application moves the robots: no mission; it joins the bus on up's endpoint
        up_args = ("--no-mission", "--listen", endpoint, *up_args)
        world_args = ("--reference-out", str(reference), *world_args)
    app_proc, app_code = None, None
    xvfb, display = start_xvfb()
    env = dict(os.environ, DISPLAY=display, PYTHONUNBUFFERED="1")
    procs: list[subprocess.Popen] = []
    try:
        world = subprocess.Popen([*SWARMLIGHT, "emulate", "--robots", str(robots), "--seed", str(seed),
                                  "--camera-listen", f"127.0.0.1:{port}", "--display", display,
                                  "--duration", str(world_s or 0), "--report", str(report),
                                  "--calibration", str(calib), *world_args], cwd=ROOT, env=env,
                                 stdout=open(out / "emulate.log", "w"), stderr=subprocess.STDOUT,
                                 start_new_session=True)     # a session of its own, as up's services have
        procs.append(world)
        wait_for_camera(url, world, 60)
        t0 = time.monotonic()
        up = subprocess.Popen([*SWARMLIGHT, "up", "--camera", url, "--display", "window", "--duration",
                               str(duration), "--summary", str(summary), "--record", str(record),
                               "--projector-calibration", str(calib), "--logs", str(out / "logs"), *up_args],
                              cwd=ROOT, env=env, stdout=open(out / "up.log", "w"), stderr=subprocess.STDOUT)
        procs.append(up)
        watch = CpuWatch()
        deadline = time.monotonic() + duration + 240
        loop0 = None          # (when, snapshot): the loop's start (up has measured the latency), for its own CPU
        while up.poll() is None and time.monotonic() < deadline:
            watch.sample([world.pid, up.pid, xvfb.pid])
            t_sampled = time.monotonic()
            if loop0 is None and "measured latency" in (out / "up.log").read_text():
                loop0 = (time.monotonic(), watch.snapshot())
                if app:
                    app_proc = start_app(app, endpoint, reference, arena, out, env, world_args)
                    procs.append(app_proc)
            if app_proc is not None and app_code is None and app_proc.poll() is not None:
                app_code = app_proc.returncode
                up.send_signal(signal.SIGINT)         # the application is done: so is the session
            time.sleep(1.0)
        up_code = up.wait(10)
        up_wall = time.monotonic() - t0
        loop_wall = t_sampled - loop0[0] if loop0 else None
        world.send_signal(signal.SIGINT)          # the world ends when the base station has: its report now
        world_code = world.wait(60)
        load = os.getloadavg()
        return {"up_exit": up_code, "emulate_exit": world_code, "up_wall_s": round(up_wall, 1),
                "cpu": watch.table(up_wall),
                "cpu_loop": watch.table(loop_wall, loop0[1]) if loop0 else None,
                "load_avg_1_5_15": [round(v, 1) for v in load],
                "report": json.loads(report.read_text()) if report.exists() else None,
                "summary": json.loads(summary.read_text())["total"] if summary.exists() else None,
                "up_log": (out / "up.log").read_text(), "emulate_log": (out / "emulate.log").read_text(),
                **({"app_exit": app_code, "app_log": (out / "app.log").read_text()} if app else {})}
    finally:
        for p in procs:
            stop_proc(p, timeout=20)
        stop_xvfb(xvfb)


def start_app(app: list[str], endpoint: str, reference: Path, arena: Path, out: Path, env: dict,
              world_args: tuple[str, ...]) -> subprocess.Popen:
    """The arena frame from the world's reference tags (the robots standing still, as placed), then the application
    on up's endpoint with that frame and the world's --set (its layout, its projector mode)."""
    sets = [a for i, a in enumerate(world_args) if a == "--set" or (i and world_args[i - 1] == "--set")]
    log = open(out / "app.log", "w")
    cal = subprocess.run([*SWARMLIGHT, "calibrate", "arena", "--reference", str(reference), "--connect", endpoint,
                          "--no-multicast", "-o", str(arena), *sets], cwd=ROOT, env=env, stdout=log,
                         stderr=subprocess.STDOUT, timeout=120)
    if cal.returncode != 0:       # the application then says what it lacks (no arena frame), as a user would see it
        log.write(f"emulated_run: calibrate arena exit {cal.returncode}\n")
    log.flush()
    # camera stamps are wall-clock times here, not the simulated arena's frame times: no stream timing
    return subprocess.Popen([sys.executable, *app, "--connect", endpoint, "--no-multicast",
                             "--set", f'app.arena_frame="{arena}"', "--set", "safety.stream_timing=false", *sets],
                            cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, default=8)
    p.add_argument("--seed", type=int, default=4)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--world-duration", type=float, help="emulate --duration (default: until up has ended)")
    p.add_argument("--out", default=str(ROOT / "out" / "emulated"))
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="passed to up")
    p.add_argument("--set-both", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="passed to up and to the emulated world (the robots' link: link.layout=\"setpoint\")")
    p.add_argument("--app", metavar="'SCRIPT ARGS'", help="an application to run instead of the mission (see above)")
    a = p.parse_args()
    both = sum((["--set", s] for s in a.set_both), [])
    res = run(a.robots, a.seed, a.duration, Path(a.out), a.world_duration,
              [*sum((["--set", s] for s in a.set), []), *both], world_args=both,
              app=a.app.split() if a.app else None)
    print(res.pop("up_log")[-3000:])
    if a.app:
        print(res.pop("app_log")[-3000:])
    print(res.pop("emulate_log")[-2000:])
    print(json.dumps(res, indent=2))
    return 0 if res["up_exit"] == 0 and res.get("app_exit") in (None, 0) else 1


if __name__ == "__main__":
    raise SystemExit(main())
