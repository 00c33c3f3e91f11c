"""`swarmlight up`: the whole system, every service (the recorder too) as its own process over zenoh.

It hosts the zenoh router the services connect to, starts the recorder first and the services after it, waits
until each is live, shows a live status, restarts a service that dies (a bounded number of times), and stops
everything cleanly at the end of the duration, on Ctrl-C or on SIGTERM, leaving no process behind. The plan
(plan.py) says what to start, the supervisor (supervisor.py) runs it, sessions.py sums it up.
"""
from __future__ import annotations

import secrets
import socket
import sys
import tempfile
from pathlib import Path

from ... import config as configmod
from ... import logs, recording
from ...bus import Bus, add_bus_args
from ...helptext import count
from ...service import Stop
from ...startup import calibrate_sim_projector
from ...summary import TOPICS as SUMMARY_TOPICS
from .monitor import Monitor
from .plan import PlanError, plan_up
from .sessions import camera_clearance, report_summary
from .supervisor import DRAIN_S, Child, Supervisor


def role_arg(text: str) -> str:
    """--role: all, pi, pc or tile:K."""
    import argparse
    if text in ("all", "pi", "pc") or (text.startswith("tile:") and text[5:].isdigit()):
        return text
    raise argparse.ArgumentTypeError(f"{text!r}: expected all, pi, pc or tile:K")


def view_socket(port: int) -> socket.socket:
    """The live view's socket, bound here and inherited by the view (so two `up`s started together cannot both
    take the port): PORT, or any free one (said so) when PORT is taken."""
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        s.bind(("127.0.0.1", 0))
        print(f"up: port {port} is taken: the live view uses {s.getsockname()[1]} (--view-port P to choose)",
              file=sys.stderr)
    return s


def run_up(a) -> int:
    try:
        plan = plan_up(a)
    except PlanError as e:
        print(f"swarmlight up: {e}", file=sys.stderr)
        return 2
    # the bus first: a bus error (the port taken, an endpoint malformed, no router) is said at once, in one line
    # (BusError, exit 2), before anything else runs or is written
    hub = Bus(plan.hub, "up")
    try:
        logdir = Path(a.logs or tempfile.mkdtemp(prefix="swarmlight-up-"))
        logdir.mkdir(parents=True, exist_ok=True)
        stop = Stop().install()
        extra = []
        if plan.sim_calibration:
            calib = logdir / "projector.json"
            res = calibrate_sim_projector(plan.cfg, calib)
            print(f"projector calibration on the simulated arena: {res['points']} points, "
                  f"RMS back-projection {res['rms_px']:.3f} px -> {calib}", file=sys.stderr)
            extra = ["--set", f"projector.calibration=\"{calib}\""]
        if plan.tiles:          # every tile's projector and camera, fitted in the simulated arena (tileloop.py)
            from ...tileloop import calibrate as calibrate_tiles, save_calibration
            path = logdir / "tiles.json"
            cal = calibrate_tiles(plan.cfg)
            save_calibration(cal, path)
            print(f"tiles: {plan.tiles} projectors calibrated (RMS {max(cal['rms_px']):.3f} px at worst), cameras "
                  f"fitted to the floor from {min(cal['tags'])}+ tags each -> {path}", file=sys.stderr)
            extra = ["--set", f"tiles.calibration=\"{path}\""]
        if not plan.sim and Path(plan.proj_calib).is_file() and not a.calibrate:
            extra = ["--set", f"projector.calibration=\"{plan.proj_calib}\""]
        view_sock = view_socket(a.view_port) if "view" in plan.names else None
        view_port = view_sock.getsockname()[1] if view_sock else None
        children = {n: Child(n, argv, logdir / f"{n}.log") for n, argv in plan.argv(a, extra, view_port).items()}
        view_token = secrets.token_urlsafe(18) if plan.view_token_needed else None   # secured: the page needs it too
        if view_sock:
            children["view"].argv += ["--listen-fd", str(view_sock.fileno())]
            children["view"].fds = (view_sock.fileno(),)
            children["view"].env = {"SWARM_VIEW_TOKEN": view_token} if view_token else {}
    except BaseException:
        hub.close()
        raise
    view_line = view_port and (f"up: live view at http://127.0.0.1:{view_port}/" +
                               (f"?token={view_token}" if view_token else ""))
    with hub:
        mon = Monitor(hub, keep=plan.here is None, data_bits=plan.data_bits)
        sup = Supervisor(a, plan, hub, children, mon, stop, logdir)
        code = sup.run(view_line)
        if code:
            return code
    if a.summary:
        msgs = mon.msgs if plan.here is None else [(m.topic, m.message()) for m in recording.read(plan.here)
                                                   if m.topic in SUMMARY_TOPICS]
        report_summary(a.summary, msgs, plan.refresh_hz, sup.restarts, None if plan.sim else camera_clearance(plan.cfg))
    return 0


def register(sub) -> None:
    p = sub.add_parser("up", help="start the whole system (the simulated arena with --sim)", description=(
        "Start every service and the recorder as separate processes over zenoh, wait until each is live, show a "
        "status line, restart a service that dies (up to 3 times) and stop everything at the end of --duration, "
        "on Ctrl-C or SIGTERM. The simulated arena stands in for camera, projector and robots unless --camera is "
        "given. --duration counts simulated seconds in lockstep (the default on the simulated arena: faster or "
        "slower than the wall clock, as the machine allows) and wall seconds in real time (--realtime, --camera). "
        "Every session is recorded to recordings/session-<time>.mcap; [record] in the config caps that folder "
        "(the oldest sessions removed first, said)."))
    p.add_argument("--sim", action="store_true", default=True, help="run on the simulated arena (default, "
                   "unless --camera is given)")
    p.add_argument("--camera", metavar="SOURCE", help="hardware: capture reads SOURCE (camera:N, a stream URL such as "
                   "http://host:port/camera.mjpg, video:PATH, images:GLOB); no arena, real time, a projector window")
    p.add_argument("--camera-calib", metavar="FILE", help="camera intrinsics (OpenCV YAML/XML, e.g. c270Calib.xml)")
    p.add_argument("--projector-calibration", metavar="FILE", help="hardware: where the first run saves the "
                   "projector calibration and later runs reuse it (default [projector] calibration_default)")
    p.add_argument("--calibrate", action="store_true", help="hardware: calibrate the projector again")
    p.add_argument("--monitor", type=int, default=0, help="the projector's display index (--display window)")
    p.add_argument("--robots", type=count("robots"), metavar="N", help="robots on the simulated arena; a scene "
                   "whose tags the camera reads is picked for N (1..256; default [arena] robots, 8)")
    p.add_argument("--seed", type=int, metavar="K", help="the simulated arena's seed: where the robots start, the "
                   "camera's noise, the mission's commands (default [arena] seed, 1)")
    p.add_argument("--tiles", metavar="CxR", help="a tiled arena on the simulated arena: C x R tiles, each its own "
                   "camera and projector (docs/tiles.md); with --robots, each camera the scene of its share")
    p.add_argument("--firmware", choices=("model", "avr"),
                   help="the robots' firmware: the Python model, or the real ELF under simavr (`make firmware`)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds: simulated seconds in "
                   "lockstep, wall seconds in real time (default: until Ctrl-C). In real time the mission stops then "
                   f"and the commands in flight are finished first (at most {DRAIN_S:g} s)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--lockstep", action="store_true", default=True,
                   help="the arena holds simulated time for the loop: the same messages every run (default)")
    g.add_argument("--realtime", action="store_true", help="the arena follows the wall clock (the projector's "
                   "refresh), as hardware does: late bits are dropped and retried, runs differ")
    p.add_argument("--record", metavar="PATH.mcap", help="recording path, never removed by up (default "
                   "recordings/session-<time>.mcap, looped by [record] keep_sessions and max_total_mb)")
    p.add_argument("--no-record", action="store_true", help="record nothing (no recorder is started)")
    p.add_argument("--no-mission", action="store_true", help="start everything but the default mission: an "
                   "application (swarmlight.Swarm, examples/) owns the robots")
    p.add_argument("--summary", metavar="PATH.json", help="at the end, write the link's figures (packets sent, "
                   "acked, retried, failed, commands executed right and wrong, latency, bit rates) as JSON")
    p.add_argument("--display", choices=("window", "null"), help="the projector: a full-screen window (default "
                   "with --camera) or none (default on the simulated arena)")
    p.add_argument("--jpeg", type=int, metavar="QUALITY", help="capture sends camera frames as JPEG of this "
                   "quality (1..100) across the bus")
    p.add_argument("--stall-timeout", type=float, default=60.0, metavar="S",
                   help="lockstep: give up (exit 1) when simulated time has not moved for S wall seconds")
    p.add_argument("--logs", metavar="DIR", help="where each service's log goes (default: a temp folder)")
    p.add_argument("--view-port", type=int, default=8080, metavar="P", help="the live view's port (another free "
                   "one, said so, when it is taken; default 8080)")
    p.add_argument("--no-view", action="store_true", help="do not start the live view (swarmlight view)")
    p.add_argument("--log-level", choices=logs.LEVELS, help="the services' diagnostics in their logs from this "
                   "level up (default info)")
    p.add_argument("--role", type=role_arg, default="all",
                   help="start only this side's services (see [roles] in the config): pi = camera and projector "
                        "side (and the arena with --sim), pc = detect, protocol, recorder, mission; with --tiles: "
                        "tile:K = tile K's capture, detect and project, pc = the rest (docs/tiles.md)")
    configmod.add_config_args(p)
    add_bus_args(p, secure_help="a keys folder made by `swarmlight keys make`: up hosts the router on TLS only "
                 "(--listen tls/..., default tls/127.0.0.1:<free port>) and starts every service, the recorder "
                 "too, as a client with its own identity; with --connect tls/HOST:PORT it joins that router "
                 "instead (the other side's, --role pc)")
    p.set_defaults(func=run_up)
