"""The live view's shell: its subscriptions, the web server and, with --foxglove, Foxglove's WebSocket server,
around the pure ViewCore."""
from __future__ import annotations

import asyncio
import socket
import sys
import threading

from swarmlight import tiles, topics
from swarmlight.floor import read_arena_frame
from swarmlight.frames import decode_frame
from swarmlight.mosaic import Mosaic
from swarmlight.tiles import Join

from .core import DETECTIONS, FRAME, ViewCore
from .frames import Frames
from .server import ViewServer


HELD = 4


def tiled_mosaic(cfg: dict) -> Mosaic | None:
    """A tiled arena's picture ([tiles] layout and calibration, docs/tiles.md); None: one camera."""
    lay = tiles.layout_of(cfg)
    if lay is None:
        return None
    cal = tiles.read_calibration(cfg)
    grid = tiles.Grid(lay[0], lay[1], *map(float, cal["floor_m"]), float(tiles.section(cfg)["overlap_m"]))
    return Mosaic(grid, cal["cam_to_floor"], lenses=tiles.lenses(cal))


def serve(args, cfg, bus, stop, token: str | None) -> int:
    """The page (and with --foxglove, Foxglove's server) until `stop`; the camera frames and detections subscribed
    only while someone watches."""
    core = ViewCore({"link": cfg.get("link", {}), "arena": cfg.get("arena", {}),
                     "robot_types": cfg.get("robot_types", {}), "view": {"arena_frame": read_arena_frame(cfg)}})
    lock = threading.Lock()
    frames = Frames()
    watched: list = []                 # the subscriptions a picture needs, held while someone watches
    try:
        mosaic = tiled_mosaic(cfg)
    except tiles.TileConfigError as e:
        print(f"view: {e}", file=sys.stderr, flush=True)
        return 2
    # a tiled arena: every tile's camera frames as one picture, fuse's detections (mosaic px) scaled onto it
    detections = DETECTIONS if mosaic is None else topics.FUSE_MARKERS
    # a picture once every tile's frame of a stamp is in, or HELD stamps later with what came (a tile host died)
    collector = None if mosaic is None else Join(mosaic.grid.count, held=HELD)
    collecting = threading.Lock()

    def tile_frame(k: int, msg: dict) -> None:
        with collecting:
            done = collector.add(k, msg["stamp_ns"], msg)
        if done:                       # the newest, composed once, when a page or Foxglove asks for the picture
            stamp, parts = done[-1]
            frames.frame({"stamp_ns": stamp, "width": mosaic.size[0], "height": mosaic.size[1],
                          "render": lambda: mosaic.compose({k: decode_frame(m) for k, m in parts.items()})})

    def watch(on: bool) -> None:
        """Camera frames and detections only while a page (or, with --foxglove, the Foxglove server) shows them."""
        if on and not watched:
            if mosaic is None:
                watched.append(bus.subscribe(FRAME, lambda t, m: frames.frame(m)))
            else:
                for k in range(mosaic.grid.count):
                    watched.append(bus.subscribe(topics.tile(k, FRAME), lambda t, m, k=k: tile_frame(k, m)))
            watched.append(bus.subscribe(detections, on_message))
        elif not on:
            while watched:
                bus.unsubscribe(watched.pop())

    server = ViewServer(core, lock, frames, bus.put, token, watch if not args.foxglove else lambda on: None)
    fox = None
    if args.foxglove:
        from .foxglove_live import FoxgloveLive
        try:
            fox = FoxgloveLive(args.host, args.foxglove_port, frames, core, lock)
        except RuntimeError as e:          # foxglove-sdk's bind error (the port taken): named, not a traceback
            print(f"view: cannot serve Foxglove on {args.host}:{args.foxglove_port}: {e}", file=sys.stderr)
            return 1
    frames.on_new = server.notify if fox is None else (lambda: (server.notify(), fox.picture()))

    def on_message(topic: str, msg: dict) -> None:
        topic = DETECTIONS if topic == detections else topic
        with lock:
            core.step(topic, msg)
            overlay = core.overlay() if topic == DETECTIONS else None
        if overlay is not None:
            frames.detections(msg["stamp_ns"], overlay if mosaic is None else mosaic.overlay(overlay))
        if fox is not None:
            fox.message(topic, msg)

    for topic in core.inputs:
        if topic != DETECTIONS:
            bus.subscribe(topic, on_message)
    if fox is not None:
        watch(True)

    def ready(url: str) -> None:
        bus.announce("view")
        print(f"view: {url}" + (f"?token={token}" if token else ""), file=sys.stderr, flush=True)
        if fox is not None:
            print(f"view: foxglove ws://{args.host}:{fox.server.port}/", file=sys.stderr, flush=True)

    try:
        sock = socket.socket(fileno=args.listen_fd) if args.listen_fd is not None else None
        asyncio.run(server.serve(args.host, args.port, lambda: bool(stop), ready, sock))
    except OSError as e:
        print(f"view: cannot serve on {args.host}:{args.port}: {e}", file=sys.stderr)
        return 1
    finally:
        if fox is not None:
            fox.stop()
    print(f"view: stopped ({frames.received} camera frames in, {frames.seq} pictures, {server.sent_pictures} sent, "
          f"{frames.encoded} encoded in {frames.encode_s:.2f} CPU s, {server.bad_requests} bad requests refused)",
          file=sys.stderr, flush=True)
    return 0
