"""`swarmlight service NAME [options]`: start one service on its own (as compose.yaml and a second machine do)."""
from __future__ import annotations

import argparse

from ..service import main as service_main
from ..topics import SERVICES


def register(sub) -> None:
    p = sub.add_parser("service", help="start one service: " + ", ".join(SERVICES), add_help=False,
                       description="Start one service. `swarmlight service NAME --help` lists its options.")
    p.add_argument("name", choices=SERVICES)
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=lambda a: service_main(a.name, a.rest))
