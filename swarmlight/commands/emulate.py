"""`swarmlight emulate`: the physical world (camera, projector light, floor, robots) behind real device interfaces.

The simulated arena's physics (services/arena/core.py), run in real time: the camera is an MJPEG stream over HTTP
(`--camera-listen HOST:PORT`, path /camera.mjpg, one JPEG a camera frame) that `swarmlight up --camera
http://HOST:PORT/camera.mjpg` reads through cv2.VideoCapture like a network camera; the projector's light is
grabbed from the project window on an X display (`--display :N`) once a projector refresh, in the middle of the
refresh, its frame code read (which projector frame was on screen) and masked before the light reaches the floor.
It never joins the bus. `--report` writes what only the world knows: the commands executed right and wrong, the
projector frames seen twice or never, and how far `up`'s projector calibration is from the true geometry.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from services.arena.emulated_camera import STREAM_PATH, CameraProcess

from .. import config as configmod
from ..helptext import count

MAX_BEHIND = 30          # refreshes: further behind than this, the world's clock slips forward (counted)
# the ideal receiver's bit: a panel more than this fraction lit. A spot is never on another robot's panel (spots are
# clipped apart), but it trails a moving robot by the camera's latency: half a disc lit was read dark where the
# robot's front end (a step of light through its RC high-pass) saw the bit, and 10 commands the base station had
# sent and acked were judged wrong (each found in the recording: sent, checksum matched, acked)
LIT_FRACTION = 0.2
MAX_LATE_RUN = 3          # behind: at most this many refreshes in a row lit as last seen, then a grab all the same


class ScreenGrabber:
    """The projector's light: the top-left WxH of an X display's screen (where the full-screen project window is),
    as a uint8 grey image (the window's green channel), through mss (XShmGetImage)."""

    def __init__(self, display: str, size: tuple[int, int], rgb: bool = False):
        """rgb (bit-plane mode): the screen's RGB pixels as they are, each bit a slot, instead of the green level."""
        import mss
        self.rgb = rgb
        try:
            self.sct = mss.MSS(display=display)
        except Exception as e:
            raise ValueError(f"emulate: cannot open X display {display!r} for the projector's light: {e}") from None
        self.region = {"left": 0, "top": 0, "width": int(size[0]), "height": int(size[1])}
        mon = self.sct.monitors[0]
        if mon["width"] < size[0] or mon["height"] < size[1]:
            raise ValueError(f"emulate: display {display} is {mon['width']}x{mon['height']}, smaller than the "
                             f"projector's {size[0]}x{size[1]} ([projector] width, height)")

    def grab(self) -> np.ndarray:
        g = self.sct.grab(self.region)
        if self.rgb:      # BGRA -> RGB in one pass (0.09 ms for 1024x768 where numpy's [..., 2::-1] copy took 4.8)
            return cv2.cvtColor(np.frombuffer(g.raw, np.uint8).reshape(g.height, g.width, 4), cv2.COLOR_BGRA2RGB)
        # the project window is grey (a palette of i, i, i): its green channel is the level, taken in one pass
        # (0.8 ms for 1024x768 where BGRA->GRAY took 1.7)
        return cv2.extractChannel(np.frombuffer(g.raw, np.uint8).reshape(g.height, g.width, 4), 1)

    def grab_boxes(self, boxes) -> np.ndarray:
        """The screen as grab() gives it inside boxes (x0, y0, x1, y1), dark elsewhere: one small XShmGetImage a
        box (0.6 ms for nine 40 px boxes where the whole screen took 3.7, side by side on a loaded machine)."""
        img = np.zeros((self.region["height"], self.region["width"]) + ((3,) if self.rgb else ()), np.uint8)
        for x0, y0, x1, y1 in boxes:
            g = self.sct.grab({"left": x0, "top": y0, "width": x1 - x0, "height": y1 - y0})
            px = np.frombuffer(g.raw, np.uint8).reshape(g.height, g.width, 4)
            img[y0:y1, x0:x1] = cv2.cvtColor(px, cv2.COLOR_BGRA2RGB) if self.rgb else px[..., 1]
        return img

    def close(self) -> None:
        self.sct.close()


def loop_times(spent: dict, grabs: int, refreshes: int) -> str:
    """The refresh loop's mean wall ms per part: the grab (per grab), the physics and the camera hand-over."""
    return (f"grab {1e3 * spent['grab'] / max(grabs, 1):.1f} ms, "
            f"physics {1e3 * spent['physics'] / max(refreshes, 1):.1f} ms, "
            f"camera {1e3 * spent['camera'] / max(refreshes, 1):.1f} ms")


def parse_listen(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return host or "127.0.0.1", int(port)
    except ValueError:
        raise ValueError(f"--camera-listen {text!r}: expected HOST:PORT") from None


def run_emulate(a) -> int:
    from services.arena.core import ArenaCore
    from services.arena.emulator import FrameCodeLog, LightReceiver, calibration_error_px, plane_errors, reference_tags
    from ..projector_image import frame_code_box, read_frame_code
    from ..calibration import embed_camera_calibration, projector_calibration_path
    from ..priority import raise_priority
    from ..service import Stop
    from .. import clearance as clearancemod

    sets = list(a.set) + [f"arena.robots={a.robots}", f"arena.seed={a.seed}", "arena.duration_s=0"]
    cfg = configmod.load(a.config, sets)
    conf = {k: embed_camera_calibration(cfg).get(k, {})
            for k in ("arena", "projector", "camera", "robot_types", "link")}
    host, port = parse_listen(a.camera_listen)
    core = ArenaCore(conf)
    if a.reference_out:       # where the tags lie, as a tape measure would give them: `calibrate arena --reference`
        Path(a.reference_out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.reference_out).write_text(json.dumps(reference_tags(core), indent=1) + "\n")
    grabber = ScreenGrabber(a.display, core.proj_size, rgb=core.planes > 1)
    cv2.setNumThreads(1)
    stop = Stop().install()
    camera = CameraProcess(conf, host, port, int(a.jpeg_quality))     # render, JPEG, HTTP: beside the refresh loop
    # the refresh loop (physics is never late) runs first where allowed, else it counts what it could not keep
    # (late, slipped); the camera (its process and sender thread) just below it, dropping frames when it must
    got = raise_priority(deadline=True)
    link = cfg.get("link", {})
    light = LightReceiver(core.n, link.get("layout", "motion8"), int(link.get("frames_per_bit", 1)),
                          getattr(core.robots, "timing", None))
    codes = FrameCodeLog()
    code_w, code_h = frame_code_box()
    print(f"emulate: {core.n} robots (seed {core.seed}), camera at http://{host}:{port}{STREAM_PATH} "
          f"({core.cam_size[0]}x{core.cam_size[1]} at {float(core.fps):g} fps), projector light from display "
          f"{a.display} ({core.proj_size[0]}x{core.proj_size[1]} at {float(core.refresh):g} Hz); "
          f"the refresh loop at {got}",
          file=sys.stderr, flush=True)

    clear = [None]                    # the world's clearance by its truth: least distances, collisions, edges

    def emit(outs) -> None:
        for topic, state in outs:
            if clear[0] is None:
                clear[0] = clearancemod.for_truth(state["truth"])
            if clear[0] is not None:
                clear[0].add(*clearancemod.from_truth(state["truth"]))
            for e in state["truth"]["events"]:
                if e.get("kind") == "executed":
                    light.executed(e)
                elif e.get("kind") == "setpoint":
                    light.setpoint(e)
            if camera.clients:       # nobody watching: the camera's frame is not made
                camera.put(state)

    core.defer_camera = True
    emit([("camera_state", core.camera_state(0))])
    img = np.zeros(core.proj_size[::-1] + ((3,) if core.planes > 1 else ()), np.uint8)
    plane_errs = 0                    # bit-plane mode: planes the path to the screen changed (the frame code's)
    late = grabs = whole = late_run = slipped = 0
    spent = {"grab": 0.0, "physics": 0.0, "camera": 0.0}     # wall s in the refresh loop's parts
    cpu0, t_start = time.process_time(), time.monotonic()
    end = time.monotonic() + a.duration if a.duration else None
    last_print = time.monotonic()
    j = 0
    period_ns = core.frame_start_ns(1)
    def frame_now() -> int:           # the projector frame index by the wall clock (the epoch's, as project counts)
        return time.time_ns() * core.refresh.numerator // (10 ** 9 * core.refresh.denominator)

    k0 = frame_now() + 2
    wall0 = core.frame_start_ns(k0)          # arena time 0 = the start of projector frame k0 (Unix epoch)
    try:
        while not stop and (end is None or time.monotonic() < end):
            due = wall0 + j * period_ns + period_ns // 2          # the middle of projector frame k0 + j
            behind = (time.time_ns() - due) // period_ns
            if behind > MAX_BEHIND:      # the machine cannot keep up: the world pauses rather than run in the past
                wall0 += behind * period_ns
                due += behind * period_ns
                slipped += behind
            wait = (due - time.time_ns()) / 1e9
            if wait > 0:
                time.sleep(wait)
            t_a = time.perf_counter()
            if time.time_ns() - due < period_ns // 2 or late_run >= MAX_LATE_RUN:   # look at frame k0 + j
                # the whole screen when the camera's exposure takes this refresh in, else only what the robots'
                # panels read (and the frame code): nothing else of this refresh's light does anything
                if core.light_seen_by_camera():
                    img = grabber.grab()
                    whole += 1
                else:
                    img = grabber.grab_boxes(core.panel_boxes() + [(0, 0, code_w, code_h)])
                spent["grab"] += time.perf_counter() - t_a
                grabs += 1
                late_run = 0
                codes.saw(read_frame_code(img), k0 + j, frame_now())
                if core.planes > 1:
                    plane_errs += plane_errors(img, core.plane_bits)
                img[:code_h, :code_w] = 0                         # the frame code is for us, not the floor
            else:                                                 # we fell behind: the light as last seen
                late += 1
                late_run += 1
            t_b = time.perf_counter()
            t_ns = core.frame_start_ns(j)
            if core.planes > 1:          # the judge reads every slot of the refresh, one after another
                level = core.plane_light(img)
                for i in range(core.planes):
                    light.step(level[:, i] > LIT_FRACTION, core.slot_start_ns(j, i), level[:, i])
            else:
                level = core.panel_light(img)
                light.step(level > LIT_FRACTION, t_ns, level)
            outs = core.show(img, level)
            t_c = time.perf_counter()
            emit(outs)
            spent["physics"] += t_c - t_b
            spent["camera"] += time.perf_counter() - t_c
            j += 1
            if time.monotonic() - last_print > 10:
                last_print = time.monotonic()
                r = codes.report()
                print(f"emulate: {j / float(core.refresh):.0f} s, {grabs} grabs ({late} late), projector frames "
                      f"seen {r['frames_seen']} repeated {r['repeats']} missing {r['missing']}, packets by light "
                      f"{light.packets}, commands right {light.right} wrong {light.wrong}, setpoints right "
                      f"{light.setpoints_right} wrong {light.setpoints_wrong}; a refresh: "
                      f"{loop_times(spent, grabs, j)}", file=sys.stderr, flush=True)
    finally:
        camera.close()
        grabber.close()
    cpu = time.process_time() - cpu0
    wall = time.monotonic() - t_start
    path = a.calibration or projector_calibration_path(cfg)
    err = None
    if path and Path(path).is_file():
        from ..calibration import load_projector_calibration
        h = load_projector_calibration(path).cam_to_proj
        err = round(calibration_error_px(h, core.truth_homography(), core.camera_pixels,
                                         (core.floor_w, core.floor_h)), 4)
    report = {"robots": core.n, "commands_right": light.right, "commands_wrong": light.wrong,
              "setpoints_right": light.setpoints_right, "setpoints_wrong": light.setpoints_wrong,
              "projector": {**codes.report(), **({"plane_errors": plane_errs} if core.planes > 1 else {})},
              "calibration_error_px": err, "wrong_commands": light.wrongs,
              "clearance": clear[0].summary() if clear[0] is not None else None}
    print(f"emulate: {json.dumps(report)}; {grabs} grabs ({whole} of the whole screen), {late} refreshes late, "
          f"{camera.dropped} camera frames dropped, {slipped / float(core.refresh):.1f} s slipped (the machine too "
          f"slow), {codes.unreadable} grabs without a frame code; a refresh: {loop_times(spent, grabs, j)}; "
          f"CPU {cpu:.1f} s in {wall:.1f} s ({100 * cpu / max(wall, 1e-9):.0f} % of a core); "
          f"calibration {path if err is not None else 'none found at ' + str(path)}", file=sys.stderr)
    if a.report:
        Path(a.report).parent.mkdir(parents=True, exist_ok=True)
        Path(a.report).write_text(json.dumps(report, indent=2) + "\n")
    return 0


def register(sub) -> None:
    p = sub.add_parser("emulate", help="the physical world in real time: an MJPEG camera and a projector "
                                       "grabbed from a real window (no bus)")
    p.add_argument("--robots", type=count("robots"), default=8, help="robots on the emulated floor")
    p.add_argument("--seed", type=int, default=1, help="where they start, the camera's noise")
    p.add_argument("--duration", type=float, default=0.0, help="wall seconds (default: until Ctrl-C)")
    p.add_argument("--camera-listen", default="127.0.0.1:8081", metavar="HOST:PORT",
                   help=f"serve the camera at http://HOST:PORT{STREAM_PATH}")
    p.add_argument("--display", required=True, metavar=":N", help="the X display the project window is on")
    p.add_argument("--report", metavar="PATH.json", help="write the world's figures here at the end")
    p.add_argument("--calibration", metavar="FILE",
                   help="the projector calibration to check (default: where `up` saves its own)")
    p.add_argument("--reference-out", metavar="REF.json", help="write where the robots' tags lie at the start (the "
                   "world's truth, as a tape measure gives it): `swarmlight calibrate arena --reference REF.json`")
    p.add_argument("--jpeg-quality", type=int, default=90, help="the MJPEG camera's JPEG quality (1..100)")
    configmod.add_config_args(p)
    p.set_defaults(func=run_emulate)
