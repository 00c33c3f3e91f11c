"""The tiled detect bench (swarmlight/bench/tiled.py): every tile's detect timed on one core against its camera
period, beside that core's load from /proc/stat."""
import os

from swarmlight.bench import tiled


def test_each_tile_is_timed_on_one_core_with_its_tags_found_and_that_cores_load():
    before = os.sched_getaffinity(0)
    r = tiled.run(16, "2x2", 6, seed=1)
    assert os.sched_getaffinity(0) == before               # the pin is undone
    assert r["period_ms"] == round(1000 / r["fps"], 3) and r["core"] in before
    assert [t["tile"] for t in r["tiles"]] == [0, 1, 2, 3]
    for t in r["tiles"]:
        assert t["tags_in_view"] >= 4 and t["found_rate"] >= 0.9 and t["false"] == 0
        assert 0 < t["cpu_ms"]["median"] <= t["cpu_ms"]["max"]
        assert 0 <= t["load"] <= 1 and 0 <= t["steal"] <= 1


def test_the_load_of_a_core_is_its_busy_share_between_two_readings():
    assert tiled.load_between((100, 40, 0), (200, 65, 5)) == {"load": 0.75, "steal": 0.05}
    assert tiled.load_between((0, 0, 0), (0, 0, 0)) == {"load": None, "steal": None}
