"""The tiled arena's tick source in lockstep (services/arena/stall.py) with a projector's host dead: the loop goes on
without it, whatever the live tiles' answers to a resend do to the stall tick's clock."""
from __future__ import annotations

from services.arena import stall as stallmod
from swarmlight import loop as loopmod, topics


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


class Bus:
    def __init__(self):
        self.watch = {}

    def watch_alive(self, name, on_change):
        self.watch[name] = on_change


class Inbox:
    def __init__(self):
        self.items = []

    def get(self, timeout=None):
        return self.items.pop(0) if self.items else None


class Core:
    waiting = True          # a frame waits for a projector
    end_ns = None


class Loop:
    def __init__(self):
        self.name, self.inbox, self.core, self.published = "arena", Inbox(), Core(), []

    def take(self, topic, msg):
        return []           # a live tile's projector frame: the frame still waits for the dead tile's

    def tick(self, topic, msg):
        return [(topic, {"stamp_ns": 1})]

    def publish(self, outs):
        self.published += outs


def test_a_dead_projector_is_gone_on_without_though_the_live_tiles_answer_every_resend(monkeypatch):
    clock = Clock()
    monkeypatch.setattr(loopmod.time, "monotonic", clock)
    monkeypatch.setattr(stallmod.time, "monotonic", clock)
    bus, loop = Bus(), Loop()
    stalls = loopmod.Stalls(bus, "swarm/arena/stall", ["project-0", "project-1"], 5.0)
    bus.watch["project-0"](True)                      # tile 1's projector never came back
    frame = [(topics.ARENA_FRAME, {"stamp_ns": 7})]
    src = stallmod.Resend(frame, 5.0, stalls)
    clock.now += 1.0
    loop.inbox.items.append(("swarm/tile/0/project/frame", {}))     # the live tile's answer, 1 s after the last out
    src.turn(loop)
    clock.now += 4.05                                 # 5.05 s after the arena's last output
    src.turn(loop)
    assert loop.published == [("swarm/arena/stall", {"stamp_ns": 1})]   # went on without it: no camera frame again
    assert src.resent == 0 and stalls.ticks == 1
