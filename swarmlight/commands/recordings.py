"""Looking at recordings: `swarmlight inspect`, `swarmlight diff`, `swarmlight export --foxglove`."""
from __future__ import annotations

import base64
import datetime
import json
from collections import defaultdict

from .. import recording
from ..foxglove import SCHEMAS, foxglove_annotations, foxglove_image, scene_update, schema_text

# Left out of diff and checked replay: measured wall-clock figures, never deterministic content.
NONDETERMINISTIC = ("swarm/telemetry/",)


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
def streams(path: str, include_telemetry: bool = False) -> dict[tuple[str, str], list[dict]]:
    """(topic, source) -> messages in seq order, receive times left out."""
    out: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for m in recording.read(path, ours=True):
        if not include_telemetry and m.topic.startswith(NONDETERMINISTIC):
            continue
        msg = m.message()
        src = str(msg.get("source")) if isinstance(msg, dict) else ""
        out[(m.topic, src)].append(msg)
    for key, v in out.items():
        v.sort(key=lambda x: x.get("seq", 0) if isinstance(x, dict) else 0)
        out[key] = without_resends(v)
    return out


def _content(m):
    return {k: v for k, v in m.items() if k != "seq"} if isinstance(m, dict) else m


def without_resends(msgs: list) -> list:
    """The messages of one publisher on one topic, in seq order, without re-sends. A lockstep loop heals a stall
    (a message lost to a restart, or a machine so loaded that nothing moved for the arena's stall_s) by sending
    the latest camera frame again, and each service answers the latest stamp again with what it answered before
    (swarmlight.lockstep): the same messages under new seqs. Simulated time only moves forward, so a message
    equal in everything but seq to an earlier one of its publisher with the same stamp is such a re-send, and a
    run that needed one is still the same run."""
    out: list = []
    by_stamp: dict = defaultdict(list)      # stamp -> contents kept with that stamp
    for m in msgs:
        if not isinstance(m, dict):
            out.append(m)
            continue
        c = _content(m)
        same = by_stamp[m.get("stamp_ns")]
        if c in same:
            continue
        same.append(c)
        out.append(m)
    return out


def first_difference(a, b, path: str = "") -> str | None:
    """The path of the first field where a and b differ, or None."""
    if type(a) is not type(b):
        return path or "(message)"
    if isinstance(a, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                return f"{path}.{k}".lstrip(".")
            d = first_difference(a[k], b[k], f"{path}.{k}")
            if d:
                return d.lstrip(".")
        return None
    if isinstance(a, list):
        for i, (x, y) in enumerate(zip(a, b)):
            d = first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return f"{path} (length {len(a)} vs {len(b)})" if len(a) != len(b) else None
    return None if a == b else (path or "(value)")


def diff_recordings(pa: str, pb: str) -> dict | None:
    """None when identical, else {topic, source, seq, field}."""
    A, B = streams(pa), streams(pb)
    for key in sorted(set(A) | set(B)):
        xa, xb = A.get(key, []), B.get(key, [])
        for ma, mb in zip(xa, xb):   # seq left out: a re-send left out shifts the seqs after it
            d = first_difference(_content(ma), _content(mb))
            if d:
                return {"topic": key[0], "source": key[1], "seq": ma.get("seq"), "field": d}
        if len(xa) != len(xb):
            n = min(len(xa), len(xb))
            return {"topic": key[0], "source": key[1], "seq": n,
                    "field": f"(count: {len(xa)} in {pa}, {len(xb)} in {pb})"}
    return None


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


def export_foxglove(src: str, dst: str) -> dict:
    rec = recording.read(src)
    out = recording.JsonRecordingWriter(dst)
    fox = {n: schema_text(n) for n in SCHEMAS}
    counts: dict[str, int] = defaultdict(int)
    for m in rec:
        msg = m.message()
        if not isinstance(msg, dict):
            continue
        if m.topic.endswith("/frame") and "encoding" in msg:
            out.write(m.topic, "foxglove.CompressedImage", fox["CompressedImage"], foxglove_image(msg),
                      m.log_time_ns, m.publish_time_ns)
        elif m.topic == "swarm/detect/markers":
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
    p.set_defaults(func=cmd_inspect)
    p = sub.add_parser("diff", help="compare two recordings message by message (exit 1 on a difference)")
    p.add_argument("a", help="a recording (MCAP)")
    p.add_argument("b", help="the recording to compare it with")
    p.set_defaults(func=cmd_diff)
    p = sub.add_parser("export", help="rewrite a recording for Foxglove (JSON-encoded MCAP)")
    p.add_argument("path", help="a recording (MCAP)")
    p.add_argument("--foxglove", required=True, metavar="OUT.mcap", help="the JSON-encoded MCAP to write")
    p.set_defaults(func=cmd_export)
