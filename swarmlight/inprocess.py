"""The closed loop with every core in one process, in lockstep: the same cores `swarmlight up` runs as separate
processes, stepped in a fixed order with no bus in between. The benchmarks use it for long and large runs, and
the tests for quick checks of the whole loop; it yields exactly the messages the services would publish
(without `seq`/`source`). It runs the services' cores, so it stands above them (the orchestration layer,
docs/architecture.md)."""
from __future__ import annotations

from collections import deque
from typing import Callable, Iterator

from . import topics
from .calibration import embed_camera_calibration
from .replaycheck import load_core


def core_configs(cfg: dict, homography_cam_to_proj) -> dict[str, dict]:
    """Each service's core config, built by its core module's core_config as its shell builds it (lockstep)."""
    from services.arena.core import core_config as arena_cc
    from services.detect.core import core_config as detect_cc
    from services.mission.core import core_config as mission_cc
    from services.project.core import core_config as project_cc
    from services.protocol.core import core_config as protocol_cc
    full = embed_camera_calibration(cfg)
    return {
        "arena": arena_cc(full),
        "capture": {"encoding": "as_received", "jpeg_quality": 90},
        "detect": detect_cc(full),
        "protocol": protocol_cc(full),
        "project": project_cc(full, homography_cam_to_proj, lockstep=True),
        "mission": mission_cc(full),
    }


def build_cores(configs: dict[str, dict]) -> dict:
    return {name: load_core(name, c) for name, c in configs.items()}


def run(cores: dict, seconds: float,
        on_message: Callable[[str, dict], None] | None = None) -> Iterator[tuple[str, dict]]:
    """Step the loop until simulated time passes `seconds`; yields (topic, message) as they are produced."""
    routes: dict[str, list] = {}
    for core in cores.values():
        for t in core.inputs:
            routes.setdefault(t, []).append(core)
    queue: deque = deque(cores["arena"].initial())
    end_ns = int(seconds * 1e9)
    while queue:
        topic, msg = queue.popleft()
        if on_message:
            on_message(topic, msg)
        yield topic, msg
        if topic == topics.ARENA_TRUTH and msg["sim_time_ns"] >= end_ns:
            return
        for core in routes.get(topic, []):
            queue.extend(core.step(topic, msg))
