"""`swarmlight service capture --source SRC`: camera frames onto the bus.

Sources: camera:N, a stream URL (http://host:port/camera.mjpg), video:PATH, images:GLOB (services/capture/sources.py),
or `arena`: the frames the simulated arena renders (swarm/arena/frame), passed on as the camera would (optionally
as JPEG). Default: [capture] source. A camera or stream that does not open is a named error (exit 2) before the
service is announced; one lost mid-run is reconnected with back-off, shown on swarm/telemetry/capture
(counters.source_connected 0 while it is away, counters.source_lost, counters.reconnects)."""
import sys

from swarmlight import logs
from swarmlight.frames import AS_RECEIVED
from swarmlight.loop import run_core
from swarmlight.priority import PATH_PRIORITY, raise_priority
from swarmlight.service import main, publish_config
from swarmlight.tiles import as_tile

from .core import CaptureCore, core_config
from .grabber import Grabber
from .sources import SourceError, SourceState, open_source, source_options


def add_args(p) -> None:
    p.add_argument("--source", help="camera:N | http://host:port/camera.mjpg | video:PATH | images:GLOB | arena "
                                    "(default: [capture] source)")
    p.add_argument("--jpeg", type=int, metavar="QUALITY", help="send JPEG of this quality (1..100) instead of raw")
    p.add_argument("--mono", action="store_true", help="raw frames as mono8 instead of bgr8")
    p.add_argument("--loop", action="store_true", help="video/images: start again at the end")
    p.add_argument("--fps", type=float, help="camera: the rate asked for; video/images: their pace ([camera] fps)")
    p.add_argument("--width", type=int, help="camera: the width asked for ([camera] width)")
    p.add_argument("--height", type=int, help="camera: the height asked for ([camera] height)")
    p.add_argument("--exposure", type=float, help="camera exposure (driver units; [capture] exposure)")
    p.add_argument("--tile", type=int, metavar="K", help="a tiled arena's camera K: swarm/tile/K/... (docs/tiles.md)")


def run(args, cfg, bus, stop) -> int:
    source = args.source or (cfg.get("capture") or {}).get("source") or "arena"
    conf = core_config(cfg, args.jpeg, args.mono, source)
    if source == "arena":
        core, conf = as_tile(CaptureCore, conf, args.tile)
        publish_config(bus, core.name, conf)
        if not bus.config.lossless:      # real time: a frame is worth nothing once a newer one is here
            raise_priority()
        run_core(bus, core, stop, latest_only=() if bus.config.lossless else (core.inputs[0],))
        return 0
    opts, state = source_options(cfg, args, conf["encoding"] == AS_RECEIVED), SourceState()
    try:
        frames = open_source(source, opts, wait=stop.wait, state=state)
        # a camera: real time, cheap, part of the loop's latency: ahead of the machine where allowed
        logs.get("capture").info("at %s", raise_priority(deadline=True, fifo_priority=PATH_PRIORITY, all_threads=True))
        publish_config(bus, "capture", {**conf, "width": state.width, "height": state.height, "fps": state.fps,
                                        "requested": dict(vars(opts))})
        run_core(bus, CaptureCore(conf), stop, Grabber(frames, state))
    except SourceError as e:
        print(f"capture: {e}", file=sys.stderr, flush=True)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main("capture"))
