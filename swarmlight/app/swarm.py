"""`swarmlight.Swarm`: the application API, a bus client like the services (the imperative shell around the
go-to planner of control.py and of what it owes its callers, swarm_core.py).

    with Swarm(connect="tcp/127.0.0.1:7447") as swarm:
        swarm.poses()                                   # {robot: Pose} in the arena frame
        swarm.drive(3, left=3, right=3, ms=300).result(10)
        swarm.go_to(3, 0.50, 0.40, tol=0.02).result(60)
        swarm.formation({0: (0.3, 0.3), 1: (0.6, 0.3)}).result(120)
        swarm.on_status(lambda robot, status: print(robot, status))

It publishes only `swarm/app/command` (the path `swarmlight send` uses), and reads detections, link events,
robot status and (on the simulated arena, for the floor calibration only) the arena's ground truth. Every
request is a concurrent.futures.Future that ends with its result or a SwarmError subclass (errors.py), never a
hang: the link's outcome is awaited a bounded time, and the protocol's liveliness and the flow of camera frames
are watched, so a bus that goes away fails every request with BusGone.
"""
from __future__ import annotations

import os
import queue
import threading
import time
from concurrent.futures import Future
from pathlib import Path
from typing import Callable

from swarmlight import config as configmod, logs
from swarmlight import link as linkmod
from swarmlight.bus import Bus, BusConfig

from . import control
from .errors import BusGone, CommandRejected, NoArenaFrame, SwarmError
from .frame import ArenaFrame, Pose, load_arena_frame
from .swarm_core import Acked, SwarmCore, settle
from .. import topics

DETECTIONS, LINK, STATUS, TRUTH = (topics.DETECT_MARKERS, topics.PROTOCOL_LINK, topics.PROTOCOL_STATUS,
                                   topics.ARENA_TRUTH)
COMMANDS = topics.APP_COMMAND
__all__ = ["Swarm", "Acked", "camera_intrinsics"]


class Swarm:
    def __init__(self, connect: str | list[str] | None = None, *, mode: str = "peer", listen: list[str] = (),
                 multicast: bool | None = None, secure: str | None = None, identity: str = "app",
                 zenoh_config: str | None = None, bus: BusConfig | None = None, config: str | None = None,
                 sets: list[str] = (), arena_frame: str | ArenaFrame | None = None, wait_s: float = 5.0,
                 outcome_timeout_s: float = 15.0, stale_s: float = 60.0, alone_s: float = 2.0,
                 safety: bool | None = None, join: bool | None = None):
        if bus is None:
            eps = [connect] if isinstance(connect, str) else list(connect or [])
            bus = BusConfig(mode=mode, connect=eps, listen=list(listen),
                            multicast=(not eps and not listen) if multicast is None else multicast,
                            config_file=zenoh_config, secure=secure, identity=identity if secure else None)
        self.bus_config = bus
        self.identity = identity
        self.cfg = configmod.load(config, list(sets))
        self.wait_s, self.outcome_timeout_s, self.stale_s, self.alone_s = wait_s, outcome_timeout_s, stale_s, alone_s
        self._links_checked = 0.0
        self._alone_since: float | None = None       # connected to no router and no peer since (monotonic)
        self.frame_arg = arena_frame
        rt = self.cfg["robot_types"][self.cfg.get("detect", {}).get("robot_type") or "swarmbot"]
        self.tag_m = float(rt["tag_size_m"])
        self.body_radius_m = float(rt["body_radius"]) * self.tag_m
        self.layout = str(self.cfg["link"].get("layout", linkmod.DEFAULT_LAYOUT))
        # safety None: [safety] enabled (on by default); False turns the filter off for this Swarm, explicitly
        self.core = SwarmCore(f"{identity}-{os.getpid()}", self.layout, self.cfg, safety)
        # lockstep without a mission: answer every camera frame's detections, ticked with their stamp, so the
        # protocol takes each answer with the frame it answers (services/protocol/core.py); None: [app] join_lockstep
        self.join = bool(self.cfg.get("app", {}).get("join_lockstep", True)) if join is None else bool(join)
        self._joined = False
        if isinstance(arena_frame, ArenaFrame):
            self.core.frame = arena_frame
        self._lock = threading.RLock()               # every call into the core holds it
        self._inbox: "queue.Queue[tuple[str, dict | None]]" = queue.Queue()
        self._status_cbs: list[Callable[[int, str], None]] = []
        self._step_s: list[float] = []               # wall time of the core's step per detections (the last 2000)
        self.frames_skipped = 0                      # detections left for a newer one queued behind them (`_take`)
        self._gone: str | None = None
        self._last_msg = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.bus: Bus | None = None

    @property
    def frame(self) -> ArenaFrame | None:
        return self.core.frame

    @classmethod
    def from_args(cls, a, **kw) -> "Swarm":
        """A Swarm from a command line's bus and config options (swarmlight.bus.add_bus_args,
        swarmlight.config.add_config_args): the bus options every service takes."""
        from swarmlight.bus import bus_config_from_args
        bus = bus_config_from_args(a)
        identity = getattr(a, "identity", None) or "app"
        if bus.secure:
            bus.identity = identity
        return cls(bus=bus, identity=identity, config=getattr(a, "config", None), sets=getattr(a, "set", []) or [],
                   **kw)

    # ------------------------------------------------------------------ life
    def __enter__(self) -> "Swarm":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> "Swarm":
        try:
            self.bus = Bus(self.bus_config, self.identity)
        except Exception as e:
            raise BusGone(f"cannot open the bus ({', '.join(self.bus_config.connect) or 'peer'}): "
                          f"{type(e).__name__}: {e}") from None
        for k in (DETECTIONS, LINK, STATUS, TRUTH):
            self.bus.subscribe(k, lambda t, m: self._inbox.put((t, m)))
        if self.bus.wait_for(["protocol"], self.wait_s):
            self.bus.close()
            raise BusGone(f"no protocol service on the bus within {self.wait_s:.0f} s "
                          f"({', '.join(self.bus_config.connect) or 'peer discovery'})")
        self.bus.watch_alive("protocol", self._protocol_alive)
        self.bus.publisher(COMMANDS).wait_matched(self.wait_s)
        self._thread = threading.Thread(target=self._run, name="swarm", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + self.wait_s
        while self.core.stamp_ns is None and time.monotonic() < deadline and self._gone is None:
            time.sleep(0.02)
        if self.core.stamp_ns is None:
            self.close()
            raise BusGone(f"no camera detections ({DETECTIONS}) within {self.wait_s:.0f} s")
        self._find_frame(deadline + self.wait_s)
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5)
        if self._joined and self.bus is not None:
            try:        # the frames no longer wait for this application
                self.bus.put(COMMANDS, {"stamp_ns": time.time_ns(), "tick_stamp_ns": None, "commands": [],
                                        "join": self.core.request_prefix, "leave": True})
            except Exception:
                pass
            self._joined = False
        self._fail_all(BusGone("the swarm was closed"))
        if self.bus is not None:
            try:
                self.bus.close()
            finally:
                self.bus = None

    # ------------------------------------------------------------------ the arena frame
    def _find_frame(self, deadline: float) -> None:
        frame = self.core.frame
        if frame is None and self.frame_arg is not None:
            frame = load_arena_frame(self.frame_arg)
        elif frame is None:
            t_sim = time.monotonic() + 1.0
            while not self.core.truths and time.monotonic() < t_sim:
                time.sleep(0.02)
            default = configmod.resolve_path(str(self.cfg.get("app", {}).get("arena_frame") or ""))
            if self.core.truths:    # the simulated arena: its ground truth is the floor's tape measure
                while time.monotonic() < deadline and frame is None:
                    with self._lock:
                        frame = self._frame_from_truth()
                    time.sleep(0.05)
            elif default and Path(default).is_file():
                frame = load_arena_frame(default)
        if frame is not None:
            with self._lock:
                self.core.use_frame(frame, self.plant(frame))

    def _frame_from_truth(self, frames: int = 3) -> ArenaFrame | None:
        return self.core.frame_from_truth(camera_intrinsics(self.cfg), self.tag_m, frames)

    def plant(self, frame: ArenaFrame | None = None) -> control.Plant:
        a = self.cfg.get("arena", {})
        frame = frame or self.core.frame
        if frame is None:
            raise NoArenaFrame("no arena frame: give Swarm(arena_frame=FILE) (`swarmlight calibrate arena`)")
        return control.Plant(body_radius_m=self.body_radius_m, wheel_speed_mps=float(a.get("wheel_speed_mps", 0.02)),
                             wheel_base_m=float(a.get("wheel_base_m", 0.15)), floor=frame.floor,
                             layout=self.layout)

    # ------------------------------------------------------------------ reading
    def poses(self) -> dict[int, Pose]:
        """The latest pose of every robot the camera sees now, in the arena frame."""
        self._check()
        if self.core.frame is None:
            raise NoArenaFrame("no arena frame: poses in metres need `swarmlight calibrate arena` "
                               "(or the simulated arena's ground truth)")
        with self._lock:
            return self.core.seen_poses()

    def statuses(self) -> dict[int, str]:
        with self._lock:
            return dict(self.core.status)

    def on_status(self, callback: Callable[[int, str], None]) -> None:
        """callback(robot, status) now for every robot's status and on every change after: the status colours
        (low_battery, idle, lost, doing_action, charging, asleep; "unknown" before a first pulse; "stale" when the
        camera has not seen the robot's status pulse for two periods)."""
        with self._lock:
            self._status_cbs.append(callback)
            now = dict(self.core.status)
        for r, s in now.items():
            self._call(callback, r, s)

    # ------------------------------------------------------------------ commands
    def drive(self, robot: int, left: int, right: int, ms: int, layout: str | None = None) -> Future:
        """One motion command; the Future ends with Acked, or raises RobotNotSeen, CommandRejected, LinkFailed,
        BusGone."""
        fut: Future = Future()
        fut.set_running_or_notify_cancel()
        try:
            self._check()
            lay = layout or self.layout
            try:
                linkmod.encode(linkmod.Command(left, right, ms), linkmod.get_layout(lay))
            except (linkmod.CommandError, ValueError) as e:
                raise CommandRejected(f"robot {robot}: {e}") from None
            with self._lock:
                cmd = self.core.drive(fut, robot, left, right, ms, lay, time.monotonic() + self.outcome_timeout_s)
            self._send([cmd])
        except SwarmError as e:
            fut.set_exception(e)
        return fut

    def set_wheels(self, wheels: dict[int, tuple[float, float]], hold: float = 1.0) -> list[int]:
        """Link 2: stream each robot its wheel speeds {robot: (left, right)} in m/s (forward positive), whole
        levels of `wheel_level_mps` (the [arena] drive: 7 x wheel_speed_mps / SETPOINT_MAX, 0.01 m/s by default)
        up to SETPOINT_MAX levels either way; CommandRejected for any other speed (never rounded or clamped) or
        a hold not in link.HOLDS_MS (0.5, 1, 1.5, 2 s). Needs robots running the streamed firmware ([link]
        layout = "setpoint").

        The protocol sends each robot's setpoint in frames back to back (about 2.3 a second at 60 Hz) for `hold`
        seconds after this call: call it at the camera's rate to keep the robots going; a robot no longer asked
        for stops by itself `hold` after its last frame. A robot the camera does not see gets no setpoint (it stops
        after its hold, if it ran one): on_status callbacks hear (robot, "not seen: no setpoint"). Returns the robots
        the request went to."""
        self._check()
        with self._lock:
            setpoints, unseen = self.core.wheel_setpoints(wheels, hold, self.wheel_level_mps)
        if setpoints:
            self._send([], setpoints)
        for r in unseen:
            for cb in list(self._status_cbs):
                self._call(cb, r, "not seen: no setpoint")
        return [s["robot"] for s in setpoints]

    def set_velocities(self, velocities: dict[int, tuple[float, float]], hold: float = 0.5) -> list[int]:
        """Drive robots by unicycle velocities {robot: (v m/s forward, omega rad/s counter-clockwise)}, through the
        safety filter (swarmlight/safety.py: no pair closer than two bodies and the margin, every body on the floor,
        the camera-to-wheels latency of this mode predicted; off only with Swarm(safety=False) or [safety]
        enabled = false). Asked for until `hold` seconds of the system's time after the latest camera frame: each
        camera frame the Swarm filters the velocities asked for on the poses seen and sends them, on a layout that
        streams setpoints ([link] layout = "setpoint"), as wheel setpoints (whole levels, scaled down whole past
        the top speed); on the paper's layouts (motion8) as the nearest quantised move (a straight move or a spin
        of 100..800 ms) through the stop-and-wait link, a move at a time. Call it again to change or renew them;
        a robot whose request runs out is told to stop. CommandRejected for a robot driving to a goal. Returns the
        robots seen."""
        self._check()
        with self._lock:
            return self.core.set_velocities(velocities, hold)

    def step_ms(self) -> dict:
        """The wall time the core took per detections message (the last 2000), ms: median, p90, max."""
        with self._lock:
            x = sorted(self._step_s)
        if not x:
            return {}
        return {"median": round(1e3 * x[len(x) // 2], 2), "p90": round(1e3 * x[int(0.9 * len(x))], 2),
                "max": round(1e3 * x[-1], 2)}

    @property
    def safety(self):
        """The safety filter's configuration (swarmlight.safety.SafetyConfig: latency_s, min_distance_m, enabled),
        once the arena frame is known."""
        return self.core.safety_config

    @property
    def latency_known(self) -> bool:
        """Whether the filter's latency is known: False before the arena frame, and while the Swarm still measures
        the latency the camera shows (streamed setpoints through a real camera: each new setpoint a robot runs is a
        sample). Until then the filter's margin, and with it how far inside each edge a body is kept
        (`safety.keep_m`), may still grow: an application placing robots near an edge measures first (a robot
        turning on the spot, its setpoints changing, gives samples: examples/formation.py)."""
        with self._lock:
            return self.core.latency_known

    @property
    def wheel_level_mps(self) -> float:
        """One setpoint level's wheel speed (m/s) on this arena."""
        return 7 * float(self.cfg.get("arena", {}).get("wheel_speed_mps", 0.02)) / linkmod.SETPOINT_MAX

    def give_way(self, robots) -> None:
        """Robots that give way to this Swarm's goals (a priority): a robot blocked for long on its way
        (control.Plant.blocked_ns) may push through them; every other robot it goes round. For robots another
        application drives blind (the default mission's bump into each other anyway)."""
        with self._lock:
            self.core.give_way(robots)

    def go_to(self, robot: int, x: float, y: float, tol: float = 0.02, timeout_s: float = 60.0) -> Future:
        """Drive ROBOT to (x, y) m in the arena frame, closed loop; the Future ends with its Pose within tol, or
        raises GoalUnreachable, GoalTimeout, RobotLost, RobotNotSeen, LinkFailed, BusGone. timeout_s is in the
        system's time (simulated seconds on the simulated arena)."""
        return self.formation({robot: (x, y)}, tol=tol, timeout_s=timeout_s, _kind="goto")

    def formation(self, targets, tol: float = 0.02, timeout_s: float = 90.0, robots: list[int] | None = None,
                  _kind: str = "formation") -> Future:
        """Several robots to their places at once, without collisions: targets {robot: (x, y)}, or a list of
        places that the robots seen (or ROBOTS) are assigned to with the least total squared distance. The
        Future ends with {robot: Pose} once every robot is within tol of its place."""
        fut: Future = Future()
        fut.set_running_or_notify_cancel()
        try:
            self._check()
            with self._lock:
                done = self.core.formation(fut, targets, tol, timeout_s, robots, _kind)
            settle(done)
        except SwarmError as e:
            fut.set_exception(e)
        return fut

    # ------------------------------------------------------------------ inside
    def _check(self) -> None:
        if self._gone is not None:
            raise BusGone(self._gone)
        if self.bus is None:
            raise BusGone("the swarm is not open (use it in a `with`)")

    def _send(self, commands: list[dict], setpoints: list[dict] | None = None, tick: int | None = None) -> None:
        try:
            self.bus.put(COMMANDS, {"stamp_ns": time.time_ns(), "tick_stamp_ns": tick, "commands": commands,
                                    **({"setpoints": setpoints} if setpoints else {}),
                                    **({"join": self.core.request_prefix} if tick is not None else {})})
        except Exception as e:
            raise BusGone(f"cannot publish on {COMMANDS}: {type(e).__name__}: {e}") from None

    def _protocol_alive(self, alive: bool) -> None:
        self._inbox.put(("alive", {"alive": alive}))

    def _take(self, timeout: float) -> list[tuple[str, dict]]:
        """What the loop handles next: everything queued, in order, less every camera frame's detections that a
        newer frame's stand behind. Steering on old poses is what a loop that falls behind does: through the
        emulated hardware, on a loaded machine, the Swarm's answers came 3.7 s (median) after their frames, and the
        robots touched and left the floor. A frame left out is answered with nothing when this Swarm joins the
        lockstep (every frame waits for its answer there; none is left out, for the next frame waits on it)."""
        try:
            got = [self._inbox.get(timeout=timeout)]
        except queue.Empty:
            return []
        while True:
            try:
                got.append(self._inbox.get_nowait())
            except queue.Empty:
                break
        newest = max((k for k, (t, _) in enumerate(got) if t == DETECTIONS), default=None)
        out = []
        for k, (topic, msg) in enumerate(got):
            if topic == DETECTIONS and k != newest:
                self.frames_skipped += 1
                if self.join:
                    self._send([], tick=int(msg["stamp_ns"]))
                continue
            out.append((topic, msg))
        return out

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                for topic, msg in self._take(0.2):
                    self._last_msg = time.monotonic() if topic != "alive" else self._last_msg
                    self._on(topic, msg)
                self._watchdog()
            except Exception as e:          # a bug here must not leave a Future hanging
                logs.get("swarm").error("%s: %s", type(e).__name__, e)
                self._fail_all(SwarmError(f"the swarm's loop failed: {type(e).__name__}: {e}"))

    def _on(self, topic: str, msg: dict) -> None:
        if topic == "alive":
            if not msg["alive"]:
                self._gone = "the protocol service left the bus (or the bus went away)"
                self._fail_all(BusGone(self._gone))
            return
        commands, setpoints, done, changed = [], [], [], []
        if topic == DETECTIONS and self.join:
            try:
                with self._lock:
                    t0 = time.perf_counter()
                    commands, setpoints, done = self.core.on_detections(msg)
                    self._step_s.append(time.perf_counter() - t0)
                    del self._step_s[:-2000]
            finally:        # always an answer: the frames wait for it
                self._send(commands, setpoints, tick=int(msg["stamp_ns"]))
                self._joined = True
            settle(done)
            return
        with self._lock:
            if topic == DETECTIONS:
                t0 = time.perf_counter()
                commands, setpoints, done = self.core.on_detections(msg)
                self._step_s.append(time.perf_counter() - t0)
                del self._step_s[:-2000]
            elif topic == LINK:
                done = self.core.on_link(msg)
            elif topic == STATUS:
                changed = self.core.on_status(msg)
                cbs = list(self._status_cbs)
            elif topic == TRUTH:
                self.core.on_truth(msg)
        if commands or setpoints:
            self._send(commands, setpoints)
        settle(done)
        for r, s in changed:
            for cb in cbs:
                self._call(cb, r, s)

    def _call(self, cb, robot: int, status: str) -> None:
        try:
            cb(robot, status)
        except Exception as e:
            logs.get("swarm").error("on_status callback failed: %s: %s", type(e).__name__, e)

    def _watchdog(self) -> None:
        now = time.monotonic()
        with self._lock:
            done = self.core.expire(now, self.outcome_timeout_s)
        settle(done)
        # the bus is gone when the session is connected to nothing (the router died, the network went): at once,
        # whatever the system's pace; a system still connected but silent has stalled: only after stale_s (a
        # loaded start-up, a service being restarted, lockstep waiting on a slow one go quiet for many seconds)
        if self._gone is None and now - self._links_checked >= 0.5 and self.bus is not None:
            self._links_checked = now
            alone = self.bus.connected() == 0
            self._alone_since = (self._alone_since or now) if alone else None
            if alone and now - self._alone_since >= self.alone_s:
                self._gone = (f"the bus went away: connected to no router and no peer for {self.alone_s:.0f} s "
                              f"({', '.join(self.bus_config.connect) or 'peer discovery'})")
                self._fail_all(BusGone(self._gone))
        if self._gone is None and now - self._last_msg > self.stale_s:
            self._gone = (f"no message from the system for {self.stale_s:.0f} s though the bus is connected: the "
                          f"system has stalled")
            self._fail_all(BusGone(self._gone))

    def _fail_all(self, err: SwarmError) -> None:
        with self._lock:
            done = self.core.fail_all(err)
        settle(done)


def camera_intrinsics(cfg: dict):
    """(camera matrix, distortion, (w, h)) of the configured camera, at the frame size the camera delivers."""
    from swarmlight.calibration import embed_camera_calibration, scaled_intrinsics
    import numpy as np
    cam = embed_camera_calibration(cfg)["camera"]
    size = (int(cam["width"]), int(cam["height"]))
    intr = cam.get("intrinsics")
    if not intr:
        raise NoArenaFrame("the arena frame needs the camera's intrinsics: set [camera] calibration")
    K = scaled_intrinsics(np.asarray(intr["camera_matrix"], float), tuple(intr["image_size"]) if
                          intr.get("image_size") else None, size)
    return K, np.asarray(intr.get("dist_coeffs", []), float), size
