"""The imperative shell every service shares: its command line, one bus session, a clean stop, and the one loop
(swarmlight/loop.py run_core) that steps its pure core.

`swarmlight service NAME` (and `python -m services.NAME`) land here; each services/NAME/__main__.py says
how to build its core and which extra options it takes.
"""
from __future__ import annotations

import argparse
import faulthandler
import importlib
import os
import signal
import sys
import time

from . import config as configmod, logs, messages, tiles, topics
from .bus import Bus, BusConfig, add_bus_args, bus_config_from_args

STOP_GRACE_S = 8.0   # a service's clean shutdown; under `up`'s 10 s before it kills the process group


class Stop:
    """Set by SIGTERM / SIGINT: the loop ends and the session closes cleanly. The handler only sets a flag
    (anything more, an Event's lock, can deadlock when a second signal lands inside the first handler) and,
    with `grace_s`, arms faulthandler's watchdog: a shutdown that hangs (a bus session closing towards a
    router that is gone, say) prints every thread's stack to the log and ends the process after grace_s,
    so a stop request always ends the process."""

    def __init__(self, grace_s: float | None = None) -> None:
        self.flag = False
        self.grace_s = grace_s

    def _set(self, *_) -> None:
        if not self.flag and self.grace_s:
            faulthandler.dump_traceback_later(self.grace_s, exit=True)
        self.flag = True

    def install(self) -> "Stop":
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._set)
        die_with_parent()
        return self

    def wait(self, seconds: float) -> bool:
        """Sleep up to `seconds`, waking early when stopped; True when stopped."""
        end = time.monotonic() + seconds
        while not self.flag and (left := end - time.monotonic()) > 0:
            time.sleep(min(0.05, left))
        return self.flag

    def __bool__(self) -> bool:
        return self.flag


def die_with_parent() -> None:
    """Started by `swarmlight up` (SWARM_PARENT_PID set): if `up` is killed, even by SIGKILL or a closed pipe,
    the kernel sends us SIGTERM (Linux PR_SET_PDEATHSIG), so no service is left behind."""
    parent = os.environ.get("SWARM_PARENT_PID")
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    if os.getppid() != int(parent):                                # it died before we could ask
        os.kill(os.getpid(), signal.SIGTERM)


def publish_config(bus: Bus, name: str, cfg: dict, wait_s: float = 1.5) -> None:
    """At startup (after waiting a little for a subscriber such as the recorder), and the same message again to
    each recorder this session sees: those alive already (the first put can go before every subscriber is known
    here) and each that appears later (one on another host whose link came up after this service started: a Pi
    side started first). Without it a recording could hold no config of this lifetime, and replay could not
    rebuild the core. Each copy carries this lifetime (zenoh attachment): a recorder keeps one per lifetime."""
    pub = bus.publisher(topics.config(name))
    pub.wait_matched(wait_s)
    life = f"{bus.session.zid()}".encode()
    payload = messages.pack(pub.put({"stamp_ns": 0, "service": name, "config": cfg}, attachment=life))

    def again() -> None:
        pub.wait_matched(wait_s)
        try:
            pub.put_raw(payload, attachment=life)
        except Exception:
            if not bus.closed:          # a recorder seen as this service closes its bus: nothing to send it
                raise
    bus.on_arrival(topics.RECORDER, again)


def service_parser(name: str, description: str | None = None) -> argparse.ArgumentParser:
    from .helptext import Parser
    p = Parser(prog=f"swarmlight service {name}", description=description)
    add_bus_args(p)
    configmod.add_config_args(p)
    logs.add_args(p)
    return p


def shell_module(name: str):
    if name not in topics.SERVICES:
        raise ValueError(f"no service {name!r}: the services are {', '.join(topics.SERVICES)}")
    return importlib.import_module(f"services.{name}.__main__")


def parser_for(name: str) -> argparse.ArgumentParser:
    """Service NAME's whole command line (`swarmlight service NAME --help`): the bus and config options and its
    own, described by the first paragraph of its shell's docstring."""
    mod = shell_module(name)
    p = service_parser(name, (mod.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ") or None)
    mod.add_args(p)
    return p


def main(name: str, argv: list[str] | None = None) -> int:
    """Start service NAME with its own options."""
    return run_parsed(name, parser_for(name).parse_args(argv))


def run_parsed(name: str, args: argparse.Namespace) -> int:
    """Start service NAME with its parsed options (service_parser's and its own)."""
    mod = shell_module(name)
    logs.setup(getattr(args, "log_level", None) or "info")
    cfg = configmod.load(args.config, args.set)
    stop = Stop(STOP_GRACE_S).install()
    bus_cfg: BusConfig = bus_config_from_args(args)
    # a tiled arena's instance of a per-tile service publishes as itself (detect-2: docs/tiles.md)
    who = name if getattr(args, "tile", None) is None else tiles.instance(name, args.tile)
    with Bus(bus_cfg, who) as bus:
        return int(mod.run(args, cfg, bus, stop) or 0)
