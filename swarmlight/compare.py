"""Comparing messages and recordings: what `swarmlight diff` and `replay --check` call the same, and what they
leave out (telemetry: measured wall-clock figures, never deterministic content; a lockstep loop's re-sends)."""
from __future__ import annotations

from collections import defaultdict

from . import recording, topics

# Left out of diff and checked replay: measured wall-clock figures, never deterministic content.
NONDETERMINISTIC = (topics.TELEMETRY_PREFIX,)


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
