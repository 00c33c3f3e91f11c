"""Link 2's setpoint streams in the protocol core (services/protocol/stream.py), alone and closed through the robot's
receiver model (services/arena/firmware.py, the streamed build): frames back to back, a new setpoint a new counter,
the stream ends with the requests, crowded or unseen robots get none, a command waits for the frame in flight."""
from swarmlight import link
from services.arena.firmware import Firmware
from services.protocol.core import COMMANDS, DETECTIONS, LINK, SCHEDULE, STATUS, ProtocolCore
from services.protocol.link_state import SYNC_COMMAND, SYNC_SEQ

T = link.LinkTiming()
CAM_NS = [-(-m * 10**9 // 30) for m in range(4000)]


def core():
    return ProtocolCore({"projector": {"refresh_hz": 60.0}, "camera": {"fps": 30.0}, "link": {}, "protocol": {},
                         "lockstep": False})


def det(stamp, robots, corners=None):
    """robots: {id: colour}; corners: {id: (x, y)} tag centres (30 px tags), default far apart."""
    ms = []
    for r, c in robots.items():
        x, y = (corners or {}).get(r, (100 + 200 * r, 100))
        ms.append({"id": r, "led": {"colour": c or "off", "confidence": 1.0}, "centre": [x, y],
                   "corners": [[x - 15, y - 15], [x + 15, y - 15], [x + 15, y + 15], [x - 15, y + 15]],
                   "spot": {"outline": [[x - 10, y - 10], [x + 10, y - 10], [x + 10, y + 10], [x - 10, y + 10]]}})
    return {"stamp_ns": stamp, "frame_stamp_ns": stamp, "markers": ms}


def ask(c, stamp, setpoints):
    return c.step(COMMANDS, {"stamp_ns": stamp, "tick_stamp_ns": None, "commands": [],
                             "setpoints": [{"robot": r, "left": lr[0], "right": lr[1], "hold_ms": 1000}
                                           for r, lr in setpoints.items()]})


def entries(outs, kind="setpoint"):
    return [e for t, m in outs if t == SCHEDULE for e in m["entries"] if e["kind"] == kind]


def events(outs, kind=None):
    return [m for t, m in outs if t == LINK and (kind is None or m["event"] == kind)]


def test_frames_follow_each_other_with_no_gap_while_asked_and_stop_after_the_hold():
    c, outs = core(), []
    running = link.setpoint_colour(0)          # the robot shows the setpoint it runs
    for m in range(1, 240):                    # 8 s; asked for during the first 3 s only
        if m <= 90:
            outs += ask(c, CAM_NS[m], {0: (5, 5)})
        outs += c.step(DETECTIONS, det(CAM_NS[m], {0: running}))
    es = entries(outs)
    assert len(es) >= 8
    for a, b in zip(es, es[1:]):
        assert b["first_frame"] == a["first_frame"] + len(a["bits"])      # back to back: no dark slot
        assert a["bits"] == link.encode_setpoint(link.Setpoint(5, 5, 1000, 0))
    last_ask_frame = T.frame_of(CAM_NS[90])
    assert es[-1]["first_frame"] <= last_ask_frame + 60 + 2 * 26           # the hold (1 s) after the last request
    assert len(events(outs, "queued")) == 1                                 # asked again: the same setpoint
    status = [m for t, m in outs if t == STATUS][-1]["robots"][0]
    assert status["link_state"] == "idle" and status["setpoint"]["frames_sent"] == len(es)


def test_a_robot_that_stops_showing_its_setpoint_gets_a_dark_gap_to_lock_on_by():
    """Its LED shows a status colour (it stopped) or the frames' setpoints go unshown twice: the next frame starts
    after more dark than link.IDLE_SLOTS at the worst clock error, so it is due for a robot that lost the stream."""
    c, outs = core(), []
    for m in range(1, 200):
        outs += ask(c, CAM_NS[m], {0: (5, 5)})
        lost = 60 <= m < 80                    # longer than a frame: its end is judged
        outs += c.step(DETECTIONS, det(CAM_NS[m], {0: "green" if lost or m < 3 else link.setpoint_colour(0)}))
    es = entries(outs)
    gaps = [b["first_frame"] - (a["first_frame"] + len(a["bits"])) for a, b in zip(es, es[1:])]
    assert c.streams[0].resyncs == sum(g > 0 for g in gaps) >= 1
    assert all(g == 0 or g >= link.IDLE_SLOTS * (1 + T.clock_tolerance) for g in gaps)
    assert gaps[-3:] == [0, 0, 0]                 # shown again: back to back


def test_a_new_setpoint_is_the_next_counter_and_out_of_range_is_refused():
    c = core()
    q1 = events(ask(c, 0, {2: (3, -3)}), "queued")
    q2 = events(ask(c, 1, {2: (3, -3)}), "queued")
    q3 = events(ask(c, 2, {2: (4, -3)}), "queued")
    bad = events(ask(c, 3, {2: (link.SETPOINT_MAX + 1, 0)}), "failed")
    assert q1[0]["setpoint"]["counter"] == 0 and q2 == [] and q3[0]["setpoint"]["counter"] == 1
    assert bad and "out of range" in bad[0]["reason"]
    torn = events(c.step(COMMANDS, {"stamp_ns": 4, "tick_stamp_ns": None, "commands": [],
                                    "setpoints": [{"robot": 2, "left": 3}]}), "failed")
    assert torn and "no 'right'" in torn[0]["reason"]
    assert c.streams[2].want == link.Setpoint(4, -3, 1000, 1)               # the refused one changed nothing


def test_no_frame_to_a_robot_unseen_or_whose_spot_lights_another_robot():
    c, outs = core(), []
    for m in range(1, 60):
        outs += ask(c, CAM_NS[m], {0: (5, 5), 1: (5, 5), 7: (2, 2)})
        outs += c.step(DETECTIONS, det(CAM_NS[m], {0: "green", 1: "green"}, {0: (100, 100), 1: (112, 100)}))
    assert entries(outs) == []                    # 0 and 1 crowd each other; 7 is not seen


def test_a_command_waits_for_the_frame_in_flight_and_the_stream_resumes_after_it():
    c, outs = core(), []
    for m in range(1, 400):
        outs += ask(c, CAM_NS[m], {0: (5, 5)})
        if m == 20:
            outs += c.step(COMMANDS, {"stamp_ns": CAM_NS[m], "tick_stamp_ns": None, "commands": [
                {"robot": 0, "left": 2, "right": 2, "duration_ms": 300, "layout": None, "request_id": "c"}]})
        outs += c.step(DETECTIONS, det(CAM_NS[m], {0: "green"}))
    frames = sorted(entries(outs) + entries(outs, "packet"), key=lambda e: e["first_frame"])
    for a, b in zip(frames, frames[1:]):
        assert b["first_frame"] >= a["first_frame"] + len(a["bits"])        # never two frames at once
    kinds = [e["kind"] for e in frames]
    assert "packet" in kinds and kinds[-1] == "setpoint"
    first_packet = kinds.index("packet")
    assert kinds[0] == "setpoint" and first_packet > 0


def test_closed_through_the_robots_receiver_every_setpoint_runs_and_nothing_else():
    """The protocol's frames, as the projector would light them, into the streamed firmware model at clock
    errors -5..+5 %; its LED fed back to the protocol as the camera's colour: each robot runs every setpoint asked
    (each new one within a frame or two), at least 2 frames a second, and no setpoint it was not sent."""
    c = core()
    fws = {r: Firmware(r, T, layout="setpoint", clock_error=e, phase_s=0.0041 * r)
           for r, e in enumerate((-0.05, 0.0, 0.05))}
    bits: dict[int, dict[int, int]] = {r: {} for r in fws}
    start = T.frame_of(max(fw.k * fw.poll for fw in fws.values()) * 1e9) + 2
    m0 = next(m for m in range(len(CAM_NS)) if T.frame_of(CAM_NS[m]) >= start)
    asked: dict[int, set] = {r: set() for r in fws}
    ran: dict[int, list] = {r: [] for r in fws}
    confirmed: list = []
    n = 30 * 20                                                   # 20 s
    for m in range(m0, m0 + n):
        s = CAM_NS[m]
        want = {r: ((m // 45 + r) % 9 - 4, 4 - (m // 45) % 9) for r in fws}   # a new setpoint every 1.5 s
        for t, msg in ask(c, s, want):
            if t == LINK and msg["event"] == "queued":
                asked[msg["robot"]].add(tuple(msg["setpoint"].values()))
        o = c.step(DETECTIONS, det(s, {r: fw.led(s) for r, fw in fws.items()}))
        confirmed += [(e["robot"], tuple(e["setpoint"].values())) for e in events(o, "confirmed")]
        for e in entries(o):
            for i, b in enumerate(e["bits"]):
                bits[e["robot"]][e["first_frame"] + i] = b
        for r, fw in fws.items():
            while fw.next_wake_ns() < CAM_NS[m + 1]:
                tw = fw.next_wake_ns()
                for x in fw.wake(tw, bits[r].get(T.frame_of(tw), 0)) or []:
                    if x["kind"] == "setpoint":
                        ran[r].append(tuple(x["command"].values()))
    for r in fws:
        assert set(ran[r]) <= asked[r], f"robot {r} ran a setpoint it was not sent"
        assert len(ran[r]) >= 2 * 20 * 0.95, f"robot {r}: {len(ran[r])} setpoints in 20 s"
        assert len(set(ran[r])) >= len(asked[r]) - 1                 # every one asked ran (the last may be in flight)
        # the camera saw each run: the protocol confirmed every setpoint but the last, from the LED's colour
        assert {sp for rr, sp in confirmed if rr == r} >= set(ran[r][:-1]) - {ran[r][-1]}


def test_a_stream_that_pauses_resumes_after_no_gap_or_a_whole_one():
    """Frames follow each other with no gap, or after a dark gap the robot locks on by; never a short gap (the frame
    after it would not be due: the robot would throw it away)."""
    c, outs = core(), []
    for m in range(1, 300):
        outs += ask(c, CAM_NS[m], {0: (5, 5)})
        crowded = m % 40 < 3                                   # now and then another robot's spot is near
        where = {0: (100, 100), 1: (112, 100)} if crowded else {0: (100, 100), 1: (400, 100)}
        outs += c.step(DETECTIONS, det(CAM_NS[m], {0: link.setpoint_colour(0), 1: "green"}, where))
    es = entries(outs)
    gaps = [b["first_frame"] - (a["first_frame"] + len(a["bits"])) for a, b in zip(es, es[1:])]
    assert any(g > 0 for g in gaps) and all(g == 0 or g >= c.streams[0].gap_frames for g in gaps), gaps


def run_dual(n_s, drop_packets_until_s, command_at_s=2.0, counter_for=None):
    """A robot served both ways ([link] layout = "setpoint+motion8crc"), closed through the dual receiver's model: a
    stream of setpoints, one command queued at command_at_s; the robot's panel misses every command packet lit
    before drop_packets_until_s (the spot off its panel: the ACKs and setpoints still reach it). counter_for: the
    setpoint colour the stream is brought to before the command (new setpoints until its counter shows it)."""
    c = ProtocolCore({"projector": {"refresh_hz": 60.0}, "camera": {"fps": 30.0},
                      "link": {"layout": "setpoint+motion8crc"}, "protocol": {}, "lockstep": False})
    fw = Firmware(0, T, layout="setpoint+motion8crc", clock_error=0.02, phase_s=0.003)
    bits: dict[int, int] = {}
    outs, fw_events = [], []
    m0 = next(m for m in range(len(CAM_NS)) if T.frame_of(CAM_NS[m]) >= T.frame_of(fw.k * fw.poll * 1e9) + 2)
    wheels = [(5, 5), (4, 6), (6, 4), (3, 3)]
    k = 0
    for m in range(m0, m0 + int(30 * n_s)):
        s = CAM_NS[m]
        st = c.streams.get(0)
        if counter_for is not None and st is not None and st.want is not None and s < command_at_s * 1e9:
            if link.setpoint_colour(st.want) != counter_for and m % 15 == 0:
                k += 1                              # a new setpoint: the next counter
        outs += ask(c, s, {0: wheels[k % 4]})
        if abs(s - command_at_s * 1e9) < 1e9 / 60:
            outs += c.step(COMMANDS, {"stamp_ns": s, "tick_stamp_ns": None, "commands": [
                {"robot": 0, "left": 4, "right": -4, "duration_ms": 500, "layout": None, "request_id": "turn"}]})
        o = c.step(DETECTIONS, det(s, {0: fw.led(s)}))
        outs += o
        for e in entries(o) + entries(o, "packet") + entries(o, "ack"):
            if e["kind"] == "packet" and T.frame_start_ns(e["first_frame"]) < drop_packets_until_s * 1e9:
                continue
            for i, b in enumerate(e["bits"]):
                bits[e["first_frame"] + i] = b
        while fw.next_wake_ns() < CAM_NS[m + 1]:
            tw = fw.next_wake_ns()
            fw_events += fw.wake(tw, bits.get(T.frame_of(tw), 0)) or []
    return c, outs, fw_events


def test_a_dual_robot_that_missed_a_command_gets_no_ack_on_its_setpoints_colour():
    """The command's checksum colour must not be the one the robot shows for its setpoint: a robot that missed the
    packet would show the expected colour and get the ACK for a frame it never decoded. The stream is brought to the
    colour of the exchange to come (the sync's, the robot's seq unknown); the core gives the setpoint the next counter
    and waits until the robot is seen showing it. Without that, the first attempt is 'acked' on the setpoint's
    colour (a checksum match, the ACK sent) though the robot's panel never saw the packet."""
    sync = link.expected_colour(SYNC_COMMAND, "motion8crc", SYNC_SEQ)
    c, outs, fw_events = run_dual(7.0, drop_packets_until_s=7.0, counter_for=sync)
    assert events(outs, "sent"), "the sync was never sent"
    matches = [e for e in events(outs, "checksum") if (e["reason"] or "").startswith("match")]
    assert matches == [], matches[:2]
    assert any(e["event"] == "queued" and "not the next command's checksum colour" in (e["reason"] or "")
               for e in events(outs))
    assert not any(e["kind"] in ("decoded", "executed") for e in fw_events)


def test_a_dual_robot_runs_the_stream_and_the_command_and_no_setpoint_frame_enters_an_exchange():
    """Delivered, the sync and the command are acked and executed once each over the running stream, the stream
    resumes after; no setpoint frame starts between a packet and its ACK (or, without one, its retry frame): a
    setpoint's header 1 in the ACK wait would be taken for the ACK."""
    c, outs, fw_events = run_dual(8.0, drop_packets_until_s=0.0)
    acked = [e for e in events(outs, "acked")]
    assert len(acked) == 2 and acked[1]["command_id"] == "turn"
    ran = [e for e in fw_events if e["kind"] == "executed"]
    assert len(ran) == 2 and ran[1]["command"] == {"left": 4, "right": -4, "duration_ms": 500}
    sps = entries(outs)
    t_turn = next(e["t_ns"] for e in ran if e["command"]["duration_ms"] == 500)
    assert sum(e["kind"] == "setpoint" and e["t_ns"] > t_turn for e in fw_events) >= 5   # the stream runs on after
    acks = {e["command_id"]: e["ack_frame"] for e in events(outs, "checksum") if "ack_frame" in e}
    for p in entries(outs, "packet"):
        limit = acks.get(p["command_id"], T.retry_frame(p["first_frame"], len(p["bits"])))
        inside = [s["first_frame"] for s in sps if p["first_frame"] <= s["first_frame"] <= limit]
        assert inside == [], (p["command_id"], inside)
