"""swarmlight: base-station software for optically controlled robot swarms. `from swarmlight import Swarm` is the
application API (swarmlight/app); the rest is imported where it is used."""
import importlib

_APP = ("Swarm", "Pose", "Acked", "ArenaFrame", "load_arena_frame")


def __getattr__(name: str):
    # lazily: `import swarmlight.bus` must not pull the application layer in
    if name in _APP or name.endswith("Error") or name in ("BusGone", "RobotNotSeen", "RobotLost", "LinkFailed",
                                                           "CommandRejected", "GoalUnreachable", "GoalTimeout",
                                                           "NoArenaFrame"):
        return getattr(importlib.import_module("swarmlight.app"), name)
    raise AttributeError(f"module 'swarmlight' has no attribute {name!r}")
