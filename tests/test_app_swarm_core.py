"""The Swarm's pure core (swarmlight/app/swarm_core.py): the bookkeeping of drives and goals over bus messages
and given times, with no bus, clock or thread: each request's future ends with what its messages say."""
from __future__ import annotations

from concurrent.futures import Future

import pytest

from swarmlight.app import control
from swarmlight.app.errors import BusGone, CommandRejected, GoalUnreachable, LinkFailed, NoArenaFrame, RobotNotSeen
from swarmlight.app.swarm_core import Acked, SwarmCore, settle

S = 1_000_000_000


def seen(core: SwarmCore, stamp_ns: int, *ids: int) -> None:
    commands, setpoints, done = core.on_detections({"stamp_ns": stamp_ns,
                                                    "markers": [{"id": i, "corners": []} for i in ids]})
    assert commands == [] and setpoints == [] and done == []          # no arena frame yet: nothing planned


def future() -> Future:
    f: Future = Future()
    f.set_running_or_notify_cancel()
    return f


def test_a_drive_ends_with_its_link_outcome_and_a_robot_not_seen_is_named():
    core = SwarmCore("app-1", "motion8")
    seen(core, 5 * S, 1, 2)
    with pytest.raises(RobotNotSeen, match="robot 3 is not seen; the robots seen are 1, 2"):
        core.drive(future(), 3, 2, 2, 300, "motion8", deadline=10.0)
    a, b, c = future(), future(), future()
    ca = core.drive(a, 1, 2, 2, 300, "motion8", deadline=10.0)
    cb = core.drive(b, 2, -3, 3, 400, "wheels11", deadline=10.0)
    cc = core.drive(c, 1, 1, 1, 100, "motion8", deadline=10.0)
    assert (ca["robot"], ca["left"], ca["right"], ca["duration_ms"], ca["layout"]) == (1, 2, 2, 300, "motion8")
    assert len({ca["request_id"], cb["request_id"], cc["request_id"]}) == 3
    assert all(x["request_id"].startswith("app-1-drive-") for x in (ca, cb, cc))
    assert core.on_link({"command_id": ca["request_id"], "event": "sent", "robot": 1, "stamp_ns": 6 * S}) == []
    settle(core.on_link({"command_id": ca["request_id"], "event": "acked", "robot": 1, "attempt": 2,
                         "stamp_ns": 6 * S}))
    assert a.result(0) == Acked(1, ca["request_id"], 2, 6 * S)
    settle(core.on_link({"command_id": cb["request_id"], "event": "failed", "robot": 2, "stamp_ns": 6 * S,
                         "reason": "rejected: a speed out of range"}))
    with pytest.raises(CommandRejected, match="robot 2: rejected"):
        b.result(0)
    # the third has no outcome by its deadline; the same outcome again changes nothing
    assert core.expire(9.0, 15) == []
    settle(core.expire(10.5, 15))
    with pytest.raises(LinkFailed, match="robot 1: no outcome from the link within 15 s"):
        c.result(0)
    assert core.on_link({"command_id": cc["request_id"], "event": "acked", "robot": 1, "stamp_ns": 7 * S}) == []


def test_statuses_change_once_and_every_pending_request_fails_with_the_error_given():
    core = SwarmCore("app-1", "motion8")
    msg = {"robots": [{"robot": 1, "status": "idle"}, {"robot": 2, "stale": True}, {"robot": 3}]}
    assert core.on_status(msg) == [(1, "idle"), (2, "stale"), (3, "unknown")]
    assert core.on_status(msg) == []
    seen(core, 2 * S, 1)
    assert core.recent(1) and not core.recent(2)
    seen(core, 4 * S)
    assert not core.recent(1)                     # last seen 2 s before the latest detections
    with pytest.raises(RobotNotSeen, match=r"last seen 2\.0 s ago"):
        core.check_seen(1)
    seen(core, 5 * S, 1)
    pending = [future(), future()]
    for f in pending:
        core.drive(f, 1, 1, 1, 100, "motion8", deadline=100.0)
    settle(core.fail_all(BusGone("the bus went away")))
    for f in pending:
        with pytest.raises(BusGone, match="the bus went away"):
            f.result(0)
    assert core.expire(1e9, 15) == []             # nothing left to expire


def test_goals_need_an_arena_frame_seen_robots_and_no_goal_already():
    core = SwarmCore("app-1", "motion8")
    seen(core, S, 1, 2)
    with pytest.raises(NoArenaFrame):
        core.formation(future(), {1: (0.5, 0.5)}, 0.02, 60, None, "goto")
    core.planner = control.GoalSet(control.Plant(floor=(0.0, 0.0, 1.0, 1.0)))
    with pytest.raises(RobotNotSeen):
        core.formation(future(), {4: (0.5, 0.5)}, 0.02, 60, None, "goto")
    first = future()
    assert core.formation(first, {1: (0.5, 0.5)}, 0.02, 60, None, "goto") == []
    assert core.planner.has_goal(1) and not first.done()
    with pytest.raises(GoalUnreachable, match="robot 1 has a goal already"):
        core.formation(future(), {1: (0.3, 0.3)}, 0.02, 60, None, "goto")
    # a goal off the floor ends at once, its whole request with it
    off = future()
    settle(core.formation(off, {2: (5.0, 0.5)}, 0.02, 60, None, "formation"))
    with pytest.raises(GoalUnreachable, match="outside the arena"):
        off.result(0)
    assert not core.planner.has_goal(2)
