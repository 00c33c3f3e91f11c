"""Which service runs on which side, and with which arguments: the data `swarmlight up --role`, compose.yaml and
the two-host test share.

By default the Pi (next to the camera and projector; it owns the bit clock) runs capture and project, and the
PC runs the heavy stages: detect, protocol, the recorder and the mission. With --sim the simulated arena runs on
the Pi too, standing in for the camera and projector (capture then passes the arena's frames on). A config
section [roles] (pi = [...], pc = [...]) moves any service.
"""
from __future__ import annotations

from .tiles import instance, parse_instance
from .topics import START_ORDER, TILED

ROLES: dict[str, list[str]] = {
    "pi": ["capture", "project"],
    "pc": ["detect", "protocol", "record", "mission"],
}
SIM_ON = {"arena": "pi"}                       # with --sim: the arena, on the side of camera and projector
ROUTER_PORT = 7447
VIEW_ON = "pc"              # the live view (`swarmlight view`, started by `up` unless --no-view): beside the operator


def runs_view(role: str = "all") -> bool:
    return role in ("all", VIEW_ON)


def roles_from_config(cfg: dict | None) -> dict[str, list[str]]:
    """ROLES, with the [roles] section of the config (if any) moving services. Every service stays on exactly
    one side."""
    roles = {k: list(v) for k, v in ROLES.items()}
    over = (cfg or {}).get("roles") or {}
    for role, names in over.items():
        if role not in roles:
            raise ValueError(f"[roles] {role}: the roles are {', '.join(roles)}")
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ValueError(f"[roles] {role} must be a list of service names, not {names!r}")
        for n in names:
            if n not in START_ORDER:
                raise ValueError(f"[roles] {role}: no service {n!r} (the services are {', '.join(START_ORDER)})")
            for other in roles.values():
                if n in other:
                    other.remove(n)
            roles[role].append(n)
    return roles


def services(role: str = "all", sim: bool = True, roles: dict[str, list[str]] | None = None) -> list[str]:
    """The services ROLE runs (pi, pc or all), in start order."""
    roles = roles or ROLES
    if role != "all" and role not in roles:
        raise ValueError(f"--role {role}: the roles are {', '.join(roles)} or all")
    names = set(n for r, ns in roles.items() if role in ("all", r) for n in ns if sim or n not in SIM_ON)
    if sim:     # the arena on its default side, unless [roles] placed it (one side only)
        placed = {n for ns in roles.values() for n in ns}
        names |= {n for n, r in SIM_ON.items() if role in ("all", r) and n not in placed}
    return [n for n in START_ORDER if n in names]


def tiled_names(names: list[str], count: int) -> list[str]:
    """A tiled arena's processes: each of TILED once a tile (capture-0, ..., docs/tiles.md), fuse after the detects."""
    out: list[str] = []
    for n in names:
        out += [instance(n, k) for k in range(count)] if n in TILED and count else [n]
        if n == "detect" and count:
            out.append("fuse")
    return out


def tile_role(role: str) -> int | None:
    """"tile:K" -> K (a tiled arena's tile host: its camera and projector); any other role -> None."""
    if not role.startswith("tile:"):
        return None
    k = role[len("tile:"):]
    if not k.isdigit():
        raise ValueError(f"--role {role}: a tile's role is tile:K, K its number (tile:0, tile:1, ...)")
    return int(k)


def tiled_services(role: str, count: int, sim: bool = True, roles: dict[str, list[str]] | None = None) -> list[str]:
    """A tiled arena's processes on ROLE (docs/tiles.md): all of them; tile:K its capture, detect and project
    (beside its camera and projector); pc the rest (the arena with --sim, fuse, protocol, mission, the recorder)."""
    every = tiled_names(services("all", sim=sim, roles=roles), count)
    k = tile_role(role)
    if k is not None:
        if k >= count:
            raise ValueError(f"--role {role}: the layout has tiles 0..{count - 1}")
        return [instance(n, k) for n in TILED]
    if role == "all":
        return every
    if role != "pc":
        raise ValueError(f"--role {role}: a tiled arena's roles are tile:K (0..{count - 1}), pc or all")
    return [n for n in every if parse_instance(n)[1] is None]


def awaited(record: bool = True, mission: bool = True, tiles: int = 0) -> list[str]:
    """What the lockstep arena waits for before its first frame: every other service of the loop."""
    return tiled_names(["capture", "detect", "protocol", "project"], tiles) + (["mission"] if mission else []) + \
        (["record"] if record else [])


def service_argv(name: str, *, bus: list[str] = (), common: list[str] = (), lockstep: bool = True,
                 display: str = "null", jpeg: int | None = None, record_path: str | None = None,
                 record: bool = True, sim: bool = True, source: str = "arena", monitor: int = 0,
                 view_port: int | None = None, mission: bool = True, tiles: int = 0) -> list[str]:
    """The `swarmlight ...` arguments (without the program) that start service NAME, as `up` runs it.
    bus: the bus options (--mode/--connect/...; empty when they come from SWARM_* variables);
    common: --config/--set options every service gets."""
    base, k = parse_instance(name)
    if k is not None and base in TILED:         # tile k's instance: the service's own argv, for tile k
        return [*service_argv(base, bus=bus, common=common, lockstep=lockstep, display=display, jpeg=jpeg,
                              sim=sim, source=source, monitor=monitor, mission=mission, tiles=tiles),
                "--tile", str(k)]
    bus, common = list(bus), list(common)
    mode = [] if lockstep else ["--realtime"]
    lossless = ["--lossless"] if lockstep else []
    if name == "record":
        if not record_path:
            raise ValueError("the recorder needs a recording path")
        return ["record", record_path, *bus, *lossless]
    specs = {
        "arena": ["--await", ",".join(awaited(record, mission, tiles)), *mode],
        "capture": ["--source", source, *(["--jpeg", str(jpeg)] if jpeg else [])],
        "detect": [],
        "protocol": [*mode, *(["--epoch", "start"] if sim and not lockstep else []),
                     *([] if mission else ["--set", "protocol.join_commands=false"])],
        "project": ["--display", display, *(["--monitor", str(monitor)] if monitor else []), *mode,
                    *(["--epoch", "start"] if sim and not lockstep else [])],
        "mission": [],
        "fuse": [],
        "view": ["--port", str(view_port)] if view_port else [],
    }
    if name not in specs:
        raise ValueError(f"no service {name!r}: the services are {', '.join(START_ORDER)}")
    return ["service", name, *bus, *lossless, *common, *specs[name]]


def bus_env(connect: list[str], mode: str = "peer", secure_config: str | None = None,
            secure_keys: str | None = None) -> dict[str, str]:
    """The SWARM_* variables (read by swarmlight.bus.add_bus_args) that join a service to the bus: what
    compose.yaml sets on each container (compose.secure.yaml: a client of the TLS router, keys in a folder)."""
    env = {"SWARM_MODE": mode, "SWARM_CONNECT": ",".join(connect), "SWARM_MULTICAST": "0"}
    if secure_config:
        env["SWARM_ZENOH_CONFIG"] = secure_config
    if secure_keys:
        env["SWARM_SECURE"] = secure_keys
    return env
