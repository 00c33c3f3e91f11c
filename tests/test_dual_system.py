"""A robot served both ways through the real system: `swarmlight up` (real processes over zenoh, lockstep) with the
dual receiver's ELF under simavr on every robot ([link] layout = "setpoint+motion8crc", `--firmware avr`) and the
mission's mode "both": each robot streamed setpoints and sent stop-and-wait commands at once."""
from __future__ import annotations

import pytest

from test_closed_loop import run_up

pytestmark = pytest.mark.integration

ROBOTS, SECONDS = 3, 10


def test_commands_under_a_stream_are_acked_and_none_goes_wrong(tmp_path):
    _, s, err = run_up(tmp_path, "dual", "--firmware", "avr", "--no-view", "--set", 'link.layout="setpoint+motion8crc"',
                       "--set", 'mission.mode="both"', robots=ROBOTS, seconds=SECONDS)
    t = s["total"]
    assert t["commands_wrong"] == 0 and t["setpoints"]["wrong"] == 0, (t, err[-2000:])
    for r in map(str, range(ROBOTS)):
        d = s["robots"][r]
        assert d["commands_right"] >= 3, (r, d)            # acked commands the truth saw executed once each
        assert d["setpoints"]["executed"] >= 3, (r, d)     # and the stream's setpoints, between them (7 each, a run)
    # every frame the ELF threw away named by its reason, never by the firmware's number (a header's glitch was "0")
    assert not [k for k in t["setpoints"]["discarded"] if k.isdigit()], t["setpoints"]["discarded"]
