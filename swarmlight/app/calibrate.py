"""`swarmlight calibrate arena`: the floor calibration of the arena frame, from a running system.

On hardware: put tags at known floor positions (a reference file: {"tags": {"ID": [x, y]}, "floor_m": [w, h]},
metres from a corner of the floor, x along one edge and y along the other, counter-clockwise), then run it: the
tags are found in --frames camera frames and the fit is saved (calibration/arena.json, [app] arena_frame) for
`Swarm` to reuse. On the simulated arena (--truth): the arena's ground truth stands for the tape measure.
"""
from __future__ import annotations

import sys
import time

from swarmlight import config as configmod, tiles
from swarmlight.bus import Bus, bus_config_from_args

from .errors import NoArenaFrame
from .frame import fit_arena_frame, load_reference, pairs_from_reference, pairs_from_truth
from .swarm import camera_intrinsics
from .. import topics


def run_arena(a) -> int:
    cfg = configmod.load(a.config, a.set)
    if tiles.layout_of(cfg):
        return run_tiles(a, cfg)
    out = a.output or configmod.resolve_path(str(cfg.get("app", {}).get("arena_frame") or "calibration/arena.json"))
    ref, floor = (None, None) if a.truth else load_reference(a.reference)
    dets: dict[int, dict] = {}
    truths: dict[int, dict] = {}
    with Bus(bus_config_from_args(a), "calibrate") as bus:
        bus.subscribe(topics.DETECT_MARKERS, lambda t, m: dets.__setitem__(m["stamp_ns"], m))
        if a.truth:
            bus.subscribe(topics.ARENA_TRUTH, lambda t, m: truths.__setitem__(m["stamp_ns"], m))
        deadline = time.monotonic() + a.wait
        while time.monotonic() < deadline:
            have = len(set(dets) & set(truths)) if a.truth else len(dets)
            if have >= a.frames:
                break
            time.sleep(0.05)
    if a.truth:
        pairs, floor = pairs_from_truth(dets, truths)
        if floor is None:
            raise NoArenaFrame("no swarm/arena/truth with floor_m on the bus: --truth is for the simulated arena")
    else:
        pairs = pairs_from_reference(sorted(dets.values(), key=lambda d: d["stamp_ns"])[-a.frames:], ref)
        if a.floor:
            floor = tuple(a.floor)
        if floor is None:
            raise NoArenaFrame("the floor's size is needed: give --floor W H or floor_m in the reference file")
    if not dets:
        print(f"calibrate arena: no detections (swarm/detect/markers) within {a.wait:.0f} s", file=sys.stderr)
        return 2
    frame = fit_arena_frame(pairs, *camera_intrinsics(cfg), floor=(0.0, 0.0, *floor),
                            source="the arena's ground truth" if a.truth else f"reference tags ({a.reference})")
    frame.save(out)
    print(f"arena frame: {frame.points} reference points, RMS {frame.rms_m * 1000:.2f} mm, floor "
          f"{floor[0]:.3f} x {floor[1]:.3f} m -> {out}")
    return 0


def run_tiles(a, cfg: dict) -> int:
    """A tiled arena ([tiles] layout): every tile camera's detections (swarm/tile/K/detect/markers) for --frames
    frames each, all fitted at once through the seams (swarmlight/app/tileframe.py), written to [tiles]
    calibration (or -o) with the projectors' fits already there kept."""
    import json
    from pathlib import Path

    from .tileframe import fit_tiles
    n = tiles.Grid(*tiles.layout_of(cfg), 1.0, 1.0, 0.0).count
    out = a.output or configmod.resolve_path(str(tiles.section(cfg).get("calibration") or "calibration/tiles.json"))
    if a.truth:
        raise NoArenaFrame("calibrate arena --tiles: give --reference (where some tags lie); with --truth the "
                           "simulated tiled arena is fitted by `up --tiles` itself")
    ref, floor = load_reference(a.reference)
    floor = tuple(a.floor) if a.floor else floor
    if floor is None:
        raise NoArenaFrame("the floor's size is needed: give --floor W H or floor_m in the reference file")
    dets: list[dict[int, dict]] = [{} for _ in range(n)]
    with Bus(bus_config_from_args(a), "calibrate") as bus:
        for k in range(n):
            bus.subscribe(topics.tile(k, topics.DETECT_MARKERS),
                          lambda t, m, k=k: dets[k].__setitem__(m["stamp_ns"], m))
        deadline = time.monotonic() + a.wait
        while time.monotonic() < deadline and min(len(d) for d in dets) < a.frames:
            time.sleep(0.05)
    short = [k for k in range(n) if not dets[k]]
    if short:
        print(f"calibrate arena: no detections from tile camera(s) {short} (swarm/tile/K/detect/markers) within "
              f"{a.wait:.0f} s", file=sys.stderr)
        return 2
    fit = fit_tiles([sorted(d.values(), key=lambda m: m["stamp_ns"])[-a.frames:] for d in dets], ref,
                    *camera_intrinsics(cfg), floor)
    base = json.loads(Path(out).read_text()) if Path(out).exists() else {}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(fit.calibration(base), indent=1))
    for k, f in enumerate(fit.frames):
        print(f"tile {k}: {f.points} reference points ({fit.via[k]}), RMS {f.rms_m * 1000:.2f} mm")
    for pair, s in fit.seams.items():
        print(f"seam {pair}: {s['tags']} tags seen by both, {s['median_mm']:.2f} mm apart (median), "
              f"{s['max_mm']:.2f} at most")
    print(f"-> {out}")
    return 0
