"""Messages: msgpack on the wire, one JSON Schema a message type (schemas/), validated at the bus boundary.

Every message is a dict with `seq`, `stamp_ns` and `source` plus its body. The key expression names the
type (TOPICS below); `swarm/telemetry/<service>` and `swarm/<service>/config` are families.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import jsonschema_rs
import msgpack

from . import topics

SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"

# key expression -> schema name (file schemas/<name>.json)
TOPICS: dict[str, str] = {
    topics.CAPTURE_FRAME: "camera_frame",
    topics.ARENA_FRAME: "camera_frame",
    topics.DETECT_MARKERS: "detections",
    topics.DETECT_LEDS: "led_colours",
    topics.PROTOCOL_SCHEDULE: "schedule",
    topics.PROTOCOL_LINK: "link_event",
    topics.PROTOCOL_STATUS: "robot_status",
    topics.PROJECT_FRAME: "projector_frame",
    topics.APP_COMMAND: "command_request",
    topics.APP_BOARD: "board_request",
    topics.APP_CALIBRATION: "calibration",
    topics.ARENA_TRUTH: "arena_truth",
    topics.APP_OVEN: "oven_command",
    topics.FUSE_MARKERS: "detections",
}
# The largest payload a topic takes, checked before it is unpacked: a camera frame (2560x1440 bgr8 is 11 MB),
# anything else is small (a 256-robot detections message is tens of kB). What is over is rejected unread.
MAX_FRAME_BYTES = 64 << 20
MAX_PAYLOAD_BYTES = 4 << 20
FRAME_TYPES = ("camera_frame",)
# msgpack's own limits, checked as each header is read, before anything is allocated: a 4 MiB payload of one-byte
# integers would otherwise unpack to a list of 4 million (and a frame topic's 64 MiB to 64 million). The largest
# array of ours is a 1024-tag detections message's markers; a map's keys are a config section's.
MAX_ARRAY = 16384
MAX_MAP = 4096


class MessageError(ValueError):
    """A payload that is not a valid message of its topic."""


def schema_name(topic: str) -> str:
    topic = topics.untile(topic)      # a tile's stream is its untiled topic's type
    if topic in TOPICS:
        return TOPICS[topic]
    parts = topic.split("/")
    if len(parts) == 3 and parts[0] == "swarm":
        if parts[1] == "telemetry":
            return "telemetry"
        if parts[2] == "config":
            return "service_config"
        if parts[2] == "inputs":
            return "input_log"
    raise MessageError(f"no message type for key expression {topic!r}")


@dataclass(frozen=True)
class Schema:
    name: str
    text: str          # the schema file's text, as written into recordings
    version: int
    title: str
    validate: Any      # compiled validator (jsonschema-rs: 12x faster than fastjsonschema on 256 markers)
    bin_fields: tuple[str, ...]


@lru_cache(maxsize=None)
def load_schema(name: str) -> Schema:
    path = SCHEMA_DIR / f"{name}.json"
    try:
        text = path.read_text()
        doc = json.loads(text)
    except FileNotFoundError:
        raise MessageError(f"schema file {path} is missing") from None
    except json.JSONDecodeError as e:
        raise MessageError(f"schema file {path} is not valid JSON: {e}") from None
    # msgpack `bin` fields have no JSON Schema type: they are marked "x-msgpack": "bin" and checked here.
    bins = tuple(k for k, v in doc.get("properties", {}).items() if v.get("x-msgpack") == "bin")
    return Schema(name, text, int(doc.get("version", 1)), doc.get("title", name),
                  jsonschema_rs.validator_for(doc), bins)


def schema_for(topic: str) -> Schema:
    return load_schema(schema_name(topic))


def validate(topic: str, msg: Any, sch: Schema | None = None) -> dict:
    """Return msg if it is a valid message of topic (of schema SCH, found from the topic if not given), else raise
    MessageError saying what is wrong."""
    sch = sch or schema_for(topic)
    if not isinstance(msg, dict):
        raise MessageError(f"{topic}: payload is {type(msg).__name__}, not a map")
    try:
        sch.validate.validate(msg)
    except jsonschema_rs.ValidationError as e:
        where = "/".join(str(p) for p in e.instance_path)
        raise MessageError(f"{topic}: {where + ': ' if where else ''}{e.message}") from None
    except ValueError as e:    # a value JSON cannot hold (a tuple key, an unknown type)
        raise MessageError(f"{topic}: {e}") from None
    for f in sch.bin_fields:
        if f in msg and not isinstance(msg[f], (bytes, bytearray)):
            raise MessageError(f"{topic}: data.{f} must be binary, got {type(msg[f]).__name__}")
    return msg


def pack(msg: dict) -> bytes:
    return msgpack.packb(msg, use_bin_type=True)


def unpack(payload: bytes) -> Any:
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=False, max_array_len=MAX_ARRAY,
                               max_map_len=MAX_MAP, max_str_len=len(payload), max_bin_len=len(payload))
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise MessageError(f"not msgpack: {type(e).__name__}: {e}") from None


# A msgpack float64 (0xcb) or float32 (0xca) whose exponent bits are all ones, as NaN and infinity have (float64:
# 0x7ff / 0xfff in the first 12 bits, float32: 0x7f8 / 0xff8 in the first 9): a scan of the payload, one pattern a
# sign and width (a literal prefix: the regex engine searches it at memchr speed); only where one is found (a real
# one, or those bytes inside another number) is the message walked. A message with a binary field (a camera frame: a
# JPEG is full of these bytes) is walked instead: it is a few fields and the binary one, which the walk does not enter.
NON_FINITE = tuple(re.compile(p) for p in (rb"\xcb\x7f[\xf0-\xff]", rb"\xcb\xff[\xf0-\xff]", rb"\xca\x7f[\x80-\xff]",
                                           rb"\xca\xff[\x80-\xff]"))


def max_payload(topic: str) -> int:
    return MAX_FRAME_BYTES if TOPICS.get(topic) in FRAME_TYPES else MAX_PAYLOAD_BYTES


def non_finite(x: Any, path: str = "") -> str | None:
    """The path of the first NaN or infinity in a message, or None. JSON Schema's "number" takes them, and no
    message of ours carries one (detect and the arena say None where a value is not known)."""
    if isinstance(x, float):
        return None if x - x == 0.0 else (path or "(value)")
    if isinstance(x, dict):
        for k, v in x.items():
            if isinstance(v, (float, dict, list)) and (p := non_finite(v, f"{path}/{k}" if path else str(k))):
                return p
    elif isinstance(x, list):
        for i, v in enumerate(x):
            if isinstance(v, (float, dict, list)) and (p := non_finite(v, f"{path}/{i}")):
                return p
    return None


def decode(topic: str, payload: bytes) -> dict:
    """Bytes from the bus -> a validated message (raises MessageError): not over the topic's size, msgpack, its
    schema, no NaN or infinity."""
    if len(payload) > (limit := max_payload(topic)):
        raise MessageError(f"{topic}: payload of {len(payload)} bytes is over the topic's limit of {limit}")
    sch = schema_for(topic)
    msg = validate(topic, unpack(payload), sch)
    if (sch.bin_fields or any(p.search(payload) for p in NON_FINITE)) and (where := non_finite(msg)) is not None:
        raise MessageError(f"{topic}: {where}: {msg_value(msg, where)} is not a finite number")
    return msg


def msg_value(msg: Any, path: str) -> Any:
    for part in path.split("/"):
        msg = msg[int(part)] if isinstance(msg, list) else msg[part]
    return msg


def strip_envelope(msg: dict) -> dict:
    return {k: v for k, v in msg.items() if k not in ("seq", "source")}
