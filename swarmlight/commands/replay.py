"""`swarmlight replay PATH`: live replay on zenoh at the recorded pace (never dropping a message: a file has no
stale frames), or `--check`: feed the recorded inputs of every service core in the recording through that core,
in-process, and compare each output (swarmlight/replaycheck.py; `--set` what-if, `--write` the result)."""
from __future__ import annotations

import fnmatch
import sys
import time

from .. import recording
from ..bus import Bus, add_bus_args, bus_config_from_args
from ..config import ConfigError
from ..replaycheck import Session, check_session, write_session
from ..service import Stop


def _selected(topic: str, globs: list[str] | None) -> bool:
    return not globs or any(fnmatch.fnmatchcase(topic, g) for g in globs)


# ---------------------------------------------------------------------------------------------- live
def live_replay(a) -> int:
    stop = Stop().install()
    msgs = [m for m in recording.read(a.path, ours=True) if _selected(m.topic, a.topics)]
    if not msgs:
        print(f"replay: nothing to replay in {a.path}", file=sys.stderr)
        return 1
    t0 = msgs[0].log_time_ns
    lo = t0 + int((a.start or 0) * 1e9)
    hi = t0 + int(a.end * 1e9) if a.end is not None else None
    msgs = [m for m in msgs if m.log_time_ns >= lo and (hi is None or m.log_time_ns <= hi)]
    sent = 0
    bus_cfg = bus_config_from_args(a)
    bus_cfg.lossless = True     # every message arrives: camera frames block rather than drop, --max too
    with Bus(bus_cfg, "replay") as bus:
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
def print_check(rep: dict) -> None:
    if rep["truncated"]:
        print(f"recording truncated: {rep['truncated']}; checked what is there")
    for name, r in rep["cores"].items():
        how = " (in the order its input log gives)" if r.get("input_log") else ""
        if r.get("skipped"):
            print(f"{name}: not checked: {r['skipped']}" + (f" [{r['config']}]" if r.get("config") else ""))
            continue
        if rep["whatif"]:
            parts = []
            for topic, t in r["topics"].items():
                if t["changed"]:
                    f = t["first"]
                    parts.append(f"{topic}: {t['changed']} of {max(t['recorded'], t['replayed'])} messages changed, "
                                 f"first at seq {f['seq']}, field {f['field']}")
                else:
                    parts.append(f"{topic}: unchanged ({t['compared']} messages)")
            print(f"{name}: " + ("; ".join(parts) or "no outputs"))
        elif r["mismatch"]:
            mm = r["mismatch"]
            print(f"{name}: DIVERGES at {mm['topic']} seq {mm['seq']}, field {mm['field']} "
                  f"({r['inputs']} inputs fed{how})")
        else:
            lost = sum(t.get("not_recorded", 0) for t in r["topics"].values())
            after = sum(t.get("after_end", 0) for t in r["topics"].values())
            print(f"{name}: {r['inputs']} inputs{how}, {r['outputs']} outputs, all match"
                  + (f" ({lost} lost before the recorder got them: not compared)" if lost else "")
                  + (f" ({after} answering its last input came after the recording ended)" if after else ""))
        if r.get("stopped"):
            print(f"{name}: checked up to where its input ends: {r['stopped']}")


def cmd_replay(a) -> int:
    if not a.check:
        if a.set or a.write:
            print("replay: --set and --write go with --check", file=sys.stderr)
            return 2
        return live_replay(a)
    try:
        s = Session.read(a.path)
        rep = check_session(s, a.set)
    except ConfigError as e:
        print(f"replay --check: {e}", file=sys.stderr)
        return 2
    if not rep["cores"]:
        print(f"replay --check: no service core config in {a.path}", file=sys.stderr)
        return 1
    if rep["whatif"]:
        print(f"what-if {' '.join(rep['whatif'])}: where the outputs change (the world replayed as recorded)")
    print_check(rep)
    if a.write:
        n = write_session(s, rep, a.write)
        print(f"wrote {n} messages to {a.write}")
    return 0 if rep["ok"] else 1


def register(sub) -> None:
    p = sub.add_parser("replay", help="republish a recording on zenoh, or --check it through the cores")
    p.add_argument("path", help="a recording (MCAP) made by `swarmlight up` or `swarmlight record`")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, help="pace factor (2 = twice as fast)")
    g.add_argument("--max", action="store_true", help="as fast as possible")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument("--topics", nargs="+", metavar="GLOB", help="only these topics (shell globs)")
    p.add_argument("--start", type=float, help="seconds from the recording's start")
    p.add_argument("--end", type=float, help="seconds from the recording's start")
    p.add_argument("--check", action="store_true", help="feed recorded inputs through the cores and compare")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="with --check: run the cores with this config value instead (what-if; repeatable)")
    p.add_argument("--write", metavar="OUT.mcap", help="with --check: write the recomputed session")
    p.add_argument("--settle", type=float, default=0.5, help=argparse_hide())
    add_bus_args(p)
    p.set_defaults(func=cmd_replay)


def argparse_hide():
    import argparse
    return argparse.SUPPRESS
