"""The application API's pure core: what a Swarm knows of the robots and what it owes its callers
(swarmlight/app/swarm.py is the bus shell around it).

Deterministic over its inputs: the bus messages handed to it (detections, link events, robot status, the
simulated arena's truth) and the times the shell gives (`now`, monotonic seconds, only for the link's outcome
deadlines). It reads no clock and no bus and takes no lock: the shell serialises calls. A request is a
concurrent.futures.Future; the core never resolves one itself but returns what each is to end with
(`Settle`), so the shell resolves them outside its lock (a caller's done-callback may call back into the
Swarm)."""
from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass, replace

from swarmlight import velocity
from swarmlight.drive import Drive
from swarmlight.safety import SafetyFilter

from . import control, goals
from .errors import (CommandRejected, GoalError, GoalTimeout, GoalUnreachable, LinkFailed, NoArenaFrame, RobotLost,
                     RobotNotSeen, SwarmError)
from .steer import Steering, steer_config
from .frame import ArenaFrame, Pose, fit_arena_frame, pairs_from_truth
from .. import link as linkmod, topics

SEEN_NS = 1_000_000_000      # a robot counts as seen when the camera had it within this (the detections' time)
GOAL_ERRORS = {"unreachable": GoalUnreachable, "timeout": GoalTimeout, "lost": RobotLost, "link": LinkFailed}
TRUTH = topics.ARENA_TRUTH
KEEP_FOR_FRAME = 30          # detections and truths kept (by stamp) until the arena frame is fitted

Settle = list[tuple[Future, object]]      # each future with its result, or the SwarmError it raises


@dataclass(frozen=True)
class Acked:
    """A command's outcome: the robot showed it executed it."""
    robot: int
    request_id: str
    attempts: int
    stamp_ns: int


def settle(done: Settle) -> None:
    """Resolve each future with its value (a SwarmError: raised), once: a future already done is left."""
    for fut, value in done:
        if fut.done():
            continue
        if isinstance(value, SwarmError):
            fut.set_exception(value)
        else:
            fut.set_result(value)


class SwarmCore:
    """Poses, sightings, statuses, the drives awaiting their link outcome and the goals in the planner.

    With CONFIG (the Swarm's): velocity control (swarmlight/velocity.py) once the arena frame is known:
    `set_velocities` through the safety filter (SAFETY None: [safety] enabled; False turns it off, explicitly),
    and, on a layout that streams setpoints, go_to/formation on Steering (swarmlight/app/steer.py), their
    velocities sent as setpoints each detections message; on the paper's layouts go_to/formation stay on
    control.GoalSet (stop-and-wait) and set_velocities sends the nearest quantised move."""

    def __init__(self, request_prefix: str, layout: str, config: dict | None = None, safety: bool | None = None,
                 hold_ms: int = 500):
        self.request_prefix, self.layout = request_prefix, layout
        self.config, self.safety_on, self.hold_ms = config, safety, hold_ms
        self.streams = velocity.streams(layout)
        self.steering: Steering | None = None
        self.velocities: velocity.Velocities | None = None
        self.motor: Drive | None = None
        self.level_mps = 0.0
        self._steered: dict[str, dict] = {}        # group -> {"t0": s, "timeout": s, "robots": [...]}
        self._m8_busy: dict[int, str] = {}         # robot -> the request id of its velocity move in flight (motion8)
        self.clock: velocity.StreamClock | None = None   # when a setpoint decided now runs (the streams' frames)
        self._changes: dict[int, list] = {}               # robot -> [(stamp, (left, right))]: its last new setpoints
        self.lag: velocity.SeenLag | None = None          # no stream timing: the latency the camera shows
        self.lag_floor_s = 0.0
        self._streamed: dict[int, tuple] = {}             # robot -> the (left, right) its stream sent last
        self.predicted: list[tuple] = []                  # (robot, stamp, (left, right), run s predicted) a change
        self.frame: ArenaFrame | None = None
        self.planner: control.GoalSet | None = None
        self.poses: dict[int, Pose] = {}
        self.seen_ns: dict[int, int] = {}          # robot -> stamp of the last detections that had it
        self.stamp_ns: int | None = None           # the latest detections' stamp
        self.status: dict[int, str] = {}
        self._drives: dict[str, tuple[Future, float, int]] = {}   # request id -> (future, deadline, robot)
        self._goals: dict[str, Future] = {}        # group -> future
        self._group_poses: dict[str, dict[int, Pose]] = {}
        self._give_way: set[int] = set()
        self._n = 0
        self.truths: dict[int, dict] = {}          # stamp -> truth, until the frame is fitted (sim only)
        self.dets: dict[int, dict] = {}            # stamp -> detections, likewise

    # ------------------------------------------------------------------ reading
    def recent(self, robot: int) -> bool:
        last = self.seen_ns.get(robot)
        return last is not None and self.stamp_ns is not None and self.stamp_ns - last <= SEEN_NS

    def seen_poses(self) -> dict[int, Pose]:
        return {r: p for r, p in self.poses.items() if self.recent(r)}

    def check_seen(self, robot: int) -> None:
        """Raises RobotNotSeen, naming the robots that are, unless the camera had ROBOT within SEEN_NS."""
        last, now = self.seen_ns.get(robot), self.stamp_ns
        if last is None or now is None or now - last > SEEN_NS:
            seen = sorted(r for r, s in self.seen_ns.items() if now is not None and now - s <= SEEN_NS)
            raise RobotNotSeen(f"robot {robot} is not seen" + ("" if last is None else
                               f" (last seen {(now - last) / 1e9:.1f} s ago)") +
                               f"; the robots seen are {', '.join(map(str, seen)) or 'none'}")

    # ------------------------------------------------------------------ the arena frame
    def use_frame(self, frame: ArenaFrame, plant: control.Plant) -> None:
        """The arena frame found: the poses of the detections kept so far, and a planner on that floor."""
        self.frame = frame
        for d in sorted(self.dets.values(), key=lambda m: m["stamp_ns"]):
            self.poses.update(frame.poses(d))
        self.truths.clear()
        self.dets.clear()
        self.planner = control.GoalSet(plant)
        self.planner.give_way = set(self._give_way)
        if self.config is not None:
            timed = self.streams and bool(self.config.get("safety", {}).get("stream_timing", True))
            sc = velocity.safety_config(self.config, frame.floor, self.safety_on, timed)
            self.motor = Drive.from_config(self.config)
            self.level_mps = 7 * self.motor.wheel_speed_mps / linkmod.SETPOINT_MAX
            self.velocities = velocity.Velocities(SafetyFilter(sc), self.motor, self.level_mps)
            if self.streams:
                self.steering = Steering(SafetyFilter(sc), steer_config(self.config))
                if timed:
                    self.clock = velocity.StreamClock(velocity.link_timing(self.config))
                elif bool(self.config.get("safety", {}).get("latency_from_link", True)):    # else latency_s as said
                    self.lag, self.lag_floor_s = velocity.SeenLag(), sc.latency_s

    @property
    def safety_config(self):
        return None if self.velocities is None else self.velocities.safety.cfg

    @property
    def latency_known(self) -> bool:
        """False while the latency the camera shows is still to be measured (SeenLag: too few samples yet)."""
        return self.velocities is not None and (self.lag is None or self.lag.value_s() is not None)

    def frame_from_truth(self, intrinsics, tag_m: float, frames: int = 3) -> ArenaFrame | None:
        """The arena frame from FRAMES camera frames and the truth at their stamps: the tags' centres where 4
        robots or more are seen (4 points not on a line; robots that stand give the same point in every frame),
        else every tag's 4 corners from its true pose (a robot's heading and the tag's size); None while the
        camera sees no robot yet."""
        stamps = sorted(set(self.truths) & set(self.dets))[-frames:]
        if len(stamps) < frames:
            return None
        dets, truths = {s: self.dets[s] for s in stamps}, {s: self.truths[s] for s in stamps}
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
        return fit_arena_frame(pairs, *intrinsics, floor=(0.0, 0.0, *floor), tag_m=tag_m,
                               source=f"the simulated arena's ground truth, {frames} camera frames, "
                                      f"{len(seen)} robots' tag {'corners' if few else 'centres'}")

    # ------------------------------------------------------------------ from the bus
    def on_truth(self, msg: dict) -> None:
        if self.planner is None:
            self.truths[msg["stamp_ns"]] = msg
            _keep_newest(self.truths)

    def on_detections(self, msg: dict) -> tuple[list[dict], list[dict], Settle]:
        """(the commands to send, the setpoints to send, the goals that ended)."""
        s = int(msg["stamp_ns"])
        self.stamp_ns = s
        for m in msg.get("markers", []):
            self.seen_ns[int(m["id"])] = s
        if self.frame is None:
            self.dets[s] = msg
            _keep_newest(self.dets)
            return [], [], []
        self.poses.update(self.frame.poses(msg))
        if self.planner is None:
            return [], [], []
        seen = {r: p for r, p in self.poses.items() if self.seen_ns.get(r) == s}
        moves, ended = self.planner.step(s, seen)
        commands = [{"robot": mv.robot, "left": mv.left, "right": mv.right, "duration_ms": mv.duration_ms,
                     "layout": self.layout, "request_id": mv.request_id} for mv in moves]
        done = self._ended(ended)
        setpoints: list[dict] = []
        t = s / 1e9
        xyh = {r: (p.x_m, p.y_m, p.heading_rad) for r, p in self.seen_poses().items()}
        if self.steering is not None and (self.steering.tracks or self.steering.halt):
            mine = {r: xyh[r] for r in self.steering.tracks if r in seen}
            # every other robot seen lately stands in the way: a steered one the camera missed this frame too
            standing = {r: p for r, p in xyh.items() if r not in mine}
            out, ended2 = self.steering.step(t, mine, standing, self._effect(mine, s))
            reqs = velocity.setpoint_requests(self.motor, out, self.level_mps, self.hold_ms)
            self.steering.safety.replace(velocity.sent_velocities(self.motor, reqs, self.level_mps))
            setpoints += reqs
            done += self._steer_ended(ended2, s)
            done += self._steer_timeouts(s)
        if self.velocities is not None and (self.velocities.want or self._m8_busy):
            steered = set(self.steering.tracks) if self.steering is not None else set()
            here = {r: xyh[r] for r in seen if r in xyh}
            out, stopped = self.velocities.step(t, here,
                                                {r: p for r, p in xyh.items() if r not in self.velocities.want},
                                                self._effect(here, s))
            if self.streams:
                stop = {r: (0.0, 0.0) for r in stopped if r not in steered and self.recent(r)}
                reqs = velocity.setpoint_requests(self.motor, {**out, **stop}, self.level_mps, self.hold_ms)
                self.velocities.safety.replace(velocity.sent_velocities(self.motor, reqs, self.level_mps))
                setpoints += reqs
            else:
                for r, (v, w) in sorted(out.items()):
                    if r in self._m8_busy:
                        continue
                    left, right, ms = velocity.motion8_move(self.motor, v, w)
                    if left == 0 and right == 0:
                        continue
                    rid = self.request_id("vel", r)
                    self._m8_busy[r] = rid
                    commands.append({"robot": r, "left": left, "right": right, "duration_ms": ms,
                                     "layout": self.layout, "request_id": rid})
        for q in setpoints:
            lr, past = (q["left"], q["right"]), self._changes.setdefault(q["robot"], [])
            if not past or past[-1][1] != lr:
                past.append((s, lr))
                del past[:-8]
                if self.clock is not None:       # for a measurement's sake: when the Swarm expects it to run
                    self.predicted.append((q["robot"], s, lr, self.clock.effect_s(q["robot"], s)))
                    del self.predicted[:-20000]
        return commands, setpoints, done

    def on_link(self, e: dict) -> Settle:
        rid, ev = e.get("command_id"), e["event"]
        if ev == "confirmed" and self.lag is not None and e.get("setpoint"):
            self._seen_running(int(e["robot"]), e["setpoint"], int(e["stamp_ns"]))
        if ev == "streamed" and self.clock is not None and e.get("end_frame") is not None:
            r = int(e["robot"])
            self.clock.streamed(r, int(e["end_frame"]))
            sp = e.get("setpoint") or {}
            lr = (sp.get("left"), sp.get("right"))
            if lr != self._streamed.get(r):
                # which of the Swarm's decisions the frame carries: the one as of its planning (the Swarm joined
                # the lockstep) or as of a camera period before (its answer came after the detections)
                sig, T = int(e["stamp_ns"]), self.clock.t.camera_period_ns
                now, before = _as_of(self._changes.get(r, []), sig), _as_of(self._changes.get(r, []), sig - T)
                if now != before and lr in (now, before):
                    self.clock.observe(sig - (0 if lr == now else T), sig)
            self._streamed[r] = lr
        if rid is None or ev not in ("acked", "failed"):
            return []
        if self.planner is not None:
            self.planner.link_event(int(e["robot"]), rid, ev, int(e["stamp_ns"]))
        if self._m8_busy.get(int(e["robot"])) == rid:
            del self._m8_busy[int(e["robot"])]
        item = self._drives.pop(rid, None)
        if item is None:
            return []
        if ev == "acked":
            return [(item[0], Acked(int(e["robot"]), rid, int(e.get("attempt") or 1), int(e["stamp_ns"])))]
        why = e.get("reason") or "failed"
        err = CommandRejected if why.startswith("rejected") or why.startswith("queue full") else LinkFailed
        return [(item[0], err(f"robot {e['robot']}: {why}"))]

    def on_status(self, msg: dict) -> list[tuple[int, str]]:
        """The robots whose status changed, with the new one ("stale": its pulse not seen for two periods)."""
        changed = []
        for r in msg.get("robots", []):
            s = "stale" if r.get("stale") else (r.get("status") or "unknown")
            if self.status.get(r["robot"]) != s:
                self.status[r["robot"]] = s
                changed.append((r["robot"], s))
        return changed

    # ------------------------------------------------------------------ requests
    def request_id(self, kind: str, robot: int) -> str:
        self._n += 1
        return f"{self.request_prefix}-{kind}-{robot}-{self._n}"

    def drive(self, fut: Future, robot: int, left: int, right: int, ms: int, layout: str, deadline: float) -> dict:
        """The command to send for FUT, which ends with its link outcome (or fails at DEADLINE, `expire`)."""
        self.check_seen(robot)
        rid = self.request_id("drive", robot)
        self._drives[rid] = (fut, deadline, robot)
        return {"robot": robot, "left": left, "right": right, "duration_ms": ms, "layout": layout,
                "request_id": rid}

    def wheel_setpoints(self, wheels: dict, hold_s: float, level_mps: float) -> tuple[list[dict], list[int]]:
        """Link 2 setpoints for {robot: (left, right)} wheel speeds in m/s, each a whole number of levels of
        level_mps (CommandRejected otherwise: never rounded, never clamped), held hold_s (one of link.HOLDS_MS).
        Returns the setpoints for the robots seen and the robots not seen (they get none, and stop after their
        hold)."""
        hold_ms = int(round(hold_s * 1000))
        if hold_ms not in linkmod.HOLDS_MS:
            raise CommandRejected(f"hold={hold_s!r} s: a setpoint holds one of "
                                  f"{', '.join(f'{h / 1000:g}' for h in linkmod.HOLDS_MS)} s")
        out, unseen = [], []
        for robot, lr in sorted(wheels.items()):
            levels = []
            for name, v in zip(("left", "right"), lr):
                q = float(v) / level_mps
                if abs(q - round(q)) > 1e-6 or abs(round(q)) > linkmod.SETPOINT_MAX:
                    raise CommandRejected(
                        f"robot {robot}: {name} = {v!r} m/s is not a wheel speed the link sends: whole levels of "
                        f"{level_mps:g} m/s up to {linkmod.SETPOINT_MAX * level_mps:g} m/s either way")
                levels.append(int(round(q)))
            try:
                self.check_seen(int(robot))
            except RobotNotSeen:
                unseen.append(int(robot))
                continue
            out.append({"robot": int(robot), "left": levels[0], "right": levels[1], "hold_ms": hold_ms})
        return out, unseen

    def give_way(self, robots) -> None:
        self._give_way = set(robots)
        if self.planner is not None:
            self.planner.give_way = set(robots)

    def formation(self, fut: Future, targets, tol: float, timeout_s: float, robots: list[int] | None,
                  kind: str) -> Settle:
        """FUT's goals to the planner: targets {robot: (x, y)}, or places the robots seen (or ROBOTS) are
        assigned to with the least total squared distance. Raises the SwarmError of a request refused at once."""
        if self.planner is None:
            raise NoArenaFrame("no arena frame: go_to and formation need one (`swarmlight calibrate arena`)")
        if not isinstance(targets, dict):
            pool = sorted(robots if robots is not None else self.seen_poses())
            for r in pool:
                self.check_seen(r)
            try:
                targets = goals.assign(pool[:len(targets)], [tuple(t) for t in targets],
                                       {r: (p.x_m, p.y_m) for r, p in self.poses.items()})
            except ValueError as e:
                raise GoalUnreachable(f"formation: {e}") from None
        for r in targets:
            self.check_seen(r)
        if self.steering is not None:
            return self._steer_formation(fut, targets, tol, timeout_s, kind)
        busy = [r for r in targets if self.planner.has_goal(r)]
        if busy:
            raise GoalUnreachable(f"robot {busy[0]} has a goal already")
        self._n += 1
        group = f"{kind}-{self._n}"
        self._goals[group] = fut
        self._group_poses[group] = {}
        return self._ended(self.planner.add([control.Goal(int(r), float(x), float(y), float(tol), None,
                                                          int(timeout_s * 1e9), group)
                                             for r, (x, y) in targets.items()]))

    def _seen_running(self, robot: int, sp: dict, seen_ns: int) -> None:
        """A setpoint the camera saw ROBOT run at SEEN_NS: its latency from the frame it was decided on (SeenLag), and
        the filters' latency (their prediction and margin) from the estimate, never below the mode's own, and their
        margin for its spread."""
        lr = (sp.get("left"), sp.get("right"))
        decided = next((s for s, v in reversed(self._changes.get(robot, [])) if v == lr and s <= seen_ns), None)
        if decided is None:
            return
        self.lag.add((seen_ns - decided) / 1e9)
        est = self.lag.value_s()
        if est is None:
            return
        want, spread = max(self.lag_floor_s, est), self.lag.spread_s()
        for f in (self.velocities.safety, self.steering.safety):
            if abs(f.cfg.latency_s - want) > 0.005 or abs(f.cfg.jitter_s - spread) > 0.005:
                f.cfg = replace(f.cfg, latency_s=want, jitter_s=spread)

    def _effect(self, robots, s: int) -> dict[int, float] | None:
        """When the setpoints decided now run, for the robots whose streams say (StreamClock)."""
        if self.clock is None:
            return None
        out = {r: self.clock.effect_s(r, s) for r in robots}
        return {r: x for r, x in out.items() if x is not None} or None

    def set_velocities(self, velocities: dict, hold_s: float) -> list[int]:
        """Robot -> (v m/s, omega rad/s) asked for until HOLD_S after the latest detections, each filtered and sent
        each detections message (the robots seen; returned). A robot steered to a goal is refused."""
        if self.velocities is None:
            raise NoArenaFrame("no arena frame: set_velocities needs one (`swarmlight calibrate arena`)")
        steered = [r for r in velocities if (self.steering is not None and r in self.steering.tracks)
                   or (self.planner is not None and self.planner.has_goal(r))]
        if steered:
            raise CommandRejected(f"robot {steered[0]} is driving to a goal: its velocities are the goal's")
        try:
            self.velocities.ask(self.stamp_ns / 1e9, velocities, hold_s)
        except ValueError as e:
            raise CommandRejected(str(e)) from None
        return sorted(r for r in velocities if self.recent(int(r)))

    def _steer_formation(self, fut: Future, targets: dict, tol: float, timeout_s: float, kind: str) -> Settle:
        busy = [r for r in targets if r in self.steering.tracks]
        if busy:
            raise GoalUnreachable(f"robot {busy[0]} has a goal already")
        if self.velocities is not None:
            self.velocities.drop(targets)
        seen = {r: (p.x_m, p.y_m, p.heading_rad) for r, p in self.seen_poses().items()}
        poses = {int(r): seen[int(r)] for r in targets}
        standing = {r: p for r, p in seen.items() if r not in targets}
        movable = {r for r in standing if r not in self._give_way and r not in self.steering.tracks
                   and not (self.velocities is not None and r in self.velocities.want)}
        self._n += 1
        group = f"{kind}-{self._n}"
        try:
            self.steering.add({int(r): (float(x), float(y)) for r, (x, y) in targets.items()}, float(tol), group,
                              poses, standing, movable)
        except GoalError as e:
            raise type(e)(str(e)) from None
        self._goals[group] = fut
        self._group_poses[group] = {}
        self._steered[group] = {"t0": self.stamp_ns, "timeout_ns": int(timeout_s * 1e9), "robots": sorted(targets)}
        return []

    def _steer_ended(self, ended: list, s: int) -> Settle:
        done: Settle = []
        for e in ended:
            group = e.group[len("aside-"):] if e.group.startswith("aside-") else e.group
            if group not in self._goals or (e.error is None and group != e.group):
                continue
            if e.error is not None:
                fut = self._goals.pop(group)
                self._group_poses.pop(group, None)
                self._steered.pop(group, None)
                self.steering.cancel(group)
                done.append((fut, e.error))
                continue
            if e.pose is not None:
                self._group_poses[group][e.robot] = Pose(float(e.pose[0]), float(e.pose[1]), float(e.pose[2]), s)
            elif e.robot in self.poses:          # not in this frame's detections: where the camera had it last
                self._group_poses[group][e.robot] = self.poses[e.robot]
        for group in sorted({e.group for e in ended if e.error is None}):
            if group in self._goals and not any(t.group in (group, f"aside-{group}")
                                                for t in self.steering.tracks.values()):
                fut, got = self._goals.pop(group), self._group_poses.pop(group)
                self._steered.pop(group, None)
                done.append((fut, next(iter(got.values())) if group.startswith("goto-") else dict(got)))
        return done

    def _steer_timeouts(self, s: int) -> Settle:
        done: Settle = []
        for group, g in list(self._steered.items()):
            if s - g["t0"] > g["timeout_ns"] and group in self._goals:
                left = sorted(r for r, t in self.steering.tracks.items() if t.group in (group, f"aside-{group}"))
                self.steering.cancel(group)
                self.steering.cancel(f"aside-{group}")
                self.steering.after.pop(f"aside-{group}", None)
                del self._steered[group]
                self._group_poses.pop(group, None)
                done.append((self._goals.pop(group), GoalTimeout(
                    f"{group}: robots {', '.join(map(str, left)) or '?'} not at their places after "
                    f"{g['timeout_ns'] / 1e9:.0f} s")))
        return done

    def expire(self, now: float, timeout_s: float) -> Settle:
        """The drives with no link outcome by their deadline: failed."""
        late = [rid for rid, (_, dl, _) in self._drives.items() if now > dl]
        out: Settle = []
        for rid in late:
            fut, _, robot = self._drives.pop(rid)
            out.append((fut, LinkFailed(f"robot {robot}: no outcome from the link within {timeout_s:.0f} s")))
        return out

    def fail_all(self, err: SwarmError) -> Settle:
        """Every request pending ends with ERR (a copy each); the planner drops every goal."""
        futs = [f for f, _, _ in self._drives.values()] + list(self._goals.values())
        self._drives.clear()
        self._goals.clear()
        self._group_poses.clear()
        if self.planner is not None:
            self.planner.clear()
        if self.steering is not None:
            self.steering.tracks.clear()
            self.steering.after.clear()
        self._steered.clear()
        if self.velocities is not None:
            self.velocities.want.clear()
        return [(f, type(err)(str(err))) for f in futs]

    def _ended(self, ended: list[control.Ended]) -> Settle:
        """Goals that ended: a failed one fails its whole request (the rest of it is called off); a request
        whose goals are all reached resolves with every robot's pose (a go_to's with its one pose)."""
        done: Settle = []
        for e in ended:
            if self._goals.get(e.group) is None:
                continue
            if e.ok:
                self._group_poses[e.group][e.robot] = e.pose
                continue
            fut = self._goals.pop(e.group)
            self._group_poses.pop(e.group, None)
            self.planner.cancel(e.group)
            done.append((fut, GOAL_ERRORS[e.kind](e.reason)))
        for group in {e.group for e in ended if e.ok}:
            if group in self._goals and not self.planner.has_group(group):
                fut, got = self._goals.pop(group), self._group_poses.pop(group)
                done.append((fut, next(iter(got.values())) if group.startswith("goto-") else dict(got)))
        return done


def _as_of(changes: list, t: int):
    """The value of the latest change at or before T (None before the first)."""
    return next((lr for s, lr in reversed(changes) if s <= t), None)


def _keep_newest(by_stamp: dict) -> None:
    while len(by_stamp) > KEEP_FOR_FRAME:
        by_stamp.pop(min(by_stamp))
