"""`swarmlight service detect`: camera frames -> detections. The heaviest stage: frames it cannot keep up
with are skipped, newest first, and counted (never in lockstep, where every frame is needed).

`--worker K/N`: one of N workers sharing the frames, taking those with frame_index % N == K (its tracking is
deterministic for that ordered subsequence); every worker publishes on swarm/detect/markers, where downstream
joins detections by their stamp. The frames of the other workers are dropped as they arrive, before the
service's inbox, so a worker that falls behind skips only its own frames (newest kept)."""
from swarmlight.bus import Inbox
from swarmlight.calibration import embed_camera_calibration
from swarmlight.loop import run_core
from swarmlight.priority import raise_priority
from swarmlight.service import main, publish_config
from swarmlight.tiles import as_tile

from .core import DetectCore, core_config


def add_args(p) -> None:
    p.add_argument("--calib", help="camera calibration file (default: [camera] calibration in the config)")
    p.add_argument("--dict", dest="dictionary", help="ArUco dictionary, e.g. DICT_4X4_50")
    p.add_argument("--worker", metavar="K/N", help="worker K of N sharing the frames (frame_index %% N == K)")
    p.add_argument("--tile", type=int, metavar="K", help="a tiled arena's camera K: swarm/tile/K/... (docs/tiles.md)")


class WorkerBus:
    """The bus as run_core sees it, but its inbox takes only this worker's frames (core.takes)."""

    def __init__(self, bus, core: DetectCore):
        self._bus, self._core = bus, core

    def inbox(self, keyexprs, latest_only=()):
        box = Inbox(latest_only)

        def push(topic: str, msg: dict) -> None:
            if self._core.takes(msg):
                box.push(topic, msg)
        for k in keyexprs:
            self._bus.subscribe(k, push)
        return box

    def __getattr__(self, name):
        return getattr(self._bus, name)


def run(args, cfg, bus, stop) -> int:
    if args.calib:          # a calibration file of its own, read here into the config the core gets
        cfg = dict(cfg, camera=dict(cfg.get("camera", {}), calibration=args.calib, intrinsics=None))
    conf = core_config(embed_camera_calibration(cfg), args.dictionary, args.worker)
    core, conf = as_tile(DetectCore, conf, args.tile)
    publish_config(bus, core.name, conf)
    latest = () if bus.config.lossless else (core.inputs[0],)
    if latest:               # real time: part of the loop's latency
        # a fair share at the real-time nice, not SCHED_FIFO (why: docs/realtime.md)
        raise_priority()
    run_core(WorkerBus(bus, core) if core.workers > 1 else bus, core, stop, latest_only=latest, on_path=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("detect"))
