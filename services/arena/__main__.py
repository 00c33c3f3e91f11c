"""`swarmlight service arena`: the simulated arena, standing in for camera, projector and robots.

Lockstep (default): it waits until the services named by --await are alive, publishes camera frame 0, and
then advances simulated time only as the projector frames arrive, so the closed loop is the same on every run.
If no projector frame comes for --stall-s (a service died and is being restarted), it sends its last camera
frame again, so the loop picks up where it stopped.

Real time (--realtime): the projector's frames come at its refresh, whatever the machine can do. Every one is
applied (the robots need every bit), but a camera frame is rendered only when it is the newest due: frames
the arena could not render in time are dropped (their truth is still published), as a slow camera drops frames,
so what the camera shows is never older than one render (why: docs/realtime.md)."""
import time

from swarmlight import logs, tiles
from swarmlight.loop import Shutter, Stalls, run_core
from swarmlight.priority import raise_priority
from swarmlight.service import main, publish_config

from .core import SHUTTER_TOPIC, core_config
from .tiled import STALL_TOPIC, arena_core
from .stall import Resend


def add_args(p) -> None:
    p.add_argument("--await", dest="await_", default="capture,detect,protocol,project",
                   help="comma-separated services to wait for before the first frame")
    p.add_argument("--await-timeout", type=float, default=60.0, metavar="S",
                   help="give up (exit 1) when those services are not all alive within S seconds")
    p.add_argument("--stall-s", type=float, default=5.0, metavar="S", help="lockstep: send the last camera frame "
                   "again when no projector frame came for S wall seconds (a service restarted)")
    p.add_argument("--realtime", action="store_true", help="the projector's frames come at its refresh: camera "
                   "frames the arena cannot render in time are dropped")
    p.add_argument("--robots", type=int, metavar="N", help="robots on the floor (default [arena] robots)")
    p.add_argument("--seed", type=int, metavar="K", help="where they start, the camera's noise (default [arena] seed)")


def run(args, cfg, bus, stop) -> int:
    conf = core_config(cfg, args.robots, args.seed, args.realtime)
    core = arena_core(conf)              # tiled with [tiles] layout (services/arena/tiled.py)
    publish_config(bus, "arena", conf)
    bus.announce("arena")
    missing = bus.wait_for([s for s in args.await_.split(",") if s], args.await_timeout)
    if missing:
        logs.get("arena").error("gave up waiting for %s", ", ".join(missing))
        return 1
    time.sleep(0.3)  # the subscribers' declarations travel with their tokens; leave them a moment
    first = core.initial()
    for topic, msg in first:
        bus.put(topic, msg)
    if args.realtime:
        raise_priority()
    stalls = None
    if getattr(core, "waiting", None) is not None:      # a tiled arena: a projector whose host died is left out
        stalls = Stalls(bus, STALL_TOPIC, [tiles.instance("project", k) for k in range(core.grid.count)],
                        args.stall_s)
    run_core(bus, core, stop, Shutter(SHUTTER_TOPIC) if args.realtime else Resend(first, args.stall_s, stalls))
    return 0


if __name__ == "__main__":
    raise SystemExit(main("arena"))
