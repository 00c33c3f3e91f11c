"""`swarmlight service protocol`: detections + command requests -> bit schedule, link events, robot status."""
from swarmlight import logs
from swarmlight.loop import run_core
from swarmlight.priority import PATH_PRIORITY, raise_priority
from swarmlight.service import main, publish_config
from swarmlight.tiles import reading_fused

from .core import ProtocolCore, core_config


def add_args(p) -> None:
    p.add_argument("--realtime", action="store_true", help="apply commands as they arrive (default: lockstep join)")
    p.add_argument("--epoch", choices=("unix", "start"), default="unix",
                   help="real time: camera stamps are wall-clock (a camera: follow what the projector presented, "
                        "retry packets with a missed refresh), or frame time from 0 (the simulated arena)")


def run(args, cfg, bus, stop) -> int:
    conf = core_config(cfg, args.realtime, args.epoch)
    core, conf = reading_fused(ProtocolCore, conf, cfg)    # a tiled arena: fuse's detections
    publish_config(bus, "protocol", conf)
    if args.realtime:      # cheap and on the loop's path: ahead of the machine where allowed
        logs.get("protocol").info("at %s", raise_priority(deadline=True, fifo_priority=PATH_PRIORITY,
                                                          all_threads=True))
    run_core(bus, core, stop)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("protocol"))
