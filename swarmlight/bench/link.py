"""The link, from lockstep simulations (swarmlight/inprocess.py: every core in one process, the arena standing
in for camera, projector and robots): per-robot raw and data bit rate, full-message latency and the swarm's
aggregate data rate for 1..256 robots (swarmlight/summary.py), and the swarm size at which the swarm beats a
9600 bps serial link (the paper's estimate: 160 robots at 40 bps each, theory).

Saturated: mission.follow_motion = false and mission.exchange_s = SATURATED_EXCHANGE_S (a command to every robot
every 0.25 s, whatever it does: faster than the link takes them, so a robot always has one waiting and the figure
is the link's own rate, not the mission's pace); the command line can set either itself. Each row gives the
session's aggregate data rate and the steady one, without the start-up and the end (swarmlight/summary.py,
data_bps_steady).
Limits: the figures are what the whole closed loop (arena model, detection, protocol, mission) delivers in
simulated time; the wall time a simulated second costs is reported beside them.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from swarmlight import config as configmod, scenes
from swarmlight.link import DEFAULT_LAYOUT, get_layout
from swarmlight.inprocess import build_cores, core_configs, run as run_loop
from swarmlight.summary import summarise

SERIAL_BPS = 9600.0
# 8 data bits of a 13-slot packet (seq and ACK included) at 60 Hz: 36.9
THEORY_BPS = round(get_layout(DEFAULT_LAYOUT).data_bits * 60.0 / get_layout(DEFAULT_LAYOUT).slots, 3)
# a packet's exchange takes ~0.3 s (docs/benchmarks.md): at 0.25 s a robot's queue (32) grows by ~1 a second, so
# it never runs dry and never fills within a bench session (at 0.35 s the mission's pace was the limit)
SATURATED_EXCHANGE_S = 0.25


def camera_for(robots: int) -> tuple[int, int]:
    path, sets = scenes.scene_for(robots)
    cam = configmod.load(path, sets)["camera"]
    return int(cam["width"]), int(cam["height"])


def session(cfg_sets: list[str], robots: int, seconds: float, keep: bool = False) -> tuple[dict, list | None, float]:
    from swarmlight.startup import calibrate_sim_projector
    path, sets = scenes.scene_for(robots)      # the scene `up --robots N` runs (swarmlight/scenes.py)
    cfg = configmod.load(path, [*sets, f"arena.robots={robots}", *cfg_sets])
    with tempfile.TemporaryDirectory() as tmp:
        cal = calibrate_sim_projector(cfg, Path(tmp) / "projector.json")
    cores = build_cores(core_configs(cfg, cal["homography_cam_to_proj"]))
    t0 = time.perf_counter()
    msgs = list(run_loop(cores, seconds))
    wall = time.perf_counter() - t0
    return summarise(msgs, float(cfg["projector"]["refresh_hz"])), (msgs if keep else None), wall


def run(cfg_sets: list[str], sizes=(1, 8, 64, 256), seconds=None) -> dict:
    """The link saturated: the mission sends every robot a command every exchange_s whatever it does
    (mission.follow_motion = false) unless the command line sets mission.follow_motion itself."""
    if not any(s.startswith("mission.follow_motion") for s in cfg_sets):
        cfg_sets = ["mission.follow_motion=false", *cfg_sets]
    if not any(s.startswith("mission.exchange_s") for s in cfg_sets):
        cfg_sets = [f"mission.exchange_s={SATURATED_EXCHANGE_S}", *cfg_sets]
    rows = []
    for n in sizes:
        secs = (seconds or {1: 10.0, 8: 10.0, 64: 6.0, 256: 4.0}).get(n, 4.0) if isinstance(seconds or {}, dict) \
            else float(seconds)
        s, _, wall = session(cfg_sets, n, secs)
        t = s["total"]
        per_robot = t["data_bps_aggregate"] / n if n else 0.0
        rows.append({"robots": n, "seconds": secs, "camera": list(camera_for(n)), "robots_seen": t["robots"],
                     "raw_bps_per_robot": t["raw_bps_per_robot"], "data_bps_per_robot": round(per_robot, 3),
                     "data_bps_aggregate": t["data_bps_aggregate"],
                     "theory_bps_aggregate": THEORY_BPS * n,
                     "fraction_of_theory": round(t["data_bps_aggregate"] / (THEORY_BPS * n), 4),
                     "data_bps_steady": t["data_bps_steady"],
                     "steady_fraction_of_theory": None if t["data_bps_steady"] is None else
                     round(t["data_bps_steady"] / (THEORY_BPS * n), 4),
                     "latency_s": t["latency_s"], "packets_sent": t["packets_sent"],
                     "packets_acked": t["packets_acked"], "packets_failed": t["packets_failed"],
                     "commands_wrong": t["commands_wrong"], "wall_s": round(wall, 2),
                     "wall_per_sim_s": round(wall / secs, 2)})
    best = max((r["data_bps_per_robot"] for r in rows if r["robots"] >= 8), default=0.0)
    return {"rows": rows, "serial_bps": SERIAL_BPS, "saturated": "mission.follow_motion=false" in cfg_sets,
            "beats_serial_at_theory": math.ceil(SERIAL_BPS / THEORY_BPS),
            "beats_serial_at_measured": math.ceil(SERIAL_BPS / best) if best else None,
            "paper_estimate": 160}


def print_table(link: dict) -> None:
    print("\nLink (lockstep simulation): per robot raw / data bps, latency, swarm aggregate")
    print(f"{'robots':>6} {'seen':>5} {'raw bps':>8} {'data bps':>9} {'aggregate':>10} {'of 40N':>7} "
          f"{'steady':>8} {'of 40N':>7} {'lat med s':>9} {'lat p95 s':>9} {'sent':>5} {'acked':>5} {'failed':>6} "
          f"{'wrong':>5} {'wall/sim s':>10}")
    for r in link["rows"]:
        lat = r["latency_s"]

        def f(v):
            return f"{v:9.3f}" if v is not None else f"{'-':>9}"
        st, sf = r["data_bps_steady"], r["steady_fraction_of_theory"]
        print(f"{r['robots']:6d} {r['robots_seen']:5d} {r['raw_bps_per_robot']:8.2f} {r['data_bps_per_robot']:9.2f} "
              f"{r['data_bps_aggregate']:10.1f} {r['fraction_of_theory']:7.2%} "
              + (f"{st:8.1f} {sf:7.2%} " if st is not None else f"{'-':>8} {'-':>7} ")
              + f"{f(lat['median'])} {f(lat['p95'])} {r['packets_sent']:5d} {r['packets_acked']:5d} "
              f"{r['packets_failed']:6d} {r['commands_wrong']:5d} {r['wall_per_sim_s']:10.2f}")
    print(f"beats a {link['serial_bps']:.0f} bps serial link at {link['beats_serial_at_theory']} robots in theory "
          f"(paper: {link['paper_estimate']}), at {link['beats_serial_at_measured']} robots at the measured rate")
