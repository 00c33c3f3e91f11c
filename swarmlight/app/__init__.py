"""Applications: `Swarm` (the API), the arena frame, the go-to planner, the named errors."""
from .errors import *  # noqa: F401,F403
from .errors import __all__ as _errors
from .frame import ArenaFrame, Pose, load_arena_frame
from .swarm import Acked, Swarm

__all__ = ["Swarm", "Pose", "Acked", "ArenaFrame", "load_arena_frame", *_errors]
