"""The secured bus on loopback, with keys made in the test: mutual TLS, user/password, access control."""
from __future__ import annotations

import json
import os
import stat
import time

import pytest

from swarmlight import security
from swarmlight.bus import Bus, BusConfig, BusError, zenoh
from swarmlight.cli import main

from conftest import free_port, wait_until

ACL_LOG = "warn,zenoh::net::routing::interceptor::access_control=trace"
SCHEDULE = {"stamp_ns": 1, "based_on_stamp_ns": 1, "horizon_frame": 2,
            "entries": [{"robot": 1, "first_frame": 2, "frames_per_bit": 1, "bits": [1, 0, 1], "kind": "packet",
                         "command_id": "c1"}]}
COMMAND = {"stamp_ns": 1, "tick_stamp_ns": None,
           "commands": [{"robot": 1, "left": 3, "right": 3, "duration_ms": 200, "layout": None, "request_id": "r1"}]}


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys")
    assert main(["keys", "make", str(d), "--host", "localhost", "--host", "127.0.0.1"]) == 0
    return d


@pytest.fixture
def router(keys, procs, monkeypatch):
    port = free_port()
    monkeypatch.setenv("RUST_LOG", ACL_LOG)
    p = procs.swarmlight("router", "--zenoh-config", str(keys / "router.json5"), "--listen",
                         f"tls/127.0.0.1:{port}", "--no-multicast", name="router")
    endpoint = f"tls/localhost:{port}"

    def up():
        assert p.poll() is None, procs.output(p)
        try:
            client(keys, "status", endpoint).close()
            return True
        except BusError:           # zenoh's error at open, named (swarmlight.bus)
            return False
    wait_until(up, 20, 0.2, "the secured router")
    monkeypatch.delenv("RUST_LOG")
    return endpoint, p


def client(keys, name: str, endpoint: str, config_file=None) -> Bus:
    return Bus(BusConfig(mode="client", connect=[endpoint], multicast=False,
                         config_file=str(config_file or keys / f"{name}.json5")), name)


def open_with(endpoint: str, inserts: dict[str, str]):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    for k, v in inserts.items():
        c.insert_json5(k, v)
    return zenoh.open(c)


def test_keys_make_every_identity_with_private_keys_and_acl(keys):
    users = security.read_users(keys)
    assert set(users) == set(security.SERVICE_PUBLISHES) | {"app", "view"}
    for name in users:
        for f in (f"{name}-key.pem", f"{name}.secret", f"{name}.json5"):
            assert stat.S_IMODE(os.stat(keys / f).st_mode) == 0o600, f
        doc = json.loads((keys / f"{name}.json5").read_text().split("\n", 1)[1])
        assert doc["transport"]["auth"]["usrpwd"]["user"] == name
        assert doc["transport"]["link"]["protocols"] == ["tls"]
    assert stat.S_IMODE(os.stat(keys / "ca-key.pem").st_mode) == 0o600
    acl = json.loads((keys / "router.json5").read_text().split("\n", 1)[1])["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"

    def who_may_put(key: str) -> set[str]:
        rules = {r["id"]: r for r in acl["rules"]}
        subj = {s["id"]: s for s in acl["subjects"]}
        out = set()
        for pol in acl["policies"]:
            for rid in pol["rules"]:
                r = rules[rid]
                if "put" in r["messages"] and "ingress" in r["flows"] and \
                        any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"]):
                    out |= {cn for s in pol["subjects"] for cn in subj[s]["cert_common_names"]}
        return out
    assert who_may_put("swarm/protocol/schedule") == {"protocol"}
    assert who_may_put("swarm/project/frame") == {"project"}
    assert who_may_put("swarm/app/command") == {"app", "mission", "view"}
    assert security.publishes("view") == ["swarm/app/command"]       # the live view: the page's commands only
    assert who_may_put("swarm/telemetry/detect") == {"detect"}
    assert who_may_put("swarm/capture/frame") == {"capture"}
    with pytest.raises(security.KeysError, match="exists"):
        security.make_keys(keys)
    with pytest.raises(security.KeysError, match="identity"):
        security.add_identity(keys, "bad name")


def test_clients_without_valid_credentials_cannot_connect(keys, router, tmp_path):
    endpoint, proc = router
    good = security.secure_zenoh_config(keys, "app")
    open_with(endpoint, good).close()                       # the control: the real app gets in
    no_cert = {k: v for k, v in good.items() if "connect_" not in k and "enable_mtls" not in k}
    other = tmp_path / "other"
    security.make_keys(other, hosts=["localhost"], apps=["app"], services=[])
    wrong_password = dict(good, **{"transport/auth/usrpwd/password": '"guess"'})
    no_password = {k: v for k, v in good.items() if "usrpwd" not in k}
    attempts = {"no client certificate": (endpoint, no_cert),
                "certificate from another CA": (endpoint, security.secure_zenoh_config(other, "app")),
                "wrong password": (endpoint, wrong_password),
                "no user/password": (endpoint, no_password),
                "plain tcp": (endpoint.replace("tls/localhost", "tcp/127.0.0.1"), {})}
    for what, (ep, inserts) in attempts.items():
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            open_with(ep, inserts).close()
            pytest.fail(f"a client with {what} connected")
    assert proc.poll() is None
    log = wait_until(lambda: (lambda t: t if "peer sent no certificates" in t else None)(
        open(proc.log_path, errors="replace").read()), 5, what="the router's refusal in its log")
    assert "peer sent no certificates" in log


def test_only_protocol_publishes_the_schedule_apps_publish_commands(keys, router):
    endpoint, proc = router
    seen: list[tuple[str, str]] = []
    project = client(keys, "project", endpoint)             # stands in for the projector
    project.subscribe("swarm/protocol/schedule", lambda t, m: seen.append((t, m["source"])))
    project.subscribe("swarm/app/command", lambda t, m: seen.append((t, m["source"])))
    proto_in: list[str] = []
    protocol = client(keys, "protocol", endpoint)
    protocol.subscribe("swarm/app/command", lambda t, m: proto_in.append(m["source"]))
    app = client(keys, "app", endpoint)
    # an app certificate with protocol's stolen password: it connects (both are valid), but matches no subject
    stolen = dict(json.loads((keys / "app.json5").read_text().split("\n", 1)[1]))
    stolen["transport"]["auth"]["usrpwd"] = {"user": "protocol", "password": (keys / "protocol.secret").read_text()
                                             .strip()}
    (keys / "stolen.json5").write_text(json.dumps(stolen))
    thief = client(keys, "thief", endpoint, keys / "stolen.json5")
    try:
        wait_until(lambda: protocol.put("swarm/protocol/schedule", SCHEDULE) and
                   ("swarm/protocol/schedule", "protocol") in seen, 10, 0.1, "protocol's schedule at project")
        seen.clear()
        for _ in range(20):
            app.put("swarm/protocol/schedule", SCHEDULE)
            thief.put("swarm/protocol/schedule", SCHEDULE)
            app.put("swarm/project/frame", {"stamp_ns": 1, "frame_index": 0, "width": 4, "height": 4, "spots": []})
        app.put("swarm/app/command", COMMAND)
        thief.put("swarm/app/command", COMMAND)
        # the app's command (sent after its schedules, at a lower priority, over the same links) arrives
        wait_until(lambda: ("swarm/app/command", "app") in seen and "app" in proto_in, 10, what="the app's command")
        protocol.put("swarm/protocol/schedule", SCHEDULE)
        wait_until(lambda: ("swarm/protocol/schedule", "protocol") in seen, 10, what="protocol's schedule")
        time.sleep(0.3)
        schedules_from = {src for t, src in seen if t == "swarm/protocol/schedule"}
        commands_from = [src for t, src in seen if t == "swarm/app/command"]
        assert schedules_from == {"protocol"}                # nothing of the app's or the thief's 40
        assert commands_from == ["app"]                      # the thief matches no subject: denied too
        assert proto_in == ["app"]
    finally:
        for b in (thief, app, protocol, project):
            b.close()
    log = open(proc.log_path, errors="replace").read()
    assert "CertCommonName(app)+Username(app)" in log
    assert "is unauthorized to Put (ingress) on swarm/protocol/schedule" in log
    assert "is unauthorized to Put (ingress) on swarm/project/frame" in log
    assert "did not match any configured ACL subject. Default permission `Deny`" in log   # the thief


def test_secure_option_joins_with_a_keys_folder(keys, router, procs):
    """`--secure KEYS --identity NAME` on any command: the same as that identity's zenoh config file."""
    endpoint, _ = router
    with Bus(BusConfig(mode="client", connect=[endpoint], multicast=False, secure=str(keys)), "protocol") as b:
        b.announce("protocol")
        p = procs.swarmlight("status", "--json", "--mode", "client", "--connect", endpoint, "--no-multicast",
                             "--secure", str(keys), "--identity", "status", name="status")
        assert p.wait(30) == 0, procs.output(p)
        assert any(r["service"] == "protocol" for r in json.loads(procs.output(p)))
    with pytest.raises(ValueError, match="identity"):
        BusConfig(mode="client", secure=str(keys)).zenoh_config()
