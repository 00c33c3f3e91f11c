"""`swarmlight service NAME [options]`: start one service on its own (as compose.yaml and a second machine do)."""
from __future__ import annotations

import argparse
import sys

from ..service import main as service_main
from ..topics import SERVICES


def run(a, p: argparse.ArgumentParser) -> int:
    """`service --help` (no NAME): this command's help, which lists the services; `service NAME --help` is the
    service's own (its options), so --help is only this command's when no NAME comes before it."""
    if a.name is None:
        if a.help:
            p.print_help()
            return 0
        p.print_usage(sys.stderr)
        print(f"swarmlight service: give a service: {', '.join(SERVICES)} (`swarmlight service NAME --help` "
              f"for its options)", file=sys.stderr)
        return 2
    return service_main(a.name, a.rest)


def register(sub) -> None:
    p = sub.add_parser("service", help="start one service: " + ", ".join(SERVICES), add_help=False,
                       description="Start one service on its own, as compose.yaml and a second machine do. "
                                   "`swarmlight service NAME --help` lists its options.")
    p.add_argument("-h", "--help", action="store_true", help="show this help (the services' own: service NAME "
                   "--help) and exit")
    p.add_argument("name", nargs="?", choices=SERVICES, help="the service: " + ", ".join(SERVICES))
    p.add_argument("rest", nargs=argparse.REMAINDER, help="the service's own options (service NAME --help)")
    p.set_defaults(func=lambda a: run(a, p))
