"""The paper's charging workflow on the Swarm API: a robot that turns red goes to the oven, charges (orange) and
returns to its task (swarmlight/app/keep_alive.py).

    swarmlight up --sim --robots 16 --listen tcp/127.0.0.1:7447 &
    python examples/keep_alive.py --connect tcp/127.0.0.1:7447 [--seconds S] [--set keep_alive.slots=2]
"""
from __future__ import annotations

import argparse
import json

from swarmlight import Swarm
from swarmlight.app import keep_alive


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--secure", metavar="KEYS", help="a secured bus: the keys folder (identity --identity)")
    p.add_argument("--identity", default="app")
    p.add_argument("--config", metavar="FILE.toml")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--seconds", type=float, help="wall seconds to run (default: until Ctrl-C)")
    p.add_argument("--log", metavar="PATH.json", help="write the policy's events here at the end")
    a = p.parse_args(argv)
    with Swarm(a.connect or None, secure=a.secure, identity=a.identity, config=a.config, sets=a.set,
               wait_s=30.0) as swarm:
        try:
            policy = keep_alive.run(swarm, seconds=a.seconds)
        except KeyboardInterrupt:
            return 0
    if a.log:
        with open(a.log, "w") as f:
            json.dump({"log": policy.log, "given_up": sorted(policy.given_up)}, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
