"""Capture's pure core: the simulated camera's frames (`swarm/arena/frame`) passed on as the camera's, re-encoded
only when asked. The camera-frame codec itself is swarmlight/frames.py."""
from __future__ import annotations

from swarmlight import topics
from swarmlight.frames import AS_RECEIVED, decode_frame, encode_frame


class CaptureCore:
    """The `arena` source as a core: the simulated camera's frames passed on as the camera's (as they come, a JPEG
    as it is), re-encoded only when asked (--jpeg, --mono), keeping the capture stamp and frame index."""
    name = "capture"
    inputs = (topics.ARENA_FRAME,)
    outputs = (topics.CAPTURE_FRAME,)

    def __init__(self, config: dict):
        self.encoding = config.get("encoding", "bgr8")    # AS_RECEIVED: each frame passed on in its own encoding
        self.quality = int(config.get("jpeg_quality", 90))
        source = config.get("source", "arena")
        self.replayable = source == "arena"          # a camera's frames were read from the device, not the bus
        self.replayable_why = f"capture read {source}: its input is the device"

    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if self.encoding in (AS_RECEIVED, msg["encoding"]):     # a JPEG passed on as it is, never re-encoded
            out = {k: msg[k] for k in ("stamp_ns", "frame_index", "width", "height", "encoding", "data")}
        else:
            out = encode_frame(decode_frame(msg), msg["stamp_ns"], msg["frame_index"], self.encoding, self.quality)
        return [(topics.CAPTURE_FRAME, out)]
