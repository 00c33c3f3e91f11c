"""`swarmlight service arena`: the simulated arena, standing in for camera, projector and robots.

Lockstep (default): it waits until the services named by --await are alive, publishes camera frame 0, and
then advances simulated time only as the projector frames arrive, so the closed loop is the same on every run.
If no projector frame comes for --stall-s (a service died and is being restarted), it sends its last camera
frame again, so the loop picks up where it stopped.

Real time (--realtime): the projector's frames come at its refresh, whatever the machine can do. Every one is
applied (the robots need every bit), but a camera frame is rendered only when it is the newest due: frames
the arena could not render in time are dropped (their truth is still published), as a slow camera drops frames,
so what the camera shows is never older than one render. Measured with `up --realtime` on a loaded 2-core
machine: rendering every camera frame behind the projector left the camera seconds behind it, every packet late."""
import sys
import time

from swarmlight.inputlog import InputLog
from swarmlight.service import main, publish_config, raise_priority, run_core, step_or_count
from swarmlight import topics

from .core import SHUTTER_TOPIC as SHUTTER, ArenaCore, core_config


def add_args(p) -> None:
    p.add_argument("--await", dest="await_", default="capture,detect,protocol,project",
                   help="comma-separated services to wait for before the first frame")
    p.add_argument("--await-timeout", type=float, default=60.0, metavar="S",
                   help="give up (exit 1) when those services are not all alive within S seconds")
    p.add_argument("--stall-s", type=float, default=5.0, metavar="S", help="lockstep: send the last camera frame "
                   "again when no projector frame came for S wall seconds (a service restarted)")
    p.add_argument("--realtime", action="store_true", help="the projector's frames come at its refresh: camera "
                   "frames the arena cannot render in time are dropped")
    p.add_argument("--robots", type=int, metavar="N", help="robots on the floor (default [arena] robots)")
    p.add_argument("--seed", type=int, metavar="K", help="where they start, the camera's noise (default [arena] seed)")


def run(args, cfg, bus, stop) -> int:
    conf = core_config(cfg, args.robots, args.seed, args.realtime)
    core = ArenaCore(conf)
    publish_config(bus, "arena", conf)
    bus.announce("arena")
    wanted = [s for s in args.await_.split(",") if s]
    missing = bus.wait_for(wanted, args.await_timeout)
    if missing:
        print(f"[arena] gave up waiting for {', '.join(missing)}", file=sys.stderr)
        return 1
    time.sleep(0.3)  # the subscribers' declarations travel with their tokens; leave them a moment
    last = core.initial()
    for topic, msg in last:
        bus.put(topic, msg)
    state = {"t": time.monotonic(), "last": last, "resent": 0}

    def on_output(topic, msg):
        state["t"] = time.monotonic()
        if topic == topics.ARENA_FRAME:
            state["last"] = [(topic, msg)]

    def on_idle():
        ended = core.end_ns is not None and state["last"] and state["last"][0][1]["stamp_ns"] >= core.end_ns
        if not ended and time.monotonic() - state["t"] > args.stall_s:
            state["t"] = time.monotonic()
            state["resent"] += 1
            print(f"[arena] no projector frame for {args.stall_s}s: sending camera frame again "
                  f"({state['resent']} times)", file=sys.stderr, flush=True)
            return list(state["last"])
        return []

    if args.realtime:
        run_realtime(bus, core, stop)
    else:
        run_core(bus, core, stop, on_idle=on_idle, on_output=on_output)
    return 0


def run_realtime(bus, core: ArenaCore, stop) -> None:
    """Apply every projector frame waiting, then open the shutter: the newest camera frame due is rendered, the
    older ones dropped (the core counts them). The shutter is a clock reading, logged as such with the inputs."""
    raise_priority()
    inbox = bus.inbox(list(core.inputs))
    log = InputLog(bus, core.name)
    last_tel, render_ms = time.monotonic(), 0.0
    while not stop:
        item = inbox.get(timeout=0.1)
        outs, more = [], inbox.waiting()     # what waits now (more keeps coming while we work)
        while item is not None:
            log.took(*item)
            outs += step_or_count(core, *item, core.counters)
            item = inbox.get(timeout=0) if more > 0 else None
            more -= 1
        if core.due:
            t0 = time.perf_counter()
            outs += core.step(SHUTTER, log.tick(SHUTTER, {}))
            render_ms = (time.perf_counter() - t0) * 1e3
        if outs:
            log.publish()       # before the outputs: a recording holds the inputs of every output it holds
        for topic, out in outs:
            bus.put(topic, out)
        if time.monotonic() - last_tel >= 1.0:
            last_tel = time.monotonic()
            bus.put(topics.telemetry("arena"), {"stamp_ns": time.time_ns(), "ref_stamp_ns": None,
                                                "counters": dict(core.counters), "times_ms": {"render": render_ms}})


if __name__ == "__main__":
    raise SystemExit(main("arena"))
