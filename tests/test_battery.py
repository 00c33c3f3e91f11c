"""The robots' batteries (services/arena/battery.py): the model alone, in the arena's core, and over the real bus."""
from __future__ import annotations

import math
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from services.arena.battery import CHARGING, FLAT, IDLE, LOW, Batteries
from services.arena.core import ArenaCore
from services.mission.core import MissionCore
from swarmlight import config as configmod
from swarmlight import recording
from swarmlight.bus import Bus, BusConfig

from conftest import ROOT, free_port, wait_until

ARENA = configmod.load()["arena"]


def batteries(n=1, **over) -> Batteries:
    a = {**ARENA, **over}
    return Batteries(a, n, np.random.default_rng(0))


def test_the_energy_drawn_is_the_servos_the_led_and_the_mcu():
    b = batteries(3)
    w = b.load(np.array([[0, 0], [7, 7], [7, -3]]), [None, None, (255, 0, 0)])
    idle = ARENA["mcu_w"] + 2 * ARENA["servo_idle_w"]
    assert w[0] == pytest.approx(idle)
    assert w[1] == pytest.approx(idle + 2 * ARENA["servo_w"])
    assert w[2] == pytest.approx(idle + ARENA["servo_w"] * 10 / 7 + ARENA["led_w"] / 3)
    # 300 mAh at 3.7 V is 3996 J: an hour at 0.1 W takes 360 J, 9 % of the charge
    b = batteries(1, battery_soc_initial=[0.8, 0.8])
    assert b.capacity_j == pytest.approx(3996.0)
    for _ in range(3600):
        b.step(1.0, np.array([0.1]), np.array([0.0]))
    assert b.soc[0] == pytest.approx(0.8 - 360 / 3996, abs=1e-9)


def test_the_panel_charges_in_proportion_to_its_light_and_the_voltage_follows():
    b = batteries(2, battery_soc_initial=[0.5, 0.5])
    p = b.panel_power(np.array([0.25, 0.25]), np.array([0.0, ARENA["oven_w"]]))
    assert p[0] == pytest.approx(0.5 * 0.02 * 0.25)            # ambient: a few mW
    assert p[1] == pytest.approx(p[0] + 0.1)                     # under the oven: ~0.1 W more
    assert b.panel_power(np.array([0.0]), np.array([5.0]))[0] == ARENA["panel_w"]   # never over its rating
    rest = b.voltage().copy()
    b.step(1.0, np.array([0.05, 0.05]), p)
    v = b.voltage()
    assert v[0] < rest[0] < v[1]                   # sags while it drains, rises while it charges
    assert b.charging().tolist() == [False, True]
    assert b.status() == [IDLE, CHARGING]


def test_red_below_the_threshold_with_hysteresis_orange_while_charging_flat_when_empty():
    b = batteries(1, battery_soc_initial=[0.25, 0.25], battery_capacity_mah=0.1)
    seen = []
    for _ in range(400):            # drain at 0.1 W for 20 s: 2 J, the 0.33 J left at 25 % and more
        b.step(0.05, np.array([0.1]), np.array([0.0]))
        seen.append((b.status()[0], float(b.voltage()[0])))
    st = [s for s, _ in seen]
    first_low = st.index(LOW)
    assert all(s == IDLE for s in st[:first_low]) and seen[first_low][1] < ARENA["battery_low_v"]
    assert st[-1] == FLAT and b.soc[0] == 0.0
    assert b.load(np.array([[7, 7]]), [(255, 0, 0)])[0] == 0.0        # browned out: draws nothing
    # charged under the oven: stays off until battery_restart_soc, orange while charging, red no more
    # once over battery_low_v + hysteresis, green once over battery_charged_v
    after = []
    for _ in range(2000):
        b.step(0.05, b.load(np.zeros((1, 2)), [None]), np.array([0.1]))
        after.append(b.status()[0])
    assert after[0] == FLAT and CHARGING in after and after[-1] == IDLE
    assert after.index(CHARGING) > 0 and b.voltage()[0] >= ARENA["battery_charged_v"]
    # hysteresis: a voltage just over the threshold keeps red
    h = batteries(1, battery_soc_initial=[0.1, 0.1])
    assert h.status() == [LOW]
    h.soc[:] = np.interp(ARENA["battery_low_v"] + 0.01, h.ocv_v, h.ocv_soc)
    h.step(0.0, np.zeros(1), np.zeros(1))
    assert h.status() == [LOW]
    h.soc[:] = np.interp(ARENA["battery_low_v"] + ARENA["battery_hysteresis_v"] + 0.01, h.ocv_v, h.ocv_soc)
    h.step(0.0, np.zeros(1), np.zeros(1))
    assert h.status() == [IDLE]


def test_bad_battery_config_is_a_named_error():
    with pytest.raises(ValueError, match="battery_ocv"):
        batteries(1, battery_ocv=[[0.0, 3.0], [0.5, 3.8]])
    with pytest.raises(ValueError, match="battery_soc_initial"):
        batteries(1, battery_soc_initial=[0.5, 1.5])
    with pytest.raises(KeyError, match="battery_capacity_mah"):
        Batteries({k: v for k, v in ARENA.items() if k != "battery_capacity_mah"}, 1, np.random.default_rng(0))


def run_core(core: ArenaCore, seconds: float) -> list[dict]:
    dark = np.zeros(core.proj_size[::-1], np.uint8)
    core.defer_camera = True
    truths = []
    for _ in range(int(seconds * 60)):
        truths += [s["truth"] for _, s in core._apply(core.next_frame, dark)]
    return truths


def test_the_oven_charges_the_robot_under_it_only_while_switched_on():
    sets = ["arena.robots=3", "arena.seed=4", "arena.battery_soc_initial=[0.5, 0.5]", "arena.battery_capacity_mah=1.0"]
    probe = ArenaCore(configmod.load(sets=sets))
    x, y = probe.panels_xy()[1]
    core = ArenaCore(configmod.load(sets=sets + [f"arena.oven_centre=[{x / probe.floor_w}, {y / probe.floor_h}]",
                                                 "arena.oven_radius_m=0.03"]))
    assert core.under_oven().tolist() == [False, True, False]
    off = run_core(core, 2.0)
    assert not any(r["charging"] for t in off for r in t["robots"]) and not off[-1]["oven"]["on"]
    core.step("swarm/app/oven", {"on": True, "stamp_ns": 0})
    on = run_core(core, 4.0)
    assert on[-1]["oven"]["on"]
    soc = lambda t, i: t["robots"][i]["soc"]    # noqa: E731
    assert soc(on[-1], 1) > soc(off[-1], 1) + 0.005                     # robot 1 charges (net 37 mW)...
    assert all(soc(on[-1], i) < soc(off[-1], i) for i in (0, 2))        # ... the others drain
    assert on[-1]["robots"][1]["charging"] and not on[-1]["robots"][0]["charging"]
    assert on[-1]["robots"][1]["charge_w"] == pytest.approx(ARENA["charger_efficiency"] * (0.1 + 0.5 * 0.02 * 0.25),
                                                           rel=0.2)
    core.step("swarm/app/oven", {"on": False, "stamp_ns": 0})
    again = run_core(core, 1.0)
    assert not again[-1]["robots"][1]["charging"]


def test_the_mission_leaves_a_red_robot_alone_until_it_is_green_again():
    # no robot here shows a confirmation: each gets its next command confirm_timeout_s after the last
    m = MissionCore({"mission": {"seed": 1, "settle_s": 0.0, "min_sightings": 1, "confirm_timeout_s": 0.35},
                     "link": {"layout": "motion8"}})

    def frame(i, colour):
        led = {"colour": colour, "confidence": 0.9} if colour else None
        (_, batch), = m.step("swarm/detect/markers", {"stamp_ns": i * 33_333_334,
                                                       "markers": [{"id": 1, "led": led}, {"id": 2}]})
        return {c["robot"] for c in batch["commands"]}

    before = set().union(*(frame(i, None) for i in range(60)))
    red = set().union(*(frame(i, "red" if i == 60 else "orange" if i > 100 else None) for i in range(60, 200)))
    back = set().union(*(frame(i, "green" if i == 200 else None) for i in range(200, 260)))
    assert before == {1, 2} and red == {2} and back == {1, 2}


def test_red_and_orange_reach_the_camera_and_the_bus_and_the_oven_switched_on_the_bus_charges(tmp_path):
    """`up --sim` with two robots whose batteries start low: their red status pulse reaches the camera (detect's
    LED colour) and the bus (swarm/protocol/status); the test, as the base station, switches the oven on over
    the bus once it sees red; the robots under it charge (truth) and show orange, on the camera and the bus."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec = tmp_path / "b.mcap"
    sets = ["arena.battery_capacity_mah=1.0", "arena.battery_soc_initial=[0.15, 0.15]", "arena.oven_radius_m=10.0",
            "arena.oven_w=0.3"]
    cmd = [sys.executable, "-m", "swarmlight.cli", "up", "--robots", "2", "--seed", "3", "--duration", "12",
           "--listen", ep, "--record", str(rec), "--logs", str(tmp_path / "logs"), "--no-view",
           *sum((["--set", s] for s in sets), [])]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with Bus(BusConfig(connect=[ep], multicast=False), "base") as bus:
            seen: dict[int, set] = {0: set(), 1: set()}

            def on_status(topic, msg):
                for r in msg["robots"]:
                    seen.setdefault(r["robot"], set()).add(r["status"])
            bus.subscribe("swarm/protocol/status", on_status)
            wait_until(lambda: any("low_battery" in s for s in seen.values()), timeout=240, what="a red robot")
            bus.put("swarm/app/oven", {"stamp_ns": time.time_ns(), "on": True, "reason": "a robot is red"})
            wait_until(lambda: any("charging" in s for s in seen.values()), timeout=240, what="an orange robot")
        out, _ = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, out
    leds, truths, oven = set(), [], []
    for m in recording.read(str(rec)):
        msg = m.message()
        if m.topic == "swarm/detect/markers":
            leds |= {(mk["id"], (mk.get("led") or {}).get("colour")) for mk in msg["markers"]}
        elif m.topic == "swarm/arena/truth":
            truths.append(msg)
        elif m.topic == "swarm/app/oven":
            oven.append(msg)
    assert len(oven) == 1 and oven[0]["on"]
    red = {i for i, c in leds if c == "red"}
    assert red and {c for _, c in leds} >= {"red", "orange"}, leds
    on = next(i for i, t in enumerate(truths) if t["oven"]["on"])
    assert not any(r["charging"] for t in truths[:on] for r in t["robots"])
    assert all(r["charging"] for r in truths[-1]["robots"])
    # a robot seen red is left alone by the mission: under the oven it charges (0.2 W net, 1.5 % a second)
    low = {i: min(t["robots"][i]["soc"] for t in truths[max(0, on - 3):on + 3]) for i in red}
    assert all(truths[-1]["robots"][i]["soc"] > low[i] + 0.03 for i in red), truths[-1]["robots"]
    assert not any(r["flat"] for t in truths for r in t["robots"])


def test_the_real_firmware_reads_its_battery_on_adc3_and_goes_red_when_low(firmware_build):
    """The ELF under simavr for each robot: the battery model's voltage on its battery sense pin (ADC3). A battery
    that drains through the firmware's threshold (generated from [arena] battery_low_v) turns its status pulse
    from green to red."""
    core = ArenaCore(configmod.load(sets=["arena.firmware=avr", "arena.robots=1", "arena.seed=2",
                                          "arena.battery_capacity_mah=0.4", "arena.battery_soc_initial=[0.25, 0.25]"]))
    truths = run_core(core, 13.0)
    # each status pulse: its colour and the battery's voltage as it began (the firmware reads ADC3 then)
    pulses, lit = [], False
    for t in truths:
        c = t["robots"][0]["led_rgb"]
        if c and not lit:
            pulses.append((tuple(c), t["robots"][0]["battery_v"]))
        lit = bool(c)
    green, red = (0, 255, 0), (255, 0, 0)
    assert pulses[0][0] == green and pulses[-1][0] == red and {c for c, _ in pulses} == {green, red}, pulses
    assert all((c == red) == (v < ARENA["battery_low_v"]) for c, v in pulses), pulses


def test_the_keep_alive_policy_sends_red_robots_to_the_oven_one_at_a_time_and_releases_them_charged():
    from swarmlight.app.keep_alive import KeepAlive
    k = KeepAlive((1.0, 0.5))
    assert k.status(3, "low_battery") == [("go_to", 3, 1.0, 0.5, 0.03)]
    assert k.status(5, "low_battery") == []                 # the oven is taken: 5 waits
    assert k.status(3, "doing_action") == [] and k.status(3, "low_battery") == []
    assert k.goal(3, True) == [("oven", True)]
    assert k.status(3, "charging") == []
    assert k.status(3, "idle") == [("released", 3), ("oven", False), ("go_to", 5, 1.0, 0.5, 0.03)]
    # a blocked trip is tried again, then given up; a robot red again later goes again
    assert k.goal(5, False, "GoalTimeout") == [("go_to", 5, 1.0, 0.5, 0.03)]
    k.goal(5, False, "GoalTimeout")
    assert k.goal(5, False, "GoalTimeout") == [] and k.given_up == {5}
    assert k.status(3, "low_battery") == [("go_to", 3, 1.0, 0.5, 0.03)]
    assert [e for e, r, _ in k.log if r == 3] == ["red", "docked", "charging", "charged", "red"]


def test_only_applications_switch_the_oven_on_a_secured_bus():
    from swarmlight import security
    assert "swarm/app/oven" in security.publishes("app") and "swarm/app/oven" in security.publishes("alice")
    assert "swarm/app/oven" not in security.publishes("view")
    assert not any("swarm/app/oven" in security.publishes(s) for s in security.SERVICE_PUBLISHES)


def test_keep_alive_sends_the_red_robot_to_the_oven_charges_it_and_returns_it_to_the_mission(tmp_path):
    """The keep-alive policy on the Swarm API against `up --sim` (the default mission): robot 1 of six starts
    red (its battery small and low); it is sent to the oven, the oven is switched on, it charges (orange) until
    green, the oven goes off, and the mission drives it again. No robot runs flat."""
    from swarmlight import Swarm
    from swarmlight.app import keep_alive
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec = tmp_path / "k.mcap"
    sets = ["arena.battery_capacity_mah=1.0", "arena.battery_soc_initial=[0.25, 0.9]", "arena.battery_low_v=3.77",
            "arena.battery_charged_v=3.85", "arena.oven_centre=[0.495, 0.78]", "arena.oven_w=0.5"]
    cmd = [sys.executable, "-m", "swarmlight.cli", "up", "--robots", "6", "--seed", "2", "--duration", "28",
           "--listen", ep, "--record", str(rec), "--logs", str(tmp_path / "logs"), "--no-view",
           *sum((["--set", s] for s in sets), [])]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stop, said = threading.Event(), []
    try:
        with Swarm(ep, sets=sets, wait_s=300, stale_s=300) as swarm:
            done: dict = {}
            th = threading.Thread(target=lambda: done.update(p=keep_alive.run(swarm, stop=stop, say=said.append)))
            th.start()
            out, _ = p.communicate(timeout=900)
            stop.set()
            th.join(30)
    finally:
        stop.set()
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, out
    fig = keep_alive.figures(str(rec))
    assert [e for e, r, _ in done["p"].log if r == 1][:3] == ["red", "docked", "charging"], done["p"].log
    assert fig["red_episodes"] >= 1 and fig["robots_flat"] == 0, fig
    ep1 = fig["per_robot"][1]["episodes"][0]
    assert ep1["charging_s"] is not None and ep1["returned"], fig["per_robot"][1]
    oven = [m.message()["on"] for m in recording.read(str(rec)) if m.topic == "swarm/app/oven"]
    assert oven[:2] == [True, False], oven


def test_on_a_crowded_floor_the_red_robot_nearest_the_oven_goes_first_to_the_nearest_free_dock():
    """More slots: one dock each, a body apart inside the oven (its centre last: robots docked round it would shut
    it in), on the floor only; the waiting robot nearest the oven goes first; a dock another robot stands on is
    not given until it is free again; a failed trip frees its dock."""
    from swarmlight.app.keep_alive import KeepAlive, dock_spots
    docks = dock_spots((0.6, 0.5), 0.23, 0.096, 6, (0.0, 0.0, 1.2, 1.0))
    assert len(docks) == 6 and (0.6, 0.5) not in docks
    assert all(abs(math.hypot(x - 0.6, y - 0.5) - 0.222) < 1e-3 for x, y in docks)
    assert dock_spots((0.6, 0.5), 0.23, 0.096, 7, (0.0, 0.0, 1.2, 1.0))[-1] == (0.6, 0.5)
    near_wall = dock_spots((1.05, 0.5), 0.23, 0.096, 6, (0.0, 0.0, 1.2, 1.0))
    assert len(near_wall) == 4 and near_wall[-1] == (1.05, 0.5)        # no room past the wall: the centre too
    assert all(x <= 1.2 - 0.106 for x, _ in near_wall)
    assert dock_spots((0.6, 0.5), 0.23, 0.096, 1, (0.0, 0.0, 1.2, 1.0)) == [(0.6, 0.5)]
    left, right = (0.378, 0.5), (0.822, 0.5)
    k = KeepAlive((0.6, 0.5), slots=2, docks=[left, right])
    k.poses = {3: (0.1, 0.5), 5: (1.0, 0.55), 7: (0.83, 0.45)}        # 7 (working) stands on the right dock
    assert k.status(3, "low_battery") == [("go_to", 3, *left, 0.03)]
    assert k.status(5, "low_battery") == []                            # the only free dock is taken by 3's trip
    assert k.see({3: (0.3, 0.5), 5: (1.0, 0.55), 7: (1.0, 0.2)}) == [("go_to", 5, *right, 0.03)]   # 7 moved off
    assert k.goal(5, False, "GoalTimeout") == [("go_to", 5, *right, 0.03)]     # freed: it goes again
    k3 = KeepAlive((0.6, 0.5), slots=2, docks=[left, right])             # the far dock behind a taken one:
    k3.poses = {3: (0.3, 0.5), 5: (0.1, 0.5), 8: (1.1, 0.5)}             # 5 waits, 8 on the far side goes
    assert k3.status(3, "low_battery") == [("go_to", 3, *left, 0.03)]
    assert k3.status(5, "low_battery") == [] and k3.status(8, "low_battery") == [("go_to", 8, *right, 0.03)]
    k2 = KeepAlive((0.6, 0.5), slots=1, docks=[(0.6, 0.5)])
    k2.poses = {1: (0.1, 0.1), 2: (0.45, 0.5)}
    k2.status(1, "low_battery")
    assert k2.waiting == [1] and k2.phase[1] == "queued"         # robot 2 stands on the only dock: 1 waits ...
    assert k2.status(2, "low_battery") == [("go_to", 2, 0.6, 0.5, 0.03)]   # ... and 2, red too and nearest, goes
    k2.goal(2, True)
    # charged: back where it turned red (off the dock) before it is released; 1 goes once the dock is clear
    assert k2.status(2, "idle") == [("return", 2, 0.45, 0.5, 0.1), ("oven", False)] and k2.waiting == [1]
    assert k2.see({1: (0.1, 0.1), 2: (0.45, 0.5)}) == []
    assert k2.goal(2, False, "GoalTimeout") == [("released", 2)]
    assert k2.see({1: (0.1, 0.1), 2: (0.3, 0.6)}) == [("go_to", 1, 0.6, 0.5, 0.03)]
    assert [e for e, r, _ in k2.log if r == 2] == ["red", "docked", "charged", "returned"]


def test_a_docked_robot_pushed_off_its_dock_or_red_again_while_charging_goes_again():
    """The mission's robots drive blind and shove a docked robot: pushed off its dock (its panel maybe off the
    oven), or red again after charging there, it is no longer charging, so its slot is not held for it: it goes
    to the head of the queue and is sent to a dock again (in a 16-robot session one was pushed 19 cm to the wall
    and ran flat while the policy kept its slot)."""
    from swarmlight.app.keep_alive import KeepAlive, OFF_DOCK_TOL
    dock = (0.6, 0.5)
    k = KeepAlive(dock, slots=1, docks=[dock], tol_m=0.02)
    k.poses = {3: (0.2, 0.5), 5: (1.0, 0.9)}
    assert k.status(3, "low_battery") == [("go_to", 3, *dock, 0.02)]
    assert k.goal(3, True) == [("oven", True)]
    assert k.status(5, "low_battery") == []                              # 5 waits for the one slot
    assert k.see({3: (0.6 + 0.9 * OFF_DOCK_TOL * 0.02, 0.5), 5: (1.0, 0.9)}) == []     # nudged: still docked
    assert k.see({5: (1.0, 0.9)}) == []                                  # 3 not seen this frame: no news of it
    pushed = k.see({3: (0.6 + 1.1 * OFF_DOCK_TOL * 0.02, 0.5), 5: (1.0, 0.9)})
    assert pushed == [("oven", False), ("go_to", 3, *dock, 0.02)]        # back at the head of the queue: 3 again
    assert k.goal(3, True) == [("oven", True)] and k.status(3, "charging") == []
    assert k.status(3, "low_battery") == [("oven", False), ("go_to", 3, *dock, 0.02)]   # red again: not charging
    assert [e for e, r, _ in k.log if r == 3] == ["red", "docked", "off_dock", "docked", "charging", "off_dock"]
    assert k.waiting == [5]


def test_a_red_robot_far_from_the_oven_passed_over_max_passed_times_goes_next():
    """Nearest first, but not for ever: robot 1, red in a far corner, is passed over by robots nearer the oven that
    turned red after it, at most max_passed times; then it goes, before a nearer one, and while no dock is free for
    it no other robot goes either (in the 16-robot session robots in corners waited over 230 s, their charge down
    from 42 % to 25 %, while 10 nearer ones were sent)."""
    from swarmlight.app.keep_alive import KeepAlive
    k = KeepAlive((0.6, 0.5), slots=1, docks=[(0.6, 0.5)], max_passed=2)
    k.poses = {1: (0.1, 0.1), 2: (0.35, 0.5), 3: (0.85, 0.5), 4: (0.6, 0.8), 5: (0.6, 0.2)}
    assert k.status(2, "low_battery") == [("go_to", 2, 0.6, 0.5, 0.03)]
    assert k.status(1, "low_battery") == [] and k.status(3, "low_battery") == []
    k.goal(2, True)
    assert k.status(2, "idle")[-1] == ("go_to", 3, 0.6, 0.5, 0.03)       # 3 is nearer: it passes 1 (once)
    assert k.status(4, "low_battery") == []
    k.goal(3, True)
    assert k.status(3, "idle")[-1] == ("go_to", 4, 0.6, 0.5, 0.03)       # twice
    assert k.passed == {1: 2}
    assert k.status(5, "low_battery") == []
    k.goal(4, True)
    k.poses[6] = (0.62, 0.52)                                            # a working robot stands on the dock
    assert k.status(4, "idle")[-1] == ("oven", False)                    # 1's turn: 5 does not go before it
    assert k.see({**k.poses, 6: (0.9, 0.9)}) == [("go_to", 1, 0.6, 0.5, 0.03)] and k.waiting == [5]
