"""`swarmlight keys make DIR`: a certificate authority, the router's and every service's and application's
certificates, a users file and a zenoh config per identity (docs/security.md). `swarmlight keys add DIR NAME`:
one more identity from the same authority."""
from __future__ import annotations

import sys

from .. import security


def cmd_make(a) -> int:
    try:
        made = security.make_keys(a.dir, hosts=a.host or None, apps=a.app or list(security.DEFAULT_APPS),
                                  days=a.days, force=a.force)
    except security.KeysError as e:
        print(f"keys make: {e}", file=sys.stderr)
        return 2
    hosts = a.host or security.default_hosts()
    print(f"keys in {a.dir}: CA, router (valid for {', '.join(hosts)}), "
          f"{len(made) - 1} identities; zenoh configs: " + " ".join(p.name for p in made))
    return 0


def cmd_add(a) -> int:
    try:
        path = security.add_identity(a.dir, a.name, days=a.days)
    except security.KeysError as e:
        print(f"keys add: {e}", file=sys.stderr)
        return 2
    print(f"{a.name}: {path} (restart the router: its users file and access control changed)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("keys", help="make the certificates and users of a secured bus")
    ks = p.add_subparsers(dest="keys_command", metavar="ACTION", required=True)
    m = ks.add_parser("make", help="a new CA and every identity in DIR")
    m.add_argument("dir", help="the keys folder to make (new, or --force)")
    m.add_argument("--host", action="append", metavar="NAME_OR_IP",
                   help="a name or address the router is reached at (repeatable; default: localhost, 127.0.0.1, "
                        "::1, router, this host's name)")
    m.add_argument("--app", action="append", metavar="NAME",
                   help="an application identity, allowed to publish swarm/app/command (repeatable; default: app)")
    m.add_argument("--days", type=int, default=730, help="validity of every certificate (default 730)")
    m.add_argument("--force", action="store_true", help="replace the keys already in DIR")
    m.set_defaults(func=cmd_make)
    ad = ks.add_parser("add", help="one more identity (service or application) signed by DIR's CA")
    ad.add_argument("dir", help="a keys folder made by `keys make`")
    ad.add_argument("name", help="the new identity (letters, digits, '-', '_', '.')")
    ad.add_argument("--days", type=int, default=730, help="validity of its certificate, days")
    ad.set_defaults(func=cmd_add)
