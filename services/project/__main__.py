"""`swarmlight service project --display window|null`: the projector. It owns the bit clock.

Lockstep: frames are emitted as soon as the schedule for an interval is final. Real time: one frame a refresh,
paced by vsync (`window`, pygame-ce/SDL2 full-screen on a chosen monitor) or by the clock (`null`)."""
from __future__ import annotations

import json
import time

from swarmlight import config as configmod
from swarmlight.service import main, publish_config, run_core

from .core import ProjectCore, render


def add_args(p) -> None:
    p.add_argument("--display", choices=("window", "null"), default="null")
    p.add_argument("--monitor", type=int, default=0, help="display index for --display window")
    p.add_argument("--realtime", action="store_true", help="clock frames out at the refresh (default: lockstep)")
    p.add_argument("--calibration", help="projector.json (default: [projector] calibration in the config)")
    p.add_argument("--epoch", choices=("unix", "start"), default="unix",
                   help="real time: frame 0 at the Unix epoch (stamps are wall-clock, machines in sync), or at "
                        "this service's start (the simulated arena, whose stamps count from 0)")


def load_homography(path: str) -> list:
    try:
        with open(path) as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"projector calibration {path} does not exist (run `swarmlight calibrate projector`)")
    except json.JSONDecodeError as e:
        raise ValueError(f"projector calibration {path} is not valid JSON: {e}")
    if "homography_cam_to_proj" not in doc:
        raise ValueError(f"projector calibration {path} has no field homography_cam_to_proj")
    return doc["homography_cam_to_proj"]


def core_config(cfg: dict, args) -> dict:
    path = args.calibration or cfg["projector"].get("calibration")
    if not path:
        raise ValueError("project: no projector calibration: give --calibration FILE or set projector.calibration")
    return {**configmod.core_sections(cfg, ("projector",)), "homography_cam_to_proj": load_homography(configmod.resolve_path(path)),
            "lockstep": not args.realtime}


class Window:
    """Full-screen on one monitor, vsync'd: flip() returns when the frame is on screen."""

    def __init__(self, monitor: int, size: tuple[int, int]):
        import pygame
        self.pg = pygame
        pygame.display.init()
        self.screen = pygame.display.set_mode(size, pygame.FULLSCREEN | pygame.SCALED, display=monitor, vsync=1)

    def show(self, img) -> None:
        surf = self.pg.image.frombuffer(img.tobytes(), (img.shape[1], img.shape[0]), "P")
        surf.set_palette([(i, i, i) for i in range(256)])
        self.screen.blit(surf, (0, 0))
        self.pg.display.flip()
        self.pg.event.pump()


def run(args, cfg, bus, stop) -> int:
    conf = core_config(cfg, args)
    core = ProjectCore(conf)
    publish_config(bus, "project", conf)
    window = Window(args.monitor, (core.width, core.height)) if args.display == "window" else None
    if not args.realtime:
        show = (lambda topic, msg: window.show(render(msg))) if window is not None else None
        run_core(bus, core, stop, on_output=show)
        return 0
    inbox = bus.inbox(list(core.inputs))
    bus.announce("project")
    t0 = time.time_ns() if args.epoch == "start" else 0
    period_ns = 1e9 / core.refresh_hz
    while not stop:
        while (item := inbox.get(timeout=0)) is not None:
            core.step(*item)
        index = core.frame_of(time.time_ns() - t0) + 1
        for topic, msg in core.tick(index):
            if window is not None:
                window.show(render(msg))   # vsync: returns at the refresh
            else:
                time.sleep(max(0.0, (t0 + index * period_ns - time.time_ns()) / 1e9))
            bus.put(topic, msg)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("project"))
