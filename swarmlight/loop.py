"""The one loop every service shell runs (`run_core`): inputs taken and, in real time, logged; the pure core
stepped on each; its outputs published; its counters and times on swarm/telemetry/<service> once a second.

What wakes the loop is its tick source, one `turn` per pass: bus messages (`Messages`, most services), the
camera's shutter (`Shutter`, the arena in real time), a display's refresh (services/project/presenter.py) or a
camera's frames (services/capture/grabber.py). A source calls the Loop's `take` (a bus message), `tick` (a clock
reading, logged as such), `device` (a reading from hardware, which no replay can give again) and `publish`; it
may say `telemetry()` -> (counters, times) of its own, and `telemetry_period` (s). A turn that returns False
ends the loop (a video file at its end).

In real time (a bus that is not lossless) every input the core takes is logged on swarm/<service>/inputs
(swarmlight/inputlog.py) before the outputs it led to, and a core with a `clock` (topic, inputs) is handed the wall
clock ({now_ns}, logged as a tick) before each of those; a core with an `early` step (detect's LEDs) has it
called first with each input, its outputs published before `step` runs (`replay --check` calls both alike).
A lockstep core whose outputs depend on when its inputs came logs them too (`log_inputs`): one that joins tiles,
which drops a dead tile at a stall, and a tile's own, whose host may die and come back (which inputs a service
started again took is not in the recording otherwise).
"""
from __future__ import annotations

import time
from collections import Counter
from typing import Any, Callable

from . import logs, topics
from .inputlog import InputLog
from .priority import raise_bus_threads


def step_or_count(core: Any, topic: str, msg: dict, counters, phase: str = "step") -> list:
    """core.step (or the core's method `phase`), where a bad input costs one message, not the service: counted
    (step_errors), said, no outputs."""
    try:
        return getattr(core, phase)(topic, msg)
    except Exception as e:
        counters["step_errors"] += 1
        logs.get(core.name).error(
            "%s failed on %s seq %s: %s: %s", phase, topic, msg.get("seq"), type(e).__name__, e)
        return []


class Loop:
    """A core on the bus: what every tick source does with it."""

    def __init__(self, bus, core: Any, latest_only: tuple[str, ...] = (),
                 on_output: Callable[[str, dict], None] | None = None):
        self.bus, self.core, self.name = bus, core, core.name
        realtime = not bus.config.lossless
        self.log = InputLog(bus, core.name) if realtime or getattr(core, "log_inputs", False) else None
        self.inbox = bus.inbox(list(core.inputs), latest_only=latest_only)
        # real time only: the wall clock read before these inputs (topic, inputs), and the early step
        self.clock = getattr(core, "clock", None) if realtime else None
        self.early = realtime and hasattr(core, "early")
        self.on_output = on_output
        self.counters: Counter = Counter()
        self.times: dict[str, float] = {}
        self.last_tel = time.monotonic()

    def take(self, topic: str, msg: dict) -> list:
        """A bus message to the core; returns its outputs (the early step's are published at once)."""
        self.counters[f"in:{topic}"] += 1
        if self.log is not None and self.clock is not None and topic in self.clock[1]:
            step_or_count(self.core, self.clock[0], self.log.tick(self.clock[0], {"now_ns": time.time_ns()}),
                          self.counters)
        if self.log is not None:
            self.log.took(topic, msg)
        t0 = time.perf_counter()
        if self.early and (first := step_or_count(self.core, topic, msg, self.counters, "early")):
            self.publish(first)
        outs = step_or_count(self.core, topic, msg, self.counters)
        self.times["step_ms"] = (time.perf_counter() - t0) * 1e3
        stage = getattr(self.core, "last_times_ms", None)
        if stage:   # a core that times its stages (detect): one telemetry message per input, by its stamp
            self.times.update(stage)
            self.bus.put(topics.telemetry(self.name), {"stamp_ns": time.time_ns(), "counters": {},
                                                       "times_ms": dict(self.times),
                                                       "ref_stamp_ns": msg.get("stamp_ns")})
        return outs

    def tick(self, topic: str, body: dict) -> list:
        """A clock reading to the core, logged as the message it is given."""
        if self.log is not None:
            body = self.log.tick(topic, body)
        return step_or_count(self.core, topic, body, self.counters)

    def device(self, topic: str, msg: dict) -> list:
        """A reading from a device (a camera's frame): to the core, not logged (the core says it is not replayable)."""
        return step_or_count(self.core, topic, msg, self.counters)

    def flush_inputs(self) -> None:
        """The inputs taken so far onto swarm/<service>/inputs (real time)."""
        if self.log is not None:
            self.log.publish()

    def publish(self, outs: list) -> None:
        if outs:
            self.flush_inputs()      # before the outputs: a recording holds the inputs of every output it holds
        for topic, out in outs:
            if self.on_output is not None:
                self.on_output(topic, out)
            self.bus.put(topic, out)
            self.counters[f"out:{topic}"] += 1

    def telemetry(self, source: Any) -> None:
        """Every telemetry_period s: the loop's counters, the core's own (`counters`), the source's."""
        now = time.monotonic()
        if now - self.last_tel < getattr(source, "telemetry_period", 1.0):
            return
        self.last_tel = now
        c = dict(self.counters)
        c.update({f"skipped:{t}": n for t, n in self.inbox.skipped.items()})
        c.update({f"rejected:{t}": n for t, n in self.bus.rejected.items()})
        c.update(getattr(self.core, "counters", None) or {})
        times = dict(self.times)
        if hasattr(source, "telemetry"):
            more_c, more_t = source.telemetry()
            c.update(more_c)
            times.update(more_t)
        self.bus.put(topics.telemetry(self.name), {"stamp_ns": time.time_ns(), "counters": c, "times_ms": times,
                                                   "ref_stamp_ns": None})


class Messages:
    """Woken by bus messages; `on_idle()` -> outputs after idle_s without one (a lockstep arena's stall)."""

    def __init__(self, on_idle: Callable[[], list] | None = None, idle_s: float = 0.1):
        self.on_idle, self.idle_s = on_idle, idle_s

    def turn(self, loop: Loop) -> None:
        item = loop.inbox.get(timeout=self.idle_s)
        if item is not None:
            loop.publish(loop.take(*item))
        elif self.on_idle is not None:
            loop.publish(self.on_idle())


class Stalls:
    """Lockstep, a core that joins tiles (`core.waiting`, swarmlight.tiles.Join): the stall tick (TOPIC, logged),
    when the core has waited stall_s wall seconds with nothing in and one of SERVICES (its tiles' services) is not
    alive (its host died: its liveliness tokens went with it). So a dead tile host holds the rest for stall_s,
    and a slow one never drops out. `check(loop)` -> the tick's outputs, or []; `seen()` when an input came."""

    def __init__(self, bus, topic: str, services: list[str], stall_s: float):
        self.topic, self.stall_s, self.ticks = topic, float(stall_s), 0
        self.dead = set(services)           # until their tokens are seen
        self.t = time.monotonic()
        for name in services:
            bus.watch_alive(name, lambda alive, name=name: (self.dead.discard if alive else self.dead.add)(name))

    def seen(self) -> None:
        self.t = time.monotonic()

    def check(self, loop: "Loop", since: float | None = None) -> list:
        """The stall tick's outputs when due: stall_s after the last input, or after SINCE (monotonic s) if given."""
        t = self.t if since is None else since
        if not (loop.core.waiting and self.dead and time.monotonic() - t > self.stall_s):
            return []
        self.t = time.monotonic()
        self.ticks += 1
        logs.get(loop.name).warning("waited %ss for %s: going on without it (stall %d)", self.stall_s,
                                    ", ".join(sorted(self.dead)), self.ticks)
        return loop.tick(self.topic, {})

    def turn(self, loop: "Loop") -> None:
        """A source of its own (fuse): bus messages, and the stall tick when due."""
        item = loop.inbox.get(timeout=0.1)
        if item is not None:
            self.seen()
            loop.publish(loop.take(*item))
        else:
            loop.publish(self.check(loop))

    def telemetry(self) -> tuple[dict, dict]:
        return {"stall_ticks": self.ticks, "tiles_dead": len(self.dead)}, {}


class Shutter:
    """Real time, a core with frames due (`core.due`, the arena's camera): every message waiting taken, then the
    shutter, a clock reading (`topic`), when a frame is due; its outputs published after all of them."""

    def __init__(self, topic: str):
        self.topic, self.render_ms = topic, 0.0

    def turn(self, loop: Loop) -> None:
        item = loop.inbox.get(timeout=0.1)
        outs, more = [], loop.inbox.waiting()     # what waits now (more keeps coming while we work)
        while item is not None:
            outs += loop.take(*item)
            item = loop.inbox.get(timeout=0) if more > 0 else None
            more -= 1
        if loop.core.due:
            t0 = time.perf_counter()
            outs += loop.tick(self.topic, {})
            self.render_ms = (time.perf_counter() - t0) * 1e3
        loop.publish(outs)

    def telemetry(self) -> tuple[dict, dict]:
        return {}, {"render": self.render_ms}


def run_core(bus, core: Any, stop, source: Any = None, latest_only: tuple[str, ...] = (),
             on_output: Callable[[str, dict], None] | None = None, on_path: bool = False) -> Counter:
    """The loop of every service: `source` (default `Messages()`) turns it until `stop` or the source ends.
    Returns its counters. on_path: the service is on the loop's path: in real time its bus threads run ahead of
    the machine (swarmlight/priority.py raise_bus_threads)."""
    source = source if source is not None else Messages()
    loop = Loop(bus, core, latest_only, on_output)
    if on_path and not bus.config.lossless:
        logs.get(core.name).info("%s", raise_bus_threads())
    if hasattr(source, "start"):
        source.start(loop)
    bus.announce(core.name)
    try:
        while not stop:
            if source.turn(loop) is False:
                break
            loop.telemetry(source)
    finally:
        if hasattr(source, "close"):
            source.close()
    return loop.counters
