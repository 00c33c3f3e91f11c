"""The scene `swarmlight up --robots N` runs on the simulated arena when no --config is given: the camera mode,
tag size and floor that keep N robots' tags readable (at least ~3 px a cell, where detect finds >= 99 % of them;
`swarmlight bench --sections detection`).

The default arena (config/swarmlight.toml: 640x480, 4 cm tags) shows 8 robots' tags at 3.2 px a cell, 16 at 2.3
(measured with swarmlight.bench.detection.Scene); so more robots get 5 cm tags, then a larger camera mode on a
fuller floor (config/arena64.toml, arena256.toml), and more than the largest scene is refused with what to use.
"""
from __future__ import annotations

from . import config as configmod

# (most robots, config file or None, --set overrides, px a cell at that many robots)
SCENES = (
    (8, None, [], 3.2),
    # 5 cm tags, bodies on half the floor (as arena64.toml): 16 robots at 3.7 px a cell (2.9 at floor_fill 0.3)
    (24, None, ['arena.robot_type="swarmbot5"', 'detect.robot_type="swarmbot5"', "arena.floor_fill=0.5"], 3.0),
    (64, "config/arena64.toml", [], 3.1),
    (256, "config/arena256.toml", [], 3.1),
)


class SceneError(ValueError):
    pass


def scene_for(robots: int) -> tuple[str | None, list[str]]:
    """(config file relative to the repository or None, --set overrides) for N robots on the default arena."""
    for most, path, sets, _ in SCENES:
        if robots <= most:
            return (str(configmod.ROOT / path) if path else None), list(sets)
    raise SceneError(f"--robots {robots}: the largest built-in scene is {SCENES[-1][0]} robots "
                     f"({SCENES[-1][1]}); for more give a --config with a larger camera mode "
                     f"(camera.width/height), a larger dictionary (camera.dictionary) and [arena] floor_fill")


def tiled_scene_for(robots: int, count: int) -> tuple[str | None, list[str]]:
    """`up --tiles CxR --robots N`: each tile's camera the scene of its share of the robots (N / tiles), its
    dictionary the smallest holding all N ids (calibration.dictionary_for, docs/tiles.md). A dictionary of more
    cells across than the scene's (5x5 past 1000 ids) gets a camera larger by as much, so a cell keeps its pixels."""
    from .calibration import CalibrationError, aruco_dictionary, dictionary_for
    path, sets = scene_for(-(-robots // max(count, 1)))
    cam = configmod.load(path, sets)["camera"]
    have = str(cam["dictionary"])
    if robots <= aruco_dictionary(have).bytesList.shape[0]:
        return path, sets
    try:
        need = dictionary_for(robots)
    except CalibrationError as e:
        raise SceneError(f"--robots {robots}: {e}") from None
    sets = [*sets, f'camera.dictionary="{need}"']
    cells, cells0 = aruco_dictionary(need).markerSize + 2, aruco_dictionary(have).markerSize + 2
    if cells > cells0:
        w, h = (2 * round(int(cam[k]) * cells / cells0 / 2) for k in ("width", "height"))
        sets += [f"camera.width={w}", f"camera.height={h}"]
    return path, sets
