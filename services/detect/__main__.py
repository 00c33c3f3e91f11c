"""`swarmlight service detect`: camera frames -> detections. The heaviest stage: frames it cannot keep up
with are skipped, newest first, and counted (never in lockstep, where every frame is needed)."""
from swarmlight.calibration import embed_camera_calibration
from swarmlight.service import main, publish_config, run_core

from .core import DetectCore


def add_args(p) -> None:
    p.add_argument("--calib", help="camera calibration file (default: [camera] calibration in the config)")
    p.add_argument("--dict", dest="dictionary", help="ArUco dictionary, e.g. DICT_4X4_50")


def core_config(cfg: dict, args=None) -> dict:
    cfg = dict(cfg)
    if args is not None and args.calib:
        cfg["camera"] = dict(cfg.get("camera", {}), calibration=args.calib, intrinsics=None)
    if args is not None and args.dictionary:
        cfg["detect"] = dict(cfg.get("detect", {}), dictionary=args.dictionary)
    full = embed_camera_calibration(cfg)
    return {k: full.get(k, {}) for k in ("camera", "detect", "robot_types")}


def run(args, cfg, bus, stop) -> int:
    conf = core_config(cfg, args)
    core = DetectCore(conf)
    publish_config(bus, "detect", conf)
    latest = () if bus.config.lossless else ("swarm/capture/frame",)
    run_core(bus, core, stop, latest_only=latest)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("detect"))
