"""Every topic name and the service registry, each written once: the rest of the code imports them from here.

A topic's message type is in swarmlight/messages.py (TOPICS), its QoS in swarmlight/bus.py (QOS), its body in
docs/architecture.md. Ticks (PROJECT_TICK, ARENA_SHUTTER, PROTOCOL_CLOCK, the
STALLs) are clock readings a shell hands its core
as messages: never on the bus by themselves, only inside an input log. CAPTURE_GRAB is a device's reading handed
to the core, never on the bus nor in a log. Pure data: this module imports nothing.
"""
from __future__ import annotations

ALL = "swarm/**"

ARENA_FRAME = "swarm/arena/frame"              # the simulated camera's frames
ARENA_TRUTH = "swarm/arena/truth"
ARENA_SHUTTER = "swarm/arena/shutter"          # tick: real time, the camera takes its frame now
CAPTURE_FRAME = "swarm/capture/frame"          # the camera's frames, as the loop takes them
CAPTURE_GRAB = "swarm/capture/grab"            # a device reading: a frame grabbed from a camera (never logged)
DETECT_MARKERS = "swarm/detect/markers"
DETECT_LEDS = "swarm/detect/leds"
PROTOCOL_SCHEDULE = "swarm/protocol/schedule"
PROTOCOL_LINK = "swarm/protocol/link"
PROTOCOL_STATUS = "swarm/protocol/status"
PROTOCOL_CLOCK = "swarm/protocol/clock"        # tick: the wall clock, when the protocol follows the screen
PROJECT_FRAME = "swarm/project/frame"
PROJECT_TICK = "swarm/project/tick"            # tick: a projector refresh
APP_COMMAND = "swarm/app/command"
APP_BOARD = "swarm/app/board"
APP_CALIBRATION = "swarm/app/calibration"
APP_OVEN = "swarm/app/oven"
FUSE_MARKERS = "swarm/fuse/markers"            # tiled arenas: every tile's detections as one set of robots
FUSE_STALL = "swarm/fuse/stall"                # tick: lockstep, no tile's detections for a while (a tile host died)
ARENA_STALL = "swarm/arena/stall"              # tick: lockstep, a tiled arena's projector frames stopped coming

FRAME_TOPICS = (CAPTURE_FRAME, ARENA_FRAME)    # camera_frame messages: the large ones
ALIVE_PREFIX = "swarm/alive"                   # liveliness tokens: swarm/alive/<service>/<host>/<pid>/<start_ns>
TELEMETRY_PREFIX = "swarm/telemetry/"          # measured wall-clock figures: left out of every comparison


TILE_PREFIX = "swarm/tile/"


def tile(k: int, key: str) -> str:
    """Tile k's own stream of KEY: `swarm/<service>/<what>` -> `swarm/tile/<k>/<service>/<what>` (docs/tiles.md)."""
    if not key.startswith("swarm/") or key.startswith(TILE_PREFIX):
        raise ValueError(f"topics.tile: {key!r} is no untiled swarm/<service>/<what> key")
    return f"{TILE_PREFIX}{int(k)}/{key[len('swarm/'):]}"


def untile(key: str) -> str:
    """The untiled key of a tile's stream (any other key as it is): what its schema and QoS are looked up by."""
    if not key.startswith(TILE_PREFIX):
        return key
    rest = key[len(TILE_PREFIX):].split("/", 1)
    return f"swarm/{rest[1]}" if len(rest) == 2 and rest[0].isdigit() else key


def telemetry(service: str) -> str:
    return f"{TELEMETRY_PREFIX}{service}"


def config(service: str) -> str:
    """Where a service publishes its core's config, once at start (replay --check rebuilds the core from it)."""
    return f"swarm/{service}/config"


def inputs(service: str) -> str:
    """Where a real-time shell logs the inputs its core took (swarmlight/inputlog.py)."""
    return f"swarm/{service}/inputs"


# ---------------------------------------------------------------------------------------------- the services
# what `swarmlight service NAME` starts: services/NAME/__main__.py
SERVICES = ("capture", "detect", "protocol", "project", "arena", "mission", "view", "fuse")
RECORDER = "record"                            # `swarmlight record`: a process of `up`, no service of its own
# each service's pure core (module:class), in the order data flows through the loop: `replay --check` and its
# what-if run them in this order, each fed the outputs of the ones before it
CORES = {
    "capture": "services.capture.core:CaptureCore",
    "detect": "services.detect.core:DetectCore",
    "fuse": "services.fuse.core:FuseCore",          # tiled arenas only (docs/tiles.md)
    "mission": "services.mission.core:MissionCore",
    "protocol": "services.protocol.core:ProtocolCore",
    "project": "services.project.core:ProjectCore",
    "arena": "services.arena.tiled:arena_core",   # ArenaCore, or TiledArenaCore with [tiles] layout
}
# the processes `up` starts, in start order: the recorder first (it must hear everything), then the world, the loop
START_ORDER = (RECORDER, "arena", "capture", "detect", "protocol", "project", "mission")
TILED = ("capture", "detect", "project")        # a tiled arena runs these once a tile (capture-0, ...), and fuse
