"""The recordings folder `swarmlight up` loops ([record] keep_sessions, max_total_mb), and the summary it prints."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ... import config as configmod
from ...app.errors import NoArenaFrame
from ...app.frame import load_arena_frame
from ...summary import summarise


def prune_sessions(folder: Path, keep: int, max_total_mb: float, new: Path | None = None) -> list[tuple[Path, int]]:
    """Room for the session NEW being recorded in FOLDER ([record] in the config), once its start succeeded: the
    oldest other session-*.mcap (by modification time) are removed until at most KEEP - 1 remain, together at
    most MAX_TOTAL_MB (0: no such cap). NEW and everything else in the folder are left alone. Returns what was
    removed, (path, bytes), oldest first."""
    files = []
    for f in folder.glob("session-*.mcap"):
        if new is not None and f.resolve() == new.resolve():
            continue
        try:
            st = f.stat()
        except FileNotFoundError:       # removed meanwhile (another `up` pruning)
            continue
        files.append((st.st_mtime, f.name, f, st.st_size))
    files.sort()
    total, removed = sum(f[3] for f in files), []
    while files and ((keep > 0 and len(files) > keep - 1) or (max_total_mb > 0 and total > max_total_mb * 1e6)):
        _, _, f, size = files.pop(0)
        f.unlink(missing_ok=True)
        total -= size
        removed.append((f, size))
    return removed


def say_pruned(removed: list[tuple[Path, int]], rule: dict) -> None:
    if not removed:
        return
    names = [f.name for f, _ in removed]
    which = ", ".join(names) if len(names) <= 3 else f"{names[0]} .. {names[-1]}"
    print(f"up: removed the {len(removed)} oldest session(s) from {removed[0][0].parent} "
          f"({sum(n for _, n in removed) / 1e6:.1f} MB: {which}) to keep [record] keep_sessions="
          f"{rule['keep_sessions']}, max_total_mb={rule['max_total_mb']}", file=sys.stderr, flush=True)


def camera_clearance(cfg: dict) -> dict:
    """What the summary's clearance needs where there is no truth: the body radius of the arena's robot type and the
    arena frame's floor and mapping ([app] arena_frame, `swarmlight calibrate arena`); none without that file."""
    try:
        frame = load_arena_frame(configmod.resolve_path(cfg["app"]["arena_frame"]))
    except NoArenaFrame as e:
        print(f"up: the summary has no clearance by the camera: {e}", file=sys.stderr)
        return {}
    rt = cfg["robot_types"][cfg["arena"].get("robot_type", "swarmbot")]
    return {"radius_m": float(rt["body_radius"]) * float(rt["tag_size_m"]), "floor": frame.floor,
            "camera_poses": lambda m: {r: (p.x, p.y) for r, p in frame.poses(m).items()}}


def report_summary(path: str, msgs: list, refresh_hz: float, restarts: int, clearance: dict | None = None) -> None:
    """--summary PATH: the link's figures as JSON, and one line of them on stderr. CLEARANCE: camera_clearance's,
    where there is no truth."""
    s = summarise(msgs, refresh_hz, restarts, **(clearance or {}))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(s, indent=2) + "\n")
    t = s["total"]
    print(f"summary: {t['packets_sent']} packets, {t['packets_acked']} acked, {t['packets_failed']} failed, "
          f"{'no ground truth for' if t['commands_wrong'] is None else t['commands_wrong']} wrong commands, "
          f"median latency {t['latency_s']['median']} s"
          + (f" (to the yellow seen: {t['confirmed_latency_s']['median']} s)" if "confirmed_latency_s" in t else "")
          + f", {t['data_bps_aggregate']} data bps" + _clearance_line(t.get("clearance")) + f" -> {path}",
          file=sys.stderr)


def _clearance_line(c: dict | None) -> str:
    if not c:
        return ""
    d = c["least_robot_distance_m"]
    return (f"; least distance between robots {'-' if d is None else f'{d:.3f}'} m (diameter {c['diameter_m']:.3f})"
            + (f", {c['collisions']} collisions, {c['edge_violations']} edge violations" if c["source"] == "truth"
               else f", {c['collisions_seen']} collisions seen"))
