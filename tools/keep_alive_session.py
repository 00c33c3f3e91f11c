"""The charging workflow measured: `swarmlight up --sim` (the default mission, batteries on every robot) with the
keep-alive policy (swarmlight/app/keep_alive.py) on the Swarm API beside it, over the real bus; then figures
from the recording's ground truth: per robot the time working, red (low battery), charging and flat, and
whether every robot that turned red was charged and returned to its task (a mission command executed after it
was green again).

    .venv/bin/python tools/keep_alive_session.py --robots 16 --duration 1800 --out out/keep_alive \
        --set arena.battery_capacity_mah=2 ...

Prints the figures as JSON (and writes them to OUT/figures.json beside the recording).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from swarmlight.app.keep_alive import figures  # noqa: E402
from swarmlight.procs import free_port  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=16)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--duration", type=float, default=1800.0, help="simulated seconds")
    p.add_argument("--out", default="out/keep_alive")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--figures-only", metavar="REC.mcap", help="only compute the figures of a recording")
    a = p.parse_args(argv)
    if a.figures_only:
        print(json.dumps(figures(a.figures_only), indent=1))
        return 0
    from swarmlight import Swarm, scenes
    from swarmlight.app import keep_alive
    scene, scene_sets = scenes.scene_for(a.robots)     # what `up --robots N` runs: the Swarm reads the same
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec = out / "session.mcap"
    cmd = [sys.executable, "-m", "swarmlight.cli", "up", "--robots", str(a.robots), "--seed", str(a.seed),
           "--duration", str(a.duration), "--listen", ep, "--record", str(rec), "--summary", str(out / "summary.json"),
           "--logs", str(out / "logs"), "--no-view", *sum((["--set", s] for s in a.set), [])]
    t0 = time.monotonic()
    up = subprocess.Popen(cmd, cwd=ROOT, stdout=open(out / "up.log", "w"), stderr=subprocess.STDOUT)
    stop = threading.Event()
    result: dict = {}
    try:
        with Swarm(ep, config=scene, sets=[*scene_sets, *a.set], wait_s=600.0, stale_s=300.0) as swarm:
            th = threading.Thread(target=lambda: result.update(policy=keep_alive.run(swarm, stop=stop)))
            th.start()
            up.wait()
            stop.set()
            th.join(30)
    finally:
        if up.poll() is None:
            up.terminate()
            up.wait(30)
    wall = time.monotonic() - t0
    pol = result.get("policy")
    fig = figures(str(rec), pol.log if pol else None)
    fig.update({"wall_s": round(wall, 1), "up_returncode": up.returncode, "command": " ".join(sys.argv)})
    (out / "figures.json").write_text(json.dumps(fig, indent=1))
    print(json.dumps({k: v for k, v in fig.items() if k not in ("per_robot", "policy_log")}, indent=1))
    return 0 if up.returncode == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
