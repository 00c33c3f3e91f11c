"""A probe outside swarmlight's own code (raw zenoh-python, msgpack and urllib only) against a secured bus:
`python tests/probe_secure.py KEYS_DIR [--view-token T] PORT [PORT...]` prints one JSON line of what each
attempt got.

On every port: a plain tcp/ client (without credentials, and with the application's user and password), a plain
peer, a TLS client with the CA but no certificate, and HTTP requests for the live view's page, websocket, robot
table and command API without a token (with the view's token too, when given). On the ports where TLS works:
the application identity (keys/app.json5) publishing the bit schedule and a command, and the status identity
(keys/status.json5) asking who is alive and listening to robot status."""
from __future__ import annotations

import http.client
import json
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import msgpack
import zenoh


def config(mode: str, endpoint: str, path: str | None = None, **inserts) -> zenoh.Config:
    c = zenoh.Config.from_file(path) if path else zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    for k, v in inserts.items():
        c.insert_json5(k.replace("__", "/"), json.dumps(v))
    return c


def attempt(cfg: zenoh.Config, listen_s: float = 1.5) -> dict:
    """Open a session; if it opens, what it hears on swarm/** and who it finds alive."""
    try:
        s = zenoh.open(cfg)
    except zenoh.ZError as e:
        return {"session": False, "error": str(e)[:200]}
    got = []
    sub = s.declare_subscriber("swarm/**", lambda sample: got.append(str(sample.key_expr)))
    alive = [str(r.ok.key_expr) for r in s.liveliness().get("swarm/alive/**", timeout=1.0) if r.ok]
    time.sleep(listen_s)
    sub.undeclare()
    s.close()
    return {"session": True, "samples": len(got), "alive": len(alive)}


def ask_http(port: int, token: str | None = None) -> dict:
    """The HTTP status of the live view's page, websocket, robot table and command API ("no answer" where the
    port speaks no HTTP)."""
    got = {}
    for method, path in (("GET", "/"), ("GET", "/ws"), ("GET", "/api/robots"), ("POST", "/api/command")):
        body = json.dumps({"robot": 0, "left": 3, "right": 3, "ms": 200}).encode() if method == "POST" else None
        req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=body, method=method,
                                     headers={"Authorization": f"Bearer {token}"} if token else {})
        try:
            with urllib.request.urlopen(req, timeout=3) as resp:
                got[f"{method} {path}"] = resp.status
        except urllib.error.HTTPError as e:
            got[f"{method} {path}"] = e.code
        except (OSError, ValueError, http.client.HTTPException) as e:   # not HTTP (a zenoh port), reset, timed out
            got[f"{method} {path}"] = f"no answer: {type(e).__name__}"
    return got


def main() -> None:
    args = sys.argv[1:]
    keys, token = args.pop(0), None
    if args[0] == "--view-token":
        token = args[1]
        args = args[2:]
    ports = [int(p) for p in args]
    app_password = (Path(keys) / "app.secret").read_text().strip()
    out: dict = {}
    for port in ports:
        tcp, tls = f"tcp/127.0.0.1:{port}", f"tls/127.0.0.1:{port}"
        r = out[port] = {
            "http without token": ask_http(port),
            **({"http with the view's token": ask_http(port, token)} if token else {}),
            "plain client": attempt(config("client", tcp)),
            "plain client with a password": attempt(config("client", tcp, transport__auth__usrpwd__user="app",
                                                           transport__auth__usrpwd__password=app_password)),
            "plain peer": attempt(config("peer", tcp)),
            "tls without certificate": attempt(config("client", tls, transport__link__tls__root_ca_certificate=
                                                      f"{keys}/ca.pem")),
        }
        try:
            app = zenoh.open(config("client", tls, f"{keys}/app.json5"))
        except zenoh.ZError as e:
            r["app"] = {"session": False, "error": str(e)[:200]}
            continue
        schedule = {"seq": 0, "stamp_ns": 1, "source": "probe-app", "based_on_stamp_ns": 1, "horizon_frame": 2,
                    "entries": [{"robot": 0, "first_frame": 2, "frames_per_bit": 1, "bits": [1, 0, 1],
                                 "kind": "packet", "command_id": "probe"}]}
        command = {"seq": 0, "stamp_ns": 1, "source": "probe-app", "tick_stamp_ns": None,
                   "commands": [{"robot": 0, "left": 3, "right": 3, "duration_ms": 200, "layout": None,
                                 "request_id": "probe-command"}]}
        for i in range(20):
            app.put("swarm/protocol/schedule", msgpack.packb(dict(schedule, seq=i)))
        app.put("swarm/app/command", msgpack.packb(command))
        time.sleep(0.5)
        app.close()
        r["app"] = {"session": True}
        r["status identity"] = attempt(config("client", tls, f"{keys}/status.json5"))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
