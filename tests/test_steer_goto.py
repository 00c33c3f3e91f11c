"""`swarmlight goto` on a 4-robot floor (`up --robots 4 --seed 1`, the default floor) whose robots run the streamed
firmware at 60 slots a second: the README's `goto 3 0.5 0.4` is refused at once with the named reason (robot 2
stands 0.145 m from the goal and the floor has no free spot to send it to: GoalTaken, exit 1, before anything
moves), and a goal robot 3 can reach is reached through the safety filter, within 2 cm by the truth, no two bodies
touching. Lockstep, the real services as processes over zenoh, the command as a process."""
from __future__ import annotations

import math
import subprocess
import sys
import threading
import time

import pytest

from swarmlight import procs as procsmod
from swarmlight.bus import Bus, BusConfig
from swarmlight.clearance import SessionClearance
from conftest import ROOT, start_up

SETS = sum((["--set", s] for s in ['link.layout="setpoint"']), [])


def goto(ep: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarmlight.cli", "goto", *args, "--connect", ep, "--no-multicast",
                           "--wait", "30", "--timeout", "60", *SETS], cwd=ROOT, capture_output=True, text=True,
                          timeout=400)


@pytest.mark.integration
def test_goto_refuses_a_taken_goal_at_once_and_steers_to_a_free_one_through_the_filter(tmp_path):
    ep, p, _ = start_up(tmp_path, 4, 1, "--no-mission", "--no-view", *SETS)
    bus = Bus(BusConfig(mode="peer", connect=[ep], multicast=False), "test-truth")
    lock, last, stamp = threading.Lock(), {}, [0]
    clear = SessionClearance((-1.0, -1.0, 10.0, 10.0), 0.096)       # the pairs (the arena keeps the edges)

    def on(_t, m):
        with lock:
            stamp[0] = int(m["stamp_ns"])
            last.update({r["id"]: (r["x_m"], r["y_m"]) for r in m["robots"]})
            clear.add(dict(last))
    bus.subscribe("swarm/arena/truth", on)
    try:
        time.sleep(1.0)
        with lock:
            before, t0 = dict(last), stamp[0]
        taken = goto(ep, "3", "0.5", "0.4")
        with lock:
            still, t1 = dict(last), stamp[0]
        assert taken.returncode == 1, taken.stdout + taken.stderr
        assert "GoalTaken: robot 3: robot 2 stands 0.145 m from its goal" in taken.stderr, taken.stderr
        assert (t1 - t0) / 1e9 < 5.0                                  # at once: a few camera frames
        assert all(math.dist(before[r], still[r]) < 0.005 for r in before)   # nothing moved
        # a goal 0.25 m from robot 3, the side farthest from the others
        x, y = still[3]
        ways = [(x + 0.25 * math.cos(a), y + 0.25 * math.sin(a)) for a in [k * math.pi / 8 for k in range(16)]]
        gx, gy = max(ways, key=lambda g: (0.15 <= g[0] <= 0.55 and 0.15 <= g[1] <= 0.4,
                                          min(math.dist(g, still[r]) for r in still if r != 3)))
        run = goto(ep, "3", f"{gx:.3f}", f"{gy:.3f}")
        with lock:
            end, summary = dict(last), clear.summary()
    finally:
        bus.close()
        procsmod.stop(p, 60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "robot 3: reached" in run.stdout, run.stdout
    assert math.dist(end[3], (gx, gy)) <= 0.02, (end[3], (gx, gy))
    assert summary["collisions"] == 0, summary
