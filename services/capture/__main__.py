"""`swarmlight service capture --source SRC`: camera frames onto the bus.

Sources: camera:N, a stream URL (http://host:port/camera.mjpg), video:PATH, images:GLOB (services/capture/sources.py),
or `arena`: the frames the simulated arena renders (swarm/arena/frame), passed on as the camera would (optionally
as JPEG). Default: [capture] source. A camera or stream that does not open is a named error (exit 2) before the
service is announced; one lost mid-run is reconnected with back-off, shown on swarm/telemetry/capture
(counters.source_connected 0 while it is away, counters.source_lost, counters.reconnects)."""
import sys
import time

from swarmlight.frames import AS_RECEIVED, encode_frame, jpeg_frame
from swarmlight.service import PATH_PRIORITY, main, publish_config, raise_priority, run_core
from swarmlight import topics

from .core import CaptureCore
from .sources import SourceError, SourceState, encoded_packet, open_source, options_from_config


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


def core_config(args, cfg: dict | None = None) -> dict:
    cap = (cfg or {}).get("capture") or {}
    encoding = "jpeg" if args.jpeg else ("mono8" if args.mono else cap.get("encoding", "bgr8"))
    return {"encoding": encoding, "jpeg_quality": args.jpeg or int(cap.get("jpeg_quality", 90)),
            "jpeg_colour": cap.get("jpeg_colour", "bgr8")}


def source_options(args, cfg: dict):
    opts = options_from_config(cfg)
    for k in ("fps", "width", "height", "exposure"):
        if getattr(args, k) is not None:
            setattr(opts, k, getattr(args, k))
    opts.loop = opts.loop or args.loop
    return opts


def run(args, cfg, bus, stop) -> int:
    conf = core_config(args, cfg)
    source = args.source or (cfg.get("capture") or {}).get("source") or "arena"
    if source == "arena":
        if not (args.jpeg or args.mono):
            conf["encoding"] = AS_RECEIVED       # the arena's JPEG (or raw) frames passed on as they come
        publish_config(bus, "capture", {**conf, "source": "arena"})
        # real time: a frame is worth nothing once a newer one is here (lockstep: every frame, in order)
        if not bus.config.lossless:
            raise_priority()
        run_core(bus, CaptureCore(conf), stop, latest_only=() if bus.config.lossless else (topics.ARENA_FRAME,))
        return 0
    opts = source_options(args, cfg)
    # as received (the default): a stream's JPEGs are passed on as it sent them, never decoded and encoded again;
    # frames that come as pixels (a camera, a file) go as bgr8
    opts.encoded = conf["encoding"] == AS_RECEIVED
    pixels = "bgr8" if conf["encoding"] == AS_RECEIVED else conf["encoding"]
    state = SourceState()
    try:
        frames = open_source(source, opts, wait=stop.wait, state=state)
    except SourceError as e:
        print(f"capture: {e}", file=sys.stderr, flush=True)
        return 2
    # a camera: real time, cheap, part of the loop's latency: ahead of the machine where allowed
    print(f"[capture] at {raise_priority(deadline=True, fifo_priority=PATH_PRIORITY, all_threads=True)}",
          file=sys.stderr, flush=True)
    publish_config(bus, "capture", {**conf, "source": source, "width": state.width, "height": state.height,
                                    "fps": state.fps, "requested": {k: v for k, v in vars(opts).items()}})
    bus.announce("capture")
    pub = bus.publisher(topics.CAPTURE_FRAME)
    index, last_tel = 0, 0.0
    try:
        for item in frames:
            if stop:
                break
            if item is not None:
                image, stamp_ns = item
                msg = jpeg_frame(image, stamp_ns, index) if encoded_packet(image) else None
                pub.put(msg or encode_frame(image, stamp_ns, index, pixels, conf["jpeg_quality"], conf["jpeg_colour"]))
                index += 1
            if time.monotonic() - last_tel >= (1.0 if state.connected else 0.25):
                last_tel = time.monotonic()
                bus.put(topics.telemetry("capture"), {
                    "stamp_ns": time.time_ns(), "ref_stamp_ns": None, "times_ms": {},
                    "counters": {"frames": index, "source_connected": int(state.connected),
                                 "source_lost": state.lost, "reconnects": state.reconnects}})
    except SourceError as e:
        print(f"capture: {e}", file=sys.stderr, flush=True)
        return 2
    finally:
        frames.close()       # the device released before exit (sources.NewestOnly.close)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("capture"))
