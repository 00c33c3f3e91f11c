"""`swarmlight service project --display window|null`: the projector. It owns the bit clock.

Lockstep: frames are emitted as soon as the schedule for an interval is final. Real time: one frame a refresh, each
index exactly once, paced by vsync (`window`, pygame-ce/SDL2 full-screen on a chosen monitor, the period measured
from the display) or by the clock at [projector] refresh_hz (`null`, or a display without vsync such as Xvfb).
The window draws the frame code (swarmlight/projector_image.py) over every frame it presents ([projector] frame_code).
`--display window` with no display is a named error before the service is announced (exit 2)."""
import sys

from swarmlight import config as configmod, tiles
from swarmlight.calibration import load_cam_to_proj
from swarmlight.loop import run_core
from swarmlight.projector_image import draw_frame_code, render, render_planes
from swarmlight.service import main, publish_config

from .core import ProjectCore, core_config
from .presenter import Presenter
from .window import DisplayError, Window


def add_args(p) -> None:
    p.add_argument("--display", choices=("window", "null"), default="null", help="a full-screen window on the "
                   "projector's display, or none (the simulated arena takes the frames from the bus)")
    p.add_argument("--monitor", type=int, default=0, help="display index for --display window")
    p.add_argument("--realtime", action="store_true", help="clock frames out at the refresh (default: lockstep)")
    p.add_argument("--calibration", help="projector.json (default: [projector] calibration in the config)")
    p.add_argument("--tile", type=int, metavar="K", help="a tiled arena's projector K: the entries of tile K, mapped "
                   "from the mosaic frame by [tiles] calibration (docs/tiles.md)")
    p.add_argument("--epoch", choices=("unix", "start"), default="unix",
                   help="real time: frame 0 at the Unix epoch (stamps are wall-clock, machines in sync), or at "
                        "this service's start (the simulated arena, whose stamps count from 0)")


def run(args, cfg, bus, stop) -> int:
    path = args.calibration or cfg["projector"].get("calibration")   # none: spots once `up` has calibrated
    if args.tile is not None:          # a tile's projector: mosaic frame -> its pixels, through its camera
        cal = tiles.read_calibration(cfg)
        cam_to_proj = tiles.mosaic_to_projector(cal["cam_to_proj"][args.tile], cal["cam_to_floor"][args.tile]).tolist()
    else:
        cam_to_proj = load_cam_to_proj(configmod.resolve_path(path)) if path else None
    conf = core_config(cfg, cam_to_proj, not args.realtime)
    core, conf = tiles.as_tile(ProjectCore, conf, args.tile)
    try:
        window = Window(args.monitor, (core.width, core.height), exact=core.planes > 1) \
            if args.display == "window" else None
    except DisplayError as e:
        print(f"project: {e}", file=sys.stderr, flush=True)
        return 2
    vsync = window.vsync_period_ns(1e9 / core.refresh_hz) if window is not None else None
    publish_config(bus, core.name, conf)
    frame_code = bool(cfg["projector"].get("frame_code", True))

    def draw(msg):
        img = render_planes(msg) if core.planes > 1 else render(msg)
        return draw_frame_code(img, msg["frame_index"]) if frame_code else img

    if args.realtime:
        run_core(bus, core, stop, Presenter(core, window, draw, vsync, args.epoch == "start"), on_path=True)
    else:
        run_core(bus, core, stop, on_output=(lambda _, msg: window.show(draw(msg))) if window is not None else None)
        if window is not None:
            window.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main("project"))
