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
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from swarmlight import recording  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def figures(path: str, policy_log: list | None = None) -> dict:
    """Per-robot time in each battery status (truth), red episodes and whether each was charged and returned."""
    prev_t, seconds, per = None, 0.0, {}
    executed: dict[int, list[int]] = {}
    for m in recording.read(path):
        if m.topic != "swarm/arena/truth":
            continue
        t = m.message()
        for e in t["events"]:
            if e["kind"] == "executed":
                executed.setdefault(e["robot"], []).append(e["t_ns"])
        dt = 0.0 if prev_t is None else (t["sim_time_ns"] - prev_t) / 1e9
        prev_t = t["sim_time_ns"]
        seconds += dt
        for r in t["robots"]:
            p = per.setdefault(r["id"], {"s": {"idle": 0.0, "low_battery": 0.0, "charging": 0.0, "flat": 0.0},
                                         "episodes": [], "state": None, "min_soc": 1.0})
            st = r["battery_status"]
            p["s"][st] += dt
            p["min_soc"] = min(p["min_soc"], r["soc"])
            if st == "low_battery" and p["state"] != "low_battery" and not (p["episodes"] and
                                                                               p["episodes"][-1]["open"]):
                p["episodes"].append({"red_ns": t["sim_time_ns"], "charging_ns": None, "green_ns": None,
                                      "open": True})
            ep = p["episodes"][-1] if p["episodes"] else None
            if ep and ep["open"]:
                if st == "charging" and ep["charging_ns"] is None:
                    ep["charging_ns"] = t["sim_time_ns"]
                if st == "idle" and ep["charging_ns"] is not None:
                    ep["green_ns"], ep["open"] = t["sim_time_ns"], False
            p["state"] = st
    robots, red_total, charged, returned = {}, 0, 0, 0
    for rid, p in sorted(per.items()):
        eps = []
        for ep in p["episodes"]:
            back = ep["green_ns"] is not None and any(t > ep["green_ns"] for t in executed.get(rid, []))
            red_total += 1
            charged += ep["green_ns"] is not None
            returned += back
            eps.append({"red_s": round(ep["red_ns"] / 1e9, 1),
                        "to_charging_s": None if ep["charging_ns"] is None else
                        round((ep["charging_ns"] - ep["red_ns"]) / 1e9, 1),
                        "charging_s": None if ep["green_ns"] is None else
                        round((ep["green_ns"] - ep["charging_ns"]) / 1e9, 1), "returned": back})
        robots[rid] = {"working_s": round(p["s"]["idle"], 1), "red_s": round(p["s"]["low_battery"], 1),
                       "charging_s": round(p["s"]["charging"], 1), "flat_s": round(p["s"]["flat"], 1),
                       "min_soc": round(p["min_soc"], 4), "episodes": eps}
    tot = {k: round(sum(r[k] for r in robots.values()), 1) for k in ("working_s", "red_s", "charging_s", "flat_s")}
    return {"seconds": round(seconds, 1), "robots": len(robots), "red_episodes": red_total, "charged": charged,
            "returned": returned, "robots_flat": sum(r["flat_s"] > 0 for r in robots.values()), "total": tot,
            "per_robot": robots, "policy_log": policy_log}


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
    from swarmlight import Swarm
    from swarmlight.app import keep_alive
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
        with Swarm(ep, sets=a.set, wait_s=300.0) as swarm:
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
