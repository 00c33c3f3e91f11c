"""The live view over Foxglove's WebSocket protocol (foxglove-sdk's server): for Foxglove and Lichtblick users.

Channels (JSON-encoded, JSON Schema, converted by swarmlight.foxglove as `export --foxglove` does):
/camera (foxglove.CompressedImage: the view's JPEG of each picture), /camera/annotations
(foxglove.ImageAnnotations), /robots/scene (foxglove.SceneUpdate) and /robots/table (the robot table, JSON).
Nothing is converted while no client is subscribed to a channel; a slow client's oldest messages are dropped
by the SDK (message_backlog_size), never queued without bound.
"""
from __future__ import annotations

import threading

import foxglove
from foxglove import Channel, Schema

from swarmlight import foxglove as fx

from .core import DETECTIONS, STATUS, ViewCore
from .frames import Frames

BACKLOG = 64
TABLE_SCHEMA = {"type": "object", "title": "swarmlight.RobotTable",
                "properties": {"robots": {"type": "array", "items": {"type": "object"}}}}


def _channel(topic: str, name: str) -> Channel:
    return Channel(topic, message_encoding="json",
                   schema=Schema(name=f"foxglove.{name}", encoding="jsonschema", data=fx.schema_text(name).encode()))


class FoxgloveLive:
    def __init__(self, host: str, port: int, frames: Frames, core: ViewCore, lock: threading.Lock):
        self.frames, self.core, self.lock = frames, core, lock
        self.server = foxglove.start_server(name="swarmlight view", host=host, port=port,
                                            message_backlog_size=BACKLOG)
        self.camera = _channel("/camera", "CompressedImage")
        self.annotations = _channel("/camera/annotations", "ImageAnnotations")
        self.scene = _channel("/robots/scene", "SceneUpdate")
        self.table = Channel("/robots/table", message_encoding="json", schema=TABLE_SCHEMA)
        self.logged = 0

    def picture(self) -> None:
        """A new picture (a frame with its detections): the image and its annotations, same stamp."""
        if not (self.camera.has_sinks() or self.annotations.has_sinks()):
            return
        pic = self.frames.latest()
        if pic is None:
            return
        _, meta, jpeg = pic
        t = meta["stamp_ns"]
        if self.camera.has_sinks():
            self.camera.log(fx.compressed_image(t, jpeg, "jpeg"), log_time=t)
        overlay = meta.get("overlay")
        if overlay is not None and self.annotations.has_sinks():
            states = {m["id"]: m["link_state"] for m in overlay["markers"]}
            self.annotations.log(fx.foxglove_annotations(overlay, states), log_time=t)
        self.logged += 1

    def message(self, topic: str, msg: dict) -> None:
        if topic == DETECTIONS and self.scene.has_sinks():
            with self.lock:
                states = {rid: r.ring() for rid, r in self.core.robots.items()}
            self.scene.log(fx.scene_update(msg, states), log_time=msg["stamp_ns"])
        elif topic == STATUS and self.table.has_sinks():
            with self.lock:
                rows = self.core.table()
            self.table.log({"robots": rows}, log_time=msg["stamp_ns"])

    def stop(self) -> None:
        self.server.stop()
