"""swarmlight.Swarm against a running `up --no-mission` (4 robots on the simulated arena, its own tcp/ endpoint):
poses in the arena frame agree with the ground truth; drive to a robot not seen, a command the layout cannot
carry, a goal off the floor and a bus that goes away each end in their named error, never a hang; `swarmlight
goto` and examples/formation.py bring robots within 3 cm of places the test chose (the truth says), no two
bodies touching, every move through the link."""
from __future__ import annotations

import math
import re
import subprocess
import sys
import threading
import time

import pytest

from swarmlight import BusGone, CommandRejected, GoalUnreachable, RobotNotSeen, Swarm
from swarmlight.bus import Bus, BusConfig
from swarmlight.cli import main

from swarmlight import procs as procsmod
from conftest import ROOT, start_up, wait_until


class Truth:
    def __init__(self, ep: str):
        self.bus = Bus(BusConfig(mode="peer", connect=[ep], multicast=False), "test-truth")
        self.last: dict = {}
        self.by_stamp: dict[int, dict] = {}
        self.collisions = 0
        self.off_floor = 0
        self.lock = threading.Lock()
        self.bus.subscribe("swarm/arena/truth", self.on)

    def on(self, _t, m):
        with self.lock:
            self.last = {r["id"]: (r["x_m"], r["y_m"]) for r in m["robots"]}
            self.by_stamp[m["stamp_ns"]] = self.last
            self.collisions += len(m.get("collisions", []))
            self.off_floor += len(m.get("off_floor", []))

    def at(self, stamp: int) -> dict:
        return wait_until(lambda: self.by_stamp.get(stamp), 10, what=f"the truth at {stamp}")


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("app")
    ep, p, _ = start_up(tmp, 4, 3, "--no-mission", "--no-view")
    truth = Truth(ep)
    try:
        assert not (tmp / "logs" / "mission.log").exists()       # everything but the default mission
        yield ep, p, truth
    finally:
        procsmod.stop(p, 60)
        truth.bus.close()


@pytest.mark.parametrize("join", [False, True])
def test_the_loop_steers_on_the_newest_camera_frame_it_has(join):
    """A Swarm that falls behind (a loaded machine) takes every message queued at once and leaves out each camera
    frame that a newer one stands behind, the rest kept in order; joined to the lockstep, it answers each frame
    left out with nothing (the frames wait for their answers there)."""
    from swarmlight.app.swarm import DETECTIONS, LINK, STATUS
    swarm = Swarm("tcp/127.0.0.1:9", join=join)               # not opened: its loop's intake alone
    sent = []
    swarm._send = lambda commands, setpoints=None, tick=None: sent.append((commands, setpoints, tick))
    q = [(DETECTIONS, {"stamp_ns": 1}), (LINK, {"n": 1}), (DETECTIONS, {"stamp_ns": 2}), (STATUS, {"n": 2}),
         (DETECTIONS, {"stamp_ns": 3}), (LINK, {"n": 3})]
    for item in q:
        swarm._inbox.put(item)
    assert swarm._take(0.1) == [q[1], q[3], q[4], q[5]]
    assert swarm.frames_skipped == 2
    assert sent == ([([], None, 1), ([], None, 2)] if join else [])
    assert swarm._take(0.01) == []
    swarm._inbox.put(q[0])
    assert swarm._take(0.1) == [q[0]] and swarm.frames_skipped == 2       # alone: not left out


def test_poses_agree_with_truth_and_drive_ends_in_its_outcome(live):
    ep, _, truth = live
    with Swarm(connect=ep) as swarm:
        poses = swarm.poses()
        assert sorted(poses) == [0, 1, 2, 3]
        stamp = max(p.stamp_ns for p in poses.values())
        t = truth.at(stamp)
        err = [math.hypot(p.x_m - t[r][0], p.y_m - t[r][1]) for r, p in poses.items() if p.stamp_ns == stamp]
        assert err and max(err) < 0.01, err           # the arena frame: metres on the floor, as the truth
        t0 = time.monotonic()
        with pytest.raises(RobotNotSeen, match=r"robot 9 is not seen; the robots seen are 0, 1, 2, 3"):
            swarm.drive(9, 3, 3, 300).result(5)
        with pytest.raises(CommandRejected, match="arc"):
            swarm.drive(1, 3, 2, 300).result(5)
        with pytest.raises(CommandRejected, match="duration_ms=900"):
            swarm.drive(1, 3, 3, 900).result(5)
        assert time.monotonic() - t0 < 2
        assert swarm.drive(1, 2, -2, 200).result(60).robot == 1
        with pytest.raises(GoalUnreachable, match="outside the arena"):
            swarm.go_to(2, 5.0, 0.2).result(5)


def test_goto_and_a_formation_reach_places_within_3cm_by_the_truth(live, capsys):
    ep, _, truth = live
    with Swarm(connect=ep) as swarm:
        floor = swarm.frame.floor
        swarm.poses()                  # raises unless the swarm is up with its arena frame
    x1, y1 = floor[2], floor[3]
    # four places on a square around the floor's centre, chosen here (not by the API), a body and more apart
    cx, cy = x1 / 2, y1 / 2
    places = [(cx - 0.13, cy - 0.12), (cx + 0.13, cy - 0.12), (cx - 0.13, cy + 0.12), (cx + 0.13, cy + 0.12)]
    n0 = truth.collisions
    p = subprocess.run([sys.executable, "examples/formation.py", "--connect", ep, "--no-multicast", "--timeout", "90",
                        *sum((["--place", f"{x:.4f}", f"{y:.4f}"] for x, y in places), [])],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "formation: 4 robots in place" in p.stdout
    ends = {int(r): float(s) for r, s in re.findall(r"robot (\d+): \(-?[\d.]+, -?[\d.]+\) m at ([\d.]+) s", p.stdout)}
    assert sorted(ends) == [0, 1, 2, 3]
    # as its docstring says: how far each robot ended from its place, each place one the test gave, once each
    offs = re.findall(r"robot \d+: \((-?[\d.]+), (-?[\d.]+)\) m at [\d.]+ s, ([\d.]+) mm from its place "
                      r"\((-?[\d.]+), (-?[\d.]+)\)", p.stdout)
    assert len(offs) == 4, p.stdout
    assert sorted((round(float(gx), 3), round(float(gy), 3)) for *_, gx, gy in offs) == \
        sorted((round(x, 3), round(y, 3)) for x, y in places)
    for x, y, mm, gx, gy in offs:
        assert abs(math.hypot(float(x) - float(gx), float(y) - float(gy)) * 1000 - float(mm)) < 1.5, p.stdout
        assert float(mm) <= 20.0, p.stdout          # --tol's default, 0.02 m
    # the robots stand once in place (nothing else drives them): the latest truth is where they ended
    t = dict(truth.last)
    for g in places:
        assert min(math.hypot(x - g[0], y - g[1]) for x, y in t.values()) <= 0.03, (g, t)
    assert truth.collisions == n0 and truth.off_floor == 0
    # the arena frame out of sample (fitted where the robots started, they are elsewhere now): as the truth
    with Swarm(connect=ep) as swarm:
        now = swarm.poses()
    stamp = max(p.stamp_ns for p in now.values())
    tn = truth.at(stamp)
    assert max(math.hypot(p.x_m - tn[r][0], p.y_m - tn[r][1]) for r, p in now.items() if p.stamp_ns == stamp) < 0.01
    # swarmlight goto: robot 0 12 cm out from the square along x, away from the centre (a place the test chose)
    here = t[0]
    goal = (here[0] + math.copysign(0.12, here[0] - cx), here[1])
    assert main(["goto", "0", f"{goal[0]:.3f}", f"{goal[1]:.3f}", "--connect", ep, "--no-multicast"]) == 0
    out = capsys.readouterr().out
    assert "robot 0: reached" in out
    stamp = float(re.search(r"at ([\d.]+) s", out).group(1))
    with Swarm(connect=ep) as swarm:
        s = swarm.poses()[0].stamp_ns
    tt = truth.at(s)
    assert math.hypot(tt[0][0] - goal[0], tt[0][1] - goal[1]) <= 0.03, (tt[0], goal, stamp)
    assert truth.collisions == n0


def goto_py(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "examples/goto.py", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_examples_goto_prints_where_it_ended_or_the_named_reason(live):
    """examples/goto.py as its docstring says: where the robot ended, or the SwarmError's name and reason (exit
    1), never a traceback; a usage error says the usage (exit 2)."""
    ep, _, _ = live
    with Swarm(connect=ep) as swarm:
        here = swarm.poses()[1]
    p = goto_py(ep, "1", f"{here.x_m:.4f}", f"{here.y_m:.4f}")      # where it stands: reached at once
    assert p.returncode == 0, p.stdout + p.stderr
    x, y = map(float, re.fullmatch(r"robot 1 at \((-?[\d.]+), (-?[\d.]+)\) m\n", p.stdout).groups())
    assert math.hypot(x - here.x_m, y - here.y_m) <= 0.02, (p.stdout, here)
    for args, why in ((["9", "0.3", "0.3"], "goto: RobotNotSeen: robot 9 is not seen; the robots seen are 0, 1, 2, 3"),
                      (["2", "5.0", "0.2"], "goto: GoalUnreachable: ")):
        p = goto_py(ep, *args)
        assert p.returncode == 1 and p.stderr.startswith(why) and "Traceback" not in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    p = goto_py(ep, "one", "0.3", "0.3")
    assert p.returncode == 2 and p.stderr.startswith("usage: python examples/goto.py ENDPOINT ROBOT X Y"), p.stderr


def test_examples_say_why_when_no_system_answers():
    ep = f"tcp/127.0.0.1:{procsmod.free_port()}"
    p = goto_py(ep, "1", "0.3", "0.3")
    assert p.returncode == 1 and p.stderr.startswith("goto: BusGone: no protocol service on the bus"), p.stderr
    p = subprocess.run([sys.executable, "examples/formation.py", "--connect", ep, "--no-multicast"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 1 and p.stderr.startswith("formation: BusGone: no protocol service"), p.stderr
    assert "Traceback" not in p.stderr


def test_set_velocities_on_motion8_is_the_nearest_quantised_move_through_the_stop_and_wait_link(live):
    """The paper's layout carries no setpoints: set_velocities sends, a move at a time, the straight move or spin
    nearest (v, omega) held 0.4 s (swarmlight/velocity.py), through the safety filter, acked by the link."""
    ep, _, truth = live
    acked = []
    with Swarm(connect=ep) as swarm:
        wait_until(lambda: len(swarm.poses()) == 4 if swarm.frame else False, 60, 0.2, "four robots seen")
        bus = swarm.bus
        bus.subscribe("swarm/protocol/link", lambda _t, m: acked.append(m) if m.get("event") == "acked" and
                      str(m.get("command_id", "")).find("-vel-") > 0 else None)
        r = 0
        with truth.lock:
            start = truth.last[r]
        h0 = swarm.poses()[r].heading_rad
        t_end = time.monotonic() + 25
        while time.monotonic() < t_end and len(acked) < 3:
            assert swarm.set_velocities({r: (0.0, 1.0)}, hold=1.0) == [r]     # counter-clockwise on the spot
            time.sleep(0.1)
        time.sleep(1.5)                       # the last move acked runs out (at most 0.8 s of the system's time)
        turned = swarm.poses()[r].heading_rad - h0
        with truth.lock:
            end = truth.last[r]
    assert len(acked) >= 3, acked
    turned = math.atan2(math.sin(turned), math.cos(turned)) % (2 * math.pi)
    assert 0.6 <= turned <= 2.0, turned                  # three spins of ~0.4 rad each, counter-clockwise
    assert math.dist(start, end) < 0.02, (start, end)    # on the spot


def test_a_bus_that_goes_away_fails_a_pending_goal_with_bus_gone(live):
    ep, up, _ = live
    with Swarm(connect=ep) as swarm:
        floor = swarm.frame.floor
        fut = swarm.go_to(3, floor[2] / 2, floor[3] / 2, timeout_s=600)
        time.sleep(0.5)
        up.terminate()                 # the router (and every service) goes
        t0 = time.monotonic()
        with pytest.raises(BusGone):
            fut.result(60)
        assert time.monotonic() - t0 < 30
        with pytest.raises(BusGone):
            swarm.drive(3, 2, 2, 200).result(5)
