"""A probe outside swarmlight's own code (raw zenoh-python and msgpack only) against a secured bus:
`python tests/probe_secure.py KEYS_DIR PORT [PORT...]` prints one JSON line of what each attempt got.

On every port: a plain tcp/ client, a plain peer, a TLS client with the CA but no certificate. On the ports
where TLS works: the application identity (keys/app.json5) publishing the bit schedule and a command, and the
status identity (keys/status.json5) asking who is alive and listening to robot status."""
from __future__ import annotations

import json
import sys
import time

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


def main() -> None:
    keys, ports = sys.argv[1], [int(p) for p in sys.argv[2:]]
    out: dict = {}
    for port in ports:
        tcp, tls = f"tcp/127.0.0.1:{port}", f"tls/127.0.0.1:{port}"
        r = out[port] = {
            "plain client": attempt(config("client", tcp)),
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
