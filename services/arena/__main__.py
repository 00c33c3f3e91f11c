"""`swarmlight service arena`: the simulated arena, standing in for camera, projector and robots.

Lockstep (default): it waits until the services named by --await are alive, publishes camera frame 0, and
then advances simulated time only as the projector frames arrive, so the closed loop is the same on every run.
If no projector frame comes for --stall-s (a service died and is being restarted), it sends its last camera
frame again, so the loop picks up where it stopped."""
import sys
import time

from swarmlight import config as configmod
from swarmlight.service import main, publish_config, run_core

from .core import ArenaCore


def add_args(p) -> None:
    p.add_argument("--await", dest="await_", default="capture,detect,protocol,project",
                   help="comma-separated services to wait for before the first frame")
    p.add_argument("--await-timeout", type=float, default=60.0)
    p.add_argument("--stall-s", type=float, default=5.0)
    p.add_argument("--robots", type=int)
    p.add_argument("--seed", type=int)


def core_config(cfg: dict, args=None) -> dict:
    conf = configmod.core_sections(cfg, ("arena", "projector", "camera", "robot_types", "link"))
    conf["arena"] = dict(conf["arena"])
    if args is not None and args.robots is not None:
        conf["arena"]["robots"] = args.robots
    if args is not None and args.seed is not None:
        conf["arena"]["seed"] = args.seed
    return conf


def run(args, cfg, bus, stop) -> int:
    conf = core_config(cfg, args)
    core = ArenaCore(conf)
    publish_config(bus, "arena", conf)
    bus.announce("arena")
    wanted = [s for s in args.await_.split(",") if s]
    missing = bus.wait_for(wanted, args.await_timeout)
    if missing:
        print(f"[arena] gave up waiting for {', '.join(missing)}", file=sys.stderr)
        return 1
    time.sleep(0.3)  # the subscribers' declarations travel with their tokens; leave them a moment
    last = core.initial()
    for topic, msg in last:
        bus.put(topic, msg)
    state = {"t": time.monotonic(), "last": last, "resent": 0}

    def on_output(topic, msg):
        state["t"] = time.monotonic()
        if topic == "swarm/arena/frame":
            state["last"] = [(topic, msg)]

    def on_idle():
        ended = core.end_ns is not None and state["last"] and state["last"][0][1]["stamp_ns"] >= core.end_ns
        if not ended and time.monotonic() - state["t"] > args.stall_s:
            state["t"] = time.monotonic()
            state["resent"] += 1
            print(f"[arena] no projector frame for {args.stall_s}s: sending camera frame again "
                  f"({state['resent']} times)", file=sys.stderr, flush=True)
            return list(state["last"])
        return []

    run_core(bus, core, stop, on_idle=on_idle, on_output=on_output)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("arena"))
