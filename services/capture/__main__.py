"""`swarmlight service capture --source SRC`: camera frames onto the bus.

Sources: camera:N, video:PATH, images:GLOB (services/capture/sources.py), or `arena`: the frames the simulated
arena renders (swarm/arena/frame), passed on as the camera would (optionally as JPEG)."""
import sys

from swarmlight.service import main, publish_config, run_core

from .core import CaptureCore, encode_frame
from .sources import SourceError, SourceOptions, open_source


def add_args(p) -> None:
    p.add_argument("--source", default="arena", help="camera:N | video:PATH | images:GLOB | arena (default)")
    p.add_argument("--jpeg", type=int, metavar="QUALITY", help="send JPEG of this quality (1..100) instead of raw")
    p.add_argument("--mono", action="store_true", help="raw frames as mono8 instead of bgr8")
    p.add_argument("--loop", action="store_true", help="video/images: start again at the end")
    p.add_argument("--fps", type=float, help="pace video/images (default: the file's rate, or 30)")
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--exposure", type=float, help="camera exposure (driver units)")


def core_config(args) -> dict:
    return {"encoding": "jpeg" if args.jpeg else ("mono8" if args.mono else "bgr8"),
            "jpeg_quality": args.jpeg or 90}


def run(args, cfg, bus, stop) -> int:
    conf = core_config(args)
    if args.source == "arena":
        publish_config(bus, "capture", conf)
        run_core(bus, CaptureCore(conf), stop)
        return 0
    opts = SourceOptions(**{k: v for k, v in dict(loop=args.loop, fps=args.fps, width=args.width,
                                                      height=args.height, exposure=args.exposure).items()
                            if v is not None and k in SourceOptions.__dataclass_fields__})
    try:
        frames = open_source(args.source, opts)
    except SourceError as e:
        print(f"capture: {e}", file=sys.stderr)
        return 2
    bus.announce("capture")
    pub = bus.publisher("swarm/capture/frame")
    for index, (image, stamp_ns) in enumerate(frames):
        if stop:
            break
        pub.put(encode_frame(image, stamp_ns, index, conf["encoding"], conf["jpeg_quality"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main("capture"))
