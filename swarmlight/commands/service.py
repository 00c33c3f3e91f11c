"""`swarmlight service NAME [options]`: start one service on its own (as compose.yaml and a second machine do)."""
from __future__ import annotations

import argparse

from ..service import SERVICE_NAMES, main as service_main


def register(sub) -> None:
    p = sub.add_parser("service", help="start one service: " + ", ".join(SERVICE_NAMES), add_help=False,
                       description="Start one service. `swarmlight service NAME --help` lists its options.")
    p.add_argument("name", choices=SERVICE_NAMES)
    p.add_argument("rest", nargs=argparse.REMAINDER)
    p.set_defaults(func=lambda a: service_main(a.name, a.rest))
