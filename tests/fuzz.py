"""Bad payloads for a running bus: `python tests/fuzz.py ENDPOINT N [SEED [OVER [frames]]]` publishes N malformed or
schema-violating payloads on every topic of swarmlight.messages.TOPICS (random bytes, truncated msgpack, not a
map, a required field missing or of the wrong type, NaN and infinity, huge arrays, payloads over the topic's size limit:
OVER a topic, default 1, on the frame topics too with `frames`; deep nesting) and prints one JSON line:
{"sent": {topic: N}, "kinds": {kind: count}, "seconds": s}.

Each payload is built from a valid message of its topic seen on the bus (or a bare envelope where none is seen
within a few seconds) and checked against swarmlight.messages.decode before it is sent: every one sent is one
every subscriber must reject."""
from __future__ import annotations

import json
import random
import sys
import threading
import time
from collections import Counter

import msgpack

from swarmlight import messages
from swarmlight.bus import Bus, BusConfig

KINDS = ("random bytes", "truncated msgpack", "not a map", "field missing", "wrong type", "nan", "infinity",
         "huge array", "deep nesting", "over the size limit")


QUIET_S = 2.0


def templates(bus: Bus, wait_s: float) -> dict[str, dict]:
    got: dict[str, dict] = {}
    lock = threading.Lock()

    last_new = [time.monotonic()]

    def on(topic: str, msg: dict) -> None:
        with lock:
            if topic not in got:
                got[topic] = msg
                last_new[0] = time.monotonic()
    for t in messages.TOPICS:
        bus.subscribe(t, on)
    # until every topic is seen, or none new for QUIET_S: a run publishes each of its topics within a second
    # (telemetry at 1 Hz), and some topics are not in every run (app/board: hardware's calibration; detect/leds:
    # real time only), so waiting out wait_s for them left a 15 s lockstep run over before the fuzz began
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and len(got) < len(messages.TOPICS):
        with lock:
            if got and time.monotonic() - last_new[0] > QUIET_S:
                break
        time.sleep(0.1)
    out = {t: got.get(t) or {"seq": 0, "stamp_ns": 0, "source": "fuzz"} for t in messages.TOPICS}
    for t, m in out.items():          # a camera frame's pixels: 64 bytes are as bad as a megabyte, and cheaper
        if isinstance(m.get("data"), bytes):
            out[t] = dict(m, data=m["data"][:64])
    return out


def numbers(msg, path=()):
    """Paths to every int or float value (not bool) in msg."""
    if isinstance(msg, dict):
        for k, v in msg.items():
            yield from numbers(v, path + (k,))
    elif isinstance(msg, list):
        for i, v in enumerate(msg[:8]):
            yield from numbers(v, path + (i,))
    elif isinstance(msg, (int, float)) and not isinstance(msg, bool):
        yield path


def replaced(msg, path, value):
    if not path:
        return value
    out = dict(msg) if isinstance(msg, dict) else list(msg)
    out[path[0]] = replaced(out[path[0]], path[1:], value)
    return out


def bad(topic: str, tpl: dict, kind: str, rng: random.Random) -> bytes:
    good = messages.pack(tpl)
    req = [k for k in ("seq", "stamp_ns", "source") if k in tpl] + [k for k in tpl if k not in ("seq", "stamp_ns",
                                                                                                 "source")]
    if kind == "random bytes":
        return rng.randbytes(rng.randint(0, 96))
    if kind == "truncated msgpack":
        return good[: rng.randint(1, max(1, len(good) - 1))]
    if kind == "not a map":
        return msgpack.packb(rng.choice([[1, 2, 3], "swarm", 7, None, 1.5]))
    if kind == "field missing":
        drop = rng.choice(["seq", "stamp_ns", "source"])
        return messages.pack({k: v for k, v in tpl.items() if k != drop})
    if kind == "wrong type":
        k = rng.choice(req)
        return messages.pack(dict(tpl, **{k: rng.choice([[1], {"a": 1}, b"\x00", "x" if k != "source" else 5])}))
    if kind in ("nan", "infinity"):
        v = float("nan") if kind == "nan" else rng.choice([float("inf"), float("-inf")])
        paths = [p for p in numbers(tpl) if p[0] not in ("seq",)]
        if paths and rng.random() < 0.7:
            return messages.pack(replaced(tpl, rng.choice(paths), v))
        return messages.pack(dict(tpl, fuzz=[1.0, {"x": v}]))        # where the schema does not look
    if kind == "huge array":
        return messages.pack(dict(tpl, seq="huge", fuzz=list(range(rng.randint(20_000, 60_000)))))
    if kind == "deep nesting":
        inner = b"\x91" * rng.randint(600, 20_000) + b"\xc0"
        return b"\x81\xa4fuzz" + inner
    if kind == "over the size limit":
        return messages.pack(dict(tpl, fuzz=b"\x00" * (messages.max_payload(topic) + 1)))
    raise ValueError(kind)


def rejected(topic: str, payload: bytes) -> bool:
    try:
        messages.decode(topic, payload)
    except messages.MessageError:
        return True
    return False


def main() -> None:
    endpoint, n = sys.argv[1], int(sys.argv[2])
    rng = random.Random(int(sys.argv[3]) if len(sys.argv) > 3 else 1)
    over = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    frames_over = len(sys.argv) > 5 and sys.argv[5] == "frames"
    kinds: Counter = Counter()
    sent: Counter = Counter()
    with Bus(BusConfig(connect=[endpoint], multicast=False), "fuzz-listen") as listen:   # closed: not our own
        tpls = templates(listen, 10.0)
    with Bus(BusConfig(connect=[endpoint], multicast=False, lossless=True), "fuzz") as bus:
        pubs = {t: bus.publisher(t) for t in messages.TOPICS}
        time.sleep(0.5)
        t0 = time.monotonic()
        for i in range(n):
            for topic in messages.TOPICS:
                # over the size limit: OVER a topic (each is the topic's limit of bytes), none on the frame topics
                # (64 MiB each) unless FRAMES_OVER
                kind = KINDS[i % len(KINDS)]
                if kind == "over the size limit" and (i // len(KINDS) >= over or (
                        messages.max_payload(topic) == messages.MAX_FRAME_BYTES and not frames_over)):
                    kind = "random bytes"
                payload = bad(topic, tpls[topic], kind, rng)
                if not rejected(topic, payload):      # never send one a subscriber may take
                    kind, payload = "random bytes", b"\xc1" + rng.randbytes(8)
                pubs[topic].put_raw(payload)
                sent[topic] += 1
                kinds[kind] += 1
        seconds = time.monotonic() - t0
        time.sleep(1.0)
    print(json.dumps({"sent": dict(sent), "kinds": dict(kinds), "seconds": round(seconds, 2),
                      "templates": sorted(t for t, m in tpls.items() if "source" in m and m["source"] != "fuzz")}))


if __name__ == "__main__":
    main()
