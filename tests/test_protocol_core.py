"""Base station: per-robot link state, retries, ACKs, lockstep join, and the closed loop with the firmware."""
from swarmlight import colours, link
from services.arena.firmware import Firmware
from services.protocol.core import COMMANDS, DETECTIONS, LINK, SCHEDULE, STATUS, ProtocolCore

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
    c = core(lockstep=False)
    c.step(COMMANDS, cmd_msg(3, 2, 2, 300, "a"))
    outs = []
    for m in range(400):
        outs += c.step(DETECTIONS, det(CAM_NS[m], {3: "green"}))
    sent = events(outs, "sent")
    assert [e["attempt"] for e in sent] == [1, 2, 3, 4]
    assert [e["attempt"] for e in events(outs, "retried")] == [1, 2, 3]
    failed = events(outs, "failed")
    assert len(failed) == 1 and failed[0]["command_id"] == "a" and "4 attempts" in failed[0]["reason"]
    acks = [e for t, m in outs if t == SCHEDULE for e in m["entries"] if e["kind"] == "ack"]
    assert acks == []
    # no retry header before every robot has given up on the ACK
    packets = [e for t, m in outs if t == SCHEDULE for e in m["entries"]]
    for a, b in zip(packets, packets[1:]):
        assert b["first_frame"] >= T.retry_frame(a["first_frame"], 11)


def test_robot_showing_the_colour_gets_exactly_one_ack():
    c = core(lockstep=False)
    c.step(COMMANDS, cmd_msg(1, -5, -5, 700, "x"))
    outs, colour = [], None
    expected = colours.checksum_colour(link.data_bits(link.Command(-5, -5, 700)))
    acked_at = None
    for m in range(60):
        outs_m = c.step(DETECTIONS, det(CAM_NS[m], {1: colour}))
        outs += outs_m
        for t, msg in outs_m:
            for e in msg.get("entries", []) if t == SCHEDULE else []:
                if e["kind"] == "packet":
                    colour = expected
                if e["kind"] == "ack":
                    acked_at = e["first_frame"]
        if acked_at is not None and T.frame_of(CAM_NS[m]) > acked_at:
            colour = "yellow"
    acks = [e for t, m in outs if t == SCHEDULE for e in m["entries"] if e["kind"] == "ack"]
    assert len(acks) == 1 and acks[0]["bits"] == [1]
    assert len(events(outs, "acked")) == 1 and events(outs, "retried") == []


def test_wrong_colour_is_never_acked():
    c = core(lockstep=False)
    c.step(COMMANDS, cmd_msg(1, -5, -5, 700))
    expected = colours.checksum_colour(link.data_bits(link.Command(-5, -5, 700)))
    wrong = next(x for x in colours.CHECKSUM_PALETTE if x != expected)
    outs, shown = [], None            # the robot decodes every packet wrongly: after one, it shows `wrong`
    for m in range(60):
        step = c.step(DETECTIONS, det(CAM_NS[m], {1: shown}))
        outs += step
        if any(e["kind"] == "packet" for t, msg in step if t == SCHEDULE for e in msg["entries"]):
            shown = wrong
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
    assert [m for t, m in out_a if t == SCHEDULE][0]["entries"][0]["command_id"] == "j"
    assert core().step(DETECTIONS, d) == []          # held until its batch arrives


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


def test_rejected_command_says_why():
    c = core(lockstep=False)
    out = c.step(COMMANDS, cmd_msg(1, 3, 5, 200, "arc"))
    e = events(out, "failed")[0]
    assert e["command_id"] == "arc" and "wheels11" in e["reason"]


def closed_loop(commands, n_cam=120, clock_errors=(0.0,), drop_yellow=False, layout="motion8"):
    """Firmware and ProtocolCore wired directly: comparator = the scheduled bit of the frame; the LED colour
    is fed back as a detection every 1/30 s."""
    c = core(lockstep=False)
    fws = {r: Firmware(r, T, layout=layout, clock_error=e, phase_s=0.0037 * r, pulse_phase_s=0.7 * r)
           for r, e in enumerate(clock_errors)}
    bits = {r: {} for r in fws}
    fw_events = []
    for r, cm in commands:
        c.step(COMMANDS, {"stamp_ns": 0, "tick_stamp_ns": None, "commands": [{**cm, "robot": r}]})
    outs = []
    for m in range(n_cam):
        s = CAM_NS[m]
        seen = {}
        for r, fw in fws.items():
            colour = fw.led(s)
            seen[r] = None if (drop_yellow and colour == "yellow") else colour
        o = c.step(DETECTIONS, det(s, seen))
        outs += o
        for t, msg in o:
            for e in msg.get("entries", []) if t == SCHEDULE else []:
                assert T.frame_start_ns(e["first_frame"]) >= CAM_NS[m + 1]
                for i, b in enumerate(e["bits"]):
                    assert e["first_frame"] + i not in bits[e["robot"]]
                    bits[e["robot"]][e["first_frame"] + i] = b
        for r, fw in fws.items():
            while fw.next_wake_ns() < CAM_NS[m + 1]:
                tw = fw.next_wake_ns()
                fw_events += [{**x, "robot": r} for x in fw.wake(tw, bits[r].get(T.frame_of(tw), 0))]
    return outs, fw_events


def test_closed_loop_firmware_and_base_station():
    cms = [(r, {"left": l, "right": rr, "duration_ms": d}) for r, l, rr, d in
           [(0, 3, 3, 200), (1, -4, 4, 300), (2, 7, 7, 100), (0, -2, -2, 400), (1, 0, 0, 800), (2, 5, -5, 200)]]
    outs, fev = closed_loop(cms, n_cam=150, clock_errors=(0.0, 0.04, -0.04))
    acked = events(outs, "acked")
    assert len(acked) == 6 and events(outs, "failed") == [] and events(outs, "retried") == []
    executed = [(e["robot"], e["command"]) for e in fev if e["kind"] == "executed"]
    want = [(r, {"left": c["left"], "right": c["right"], "duration_ms": c["duration_ms"]}) for r, c in cms]
    assert sorted(executed, key=str) == sorted(want, key=str)
    assert [e["attempt"] for e in acked] == [1] * 6


def test_closed_loop_camera_missing_yellow_retries_then_fails():
    outs, fev = closed_loop([(0, {"left": 1, "right": 1, "duration_ms": 100})], n_cam=200, drop_yellow=True)
    assert len(events(outs, "failed")) == 1
    # each attempt was executed by the robot (it got the ACK); the camera only missed the yellow
    assert sum(e["kind"] == "executed" for e in fev) == T.max_attempts
