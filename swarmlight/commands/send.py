"""`swarmlight send ROBOT --left L --right R --ms D`: ask a running system to send one command, and print the
outcome when the link reports it (acked after N tries, or failed and why)."""
from __future__ import annotations

import os
import queue
import sys
import time

from ..bus import Bus, add_bus_args, bus_config_from_args
from .. import topics


def robots_seen(status: dict) -> list[int]:
    """The robots a swarm/protocol/status message counts as seen (not stale)."""
    return sorted(r["robot"] for r in status.get("robots", []) if not r.get("stale"))


def cmd_send(a) -> int:
    rid = f"send-{os.getpid()}-{time.time_ns()}"
    events: "queue.Queue[dict]" = queue.Queue()
    status: "queue.Queue[dict]" = queue.Queue()
    with Bus(bus_config_from_args(a), "send") as bus:
        bus.subscribe(topics.PROTOCOL_LINK, lambda t, m: events.put(m) if m.get("command_id") == rid else None)
        bus.subscribe(topics.PROTOCOL_STATUS, lambda t, m: status.put(m))
        missing = bus.wait_for(["protocol"], a.wait)
        if missing:
            print("send: no protocol service is running on this bus", file=sys.stderr)
            return 2
        try:
            seen = robots_seen(status.get(timeout=a.wait))
        except queue.Empty:
            print(f"send: no robot status from protocol within {a.wait}s (swarm/protocol/status)", file=sys.stderr)
            return 2
        if a.robot not in seen:
            print(f"send: robot {a.robot} is not seen; the robots seen are "
                  f"{', '.join(map(str, seen)) if seen else 'none'}", file=sys.stderr)
            return 2
        bus.publisher(topics.APP_COMMAND).wait_matched(a.wait)   # protocol's subscription has reached us
        bus.put(topics.APP_COMMAND, {"stamp_ns": time.time_ns(), "tick_stamp_ns": None, "commands": [
            {"robot": a.robot, "left": a.left, "right": a.right, "duration_ms": a.ms, "layout": a.layout,
             "request_id": rid}]})
        deadline = time.monotonic() + a.timeout
        while time.monotonic() < deadline:
            try:
                e = events.get(timeout=0.1)
            except queue.Empty:
                continue
            if e["event"] == "acked":
                tries = e.get("attempt", 1)
                print(f"robot {a.robot}: acked after {tries} tr{'y' if tries == 1 else 'ies'}")
                return 0
            if e["event"] == "failed":
                print(f"robot {a.robot}: failed after {e.get('attempt')} tries: {e.get('reason')}")
                return 1
            if a.verbose:
                print(f"  {e['event']}: attempt {e.get('attempt')} expected {e.get('expected')} seen {e.get('seen')}")
    print(f"robot {a.robot}: no outcome within {a.timeout}s", file=sys.stderr)
    return 1


def register(sub) -> None:
    p = sub.add_parser("send", help="send one motion command to a robot of a running system")
    p.add_argument("robot", type=int, help="the robot's id (its tag id)")
    p.add_argument("--left", type=int, required=True, help="left wheel speed -7..7")
    p.add_argument("--right", type=int, required=True, help="right wheel speed -7..7")
    p.add_argument("--ms", type=int, required=True, help="duration, 100..800 ms")
    p.add_argument("--layout", choices=("motion8", "wheels11"), default=None,
                   help="the frame's layout (default: the system's, [link] layout)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the link's outcome")
    p.add_argument("--wait", type=float, default=3.0, help="seconds to wait for the protocol service")
    p.add_argument("-v", "--verbose", action="store_true", help="print every link event of the command")
    add_bus_args(p)
    p.set_defaults(func=cmd_send)
