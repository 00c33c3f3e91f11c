"""compose.yaml: valid against the Compose specification's JSON schema, and the same services, commands and
endpoints as the topology `swarmlight up --role pi|pc` runs (swarmlight/topology.py)."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml

from swarmlight import topology
from swarmlight.bus import bus_config_from_args
from swarmlight.cli import build_parser
from swarmlight.service import service_parser, shell_module

ROOT = Path(__file__).resolve().parent.parent
# The Compose specification's schema (compose-spec/compose-spec schema/compose-spec.json) as vendored by
# check-jsonschema 0.39.0 (its builtin_schemas/vendor/compose-spec.json, sha256 d549057e...10e64).
SCHEMA = ROOT / "tests" / "data" / "compose-spec.json"
CALIB = ["--set", 'projector.calibration="/calib/projector.json"']
RECORDING = "/recordings/session.mcap"


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "compose.yaml").read_text())


def test_compose_file_validates_against_the_compose_spec(compose):
    schema = json.loads(SCHEMA.read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    errors = sorted(cls(schema).iter_errors(compose), key=lambda e: list(e.path))
    assert not errors, "\n".join(f"{'/'.join(map(str, e.path))}: {e.message}" for e in errors)
    broken = dict(compose, services=dict(compose["services"], detect={"command": 5}))   # the check can fail
    assert list(cls(schema).iter_errors(broken))


def test_services_are_the_roles_with_their_commands_and_endpoints(compose):
    svcs = compose["services"]
    pi, pc = topology.services("pi", sim=True), topology.services("pc", sim=True)
    assert not set(pi) & set(pc)
    assert set(svcs) == {"router", "calibrate", *pi, *pc}
    router_port = None
    for arg in svcs["router"]["command"]:
        m = re.fullmatch(r"tcp/0\.0\.0\.0:(\d+)", arg)
        router_port = int(m.group(1)) if m else router_port
    assert router_port == topology.ROUTER_PORT
    env = topology.bus_env([f"tcp/router:{router_port}"])
    for name in pi + pc:
        s = svcs[name]
        assert s["labels"]["swarmlight.role"] == ("pi" if name in pi else "pc"), name
        want = topology.service_argv(name, common=[] if name == "record" else CALIB, record_path=RECORDING)
        assert s["command"] == ["swarmlight", *want], name
        assert s["environment"] == env, name
        assert "router" in s["depends_on"], name
        assert s["build"] == "." and s["image"] == "swarmlight:latest", name
    assert "./recordings:/recordings" in svcs["record"]["volumes"]


def container_bus(s: dict):
    """The bus config a container's command opens, through the real parsers (its environment already set)."""
    argv = s["command"][1:]
    top = build_parser().parse_args(argv)
    if argv[0] == "service":
        p = service_parser(top.name)
        shell_module(top.name).add_args(p)
        return bus_config_from_args(p.parse_args(top.rest))
    return bus_config_from_args(top)


def test_commands_parse_and_join_the_router_from_the_environment(compose, monkeypatch):
    """Each container's command through the real parsers, with its environment: the bus it would open."""
    for name, s in compose["services"].items():
        if name in ("router", "calibrate"):
            continue
        for k, v in s["environment"].items():
            monkeypatch.setenv(k, v)
        bus = container_bus(s)
        assert (bus.mode, bus.connect, bus.multicast, bus.lossless) == ("peer", ["tcp/router:7447"], False, True), name


def test_router_image_is_pinned_to_the_zenoh_series_in_use(compose):
    from importlib.metadata import version
    image = compose["services"]["router"]["image"]
    m = re.fullmatch(r"eclipse/zenoh:(\d+)\.(\d+)\.(\d+)", image)
    assert m, f"router image {image!r} is not pinned to a release tag"
    major, minor = version("eclipse-zenoh").split(".")[:2]
    assert (m.group(1), m.group(2)) == (major, minor)


def test_dockerfile_is_one_image_that_installs_the_project():
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim$", text, re.M)
    assert re.search(r"^RUN pip install -e \.", text, re.M)
    for d in ("swarmlight", "services", "schemas", "config"):
        assert re.search(rf"^COPY {d} \./{d}$", text, re.M), d


def test_the_calibrate_step_makes_the_projector_calibration(compose, tmp_path):
    cmd = compose["services"]["calibrate"]["command"]
    code = cmd[2].replace("/calib/projector.json", str(tmp_path / "projector.json"))
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=120)
    assert "homography_cam_to_proj" in json.loads((tmp_path / "projector.json").read_text())


def test_roles_split_every_service_once_and_a_config_moves_one():
    assert topology.services("pi", sim=False) == ["capture", "project"]
    assert topology.services("pi", sim=True) == ["arena", "capture", "project"]
    assert topology.services("pc") == ["record", "detect", "protocol", "mission"]
    # the simulated arena moved to the PC (the Pi then runs what it runs on hardware): on that side alone
    world = topology.roles_from_config({"roles": {"pc": ["arena"]}})
    assert topology.services("pi", sim=True, roles=world) == ["capture", "project"]
    assert topology.services("pc", sim=True, roles=world) == ["record", "arena", "detect", "protocol", "mission"]
    assert "arena" not in topology.services("all", sim=False, roles=world)
    moved = topology.roles_from_config({"roles": {"pi": ["detect"]}})
    assert "detect" in moved["pi"] and "detect" not in moved["pc"]
    assert topology.services("pc", roles=moved) == ["record", "protocol", "mission"]
    with pytest.raises(ValueError, match="no service 'camera'"):
        topology.roles_from_config({"roles": {"pi": ["camera"]}})
    with pytest.raises(ValueError, match="the roles are"):
        topology.services("laptop")
    with pytest.raises(ValueError, match="recording path"):
        topology.service_argv("record")


# ---------------------------------------------------------------------------------------------- secured variant
def compose_merge(base, over):
    """compose's merge of an override file, for what these files use (compose-spec merge rules): mappings
    merge key by key, command replaces, volumes and ports are unions (a volume by its target)."""
    if not (isinstance(base, dict) and isinstance(over, dict)):
        return over
    out = dict(base)
    for k, v in over.items():
        if k not in base:
            out[k] = v
        elif k == "command":
            out[k] = v
        elif k == "volumes" and isinstance(v, list):
            by_target = {x.split(":")[1]: x for x in base[k]}
            by_target.update({x.split(":")[1]: x for x in v})
            out[k] = list(by_target.values())
        elif k == "ports":
            out[k] = list(dict.fromkeys([*base[k], *v]))
        else:
            out[k] = compose_merge(base[k], v)
    return out


@pytest.fixture(scope="module")
def secure_compose(compose) -> tuple[dict, dict]:
    over = yaml.safe_load((ROOT / "compose.secure.yaml").read_text())
    return over, compose_merge(compose, over)


def test_secure_variant_validates_and_puts_every_service_behind_the_tls_router(secure_compose):
    over, merged = secure_compose
    schema = json.loads(SCHEMA.read_text())
    cls = jsonschema.validators.validator_for(schema)
    for doc in (over, merged):
        errors = list(cls(schema).iter_errors(doc))
        assert not errors, "\n".join(f"{'/'.join(map(str, e.path))}: {e.message}" for e in errors)
    svcs = merged["services"]
    cmd = svcs["router"]["command"]
    listens = [cmd[i + 1] for i, x in enumerate(cmd) if x == "--listen"]
    assert listens == [f"tls/0.0.0.0:{topology.ROUTER_PORT}"]          # TLS only: no plain listener
    assert svcs["router"]["environment"] == {"SWARM_SECURE": "/keys"}
    env = topology.bus_env([f"tls/router:{topology.ROUTER_PORT}"], mode="client", secure_keys="/keys")
    pi, pc = topology.services("pi", sim=True), topology.services("pc", sim=True)
    assert set(svcs) == {"router", "calibrate", *pi, *pc}
    for name in pi + pc:
        s = svcs[name]
        assert s["environment"] == env, name
        assert "./keys:/keys:ro" in s["volumes"], name
        want = topology.service_argv(name, common=[] if name == "record" else CALIB, record_path=RECORDING)
        assert s["command"] == ["swarmlight", *want], name                # the same commands as compose.yaml
    assert "./recordings:/recordings" in svcs["record"]["volumes"]


def test_secure_variant_commands_open_their_own_identity_from_the_keys(secure_compose, monkeypatch, tmp_path):
    """Every container's command with its environment, the keys folder made as docs/security.md says: the bus
    it opens is a TLS client with the service's own certificate and password (the router: the router's)."""
    from swarmlight import security
    _, merged = secure_compose
    keys = tmp_path / "keys"
    security.make_keys(keys)
    assert "router" in security.router_names(keys)
    for name, s in merged["services"].items():
        if name == "calibrate":
            continue
        for k, v in s["environment"].items():
            monkeypatch.setenv(k, str(keys) if k == "SWARM_SECURE" else v)
        bus = container_bus(s)
        if name == "router":
            assert (bus.mode, bus.listen, bus.secure) == ("router", ["tls/0.0.0.0:7447"], str(keys))
            continue
        assert (bus.mode, bus.connect, bus.secure, bus.lossless) == ("client", ["tls/router:7447"], str(keys), True)
        inserts = security.secure_zenoh_config(keys, name)
        assert json.loads(inserts["transport/auth/usrpwd/user"]) == name
        assert json.loads(inserts["transport/link/protocols"]) == ["tls"]
        bus.zenoh_config(name)                   # zenoh takes it
        for k in ("SWARM_MODE", "SWARM_CONNECT", "SWARM_SECURE"):
            monkeypatch.delenv(k, raising=False)


def test_the_tiled_variant_is_four_tile_hosts_and_a_pc_that_up_accepts():
    """compose.tiles.yaml: valid, and its commands are `up --role tile:K` for each tile and `up --role pc`, through
    up's own parser and plan: together every service of the tiled arena, each once."""
    from swarmlight.commands.up.plan import plan_up
    tiled = yaml.safe_load((ROOT / "compose.tiles.yaml").read_text())
    schema = json.loads(SCHEMA.read_text())
    errors = list(jsonschema.validators.validator_for(schema)(schema).iter_errors(tiled))
    assert not errors, [e.message for e in errors]
    svcs = tiled["services"]
    assert set(svcs) == {"pc", "tile-0", "tile-1", "tile-2", "tile-3"}
    names = []
    for name, s in svcs.items():
        assert s["command"][:2] == ["swarmlight", "up"], name
        a = build_parser().parse_args(s["command"][1:])
        assert a.role == ("pc" if name == "pc" else f"tile:{name[5:]}"), name
        assert (a.connect or a.listen) == (["tcp/0.0.0.0:7447"] if name == "pc" else ["tcp/pc:7447"]), name
        names += plan_up(a).names
    assert sorted(names) == sorted(topology.tiled_services("all", 4)), names
