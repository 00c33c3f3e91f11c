"""A tiled arena's closed loop (docs/tiles.md): its calibration in the simulated arena and its cores, to run in
one process in lockstep (swarmlight.inprocess.run) as `up --sim --tiles CxR` runs them as processes.

Calibration, per tile k, as on hardware and with nothing taken from the arena's internals:
- projector k: its ChArUco board shown alone, seen by camera k, fitted as `calibrate projector` fits one
  (camera k px -> projector k px);
- camera k to the floor: the tags camera k sees in its first frame against the arena's truth (the tape measure,
  as `calibrate arena --truth` does for one camera): camera k px, undistorted by the camera's known lens
  ([camera] calibration, as `calibrate camera` gives it), -> floor m. Both homographies are of undistorted px, so
  mosaic -> projector k through them is a pinhole's (a lens's distortion is no homography: docs/tiles.md).
The project service of tile k then maps the mosaic frame to its projector through both.
Orchestration layer: it builds the services' cores.
"""
from __future__ import annotations

import numpy as np

from . import calibration as cal
from . import tiles, topics
from .floor import FloorFrame, fit_homography
from .replaycheck import load_core
from .startup import live_board

TILE_CORES = ("capture", "detect", "project")


def arena_config(cfg: dict) -> dict:
    from services.arena.core import core_config
    return core_config(cal.embed_camera_calibration(cfg))


def calibrate(cfg: dict) -> dict:
    """Each tile's camera->projector and camera->floor homographies, and the floor, fitted in the simulated arena."""
    from services.arena.tiled import TiledArenaCore
    from services.detect.core import DetectCore, core_config as detect_cc
    from .frames import decode_frame
    arena = TiledArenaCore(arena_config(cfg))
    size = arena.proj_size
    board = live_board(cfg["camera"].get("dictionary") or "DICT_4X4_50")
    image = cal.make_board_image(board, size)
    first = dict(arena.initial())
    truth = first[topics.ARENA_TRUTH]
    tag_m = float(arena.tag_m)
    full = cal.embed_camera_calibration(cfg)
    K, dist = cal.camera_lens(full["camera"]) or (None, None)
    lens = FloorFrame(np.eye(3), (0, 0, 1, 1), K, dist)
    out = {"cam_to_proj": [], "cam_to_floor": [], "floor_m": [arena.floor_w, arena.floor_h], "rms_px": [],
           "tags": [], "camera_matrix": [], "dist_coeffs": []}
    for k in range(arena.grid.count):
        res = cal.find_projector_homography(arena.render_tile_view(k, k, image), board, size)
        inl = res.inliers
        out["cam_to_proj"].append(fit_homography(lens.undistorted(res.points_cam[inl]),
                                                 res.points_proj[inl]).tolist())
        out["rms_px"].append(float(res.rms_px))
        det = DetectCore(detect_cc(full))
        markers = det.detections(decode_frame(first[topics.tile(k, topics.ARENA_FRAME)]))["markers"]
        if len(markers) < 2:
            raise cal.CalibrationError(f"tile {k}: camera {k} sees {len(markers)} tag(s) in its first frame; its "
                                       f"floor fit needs at least 2 (more robots, or a smaller overlap)")
        frame = FloorFrame.from_truth(markers, truth, tag_m, K, dist)
        out["cam_to_floor"].append(frame.H.tolist())
        out["camera_matrix"].append(None if K is None else np.asarray(K).tolist())
        out["dist_coeffs"].append(None if dist is None else np.asarray(dist).ravel().tolist())
        out["tags"].append(len(markers))
    return out


def core_configs(cfg: dict, calib: dict) -> dict[str, tuple[str, dict]]:
    """Every core of the tiled loop: instance name -> (core name, config). Tile k's capture, detect and project
    run as `capture/k` ... under tile k's topics (tiles.Retopic, the map in their config: `rename`)."""
    from services.detect.core import core_config as detect_cc
    from services.fuse.core import core_config as fuse_cc
    from services.mission.core import core_config as mission_cc
    from services.project.core import core_config as project_cc
    from services.protocol.core import core_config as protocol_cc
    full = cal.embed_camera_calibration(cfg)
    n = len(calib["cam_to_floor"])
    fused = tiles.FUSED
    out: dict[str, tuple[str, dict]] = {"arena": ("arena", arena_config(cfg))}
    for k in range(n):
        out[f"capture/{k}"] = ("capture", {"encoding": "as_received", "jpeg_quality": 90,
                                           "rename": tiles.tile_rename(k, tiles.TILE_KEYS["capture"])})
        out[f"detect/{k}"] = ("detect", {**detect_cc(full), "rename": tiles.tile_rename(
            k, tiles.TILE_KEYS["detect"])})
        H = tiles.mosaic_to_projector(calib["cam_to_proj"][k], calib["cam_to_floor"][k])
        out[f"project/{k}"] = ("project", {**project_cc(full, H.tolist(), lockstep=True), "tile": k,
                                           "rename": tiles.tile_rename(k, tiles.TILE_KEYS["project"], fused)})
    out["fuse"] = ("fuse", fuse_cc(full, calib["cam_to_floor"], calib["floor_m"], tiles.lenses(calib)))
    out["mission"] = ("mission", {**mission_cc(full), "rename": dict(fused)})
    out["protocol"] = ("protocol", {**protocol_cc(full), "rename": dict(fused)})
    return out


def build_cores(configs: dict[str, tuple[str, dict]]) -> dict:
    return {inst: load_core(name, c) for inst, (name, c) in configs.items()}


def save_calibration(calib: dict, path) -> None:
    """The calibration as the services read it back ([tiles] calibration, swarmlight.tiles.read_calibration)."""
    import json
    with open(path, "w") as f:
        json.dump(calib, f)
