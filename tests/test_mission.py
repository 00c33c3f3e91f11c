"""The default mission: one batch per detections message, per-robot seeded commands, tags seen often enough."""
from services.mission.core import MissionCore
from swarmlight import colours, link

PERIOD = 33_333_334


def led(colour):
    return {"colour": colour, "confidence": 0.9}


def det(i, ids, leds=None):
    leds = leds or {}
    return {"stamp_ns": i * PERIOD, "markers": [{"id": r, **({"led": led(leds[r])} if r in leds else {})} for r in ids]}


def checksum(c):
    return colours.checksum_colour(link.data_bits(link.Command(c["left"], c["right"], c["duration_ms"])), 1)


def run(ids_at, n=200, confirm_after=9, stamps=None, yellow_first=False, layout="motion8", **cfg):
    """The mission over n camera frames; each robot shows its command's checksum colour from `confirm_after` - 3
    frames after each command and yellow (it confirmed) from `confirm_after` (None: never). yellow_first: a
    yellow (a sync's) right after each command, before its checksum colour."""
    m = MissionCore({"mission": {"seed": 5, **cfg}, "link": {"layout": layout}})
    out, last = [], {}
    for i in range(n):
        leds = {}
        for r, (k, c) in last.items():
            if confirm_after is None:
                continue
            if yellow_first and k < i <= k + 2:
                leds[r] = "yellow"
            elif k + confirm_after - 3 <= i < k + confirm_after:
                leds[r] = checksum(c)
            elif i >= k + confirm_after:
                leds[r] = "yellow"
        (topic, batch), = m.step("swarm/detect/markers", det(i, ids_at(i), leds))
        assert topic == "swarm/app/command" and batch["tick_stamp_ns"] == i * PERIOD
        out += batch["commands"]
        for c in batch["commands"]:
            last[c["robot"]] = (i, c)
            if stamps is not None:
                stamps.append((c["robot"], i))
    return out


def test_every_command_is_valid_motion8_and_varied():
    cmds = run(lambda i: [1, 2, 3])
    assert len(cmds) >= 9
    for c in cmds:
        link.encode(link.Command(c["left"], c["right"], c["duration_ms"]), "motion8")   # raises if not
    assert len({(c["left"], c["right"], c["duration_ms"]) for c in cmds}) > len(cmds) // 2


def test_a_robots_stream_does_not_depend_on_the_others():
    alone = [c for c in run(lambda i: [2]) if c["robot"] == 2]
    crowd = [c for c in run(lambda i: [1, 2, 3, 4]) if c["robot"] == 2]
    assert alone == crowd


def test_a_tag_seen_now_and_then_is_no_robot():
    cmds = run(lambda i: [1] + ([9] if i % 3 == 0 else []))
    assert {c["robot"] for c in cmds} == {1}


def test_follow_motion_off_saturates():
    slow = run(lambda i: [1], follow_motion=True)
    fast = run(lambda i: [1], follow_motion=False, exchange_s=0.2)
    assert len(fast) > 2 * len(slow)


def test_the_next_command_waits_for_the_robots_yellow_and_its_motion():
    """follow_motion: a robot's next command goes once it was seen confirming the last (yellow) and its motion
    is over, however long the link took; never confirmed, after confirm_timeout_s."""
    for after, sync in ((5, False), (25, False), (25, True)):   # lockstep, a slow real camera, a sync's yellow first
        stamps: list = []
        cmds = run(lambda i: [1], n=400, confirm_after=after, stamps=stamps, yellow_first=sync)
        for (r, k), (r2, k2), c in zip(stamps, stamps[1:], cmds):
            gap = (k2 - k) * PERIOD - (after * PERIOD + c["duration_ms"] * 1_000_000 + 150_000_000)
            assert 0 <= gap < PERIOD, (after, k, k2, c)
    stamps = []
    run(lambda i: [1], n=400, confirm_after=None, stamps=stamps, confirm_timeout_s=2.0)
    assert [k for _, k in stamps][:1] and all(k2 - k >= 2.0 * 1e9 / PERIOD
                                              for (_, k), (_, k2) in zip(stamps, stamps[1:]))


def test_with_a_crc_layout_the_next_command_goes_while_the_robot_still_drives():
    """motion8crc: a frame lit on a moving panel fails its CRC rather than pass wrong, so the next command is sent
    an exchange before the motion ends (21 slots + the ACK at 60 Hz and two camera frames: 0.433 s), never before
    the yellow; the paper's parity layout waits for the motion's end."""
    stamps: list = []
    cmds = run(lambda i: [1], n=400, confirm_after=5, stamps=stamps, layout="motion8crc")
    lead_ns = round((link.LAYOUTS["motion8crc"].slots / 60 + 2 / 30) * 1e9)     # 21 + the ACK (header 1 1 0)
    for (r, k), (r2, k2), c in zip(stamps, stamps[1:], cmds):
        want = 5 * PERIOD + max(0, c["duration_ms"] * 1_000_000 - lead_ns)
        assert 0 <= (k2 - k) * PERIOD - want < PERIOD, (k, k2, c)
    assert any(c["duration_ms"] * 1_000_000 > lead_ns for c in cmds)      # some did overlap their motion
