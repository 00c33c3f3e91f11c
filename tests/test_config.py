"""The configuration's defaults are its schema: an unknown section or key, or a value of the wrong type, is an
error naming it (and the closest known key), from a --config file or a --set, before anything starts."""
from __future__ import annotations

from pathlib import Path

import pytest

from swarmlight import config
from swarmlight.cli import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("argv, message", [
    (["--set", "nosuch.key=1"], "--set nosuch.key=1: unknown section nosuch"),
    (["--set", "arena.robotz=4"], "--set arena.robotz=4: unknown key arena.robotz (did you mean arena.robots?)"),
    (["--set", "arena.robots=abc"], "--set arena.robots=abc: arena.robots must be an integer (like its default 8), "
                                    "not a string 'abc'"),
    (["--set", "arena.robots=4.5"], "arena.robots must be an integer"),
    (["--set", "mission.follow_motion=1"], "mission.follow_motion must be a boolean"),
    (["--set", "link=3"], "--set link=3: expected section.key=value"),
    (["--set", "arena.seed.x=3"], "arena.seed must be an integer (like its default 1), not a table"),
    (["--set", "robot_types.big.tag_sise_m=0.1"], "unknown key robot_types.big.tag_sise_m (did you mean "
                                                  "robot_types.big.tag_size_m?)"),
])
def test_a_bad_set_is_named_with_exit_2(argv, message, capsys):
    assert main(["up", "--no-record", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err, err


def test_a_bad_config_file_is_named(tmp_path, capsys):
    f = tmp_path / "site.toml"
    f.write_text("[arena]\nrobots = 4\n\n[detcet]\ntracking = true\n")
    assert main(["service", "detect", "--config", str(f), "--no-multicast"]) == 2
    assert f"config file {f}: unknown section detcet (did you mean detect?)" in capsys.readouterr().err
    f.write_text("[arena]\nrobotz = 4\n")
    assert main(["up", "--config", str(f), "--no-record"]) == 2
    assert f"config file {f}: unknown key arena.robotz (did you mean arena.robots?)" in capsys.readouterr().err
    f.write_text("[camera]\nwidth = \"wide\"\n")
    with pytest.raises(config.ConfigError, match=r"camera.width must be an integer .* not a string 'wide'"):
        config.load(str(f))
    f.write_text("[detect]\naruco = 3\n")
    with pytest.raises(config.ConfigError, match="detect.aruco is a table"):
        config.load(str(f))


def test_open_tables_take_their_own_names_and_every_config_file_loads():
    cfg = config.load(sets=["detect.aruco.adaptiveThreshWinSizeStep=20", "robot_types.big.tag_size_m=0.1",
                            'roles.pi=["detect"]', "detect.tag_types.7=\"swarmbot5\"", "projector.refresh_hz=120",
                            'projector.calibration="calibration/p.json"'])
    assert cfg["detect"]["aruco"]["adaptiveThreshWinSizeStep"] == 20
    assert cfg["robot_types"]["big"]["tag_size_m"] == 0.1 and cfg["projector"]["refresh_hz"] == 120
    for f in sorted((ROOT / "config").glob("*.toml")):
        assert config.load(str(f))["arena"]
