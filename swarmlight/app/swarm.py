"""`swarmlight.Swarm`: the application API, a bus client like the services (the imperative shell around the
go-to planner of control.py).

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

import math
import os
import queue
import sys
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from swarmlight import config as configmod
from swarmlight import link as linkmod
from swarmlight.bus import Bus, BusConfig

from . import control
from .errors import (BusGone, CommandRejected, GoalTimeout, GoalUnreachable, LinkFailed, NoArenaFrame,
                     RobotLost, RobotNotSeen, SwarmError)
from .frame import ArenaFrame, Pose, fit_arena_frame, load_arena_frame, pairs_from_truth
from .. import topics

DETECTIONS, LINK, STATUS, TRUTH = (topics.DETECT_MARKERS, topics.PROTOCOL_LINK, topics.PROTOCOL_STATUS,
                                   topics.ARENA_TRUTH)
COMMANDS = topics.APP_COMMAND
SEEN_NS = 1_000_000_000      # a robot counts as seen when the camera had it within this (system time)
GOAL_ERRORS = {"unreachable": GoalUnreachable, "timeout": GoalTimeout, "lost": RobotLost, "link": LinkFailed}


@dataclass(frozen=True)
class Acked:
    """A command's outcome: the robot showed it executed it."""
    robot: int
    request_id: str
    attempts: int
    stamp_ns: int


class Swarm:
    def __init__(self, connect: str | list[str] | None = None, *, mode: str = "peer", listen: list[str] = (),
                 multicast: bool | None = None, secure: str | None = None, identity: str = "app",
                 zenoh_config: str | None = None, bus: BusConfig | None = None, config: str | None = None,
                 sets: list[str] = (), arena_frame: str | ArenaFrame | None = None, wait_s: float = 5.0,
                 outcome_timeout_s: float = 15.0, stale_s: float = 60.0, alone_s: float = 2.0):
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
        self.frame: ArenaFrame | None = arena_frame if isinstance(arena_frame, ArenaFrame) else None
        rt = self.cfg["robot_types"][self.cfg.get("detect", {}).get("robot_type") or "swarmbot"]
        self.tag_m = float(rt["tag_size_m"])
        self.body_radius_m = float(rt["body_radius"]) * self.tag_m
        self.layout = str(self.cfg["link"].get("layout", linkmod.DEFAULT_LAYOUT))
        self._lock = threading.RLock()
        self._inbox: "queue.Queue[tuple[str, dict | None]]" = queue.Queue()
        self._poses: dict[int, Pose] = {}
        self._seen_ns: dict[int, int] = {}           # robot -> stamp of the last detections that had it
        self._stamp_ns: int | None = None            # the latest detections stamp
        self._status: dict[int, str] = {}
        self._status_cbs: list[Callable[[int, str], None]] = []
        self._drives: dict[str, tuple[Future, float, int]] = {}   # request id -> (future, wall deadline, robot)
        self._goals: dict[str, Future] = {}         # group -> future
        self._group_poses: dict[str, dict[int, Pose]] = {}
        self._planner: control.GoalSet | None = None
        self._give_way: set[int] = set()
        self._n = 0
        self._alive = True
        self._gone: str | None = None
        self._last_msg = time.monotonic()
        self._truth: dict[int, dict] = {}            # stamp -> truth (sim floor calibration only)
        self._dets: dict[int, dict] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.bus: Bus | None = None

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
        while self._stamp_ns is None and time.monotonic() < deadline and self._gone is None:
            time.sleep(0.02)
        if self._stamp_ns is None:
            self.close()
            raise BusGone(f"no camera detections ({DETECTIONS}) within {self.wait_s:.0f} s")
        self._find_frame(deadline + self.wait_s)
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5)
        self._fail_all(BusGone("the swarm was closed"))
        if self.bus is not None:
            try:
                self.bus.close()
            finally:
                self.bus = None

    # ------------------------------------------------------------------ the arena frame
    def _find_frame(self, deadline: float) -> None:
        if self.frame is not None:
            pass
        elif self.frame_arg is not None:
            self.frame = load_arena_frame(self.frame_arg)
        else:
            t_sim = time.monotonic() + 1.0
            while not self._truth and time.monotonic() < t_sim:
                time.sleep(0.02)
            default = configmod.resolve_path(str(self.cfg.get("app", {}).get("arena_frame") or ""))
            if self._truth:    # the simulated arena: its ground truth is the floor's tape measure
                while time.monotonic() < deadline and self.frame is None:
                    with self._lock:
                        self.frame = self._frame_from_truth()
                    time.sleep(0.05)
            elif default and Path(default).is_file():
                self.frame = load_arena_frame(default)
        if self.frame is not None:
            with self._lock:
                for d in sorted(self._dets.values(), key=lambda m: m["stamp_ns"]):
                    self._poses.update(self.frame.poses(d))
                self._truth.clear()
                self._dets.clear()
                self._planner = control.GoalSet(self.plant())
                self._planner.give_way = set(self._give_way)

    def _frame_from_truth(self, frames: int = 3) -> ArenaFrame | None:
        """The arena frame from FRAMES camera frames and the truth at their stamps: the tags' centres where 4
        robots or more are seen (4 points not on a line; robots that stand give the same point in every frame),
        else every tag's 4 corners from its true pose (a robot's heading and the tag's size); None while the
        camera sees no robot yet."""
        stamps = sorted(set(self._truth) & set(self._dets))[-frames:]
        if len(stamps) < frames:
            return None
        dets, truths = {s: self._dets[s] for s in stamps}, {s: self._truth[s] for s in stamps}
        seen = {int(m["id"]) for d in dets.values() for m in d.get("markers", []) if m.get("corners")}
        if not seen:
            return None
        few = len(seen) < 4
        pairs, floor = pairs_from_truth(dets, truths, heading=few)
        if floor is None:
            raise NoArenaFrame(f"{TRUTH} carries no floor_m: this arena is too old to calibrate from")
        if few and not any(len(ref) == 3 for _, ref in pairs):
            raise NoArenaFrame(f"{TRUTH} gives no heading_rad, and {len(seen)} robot(s) seen give "
                               f"{len(seen)} tag centre(s): the arena frame needs 4 points not on a line")
        return fit_arena_frame(pairs, *camera_intrinsics(self.cfg), floor=(0.0, 0.0, *floor), tag_m=self.tag_m,
                               source=f"the simulated arena's ground truth, {frames} camera frames, "
                                      f"{len(seen)} robots' tag {'corners' if few else 'centres'}")

    def plant(self) -> control.Plant:
        a = self.cfg.get("arena", {})
        if self.frame is None:
            raise NoArenaFrame("no arena frame: give Swarm(arena_frame=FILE) (`swarmlight calibrate arena`)")
        return control.Plant(body_radius_m=self.body_radius_m, wheel_speed_mps=float(a.get("wheel_speed_mps", 0.02)),
                             wheel_base_m=float(a.get("wheel_base_m", 0.15)), floor=self.frame.floor,
                             layout=self.layout)

    # ------------------------------------------------------------------ reading
    def poses(self) -> dict[int, Pose]:
        """The latest pose of every robot the camera sees now, in the arena frame."""
        self._check()
        if self.frame is None:
            raise NoArenaFrame("no arena frame: poses in metres need `swarmlight calibrate arena` "
                               "(or the simulated arena's ground truth)")
        with self._lock:
            return {r: p for r, p in self._poses.items() if self._recent(r)}

    def statuses(self) -> dict[int, str]:
        with self._lock:
            return dict(self._status)

    def on_status(self, callback: Callable[[int, str], None]) -> None:
        """callback(robot, status) now for every robot's status and on every change after: the status colours
        (low_battery, idle, lost, doing_action, charging, asleep; "unknown" before a first pulse; "stale" when the
        camera has not seen the robot's status pulse for two periods)."""
        with self._lock:
            self._status_cbs.append(callback)
            now = dict(self._status)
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
            self._check_seen(robot)
            rid = self._request_id("drive", robot)
            with self._lock:
                self._drives[rid] = (fut, time.monotonic() + self.outcome_timeout_s, robot)
            self._send([{"robot": robot, "left": left, "right": right, "duration_ms": ms, "layout": lay,
                         "request_id": rid}])
        except SwarmError as e:
            fut.set_exception(e)
        return fut

    def give_way(self, robots) -> None:
        """Robots that give way to this Swarm's goals (a priority): a robot blocked for long on its way
        (control.Plant.blocked_ns) may push through them; every other robot it goes round. For robots another
        application drives blind (the default mission's bump into each other anyway)."""
        with self._lock:
            self._give_way = set(robots)
            if self._planner is not None:
                self._planner.give_way = set(robots)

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
            if self._planner is None:
                raise NoArenaFrame("no arena frame: go_to and formation need one (`swarmlight calibrate arena`)")
            with self._lock:
                if not isinstance(targets, dict):
                    pool = sorted(robots if robots is not None else self.poses())
                    for r in pool:
                        self._check_seen(r)
                    try:
                        targets = control.assign(pool[:len(targets)], [tuple(t) for t in targets], self._poses)
                    except ValueError as e:
                        raise GoalUnreachable(f"formation: {e}") from None
                for r in targets:
                    self._check_seen(r)
                busy = [r for r in targets if r in self._planner.goals]
                if busy:
                    raise GoalUnreachable(f"robot {busy[0]} has a goal already")
                self._n += 1
                group = f"{_kind}-{self._n}"
                self._goals[group] = fut
                self._group_poses[group] = {}
                ended = self._planner.add([control.Goal(int(r), float(x), float(y), float(tol), None,
                                                        int(timeout_s * 1e9), group)
                                           for r, (x, y) in targets.items()])
                self._ended(ended)
        except SwarmError as e:
            fut.set_exception(e)
        return fut

    # ------------------------------------------------------------------ inside
    def _request_id(self, kind: str, robot: int) -> str:
        with self._lock:
            self._n += 1
            return f"{self.identity}-{os.getpid()}-{kind}-{robot}-{self._n}"

    def _check(self) -> None:
        if self._gone is not None:
            raise BusGone(self._gone)
        if self.bus is None:
            raise BusGone("the swarm is not open (use it in a `with`)")

    def _recent(self, robot: int) -> bool:
        last = self._seen_ns.get(robot)
        return last is not None and self._stamp_ns is not None and self._stamp_ns - last <= SEEN_NS

    def _check_seen(self, robot: int) -> None:
        with self._lock:
            last, now = self._seen_ns.get(robot), self._stamp_ns
        if last is None or now is None or now - last > SEEN_NS:
            seen = sorted(r for r, s in self._seen_ns.items() if now is not None and now - s <= SEEN_NS)
            raise RobotNotSeen(f"robot {robot} is not seen" + ("" if last is None else
                               f" (last seen {(now - last) / 1e9:.1f} s ago)") +
                               f"; the robots seen are {', '.join(map(str, seen)) or 'none'}")

    def _send(self, commands: list[dict]) -> None:
        try:
            self.bus.put(COMMANDS, {"stamp_ns": time.time_ns(), "tick_stamp_ns": None, "commands": commands})
        except Exception as e:
            raise BusGone(f"cannot publish on {COMMANDS}: {type(e).__name__}: {e}") from None

    def _protocol_alive(self, alive: bool) -> None:
        self._inbox.put(("alive", {"alive": alive}))

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                topic, msg = self._inbox.get(timeout=0.2)
            except queue.Empty:
                topic, msg = None, None
            try:
                if topic is not None:
                    self._last_msg = time.monotonic() if topic != "alive" else self._last_msg
                    self._on(topic, msg)
                self._watchdog()
            except Exception as e:          # a bug here must not leave a Future hanging
                print(f"[swarm] {type(e).__name__}: {e}", file=sys.stderr, flush=True)
                self._fail_all(SwarmError(f"the swarm's loop failed: {type(e).__name__}: {e}"))

    def _on(self, topic: str, msg: dict) -> None:
        if topic == "alive":
            if not msg["alive"]:
                self._gone = "the protocol service left the bus (or the bus went away)"
                self._fail_all(BusGone(self._gone))
            return
        if topic == DETECTIONS:
            self._detections(msg)
        elif topic == LINK:
            self._link(msg)
        elif topic == STATUS:
            self._statuses(msg)
        elif topic == TRUTH and self._planner is None:
            with self._lock:
                self._truth[msg["stamp_ns"]] = msg
                while len(self._truth) > 30:
                    self._truth.pop(min(self._truth))

    def _detections(self, msg: dict) -> None:
        S = int(msg["stamp_ns"])
        with self._lock:
            self._stamp_ns = S
            for m in msg.get("markers", []):
                self._seen_ns[int(m["id"])] = S
            if self.frame is None:
                self._dets[S] = msg
                while len(self._dets) > 30:
                    self._dets.pop(min(self._dets))
                return
            self._poses.update(self.frame.poses(msg))
            if self._planner is None:
                return
            seen = {r: p for r, p in self._poses.items() if self._seen_ns.get(r) == S}
            moves, ended = self._planner.step(S, seen)
        if moves:
            self._send([{"robot": mv.robot, "left": mv.left, "right": mv.right, "duration_ms": mv.duration_ms,
                         "layout": self.layout, "request_id": mv.request_id} for mv in moves])
        self._ended(ended)

    def _link(self, e: dict) -> None:
        rid, ev = e.get("command_id"), e["event"]
        if rid is None or ev not in ("acked", "failed"):
            return
        with self._lock:
            if self._planner is not None:
                self._planner.link_event(int(e["robot"]), rid, ev, int(e["stamp_ns"]))
            item = self._drives.pop(rid, None)
        if item is None:
            return
        fut = item[0]
        if ev == "acked":
            fut.set_result(Acked(int(e["robot"]), rid, int(e.get("attempt") or 1), int(e["stamp_ns"])))
        else:
            why = e.get("reason") or "failed"
            err = CommandRejected if why.startswith("rejected") or why.startswith("queue full") else LinkFailed
            fut.set_exception(err(f"robot {e['robot']}: {why}"))

    def _statuses(self, msg: dict) -> None:
        changed = []
        with self._lock:
            for r in msg.get("robots", []):
                s = "stale" if r.get("stale") else (r.get("status") or "unknown")
                if self._status.get(r["robot"]) != s:
                    self._status[r["robot"]] = s
                    changed.append((r["robot"], s))
            cbs = list(self._status_cbs)
        for r, s in changed:
            for cb in cbs:
                self._call(cb, r, s)

    def _call(self, cb, robot: int, status: str) -> None:
        try:
            cb(robot, status)
        except Exception as e:
            print(f"[swarm] on_status callback failed: {type(e).__name__}: {e}", file=sys.stderr, flush=True)

    def _ended(self, ended: list[control.Ended]) -> None:
        """Goals that ended: a failed one fails its whole request (the rest of it is called off); a request
        whose goals are all reached resolves with every robot's pose."""
        done: list[tuple[Future, object]] = []
        with self._lock:
            for e in ended:
                fut = self._goals.get(e.group)
                if fut is None:
                    continue
                if e.ok:
                    self._group_poses[e.group][e.robot] = e.pose
                    continue
                self._goals.pop(e.group)
                self._group_poses.pop(e.group, None)
                if self._planner is not None:
                    self._planner.cancel(e.group)
                done.append((fut, GOAL_ERRORS[e.kind](e.reason)))
            for group in {e.group for e in ended if e.ok}:
                if group in self._goals and not any(g.group == group for g in self._planner.goals.values()):
                    fut, got = self._goals.pop(group), self._group_poses.pop(group)
                    done.append((fut, next(iter(got.values())) if group.startswith("goto-") else dict(got)))
        for fut, value in done:
            if fut.done():
                continue
            if isinstance(value, SwarmError):
                fut.set_exception(value)
            else:
                fut.set_result(value)

    def _watchdog(self) -> None:
        now = time.monotonic()
        with self._lock:
            late = [(rid, f, robot) for rid, (f, dl, robot) in self._drives.items() if now > dl]
            for rid, _, _ in late:
                self._drives.pop(rid)
        for rid, f, robot in late:
            f.set_exception(LinkFailed(f"robot {robot}: no outcome from the link within "
                                       f"{self.outcome_timeout_s:.0f} s"))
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
            futs = [f for f, _, _ in self._drives.values()] + list(self._goals.values())
            self._drives.clear()
            self._goals.clear()
            if self._planner is not None:
                self._planner.goals.clear()
        for f in futs:
            if not f.done():
                f.set_exception(type(err)(str(err)))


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
