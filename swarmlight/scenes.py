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


DICTIONARIES = (50, 100, 250, 1000)      # DICT_4X4_<n>: the ids a scene's dictionary may need


def tiled_scene_for(robots: int, count: int) -> tuple[str | None, list[str]]:
    """`up --tiles CxR --robots N`: each tile's camera the scene of its share of the robots (N / tiles), its
    dictionary large enough for all N ids (docs/tiles.md)."""
    path, sets = scene_for(-(-robots // max(count, 1)))
    have = configmod.load(path, sets)["camera"]["dictionary"]
    size = int(str(have).rsplit("_", 1)[-1])
    if robots > size:
        need = next((n for n in DICTIONARIES if n >= robots), None)
        if need is None:
            raise SceneError(f"--robots {robots}: no 4x4 dictionary has that many ids (at most {DICTIONARIES[-1]})")
        sets = [*sets, f'camera.dictionary="DICT_4X4_{need}"']
    return path, sets
