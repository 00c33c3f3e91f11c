"""`swarmlight service project --display window|null`: the projector. It owns the bit clock.

Lockstep: frames are emitted as soon as the schedule for an interval is final. Real time: one frame a refresh,
paced by vsync (`window`, pygame-ce/SDL2 full-screen on a chosen monitor) or by the clock (`null`)."""
from __future__ import annotations

import json
import time

from swarmlight import config as configmod
from swarmlight.service import main, publish_config, run_core

from .core import ProjectCore, render
from .image import draw_frame_code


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
    """No calibration (no --calibration, projector.calibration ""): the service starts all the same, shows no
    spots, and takes the homography from a swarm/app/calibration message (`up`'s first-run calibration)."""
    path = args.calibration or cfg["projector"].get("calibration")
    h = load_homography(configmod.resolve_path(path)) if path else None
    return {**configmod.core_sections(cfg, ("projector",)), "homography_cam_to_proj": h,
            "lockstep": not args.realtime}


class Window:
    """Full-screen on one monitor, vsync'd: flip() returns when the frame is on screen."""

    def __init__(self, monitor: int, size: tuple[int, int], frame_code: bool = True):
        import pygame
        self.frame_code = frame_code
        self.pg = pygame
        pygame.display.init()
        self.screen = pygame.display.set_mode(size, pygame.FULLSCREEN | pygame.SCALED, display=monitor, vsync=1)

    def show(self, img, index: int | None = None) -> None:
        if self.frame_code and index is not None:
            draw_frame_code(img, index)
        surf = self.pg.image.frombuffer(img.tobytes(), (img.shape[1], img.shape[0]), "P")
        surf.set_palette([(i, i, i) for i in range(256)])
        self.screen.blit(surf, (0, 0))
        self.pg.display.flip()
        self.pg.event.pump()


def run(args, cfg, bus, stop) -> int:
    conf = core_config(cfg, args)
    core = ProjectCore(conf)
    publish_config(bus, "project", conf)
    window = Window(args.monitor, (core.width, core.height), bool(cfg["projector"].get("frame_code", True))) \
        if args.display == "window" else None
    if not args.realtime:
        show = (lambda topic, msg: window.show(render(msg), msg["frame_index"])) if window is not None else None
        run_core(bus, core, stop, on_output=show)
        return 0
    inbox = bus.inbox(list(core.inputs))
    bus.announce("project")
    t0 = time.time_ns() if args.epoch == "start" else 0
    period_ns = 1e9 / core.refresh_hz
    index = core.frame_of(time.time_ns() - t0)
    while not stop:
        index += 1                                 # every index once, in order, each at its own refresh
        index = max(index, core.frame_of(time.time_ns() - t0) - 1)   # ... unless far behind: the present
        time.sleep(max(0.0, (t0 + index * period_ns - time.time_ns()) / 1e9))
        while (item := inbox.get(timeout=0)) is not None:
            core.step(*item)
        for topic, msg in core.tick(index):
            if window is not None:
                window.show(render(msg), index)
            bus.put(topic, msg)
    return 0


if __name__ == "__main__":
    raise SystemExit(main("project"))
