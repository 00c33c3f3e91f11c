"""The bus: the one module that imports zenoh.

A session from one config (BusConfig), typed publish and subscribe of our messages, validation at the
boundary (a malformed payload is counted per topic, reported at most once a second, and dropped),
liveliness tokens for `swarmlight status`, and the QoS of every topic in one table (QOS below).
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import re
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterator

import zenoh

from . import logs, messages, topics


# ---------------------------------------------------------------------------------------------- QoS
@dataclass(frozen=True)
class QoS:
    congestion: str      # "block": the publisher waits, nothing is lost; "drop": stale samples may be skipped
    priority: str
    express: bool = False
    why: str = ""


# Which topic gets what, and why. Reliability is RELIABLE everywhere (the transport retransmits);
# congestion control decides what happens when a queue is full.
QOS: dict[str, QoS] = {
    topics.CAPTURE_FRAME: QoS("drop", "DATA_HIGH", why="a live frame is worth nothing once a newer one exists; "
                              "lossless in lockstep"),
    topics.ARENA_FRAME: QoS("drop", "DATA_HIGH", why="as camera frames; lossless in lockstep"),
    topics.DETECT_MARKERS: QoS("block", "INTERACTIVE_HIGH", why="small; protocol and project need every one"),
    topics.DETECT_LEDS: QoS("block", "INTERACTIVE_HIGH", True, why="tiny; the checksum colour's way to the "
                            "protocol, sent at once"),
    topics.PROTOCOL_SCHEDULE: QoS("block", "REAL_TIME", True, why="the bit schedule must never be lost: a lost "
                                  "entry corrupts a packet; highest priority, sent at once"),
    topics.PROJECT_FRAME: QoS("block", "INTERACTIVE_HIGH", why="what the projector showed: the arena and the "
                              "recording need every frame"),
    topics.PROTOCOL_LINK: QoS("block", "INTERACTIVE_LOW", why="link events are the record of every packet"),
    topics.PROTOCOL_STATUS: QoS("block", "DATA", why="small, once a camera frame"),
    topics.APP_COMMAND: QoS("block", "INTERACTIVE_LOW", why="a command request must not vanish"),
    topics.APP_BOARD: QoS("block", "INTERACTIVE_LOW", why="calibration: show or hide the board, once"),
    topics.APP_CALIBRATION: QoS("block", "INTERACTIVE_LOW", why="a new projector calibration, once"),
    topics.APP_OVEN: QoS("block", "INTERACTIVE_LOW", why="the charging zone on or off: a robot docked for it"),
    topics.ARENA_TRUTH: QoS("block", "DATA", why="ground truth: every link figure is checked against it"),
    topics.FUSE_MARKERS: QoS("block", "INTERACTIVE_HIGH", why="the tiles' detections as one: as detections"),
}
TELEMETRY_QOS = QoS("drop", "DATA_LOW", why="measurements: a skipped sample costs nothing")
CONFIG_QOS = QoS("block", "DATA", why="published once; replay needs it")


def qos_for(topic: str, lossless: bool = False) -> QoS:
    topic = topics.untile(topic)      # a tile's stream has its untiled topic's QoS
    if topic in QOS:
        q = QOS[topic]
        if lossless and q.congestion == "drop":
            return QoS("block", q.priority, q.express, q.why)
        return q
    return TELEMETRY_QOS if topic.startswith(topics.TELEMETRY_PREFIX) else CONFIG_QOS


# ---------------------------------------------------------------------------------------------- errors
class BusError(RuntimeError):
    """The bus could not open: an endpoint malformed or taken, no router where one must be, TLS keys that do not
    load. The message names what is wrong and what to do, in one line (`swarmlight` prints it, exit 2)."""


HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")   # zenoh links whose address is HOST:PORT


def check_endpoint(endpoint: str, option: str) -> None:
    """Raise BusError unless ENDPOINT is PROTOCOL/ADDRESS with, for the HOST:PORT links, a host and a port
    0..65535 (zenoh's own message for a malformed one is a parse error deep in its config). Other links
    (unixsock-stream/PATH, serial/...) are left to zenoh."""
    proto, slash, rest = endpoint.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    example = f"e.g. {option} tcp/127.0.0.1:7447"
    if not slash or not proto or not address:
        raise BusError(f"{option} {endpoint}: a zenoh endpoint is PROTOCOL/HOST:PORT ({example})")
    if proto not in HOST_PORT_PROTOCOLS:
        return
    host, colon, port = address.rpartition(":")
    if not colon or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise BusError(f"{option} {endpoint}: {proto}/ needs HOST:PORT with a port 0..65535 ({example})")


def explain_open_error(e: Exception, config: "BusConfig") -> str:
    """zenoh's error at open, as what went wrong and what to do (its own words kept at the end)."""
    said = re.sub(r" at \S+\.rs:\d+\.?", "", " ".join(str(e).split())).rstrip("!. ")  # its source's lines left out
    low = said.lower()
    if "address already in use" in low or "addrinuse" in low:
        taken = [x for x in config.listen if x.rpartition(":")[2] in said] or config.listen
        return (f"{', '.join(taken) or 'the listen endpoint'} is in use by another program (another `swarmlight "
                f"up` or router?): stop it, or listen on another port (--listen tcp/HOST:PORT) [zenoh: {said}]")
    if "cannot assign requested address" in low or "addrnotavailable" in low:
        return (f"{', '.join(config.listen)}: no network interface of this machine has that address: listen on "
                f"one of its own (or 0.0.0.0) [zenoh: {said}]")
    if "unable to connect" in low:
        where = ", ".join(config.connect) or "the connect endpoints"
        if config.secure:       # a secured router refuses a client it does not know the same way
            return (f"no router let this session in at {where}: none answers there, or it refused these keys "
                    f"(--secure {config.secure}: the router's own keys folder, an identity it knows?) [zenoh: {said}]")
        return (f"no router answers at {where}: start it (`swarmlight up` or `swarmlight router`), or check the "
                f"address and port [zenoh: {said}]")
    if config.secure and any(w in low for w in ("tls", "cert", "pem", "key", "no such file", "permission")):
        return (f"--secure {config.secure}: its keys do not load (unreadable, or not a certificate or key): make "
                f"them again with `swarmlight keys make` [zenoh: {said}]")
    if config.config_file and ("json5" in low or "config" in low):
        return f"--zenoh-config {config.config_file} is not a zenoh config zenoh accepts [zenoh: {said}]"
    return f"the bus did not open [zenoh: {said}]"


# ---------------------------------------------------------------------------------------------- config
@dataclass
class BusConfig:
    mode: str = "peer"                       # peer | client | router
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    multicast: bool = True                   # zenoh's multicast scouting (off in tests and `up`)
    config_file: str | None = None           # a zenoh JSON5 config file; the options above override it
    lossless: bool = False                   # lockstep: camera frames block instead of dropping
    validate_out: bool = True                # validate what we publish, too (cheap; catches our own bugs)
    secure: str | None = None                # a keys folder (`swarmlight keys make`): TLS, mTLS, user/password
    identity: str | None = None              # whose keys (default: the service's name; the router's for a router)
    connect_timeout_s: float | None = None   # a client: wait this long for its router (zenoh's default: not at all)

    def zenoh_config(self, name: str | None = None) -> "zenoh.Config":
        cfg = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"bus mode must be peer, client or router, not {self.mode!r}")
        for option, endpoints in (("--connect", self.connect), ("--listen", self.listen)):
            for e in endpoints:
                check_endpoint(e, option)
        cfg.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            cfg.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            cfg.insert_json5("listen/endpoints", json.dumps(self.listen))
        if not self.multicast:
            cfg.insert_json5("scouting/multicast/enabled", "false")
        if self.connect_timeout_s is not None:
            cfg.insert_json5("connect/timeout_ms", json.dumps(int(self.connect_timeout_s * 1000)))
        if self.secure:
            from .security import secure_zenoh_config
            who = "router" if self.mode == "router" else (self.identity or name)
            if not who:
                raise ValueError("--secure needs an identity: give --identity NAME")
            for k, v in secure_zenoh_config(self.secure, who).items():
                cfg.insert_json5(k, v)
        return cfg

    def as_args(self) -> list[str]:
        """The command-line options that recreate this config (for starting child services)."""
        out = ["--mode", self.mode]
        for e in self.connect:
            out += ["--connect", e]
        for e in self.listen:
            out += ["--listen", e]
        if not self.multicast:
            out.append("--no-multicast")
        if self.config_file:
            out += ["--zenoh-config", self.config_file]
        if self.lossless:
            out.append("--lossless")
        if self.secure:
            out += ["--secure", self.secure]
        return out


def add_bus_args(p: argparse.ArgumentParser, secure_help: str | None = None) -> None:
    """The bus options every command that joins the bus takes; SECURE_HELP: what --secure does in this command
    (`up` hosts the router itself), else a client's."""
    g = p.add_argument_group("bus (zenoh)")
    g.add_argument("--mode", choices=("peer", "client", "router"), default=os.environ.get("SWARM_MODE", "peer"),
                   help="how this session joins zenoh: peer (finds the others), client (through a router), router "
                        "(env SWARM_MODE)")
    g.add_argument("--connect", action="append", default=_env_list("SWARM_CONNECT"), metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)")
    g.add_argument("--listen", action="append", default=_env_list("SWARM_LISTEN"), metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    g.add_argument("--no-multicast", dest="multicast", action="store_false",
                   default=os.environ.get("SWARM_MULTICAST", "1") not in ("0", "false", "off"),
                   help="turn multicast scouting off (then give --connect or --listen)")
    g.add_argument("--zenoh-config", default=os.environ.get("SWARM_ZENOH_CONFIG"), metavar="FILE.json5",
                   help="a zenoh JSON5 config file (the options above override it)")
    g.add_argument("--lossless", action="store_true", help="camera frames block instead of dropping (lockstep)")
    g.add_argument("--secure", metavar="KEYS_DIR", default=os.environ.get("SWARM_SECURE"),
                   help=secure_help or "join a secured bus with the keys made by `swarmlight keys make` (TLS, "
                        "mutual certificates, user/password): as a client (--mode client) of the router at a tls/ "
                        "--connect endpoint (env SWARM_SECURE)")
    g.add_argument("--identity", default=os.environ.get("SWARM_IDENTITY"),
                   help="whose keys to use with --secure (default: the service's own name; env SWARM_IDENTITY)")


def _env_list(name: str) -> list[str]:
    v = os.environ.get(name, "")
    return [x for x in v.split(",") if x]


def bus_config_from_args(a: argparse.Namespace) -> BusConfig:
    return BusConfig(mode=a.mode, connect=list(a.connect or []), listen=list(a.listen or []),
                     multicast=a.multicast, config_file=a.zenoh_config, lossless=getattr(a, "lossless", False),
                     secure=getattr(a, "secure", None), identity=getattr(a, "identity", None))


# ---------------------------------------------------------------------------------------------- bus
class Publisher:
    """Publishes messages of one topic: adds seq (from 0) and source, validates, packs."""

    def __init__(self, bus: "Bus", topic: str):
        self.topic, self.bus, self.seq = topic, bus, 0
        q = qos_for(topic, bus.config.lossless)
        self._pub = bus.session.declare_publisher(
            topic, congestion_control=getattr(zenoh.CongestionControl, q.congestion.upper()),
            priority=getattr(zenoh.Priority, q.priority), express=q.express,
            reliability=zenoh.Reliability.RELIABLE)

    def put(self, msg: dict, attachment: bytes | None = None) -> dict:
        """ATTACHMENT: zenoh's, beside the payload (not recorded): a config's lifetime (service.publish_config)."""
        out = {"seq": self.seq, "stamp_ns": msg.get("stamp_ns", time.time_ns()), "source": self.bus.name}
        out.update({k: v for k, v in msg.items() if k not in ("seq", "source", "stamp_ns")})
        if self.bus.config.validate_out:
            messages.validate(self.topic, out)
        self._pub.put(messages.pack(out), attachment=attachment)
        self.seq += 1
        return out

    def wait_matched(self, timeout_s: float) -> bool:
        """Wait until some subscriber matches this topic (declarations travel asynchronously)."""
        deadline = time.monotonic() + timeout_s
        while not self._pub.matching_status.matching:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def put_raw(self, payload: bytes, attachment: bytes | None = None) -> None:
        """Publish bytes as they are (replay republishes recorded messages unchanged)."""
        self._pub.put(payload, attachment=attachment)


class Bus:
    """One zenoh session with our typed publish/subscribe. Use as a context manager."""

    def __init__(self, config: BusConfig, name: str):
        self.config, self.name = config, name
        try:
            self.session = zenoh.open(config.zenoh_config(name))
        except zenoh.ZError as e:        # every bus error at open: named, with what to do (BusError)
            raise BusError(explain_open_error(e, config)) from None
        self.rejected: Counter[str] = Counter()
        self._last_report = 0.0
        self._pubs: dict[str, Publisher] = {}
        self._subs: list = []
        self._token = None
        self.started_ns = time.time_ns()
        self.closed = False

    # -- publish
    def publisher(self, topic: str) -> Publisher:
        if topic not in self._pubs:
            self._pubs[topic] = Publisher(self, topic)
        return self._pubs[topic]

    def put(self, topic: str, msg: dict) -> dict:
        return self.publisher(topic).put(msg)

    # -- subscribe
    def subscribe(self, keyexpr: str, handler: Callable[[str, dict], None], raw: bool = False) -> object:
        """handler(topic, message) for every valid message; invalid ones are counted and dropped.
        raw=True: handler(topic, payload_bytes, sample) without decoding (the recorder).
        Returns the subscription, for `unsubscribe` (else it lasts as long as the bus)."""
        def on_sample(sample: "zenoh.Sample") -> None:
            topic = str(sample.key_expr)
            payload = sample.payload.to_bytes()
            if raw:
                handler(topic, payload, sample)
                return
            try:
                msg = messages.decode(topic, payload)
            except messages.MessageError as e:
                self._reject(topic, str(e))
                return
            try:
                handler(topic, msg)
            except Exception as e:  # a handler bug must not kill zenoh's thread silently
                self._reject(topic, f"handler failed: {type(e).__name__}: {e}")
        sub = self.session.declare_subscriber(keyexpr, on_sample)
        self._subs.append(sub)
        return sub

    def unsubscribe(self, sub: object) -> None:
        """End a subscription made by `subscribe`: the router stops sending its messages here."""
        self._subs.remove(sub)
        sub.undeclare()

    def inbox(self, keyexprs: list[str], latest_only: tuple[str, ...] = ()) -> "Inbox":
        """One queue over several subscriptions: the service's single loop reads it."""
        box = Inbox(latest_only)
        for k in keyexprs:
            self.subscribe(k, box.push)
        return box

    def _reject(self, topic: str, why: str) -> None:
        self.rejected[topic] += 1
        now = time.monotonic()
        if now - self._last_report >= 1.0:
            self._last_report = now
            total = sum(self.rejected.values())
            logs.get(self.name).warning("dropped a bad message on %s: %s (%d on this topic, %d in all)", topic, why,
                                        self.rejected[topic], total)

    # -- liveliness
    def announce(self, service: str | None = None) -> None:
        """Declare this service alive: swarm/alive/<service>/<host>/<pid>/<start_ns>."""
        service = service or self.name
        key = f"{topics.ALIVE_PREFIX}/{service}/{socket.gethostname()}/{os.getpid()}/{self.started_ns}"
        self._token = self.session.liveliness().declare_token(key)

    def alive(self, timeout_s: float = 1.0, want: list[str] | None = None) -> list[dict]:
        """Every live service: [{service, host, pid, started_ns, uptime_s}], gathered for timeout_s (or until
        every service in WANT is seen).

        A liveliness subscriber with history (the tokens that exist, then their changes) beside a liveliness
        query: a peer's query sent right after zenoh.open is answered from the token declarations the peer
        has received so far, and those arrive after open returns (docs/realtime.md "Start-up"). The subscriber's
        history is complete a moment later; the query is what a client (whose router answers it at once) relies on."""
        keys: set[str] = set()
        lock = threading.Lock()

        def on_token(sample: "zenoh.Sample") -> None:
            with lock:
                (keys.add if sample.kind == zenoh.SampleKind.PUT else keys.discard)(str(sample.key_expr))
        sub = self.session.liveliness().declare_subscriber(f"{topics.ALIVE_PREFIX}/**", on_token, history=True)
        try:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                with lock:
                    have = {k.split("/")[2] for k in keys if k.count("/") == 5}
                if want and set(want) <= have:
                    break
                time.sleep(0.02)
            for reply in self.session.liveliness().get(f"{topics.ALIVE_PREFIX}/**", timeout=min(timeout_s, 1.0)):
                try:
                    with lock:
                        keys.add(str(reply.ok.key_expr))
                except Exception:
                    continue
        finally:
            sub.undeclare()
        out = []
        for key in keys:
            parts = key.split("/")
            if len(parts) != 6:
                continue
            _, _, service, host, pid, started = parts
            try:
                out.append({"service": service, "host": host, "pid": int(pid), "started_ns": int(started),
                            "uptime_s": max(0.0, (time.time_ns() - int(started)) / 1e9)})
            except ValueError:      # a token that is not ours (pid or stamp not a number)
                continue
        return sorted(out, key=lambda r: (r["service"], r["host"], r["pid"]))

    def watch_alive(self, service: str, on_change: Callable[[bool], None]) -> None:
        """on_change(alive) whenever the number of live instances of SERVICE goes from none to some or back (the
        tokens that exist first): how an application learns at once that the protocol, or its router, is gone."""
        live: set[str] = set()
        lock = threading.Lock()

        def on_token(sample: "zenoh.Sample") -> None:
            with lock:
                before = bool(live)
                (live.add if sample.kind == zenoh.SampleKind.PUT else live.discard)(str(sample.key_expr))
                now = bool(live)
            if now != before:
                on_change(now)
        self._subs.append(self.session.liveliness().declare_subscriber(f"{topics.ALIVE_PREFIX}/{service}/**",
                                                                       on_token, history=True))

    def on_arrival(self, service: str, fn: Callable[[], None]) -> None:
        """fn() in a thread of its own each time this session sees an instance of SERVICE: each alive at this call
        (a moment later, as their declarations arrive) and each that appears after it. An instance's token is
        declared after its subscriptions, and travels as they do, so fn's puts reach it."""
        def on_token(sample: "zenoh.Sample") -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                threading.Thread(target=fn, daemon=True, name=f"arrival-{service}").start()
        self._subs.append(self.session.liveliness().declare_subscriber(f"{topics.ALIVE_PREFIX}/{service}/**",
                                                                       on_token, history=True))

    def wait_for(self, services: list[str], timeout_s: float) -> list[str]:
        """Wait until every named service is alive; return the ones still missing at the timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            live = {r["service"] for r in self.alive(min(1.0, max(0.1, deadline - time.monotonic())), services)}
            missing = [s for s in services if s not in live]
            if not missing or time.monotonic() > deadline:
                return missing
            time.sleep(0.05)

    def connected(self) -> int:
        """How many routers and peers this session is connected to now (0: the bus went away)."""
        info = self.session.info
        return len(list(info.routers_zid())) + len(list(info.peers_zid()))

    def close(self) -> None:
        self.closed = True
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        if self._token is not None:
            self._token.undeclare()
        self.session.close()

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Inbox:
    """A FIFO of (topic, message) fed by subscriptions. Topics in latest_only keep just their newest
    message (older ones are skipped and counted): live camera frames a slow stage cannot keep up with."""

    def __init__(self, latest_only: tuple[str, ...] = ()):
        self._q: "queue.Queue[tuple[str, dict]]" = queue.Queue()
        self._latest_only = set(latest_only)
        self._latest: dict[str, dict] = {}
        self._lock = threading.Lock()
        self.skipped: Counter[str] = Counter()

    def push(self, topic: str, msg: dict) -> None:
        if topic in self._latest_only:
            with self._lock:
                if topic in self._latest:
                    self.skipped[topic] += 1
                    self._latest[topic] = msg
                    return
                self._latest[topic] = msg
            self._q.put((topic, None))  # a ticket: the newest message is taken when the ticket is served
        else:
            self._q.put((topic, msg))

    def get(self, timeout: float | None = None) -> tuple[str, dict] | None:
        try:
            topic, msg = self._q.get(timeout=timeout)
        except queue.Empty:
            return None
        if msg is None:
            with self._lock:
                msg = self._latest.pop(topic)
        return topic, msg

    def waiting(self) -> int:
        """How many messages are queued (a snapshot)."""
        return self._q.qsize()

    def __iter__(self) -> Iterator[tuple[str, dict]]:
        while True:
            item = self.get()
            if item is not None:
                yield item


def open_bus(config: BusConfig, name: str) -> Bus:
    return Bus(config, name)
