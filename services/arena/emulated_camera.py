"""The emulated camera in a process of its own: render, JPEG, serve (/camera.mjpg), beside `swarmlight emulate`'s
refresh loop (grab, physics).

Measured (tools/emulated_run.py at load 7-10 on 2 cores): rendered in a thread of the emulator, a camera frame
(~55 ms of CPU; 30 fps would be 1.6 cores) held the refresh loop off the GIL, so the world's clock fell behind
(2129 of 3078 refreshes late, 24 s slipped in 76 s) and the camera showed the projector seconds late. Here the
render has its own interpreter: the refresh loop hands it the newest camera state (a sender thread, so the loop
never waits for the pipe) and the renderer drops the frames it cannot make in time, as a slow camera would.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
import threading
import time

from swarmlight.service import DEADLINE_PRIORITY, raise_priority


def _serve(conf: dict, host: str, port: int, quality: int, conn, clients) -> None:
    """The child: an ArenaCore of the same config (the same renderer), the HTTP server, one render a state."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the emulator ends us (None on the pipe)
    import cv2
    import numpy as np
    from services.arena.core import ArenaCore, CAMERA_TOPIC
    from swarmlight.commands.emulate import CameraServer
    cv2.setNumThreads(1)
    try:
        core = ArenaCore(conf)
        core.camera_encoding = "bgr8"     # rendered raw, made a JPEG of --quality here
        server = CameraServer(host, port).start()
    except (OSError, ValueError, KeyError) as e:
        conn.send(("error", f"emulate: the camera at {host}:{port} cannot start: {e}"))
        return
    conn.send(("ready", None))
    # a camera is hardware: its frames come at its rate whatever the base station's load, so the world's render
    # runs at the real-time nice. Not SCHED_FIFO: it is the heaviest real-time work (25 ms a frame, 2/3 of a core),
    # and with it the real-time class passed the kernel's RT budget (95 % of each second) on a core and was stopped
    # for the rest of the second, the refresh loops with it (20-67 ms stalls: grabs late, refreshes missed)
    raise_priority()
    stop = threading.Event()

    def count_clients() -> None:
        while not stop.wait(0.2):
            clients.value = server.clients

    threading.Thread(target=count_clients, daemon=True).start()
    try:
        while True:
            state = conn.recv()
            while state is not None and conn.poll():      # behind: the newest state only
                state = conn.recv()
            if state is None:
                return
            for topic, msg in core.render_camera(state):
                if topic == CAMERA_TOPIC:
                    img = np.frombuffer(msg["data"], np.uint8).reshape(msg["height"], msg["width"], 3)
                    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
                    server.publish(buf.tobytes(), state.get("exposed_ns"))
    except (EOFError, OSError):
        return
    finally:
        stop.set()
        server.close()


class CameraProcess:
    """The parent's side: put(state) hands over the newest camera state (never blocks); clients: how many watch."""

    def __init__(self, conf: dict, host: str, port: int, quality: int):
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self._clients = ctx.Value("i", 0, lock=False)
        self.proc = ctx.Process(target=_serve, args=(conf, host, port, quality, child, self._clients),
                                name="emulate-camera", daemon=True)
        self.proc.start()
        child.close()
        if not self.conn.poll(60):
            self.proc.kill()
            raise RuntimeError("emulate: the camera process did not start within 60 s")
        kind, text = self.conn.recv()
        if kind != "ready":
            self.proc.join(5)
            raise ValueError(text)
        self.cond = threading.Condition()
        self.todo, self.done, self.dropped = None, False, 0
        self.sender = threading.Thread(target=self._send, daemon=True)
        self.sender.start()

    @property
    def clients(self) -> int:
        return int(self._clients.value)

    def put(self, state: dict) -> None:
        if not self.proc.is_alive():
            raise RuntimeError(f"emulate: the camera process ended (exit {self.proc.exitcode}): see its error above")
        with self.cond:
            if self.todo is not None:       # the renderer is behind: the older frame is never taken
                self.dropped += 1
            self.todo = {**state, "truth": None, "exposed_ns": time.time_ns()}   # the truth stays with the world
            self.cond.notify()

    def _send(self) -> None:
        raise_priority(deadline=True, fifo_priority=DEADLINE_PRIORITY - 5)   # this thread: the camera's, not the loop's
        while True:
            with self.cond:
                self.cond.wait_for(lambda: self.todo is not None or self.done)
                if self.done:
                    break
                state, self.todo = self.todo, None
            try:
                self.conn.send(state)
            except (OSError, EOFError):
                return
        try:
            self.conn.send(None)
        except (OSError, EOFError):
            pass

    def close(self) -> None:
        with self.cond:
            self.done = True
            self.cond.notify()
        self.sender.join(10)
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(5)
