"""The live view's web server (aiohttp): one page, the pictures over a websocket, a small JSON API.

GET  /                 the page
GET  /ws               websocket: the page sends {"after": SEQ}; the answer is the newest picture after SEQ, sent
                       when there is one, as one binary message: a 4-byte big-endian length, that many bytes of
                       JSON (seq, stamp, size, the overlay, the projector's spots), then the JPEG. One request
                       in flight a page: a slow page gets the newest picture, never a queue. While no page is
                       connected the view does not take camera frames and detections from the bus at all.
GET  /api/robots       the robot table: a JSON list, one object a robot
GET  /api/plots        link rate and latency over the last minute
GET  /api/projector    the spots the projector shows (projector pixels)
POST /api/command      {"robot", "left", "right", "ms"} -> 200 {"ok": true, "request_id", ...} once queued,
                       4xx {"ok": false, "error"} otherwise (nothing is sent)
GET  /api/command/ID   the outcome of a command sent from here (the link's last event for it)
GET  /api/stats        camera frames in, pictures made, sent and encoded (JPEG CPU seconds), bad requests

With a token every request needs it: `Authorization: Bearer TOKEN` or `?token=TOKEN` (the page passes it on).
"""
from __future__ import annotations

import asyncio
import hmac
import json
import threading
import time
from importlib import resources
from typing import Callable

import orjson
from aiohttp import web

from swarmlight.colours import STATUS_RGB, STATUS_COLOURS
from swarmlight.foxglove import RING_RGB

from .core import BadRequest, ViewCore
from .frames import Frames

MAX_BODY = 4096


def _error(status: int, reason: str) -> web.Response:
    return web.json_response({"ok": False, "error": reason}, status=status)


class ViewServer:
    def __init__(self, core: ViewCore, lock: threading.Lock, frames: Frames, publish: Callable[[str, dict], None],
                 token: str | None = None, watch: Callable[[bool], None] = lambda on: None):
        self.core, self.lock, self.frames, self.publish, self.token = core, lock, frames, publish, token
        self.watch = watch               # watch(True) when the first page connects, watch(False) when the last leaves
        self.page = (resources.files(__package__).joinpath("page.html").read_text()
                     .replace("__RING_RGB__", json.dumps(RING_RGB))
                     .replace("__STATUS_RGB__", json.dumps({s: STATUS_RGB[c] for s, c in STATUS_COLOURS.items()})))
        self.loop: asyncio.AbstractEventLoop | None = None
        self.n_commands = 0
        self.bad_requests = 0
        self.sent_pictures = 0
        self.pages = 0                   # pages connected
        self._waiting: list[asyncio.Future] = []     # pages waiting for a picture: nobody waiting, nobody woken
        self._message: tuple[int, bytes] = (0, b"")  # the newest picture as sent (several pages: made once)

    # ------------------------------------------------------------ zenoh's threads -> the loop
    def notify(self) -> None:
        if self.loop is not None and self._waiting:
            self.loop.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        waiting, self._waiting = self._waiting, []
        for f in waiting:
            if not f.done():
                f.set_result(None)

    async def _newer(self, after: int) -> None:
        """Until there is a picture after AFTER (registered before the check: a picture made in between wakes it)."""
        while self.frames.seq <= after:
            f = self.loop.create_future()
            self._waiting.append(f)
            if self.frames.seq > after:
                break
            await f

    def _picture_message(self) -> bytes | None:
        pic = self.frames.latest()
        if pic is None:
            return None
        seq, meta, jpeg = pic
        if self._message[0] != seq:
            with self.lock:
                meta["projector"] = self.core.projector
            head = orjson.dumps(meta)            # the overlay's floats: 14x faster than json.dumps (25 us, was 340)
            self._message = (seq, b"".join((len(head).to_bytes(4, "big"), head, jpeg)))
        return self._message[1]

    # ------------------------------------------------------------ the app
    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._auth], client_max_size=MAX_BODY)
        app.add_routes([web.get("/", self._page), web.get("/ws", self._ws), web.get("/api/robots", self._robots),
                        web.get("/api/plots", self._plots), web.get("/api/projector", self._projector),
                        web.post("/api/command", self._command), web.get("/api/command/{rid}", self._outcome),
                        web.get("/api/stats", self._stats),
                        web.get("/favicon.ico", lambda r: web.Response(status=204))])
        return app

    @web.middleware
    async def _auth(self, request: web.Request, handler):
        if self.token:
            given = request.query.get("token") or request.headers.get("Authorization", "").removeprefix("Bearer ")
            if not given or not hmac.compare_digest(given.encode(), self.token.encode()):
                self.bad_requests += 1
                return _error(401, "a token is needed: ?token=TOKEN or Authorization: Bearer TOKEN"
                              if not given else "wrong token")
        try:
            return await handler(request)
        except web.HTTPException as e:
            if e.status >= 400:
                self.bad_requests += 1
                return _error(e.status, e.reason if e.status != 413 else f"request body over {MAX_BODY} bytes")
            raise

    async def _page(self, request):
        return web.Response(text=self.page, content_type="text/html")

    async def _robots(self, request):
        with self.lock:
            return web.json_response(self.core.table())

    async def _plots(self, request):
        with self.lock:
            return web.json_response(self.core.plots())

    async def _projector(self, request):
        with self.lock:
            return web.json_response(self.core.projector)

    async def _command(self, request):
        try:
            body = json.loads(await request.read())
        except (ValueError, UnicodeDecodeError) as e:
            self.bad_requests += 1
            return _error(400, f"malformed JSON: {e}")
        self.n_commands += 1
        rid = f"view-{time.time_ns()}-{self.n_commands}"
        try:
            with self.lock:
                topic, msg = self.core.command(body, rid, time.time_ns())
        except BadRequest as e:
            self.bad_requests += 1
            return _error(400, str(e))
        self.publish(topic, msg)
        c = msg["commands"][0]
        return web.json_response({"ok": True, "request_id": rid, "robot": c["robot"], "left": c["left"],
                                  "right": c["right"], "ms": c["duration_ms"], "layout": c["layout"]})

    async def _stats(self, request):
        f = self.frames
        return web.json_response({"frames_in": f.received, "pictures": f.seq, "sent": self.sent_pictures,
                                  "encoded": f.encoded, "encode_cpu_s": round(f.encode_s, 4),
                                  "bad_requests": self.bad_requests})

    async def _outcome(self, request):
        rid = request.match_info["rid"]
        with self.lock:
            out = self.core.outcomes.get(rid)
        if out is None:
            return _error(404, f"no command {rid} was sent from this view")
        return web.json_response({"request_id": rid, **out})

    async def _ws(self, request):
        ws = web.WebSocketResponse(heartbeat=20, compress=False)     # JPEGs: deflate would only cost CPU
        await ws.prepare(request)
        self.pages += 1
        if self.pages == 1:
            self.watch(True)
        try:
            async for m in ws:
                if m.type != web.WSMsgType.TEXT:
                    break
                try:
                    after = int(json.loads(m.data).get("after", 0))
                except (ValueError, AttributeError, TypeError):
                    await ws.close(code=1003, message=b"send {\"after\": SEQ}")
                    break
                await self._newer(after)
                message = self._picture_message()
                if ws.closed or message is None:
                    break
                await ws.send_bytes(message)
                self.sent_pictures += 1
        finally:
            self.pages -= 1
            if self.pages == 0:
                self.watch(False)
        return ws

    # ------------------------------------------------------------ running
    async def serve(self, host: str, port: int, stopped: Callable[[], bool], ready: Callable[[str], None],
                    sock=None) -> None:
        self.loop = asyncio.get_running_loop()
        runner = web.AppRunner(self.app(), handle_signals=False, access_log=None)
        await runner.setup()
        site = web.SockSite(runner, sock) if sock is not None else web.TCPSite(runner, host, port)
        await site.start()
        port = runner.addresses[0][1] if runner.addresses else port     # the port bound (--port 0: any free one)
        ready(f"http://{host}:{port}/")
        try:
            while not stopped():
                await asyncio.sleep(0.1)
        finally:
            await runner.cleanup()
