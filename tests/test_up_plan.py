"""`up`'s plan (swarmlight/commands/up/plan.py): what it would start, worked out with nothing started, bound or
written."""
import pytest

from swarmlight.cli import build_parser
from swarmlight.commands.up.plan import PlanError, plan_up


def plan(*argv):
    a = build_parser().parse_args(["up", *argv])
    return a, plan_up(a)


def test_the_simulated_arena_in_lockstep_starts_the_recorder_first_and_every_service_lossless(tmp_path):
    rec = str(tmp_path / "x.mcap")            # planned, never written
    a, p = plan("--robots", "4", "--seed", "3", "--duration", "8", "--record", rec)
    assert p.sim and p.lockstep and p.display == "null" and p.here == rec
    assert p.names[0] == "record" and p.names[-1] == "view"
    assert {"arena", "capture", "detect", "protocol", "project", "mission"} <= set(p.names)
    argv = p.argv(a, [], view_port=8123)
    assert argv["record"][:2] == ["record", rec] and "--lossless" in argv["record"]
    assert not (tmp_path / "x.mcap").exists()
    assert all("--lossless" in argv[n] for n in p.names if n != "view")
    # the scene picked for 4 robots, the seed and the duration reach every service alike
    for n in ("arena", "protocol", "detect"):
        s = " ".join(argv[n])
        assert "arena.robots=4" in s and "arena.seed=3" in s and "arena.duration_s=8" in s
    assert argv["view"][-2:] == ["--port", "8123"]
    assert p.hub.mode == "router" and p.hub.listen and p.hub.lossless


def test_no_record_no_mission_no_view_leave_those_processes_out():
    a, p = plan("--no-record", "--no-mission", "--no-view")
    assert p.record is None and p.here is None
    assert not {"record", "mission", "view"} & set(p.names)
    assert "protocol.join_commands=false" in " ".join(p.argv(a, [], None)["protocol"])


def test_real_time_and_a_camera_are_planned_without_lockstep():
    _, rt = plan("--realtime", "--no-record", "--no-view")
    assert rt.sim and not rt.lockstep and not rt.hub.lossless
    a, hw = plan("--camera", "video:clip.mp4", "--no-record", "--no-view")
    assert not hw.sim and not hw.lockstep and hw.display == "window" and "arena" not in hw.names
    assert "video:clip.mp4" in hw.argv(a, [], None)["capture"]


def test_a_camera_given_as_a_device_number_is_refused_with_the_spelling_capture_takes():
    with pytest.raises(PlanError, match="--camera camera:0"):
        plan("--camera", "/dev/video0")


def test_the_two_sides_split_the_services():
    _, pi = plan("--role", "pi", "--no-record", "--no-view", "--listen", "tcp/127.0.0.1:7447")
    _, pc = plan("--role", "pc", "--no-record", "--no-view", "--connect", "tcp/127.0.0.1:7447")
    assert {"capture", "project"} <= set(pi.names) and not {"detect", "protocol"} & set(pi.names)
    assert {"detect", "protocol"} <= set(pc.names) and not {"capture", "project"} & set(pc.names)


def test_tiles_start_a_capture_detect_and_project_a_tile_and_fuse(tmp_path):
    a, p = plan("--tiles", "2x2", "--robots", "256", "--no-view", "--record", str(tmp_path / "t.mcap"))
    assert p.tiles == 4 and not p.sim_calibration         # every tile is calibrated by up, not the one projector
    assert [n for n in p.names if n.startswith(("capture", "detect", "fuse", "project"))] == \
        ["capture-0", "capture-1", "capture-2", "capture-3", "detect-0", "detect-1", "detect-2", "detect-3", "fuse",
         "project-0", "project-1", "project-2", "project-3"]
    argv = p.argv(a, [], None)
    assert argv["detect-2"][:2] == ["service", "detect"] and argv["detect-2"][-2:] == ["--tile", "2"]
    assert argv["fuse"][:2] == ["service", "fuse"]
    waits = argv["arena"][argv["arena"].index("--await") + 1].split(",")
    assert {"capture-3", "detect-0", "fuse", "project-1", "protocol", "mission", "record"} <= set(waits)
    s = " ".join(argv["arena"])
    # each camera the scene of its share (64 robots: config/arena64.toml), a dictionary holding all 256 ids
    assert 'tiles.layout="2x2"' in s and "arena64.toml" in s and "DICT_4X4_1000" in s


def test_more_robots_than_4x4_ids_get_the_5x5_dictionary_and_a_camera_whose_cells_keep_their_pixels():
    from swarmlight import config as configmod, scenes
    from swarmlight.calibration import aruco_dictionary, dictionary_for
    assert [dictionary_for(n) for n in (50, 51, 1000, 1001, 1024)] == \
        ["DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_1000", "DICT_ARUCO_ORIGINAL", "DICT_ARUCO_ORIGINAL"]
    path, sets = scenes.tiled_scene_for(1024, 4)
    cam = configmod.load(path, sets)["camera"]
    base = configmod.load(path, [])["camera"]          # the 256-robot scene's camera: 4x4 tags, 6 cells across
    assert path.endswith("arena256.toml") and cam["dictionary"] == "DICT_ARUCO_ORIGINAL"
    assert aruco_dictionary(cam["dictionary"]).bytesList.shape[0] >= 1024
    for k in ("width", "height"):                        # 7 cells across a 5x5 tag: the camera 7/6 as large
        assert abs(cam[k] / base[k] - 7 / 6) < 0.01
    with pytest.raises(PlanError, match="1025 tag ids.*DICT_ARUCO_ORIGINAL.*1024"):
        plan("--tiles", "3x3", "--robots", "1025")


def test_tiles_that_cannot_run_are_refused_before_anything_starts():
    with pytest.raises(PlanError, match="CxR"):
        plan("--tiles", "2by2")
    with pytest.raises(PlanError, match="lockstep"):
        plan("--tiles", "2x2", "--realtime")


def test_a_tile_host_runs_its_tiles_camera_and_projector_and_the_pc_the_rest(tmp_path):
    a, tile = plan("--tiles", "2x2", "--role", "tile:3", "--connect", "tcp/10.0.0.1:7447", "--no-record")
    assert tile.names == ["capture-3", "detect-3", "project-3"]
    assert tile.argv(a, [], None)["project-3"][-2:] == ["--tile", "3"]
    _, pc = plan("--tiles", "2x2", "--role", "pc", "--listen", "tcp/0.0.0.0:7447", "--record", str(tmp_path / "r"))
    assert [n for n in pc.names if n != "view"] == ["record", "arena", "fuse", "protocol", "mission"]
    with pytest.raises(PlanError, match="tiles 0..3"):
        plan("--tiles", "2x2", "--role", "tile:4")
    with pytest.raises(PlanError, match="needs --tiles"):
        plan("--role", "tile:0")
    with pytest.raises(PlanError, match="tile:K"):
        plan("--tiles", "2x2", "--role", "pi")
