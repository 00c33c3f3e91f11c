"""`swarmlight service project --display window|null`: the projector. It owns the bit clock.

Lockstep: frames are emitted as soon as the schedule for an interval is final. Real time: one frame a refresh, each
index exactly once, paced by vsync (`window`, pygame-ce/SDL2 full-screen on a chosen monitor, the period measured
from the display) or by the clock at [projector] refresh_hz (`null`, or a display without vsync such as Xvfb).
The window draws the frame code (swarmlight/projector_image.py) over every frame it presents ([projector] frame_code).
`--display window` with no display is a named error before the service is announced (exit 2)."""
from __future__ import annotations

import json
import sys
import time

from swarmlight import config as configmod
from swarmlight.service import main, publish_config, raise_bus_threads, raise_priority, run_core

from swarmlight.inputlog import InputLog
from swarmlight.projector_image import draw_frame_code, render
from swarmlight import topics

from .core import TICK, Pacer, ProjectCore, core_config, vsync_period


def add_args(p) -> None:
    p.add_argument("--display", choices=("window", "null"), default="null", help="a full-screen window on the "
                   "projector's display, or none (the simulated arena takes the frames from the bus)")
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


def shell_core_config(cfg: dict, args) -> dict:
    """The core's config with the calibration file read. No calibration (no --calibration, projector.calibration
    ""): the service starts all the same, shows no spots, and takes the homography from a swarm/app/calibration
    message (`up`'s first-run calibration)."""
    path = args.calibration or cfg["projector"].get("calibration")
    h = load_homography(configmod.resolve_path(path)) if path else None
    return core_config(cfg, h, lockstep=not args.realtime)


class DisplayError(RuntimeError):
    """`--display window` with no display to show it on."""


OFFSCREEN_DRIVERS = ("dummy", "offscreen", "evdev")   # SDL video drivers that show nothing


class Window:
    """Full-screen on one monitor, vsync'd where the display has it: then show() returns when the frame is on
    screen. A real display or a named error (DisplayError): never one of SDL's off-screen drivers."""

    def __init__(self, monitor: int, size: tuple[int, int]):
        import os
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame
        self.pg = pygame
        where = f"DISPLAY={os.environ.get('DISPLAY', '(unset)')}"
        driver = os.environ.get("SDL_VIDEODRIVER")
        if driver in OFFSCREEN_DRIVERS:
            raise DisplayError(f"--display window: SDL_VIDEODRIVER={driver} shows nothing; unset it and give a "
                               f"display ({where})")
        try:
            pygame.display.init()
        except pygame.error as e:
            raise DisplayError(f"--display window: no display to open ({where}): {e}") from None
        if pygame.display.get_driver() in OFFSCREEN_DRIVERS:
            got = pygame.display.get_driver()
            pygame.display.quit()
            raise DisplayError(f"--display window: SDL found only its {got} driver, which shows nothing ({where})")
        n = pygame.display.get_num_displays()
        if not 0 <= monitor < n:
            pygame.display.quit()
            raise DisplayError(f"--display window: no monitor {monitor} (this display has {n}: 0..{n - 1})")
        flags = pygame.FULLSCREEN | pygame.SCALED
        try:
            self.screen = pygame.display.set_mode(size, flags, display=monitor, vsync=1)
        except pygame.error:      # no vsync on this display (Xvfb): paced by the clock instead
            self.screen = pygame.display.set_mode(size, flags, display=monitor)
        pygame.mouse.set_visible(False)
        self.monitor, self.size = monitor, size
        self.palette = [(i, i, i) for i in range(256)]
        self.vsync, self.prev = True, None

    def show(self, img) -> None:
        surf = self.pg.image.frombuffer(img, (img.shape[1], img.shape[0]), "P")
        surf.set_palette(self.palette)
        # the whole frame, also without vsync: on Xvfb a flip took 1.5-2.3 ms where updating only the changed 32 px
        # tiles took 2.4-3.6 ms for a few spots and 8-9 ms (up to 24) when the whole picture changed (the board
        # taken away: 3 refreshes missed, each a projector frame shown twice)
        self.screen.blit(surf, (0, 0))
        self.pg.display.flip()
        self.prev = img
        self.pg.event.pump()

    def vsync_period_ns(self, nominal_ns: float, flips: int = 10) -> float | None:
        """The display's refresh period measured over a few black frames, or None when flip() does not wait for
        a refresh (no vsync: Xvfb, a driver without it)."""
        import numpy as np
        black = np.zeros((self.screen.get_height(), self.screen.get_width()), np.uint8)
        times = []
        for _ in range(flips):
            self.show(black)
            times.append(time.monotonic_ns())
        period = vsync_period([b - a for a, b in zip(times[2:], times[3:])], nominal_ns)
        if period is not None:
            return period
        # no vsync: a plain window surface (no scaling renderer, and SDL's own X framebuffer rather than one drawn
        # through a renderer: llvmpipe on Xvfb took 80 ms a frame)
        import os
        os.environ["SDL_FRAMEBUFFER_ACCELERATION"] = "0"
        self.screen = self.pg.display.set_mode(self.size, self.pg.FULLSCREEN, display=self.monitor)
        self.vsync, self.prev = False, None
        self.show(black)      # the new window's first frame (mapping it can take tens of ms): before the timed ones
        return None

    def close(self) -> None:
        """The projector dark (no spot left lit on a robot, no frame code), then the window gone."""
        if self.prev is not None:
            self.show(self.prev * 0)
        self.pg.display.quit()


def run(args, cfg, bus, stop) -> int:
    conf = shell_core_config(cfg, args)
    core = ProjectCore(conf)
    try:
        window = Window(args.monitor, (core.width, core.height)) if args.display == "window" else None
    except DisplayError as e:
        print(f"project: {e}", file=sys.stderr, flush=True)
        return 2
    vsync = window.vsync_period_ns(1e9 / core.refresh_hz) if window is not None else None
    publish_config(bus, "project", conf)
    frame_code = bool(cfg["projector"].get("frame_code", True))

    def draw(msg):
        img = render(msg)
        return draw_frame_code(img, msg["frame_index"]) if frame_code else img

    if not args.realtime:
        show = (lambda topic, msg: window.show(draw(msg))) if window is not None else None
        run_core(bus, core, stop, on_output=show)
        return 0
    return run_realtime(args, bus, stop, core, window, draw, vsync)


# A frame is made (inputs taken, image drawn) twice its mean making time + this before it is due. Made right after the
# frame before went on screen, a frame took only the schedules that had come a whole refresh before it was shown:
# planned at the present frame + 3 (the protocol's margin then), 132 of 3695 frames came too late in an emulated run
# at load 17, 108 made this way, side by side.
BUILD_GUARD_NS = 1_000_000
BUILD_START_NS = 4_000_000


def run_realtime(args, bus, stop, core: ProjectCore, window, draw, vsync: float | None) -> int:
    """One frame a refresh, each index exactly once; each published with when it went on screen and the refreshes
    the display missed before it (the protocol retries a packet whose bits were stretched). vsync: the display's
    measured refresh period (ns), None when the clock paces the frames."""
    nominal = 1e9 / core.refresh_hz
    t0 = time.time_ns() if args.epoch == "start" else 0
    # without vsync the clock is the display: refresh slots from the epoch, frame index k due in slot k at first
    pacer = Pacer(vsync or nominal, measure=vsync is not None, origin_ns=None if vsync else t0)
    if vsync and abs(vsync / nominal - 1) > 0.002:
        print(f"[project] the display refreshes at {1e9 / vsync:.3f} Hz, [projector] refresh_hz is "
              f"{core.refresh_hz:g}: frames follow the display", file=sys.stderr, flush=True)
    got = raise_priority(deadline=True)      # a frame every refresh: SCHED_FIFO where allowed
    pace = 'vsync at %.3f Hz' % (1e9 / vsync) if vsync else 'the clock at %g Hz' % core.refresh_hz
    print(f"[project] paced by {pace}; the presentation loop at {got}", file=sys.stderr, flush=True)
    inbox = bus.inbox(list(core.inputs))
    print(f"[project] {raise_bus_threads()}", file=sys.stderr, flush=True)    # the schedules' way in
    bus.announce("project")
    first = core.frame_of(time.time_ns() - t0) + 1
    if not vsync:
        pacer.start(first)
    last_tel, show_ms = time.monotonic(), 0.0
    build_ns = float(BUILD_START_NS)   # mean time to take the inputs, make the frame and draw it
    log = InputLog(bus, "project")     # the inputs and each tick, in order: replay --check feeds them again
    while not stop:
        if pacer.due_ns is not None:     # made just before it is due, so a schedule that comes meanwhile is in it
            time.sleep(max(0.0, (pacer.due_ns - 2 * build_ns - BUILD_GUARD_NS - time.time_ns()) / 1e9))
        t_build = time.perf_counter_ns()
        while (item := inbox.get(timeout=0)) is not None:
            log.took(*item)
            core.step(*item)
        [(topic, msg)] = core.step(TICK, log.tick(TICK, {"frame_index": core.next_index(first)}))
        log.publish()
        img = draw(msg) if window is not None else None
        build_ns += 0.1 * ((time.perf_counter_ns() - t_build) - build_ns)
        if not vsync and pacer.due_ns is not None:
            time.sleep(max(0.0, (pacer.due_ns - time.time_ns()) / 1e9))
        t_show = time.perf_counter()
        if window is not None:
            window.show(img)   # with vsync: returns at the refresh
        show_ms = (time.perf_counter() - t_show) * 1e3
        msg["presented_ns"] = time.time_ns()
        msg["missed"] = pacer.presented(msg["presented_ns"])
        bus.put(topic, msg)
        if time.monotonic() - last_tel >= 1.0:
            last_tel = time.monotonic()
            bus.put(topics.telemetry("project"), {
                "stamp_ns": time.time_ns(), "ref_stamp_ns": None,
                "counters": {"presented": pacer.presented_total, "missed_refreshes": pacer.missed_total,
                             "late_entries": core.late_entries},
                "times_ms": {"refresh_period": pacer.period_ns / 1e6, "show": show_ms, "build": build_ns / 1e6}})
    if window is not None:
        window.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main("project"))
