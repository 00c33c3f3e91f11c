"""The imperative shell every service shares: one bus session, one loop over input messages, the pure core
stepped on each, its outputs published, its measured times and counters on swarm/telemetry/<service>.

`swarmlight service NAME` (and `python -m services.NAME`) land here; each services/NAME/__main__.py says
how to build its core and which extra options it takes.
"""
from __future__ import annotations

import argparse
import faulthandler
import importlib
import os
import signal
import sys
import time
from collections import Counter
from typing import Any, Callable

from . import config as configmod, topics
from .bus import Bus, BusConfig, add_bus_args, bus_config_from_args
from .inputlog import InputLog

STOP_GRACE_S = 8.0   # a service's clean shutdown; under `up`'s 10 s before it kills the process group


class Stop:
    """Set by SIGTERM / SIGINT: the loop ends and the session closes cleanly. The handler only sets a flag
    (anything more, an Event's lock, can deadlock when a second signal lands inside the first handler) and,
    with `grace_s`, arms faulthandler's watchdog: a shutdown that hangs (a bus session closing towards a
    router that is gone, say) prints every thread's stack to the log and ends the process after grace_s,
    so a stop request always ends the process."""

    def __init__(self, grace_s: float | None = None) -> None:
        self.flag = False
        self.grace_s = grace_s

    def _set(self, *_) -> None:
        if not self.flag and self.grace_s:
            faulthandler.dump_traceback_later(self.grace_s, exit=True)
        self.flag = True

    def install(self) -> "Stop":
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._set)
        die_with_parent()
        return self

    def wait(self, seconds: float) -> bool:
        """Sleep up to `seconds`, waking early when stopped; True when stopped."""
        end = time.monotonic() + seconds
        while not self.flag and (left := end - time.monotonic()) > 0:
            time.sleep(min(0.05, left))
        return self.flag

    def __bool__(self) -> bool:
        return self.flag


def die_with_parent() -> None:
    """Started by `swarmlight up` (SWARM_PARENT_PID set): if `up` is killed, even by SIGKILL or a closed pipe,
    the kernel sends us SIGTERM (Linux PR_SET_PDEATHSIG), so no service is left behind."""
    parent = os.environ.get("SWARM_PARENT_PID")
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes
    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    if os.getppid() != int(parent):                                # it died before we could ask
        os.kill(os.getpid(), signal.SIGTERM)


REALTIME_NICE = -10   # the real-time loop's priority where allowed (root, CAP_SYS_NICE)
DEADLINE_PRIORITY = 10   # SCHED_FIFO priority of the loops with a deadline every refresh (1..99; audio servers use ~20)
PATH_PRIORITY = 1        # SCHED_FIFO priority of the cheap services on the loop's path (capture, protocol): below all


def raise_priority(pid: int = 0, deadline: bool = False, fifo_priority: int = 0, all_threads: bool = False) -> str:
    """The real-time loop's services (project, the arena standing in for the world, capture, detect, protocol) run
    before the rest where the system lets us; where it does not, late frames and bits are counted as before.
    Measured (project): on a loaded machine (load 6 on 2 cores) the presentation loop woke late for 1597 of 4388
    refreshes, each a stretched bit. The loop's latency (camera frame to schedule, 265 ms median at load 9) is the
    queueing of five processes behind the others.

    A process's nice ranks it only inside its session's autogroup (Linux with sched_autogroup_enabled, the default
    on Debian and Ubuntu): across sessions the kernel shares the CPU out per session. `up` starts each service in
    a session of its own, so there nice -10 alone bought nothing against the rest of the machine (the emulator's
    refresh loop got 20 % of a core at load 12 and slipped 49 s in 75). A process that leads its own session sets
    its session's nice too; one started inside someone else's session (a shell) leaves that session alone.

    deadline: a loop that must make every refresh (the projector's presentation, the emulated world's, the X
    server showing them) and sleeps between them: SCHED_FIFO where allowed, so it runs the moment it wakes. A fair
    share, even at nice -10, still left it behind runnable work for more than half a refresh now and then (343 of
    2929 refreshes missed at load 12). Linux applies it to the calling thread (and the threads it starts later);
    the kernel's real-time throttling (95 % of each second by default) keeps a runaway loop from taking a core.
    fifo_priority: below DEADLINE_PRIORITY for deadline work the refresh loops may preempt (the emulated camera's
    render). all_threads: every thread of the process (its bus threads too), for a cheap service on the loop's path
    whose messages must not wait behind the machine (capture, protocol: at load 10-17 the protocol's schedules came
    too late for the projector 91-137 times in 30 s, 30 times with this). pid: another process (0: this one).
    Returns what it got, for the service's log."""
    pid = pid or os.getpid()
    got = []
    if deadline:
        prio = fifo_priority or DEADLINE_PRIORITY
        try:
            tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")] if all_threads else \
                [0 if pid == os.getpid() else pid]
            for tid in tids:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
            got.append(f"SCHED_FIFO {prio}" + (" (every thread)" if all_threads else ""))
        except (OSError, AttributeError):     # not allowed (no CAP_SYS_NICE, a container's RT budget) or not Linux
            got.append("no SCHED_FIFO (not allowed: CAP_SYS_NICE or an rtprio limit gives it)")
    try:
        os.setpriority(os.PRIO_PROCESS, pid, REALTIME_NICE)
        got.append(f"nice {REALTIME_NICE}")
    except OSError:
        got.append("nice 0 (not allowed)")
    try:
        if os.getsid(pid) == pid:
            with open(f"/proc/{pid}/autogroup", "w") as f:
                f.write(str(REALTIME_NICE))
            got.append("its session too")
    except OSError:         # no autogroup (another kernel, the sysctl off) or not allowed
        pass
    return ", ".join(got)


def raise_bus_threads() -> str:
    """Every thread of this process but the caller's at SCHED_FIFO PATH_PRIORITY, where allowed: the bus's (zenoh's
    runtime threads, made when the session opened, and its callback threads, which decode each message and queue
    it), for a service on the loop's path whose own work keeps a fair share (detect, the mission) or its own
    priority (project). Made before the service raised its priority, they ran at nice 0 behind the machine. In 60 s
    emulated runs (8 robots) with them at FIFO, and the mission at the real-time nice (it had none): the mission's
    commands were recorded 13-16 ms after the detections they answer at the 90th percentile, where 48; the
    projector counted no schedule late, where 4-5 a minute (each widens the margin by a frame for 10 s); the
    request to the first bit 75 ms median, where 91-100; the latency 0.432-0.437 s, where 0.457-0.477. Call it
    once the service has subscribed. Returns what it got, for the service's log."""
    import threading
    me = threading.get_native_id()
    tids = [int(t) for t in os.listdir(f"/proc/{os.getpid()}/task") if int(t) != me]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(PATH_PRIORITY))
    except (OSError, AttributeError):
        return "bus threads at their default (SCHED_FIFO not allowed)"
    return f"{len(tids)} bus threads at SCHED_FIFO {PATH_PRIORITY}"


def publish_config(bus: Bus, name: str, cfg: dict, wait_s: float = 1.5) -> None:
    """Once at startup; waits (a little) for a subscriber such as the recorder, so the config is not lost."""
    bus.publisher(topics.config(name)).wait_matched(wait_s)
    bus.put(topics.config(name), {"stamp_ns": 0, "service": name, "config": cfg})


def step_or_count(core: Any, topic: str, msg: dict, counters, phase: str = "step") -> list:
    """core.step (or the core's method `phase`), where a bad input costs one message, not the service: counted
    (step_errors), said, no outputs."""
    try:
        return getattr(core, phase)(topic, msg)
    except Exception as e:
        counters["step_errors"] += 1
        print(f"[{core.name}] {phase} failed on {topic} seq {msg.get('seq')}: {type(e).__name__}: {e}",
              file=sys.stderr, flush=True)
        return []


def run_core(bus: Bus, core: Any, stop: Stop, latest_only: tuple[str, ...] = (),
             on_idle: Callable[[], list] | None = None, idle_s: float = 0.1,
             on_output: Callable[[str, dict], None] | None = None, on_path: bool = False) -> Counter:
    """The loop of a message-driven service. Returns its counters. In real time (a bus that is not lossless: no
    lockstep) every input the core takes is logged on swarm/<service>/inputs (swarmlight/inputlog.py), and a core with
    a `clock` (topic, inputs) is handed the wall clock ({now_ns}, logged as a tick) before each of those; a core with
    an `early` step (detect's LEDs) has it called first with each input, its outputs published before `step` runs
    (`replay --check` calls both alike). on_path: the service is on the loop's path: in real time its bus threads
    run ahead of the machine (raise_bus_threads)."""
    name = core.name
    log = None if bus.config.lossless else InputLog(bus, name)
    inbox = bus.inbox(list(core.inputs), latest_only=latest_only)
    clock = getattr(core, "clock", None)    # (topic, inputs): a core that reads the wall clock before these inputs
    early = log is not None and hasattr(core, "early")
    if on_path and not bus.config.lossless:
        print(f"[{name}] {raise_bus_threads()}", file=sys.stderr, flush=True)
    bus.announce(name)
    counters: Counter = Counter()
    times: dict[str, float] = {}
    last_tel = time.monotonic()
    while not stop:
        item = inbox.get(timeout=idle_s)
        outs: list = []
        if item is not None:
            topic, msg = item
            counters[f"in:{topic}"] += 1
            if log is not None and clock is not None and topic in clock[1]:   # the wall clock, as the core reads it
                step_or_count(core, clock[0], log.tick(clock[0], {"now_ns": time.time_ns()}), counters)
            if log is not None:
                log.took(topic, msg)
            t0 = time.perf_counter()
            if early and (first := step_or_count(core, topic, msg, counters, "early")):
                log.publish()       # the input first, as for every output
                for out_topic, out in first:
                    bus.put(out_topic, out)
                    counters[f"out:{out_topic}"] += 1
            outs = step_or_count(core, topic, msg, counters)
            times["step_ms"] = (time.perf_counter() - t0) * 1e3
            stage = getattr(core, "last_times_ms", None)
            if stage:   # a core that times its stages (detect): one telemetry message per input, by its stamp
                times.update(stage)
                bus.put(topics.telemetry(name), {"stamp_ns": time.time_ns(), "counters": {},
                                                 "times_ms": dict(times), "ref_stamp_ns": msg.get("stamp_ns")})
        elif on_idle is not None:
            outs = on_idle()
        if outs and log is not None:
            log.publish()       # before the outputs: a recording holds the inputs of every output it holds
        for out_topic, out in outs:
            if on_output is not None:
                on_output(out_topic, out)
            bus.put(out_topic, out)
            counters[f"out:{out_topic}"] += 1
        now = time.monotonic()
        if now - last_tel >= 1.0:
            last_tel = now
            c = dict(counters)
            c.update({f"skipped:{t}": n for t, n in inbox.skipped.items()})
            c.update({f"rejected:{t}": n for t, n in bus.rejected.items()})
            bus.put(topics.telemetry(name), {"stamp_ns": time.time_ns(), "counters": c,
                                             "times_ms": dict(times), "ref_stamp_ns": None})
    return counters


def service_parser(name: str, description: str | None = None) -> argparse.ArgumentParser:
    from .helptext import Parser
    p = Parser(prog=f"swarmlight service {name}", description=description)
    add_bus_args(p)
    configmod.add_config_args(p)
    return p


def shell_module(name: str):
    if name not in topics.SERVICES:
        raise ValueError(f"no service {name!r}: the services are {', '.join(topics.SERVICES)}")
    return importlib.import_module(f"services.{name}.__main__")


def parser_for(name: str) -> argparse.ArgumentParser:
    """Service NAME's whole command line (`swarmlight service NAME --help`): the bus and config options and its
    own, described by the first paragraph of its shell's docstring."""
    mod = shell_module(name)
    p = service_parser(name, (mod.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ") or None)
    mod.add_args(p)
    return p


def main(name: str, argv: list[str] | None = None) -> int:
    """Start service NAME with its own options."""
    return run_parsed(name, parser_for(name).parse_args(argv))


def run_parsed(name: str, args: argparse.Namespace) -> int:
    """Start service NAME with its parsed options (service_parser's and its own)."""
    mod = shell_module(name)
    cfg = configmod.load(args.config, args.set)
    stop = Stop(STOP_GRACE_S).install()
    bus_cfg: BusConfig = bus_config_from_args(args)
    with Bus(bus_cfg, name) as bus:
        return int(mod.run(args, cfg, bus, stop) or 0)
