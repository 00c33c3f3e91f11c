"""`swarmlight up`: the whole system, every service (the recorder too) as its own process over zenoh.

It hosts the zenoh router the services connect to, starts the recorder first and the services after it, waits
until each is live, shows a live status, restarts a service that dies (a bounded number of times), and stops
everything cleanly at the end of the duration, on Ctrl-C or on SIGTERM, leaving no process behind.
"""
from __future__ import annotations

import json
import os
import re
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from .. import config as configmod
from .. import scenes
from .. import recording
from ..bus import Bus, BusConfig, add_bus_args
from ..service import Stop
from ..link import get_layout
from ..calibration import CalibrationError, projector_calibration_path
from ..startup import calibrate_sim_projector, first_run
from ..summary import TOPICS as SUMMARY_TOPICS, summarise
from .. import procs, topology
from ..procs import free_port
from ..helptext import count
from .. import topics

ROOT = configmod.ROOT
MAX_RESTARTS = 3
DRAIN_S = 8.0          # real time: how long the end of --duration waits for the commands in flight


@dataclass
class Child:
    name: str
    argv: list[str]
    log: Path
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started: float = 0.0
    fds: tuple[int, ...] = ()       # sockets the child inherits (the view's, bound here)
    env: dict[str, str] = field(default_factory=dict)   # more environment (not argv: /proc shows that to all)

    def start(self) -> None:
        f = open(self.log, "ab")
        # SWARM_PARENT_PID: the child ties its life to ours (swarmlight.service.die_with_parent)
        env = dict(os.environ, PYTHONUNBUFFERED="1", SWARM_PARENT_PID=str(os.getpid()), **self.env)
        env.setdefault("OPENBLAS_NUM_THREADS", "1")   # seven processes share the cores: no spinning BLAS threads
        # ... nor OpenCV's thread pool: a parallel loop waits for its slowest thread, and on a loaded machine that
        # one is descheduled (measured: detect's step took 100-150 ms for 18 ms of CPU, the loop's latency)
        env.setdefault("OPENCV_FOR_THREADS_NUM", "1")
        self.proc = subprocess.Popen([sys.executable, "-m", "swarmlight.cli", *self.argv], stdout=f,
                                     stderr=subprocess.STDOUT, env=env, cwd=ROOT, start_new_session=True,
                                     pass_fds=self.fds)
        self.started = time.monotonic()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> None:
        procs.stop(self.proc, timeout)


def drain(children: dict, mon: "Monitor", stop) -> None:
    """Real time, at the end of --duration: the mission (if here) asks for nothing more, and the commands the
    link holds are finished (acked or failed) before the services stop, for at most DRAIN_S: nothing asked for
    is cut off in flight."""
    if "mission" in children:
        children["mission"].stop()
    t_end = time.monotonic() + DRAIN_S
    n = len(mon.open)
    while mon.open and not stop and time.monotonic() < t_end:
        time.sleep(0.1)
    if n:
        print(f"\nup: the duration is over: {n} command(s) in flight, {len(mon.open)} still undecided after "
              f"{DRAIN_S:g} s", file=sys.stderr, flush=True)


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


class Monitor:
    """What `up` shows: gathered from the bus by its own session."""

    def __init__(self, bus: Bus, keep: bool, data_bits: int = 8):
        self.data_bits = data_bits          # a packet's data bits, in the configured layout
        self.keep = keep
        self.msgs: list[tuple[str, dict]] = []
        self.sim_ns = 0
        self.links: Counter = Counter()
        self.states: dict[int, str] = {}
        self.robots_seen: set[int] = set()
        self.times: dict[str, dict] = {}
        self.last_msg = time.monotonic()
        self.spots = 0                      # robot-frames of bits shown: the bits clocked out
        self.open: set[str] = set()         # commands the link queued and has not decided (acked or failed) yet
        self.pace_from: tuple[float, float] | None = None   # (wall, simulated s) the pace is measured from
        for k in (topics.PROTOCOL_LINK, topics.PROTOCOL_STATUS, topics.ARENA_TRUTH, topics.APP_COMMAND,
                  topics.PROJECT_FRAME, topics.PROTOCOL_SCHEDULE, "swarm/telemetry/*"):
            bus.subscribe(k, self.on)

    def on(self, topic: str, msg: dict) -> None:
        if not topic.startswith(topics.TELEMETRY_PREFIX):
            self.last_msg = time.monotonic()
        if topic == topics.ARENA_TRUTH:
            self.sim_ns = max(self.sim_ns, msg["sim_time_ns"])
        elif topic == topics.PROTOCOL_LINK and not msg.get("sync"):     # a sync carries no application data
            self.links[msg["event"]] += 1
            if msg["event"] == "queued":
                self.open.add(msg["command_id"])
            elif msg["event"] in ("acked", "failed"):
                self.open.discard(msg["command_id"])
        elif topic == topics.PROTOCOL_STATUS:
            for r in msg.get("robots", []):   # a stale robot (no status pulse for two periods) is not counted
                if r.get("stale"):
                    self.states.pop(r["robot"], None)
                    self.robots_seen.discard(r["robot"])
                else:
                    self.states[r["robot"]] = r.get("link_state", "?")
                    self.robots_seen.add(r["robot"])
        elif topic == topics.PROJECT_FRAME:
            self.spots += len(msg.get("spots", []))
        elif topic.startswith(topics.TELEMETRY_PREFIX):
            self.times[topic.rsplit("/", 1)[1]] = msg.get("times_ms", {})
            return
        if self.keep and not topic.startswith(topics.TELEMETRY_PREFIX):
            self.msgs.append((topic, msg))

    def line(self, duration: float | None, wall0: float, lockstep: bool = True) -> str:
        """The status line. It names the clock --duration counts (simulated seconds in lockstep, wall seconds
        else) and, in lockstep, the pace against the wall clock: measured from the first simulated time seen
        and shown once a wall second has passed since (before that, one frame's simulated time over a few ms
        read as thousands of times real time)."""
        sim = self.sim_ns / 1e9
        now = time.monotonic()
        t = sim if lockstep else now - wall0
        bar = ""
        if duration:
            done = min(1.0, t / duration)
            bar = "[" + "#" * int(done * 20) + "." * (20 - int(done * 20)) + f"] {done * 100:3.0f}% "
        if self.pace_from is None and sim > 0:
            self.pace_from = (now, sim)
        pace = ""
        if lockstep and self.pace_from and now - self.pace_from[0] >= 1.0:
            pace = f" ({(sim - self.pace_from[1]) / (now - self.pace_from[0]):4.2f}x real time)"
        clock = f"{'simulated' if lockstep else 'wall'} {t:6.1f}" + (f" of {duration:g}" if duration else "") + " s"
        if len(self.states) <= 10:          # a small swarm: each robot's link state
            st = " ".join(f"{r}:{v}" for r, v in sorted(self.states.items()))
        else:
            st = " ".join(f"{k}:{v}" for k, v in sorted(Counter(self.states.values()).items()))
        bps = self.spots / sim if sim else 0.0     # bits clocked to all robots per second (1 frame a bit)
        data = self.data_bits * self.links["acked"] / max(sim, 1e-9) if sim else 0.0
        det = self.times.get("detect", {}).get("step_ms")
        proto = self.times.get("protocol", {}).get("step_ms")
        return (f"{bar}{clock}{pace} | robots {len(self.robots_seen)} | "
                f"sent {self.links['sent']} acked {self.links['acked']} retried {self.links['retried']} "
                f"failed {self.links['failed']} | {bps:.0f} bit/s out, {data:.0f} data bit/s acked | {st} | "
                f"detect {det or 0:.1f} ms protocol {proto or 0:.1f} ms")


def run_up(a) -> int:
    sets = list(a.set)
    if a.sim and a.robots is not None and not a.config:   # a scene whose tags the camera reads (swarmlight/scenes.py)
        try:
            a.config, scene_sets = scenes.scene_for(a.robots)
        except scenes.SceneError as e:
            print(f"swarmlight up: {e}", file=sys.stderr)
            return 2
        sets = scene_sets + sets
    if a.robots is not None:
        sets.append(f"arena.robots={a.robots}")
    if a.seed is not None:
        sets.append(f"arena.seed={a.seed}")
    a.sim = not a.camera                                # a camera: hardware (or `swarmlight emulate`)
    if a.camera and (dev := re.fullmatch(r"(?:/dev/video)?(\d+)", a.camera)):   # OpenCV's index, as capture takes it
        print(f"swarmlight up: --camera {a.camera}: a V4L2 camera is given by its index: --camera camera:{dev[1]}",
              file=sys.stderr)
        return 2
    if a.camera_calib:
        sets.append(f"camera.calibration=\"{Path(a.camera_calib).resolve()}\"")
    if a.firmware:
        sets.append(f"arena.firmware={a.firmware}")
    if a.duration and not a.realtime and a.sim:
        sets.append(f"arena.duration_s={a.duration}")   # the arena ends the run: every run ends alike
    cfg = configmod.load(a.config, sets)
    lockstep = not a.realtime and a.sim                # no arena, no simulated time: real time
    display = a.display or ("null" if a.sim else "window")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    record = None if a.no_record else (a.record or str(Path(configmod.resolve_path(cfg["record"]["folder"]))
                                                       / f"session-{stamp}.mcap"))
    secure = a.secure and secure_bus(a, [n for n in topology.services(a.role, a.sim, topology.roles_from_config(cfg))
                                         if record or n != "record"]
                                  + (["view"] if not a.no_view and topology.runs_view(a.role) else []),
                                  lockstep)   # refused at once, before starting
    if a.role == "all" and not (a.listen or a.connect):
        listen = [f"tcp/127.0.0.1:{free_port()}"]
    else:
        listen = list(a.listen)
    hub_cfg = BusConfig(mode="router", listen=listen, connect=list(a.connect), multicast=a.multicast,
                        config_file=a.zenoh_config, lossless=lockstep)
    local = [e.replace("0.0.0.0", "127.0.0.1") for e in listen] or [f"tcp/127.0.0.1:{free_port()}"]
    if not listen:
        hub_cfg.listen = local
    child_bus = ["--mode", "peer", "--no-multicast", *sum((["--connect", e] for e in local), [])]
    if secure:          # TLS only; every service a client with its own identity (secure_bus)
        hub_cfg, child_bus = secure
    # the bus first: a bus error (the port taken, an endpoint malformed, no router) is said at once, in one line
    # (BusError, exit 2), before anything else runs or is written
    hub = Bus(hub_cfg, "up")
    try:
        logdir = Path(a.logs or tempfile.mkdtemp(prefix="swarmlight-up-"))
        logdir.mkdir(parents=True, exist_ok=True)
        stop = Stop().install()

        extra = []
        if a.sim and not cfg["projector"].get("calibration") and \
                "project" in topology.services(a.role, sim=True, roles=topology.roles_from_config(cfg)):
            calib = logdir / "projector.json"
            res = calibrate_sim_projector(cfg, calib)
            print(f"projector calibration on the simulated arena: {res['points']} points, "
                  f"RMS back-projection {res['rms_px']:.3f} px -> {calib}", file=sys.stderr)
            extra = ["--set", f"projector.calibration=\"{calib}\""]
        roles = topology.roles_from_config(cfg)
        proj_calib = a.projector_calibration or projector_calibration_path(cfg)
        if not a.sim and Path(proj_calib).is_file() and not a.calibrate:
            extra = ["--set", f"projector.calibration=\"{proj_calib}\""]
        names = topology.services(a.role, sim=a.sim, roles=roles)
        if not record:
            names = [n for n in names if n != "record"]
        if a.no_mission:                                   # an application owns the robots
            names = [n for n in names if n != "mission"]
        view_sock = None if a.no_view or not topology.runs_view(a.role) else view_socket(a.view_port)
        view_port = view_sock.getsockname()[1] if view_sock else None
        if view_port:
            names.append("view")
        here = record if "record" in names else None     # the recording this side writes (the PC's, in two hosts)
        common = [*(["--config", a.config] if a.config else []), *sum((["--set", s] for s in sets), []), *extra]
        children = {n: Child(n, topology.service_argv(n, bus=child_bus, common=common, lockstep=lockstep,
                                                      display=display, jpeg=a.jpeg, record_path=record,
                                                      record=bool(record), sim=a.sim, source=a.camera or "arena",
                                                      monitor=a.monitor, view_port=view_port,
                                                      mission=not a.no_mission), logdir / f"{n}.log")
                    for n in names}
        view_token = secrets.token_urlsafe(18) if secure and view_sock else None   # secured: the page needs it too
        if view_sock:
            children["view"].argv += ["--listen-fd", str(view_sock.fileno())]
            children["view"].fds = (view_sock.fileno(),)
            children["view"].env = {"SWARM_VIEW_TOKEN": view_token} if view_token else {}
        refresh = float(cfg["projector"]["refresh_hz"])
        restarts = 0
    except BaseException:
        hub.close()
        raise
    with hub:
        mon = Monitor(hub, keep=here is None, data_bits=get_layout(cfg["link"].get("layout", "motion8")).data_bits)
        if here:
            children["record"].start()
            why = await_live(hub, children, ["record"], 30)
            if why:
                print(f"up: the recorder did not start: {why} (see {children['record'].log})", file=sys.stderr)
                return failed_start(children, here)
        # on hardware the side that plans (protocol) first calibrates and measures the loop, then starts planning
        late = [n for n in ("protocol", "mission") if n in names] if not a.sim and "protocol" in names else []
        for group in ([n for n in names if n != "record" and n not in late], late):
            if group is late and late:
                try:
                    found = first_run(BusConfig(mode="peer", connect=local, multicast=False), cfg, proj_calib,
                                      a.calibrate)
                except CalibrationError as e:
                    print(f"up: first run: {e} (logs in {logdir})", file=sys.stderr)
                    return failed_start(children, here)
                lat = found["latency"]
                children["protocol"].argv += ["--set", f"protocol.lead_frames={lat['lead_frames']}",
                                              "--set", f"protocol.round_trip_s={lat['projector_to_camera_s']}"]
            for n in group:
                children[n].start()
            why = await_live(hub, children, group, 90)
            if why:
                print(f"up: {why} (logs in {logdir})", file=sys.stderr)
                return failed_start(children, here)
        if here and not a.record:   # started: the default folder is looped ([record]); a --record PATH is kept
            say_pruned(prune_sessions(Path(here).parent, int(cfg["record"]["keep_sessions"]),
                                      float(cfg["record"]["max_total_mb"]), Path(here)), cfg["record"])
        print(f"up: {len(children)} services live (logs in {logdir})" + (f", recording {here}" if here else ""),
              file=sys.stderr, flush=True)
        if view_port:
            print(f"up: live view at http://127.0.0.1:{view_port}/" + (f"?token={view_token}" if view_token else ""),
                  file=sys.stderr, flush=True)
        wall0 = time.monotonic()
        last_print = 0.0
        tty = sys.stderr.isatty()
        last_sim, last_advance = -1, time.monotonic()
        while not stop:
            now = time.monotonic()
            if not a.sim:
                mon.sim_ns = int((now - wall0) * 1e9)       # no simulated time on hardware: the wall clock
            if mon.sim_ns != last_sim:
                last_sim, last_advance = mon.sim_ns, now
            elif lockstep and "arena" in children and a.stall_timeout and now - last_advance > a.stall_timeout:
                print(f"\nup: the loop stalled: simulated time stuck at {mon.sim_ns / 1e9:.3f} s for "
                      f"{a.stall_timeout:.0f} s (the arena re-sends its frame after 5 s; logs in {logdir})",
                      file=sys.stderr)
                _stop_all(children)
                return 1
            if a.duration and ((lockstep and mon.sim_ns >= a.duration * 1e9) or
                               (not lockstep and now - wall0 >= a.duration)):
                # lockstep: the arena has sent its last frame; let the loop drain before stopping it
                t_end = time.monotonic() + 10
                while lockstep and time.monotonic() < t_end and time.monotonic() - mon.last_msg < 1.0:
                    time.sleep(0.1)
                if not lockstep:
                    drain(children, mon, stop)
                break
            for c in children.values():
                if not c.alive():
                    code = c.proc.returncode if c.proc else None
                    if c.restarts >= MAX_RESTARTS:
                        print(f"\nup: {c.name} died (exit {code}) and was restarted {c.restarts} times: giving up",
                              file=sys.stderr)
                        _stop_all(children)
                        return 1
                    c.restarts += 1
                    restarts += 1
                    print(f"\nup: {c.name} died (exit {code}); restarting it ({c.restarts}/{MAX_RESTARTS})",
                          file=sys.stderr, flush=True)
                    c.start()
            if now - last_print >= (0.5 if tty else 5.0):
                last_print = now
                line = mon.line(a.duration, wall0, lockstep)
                print(("\r" + line[:200] + "\033[K") if tty else line, end="" if tty else "\n",
                      file=sys.stderr, flush=True)
            time.sleep(0.1)
        print(("\n" if tty else "") + mon.line(a.duration, wall0, lockstep), file=sys.stderr)
        _stop_all(children)
    if a.summary:
        msgs = mon.msgs if here is None else [(m.topic, m.message()) for m in recording.read(here)
                                               if m.topic in SUMMARY_TOPICS]
        s = summarise(msgs, refresh, restarts)
        Path(a.summary).parent.mkdir(parents=True, exist_ok=True)
        Path(a.summary).write_text(json.dumps(s, indent=2) + "\n")
        t = s["total"]
        print(f"summary: {t['packets_sent']} packets, {t['packets_acked']} acked, {t['packets_failed']} failed, "
              f"{'no ground truth for' if t['commands_wrong'] is None else t['commands_wrong']} wrong commands, "
              f"median latency {t['latency_s']['median']} s"
              + (f" (to the yellow seen: {t['confirmed_latency_s']['median']} s)" if "confirmed_latency_s" in t else "")
              + f", {t['data_bps_aggregate']} data bps -> {a.summary}", file=sys.stderr)
    return 0


def secure_bus(a, names: list[str], lossless: bool) -> tuple[BusConfig, list[str]]:
    """--secure KEYS: the hub listens on TLS only, with the router's keys and access control (or, given only
    --connect, joins that router as the client `up`), and every service, the recorder too, joins as a zenoh
    client with its own identity. Returns the hub's config and the services' bus options."""
    from .. import security
    keys = str(Path(a.secure).resolve())
    plain = [e for e in [*a.listen, *a.connect] if not e.startswith("tls/")]
    if plain:
        raise security.KeysError(f"--secure: {plain[0]} is not a tls/ endpoint; a secured bus has no plain path "
                                 f"(give tls/HOST:PORT)")
    if a.listen and a.connect:
        raise security.KeysError("--secure: give --listen (this side hosts the router) or --connect (join the "
                                 "other side's router), not both: a secured bus has one router, which enforces "
                                 "its access control")
    if a.connect:
        security.check_keys(keys, [*names, "up"], router=False)
        hub = BusConfig(mode="client", connect=list(a.connect), multicast=False, config_file=a.zenoh_config,
                        lossless=lossless, secure=keys, identity="up", connect_timeout_s=120)   # the other side
        targets = list(a.connect)
    else:
        security.check_keys(keys, names, router=True)
        listen = list(a.listen) or [f"tls/127.0.0.1:{free_port()}"]
        valid, targets = security.router_names(keys), []
        for e in listen:
            host, _, port = e[len("tls/"):].rpartition(":")
            if host in ("0.0.0.0", "[::]"):
                host = next((h for h in ("127.0.0.1", "localhost") if h in valid), "127.0.0.1")
            if host.strip("[]") not in valid:
                raise security.KeysError(f"--secure: {keys}/router.pem is not valid for {host} (only for "
                                         f"{', '.join(valid)}), which the services connect to: make the keys "
                                         f"with --host {host.strip('[]')}")
            targets.append(f"tls/{host}:{port}")
        hub = BusConfig(mode="router", listen=listen, multicast=False, config_file=a.zenoh_config,
                        lossless=lossless, secure=keys)
    return hub, ["--mode", "client", "--no-multicast", *sum((["--connect", e] for e in targets), []),
                 "--secure", keys]


def await_live(hub: Bus, children: dict[str, Child], names: list[str], timeout_s: float) -> str | None:
    """Wait until every named child is live on the bus. None when they are; else why not: a child that exited
    during its start-up is said at once, with the last line of its log (its named error), not after the timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        missing = hub.wait_for(names, min(1.0, max(0.1, deadline - time.monotonic())))
        if not missing:
            return None
        dead = [children[n] for n in missing if not children[n].alive()]
        if dead:
            c = dead[0]
            lines = ([ln for ln in c.log.read_text(errors="replace").splitlines() if ln.strip()]
                     if c.log.exists() else [])
            return (f"{c.name} exited during its start-up (exit {c.proc.returncode})"
                    + (f": {lines[-1]}" if lines else ""))
        if time.monotonic() > deadline:
            return f"{', '.join(missing)} did not come up"


def failed_start(children: dict[str, Child], here: str | None) -> int:
    """A start that failed (exit 1): every child stopped, and the recording it began removed: it holds only the
    start-up, and one a failed start piles up (`up --camera` with a wrong camera left one each time)."""
    _stop_all(children)
    if here and Path(here).is_file():
        Path(here).unlink()
        print(f"up: the start failed: its recording {here} is removed", file=sys.stderr)
    return 1


def prune_sessions(folder: Path, keep: int, max_total_mb: float, new: Path | None = None) -> list[tuple[Path, int]]:
    """Room for the session NEW being recorded in FOLDER ([record] in the config), once its start succeeded: the
    oldest other session-*.mcap (by modification time) are removed until at most KEEP - 1 remain, together at
    most MAX_TOTAL_MB (0: no such cap). NEW and everything else in the folder are left alone. Returns what was
    removed, (path, bytes), oldest first."""
    files = []
    for f in folder.glob("session-*.mcap"):
        if new is not None and f.resolve() == new.resolve():
            continue
        try:
            st = f.stat()
        except FileNotFoundError:       # removed meanwhile (another `up` pruning)
            continue
        files.append((st.st_mtime, f.name, f, st.st_size))
    files.sort()
    total, removed = sum(f[3] for f in files), []
    while files and ((keep > 0 and len(files) > keep - 1) or (max_total_mb > 0 and total > max_total_mb * 1e6)):
        _, _, f, size = files.pop(0)
        f.unlink(missing_ok=True)
        total -= size
        removed.append((f, size))
    return removed


def say_pruned(removed: list[tuple[Path, int]], rule: dict) -> None:
    if not removed:
        return
    names = [f.name for f, _ in removed]
    which = ", ".join(names) if len(names) <= 3 else f"{names[0]} .. {names[-1]}"
    print(f"up: removed the {len(removed)} oldest session(s) from {removed[0][0].parent} "
          f"({sum(n for _, n in removed) / 1e6:.1f} MB: {which}) to keep [record] keep_sessions="
          f"{rule['keep_sessions']}, max_total_mb={rule['max_total_mb']}", file=sys.stderr, flush=True)


def _stop_all(children: dict[str, Child]) -> None:
    """The projector first (it goes dark while the loop is still steady: stopped with the rest, its last frames
    came irregularly as seven processes exited, 5 shown twice and 3 never in an emulated run), then everything
    but the recorder (so it still records their last words), the recorder last."""
    if "project" in children and children["project"].alive():
        children["project"].proc.send_signal(signal.SIGTERM)
        children["project"].stop()
    for c in children.values():
        if c.name != "record" and c.alive():
            c.proc.send_signal(signal.SIGTERM)
    for c in children.values():
        if c.name != "record":
            c.stop()
    if "record" in children:
        time.sleep(0.3)
        children["record"].stop(30)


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
    p.add_argument("--role", choices=("all", "pi", "pc"), default="all",
                   help="start only this side's services (see [roles] in the config): pi = camera and projector "
                        "side (and the arena with --sim), pc = detect, protocol, recorder, mission")
    configmod.add_config_args(p)
    add_bus_args(p, secure_help="a keys folder made by `swarmlight keys make`: up hosts the router on TLS only "
                 "(--listen tls/..., default tls/127.0.0.1:<free port>) and starts every service, the recorder "
                 "too, as a client with its own identity; with --connect tls/HOST:PORT it joins that router "
                 "instead (the other side's, --role pc)")
    p.set_defaults(func=run_up)
