"""The link figures of a session, from its messages: what the base station did (link events, projector frames)
checked against what really happened (the arena's ground truth). Pure: the same messages, the same summary.

On hardware there is no ground truth: the figures are the base station's own view (sent, acked, retried, failed,
rates), and those only the truth can give (commands right and wrong) are null, never 0. The latency is the same
figure as the truth's, request to execution: the robot starts its command on the ACK's rising edge (the model
and the C firmware alike; in the simulator 1-2.5 ms after the ACK's frame begins, its front end's delay), so on
hardware it is the request to the moment the confirmed ACK's frame went on screen (the projector's presented
times); `confirmed_latency_s` is the request to the camera frame showing the robot's yellow after it (what the
base station waits for before it knows).

A robot's execution is matched to the packet in flight to it then (the last one sent before): it is right
when that packet is an application's command, the robot ran its command and seq, and it had not run that
command before; a second execution of one command is wrong (and counted as repeated). Syncs (the base
station's own 100 ms stops that learn a robot's seq) are counted apart, not as packets or commands."""
from __future__ import annotations

import statistics
from collections import Counter, defaultdict
from typing import Callable, Iterable

from . import clearance as clearancemod
from . import link as linkmod
from . import topics

# data_bps_steady leaves out the session's start-up (calibration, a tag counts as a robot after some sightings,
# the first exchanges) and its end (packets in flight then are never acked): it counts the packets acked from
# STEADY_AFTER_S after the start to STEADY_BEFORE_END_S before the end, over that time
STEADY_AFTER_S = 1.5
STEADY_BEFORE_END_S = 0.5
# what summarise reads: a recording's camera frames (most of its bytes) need not be decoded
TOPICS = (topics.APP_COMMAND, topics.PROTOCOL_LINK, topics.ARENA_TRUTH, topics.PROJECT_FRAME,
          topics.PROTOCOL_SCHEDULE, topics.DETECT_MARKERS)


def layout_data_bits(layout: str) -> int:
    """A packet's data bits in a layout (swarmlight.link's table); 8 for a layout this version does not know."""
    lay = linkmod.LAYOUTS.get(layout)
    return lay.data_bits if lay else 8


def _pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    xs = sorted(xs)
    i = min(len(xs) - 1, max(0, int(round(q * (len(xs) - 1)))))
    return xs[i]


def _ack_on_ns(presented: dict[int, int], checksum: dict, refresh_hz: float, slots_a_frame: int = 1) -> int | None:
    """When an ACK's light went on: its first slot's presented time (its refresh's, or the nearest refresh before it
    that was recorded plus the refreshes since, when that one was not; in bit-plane mode the ACK's slot is a plane of
    its refresh, slots_a_frame a refresh); None without presented times (lockstep). Until this version the figure ran
    to the ACK's end, a frame later than any robot starts."""
    fa, plane = divmod(int(checksum["ack_frame"]), slots_a_frame)
    for back in range(0, 4):
        if fa - back in presented:
            return presented[fa - back] + int(round((back + plane / slots_a_frame) * 1e9 / refresh_hz))
    return None


def summarise(msgs: Iterable[tuple[str, dict]], refresh_hz: float = 60.0, restarts: int = 0,
              radius_m: float | None = None, floor: tuple[float, float, float, float] | None = None,
              camera_poses: Callable[[dict], dict] | None = None) -> dict:
    """RADIUS_M, FLOOR, CAMERA_POSES: the clearance by the camera where there is no truth
    (summarise_clearance)."""
    requests: dict[str, dict] = {}             # request_id -> {robot, command, stamp_ns, layout}
    events: dict[str, list[dict]] = defaultdict(list)
    sent_at: dict[int, list[tuple[int, str, dict]]] = defaultdict(list)   # robot -> [(stamp, command_id, sent)]
    syncs: set[str] = set()
    executed: list[dict] = []
    repeats = 0
    frames_with_spot: dict[int, int] = defaultdict(int)    # slots, in refreshes that showed the robot's spot
    slots_a_frame = 1
    frames_per_bit = 1
    t_first, t_last = None, None
    truth = False
    b_first, b_last = None, None          # the base station's own clock: link events and projector frames
    presented: dict[int, int] = {}        # projector frame index -> when it went on screen (real time)
    msgs_seen = list(msgs)
    for topic, m in msgs_seen:
        if topic in (topics.PROTOCOL_LINK, topics.PROJECT_FRAME):
            b_first = m["stamp_ns"] if b_first is None else min(b_first, m["stamp_ns"])
            b_last = m["stamp_ns"] if b_last is None else max(b_last, m["stamp_ns"])
        if topic == topics.APP_COMMAND:
            for c in m.get("commands", []):
                rid = c.get("request_id") or f"{m.get('source')}:{m.get('seq')}:{c['robot']}"
                requests[rid] = {"robot": c["robot"], "command": (c["left"], c["right"], c["duration_ms"]),
                                 "stamp_ns": m["stamp_ns"], "layout": c.get("layout") or "motion8"}
        elif topic == topics.PROTOCOL_LINK:
            cid = m.get("command_id")
            if m.get("sync"):
                syncs.add(cid)
            if m["event"] == "sent":
                sent_at[m["robot"]].append((m["stamp_ns"], cid, m))
            if not m.get("sync") and not m.get("stream"):     # a stream's events: summarise_streams
                events[cid].append(m)
        elif topic == topics.ARENA_TRUTH:
            truth = True
            t = m["sim_time_ns"]
            t_first = t if t_first is None else min(t_first, t)
            t_last = t if t_last is None else max(t_last, t)
            for e in m.get("events", []):
                if e.get("kind") == "executed":
                    executed.append(e)
                repeats += e.get("kind") == "repeat"
        elif topic == topics.PROJECT_FRAME:
            if m.get("presented_ns") is not None:
                presented[int(m["frame_index"])] = int(m["presented_ns"])
            planes = int(m.get("planes", 1))    # bit-plane mode: a refresh with a spot is 24 slots of it
            slots_a_frame = max(slots_a_frame, planes)
            for s in m.get("spots", []):
                frames_with_spot[s["robot"]] += planes
        elif topic == topics.PROTOCOL_SCHEDULE:
            for e in m.get("entries", []):
                frames_per_bit = int(e.get("frames_per_bit", frames_per_bit))
    if not truth:
        t_first, t_last = b_first, b_last
    robots = sorted({r["robot"] for r in requests.values()} | set(frames_with_spot)
                    | {e["robot"] for evs in events.values() for e in evs})
    per: dict[int, dict] = {r: {"bits_sent": 0, "packets_sent": 0, "packets_acked": 0, "packets_retried": 0,
                                "packets_failed": 0, "packets_in_flight": 0, "acked_within_3": 0, "commands_right": 0,
                                "commands_wrong": 0, "commands_repeated": 0, "syncs_executed": 0, "_lat": [],
                                "_confirmed": [], "_data_bits": 0}
           for r in robots}
    for r, n in frames_with_spot.items():
        per[r]["bits_sent"] = n // max(1, frames_per_bit)
    data_bits = 0
    steady_bits = 0
    for cid, evs in events.items():
        kinds = [e["event"] for e in evs]
        r = evs[0]["robot"]
        if "sent" in kinds:
            per[r]["packets_sent"] += 1
        if "retried" in kinds:
            per[r]["packets_retried"] += 1
        if "failed" in kinds:
            per[r]["packets_failed"] += 1
        if "sent" in kinds and "acked" not in kinds and "failed" not in kinds:
            per[r]["packets_in_flight"] += 1     # the session ended during its exchange
        if "acked" in kinds:
            per[r]["packets_acked"] += 1
            attempt = max([e.get("attempt") or 1 for e in evs if e["event"] == "acked"])
            per[r]["acked_within_3"] += attempt <= 3
            bits = layout_data_bits(requests.get(cid, {}).get("layout", "motion8"))
            per[r]["_data_bits"] += bits
            data_bits += bits
            t_ack = max(e["stamp_ns"] for e in evs if e["event"] == "acked")
            if not truth and cid in requests:     # no truth: to the confirmed ACK's light, and to the yellow after it
                t_req = requests[cid]["stamp_ns"]
                per[r]["_confirmed"].append((t_ack - t_req) / 1e9)
                ack = [e for e in evs if e.get("ack_frame") is not None and e["stamp_ns"] <= t_ack]
                t_run = ack and _ack_on_ns(presented, ack[-1], refresh_hz, slots_a_frame)
                if t_run:
                    per[r]["_lat"].append((t_run - t_req) / 1e9)
            if t_first is not None and t_first + STEADY_AFTER_S * 1e9 <= t_ack < t_last - STEADY_BEFORE_END_S * 1e9:
                steady_bits += bits
    runs: Counter = Counter()                   # command_id -> executions so far
    for e in sorted(executed, key=lambda e: e["t_ns"]):
        r = e["robot"]
        if r not in per:
            per[r] = {k: 0 for k in per[robots[0]]} if robots else {}
            per[r]["_lat"], per[r]["_confirmed"], per[r]["_data_bits"] = [], [], 0
        got = e.get("command") or {}
        got_t = (got.get("left"), got.get("right"), got.get("duration_ms"))
        # the packet in flight to that robot when it started to move: the last one sent before
        prior = [(cid, sent) for s, cid, sent in sent_at.get(r, []) if s <= e["t_ns"]]
        cid, sent = prior[-1] if prior else (None, {})
        same_seq = sent.get("seq_bit") is None or e.get("seq_bit") is None or sent["seq_bit"] == e["seq_bit"]
        req = requests.get(cid)
        if cid in syncs and same_seq and sent.get("command") == got:
            per[r]["syncs_executed"] += 1
        elif req is not None and req["command"] == got_t and same_seq and runs[cid] == 0:
            per[r]["commands_right"] += 1
            per[r]["_lat"].append((e["t_ns"] - req["stamp_ns"]) / 1e9)
        else:
            per[r]["commands_wrong"] += 1
            per[r]["commands_repeated"] += runs[cid] > 0
        runs[cid] += 1
    duration_s = (t_last - t_first) / 1e9 if t_first is not None and t_last > t_first else 0.0
    sending_s = {r: frames_with_spot.get(r, 0) / (refresh_hz * slots_a_frame) for r in per}
    out_robots, all_lat, all_confirmed = {}, [], []
    for r, d in per.items():
        lat = d.pop("_lat")
        confirmed = d.pop("_confirmed")
        all_confirmed += confirmed
        if not truth:
            d["confirmed_latency_s"] = {"median": statistics.median(confirmed) if confirmed else None,
                                        "p95": _pct(confirmed, 0.95)}
        bits = d.pop("_data_bits")
        d["data_bps_aggregate"] = round(bits / duration_s, 3) if duration_s else 0.0
        all_lat += lat
        d["latency_s"] = {"median": statistics.median(lat) if lat else None, "p95": _pct(lat, 0.95)}
        d["raw_bps_per_robot"] = round(d["bits_sent"] / sending_s[r], 3) if sending_s[r] else 0.0
        out_robots[str(r)] = d
    keys = ("bits_sent", "packets_sent", "packets_acked", "packets_retried", "packets_failed", "packets_in_flight",
            "acked_within_3",
            "commands_right", "commands_wrong", "commands_repeated", "syncs_executed")
    total = {k: sum(d[k] for d in out_robots.values()) for k in keys}
    total["latency_s"] = {"median": statistics.median(all_lat) if all_lat else None, "p95": _pct(all_lat, 0.95)}
    if not truth:
        total["confirmed_latency_s"] = {"median": statistics.median(all_confirmed) if all_confirmed else None,
                                        "p95": _pct(all_confirmed, 0.95)}
    sent_s = sum(sending_s.values())
    total["raw_bps_per_robot"] = round(total["bits_sent"] / sent_s, 3) if sent_s else 0.0
    total["data_bps_aggregate"] = round(data_bits / duration_s, 3) if duration_s else 0.0
    steady_s = duration_s - STEADY_AFTER_S - STEADY_BEFORE_END_S
    total["data_bps_steady"] = round(steady_bits / steady_s, 3) if steady_s >= 1.0 else None
    total["syncs_sent"] = len(syncs)
    total["repeats_confirmed"] = repeats     # retries the robots confirmed without running them again
    total["duration_s"] = round(duration_s, 3)
    total["robots"] = len(out_robots)
    total["restarts"] = restarts
    if not truth:                             # what only the ground truth can say
        for d in [total, *out_robots.values()]:
            d["commands_right"] = d["commands_wrong"] = None
    total["ground_truth"] = truth
    streams = summarise_streams(msgs_seen, t_last)
    if streams is not None:
        total["setpoints"] = streams["total"]
        for r, d in streams["robots"].items():
            out_robots.setdefault(r, {})["setpoints"] = d
    clear = summarise_clearance(msgs_seen, radius_m, floor, camera_poses)
    if clear is not None:
        total["clearance"] = {k: v for k, v in clear.items() if k != "robots"}
        for r, d in clear["robots"].items():
            out_robots.setdefault(r, {})["clearance"] = d
    return {"robots": out_robots, "total": total}


def summarise_clearance(msgs: list[tuple[str, dict]], radius_m: float | None = None,
                        floor: tuple[float, float, float, float] | None = None,
                        camera_poses: Callable[[dict], dict] | None = None) -> dict | None:
    """Each robot's least distance to another robot and to the floor's edge over the session
    (swarmlight/clearance.py), with its collisions and edge violations: by the truth's poses, floor and body
    radius where the session has a truth (the simulated arena), else by the camera's poses (detections in the arena
    frame: CAMERA_POSES maps a detections message to {robot: (x, y)}, the arena frame's) with RADIUS_M and FLOOR;
    `source` says which. None: nothing to go on (no truth, and no arena frame or no radius given)."""
    truth = [m for t, m in msgs if t == topics.ARENA_TRUTH]
    if truth:
        sc = clearancemod.for_truth(truth[0], radius_m)
        if sc is None:                                 # a recording from before the truth named its radius
            return None
        for m in truth:
            sc.add(*clearancemod.from_truth(m))
        return {"source": "truth", **sc.summary()}
    if radius_m is None or camera_poses is None:
        return None
    sc = clearancemod.SessionClearance(floor, float(radius_m))
    seen = False
    for t, m in msgs:
        if t == topics.DETECT_MARKERS:
            poses = camera_poses(m)
            seen |= bool(poses)
            sc.add(poses)
    if not seen:
        return None
    out = {"source": "camera", **sc.summary()}
    out["collisions_seen"] = out.pop("collisions")   # what the camera saw: bodies nearer than a diameter
    out["edge_violations_seen"] = out.pop("edge_violations")
    return out


def summarise_streams(msgs: list[tuple[str, dict]], t_end: int | None) -> dict | None:
    """Link 2's setpoint streams, by the truth: per robot, the setpoint frames scheduled (`streamed` link events),
    the setpoints it executed (truth events `setpoint`, a repeat included: each renews its hold) and their rate
    from its first frame to the end, and the executions of a setpoint never sent to that robot (wrong: its values
    and counter in no frame streamed to it before). None when nothing was streamed."""
    sent: dict[int, list[tuple[int, tuple]]] = defaultdict(list)
    executed: dict[int, list[tuple[int, tuple]]] = defaultdict(list)
    bad: Counter = Counter()                 # frames the robots threw away, by reason (the FrameError's name)
    confirmed: Counter = Counter()           # setpoints whose colour the camera saw (the base station's own view)
    truth = False
    for topic, m in msgs:
        if topic == topics.PROTOCOL_LINK and m.get("event") == "streamed" and m.get("setpoint"):
            sp = m["setpoint"]
            sent[m["robot"]].append((m["stamp_ns"], (sp["left"], sp["right"], sp["hold_ms"], sp["counter"])))
        elif topic == topics.PROTOCOL_LINK and m.get("event") == "confirmed" and m.get("stream"):
            confirmed[m["robot"]] += 1
        elif topic == topics.ARENA_TRUTH:
            truth = True
            for e in m.get("events", []):
                if e.get("kind") == "setpoint" and e.get("command"):
                    c = e["command"]
                    executed[e["robot"]].append((e["t_ns"], (c["left"], c["right"], c["hold_ms"], c["counter"])))
                elif e.get("kind") == "discarded" and e["robot"] in sent:
                    bad[str(e.get("reason") or "?").split(":")[0]] += 1
    if not sent and not executed:
        return None
    robots, rates = {}, []
    for r in sorted(set(sent) | set(executed)):
        first = sent[r][0][0] if sent[r] else None
        wrong = sum(1 for t, sp in executed[r] if sp not in {v for s, v in sent[r] if s <= t})
        span = (t_end - first) / 1e9 if first is not None and t_end is not None and t_end > first else 0.0
        rate = round(len(executed[r]) / span, 3) if span else 0.0
        rates.append(rate)
        robots[str(r)] = {"frames_streamed": len(sent[r]), "executed": len(executed[r]), "executed_per_s": rate,
                          "distinct_sent": len({v for _, v in sent[r]}), "confirmed": confirmed[r], "wrong": wrong}
        if not truth:                        # what only the ground truth can say
            robots[str(r)].update(executed=None, executed_per_s=None, wrong=None)
    total = {"frames_streamed": sum(d["frames_streamed"] for d in robots.values()),
             "confirmed": sum(confirmed.values()),
             "executed": sum(d["executed"] for d in robots.values()) if truth else None,
             "wrong": sum(d["wrong"] for d in robots.values()) if truth else None,
             "executed_per_s_min": (min(rates) if rates else 0.0) if truth else None,
             "executed_per_s_median": (statistics.median(rates) if rates else 0.0) if truth else None,
             "robots": len(robots), "discarded": dict(sorted(bad.items()))}
    return {"robots": robots, "total": total}
