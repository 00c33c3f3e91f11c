"""`swarmlight record PATH [--topics KEYEXPR...]`: every message on the bus into an MCAP file."""
from __future__ import annotations

import sys
import time

from ..bus import Bus, add_bus_args, bus_config_from_args
from ..recorder import OWN_TELEMETRY, Recorder
from ..service import Stop
from ..topics import ALL, RECORDER


def run(args) -> int:
    stop = Stop(grace_s=25.0).install()   # writing out what is queued; `up` gives the recorder 30 s
    with Bus(bus_config_from_args(args), RECORDER) as bus:
        rec = Recorder(bus, args.path, args.topics or [ALL]).start()
        bus.announce(RECORDER)
        print(f"recording {', '.join(args.topics or [ALL])} into {args.path}", file=sys.stderr, flush=True)
        t_end = time.monotonic() + args.duration if args.duration else None
        while not stop and (t_end is None or time.monotonic() < t_end):
            if not stop.wait(1.0):
                counters = {"received": rec.received, "written": rec.writer.written,
                            **{f"rejected:{k}": n for k, n in bus.rejected.items()}}
                bus.put(OWN_TELEMETRY, {"stamp_ns": time.time_ns(), "times_ms": {}, "ref_stamp_ns": None,
                                        "counters": counters})
        rec.stop()
    lost = sum(rec.gaps.values())
    print(f"record: received {rec.received}, written {rec.writer.written} messages "
          f"({rec.writer.bytes / 1e6:.1f} MB); {lost} missing by seq"
          + (f" ({dict(rec.gaps)})" if lost else "")
          + (f"; {rec.repeats} config(s) sent again that it had, dropped" if rec.repeats else "")
          + (f"; {sum(bus.rejected.values())} malformed, dropped ({dict(bus.rejected)})" if bus.rejected else ""),
          file=sys.stderr, flush=True)
    return 0


def register(sub) -> None:
    p = sub.add_parser("record", help="record the bus to MCAP")
    p.add_argument("path", help="the MCAP file to write")
    p.add_argument("--topics", nargs="+", metavar="KEYEXPR", help="key expressions (default swarm/**)")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    add_bus_args(p)
    p.set_defaults(func=run)
