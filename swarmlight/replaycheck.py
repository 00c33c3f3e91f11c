"""`swarmlight replay --check`: every service core of a recording rebuilt from its recorded config, fed its recorded
inputs, its outputs compared with the recorded ones; `--set KEY=VALUE`: the same with a changed config (what-if),
reporting where the outputs change; `--write OUT.mcap`: the recomputed session as a recording.

What a core is fed:
- lockstep (no input log): its input topics in file order (a lockstep core joins its inputs by stamp, so the
  order they arrived in does not matter);
- real time, and a lockstep core that joins tiles (`log_inputs`): exactly the sequence its shell logged
  (swarm/<service>/inputs, swarmlight/inputlog.py): each bus message by its envelope, each clock reading (project's
  tick) as it was given.
A recording that ends early (truncated, or an input the recorder never got) is checked up to there and says so:
the outputs after it are not compared, nor counted against a core.

What-if (`overrides`) is open loop: the world (the arena's camera, a real camera) is replayed as recorded; every
other core is run again in the order data flows (capture, detect, mission, protocol, project), each fed the
recomputed outputs of the ones before it, so a changed detect threshold reaches the protocol's packets. The arena
is not run again (its camera frames stay the recorded ones).

It runs the services' cores, so it stands above them (the orchestration layer, docs/architecture.md)."""
from __future__ import annotations

import copy
import importlib
from collections import Counter, defaultdict
from dataclasses import dataclass, field

from . import config as configmod
from . import recording, topics
from .compare import NONDETERMINISTIC, first_difference, without_resends
from .tiles import Retopic, parse_instance
from .topics import CORES, FRAME_TOPICS
WORLD = ("arena",)          # what-if replays it as recorded
OPEN_LOOP = "what_if_open_loop"     # in a world core's config written by --write: its outputs were not re-run
ENVELOPE = ("seq", "source")


def load_core(name: str, config: dict):
    """The core NAME built from its config; a tile's core (config `rename`, docs/tiles.md) under its tile's topics."""
    mod, _, cls = CORES[name].partition(":")
    core = getattr(importlib.import_module(mod), cls)(config)
    return Retopic(core, config["rename"]) if config.get("rename") else core


@dataclass
class Session:
    """A recording read once: its messages in file order, indexed by envelope."""
    path: str
    recs: list
    truncated: str | None                       # where and why the file ends early, or None
    configs: dict[str, dict] = field(default_factory=dict)
    index: dict[tuple[str, str, int], int] = field(default_factory=dict)   # (topic, source, seq) -> position
    decoded: dict[int, dict] = field(default_factory=dict)
    realtime: bool = False      # its shells logged their cores' inputs (real time; lockstep ones need not)
    logged: set = field(default_factory=set)    # the services whose inputs were logged (real time, or log_inputs)
    sources: dict[int, str] = field(default_factory=dict)   # position -> its source's lifetime name, if started again
    spans: dict[str, tuple[int, int]] = field(default_factory=dict)     # a lifetime's positions, if started again
    unannounced: dict[str, tuple[str, int]] = field(default_factory=dict)   # lifetime -> (topic, position) where
    #   its seqs began again with no config of a new lifetime before them (the config never reached the recorder)

    @classmethod
    def read(cls, path: str) -> "Session":
        rd = recording.read(path, warn=False, ours=True)
        recs = list(rd)
        why = (f"the file ends at byte {rd.end_offset}, after {rd.read_messages} messages ({rd.error})"
               if rd.truncated else None)
        s = cls(path, recs, why)
        lives: dict[str, int] = {}      # service -> its lifetimes so far (a config message starts each)
        last: dict[str, int] = {}       # source (lifetime) -> the position of its last message
        seqs: dict[tuple[str, str], int] = {}   # (topic, source lifetime) -> its last seq
        for i, m in enumerate(recs):
            msg = s.message(i) if m.topic not in FRAME_TOPICS else None
            if m.topic.endswith("/config") and parse_instance(base_name(str(msg.get("service"))))[0] in CORES:
                svc = str(msg["service"])
                lives[svc] = lives.get(svc, 0) + 1
                if lives[svc] > 1:   # the lifetime before ended with the last message it sent (it died then)
                    before = life_name(svc, lives[svc] - 2)
                    s.spans[before] = (s.spans.get(before, (0, 0))[0], last.get(before, i) + 1)
                    s.spans[life_name(svc, lives[svc] - 1)] = (i, len(recs))
                s.configs[life_name(svc, lives[svc] - 1)] = msg["config"]
            src, seq = _envelope(m, msg)
            if lives.get(src, 0) > 1:
                src = s.sources[i] = life_name(src, lives[src] - 1)
            if seq <= seqs.get((m.topic, src), -1) and base_name(src) in lives and not m.topic.endswith("/config"):
                s.unannounced.setdefault(src, (m.topic, i))
            seqs[(m.topic, src)] = seq
            s.index[(m.topic, src, seq)] = i
            last[src] = i
            if m.topic.endswith("/inputs"):
                for e in msg["inputs"]:     # what it took, of the lifetime of each source that made it
                    if lives.get(e.get("source"), 0) > 1:
                        e["source"] = life_name(e["source"], lives[e["source"]] - 1)
                s.logged.add(src)
                s.realtime = s.realtime or not msg.get("lockstep")
        return s

    def message(self, i: int) -> dict:
        if i in self.decoded:
            return self.decoded[i]
        msg = self.recs[i].message()
        if self.recs[i].topic not in FRAME_TOPICS:     # camera frames decoded when fed, not kept twice
            self.decoded[i] = msg
        return msg

    def stream(self, topic: str, source: str) -> list[dict]:
        """A publisher's messages on a topic, in seq order."""
        out = [self.message(i) for (t, s, _), i in self.index.items() if t == topic and s == source]
        return sorted(out, key=lambda m: m["seq"])


LIFE = "#"


def life_name(service: str, life: int) -> str:
    """A service started again in a session (a tile host back, a service up restarted) is checked as one core a
    lifetime: its first is its own name, the next NAME#1, NAME#2 ... (its seqs start again at 0 with each)."""
    return service if life == 0 else f"{service}{LIFE}{life}"


def base_name(name: str) -> str:
    return name.split(LIFE, 1)[0]


def _envelope(m, msg: dict | None) -> tuple[str, int]:
    if msg is None:     # a frame: its envelope without keeping the decoded pixels
        msg = m.message()
    return str(msg.get("source", "")), int(msg.get("seq", 0))


def apply_overrides(configs: dict[str, dict], sets: list[str]) -> dict[str, dict]:
    """Each core's config with `section.key=value` applied where the core reads [section] (the capture core's
    config is flat: capture.key sets its key). Raises ConfigError for a key no core of the recording reads."""
    out = copy.deepcopy(configs)
    for a in sets:
        section = a.partition("=")[0].strip().split(".")[0]
        hit = False
        for name, cfg in out.items():
            if isinstance(cfg.get(section), dict):
                configmod.apply_set(cfg, a)
                hit = True
            elif name == section:
                configmod.apply_set({section: cfg}, a)
                hit = True
        if not hit:
            raise configmod.ConfigError(f"--set {a}: no core of this recording reads [{section}] "
                                        f"(its cores: {', '.join(sorted(out))})")
    return out


def _content(msg: dict, drop: tuple = ()) -> dict:
    return {k: v for k, v in msg.items() if k not in ENVELOPE and k not in drop}


def feed(core, name: str, s: Session, current) -> tuple[list[tuple[str, dict]], str | None, int, list]:
    """Step the core through its inputs; returns (outputs in order, why it stopped early or None, inputs fed,
    the outputs of the last input fed in lockstep). current(topic, source, seq) -> the message to feed (the
    recorded one, or a recomputed one in what-if)."""
    produced = list(core.initial()) if hasattr(core, "initial") else []
    logs = s.stream(topics.inputs(base_name(name)), name)      # a lifetime's log is on its service's topic
    fed, stopped = 0, None
    if s.realtime or name in s.logged:      # real time, a core with no log took nothing the recording shows outputs of
        for log in logs:
            for e in log["inputs"]:
                if "tick" in e:
                    msg = e["tick"]
                else:
                    msg = current(e["topic"], e["source"], e["seq"])
                    if msg is None:
                        stopped = (f"its input {e['topic']} seq {e['seq']} from {e['source']} is not in the "
                                   f"recording (input log seq {log['seq']})")
                        return produced, stopped, fed, []
                fed += 1
                if "tick" not in e and s.realtime and hasattr(core, "early"):   # as run_core: the early step first
                    produced += core.early(e["topic"], msg)
                produced += core.step(e["topic"], msg)
        return produced, stopped, fed, []
    last: list = []
    start, end = s.spans.get(name, (0, len(s.recs)))
    for i, m in enumerate(s.recs[start:end], start):
        if m.topic in core.inputs:
            src, seq = _envelope(m, None)
            msg = current(m.topic, s.sources.get(i, src), seq)
            if msg is None:
                continue
            fed += 1
            last = core.step(m.topic, msg)
            produced += last
    return produced, stopped, fed, last


def compare(name: str, core, s: Session, produced: list, lockstep: bool, partial: bool, last: list = ()) -> dict:
    """Per output topic: how many messages differ, the first (seq, field). partial: the input ended early, so
    only the messages both sides have are compared. last: lockstep, the outputs of the core's last input: a session
    stopped by Ctrl-C ends with the recorder and the services stopping together, so the answer to the last camera
    frame may never have reached the recording (counted as after its end, when everything before matched)."""
    tail = Counter(t for t, _ in last)
    drop = getattr(core, "shell_fields", {})
    got_by = defaultdict(list)
    for t, out in produced:
        got_by[t].append(out)
    topics = {}
    for topic in sorted(set(got_by) | {t for t in core.outputs if not t.startswith(NONDETERMINISTIC)}):
        if topic.startswith(NONDETERMINISTIC):
            continue
        want, got = s.stream(topic, name), got_by.get(topic, [])
        lost = 0
        if lockstep:       # a healed stall's re-sends left out of both (swarmlight/lockstep.py): by position
            want, got = without_resends(want), without_resends(got)
            pairs = list(zip(want, got))
        else:              # real time: by seq; a message lost before the recorder got it is counted, not compared
            pairs = [(w, got[w["seq"]]) for w in want if w["seq"] < len(got)]
            lost = (want[-1]["seq"] + 1 if want else 0) - len(want)
        changed, first = 0, None
        for w, g in pairs:
            d = first_difference(_content(w, drop.get(topic, ())), _content(g, drop.get(topic, ())))
            if d:
                changed += 1
                first = first or {"seq": w["seq"], "field": d}
        n = len(pairs)
        after_end = len(got) - len(want) if lockstep and first is None and 0 < len(got) - len(want) <= tail[topic] \
            else 0
        extra = 0 if partial else abs(len(want) + lost - len(got)) - after_end
        if extra and first is None:
            first = {"seq": n, "field": f"(count: recorded {len(want) + lost}, replayed {len(got)})"}
        topics[topic] = {"recorded": len(want), "replayed": len(got), "compared": n, "changed": changed + extra,
                         "first": first, "not_recorded": lost, "after_end": after_end}
    return topics


def check_session(s: Session, sets: list[str] | None = None) -> dict:
    """The report: {"ok", "truncated", "cores": {name: {...}}, "produced": {name: [(topic, msg)...]}}."""
    whatif = bool(sets)
    configs = apply_overrides(s.configs, sets) if whatif else dict(s.configs)
    report: dict = {"ok": True, "truncated": s.truncated, "whatif": list(sets or []), "cores": {}, "produced": {}}
    recomputed: dict[tuple[str, str], list[dict]] = {}     # what-if: (topic, source) -> the new messages by seq

    def current(topic: str, source: str, seq: int):
        new = recomputed.get((topic, source))
        if new is not None:
            return new[seq] if seq < len(new) else None
        i = s.index.get((topic, source, seq))
        return None if i is None else s.message(i)

    # in the order data flows; a tiled arena's instances (detect-0 ...) in tile order within their service's place
    order = sorted(configs, key=lambda n: (list(CORES).index(parse_instance(base_name(n))[0]),
                                           parse_instance(base_name(n))[1] or 0, n))
    for name in order:
        core = load_core(parse_instance(base_name(name))[0], configs[name])
        if not getattr(core, "replayable", True):   # it read a device (a camera): its output is the input
            report["cores"][name] = {"skipped": core.replayable_why, "config": _device(configs[name])}
            continue
        if whatif and name in WORLD:
            report["cores"][name] = {"skipped": "the world: replayed as recorded (what-if is open loop)"}
            configs[name] = {**configs[name], OPEN_LOOP: True}      # so says a session --write writes
            continue
        if configs[name].get(OPEN_LOOP):
            report["cores"][name] = {"skipped": "the world of a what-if session (--write): its camera frames are "
                                                "the recorded ones, not made from this session's projector frames"}
            continue
        lockstep = not s.realtime
        produced, stopped, fed, last = feed(core, name, s, current)
        partial = bool(stopped or s.truncated)
        topics = compare(name, core, s, produced, lockstep, partial, last)
        r = {"inputs": fed, "outputs": len(produced), "topics": topics, "input_log": not lockstep or name in s.logged,
             "stopped": stopped, "mismatch": None}
        for topic, t in topics.items():
            if t["first"] and r["mismatch"] is None:
                r["mismatch"] = {"topic": topic, **t["first"]}
        if name in s.unannounced:       # two lifetimes read as one: what it is compared with is not its own
            topic, i = s.unannounced[name]
            r["mismatch"] = {"topic": topic, "seq": 0, "field": (
                f"(started again at message {i}, its seqs from 0, with no config of that lifetime before: its "
                f"config never reached the recorder)")}
        if r["mismatch"] and not whatif:
            report["ok"] = False
        report["cores"][name] = r
        report["produced"][name] = streams = as_published(name, core, s, produced)
        if whatif:
            recomputed.update(streams)
    report["configs"] = configs
    return report


def as_published(name: str, core, s: Session, produced: list) -> dict[tuple[str, str], list[dict]]:
    """A core's outputs as its shell would have published them: per topic seq from 0 and its source, and the
    fields the shell measures and adds (project's presented_ns, missed) taken from the recorded message of that
    seq."""
    drop = getattr(core, "shell_fields", {})
    per: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for t in core.outputs:      # a topic it gave nothing on now is recomputed too: empty
        if not t.startswith(NONDETERMINISTIC):
            per[(t, name)] = []
    for t, out in produced:
        v = per[(t, name)]
        msg = {"seq": len(v), "stamp_ns": out.get("stamp_ns"), "source": name, **out}
        if drop.get(t) and (i := s.index.get((t, name, len(v)))) is not None:
            rec = s.message(i)
            msg.update({k: rec[k] for k in drop[t] if k in rec})
        v.append(msg)
    return dict(per)


def write_session(s: Session, report: dict, out_path: str) -> int:
    """The recording with every recomputed core's outputs in place of the recorded ones (the same log times,
    seq by seq) and its config as it was run; returns the messages written."""
    from . import messages
    new = {k: v for streams in report["produced"].values() for k, v in streams.items()}
    w = recording.RecordingWriter(out_path)
    last_log: dict[tuple[str, str], int] = {}
    for i, m in enumerate(s.recs):
        msg = s.message(i) if m.topic not in FRAME_TOPICS else None
        src, seq = _envelope(m, msg)
        key = (m.topic, src)
        if key in new:
            last_log[key] = m.log_time_ns
            if seq < len(new[key]):
                out = new[key][seq]
                w.write(m.topic, messages.pack(out), m.log_time_ns, int(out.get("stamp_ns") or 0), seq)
            continue
        if m.topic.endswith("/config") and msg.get("service") in report["configs"]:
            msg = {**msg, "config": report["configs"][msg["service"]]}
            w.write(m.topic, messages.pack(msg), m.log_time_ns, m.publish_time_ns, seq)
            continue
        w.write(m.topic, m.payload, m.log_time_ns, m.publish_time_ns, seq)
    for key, v in new.items():     # outputs beyond the recorded ones: after the last recorded one of the stream
        n = sum(1 for (t, src, _) in s.index if (t, src) == key)
        for out in v[n:]:
            w.write(key[0], messages.pack(out), last_log.get(key, 0), int(out.get("stamp_ns") or 0), out["seq"])
    w.close()
    return w.written


def _device(cfg: dict) -> str:
    size = f"{cfg.get('width')}x{cfg.get('height')}" if cfg.get("width") else "size unknown"
    return f"{cfg.get('source')}, {size} at {cfg.get('fps')} fps, {cfg.get('encoding')}"


def check_recording(path: str, sets: list[str] | None = None) -> dict:
    return check_session(Session.read(path), sets)
