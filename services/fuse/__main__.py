"""`swarmlight service fuse`: a tiled arena's detections, every camera's, as one set of robots (docs/tiles.md).
It reads each tile camera's floor fit from [tiles] calibration (`swarmlight up --tiles CxR` makes it) and
publishes swarm/fuse/markers, which the protocol, the mission and every projector read."""
import sys

from swarmlight import tiles, topics
from swarmlight.loop import Stalls, run_core
from swarmlight.service import main, publish_config

from .core import FuseCore, core_config


def add_args(p) -> None:
    pass


def run(args, cfg, bus, stop) -> int:
    try:
        cal = tiles.read_calibration(cfg)
    except tiles.TileConfigError as e:
        print(f"fuse: {e}", file=sys.stderr, flush=True)
        return 2
    conf = core_config(cfg, cal["cam_to_floor"], cal["floor_m"], tiles.lenses(cal))
    core = FuseCore(conf)
    publish_config(bus, "fuse", conf)
    feeds = [tiles.instance(n, k) for k in range(len(core.H)) for n in ("capture", "detect")]   # a tile's detections
    stalls = Stalls(bus, topics.FUSE_STALL, feeds, core.stall_s)
    run_core(bus, core, stop, stalls, on_path=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("fuse"))
