"""`swarmlight status`: every running service, its host and its uptime (from their liveliness tokens)."""
from __future__ import annotations

import json

from ..bus import Bus, add_bus_args, bus_config_from_args


def cmd_status(a) -> int:
    with Bus(bus_config_from_args(a), "status") as bus:
        live = bus.alive(a.timeout)
    if a.json:
        print(json.dumps(live, indent=2))
        return 0
    if not live:
        print("no service is running on this bus")
        return 1
    print(f"{'service':10} {'host':20} {'pid':>8} {'uptime':>10}")
    for r in live:
        print(f"{r['service']:10} {r['host']:20} {r['pid']:8d} {r['uptime_s']:9.1f}s")
    return 0


def register(sub) -> None:
    p = sub.add_parser("status", help="list the running services (host, uptime)")
    p.add_argument("--json", action="store_true", help="print the list as JSON")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for answers")
    add_bus_args(p)
    p.set_defaults(func=cmd_status)
