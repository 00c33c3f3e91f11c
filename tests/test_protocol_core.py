"""Base station: per-robot link state, retries, ACKs, lockstep join, and the closed loop with the firmware."""
import random

import pytest

from swarmlight import colours, link
from services.arena.firmware import Firmware
from services.protocol.core import COMMANDS, DETECTIONS, LINK, PROTOCOL_DEFAULTS, SCHEDULE, STATUS, ProtocolCore

T = link.LinkTiming()
CAM_NS = [-(-m * 10**9 // 30) for m in range(2000)]


def det(stamp, robots):
    """robots: {id: colour name or None}"""
    ms = []
    for r, c in robots.items():
        led = {"rgb": list(colours.rgb(c)) if c else [0, 0, 0], "colour": c or "off", "confidence": 1.0}
        ms.append({"id": r, "led": led})
    return {"stamp_ns": stamp, "frame_stamp_ns": stamp, "markers": ms}


def cmd_msg(robot, left, right, ms, rid=None, tick=None):
    return {"stamp_ns": 0, "tick_stamp_ns": tick,
            "commands": [{"robot": robot, "left": left, "right": right, "duration_ms": ms, "layout": None,
                          "request_id": rid}]}


def core(**kw):
    return ProtocolCore({"projector": {"refresh_hz": 60.0}, "camera": {"fps": 30.0}, "link": {},
                         "protocol": kw.pop("protocol", {}), "lockstep": kw.pop("lockstep", True)})


def events(outs, kind=None):
    return [m for t, m in outs if t == LINK and (kind is None or m["event"] == kind)]


def test_robot_never_showing_the_colour_is_retried_then_failed():
    """First contact: the robot's seq is not known, so a sync goes first; a robot that never answers it fails
    the sync after max_attempts and the command behind it, never sent."""
    c = core(lockstep=False)
    c.step(COMMANDS, cmd_msg(3, 2, 2, 300, "a"))
    outs = []
    for m in range(400):
        outs += c.step(DETECTIONS, det(CAM_NS[m], {3: "green"}))
    sent = events(outs, "sent")
    assert [e["attempt"] for e in sent] == [1, 2, 3, 4] and all(e["sync"] and e["seq_bit"] == 0 for e in sent)
    assert sent[0]["command"] == {"left": 0, "right": 0, "duration_ms": 100}
    assert [e["attempt"] for e in events(outs, "retried")] == [1, 2, 3]
    failed = events(outs, "failed")
    assert [e["command_id"] for e in failed] == ["sync:3:1", "a"] and "not sent" in failed[1]["reason"]
    acks = [e for t, m in outs if t == SCHEDULE for e in m["entries"] if e["kind"] == "ack"]
    assert acks == []
    # no retry header before every robot has given up on the ACK
    packets = [e for t, m in outs if t == SCHEDULE for e in m["entries"]]
    for a, b in zip(packets, packets[1:]):
        assert b["first_frame"] >= T.retry_frame(a["first_frame"], 12)


def frame_colour(bits):
    """The checksum colour a robot shows for a frame it received: its data and its seq."""
    data, control = link.read_frame(bits)
    return colours.checksum_colour(data, control.get("seq"))


def scripted(c, robot, n_cam, shown=lambda entry: frame_colour(entry["bits"])):
    """A robot as a script: after a packet it shows `shown(entry)`, after an ACK yellow."""
    outs, colour, acked_at = [], None, None
    for m in range(n_cam):
        step = c.step(DETECTIONS, det(CAM_NS[m], {robot: colour}))
        outs += step
        for t, msg in step:
            for e in msg.get("entries", []) if t == SCHEDULE else []:
                if e["kind"] == "packet":
                    colour, acked_at = shown(e), None
                if e["kind"] == "ack":
                    acked_at = e["first_frame"]
        if acked_at is not None and T.frame_of(CAM_NS[m]) > acked_at:
            colour = "yellow"
    return outs


def test_robot_showing_the_colour_gets_exactly_one_ack():
    c = core(lockstep=False)
    c.step(COMMANDS, cmd_msg(1, -5, -5, 700, "x"))
    outs = scripted(c, 1, 90)
    acks = [e for t, m in outs if t == SCHEDULE for e in m["entries"] if e["kind"] == "ack"]
    assert [a["command_id"] for a in acks] == ["sync:1:1", "x"] and all(a["bits"] == [1] for a in acks)
    acked = events(outs, "acked")
    assert [(e["command_id"], e["seq_bit"]) for e in acked] == [("sync:1:1", 0), ("x", 1)]
    assert events(outs, "retried") == []
    assert events(outs, "sent")[1]["command"] == {"left": -5, "right": -5, "duration_ms": 700}


def test_wrong_colour_is_never_acked():
    c = core(lockstep=False)
    c.step(COMMANDS, cmd_msg(1, -5, -5, 700))
    expected = colours.checksum_colour(link.data_bits(link.Command(0, 0, 100)))     # the sync's
    wrong = next(x for x in colours.CHECKSUM_PALETTE if x != expected)
    outs = scripted(c, 1, 60, shown=lambda e: wrong)   # the robot decodes every packet wrongly
    assert not [e for t, m in outs if t == SCHEDULE for e in m["entries"] if e["kind"] == "ack"]
    assert any(e["seen"] == wrong and e["expected"] == expected for e in events(outs, "checksum"))


def test_no_packet_to_a_robot_showing_a_checksum_colour_unasked():
    """A robot that made a frame out of stray light shows its checksum colour and waits for an ACK: a header
    sent now would be taken for that ACK. The base station waits until the robot gives up."""
    c = core(lockstep=False)
    c.step(COMMANDS, cmd_msg(1, 2, 2, 300))
    outs = []
    for m in range(6):
        outs += c.step(DETECTIONS, det(CAM_NS[m], {1: "cyan"}))
    assert events(outs, "sent") == []
    for m in range(6, 12):
        outs += c.step(DETECTIONS, det(CAM_NS[m], {1: None}))
    assert len(events(outs, "sent")) == 1


def test_hundred_robots_do_not_slow_one_another():
    c = core(lockstep=False)
    for r in range(100):
        c.step(COMMANDS, cmd_msg(r, 1, 1, 100))
    outs = c.step(DETECTIONS, det(CAM_NS[5], {r: None for r in range(100)}))
    sched = [m for t, m in outs if t == SCHEDULE]
    assert len(sched) == 1
    firsts = {e["first_frame"] for e in sched[0]["entries"]}
    assert len(sched[0]["entries"]) == 100 and firsts == {sched[0]["horizon_frame"]}
    one = core(lockstep=False)
    one.step(COMMANDS, cmd_msg(0, 1, 1, 100))
    alone = [m for t, m in one.step(DETECTIONS, det(CAM_NS[5], {0: None})) if t == SCHEDULE][0]
    assert alone["entries"][0]["first_frame"] == sched[0]["entries"][0]["first_frame"]


def test_lockstep_join_either_order_gives_same_outputs():
    a, b = core(), core()
    s = CAM_NS[4]
    d, cm = det(s, {2: None}), cmd_msg(2, 3, -3, 200, "j", tick=s)
    out_a = a.step(DETECTIONS, d) + a.step(COMMANDS, cm)
    out_b = b.step(COMMANDS, cm) + b.step(DETECTIONS, d)
    assert out_a == out_b
    assert [m for t, m in out_a if t == SCHEDULE][0]["entries"][0]["command_id"] == "sync:2:1"   # first contact
    assert core().step(DETECTIONS, d) == []          # held until its batch arrives


def test_lockstep_without_a_mission_answers_every_frame_and_takes_commands_as_they_come():
    c = core(protocol={"join_commands": False})      # `up --no-mission`: no batch answers the camera frames
    out = c.step(DETECTIONS, det(CAM_NS[4], {2: None}))
    assert [t for t, _ in out][0] == SCHEDULE and any(t == STATUS for t, _ in out)
    assert events(c.step(COMMANDS, cmd_msg(2, 3, 3, 200, "app-1")), "queued")[0]["command_id"] == "app-1"
    out = c.step(DETECTIONS, det(CAM_NS[5], {2: None}))
    assert [m for t, m in out if t == SCHEDULE][0]["entries"]       # the sync, then the application's command


def test_lockstep_without_a_mission_an_application_that_joins_is_waited_for_until_it_leaves():
    c = core(protocol={"join_commands": False})
    sched = lambda out: [m for t, m in out if t == SCHEDULE]           # noqa: E731
    assert sched(c.step(DETECTIONS, det(CAM_NS[4], {2: None})))         # nobody joined: answered at once
    join = {"stamp_ns": 0, "tick_stamp_ns": CAM_NS[4], "commands": [], "join": "app-1"}
    c.step(COMMANDS, join)                                              # joins: from the next frame on
    assert c.step(DETECTIONS, det(CAM_NS[5], {2: None})) == []          # waits for app-1's answer to it
    # another application's batch (a second joiner's too) is applied as it comes and releases nothing
    other = {**cmd_msg(2, 3, 3, 200, "app-2", tick=CAM_NS[5]), "join": "app-2"}
    out = c.step(COMMANDS, other)
    assert not sched(out) and events(out, "queued")[0]["command_id"] == "app-2"
    assert sched(c.step(COMMANDS, {**join, "tick_stamp_ns": CAM_NS[5]}))
    assert c.step(COMMANDS, {**join, "tick_stamp_ns": CAM_NS[6]}) == []   # either order
    assert sched(c.step(DETECTIONS, det(CAM_NS[6], {2: None})))
    # leaving answers the frame that waits, and the next goes at once
    assert c.step(DETECTIONS, det(CAM_NS[7], {2: None})) == []
    assert sched(c.step(COMMANDS, {**join, "tick_stamp_ns": None, "leave": True}))
    assert sched(c.step(DETECTIONS, det(CAM_NS[8], {2: None})))
    # with the mission answering the frames, an application's join is a batch like any other
    m = core()
    m.step(COMMANDS, {**join, "tick_stamp_ns": CAM_NS[4]})
    assert m.step(DETECTIONS, det(CAM_NS[4], {2: None})) == [] and m.app is None   # waits for the mission only


def test_schedule_per_detections_and_stale_status():
    c = core(lockstep=False)
    outs = [c.step(DETECTIONS, det(CAM_NS[m], {7: "green" if m == 0 else None})) for m in range(400)]
    assert all(sum(t == SCHEDULE for t, _ in o) == 1 for o in outs)
    st = [m for t, m in outs[-1] if t == STATUS][0]["robots"][0]
    assert st["robot"] == 7 and st["status"] == "idle" and st["stale"] is True
    st0 = [m for t, m in outs[10] if t == STATUS][0]["robots"][0]
    assert st0["stale"] is False
    horizons = [[m for t, m in o if t == SCHEDULE][0]["horizon_frame"] for o in outs]
    assert horizons == sorted(horizons)


def test_a_robot_no_camera_sees_for_a_second_is_reported_lost_until_it_is_seen_again():
    c = core(lockstep=False)

    def status(m, robots):
        return [x for t, x in c.step(DETECTIONS, det(CAM_NS[m], robots)) if t == STATUS][0]["robots"]
    assert [r["lost"] for r in status(0, {1: None, 2: None})] == [False, False]
    for m in range(1, 31):                      # robot 2 out of every camera's sight for one second ...
        st = status(m, {1: None})
    assert [r["lost"] for r in st] == [False, False]
    assert [r["lost"] for r in status(31, {1: None})] == [False, True]       # ... and then some: lost
    assert [r["lost"] for r in status(32, {1: None, 2: None})] == [False, False]


def test_rejected_command_says_why():
    c = core(lockstep=False)
    out = c.step(COMMANDS, cmd_msg(1, 3, 5, 200, "arc"))
    e = events(out, "failed")[0]
    assert e["command_id"] == "arc" and "wheels11" in e["reason"]


def closed_loop(commands, n_cam=120, clock_errors=(0.0,), see=None, ack_lost=None, layout="motion8", c=None,
                fws=None):
    """Firmware and ProtocolCore wired directly: comparator = the scheduled bit of the frame; the LED colour
    is fed back as a detection every 1/30 s. The test's camera and projector can fail on cue:
    see(link, colour) -> the colour the camera reports (link: the base station's RobotLink, to know which
    exchange is in progress); ack_lost(link) -> True drops the ACK slot scheduled now (the robot's panel misses
    it). Returns (link events, firmware events, core, robots)."""
    c = c or core(lockstep=False, protocol={"resolve_attempts": 16})
    fws = fws or {r: Firmware(r, T, layout=layout, clock_error=e, phase_s=0.0037 * r, pulse_phase_s=0.7 * r)
                  for r, e in enumerate(clock_errors)}
    bits = {r: {} for r in fws}
    fw_events = []
    start = T.frame_of(max(fw.k * fw.poll for fw in fws.values()) * 1e9)
    m0 = next(m for m in range(len(CAM_NS)) if T.frame_of(CAM_NS[m]) >= start)
    for r, cm in commands:
        c.step(COMMANDS, {"stamp_ns": 0, "tick_stamp_ns": None, "commands": [{"layout": layout, **cm, "robot": r}]})
    outs = []
    for m in range(m0, m0 + n_cam):
        s = CAM_NS[m]
        seen = {}
        for r, fw in fws.items():
            colour = fw.led(s)
            seen[r] = see(c.links[r], colour) if (see and r in c.links) else colour
        o = c.step(DETECTIONS, det(s, seen))
        outs += o
        for t, msg in o:
            for e in msg.get("entries", []) if t == SCHEDULE else []:
                assert T.frame_start_ns(e["first_frame"]) >= CAM_NS[m + 1]
                if e["kind"] == "ack" and ack_lost and ack_lost(c.links[e["robot"]]):
                    continue
                for i, b in enumerate(e["bits"]):
                    assert e["first_frame"] + i not in bits[e["robot"]]
                    bits[e["robot"]][e["first_frame"] + i] = b
        for r, fw in fws.items():
            while fw.next_wake_ns() < CAM_NS[m + 1]:
                tw = fw.next_wake_ns()
                fw_events += [{**x, "robot": r} for x in fw.wake(tw, bits[r].get(T.frame_of(tw), 0))]
    return [m for t, m in outs if t == LINK], fw_events, c, fws


def ran(fev, kind="executed"):
    """(robot, left, right, ms, seq) of every firmware event of a kind, syncs (100 ms stops) included."""
    return [(e["robot"], e["command"]["left"], e["command"]["right"], e["command"]["duration_ms"], e["seq"])
            for e in fev if e["kind"] == kind]


def outcome(evs, cid):
    """The last acked/failed event of a command, and the attempts it took."""
    end = [e for e in evs if e["command_id"] == cid and e["event"] in ("acked", "failed")]
    return (end[-1]["event"], end[-1]["attempt"]) if end else None


def cmd(left, right, ms, rid):
    return {"left": left, "right": right, "duration_ms": ms, "request_id": rid}


def test_closed_loop_firmware_and_base_station():
    cms = [(r, cmd(left, right, d, f"c{i}")) for i, (r, left, right, d) in
           enumerate([(0, 3, 3, 200), (1, -4, 4, 300), (2, 7, 7, 100), (0, -2, -2, 400), (1, 0, 0, 800),
                      (2, 5, -5, 200)])]
    evs, fev, _, _ = closed_loop(cms, n_cam=200, clock_errors=(0.0, 0.04, -0.04))
    acked = [e for e in evs if e["event"] == "acked"]
    assert [e for e in evs if e["event"] in ("failed", "retried")] == []
    assert sorted(e["command_id"] for e in acked) == sorted(["sync:0:1", "sync:1:1", "sync:2:1"]
                                                            + [f"c{i}" for i in range(6)])
    assert all(e["attempt"] == 1 for e in acked)
    # every robot: the sync (a stop, seq 0), then its commands with seq 1, 0
    want = [(r, 0, 0, 100, 0) for r in range(3)] + [(r, c["left"], c["right"], c["duration_ms"], 1 + i // 3 & 1)
                                                    for i, (r, c) in enumerate(cms)]
    assert sorted(ran(fev)) == sorted([(r, left, right, d, q) for r, left, right, d, q in want])


def _exchange(c, missed_at=None, frames=60):
    """One command to robot 1, whose checksum colour shows after each packet; the projector reports each frame
    presented on time (wall clock 5 s ahead of frame time), but for a missed refresh before frame `missed_at`
    of the first packet. Returns every output."""
    from services.protocol.core import PROJECTED
    c.step(COMMANDS, cmd_msg(1, -5, -5, 700, "x"))
    outs, colour, next_frame, first = [], None, 0, None
    offset = 5 * 10**9
    for m in range(frames):
        while T.frame_start_ns(next_frame) <= CAM_NS[m]:      # the frames on screen up to this camera frame
            k = next_frame
            c.step(PROJECTED, {"stamp_ns": T.frame_start_ns(k), "frame_index": k, "presented_ns":
                               T.frame_start_ns(k) + offset, "missed": int(first is not None and k == first + missed_at
                                                                          if missed_at else 0)})
            next_frame += 1
        outs_m = c.step(DETECTIONS, det(CAM_NS[m] + offset, {1: colour}))
        outs += outs_m
        for t, msg in outs_m:
            for e in msg.get("entries", []) if t == SCHEDULE else []:
                if e["kind"] == "packet":     # the robot shows the checksum colour of the frame it got
                    colour = frame_colour(e["bits"])
                    first = first if first is not None else e["first_frame"]
    return outs


def test_wall_clock_camera_stamps_follow_the_presented_frames():
    """projector_clock presented: camera stamps 5 s of wall clock ahead of frame time are planned on the frames'
    timeline through the presented frames (horizon as in frame time), and acked."""
    c = ProtocolCore({"projector": {"refresh_hz": 60.0}, "camera": {"fps": 30.0}, "link": {}, "protocol": {},
                      "lockstep": False, "projector_clock": "presented"})
    outs = _exchange(c)
    sent = [e for t, m in outs if t == SCHEDULE for e in m["entries"] if e["kind"] == "packet"]
    assert sent and sent[0]["first_frame"] < 60        # not 5 s (300 frames) away
    assert [e["kind"] for t, m in outs if t == SCHEDULE for e in m["entries"]][:2] == ["packet", "ack"]


def test_packet_with_a_missed_refresh_inside_is_retried_not_acked():
    c = ProtocolCore({"projector": {"refresh_hz": 60.0}, "camera": {"fps": 30.0}, "link": {}, "protocol": {},
                      "lockstep": False, "projector_clock": "presented"})
    outs = _exchange(c, missed_at=5)
    kinds = [e["kind"] for t, m in outs if t == SCHEDULE for e in m["entries"]]
    assert kinds[:2] == ["packet", "packet"]           # the first packet got no ACK: sent again
    retried = events(outs, "retried")
    assert retried and "missed a refresh inside the packet" in retried[0]["reason"]
    # the same exchange in frame time (the simulated arena: misses on screen stretch nothing) is acked
    c2 = ProtocolCore({"projector": {"refresh_hz": 60.0}, "camera": {"fps": 30.0}, "link": {}, "protocol": {},
                       "lockstep": False, "projector_clock": "frames"})
    c2.step(COMMANDS, cmd_msg(1, -5, -5, 700, "x"))
    assert c2.frame_time(123) == 123


# ---------------------------------------------------------------- exactly once: the corners, one by one
# B (after the sync, seq 1) between A and C; the test's camera or projector fails on cue during B.
ABC = [(0, cmd(2, 2, 100, "a")), (0, cmd(-3, 3, 200, "b")), (0, cmd(4, 4, 100, "c"))]


def during(cid, attempts=range(1, 100), colour=None):
    """A cue: True while command `cid` is in progress on attempt in `attempts` (and, given colour, the LED
    shows it)."""
    return lambda link, col=colour: (link.current is not None and link.current.command_id == cid and
                                     link.attempt is not None and link.attempt.number in attempts and
                                     (colour is None or col == colour))


def blind(cue, colour):
    """The camera misses `colour` whenever the cue holds."""
    return lambda link, col: None if (col == colour and cue(link)) else col


def test_exactly_once_when_the_yellow_is_missed_once():
    """The robot executed B; the camera missed its yellow: B is sent again with the same seq, the robot
    confirms it as a repeat without driving, and C (the other seq) runs."""
    evs, fev, _, _ = closed_loop(ABC, n_cam=200, see=blind(during("b", [1]), "yellow"))
    assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, -3, 3, 200, 0), (0, 4, 4, 100, 1)]
    assert ran(fev, "repeat") == [(0, -3, 3, 200, 0)]
    assert outcome(evs, "b") == ("acked", 2) and outcome(evs, "c") == ("acked", 1)


def test_exactly_once_when_the_robot_missed_the_ack():
    """The robot missed B's ACK (it shows the checksum colour, no yellow): B again executes once."""
    evs, fev, _, _ = closed_loop(ABC, n_cam=200, ack_lost=during("b", [1]))
    assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, -3, 3, 200, 0), (0, 4, 4, 100, 1)]
    assert ran(fev, "repeat") == [] and outcome(evs, "b") == ("acked", 2)


def test_no_retry_lit_on_a_robot_that_may_be_driving_the_command():
    """B (an 800 ms spin) executed, its yellow missed: the robot is spinning, its panel moving off a spot that
    follows the camera. The retry waits for the motion and the settle frames after the ACK, so its bits are
    never lit on a moving panel (a double error passes parity and the checksum colour by chance)."""
    abc = [(0, cmd(2, 2, 100, "a")), (0, cmd(-7, 7, 800, "b")), (0, cmd(4, 4, 100, "c"))]
    for protocol in ({}, {"lead_frames": 4, "round_trip_s": 0.06}):
        c = core(lockstep=False, protocol={"resolve_attempts": 16, **protocol})
        evs, fev, c, _ = closed_loop(abc, n_cam=260, see=blind(during("b", [1]), "yellow"), c=c)
        assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, -7, 7, 800, 0), (0, 4, 4, 100, 1)]
        ack = next(e for e in evs if e["command_id"] == "b" and e["event"] == "checksum" and "match" in e["reason"])
        ack_frame = int(ack["reason"].rsplit(" ", 1)[1])
        retry = [e for e in evs if e["command_id"] == "b" and e["event"] == "sent"][1]
        first = int(retry["reason"].split()[1].split("..")[0])
        settle = c.settle_frames
        assert settle == c.lead + -(-(T.camera_period_ns + c.round_trip_ns) * 60 // 10**9)
        assert first >= ack_frame + 1 + 48 + settle > T.retry_frame(ack_frame - 16, 12), (first, ack_frame, settle)


def test_real_time_a_command_to_an_idle_clear_robot_starts_as_it_arrives():
    """The mission answers a detections message; the packet starts from its command's arrival at the projector's
    present frame + the margin, not from the next detections a camera frame later. Lockstep, a robot not seen
    clear, and one with an exchange in progress wait for the detections."""
    c = core(lockstep=False, protocol={"confirm_sightings": 3})
    c.links[1] = c._link(1)
    c.links[1].robot_seq = 0                 # its seq known: no sync first
    c.step("swarm/project/frame", {"stamp_ns": 0, "frame_index": 600})
    green = {"colour": "green", "confidence": 1.0}
    for m in range(4):                       # robot 1 seen steadily (confirm_sightings), robot 2 only now
        c.step(DETECTIONS, {"stamp_ns": CAM_NS[m], "markers": [{"id": 1, "centre": [50.0, 50.0], "led": green}]
                            + ([{"id": 2, "centre": [150.0, 50.0], "led": green}] if m == 3 else [])})
    out = c.step(COMMANDS, cmd_msg(1, 2, 2, 300, "x"))
    [sched] = [m for t, m in out if t == SCHEDULE]
    [entry] = sched["entries"]
    assert entry["first_frame"] == 600 + PROTOCOL_DEFAULTS["projector_margin_frames"] and entry["command_id"] == "x"
    assert [e["event"] for e in events(out)] == ["queued", "sent"]
    # busy now: a second command queues and waits
    assert [t for t, _ in c.step(COMMANDS, cmd_msg(1, 3, 3, 300, "y"))] == [LINK]
    # robot 2 not clear (seen once only), and lockstep: no schedule on a command
    assert [t for t, _ in c.step(COMMANDS, cmd_msg(2, 3, 3, 300, "z"))] == [LINK]
    lock = core(lockstep=True)
    assert [t for t, _ in lock.step(COMMANDS, cmd_msg(1, 3, 3, 300, "w"))] == [LINK]


def checksum_blind(cid, attempts):
    """The camera misses every checksum colour during those attempts of a command: no ACK goes out."""
    cue = during(cid, attempts)
    return lambda link, col: None if (col in colours.CHECKSUM_PALETTE and cue(link)) else col


def test_no_ack_ever_sent_fails_as_not_executed_and_keeps_the_seq():
    """No ACK went out for B: the robot cannot have executed it. B fails after max_attempts, and C gets the
    seq B had (the robot still holds A's)."""
    evs, fev, _, _ = closed_loop(ABC, n_cam=300, see=checksum_blind("b", range(1, 5)))
    assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, 4, 4, 100, 0)]
    failed = [e for e in evs if e["command_id"] == "b" and e["event"] == "failed"]
    assert len(failed) == 1 and "no ACK sent: not executed" in failed[0]["reason"]
    assert [e["seq_bit"] for e in evs if e["command_id"] == "c" and e["event"] == "sent"] == [0]


def test_a_command_past_its_expiry_is_failed_not_sent_late():
    """expires_ns: no attempt starts after it. B's first attempt gets no ACK; its retry would start after B's
    expiry, so B fails, not executed, and C gets the seq B had. And a command whose robot is out of sight until
    after its expiry (a tile host that died) is never sent: the planner made it from poses of its own time."""
    first = closed_loop(ABC, n_cam=300, see=checksum_blind("b", range(1, 5)))[0]
    sent_b = next(e for e in first if e["command_id"] == "b" and e["event"] == "sent")
    abc = [(0, cmd(2, 2, 100, "a")), (0, {**cmd(-3, 3, 200, "b"), "expires_ns": sent_b["stamp_ns"]}),
           (0, cmd(4, 4, 100, "c"))]
    evs, fev, _, _ = closed_loop(abc, n_cam=300, see=checksum_blind("b", range(1, 5)))
    assert [e["attempt"] for e in evs if e["command_id"] == "b" and e["event"] == "sent"] == [1]
    assert outcome(evs, "b") == ("failed", 1)
    failed = [e for e in evs if e["command_id"] == "b" and e["event"] == "failed"]
    assert "expired after 1 attempt(s), no ACK sent: not executed" in failed[0]["reason"]
    assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, 4, 4, 100, 0)]
    assert outcome(evs, "c") == ("acked", 1)

    c = core(lockstep=False)
    c.step(COMMANDS, {"stamp_ns": 0, "tick_stamp_ns": None, "commands": [
        {**cmd(2, 2, 300, "late"), "robot": 3, "layout": None, "expires_ns": CAM_NS[30]},
        {**cmd(2, 2, 300, "kept"), "robot": 4, "layout": None}]})
    outs = []
    for m in range(120):          # robot 3 out of sight for two seconds, robot 4 in sight throughout
        outs += c.step(DETECTIONS, det(CAM_NS[m], {4: "green", **({3: "green"} if m >= 60 else {})}))
    assert [e["reason"] for e in events(outs, "failed") if e["command_id"] == "late"] == ["expired before it was sent"]
    assert not [e for e in events(outs, "sent") if e["robot"] == 3]
    assert [e for e in events(outs, "sent") if e["robot"] == 4]


def test_ambiguous_failure_resolved_when_the_robot_had_executed_it():
    """B executed on attempt 1, every yellow of attempts 1-4 missed: after max_attempts the robot may or may
    not hold B's seq, so neither seq is safe for C. B is sent again (same seq) until a yellow: a repeat, not
    driven; acked; then C with the other seq runs."""
    evs, fev, _, _ = closed_loop(ABC, n_cam=400, see=blind(during("b", range(1, 5)), "yellow"))
    assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, -3, 3, 200, 0), (0, 4, 4, 100, 1)]
    assert len(ran(fev, "repeat")) == 4 and outcome(evs, "b") == ("acked", 5)
    unconfirmed = [e for e in evs if e["command_id"] == "b" and e["event"] == "retried" and e["attempt"] == 4]
    assert "unconfirmed" in unconfirmed[0]["reason"]


def test_ambiguous_failure_resolved_when_the_robot_had_not_executed_it():
    """The robot missed B's ACK on attempt 1; on attempts 2-4 the camera missed the checksum colour (no ACK):
    ambiguous to the base station, though the robot never ran B. The resolving try runs B, once."""
    both = checksum_blind("b", range(2, 5))
    evs, fev, _, _ = closed_loop(ABC, n_cam=400, see=both, ack_lost=during("b", [1]))
    assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, -3, 3, 200, 0), (0, 4, 4, 100, 1)]
    assert ran(fev, "repeat") == [] and outcome(evs, "b") == ("acked", 5)


def test_unresolved_command_fails_as_unconfirmed_and_the_next_is_synced():
    """Past resolve_attempts B fails as unconfirmed (it ran once at most); the robot's seq is then unknown, so C
    waits for a sync (a stop with seq 0: a repeat if the robot holds 0, else a stop of an idle robot)."""
    c = core(lockstep=False, protocol={"resolve_attempts": 1})
    evs, fev, _, _ = closed_loop(ABC, n_cam=500, see=blind(during("b"), "yellow"), c=c)
    assert outcome(evs, "b") == ("failed", 5)
    assert "unconfirmed" in [e for e in evs if e["event"] == "failed"][0]["reason"]
    assert [e["command_id"] for e in evs if e["event"] == "sent" and e["sync"]] == ["sync:0:1", "sync:0:2"]
    assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, -3, 3, 200, 0), (0, 4, 4, 100, 1)]
    assert ran(fev, "repeat")[-1] == (0, 0, 0, 100, 0)      # the robot held B's seq 0: the sync was a repeat
    assert outcome(evs, "c") == ("acked", 1)
    # the same, but the robot never got B's ACK: it still holds A's seq 1, so the sync runs (a stop), B never
    c = core(lockstep=False, protocol={"resolve_attempts": 1})
    evs, fev, _, _ = closed_loop(ABC, n_cam=500, ack_lost=during("b"), c=c)
    assert outcome(evs, "b") == ("failed", 5) and outcome(evs, "c") == ("acked", 1)
    assert ran(fev) == [(0, 0, 0, 100, 0), (0, 2, 2, 100, 1), (0, 0, 0, 100, 0), (0, 4, 4, 100, 1)]


def test_a_restarted_base_station_syncs_before_its_first_command():
    """A new base station (a restarted protocol service) does not know what the robots hold: it syncs first,
    whichever seq the robot holds, and its first command is neither suppressed nor run twice."""
    for before in (ABC[:1], ABC[:2]):                     # the robot holds seq 1, or seq 0
        _, fev1, _, fws = closed_loop(before, n_cam=150)
        evs, fev, _, _ = closed_loop([(0, cmd(-1, -1, 300, "d"))], n_cam=150, fws=fws)
        assert outcome(evs, "d") == ("acked", 1)
        assert [k[1:4] for k in ran(fev)][-1] == (-1, -1, 300) and ran(fev).count(ran(fev)[-1]) == 1


@pytest.mark.parametrize("layout", ["motion8", "wheels11", "motion8crc"])
def test_exactly_once_in_both_layouts_when_yellows_are_missed_at_random(layout):
    """Half of all yellow camera frames missed (a seeded draw), 3 robots, 8 commands each: every command runs
    exactly once, none is lost."""
    rng = random.Random(5)
    cms = [(r, cmd(v, v if layout != "wheels11" else -v // 2, 100 * (1 + (i + r) % 3), f"{r}-{i}"))
           for i in range(8) for r in range(3) for v in [(i % 7) + 1]]
    evs, fev, _, _ = closed_loop(cms, n_cam=1500, clock_errors=(0.0, 0.03, -0.03), layout=layout,
                                 see=lambda link, col: None if col == "yellow" and rng.random() < 0.5 else col)
    assert all(outcome(evs, c["request_id"])[0] == "acked" for _, c in cms), [e for e in evs if e["event"] == "failed"]
    got = sorted(k[:4] for k in ran(fev) if k[1:4] != (0, 0, 100))
    assert got == sorted((r, c["left"], c["right"], c["duration_ms"]) for r, c in cms)
    assert ran(fev, "repeat")            # the camera's misses made the robot confirm repeats


def test_a_tag_gets_packets_only_once_seen_steadily():
    """[protocol] confirm_sightings = 3: a tag seen in one frame, or jumping about (a false tag that reads as the
    id of a robot elsewhere), gets no packet; seen in three consecutive frames at one place, it does."""
    c = core(lockstep=False, protocol={"confirm_sightings": 3})
    c.step(COMMANDS, cmd_msg(4, 1, 1, 100))

    def at(m, x):
        return {"stamp_ns": CAM_NS[m], "frame_stamp_ns": CAM_NS[m],
                "markers": [{"id": 4, "centre": [x, 50.0], "corners": [[x - 10, 40], [x + 10, 40], [x + 10, 60],
                                                                        [x - 10, 60]], "led": None}]}
    outs = []
    for m, x in enumerate([100.0, 300.0, 100.0, 300.0, 100.0]):     # jumps a frame: never steady
        outs += c.step(DETECTIONS, at(m, x))
    assert events(outs, "sent") == []
    for m in range(5, 8):                                           # steady, moving a little
        outs += c.step(DETECTIONS, at(m, 100.0 + 3 * m))
    assert len(events(outs, "sent")) == 1


# ---------------------------------------------------------------- real time on a loaded machine
def test_real_time_plans_after_the_projector_present_frame_however_old_the_detections():
    """Detections 10 s behind the projector (a loaded machine): new bits start at the latest frame the projector
    showed + projector_margin_frames, not at the old camera frame's (every such entry reached the projector late),
    and not a lead later again: the lead is for the camera's horizon, the present frame has it behind it already."""
    for lead, margin in ((3, 3), (7, 3), (3, 5)):
        c = core(lockstep=False, protocol={"lead_frames": lead, "projector_margin_frames": margin})
        c.step("swarm/project/frame", {"stamp_ns": 0, "frame_index": 600})
        c.step(COMMANDS, cmd_msg(1, 2, 2, 300, "x"))
        outs = c.step(DETECTIONS, det(CAM_NS[3], {1: "green"}))
        [entry] = [e for t, m in outs if t == SCHEDULE for e in m["entries"]]
        assert entry["first_frame"] == 600 + margin, (lead, margin, entry)
    # detections fresh, a long lead (a start-up that measured detect slow): the present frame still rules
    c = core(lockstep=False, protocol={"lead_frames": 36})
    c.step("swarm/project/frame", {"stamp_ns": 0, "frame_index": T.frame_of(CAM_NS[3]) + 1})
    c.step(COMMANDS, cmd_msg(1, 2, 2, 300, "x"))
    [entry] = [e for t, m in c.step(DETECTIONS, det(CAM_NS[3], {1: "green"})) if t == SCHEDULE for e in m["entries"]]
    assert entry["first_frame"] == T.frame_of(CAM_NS[3]) + 1 + PROTOCOL_DEFAULTS["projector_margin_frames"]
    assert core(lockstep=False, protocol={"round_trip_s": 0.1}).frame_time(10**9) == 9 * 10**8
    assert core(lockstep=True, protocol={"round_trip_s": 0.1}).frame_time(10**9) == 10**9   # lockstep: frame time


def test_real_time_plans_a_frame_sooner_when_the_clock_says_the_schedule_is_in_time():
    """Following the screen (projector_clock presented), the shell hands the core the wall clock before each
    detections and commands message. Early in a refresh (the last frame went on screen 2 ms ago) a schedule made
    now reaches the projector before it makes the frame after the present one: bits start at the present frame +
    the margin - 1; late in it (12 ms), at the present frame + the margin, as with no reading at all."""
    from services.protocol.core import CLOCK, LEDS, PROJECTED, REACH_NS
    margin = PROTOCOL_DEFAULTS["projector_margin_frames"]
    P = 10 * 10**9

    def first_frame(now_after_ns, clock="presented"):
        c = ProtocolCore({"projector": {"refresh_hz": 60.0}, "camera": {"fps": 30.0}, "link": {}, "protocol": {},
                          "lockstep": False, "projector_clock": clock})
        c.step(PROJECTED, {"stamp_ns": T.frame_start_ns(600), "frame_index": 600, "presented_ns": P})
        c.step(COMMANDS, cmd_msg(1, 2, 2, 300, "x"))
        if now_after_ns is not None:
            assert c.clock == (CLOCK, (DETECTIONS, COMMANDS, LEDS))
            c.step(CLOCK, {"now_ns": P + now_after_ns})
        [entry] = [e for t, m in c.step(DETECTIONS, det(CAM_NS[3], {1: "green"})) if t == SCHEDULE
                   for e in m["entries"]]
        return entry["first_frame"] - 600

    sooner = (margin - 1) * 10**9 // 60 - REACH_NS          # the latest reading still in time for the frame before
    assert first_frame(2_000_000) == margin - 1
    assert first_frame(sooner) == margin - 1
    assert first_frame(sooner + 1_000_000) == margin
    assert first_frame(12_000_000) == margin
    assert first_frame(None) == margin
    # the present frame 100 ms old (the protocol behind its inputs): where the projector is now, not in its past
    assert first_frame(100_000_000) == -(-(100_000_000 + REACH_NS) * 60 // 10**9)
    assert core(lockstep=True).clock is None and core(lockstep=False).clock is None      # frame time: no clock


def test_the_margin_widens_when_the_projector_counts_a_late_entry_and_narrows_when_calm():
    """The projector's frames count the entries that came after their first frame was made: each new one widens
    the margin by a frame (to projector_margin_max_frames), 10 s without one narrows it (to projector_margin_frames)."""
    from services.protocol.core import MARGIN_CALM_FRAMES
    c = core(lockstep=False, protocol={"projector_margin_frames": 3, "projector_margin_max_frames": 5})

    n = iter(range(1, 100))

    def first_frame_at(k, late):      # where new bits would start: the schedule's horizon
        c.step("swarm/project/frame", {"stamp_ns": 0, "frame_index": k, "late_entries": late})
        [sched] = [m for t, m in c.step(DETECTIONS, det(CAM_NS[next(n)], {1: "green"})) if t == SCHEDULE]
        return sched["horizon_frame"] - k

    assert first_frame_at(600, 0) == 3
    assert first_frame_at(601, 1) == 4          # an entry came late: a frame wider
    assert first_frame_at(602, 3) == 5          # two more: wider again, at most 5
    assert first_frame_at(603, 4) == 5
    assert first_frame_at(603 + MARGIN_CALM_FRAMES - 1, 4) == 5
    assert first_frame_at(603 + MARGIN_CALM_FRAMES, 4) == 4      # calm for 10 s: a frame narrower
    assert first_frame_at(603 + 3 * MARGIN_CALM_FRAMES, 4) == 3  # ... never below the configured one
    assert first_frame_at(603 + 5 * MARGIN_CALM_FRAMES, 4) == 3


def real_time_packet(c):
    """Robot 1 sent a packet by a real-time core: (the camera frame m it was planned on, the packet's entry, the
    time its last slot ends)."""
    c.step(COMMANDS, cmd_msg(1, 2, 2, 300, "x"))
    outs, m = [], 0
    while not [e for t, x in outs if t == SCHEDULE for e in x["entries"]]:
        outs = c.step(DETECTIONS, det(CAM_NS[m], {1: "green"}))
        m += 1
    [packet] = [e for t, x in outs if t == SCHEDULE for e in x["entries"]]
    return m, packet, T.frame_start_ns(packet["first_frame"] + len(packet["bits"]))


def test_checksum_window_waits_for_camera_frames_that_were_dropped():
    """Real time drops camera frames: the first frame after the packet may come after the 3-frame window. While the
    robot still shows its colour (and an ACK can still reach it) that frame counts: the colour is acked."""
    c = core(lockstep=False)
    m, packet, end = real_time_packet(c)
    late = next(k for k in range(m, 2000) if CAM_NS[k] >= end + 3 * T.camera_period_ns + 10**7)
    colour = frame_colour(packet["bits"])
    outs = c.step(DETECTIONS, det(CAM_NS[late], {1: colour}))
    assert [e["kind"] for t, x in outs if t == SCHEDULE for e in x["entries"]] == ["ack"], events(outs)
    assert not events(outs, "retried")


def test_the_checksum_colour_in_detects_leds_message_sends_the_ack_before_the_frames_detections():
    """Real time: detect's LEDs message of a camera frame (each tracked tag's LED, read before its tags) comes
    before that frame's detections. The checksum colour expected in it sends the ACK then; the detections of the
    same frame then change nothing (one ACK). A colour that is not the one expected there fails nothing: the
    frame's detections judge it, as ever."""
    from services.protocol.core import LEDS, PROJECTED

    def sent():
        c = core(lockstep=False)
        c.step(PROJECTED, {"stamp_ns": 0, "frame_index": 0})
        m, packet, end = real_time_packet(c)
        return c, next(k for k in range(m, 2000) if CAM_NS[k] >= end + 10**7), frame_colour(packet["bits"])

    def acks(outs):
        return [e for t, x in outs if t == SCHEDULE for e in x["entries"] if e["kind"] == "ack"]

    c, k, colour = sent()
    outs = c.step(LEDS, {"stamp_ns": CAM_NS[k], "frame_index": k, "leds": [{"id": 1, "colour": colour,
                                                                           "confidence": 0.9}]})
    assert len(acks(outs)) == 1 and [e["reason"] for e in events(outs, "checksum")] == \
        [f"match: ACK at frame {acks(outs)[0]['first_frame']}"]
    later = c.step(DETECTIONS, det(CAM_NS[k], {1: colour}))
    assert acks(later) == [] and events(later, "checksum") == [] and not events(later, "failed")

    other = next(n for n in ("red", "green", "blue", "magenta", "cyan", "white") if n != colour)
    c, k, colour = sent()
    for guess, conf in ((other, 0.9), (colour, 0.1)):          # not the colour expected; not sure of it
        outs = c.step(LEDS, {"stamp_ns": CAM_NS[k], "frame_index": k,
                             "leds": [{"id": 1, "colour": guess, "confidence": conf}]})
        assert outs == []
    assert len(acks(c.step(DETECTIONS, det(CAM_NS[k], {1: colour})))) == 1    # the detections ack it
    assert core(lockstep=True).step(LEDS, {"stamp_ns": 1, "frame_index": 0, "leds": []}) == []
