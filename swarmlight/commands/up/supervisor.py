"""`swarmlight up`'s supervisor: the processes of a plan started in order (the recorder first, then the world and
the loop; on hardware the side that plans after the first run's calibration), each waited for until live; a
process that dies restarted (at most MAX_RESTARTS times); a lockstep loop whose simulated time stalls stopped; the
duration kept; everything stopped cleanly at the end, leaving no process behind."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ... import config as configmod
from ... import procs
from ...bus import Bus, BusConfig
from ...calibration import CalibrationError
from ...startup import first_run
from ...topics import RECORDER
from .monitor import Monitor
from .plan import Plan
from .sessions import prune_sessions, say_pruned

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
        # one is descheduled (docs/realtime.md "Threads")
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


def await_link(hub: Bus, endpoints: list[str], timeout_s: float) -> str | None:
    """A side that joins another's router (--connect): wait until the link is up, and a moment more for the other
    side's recorder to be seen, before any service starts. A service publishes its config once, at its start
    (service.publish_config): started before the link, a tile host's services sent theirs into nothing, and the
    pc's recording had no config for that lifetime (replay then cannot tell it from the one before). None when
    linked; else why not."""
    deadline, said = time.monotonic() + timeout_s, time.monotonic()
    while not hub.connected():
        if time.monotonic() > deadline:
            return f"no link to {', '.join(endpoints)} in {timeout_s:.0f} s (is the other side up?)"
        if time.monotonic() - said > 10:
            print(f"up: waiting for {', '.join(endpoints)}", file=sys.stderr, flush=True)
            said = time.monotonic()
        time.sleep(0.05)
    hub.wait_for([RECORDER], 2.0)      # its declarations, if it runs, reach this side's router with its token
    return None


def failed_start(children: dict[str, Child], here: str | None) -> int:
    """A start that failed (exit 1): every child stopped, and the recording it began removed: it holds only the
    start-up, and one a failed start piles up (`up --camera` with a wrong camera left one each time)."""
    _stop_all(children)
    if here and Path(here).is_file():
        Path(here).unlink()
        print(f"up: the start failed: its recording {here} is removed", file=sys.stderr)
    return 1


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


class Supervisor:
    """Runs a plan's children (built by the caller) until the duration, a stop request or a failure. `run()`
    returns the exit code; `restarts` counts the restarts."""

    def __init__(self, a, plan: Plan, hub: Bus, children: dict[str, Child], mon: Monitor, stop, logdir: Path):
        self.a, self.plan, self.hub, self.children, self.mon, self.stop = a, plan, hub, children, mon, stop
        self.logdir, self.restarts = logdir, 0

    def run(self, view_line: str | None) -> int:
        code = self.start_all()
        if code is not None:
            return code
        p, here = self.plan, self.plan.here
        if here and not self.a.record:   # started: the default folder is looped ([record]); a --record PATH is kept
            say_pruned(prune_sessions(Path(here).parent, int(p.cfg["record"]["keep_sessions"]),
                                      float(p.cfg["record"]["max_total_mb"]), Path(here)), p.cfg["record"])
        print(f"up: {len(self.children)} services live (logs in {self.logdir})" +
              (f", recording {here}" if here else ""), file=sys.stderr, flush=True)
        if view_line:
            print(view_line, file=sys.stderr, flush=True)
        return self.watch()

    def start_all(self) -> int | None:
        children, names, here, hub = self.children, self.plan.names, self.plan.here, self.hub
        if self.plan.hub.connect:
            why = await_link(hub, self.plan.hub.connect, 120)
            if why:
                print(f"up: {why}", file=sys.stderr)
                return failed_start(children, here)
        if here:
            children["record"].start()
            why = await_live(hub, children, ["record"], 30)
            if why:
                print(f"up: the recorder did not start: {why} (see {children['record'].log})", file=sys.stderr)
                return failed_start(children, here)
        # on hardware the side that plans (protocol) first calibrates and measures the loop, then starts planning
        late = [n for n in ("protocol", "mission") if n in names] if not self.plan.sim and "protocol" in names else []
        for group in ([n for n in names if n != "record" and n not in late], late):
            if group is late and late:
                try:
                    found = first_run(BusConfig(mode="peer", connect=self.plan.local, multicast=False),
                                      self.plan.cfg, self.plan.proj_calib, self.a.calibrate)
                except CalibrationError as e:
                    print(f"up: first run: {e} (logs in {self.logdir})", file=sys.stderr)
                    return failed_start(children, here)
                lat = found["latency"]
                children["protocol"].argv += ["--set", f"protocol.lead_frames={lat['lead_frames']}",
                                              "--set", f"protocol.round_trip_s={lat['projector_to_camera_s']}"]
            for n in group:
                children[n].start()
            why = await_live(hub, children, group, 90)
            if why:
                print(f"up: {why} (logs in {self.logdir})", file=sys.stderr)
                return failed_start(children, here)
        return None

    def watch(self) -> int:
        a, mon, children, lockstep = self.a, self.mon, self.children, self.plan.lockstep
        wall0 = time.monotonic()
        last_print = 0.0
        tty = sys.stderr.isatty()
        last_sim, last_advance = -1, time.monotonic()
        while not self.stop:
            now = time.monotonic()
            if not self.plan.sim:
                mon.sim_ns = int((now - wall0) * 1e9)       # no simulated time on hardware: the wall clock
            if mon.sim_ns != last_sim:
                last_sim, last_advance = mon.sim_ns, now
            elif lockstep and "arena" in children and a.stall_timeout and now - last_advance > a.stall_timeout:
                print(f"\nup: the loop stalled: simulated time stuck at {mon.sim_ns / 1e9:.3f} s for "
                      f"{a.stall_timeout:.0f} s (the arena re-sends its frame after 5 s; logs in {self.logdir})",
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
                    drain(children, mon, self.stop)
                break
            if self.restart_dead():
                _stop_all(children)
                return 1
            if now - last_print >= (0.5 if tty else 5.0):
                last_print = now
                line = mon.line(a.duration, wall0, lockstep)
                print(("\r" + line[:200] + "\033[K") if tty else line, end="" if tty else "\n",
                      file=sys.stderr, flush=True)
            time.sleep(0.1)
        print(("\n" if tty else "") + mon.line(a.duration, wall0, lockstep), file=sys.stderr)
        _stop_all(children)
        return 0

    def restart_dead(self) -> bool:
        """Every child that died started again; True when one has died more than MAX_RESTARTS times."""
        for c in self.children.values():
            if not c.alive():
                code = c.proc.returncode if c.proc else None
                if c.restarts >= MAX_RESTARTS:
                    print(f"\nup: {c.name} died (exit {code}) and was restarted {c.restarts} times: giving up",
                          file=sys.stderr)
                    return True
                c.restarts += 1
                self.restarts += 1
                print(f"\nup: {c.name} died (exit {code}); restarting it ({c.restarts}/{MAX_RESTARTS})",
                      file=sys.stderr, flush=True)
                c.start()
        return False
