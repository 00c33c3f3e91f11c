"""`swarmlight router`: a zenoh router (eclipse-zenoh's own router mode) for sites that want one, and for the
compose file's topology. It announces itself with a liveliness token ("router") and stops cleanly on SIGTERM.

Secure: `swarmlight router --zenoh-config KEYS/router.json5 --listen tls/0.0.0.0:7447` (see docs/security.md);
set RUST_LOG=zenoh::net::routing::interceptor::access_control=trace to see every refused publication."""
from __future__ import annotations

import sys

from ..bus import Bus, add_bus_args, bus_config_from_args, zenoh
from ..service import Stop

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def run_router(a) -> int:
    zenoh.init_log_from_env_or("error")
    cfg = bus_config_from_args(a)
    if a.mode != "router":
        print(f"router: ignoring --mode {a.mode} (SWARM_MODE?): a router runs in zenoh's router mode",
              file=sys.stderr)
    cfg.mode = "router"
    cfg.listen = cfg.listen or [DEFAULT_LISTEN]
    stop = Stop().install()
    with Bus(cfg, "router") as bus:
        bus.announce("router")
        print(f"router {bus.session.zid()} listening on {', '.join(cfg.listen)}"
              + (f", connected to {', '.join(cfg.connect)}" if cfg.connect else ""), file=sys.stderr, flush=True)
        while not stop:
            stop.wait(0.5)
    print("router stopped", file=sys.stderr, flush=True)
    return 0


def register(sub) -> None:
    p = sub.add_parser("router", help=f"run a zenoh router (default --listen {DEFAULT_LISTEN})")
    add_bus_args(p)
    p.set_defaults(func=run_router, mode="router")
