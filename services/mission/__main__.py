"""`swarmlight service mission`: the default mission (commands for every robot seen)."""
from swarmlight.floor import read_arena_frame
from swarmlight.loop import run_core
from swarmlight.priority import raise_priority
from swarmlight.service import main, publish_config
from swarmlight.tiles import reading_fused

from .core import MissionCore, core_config


def add_args(p) -> None:
    pass


def run(args, cfg, bus, stop) -> int:
    conf = core_config(cfg)
    # the floor frame of its safety filter: the arena frame file where there is one (hardware: `swarmlight
    # calibrate arena`), read here (the core reads no file); else, on the simulated arena, fitted from the truth
    frame = read_arena_frame(cfg)
    if frame is not None:
        conf["mission"] = {**conf["mission"], "arena_frame": frame}
    core, conf = reading_fused(MissionCore, conf, cfg)     # a tiled arena: fuse's detections
    publish_config(bus, "mission", conf)
    if not bus.config.lossless:       # real time: its answers are on the loop's path (the command's start)
        raise_priority()
    # real time: the newest camera frame's detections only, as the Swarm's loop (a mission behind its frames would
    # plan on old poses); lockstep: every frame, each waits for its answer
    run_core(bus, core, stop, latest_only=() if bus.config.lossless else (core.inputs[0],), on_path=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("mission"))
