"""`swarmlight view` (= `swarmlight service view`): the live view, a bus subscriber serving one web page.

It follows the bus (a live system and a `replay` alike) and publishes only command requests, the ones sent from
the page. It listens on 127.0.0.1 unless --host says otherwise; on another host, or started by `up --secure`,
the page and its API need a token (--token or SWARM_VIEW_TOKEN, or one is made and printed). With --foxglove the same
data goes out over foxglove-sdk's WebSocket server too.
"""
from __future__ import annotations

import asyncio
import os
import secrets
import socket
import sys
import threading

from swarmlight.service import main

LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
DEFAULT_PORT = 8080
FOXGLOVE_PORT = 8765


def add_args(p) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to serve the page on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="the page's port")
    p.add_argument("--listen-fd", type=int, help="serve on this socket, already bound to --port (`up` binds it and "
                   "hands it over, so no other process can take the port in between)")
    p.add_argument("--token", default=os.environ.get("SWARM_VIEW_TOKEN"),
                   help="the page and API need this token (by default none on 127.0.0.1, else one is made and "
                        "printed; `up --secure` sets one, by the environment variable SWARM_VIEW_TOKEN)")
    p.add_argument("--foxglove", action="store_true", help="serve the same data over Foxglove's WebSocket protocol")
    p.add_argument("--foxglove-port", type=int, default=FOXGLOVE_PORT, help="with --foxglove: its WebSocket port")


def token_for(host: str, token: str | None) -> str | None:
    """The token the API needs: the given one; a new one when the page is served beyond this machine."""
    if token:
        return token
    return None if host in LOCAL_HOSTS else secrets.token_urlsafe(18)


def run(args, cfg, bus, stop) -> int:
    from .core import DETECTIONS, FRAME, ViewCore      # here, not above: `swarmlight --help` needs no web server
    from .frames import Frames
    from .server import ViewServer
    core = ViewCore({"link": cfg.get("link", {})})
    lock = threading.Lock()
    token = token_for(args.host, args.token)
    frames = Frames()
    watched: list = []                 # the subscriptions a picture needs, held while someone watches

    def watch(on: bool) -> None:
        """Camera frames and detections only while a page (or, with --foxglove, the Foxglove server) shows them."""
        if on and not watched:
            watched.append(bus.subscribe(FRAME, lambda t, m: frames.frame(m)))
            watched.append(bus.subscribe(DETECTIONS, on_message))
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
        with lock:
            core.step(topic, msg)
            overlay = core.overlay() if topic == DETECTIONS else None
        if overlay is not None:
            frames.detections(msg["stamp_ns"], overlay)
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


if __name__ == "__main__":
    raise SystemExit(main("view"))
