"""`swarmlight replay PATH`: live replay on zenoh at the recorded pace, or `--check`: feed the recorded inputs
of every service core in the recording through that core, in-process, and compare each output."""
from __future__ import annotations

import fnmatch
import importlib
import sys
import time
from collections import defaultdict

from .. import recording
from ..bus import Bus, add_bus_args, bus_config_from_args
from ..service import Stop
from .recordings import NONDETERMINISTIC, first_difference, without_resends

# service name -> its pure core
CORES = {
    "capture": "services.capture.core:CaptureCore",
    "detect": "services.detect.core:DetectCore",
    "protocol": "services.protocol.core:ProtocolCore",
    "project": "services.project.core:ProjectCore",
    "arena": "services.arena.core:ArenaCore",
    "mission": "services.mission.core:MissionCore",
}


def load_core(name: str, config: dict):
    mod, _, cls = CORES[name].partition(":")
    return getattr(importlib.import_module(mod), cls)(config)


def _selected(topic: str, globs: list[str] | None) -> bool:
    return not globs or any(fnmatch.fnmatchcase(topic, g) for g in globs)


# ---------------------------------------------------------------------------------------------- live
def live_replay(a) -> int:
    stop = Stop().install()
    msgs = [m for m in recording.read(a.path) if _selected(m.topic, a.topics)]
    if not msgs:
        print(f"replay: nothing to replay in {a.path}", file=sys.stderr)
        return 1
    t0 = msgs[0].log_time_ns
    lo = t0 + int((a.start or 0) * 1e9)
    hi = t0 + int(a.end * 1e9) if a.end is not None else None
    msgs = [m for m in msgs if m.log_time_ns >= lo and (hi is None or m.log_time_ns <= hi)]
    sent = 0
    with Bus(bus_config_from_args(a), "replay") as bus:
        bus.announce("replay")
        time.sleep(a.settle)  # let subscribers' declarations reach us before the first message
        while not stop:
            start_wall, start_log = time.monotonic(), msgs[0].log_time_ns
            for m in msgs:
                if stop:
                    break
                if not a.max:
                    due = start_wall + (m.log_time_ns - start_log) / 1e9 / a.speed
                    delay = due - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                bus.publisher(m.topic).put_raw(m.payload)
                sent += 1
            if not a.loop:
                break
        time.sleep(0.2)
    print(f"replay: published {sent} messages", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------------------- check
def check_recording(path: str) -> dict:
    """Rebuild every core from its recorded config, feed it its recorded inputs, compare its outputs."""
    recs = list(recording.read(path))
    configs: dict[str, dict] = {}
    for m in recs:
        if m.topic.endswith("/config"):
            msg = m.message()
            if msg.get("service") in CORES and msg["service"] not in configs:
                configs[msg["service"]] = msg["config"]
    report: dict = {"cores": {}, "ok": True}
    for name, cfg in sorted(configs.items()):
        core = load_core(name, cfg)
        if not getattr(core, "replayable", True):   # it read a device (a camera): its inputs are not recorded
            report["cores"][name] = {"inputs": 0, "outputs": 0, "mismatch": None, "skipped": core.replayable_why}
            continue
        recorded = defaultdict(list)
        for m in recs:
            if m.topic in core.outputs and not m.topic.startswith(NONDETERMINISTIC):
                msg = m.message()
                if msg.get("source") == name:
                    recorded[m.topic].append(msg)
        for v in recorded.values():
            v.sort(key=lambda x: x["seq"])
        produced = defaultdict(list)
        if hasattr(core, "initial"):
            for t, out in core.initial():
                produced[t].append(out)
        fed = 0
        for m in recs:
            if m.topic in core.inputs:
                fed += 1
                for t, out in core.step(m.topic, m.message()):
                    produced[t].append(out)
        result = {"inputs": fed, "outputs": sum(len(v) for v in produced.values()), "mismatch": None}
        for topic in sorted(set(recorded) | set(produced)):
            # a healed stall's re-sends left out of both: the shell re-sends (the arena's stalled frame), the
            # cores answer again; neither is part of what the run computed
            got, want = without_resends(produced.get(topic, [])), without_resends(recorded.get(topic, []))
            for i, (g, w) in enumerate(zip(got, want)):
                w2 = {k: v for k, v in w.items() if k not in ("seq", "source")}
                g2 = {k: v for k, v in g.items() if k not in ("seq", "source")}
                d = first_difference(w2, g2)
                if d:
                    result["mismatch"] = {"topic": topic, "seq": w["seq"], "field": d}
                    break
            if result["mismatch"] is None and len(got) != len(want):
                result["mismatch"] = {"topic": topic, "seq": min(len(got), len(want)),
                                      "field": f"(count: recorded {len(want)}, replayed {len(got)})"}
            if result["mismatch"]:
                report["ok"] = False
                break
        report["cores"][name] = result
    return report


def cmd_replay(a) -> int:
    if not a.check:
        return live_replay(a)
    rep = check_recording(a.path)
    if not rep["cores"]:
        print(f"replay --check: no service core config in {a.path}", file=sys.stderr)
        return 1
    for name, r in rep["cores"].items():
        if r["mismatch"]:
            mm = r["mismatch"]
            print(f"{name}: DIVERGES at {mm['topic']} seq {mm['seq']}, field {mm['field']} "
                  f"({r['inputs']} inputs fed)")
        elif r.get("skipped"):
            print(f"{name}: not checked: {r['skipped']}")
        else:
            print(f"{name}: {r['inputs']} inputs, {r['outputs']} outputs, all match")
    return 0 if rep["ok"] else 1


def register(sub) -> None:
    p = sub.add_parser("replay", help="republish a recording on zenoh, or --check it through the cores")
    p.add_argument("path")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, help="pace factor (2 = twice as fast)")
    g.add_argument("--max", action="store_true", help="as fast as possible")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--topics", nargs="+", metavar="GLOB", help="only these topics (shell globs)")
    p.add_argument("--start", type=float, help="seconds from the recording's start")
    p.add_argument("--end", type=float, help="seconds from the recording's start")
    p.add_argument("--check", action="store_true", help="feed recorded inputs through the cores and compare")
    p.add_argument("--settle", type=float, default=0.5, help=argparse_hide())
    add_bus_args(p)
    p.set_defaults(func=cmd_replay)


def argparse_hide():
    import argparse
    return argparse.SUPPRESS
