"""`swarmlight up`'s plan: the arguments and the config turned into the processes to start (their command lines),
the hub's bus config and the recording, with nothing started, bound or written: `plan_up(args)`, testable alone.
A request that cannot be carried out is a PlanError (exit 2), said before anything runs."""
from __future__ import annotations

import re
import time
from dataclasses import dataclass
from pathlib import Path

from ... import config as configmod
from ... import scenes, tiles, topology
from ...bus import BusConfig
from ...calibration import projector_calibration_path
from ...link import command_layout
from ...procs import free_port


class PlanError(ValueError):
    """An `up` that cannot be carried out as asked: said in one line, exit 2."""


@dataclass
class Plan:
    cfg: dict
    sets: list[str]               # --set entries every service gets (the scene's, the options', the user's)
    sim: bool
    lockstep: bool
    display: str
    record: str | None            # the recording path, None with --no-record
    names: list[str]              # the processes this side starts (the recorder and the view included)
    here: str | None              # the recording this side writes (the PC's, in two hosts)
    hub: BusConfig
    child_bus: list[str]          # the services' bus options
    local: list[str]              # endpoints this machine's processes reach the hub on
    sim_calibration: bool         # calibrate the simulated projector first (no [projector] calibration)
    proj_calib: str               # hardware: the projector calibration the first run saves or reuses
    view_token_needed: bool       # secured with a view: the page needs a token too
    tiles: int = 0                # a tiled arena's tiles (docs/tiles.md); 0: one camera and one projector

    @property
    def refresh_hz(self) -> float:
        return float(self.cfg["projector"]["refresh_hz"])

    @property
    def data_bits(self) -> int:
        return command_layout(str(self.cfg["link"].get("layout", "motion8"))).data_bits

    def argv(self, a, extra: list[str], view_port: int | None) -> dict[str, list[str]]:
        """Each process's command line. extra: --set options found at start (the projector's calibration)."""
        common = [*(["--config", a.config] if a.config else []), *sum((["--set", s] for s in self.sets), []), *extra,
                  *(["--log-level", a.log_level] if getattr(a, "log_level", None) else [])]
        return {n: topology.service_argv(n, bus=self.child_bus, common=common, lockstep=self.lockstep,
                                         display=self.display, jpeg=a.jpeg, record_path=self.record,
                                         record=bool(self.record), sim=self.sim, source=a.camera or "arena",
                                         monitor=a.monitor, view_port=view_port, mission=not a.no_mission,
                                         tiles=self.tiles)
                for n in self.names}


def plan_up(a) -> Plan:
    sets = list(a.set)
    try:
        layout = tiles.parse_layout(getattr(a, "tiles", None) or "")
    except tiles.TileConfigError as e:
        raise PlanError(f"--tiles {a.tiles}: {e}") from None
    count = layout[0] * layout[1] if layout else 0
    if a.sim and a.robots is not None and not a.config:   # a scene whose tags the camera reads (swarmlight/scenes.py)
        try:
            a.config, scene_sets = scenes.tiled_scene_for(a.robots, count) if count else scenes.scene_for(a.robots)
        except scenes.SceneError as e:
            raise PlanError(str(e)) from None
        sets = scene_sets + sets
    if layout:
        if a.camera or a.realtime:
            raise PlanError("--tiles: a tiled arena runs on the simulated arena, in lockstep (for now): drop "
                            "--camera and --realtime")
        sets.append(f'tiles.layout="{layout[0]}x{layout[1]}"')
    elif topology.tile_role(a.role) is not None:
        raise PlanError(f"--role {a.role}: a tile's role needs --tiles CxR")
    if a.robots is not None:
        sets.append(f"arena.robots={a.robots}")
    if a.seed is not None:
        sets.append(f"arena.seed={a.seed}")
    sim = not a.camera                                # a camera: hardware (or `swarmlight emulate`)
    if a.camera and (dev := re.fullmatch(r"(?:/dev/video)?(\d+)", a.camera)):   # OpenCV's index, as capture takes it
        raise PlanError(f"--camera {a.camera}: a V4L2 camera is given by its index: --camera camera:{dev[1]}")
    if a.camera_calib:
        sets.append(f"camera.calibration=\"{Path(a.camera_calib).resolve()}\"")
    if a.firmware:
        sets.append(f"arena.firmware={a.firmware}")
    if a.duration and not a.realtime and sim:
        sets.append(f"arena.duration_s={a.duration}")   # the arena ends the run: every run ends alike
    cfg = configmod.load(a.config, sets)
    lockstep = not a.realtime and sim                # no arena, no simulated time: real time
    stamp = time.strftime("%Y%m%d-%H%M%S")
    record = None if a.no_record else (a.record or str(Path(configmod.resolve_path(cfg["record"]["folder"]))
                                                       / f"session-{stamp}.mcap"))
    roles = topology.roles_from_config(cfg)
    view = not a.no_view and topology.runs_view(a.role)
    try:
        names = topology.tiled_services(a.role, count, sim, roles) if count else \
            topology.services(a.role, sim=sim, roles=roles)
    except ValueError as e:
        raise PlanError(str(e)) from None
    if not record:
        names = [n for n in names if n != "record"]
    if a.no_mission:                                   # an application owns the robots
        names = [n for n in names if n != "mission"]
    secure = a.secure and secure_bus(a, names + (["view"] if view else []), lockstep)   # refused before starting
    listen = [f"tcp/127.0.0.1:{free_port()}"] if a.role == "all" and not (a.listen or a.connect) else list(a.listen)
    hub = BusConfig(mode="router", listen=listen, connect=list(a.connect), multicast=a.multicast,
                    config_file=a.zenoh_config, lossless=lockstep)
    local = [e.replace("0.0.0.0", "127.0.0.1") for e in listen] or [f"tcp/127.0.0.1:{free_port()}"]
    if not listen:
        hub.listen = local
    child_bus = ["--mode", "peer", "--no-multicast", *sum((["--connect", e] for e in local), [])]
    if secure:          # TLS only; every service a client with its own identity (secure_bus)
        hub, child_bus = secure
    return Plan(cfg=cfg, sets=sets, sim=sim, lockstep=lockstep, display=a.display or ("null" if sim else "window"),
                record=record, names=names + (["view"] if view else []),
                here=record if "record" in names else None, hub=hub, child_bus=child_bus, local=local,
                sim_calibration=sim and not count and not cfg["projector"].get("calibration") and
                topology.tile_role(a.role) is None and
                "project" in topology.services(a.role, sim=True, roles=roles),
                proj_calib=a.projector_calibration or projector_calibration_path(cfg),
                view_token_needed=bool(secure) and view, tiles=count)


def secure_bus(a, names: list[str], lossless: bool) -> tuple[BusConfig, list[str]]:
    """--secure KEYS: the hub listens on TLS only, with the router's keys and access control (or, given only
    --connect, joins that router as the client `up`), and every service, the recorder too, joins as a zenoh
    client with its own identity. Returns the hub's config and the services' bus options."""
    from ... import security
    keys = str(Path(a.secure).resolve())
    plain = [e for e in [*a.listen, *a.connect] if not e.startswith("tls/")]
    if plain:
        raise security.KeysError(f"--secure: {plain[0]} is not a tls/ endpoint; a secured bus has no plain path "
                                 f"(give tls/HOST:PORT)")
    if a.listen and a.connect:
        raise security.KeysError("--secure: give --listen (this side hosts the router) or --connect (join the "
                                 "other side's router), not both: a secured bus has one router, which enforces "
                                 "its access control")
    if a.connect:
        security.check_keys(keys, [*names, "up"], router=False)
        hub = BusConfig(mode="client", connect=list(a.connect), multicast=False, config_file=a.zenoh_config,
                        lossless=lossless, secure=keys, identity="up", connect_timeout_s=120)   # the other side
        targets = list(a.connect)
    else:
        security.check_keys(keys, names, router=True)
        listen = list(a.listen) or [f"tls/127.0.0.1:{free_port()}"]
        valid, targets = security.router_names(keys), []
        for e in listen:
            host, _, port = e[len("tls/"):].rpartition(":")
            if host in ("0.0.0.0", "[::]"):
                host = next((h for h in ("127.0.0.1", "localhost") if h in valid), "127.0.0.1")
            if host.strip("[]") not in valid:
                raise security.KeysError(f"--secure: {keys}/router.pem is not valid for {host} (only for "
                                         f"{', '.join(valid)}), which the services connect to: make the keys "
                                         f"with --host {host.strip('[]')}")
            targets.append(f"tls/{host}:{port}")
        hub = BusConfig(mode="router", listen=listen, multicast=False, config_file=a.zenoh_config,
                        lossless=lossless, secure=keys)
    return hub, ["--mode", "client", "--no-multicast", *sum((["--connect", e] for e in targets), []),
                 "--secure", keys]
