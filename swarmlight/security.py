"""A secured bus: zenoh TLS with mutual certificates, user/password authentication and access control.

One folder of keys (made by `swarmlight keys make DIR`) holds everything:

    ca.pem  ca-key.pem           the certificate authority (keep ca-key.pem off the robots' network)
    router.pem  router-key.pem   the router's certificate (its names: --host) and key
    users.txt                    the router's user:password dictionary (zenoh transport/auth/usrpwd)
    NAME.pem  NAME-key.pem       one client certificate per identity (common name = NAME)
    NAME.secret                  NAME's password
    NAME.json5                   a ready zenoh config for NAME (router.json5 for the router): --zenoh-config

An identity is a service name (SERVICE_PUBLISHES) or an application (any other name). The router's access
control lets each identity publish only its own topics (PUBLISHES below): only protocol the bit schedule and
robot commands (swarm/protocol/**), only project the projector frames, applications only command requests and
the charging zone's switch (swarm/app/oven; the live view only commands).
Everyone authenticated may subscribe to swarm/** and use liveliness; anything else is denied.

Checked against eclipse-zenoh 1.10's config (zenoh.Config().get_json of "transport/link/tls",
"transport/auth" and "access_control", and DEFAULT_CONFIG.json5 of that release).
"""
from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
import socket
from pathlib import Path

from . import topics

# What each service identity may publish (put), besides swarm/telemetry/<name>.
SERVICE_PUBLISHES: dict[str, list[str]] = {
    "arena": ["swarm/arena/**"],
    "capture": ["swarm/capture/**"],
    "detect": ["swarm/detect/**"],
    "protocol": ["swarm/protocol/**"],          # the bit schedule (the robots' commands), link events, status
    "project": ["swarm/project/**"],            # projector frames
    "mission": ["swarm/mission/**", topics.APP_COMMAND],    # the default mission is an application
    "record": ["swarm/record/**"],
    "status": [],
    "up": ["swarm/up/**"],
    "calibrate": [topics.APP_BOARD],            # `calibrate projector --live` has the projector show a board
}
APP_PUBLISHES = [topics.APP_COMMAND, topics.APP_OVEN]   # commands; the charging zone (the oven) on/off
READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
LIVELINESS = topics.ALIVE_PREFIX
ROUTER = "router"
DEFAULT_APPS = ("app", "view")     # view: the live view (`swarmlight view`) sends the page's commands


class KeysError(ValueError):
    pass


def publishes(identity: str) -> list[str]:
    """The key expressions IDENTITY may publish on."""
    if identity in SERVICE_PUBLISHES:
        return SERVICE_PUBLISHES[identity] + [topics.telemetry(identity)]
    if identity == "view":          # the live view sends the page's commands, nothing else
        return [topics.APP_COMMAND]
    return list(APP_PUBLISHES)


def access_control(identities: list[str]) -> dict:
    """zenoh's access_control section for the router: default deny; per identity (certificate common name AND
    user name) its own puts and liveliness token; for all of them reading swarm/** and liveliness."""
    ids = sorted(set(identities))
    if not ids:
        raise KeysError("access control needs at least one identity")
    rules = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"], "messages": READ_MESSAGES,
         "key_exprs": ["swarm/**"]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "delete", "liveliness_token", "reply"], "key_exprs": ["swarm/**"]},
        {"id": "liveliness-replies", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["reply"],
         "key_exprs": [f"{LIVELINESS}/**"]},
    ]
    subjects, policies = [], [{"id": "everyone", "rules": ["read", "deliver", "liveliness-replies"],
                               "subjects": [f"id-{i}" for i in ids]}]
    for i in ids:
        rules.append({"id": f"publish-{i}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": publishes(i)})
        rules.append({"id": f"alive-{i}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"], "key_exprs": [f"{LIVELINESS}/{i}/**"]})
        subjects.append({"id": f"id-{i}", "cert_common_names": [i], "usernames": [i]})
        policies.append({"id": f"policy-{i}", "rules": [f"publish-{i}", f"alive-{i}"], "subjects": [f"id-{i}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# ---------------------------------------------------------------------------------------------- zenoh config
def _need(path: Path) -> str:
    if not path.is_file():
        raise KeysError(f"{path} does not exist (make the keys with `swarmlight keys make {path.parent}`)")
    return str(path.resolve())


def read_users(keys: str | Path) -> dict[str, str]:
    path = Path(keys) / "users.txt"
    _need(path)
    users = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        user, sep, pwd = line.partition(":")
        if not sep or not user or not pwd:
            raise KeysError(f"{path} line {n}: expected user:password")
        users[user] = pwd
    return users


def secure_zenoh_config(keys: str | Path, identity: str) -> dict[str, str]:
    """The zenoh config inserts (path -> JSON5 value) that secure a session of IDENTITY ("router" for the
    router) with the keys folder KEYS. Apply each with zenoh.Config.insert_json5(path, value)."""
    d = Path(keys)
    ca = _need(d / "ca.pem")
    out = {"transport/link/protocols": ["tls"], "scouting/multicast/enabled": False,
           "transport/link/tls/root_ca_certificate": ca,
           "transport/link/tls/enable_mtls": True,        # both sides: zenoh sends a client certificate only then
           "transport/link/tls/verify_name_on_connect": True,
           "transport/link/tls/close_link_on_expiration": True}
    if identity == ROUTER:
        users = read_users(d)
        out.update({"transport/link/tls/listen_certificate": _need(d / "router.pem"),
                    "transport/link/tls/listen_private_key": _need(d / "router-key.pem"),
                    "transport/auth/usrpwd/dictionary_file": _need(d / "users.txt"),
                    "access_control": access_control(list(users))})
    else:
        secret = Path(_need(d / f"{identity}.secret")).read_text().strip()
        out.update({"transport/link/tls/connect_certificate": _need(d / f"{identity}.pem"),
                    "transport/link/tls/connect_private_key": _need(d / f"{identity}-key.pem"),
                    "transport/auth/usrpwd/user": identity,
                    "transport/auth/usrpwd/password": secret,
                    "listen/endpoints": []})       # a secured service accepts no connection: all goes via the router
    return {k: json.dumps(v) for k, v in out.items()}


def zenoh_config_document(inserts: dict[str, str]) -> dict:
    """The inserts as one nested config document (what NAME.json5 holds)."""
    doc: dict = {}
    for path, value in inserts.items():
        node = doc
        *parents, last = path.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = json.loads(value)
    return doc


def write_zenoh_config(keys: str | Path, identity: str) -> Path:
    d = Path(keys)
    path = d / f"{identity}.json5"
    doc = zenoh_config_document(secure_zenoh_config(d, identity))
    _write(path, f"// zenoh config for {identity}, made by `swarmlight keys` from {d.resolve()}\n"
           + json.dumps(doc, indent=2) + "\n", private=True)
    return path


# ---------------------------------------------------------------------------------------------- certificates
def _write(path: Path, data: str | bytes, private: bool = False) -> None:
    mode = 0o600 if private else 0o644
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
    os.chmod(path, mode)


def _key():
    from cryptography.hazmat.primitives.asymmetric import ec
    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _load_ca(d: Path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    cert = x509.load_pem_x509_certificate(Path(_need(d / "ca.pem")).read_bytes())
    key = serialization.load_pem_private_key(Path(_need(d / "ca-key.pem")).read_bytes(), None)
    return cert, key


def _cert(name: str, key, issuer_cert, issuer_key, days: int, ca: bool = False, hosts: list[str] = ()):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "swarmlight"),
                         x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = datetime.datetime.now(datetime.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(subject)
         .issuer_name(subject if issuer_cert is None else issuer_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(hours=1)).not_valid_after(now + datetime.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True))
    if ca:
        b = b.add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                          content_commitment=False, key_encipherment=False, data_encipherment=False,
                                          key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
    else:
        names = []
        for h in [name, *hosts]:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(h)))
            except ValueError:
                names.append(x509.DNSName(h))
        b = (b.add_extension(x509.SubjectAlternativeName(list(dict.fromkeys(names))), critical=False)
             .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                   ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
             .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                          content_commitment=False, key_encipherment=False, data_encipherment=False,
                                          key_agreement=False, encipher_only=False, decipher_only=False),
                            critical=True))
    return b.sign(issuer_key if issuer_key is not None else key, hashes.SHA256())


def _pem_cert(cert) -> bytes:
    from cryptography.hazmat.primitives import serialization
    return cert.public_bytes(serialization.Encoding.PEM)


def _check_name(name: str) -> None:
    if not name or not all(c.isalnum() or c in "-_." for c in name) or name in (ROUTER, "ca", "users"):
        raise KeysError(f"identity {name!r}: use letters, digits, '-', '_' or '.', and not router/ca/users")


def add_identity(keys: str | Path, name: str, days: int = 730) -> Path:
    """A client certificate, key and password for NAME (a service or an application), signed by the folder's
    CA; NAME is added to users.txt, and router.json5 is rewritten (the router must be restarted to see it)."""
    _check_name(name)
    d = Path(keys)
    ca_cert, ca_key = _load_ca(d)
    key = _key()
    _write(d / f"{name}-key.pem", _pem_key(key), private=True)
    _write(d / f"{name}.pem", _pem_cert(_cert(name, key, ca_cert, ca_key, days)))
    secret = secrets.token_urlsafe(24)
    _write(d / f"{name}.secret", secret + "\n", private=True)
    users = read_users(d) if (d / "users.txt").exists() else {}
    users[name] = secret
    _write(d / "users.txt", "".join(f"{u}:{p}\n" for u, p in users.items()), private=True)
    write_zenoh_config(d, name)
    if (d / "router.pem").exists():
        write_zenoh_config(d, ROUTER)
    return d / f"{name}.json5"


def default_hosts() -> list[str]:
    return ["localhost", "127.0.0.1", "::1", "router", socket.gethostname()]


def make_keys(keys: str | Path, hosts: list[str] | None = None, apps: list[str] | None = None,
              services: list[str] | None = None, days: int = 730, force: bool = False) -> list[Path]:
    """A new CA, the router's certificate (valid for HOSTS), one identity per service and application,
    users.txt and a zenoh config per identity. Refuses to overwrite an existing CA unless force."""
    d = Path(keys)
    d.mkdir(parents=True, exist_ok=True)
    if (d / "ca.pem").exists() and not force:
        raise KeysError(f"{d / 'ca.pem'} exists: use another folder, or --force to replace every key in it")
    (d / "users.txt").unlink(missing_ok=True)
    ca_key = _key()
    ca_cert = _cert("swarmlight CA", ca_key, None, None, days, ca=True)
    _write(d / "ca-key.pem", _pem_key(ca_key), private=True)
    _write(d / "ca.pem", _pem_cert(ca_cert))
    rkey = _key()
    _write(d / "router-key.pem", _pem_key(rkey), private=True)
    _write(d / "router.pem", _pem_cert(_cert(ROUTER, rkey, ca_cert, ca_key, days,
                                             hosts=hosts if hosts is not None else default_hosts())))
    names = list(services if services is not None else SERVICE_PUBLISHES) + list(apps if apps is not None
                                                                                 else DEFAULT_APPS)
    made = [add_identity(d, n, days) for n in dict.fromkeys(names)]
    return [write_zenoh_config(d, ROUTER), *made]


# ---------------------------------------------------------------------------------------------- checks
def router_names(keys: str | Path) -> list[str]:
    """The names and addresses router.pem is valid for (its subject alternative names)."""
    from cryptography import x509
    path = Path(_need(Path(keys) / "router.pem"))
    try:
        cert = x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as e:      # unreadable, or not a certificate: named, not a traceback
        why = " ".join(str(e).split())
        raise KeysError(f"--secure {keys}: {path.name} does not load ({type(e).__name__}: {why}); make the keys "
                        f"again with `swarmlight keys make`") from None
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:     # a certificate, but not a router's (the CA's, say)
        raise KeysError(f"--secure {keys}: {path.name} names no host (no subject alternative names): not the "
                        f"router certificate `swarmlight keys make` makes; make the keys again") from None
    return [str(n.value) for n in san]


def check_keys(keys: str | Path, identities: list[str], router: bool) -> None:
    """Raise KeysError naming what KEYS lacks for a router (if ROUTER) and the client IDENTITIES."""
    d = Path(keys)
    if not d.is_dir():
        raise KeysError(f"--secure {keys}: no such keys folder (make one with `swarmlight keys make {keys}`)")
    need = ["ca.pem", *(["router.pem", "router-key.pem", "users.txt"] if router else [])]
    for i in identities:
        need += [f"{i}.pem", f"{i}-key.pem", f"{i}.secret"]
    missing = [n for n in need if not (d / n).is_file()]
    if missing:
        raise KeysError(f"--secure {keys}: missing {', '.join(missing)} (make the keys with `swarmlight keys make "
                        f"DIR`, one more identity with `swarmlight keys add {keys} NAME`)")
    if router:
        unknown = [i for i in identities if i not in read_users(d)]
        if unknown:
            raise KeysError(f"--secure {keys}: {', '.join(unknown)} not in users.txt: the router would refuse "
                            f"{'them' if len(unknown) > 1 else 'it'} (`swarmlight keys add {keys} NAME`)")
