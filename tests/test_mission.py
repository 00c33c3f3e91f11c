"""The default mission: one batch per detections message, per-robot seeded commands, tags seen often enough."""
from services.mission.core import MissionCore
from swarmlight import link

PERIOD = 33_333_334


def det(i, ids):
    return {"stamp_ns": i * PERIOD, "markers": [{"id": r} for r in ids]}


def run(ids_at, n=200, **cfg):
    m = MissionCore({"mission": {"seed": 5, **cfg}, "link": {"layout": "motion8"}})
    out = []
    for i in range(n):
        (topic, batch), = m.step("swarm/detect/markers", det(i, ids_at(i)))
        assert topic == "swarm/app/command" and batch["tick_stamp_ns"] == i * PERIOD
        out += batch["commands"]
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
