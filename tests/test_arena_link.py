"""The arena with the robots' firmware: a packet drawn as projector frames on a robot's panel is decoded
by that robot, the ACK makes it drive, and nothing reaches the robots it was not drawn for."""
from __future__ import annotations

import math

import pytest

from services.arena.core import FRAME_TOPIC, TRUTH_TOPIC, ArenaCore
from swarmlight import config as configmod
from swarmlight import link


def make(*sets: str) -> ArenaCore:
    return ArenaCore(configmod.load(sets=list(sets)))


class Projector:
    """Feeds the arena one projector frame per refresh, spots exactly on the panels (true geometry)."""

    def __init__(self, core: ArenaCore):
        self.core = core
        self.k = 0
        self.truths: list[dict] = [m for t, m in core.initial() if t == TRUTH_TOPIC]

    def show(self, levels: dict[int, int]) -> None:
        core = self.core
        spots = [{"robot": r, "level": lv, "outline": core.panel_outline_px(r).tolist()} for r, lv in levels.items()]
        msg = {"frame_index": self.k, "width": core.proj_size[0], "height": core.proj_size[1], "spots": spots,
               "stamp_ns": core.frame_start_ns(self.k)}
        self.truths += [m for t, m in core.step(FRAME_TOPIC, msg) if t == TRUTH_TOPIC]
        self.k += 1

    def dark(self, n: int) -> None:
        for _ in range(n):
            self.show({})

    def events(self, robot: int | None = None) -> list[dict]:
        return [e for m in self.truths for e in m["events"] if robot is None or e["robot"] == robot]


def send(p: Projector, robot: int, cmd: link.Command, ack: bool = True) -> None:
    slots = link.encode(cmd, p.core.robots.layout)
    for s in slots:
        p.show({robot: s})
    p.dark(8)                      # the checksum colour shows; the base station would look at it now
    if ack:
        p.show({robot: 1})         # the ACK slot
    p.dark(2)


def test_a_packet_on_a_panel_is_decoded_by_that_robot_and_executed():
    core = make()
    p = Projector(core)
    p.dark(30)
    cmd = link.Command(4, 4, 300)
    x0, y0 = core.x[2], core.y[2]
    send(p, 2, cmd)
    ev = p.events(2)
    decoded = [e for e in ev if e["kind"] == "decoded"]
    assert len(decoded) == 1, ev
    assert decoded[0]["bits"] == link.encode(cmd, core.robots.layout)        # the frame's slots as sampled
    assert decoded[0]["command"] == cmd.as_dict()
    assert [e["kind"] for e in ev if e["kind"] in ("executed",)] == ["executed"]
    assert not [e for e in p.events() if e["robot"] != 2]           # no other robot heard anything
    p.dark(30)                                                        # 300 ms of driving, then stop
    assert [e["kind"] for e in p.events(2)].count("finished") == 1
    moved = math.hypot(core.x[2] - x0, core.y[2] - y0)
    expect = 4 * core.robots.unit * 0.3
    assert 0.8 * expect < moved < 1.2 * expect                        # straight at speed 4 for 300 ms


def test_without_the_ack_the_robot_discards_the_message_and_stays():
    core = make()
    p = Projector(core)
    p.dark(30)
    x0, y0 = core.x[5], core.y[5]
    send(p, 5, link.Command(-3, 3, 500), ack=False)
    p.dark(60)
    kinds = [e["kind"] for e in p.events(5)]
    assert "decoded" in kinds and "discarded" in kinds and "executed" not in kinds
    assert (core.x[5], core.y[5]) == (x0, y0)


def test_every_robot_decodes_its_own_packet_at_once():
    core = make()
    p = Projector(core)
    p.dark(30)
    cmds = {r: link.Command(1 + r % 7, -(1 + r % 7), 100 * (1 + r % 8)) for r in range(core.n)}
    slots = {r: link.encode(c, core.robots.layout) for r, c in cmds.items()}
    for i in range(len(slots[0])):
        p.show({r: s[i] for r, s in slots.items()})
    p.dark(10)
    for r, c in cmds.items():
        dec = [e for e in p.events(r) if e["kind"] == "decoded"]
        assert len(dec) == 1 and dec[0]["command"] == c.as_dict(), (r, p.events(r))


def test_outputs_are_valid_messages_and_survive_msgpack():
    from services.arena.__main__ import core_config
    from swarmlight import messages
    from swarmlight.calibration import embed_camera_calibration
    core = ArenaCore(core_config(embed_camera_calibration(configmod.load())))
    p = Projector(core)
    p.dark(20)
    send(p, 1, link.Command(2, -2, 200))
    outs = core.initial() + core.step(FRAME_TOPIC, {"frame_index": p.k, "width": 1024, "height": 768,
                                                    "spots": [], "stamp_ns": 0})
    assert p.events(1)
    for i, (topic, msg) in enumerate(outs + [(TRUTH_TOPIC, m) for m in p.truths]):
        full = {**msg, "seq": i, "source": "arena"}
        messages.validate(topic, full)
        assert messages.decode(topic, messages.pack(full)) == full
