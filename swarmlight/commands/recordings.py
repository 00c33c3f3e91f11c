"""Looking at recordings: `swarmlight inspect`, `swarmlight diff`, `swarmlight export --foxglove`."""
from __future__ import annotations

import base64
import datetime
import json
import sys
from collections import defaultdict

from .. import recording, topics as topicsmod
from ..compare import diff_recordings
from ..foxglove import SCHEMAS, compressed_image, foxglove_annotations, foxglove_image, scene_update, schema_text
from ..topics import DETECT_MARKERS

MOSAIC = "swarm/mosaic"         # export --foxglove of a tiled arena: its cameras as one picture (swarmlight/mosaic.py)


# ---------------------------------------------------------------------------------------------- inspect
def inspect_recording(path: str) -> dict:
    rec = recording.read(path, warn=False)      # inspect says where a truncated file ends, on stdout
    topics: dict[str, dict] = {}
    for m in rec:
        t = topics.setdefault(m.topic, {"schema": m.schema, "count": 0, "first_stamp_ns": m.publish_time_ns,
                                        "last_stamp_ns": m.publish_time_ns})
        t["count"] += 1
        t["first_stamp_ns"] = min(t["first_stamp_ns"], m.publish_time_ns)
        t["last_stamp_ns"] = max(t["last_stamp_ns"], m.publish_time_ns)
    for t in topics.values():
        span = (t["last_stamp_ns"] - t["first_stamp_ns"]) / 1e9
        t["rate_hz"] = round((t["count"] - 1) / span, 3) if span > 0 else 0.0
        t["clock"] = clock_of(t["first_stamp_ns"])
    out = {"topics": dict(sorted(topics.items())), "truncated": rec.truncated}
    if rec.truncated:
        out["ends"] = {"offset": rec.end_offset, "why": rec.error}
    return out


# A stamp from this on (1973) is the wall clock's, Unix-epoch nanoseconds; below it, simulated time, which counts
# from 0 (no simulated session lasts years). A lockstep recording holds both: the loop's messages in simulated
# seconds, telemetry (and the recorder's receive times) in wall time.
WALL_CLOCK_FROM_NS = 10 ** 17


def clock_of(stamp_ns: int) -> str:
    return "wall" if stamp_ns >= WALL_CLOCK_FROM_NS else "simulated"


def cmd_inspect(a) -> int:
    if a.tiles:
        from ..tilesummary import session_figures
        figures = session_figures([(m.topic, m.message()) for m in recording.read(a.path)
                                   if m.topic not in topicsmod.FRAME_TOPICS and topicsmod.untile(m.topic)
                                   not in topicsmod.FRAME_TOPICS])
        if figures is None:
            print(f"inspect: {a.path} is not a tiled arena's recording (no fuse config with a layout)",
                  file=sys.stderr)
            return 1
        print(json.dumps(figures, indent=2))
        return 0
    info = inspect_recording(a.path)
    if a.json:
        print(json.dumps(info, indent=2))
        return 0
    # simulated stamps as they are, wall stamps from the first wall stamp of the file (said, in UTC): one column
    # never mixes the two clocks' seconds
    walls = [t["first_stamp_ns"] for t in info["topics"].values() if t["clock"] == "wall"]
    wall0 = min(walls) if walls else 0
    print(f"{'topic':32} {'schema':28} {'count':>7} {'rate Hz':>8}  {'clock':9}  first..last stamp (s)")
    for topic, t in info["topics"].items():
        z = wall0 if t["clock"] == "wall" else 0
        print(f"{topic:32} {t['schema']:28} {t['count']:7d} {t['rate_hz']:8.2f}  {t['clock']:9}  "
              f"{(t['first_stamp_ns'] - z) / 1e9:.3f}..{(t['last_stamp_ns'] - z) / 1e9:.3f}")
    if walls:
        at = datetime.datetime.fromtimestamp(wall0 / 1e9, datetime.timezone.utc)
        print(f"wall stamps: seconds from {at:%Y-%m-%d %H:%M:%S}.{at.microsecond // 1000:03d} UTC, the first of them"
              + ("; simulated stamps: seconds of the simulated arena's time from its start"
                 if len(walls) < len(info["topics"]) else ""))
    if info["truncated"]:
        print(f"truncated: read up to byte {info['ends']['offset']} ({info['ends']['why']})")
    return 0


# ---------------------------------------------------------------------------------------------- diff
def cmd_diff(a) -> int:
    d = diff_recordings(a.a, a.b)
    if d is None:
        print("identical")
        return 0
    print(f"first difference: topic {d['topic']} (source {d['source']}), seq {d['seq']}, field {d['field']}")
    return 1


# ---------------------------------------------------------------------------------------------- export
def _jsonable(x):
    if isinstance(x, (bytes, bytearray)):
        return base64.b64encode(x).decode()
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_jsonable(v) for v in x]
    return x


class _Mosaic:
    """A tiled recording's mosaic channel (MOSAIC, its annotations and scene): from fuse's recorded config, every
    tile's capture frames of a stamp composed once all are in, fuse's robots scaled onto it."""

    def __init__(self, out, fox: dict, conf: dict):
        import cv2

        from ..frames import decode_frame
        from ..mosaic import from_fuse
        from ..tiles import Join
        self.out, self.fox, self.cv2, self.decode = out, fox, cv2, decode_frame
        self.mosaic = from_fuse(conf)
        self.collector = Join(self.mosaic.grid.count, held=4) if self.mosaic else None
        self.tile_of = {} if self.mosaic is None else {
            topicsmod.tile(k, topicsmod.CAPTURE_FRAME): k for k in range(self.mosaic.grid.count)}

    def message(self, m, msg: dict) -> None:
        if m.topic in self.tile_of:
            for stamp, parts in self.collector.add(self.tile_of[m.topic], msg["stamp_ns"], msg):
                img = self.mosaic.compose({k: self.decode(f) for k, f in parts.items()})
                jpeg = self.cv2.imencode(".jpg", img, [self.cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes()
                self.out.write(MOSAIC, "foxglove.CompressedImage", self.fox["CompressedImage"],
                               compressed_image(stamp, jpeg, "jpeg"), m.log_time_ns, m.publish_time_ns)
        elif m.topic == topicsmod.FUSE_MARKERS and self.mosaic is not None:
            self.out.write(MOSAIC + "/annotations", "foxglove.ImageAnnotations", self.fox["ImageAnnotations"],
                           foxglove_annotations(self.mosaic.overlay(msg)), m.log_time_ns, m.publish_time_ns)
            self.out.write(MOSAIC + "/scene", "foxglove.SceneUpdate", self.fox["SceneUpdate"], scene_update(msg),
                           m.log_time_ns, m.publish_time_ns)


def export_foxglove(src: str, dst: str) -> dict:
    rec = recording.read(src)
    out = recording.JsonRecordingWriter(dst)
    fox = {n: schema_text(n) for n in SCHEMAS}
    counts: dict[str, int] = defaultdict(int)
    tiled = None
    for m in rec:
        msg = m.message()
        if not isinstance(msg, dict):
            continue
        if m.topic == topicsmod.config("fuse") and isinstance(msg.get("config"), dict):
            tiled = _Mosaic(out, fox, msg["config"])
        if tiled is not None:
            tiled.message(m, msg)
        if m.topic.endswith("/frame") and "encoding" in msg:
            out.write(m.topic, "foxglove.CompressedImage", fox["CompressedImage"], foxglove_image(msg),
                      m.log_time_ns, m.publish_time_ns)
        elif m.topic == DETECT_MARKERS:
            out.write(m.topic + "/annotations", "foxglove.ImageAnnotations", fox["ImageAnnotations"],
                      foxglove_annotations(msg), m.log_time_ns, m.publish_time_ns)
            out.write(m.topic + "/scene", "foxglove.SceneUpdate", fox["SceneUpdate"], scene_update(msg),
                      m.log_time_ns, m.publish_time_ns)
            out.write(m.topic, m.schema, rec.schemas.get(m.topic, "{}"), _jsonable(msg), m.log_time_ns,
                      m.publish_time_ns)
        else:
            out.write(m.topic, m.schema, rec.schemas.get(m.topic, "{}"), _jsonable(msg), m.log_time_ns,
                      m.publish_time_ns)
        counts[m.topic] += 1
    out.close()
    return {"written": out.written, "topics": dict(counts), "truncated": rec.truncated}


def cmd_export(a) -> int:
    r = export_foxglove(a.path, a.foxglove)
    print(f"exported {r['written']} messages to {a.foxglove}" + (" (source truncated)" if r["truncated"] else ""))
    return 0


def register(sub) -> None:
    p = sub.add_parser("inspect", help="per topic: schema, count, stamps, rate")
    p.add_argument("path", help="a recording (MCAP)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--tiles", action="store_true", help="a tiled arena's figures (JSON): the seams, each tile's "
                   "outages, the commands acked per robot (docs/tiles.md)")
    p.set_defaults(func=cmd_inspect)
    p = sub.add_parser("diff", help="compare two recordings message by message (exit 1 on a difference)")
    p.add_argument("a", help="a recording (MCAP)")
    p.add_argument("b", help="the recording to compare it with")
    p.set_defaults(func=cmd_diff)
    p = sub.add_parser("export", help="rewrite a recording for Foxglove (JSON-encoded MCAP)")
    p.add_argument("path", help="a recording (MCAP)")
    p.add_argument("--foxglove", required=True, metavar="OUT.mcap", help="the JSON-encoded MCAP to write")
    p.set_defaults(func=cmd_export)
