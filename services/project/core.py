"""The project service's pure core: bit schedule + latest spots -> what the projector shows, frame by frame.

Points, not pixels: each robot's spot outline (camera px, from detect) is mapped through the camera->projector
homography and drawn in projector space. Never a whole-frame warp.

The bit clock is the projector refresh. The schedule names absolute projector frame indices; the core keeps one
timeline a robot (frame index -> level) and turns it into frames:
- lockstep: a schedule planned from detections S is final up to its `horizon_frame`; once the detections S are
  here too (either may arrive first), the frames up to the horizon are emitted;
- real time: at each refresh the shell steps the core with a tick, `swarm/project/tick` `{frame_index}` (the clock
  reading as a message, logged with the other inputs: swarmlight/inputlog.py), the next index every time (exactly
  once: an index is never skipped or shown twice), and adds when the frame went on screen (`presented_ns`, and
  `missed` from the `Pacer`, which counts the refreshes the display missed before it: the frame before stayed on
  screen that much longer); those two fields are the shell's measurements (`SHELL_FIELDS`), not the core's.
An entry whose first frame has already been shown is late: it is dropped whole (a partial packet would only
corrupt the robot's frame) and counted; the protocol sees no checksum and retries.

Bit-plane mode ([projector] mode "bitplanes", docs/projector.md): the schedule counts slots, `planes` (24) a refresh;
frame k carries slots k x planes .. + planes - 1, each spot's packed into its pixels' RGB888 value in the module's
plane order (`planes`: the packed value; `level` 1 when any slot is lit), and a schedule is final up to a refresh
(the protocol's horizon is a refresh's first slot).
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from swarmlight import topics
from swarmlight.config import core_sections
from swarmlight.link import slots_per_refresh
from swarmlight.projector_image import pack_planes, plane_bits

__all__ = ["Pacer", "ProjectCore"]

TICK = topics.PROJECT_TICK      # real time: the refresh, a clock reading the shell hands the core as a message


class ProjectCore:
    name = "project"
    inputs = (topics.PROTOCOL_SCHEDULE, topics.DETECT_MARKERS, topics.APP_BOARD, topics.APP_CALIBRATION)
    outputs = (topics.PROJECT_FRAME,)
    shell_fields = {topics.PROJECT_FRAME: ("presented_ns", "missed")}   # measured by the shell, added after

    def __init__(self, config: dict):
        proj = config["projector"]
        self.width, self.height = int(proj["width"]), int(proj["height"])
        self.refresh_hz = float(proj["refresh_hz"])
        self.planes = slots_per_refresh(proj)           # slots a frame: 1 (video), 24 (bit-planes)
        self.bits = plane_bits(proj.get("plane_order")) if self.planes > 1 else None
        h = config.get("homography_cam_to_proj")   # None: not calibrated yet; no spots until a calibration comes
        self.H = None if h is None else _homography(h)
        self.lockstep = bool(config.get("lockstep", True))
        # a tiled arena's projector k (docs/tiles.md): only the entries the protocol gave tile k; None: every entry
        self.tile = None if config.get("tile") is None else int(config["tile"])
        self.timeline: dict[int, dict[int, int]] = {}   # robot -> frame index -> level
        self.spots: dict[int, list] = {}                # robot -> outline in projector px (latest)
        self.markers_by_stamp: dict[int, dict] = {}
        self.pending: list[dict] = []                   # schedules waiting for their detections
        self.next_frame: int | None = None
        self.late_entries = 0
        self.unmatched = 0                              # lockstep: schedules whose detections never came
        self.board: dict | None = None                  # a calibration board shown instead of the spots
        self.done_stamp: int | None = None              # lockstep: the last detections stamp planned from
        self.last_frames: list = []                     # ... and the frames shown for it

    # -- inputs
    def step(self, topic: str, msg: dict) -> list[tuple[str, dict]]:
        if topic == TICK:
            return self.tick(int(msg["frame_index"]))
        if topic == topics.APP_BOARD:
            self.board = msg.get("board")   # shown in place of the spots until a request with board null
            return []
        if topic == topics.APP_CALIBRATION:
            self.H = _homography(msg["homography_cam_to_proj"])   # spots from the next detections on
            return []
        if self.lockstep and self.done_stamp is not None:
            # a camera frame sent again after a restart: its interval was shown already
            stamp = msg["stamp_ns"] if topic == topics.DETECT_MARKERS else msg.get("based_on_stamp_ns")
            if stamp is not None and stamp <= self.done_stamp:
                # the latest interval asked for again (a restart upstream): its frames may have been lost
                return list(self.last_frames) if stamp == self.done_stamp else []
        if topic == topics.DETECT_MARKERS:
            if self.lockstep:                # kept until the schedule planned from it arrives (_drain)
                self.markers_by_stamp[msg["stamp_ns"]] = msg
            else:
                self._take_spots(msg)
        elif topic == topics.PROTOCOL_SCHEDULE:
            if self.lockstep:
                self.pending.append(msg)
            else:
                self._add_entries(msg)
        return self._drain() if self.lockstep else []

    def _drain(self) -> list[tuple[str, dict]]:
        out = []
        # a schedule sent twice before the first was shown (a re-send that crossed it) waits behind nothing:
        # its interval is shown already, and left at the head it would hold every later schedule back for ever
        while self.pending:
            stamp = self.pending[0].get("based_on_stamp_ns")
            if self.done_stamp is not None and stamp is not None and stamp <= self.done_stamp:
                self.pending.pop(0)
                continue
            if stamp not in self.markers_by_stamp:
                if stamp is not None and any(s > stamp for s in self.markers_by_stamp):
                    # its detections came before this service did (started again: a tile host back), and a
                    # later camera frame's are here: it can never be shown, and at the head it would hold the rest
                    self.pending.pop(0)
                    self.unmatched += 1
                    continue
                break
            sched = self.pending.pop(0)
            self.done_stamp = stamp
            self._take_spots(self.markers_by_stamp.pop(stamp))
            for s in [s for s in self.markers_by_stamp if s < stamp]:
                del self.markers_by_stamp[s]  # detections nobody planned from
            self._add_entries(sched)
            if self.next_frame is None:
                self.next_frame = self.frame_of(stamp)
            frames = []
            while (self.next_frame + 1) * self.planes <= sched["horizon_frame"]:
                frames.append((topics.PROJECT_FRAME, self.frame(self.next_frame)))
            self.last_frames = frames
            out += frames
        return out

    def _take_spots(self, det: dict) -> None:
        outlines, ids = [], []
        for mk in det.get("markers", []):
            spot = mk.get("spot")
            if spot and spot.get("outline"):
                ids.append(mk["id"])
                outlines.append(np.asarray(spot["outline"], np.float64))
        if not ids or self.H is None:
            return
        n = [len(o) for o in outlines]
        pts = np.concatenate(outlines).reshape(-1, 1, 2)
        proj = _transform(self.H, pts).reshape(-1, 2)   # every spot of every robot in one call
        i = 0
        for rid, k in zip(ids, n):
            self.spots[rid] = np.round(proj[i:i + k], 2).tolist()
            i += k

    def _add_entries(self, sched: dict) -> None:
        for e in sched.get("entries", []):
            if self.tile is not None and e.get("tile") != self.tile:
                continue
            first, fpb = int(e["first_frame"]), int(e.get("frames_per_bit", 1))
            if self.next_frame is not None and first < self.next_frame * self.planes:
                self.late_entries += 1
                continue
            tl = self.timeline.setdefault(int(e["robot"]), {})
            for i, bit in enumerate(e["bits"]):
                for j in range(fpb):
                    tl[first + i * fpb + j] = int(bit)

    # -- frames
    def frame_of(self, stamp_ns: int) -> int:
        return int(stamp_ns * self.refresh_hz // 1_000_000_000)

    def frame(self, index: int) -> dict:
        """The projector frame `index` (and forget what is older)."""
        if self.planes > 1:
            return self._planes_frame(index)
        spots = []
        for rid in sorted(self.timeline):
            tl = self.timeline[rid]
            level = tl.pop(index, None)
            for k in [k for k in tl if k < index]:
                del tl[k]
            if level is not None and rid in self.spots:
                spots.append({"robot": rid, "level": level, "outline": self.spots[rid]})
        self.timeline = {r: tl for r, tl in self.timeline.items() if tl}
        self.next_frame = index + 1
        stamp = -(-index * 1_000_000_000 // int(self.refresh_hz)) if self.refresh_hz.is_integer() else \
            int(round(index * 1e9 / self.refresh_hz))
        if self.board is not None:
            spots = []
        return {"stamp_ns": stamp, "frame_index": index, "width": self.width, "height": self.height,
                "spots": spots, "board": self.board, "late_entries": self.late_entries}

    def _planes_frame(self, index: int) -> dict:
        """Bit-plane mode: refresh `index`, each spot's slots packed into its pixel value (and forget what is older)."""
        P, first = self.planes, index * self.planes
        spots = []
        for rid in sorted(self.timeline):
            tl = self.timeline[rid]
            levels = [tl.pop(first + i, None) for i in range(P)]
            for k in [k for k in tl if k < first + P]:
                del tl[k]
            if any(v is not None for v in levels) and rid in self.spots:
                value = pack_planes([v or 0 for v in levels], self.bits)
                spots.append({"robot": rid, "level": int(value != 0), "planes": value, "outline": self.spots[rid]})
        self.timeline = {r: tl for r, tl in self.timeline.items() if tl}
        self.next_frame = index + 1
        stamp = -(-index * 1_000_000_000 // int(self.refresh_hz)) if self.refresh_hz.is_integer() else \
            int(round(index * 1e9 / self.refresh_hz))
        return {"stamp_ns": stamp, "frame_index": index, "width": self.width, "height": self.height,
                "spots": [] if self.board is not None else spots, "board": self.board,
                "late_entries": self.late_entries, "mode": "bitplanes", "planes": P}

    def tick(self, index: int) -> list[tuple[str, dict]]:
        """Real time: the projector is about to show frame `index`."""
        return [(topics.PROJECT_FRAME, self.frame(index))]

    def next_index(self, first: int) -> int:
        """Real time: the index of the next frame to show: one after the last shown (`first` before any)."""
        return first if self.next_frame is None else self.next_frame


# a measured refresh period this close to the nominal one is vsync (if steady): a panel is within 0.1 % of its rate
# (59.94 Hz for 60); SDL's own stand-in for vsync on a display without it (Xvfb) throttles flips to whole
# milliseconds, 16 ms for 60 Hz, 4 % off: within 5 % it passed as vsync in an emulated run, the frames paced at
# 62.5-63 Hz where the world looks at 60 (26 projector frames shown twice or never in 10 s, 4 commands wrong)
VSYNC_TOLERANCE = 0.01


def vsync_period(intervals_ns: list, nominal_ns: float) -> float | None:
    """The display's refresh period from the intervals between flips, or None when flip() did not wait for a
    refresh. Vsync: near [projector] refresh_hz (59.94 Hz for 60 is 0.1 % off) and steady. A loaded machine
    drawing without vsync (Xvfb at load 7 on 2 cores) took 17.7 ms a flip: that is no 56.6 Hz display, or the
    frames would be paced by slow drawing instead of the clock."""
    dts = sorted(intervals_ns)
    median = dts[len(dts) // 2]
    if abs(median / nominal_ns - 1) < VSYNC_TOLERANCE and dts[-1] - dts[0] < 0.25 * median:
        return float(median)
    return None


class Pacer:
    """When each frame goes on screen, and which refreshes the display missed: pure, fed with measured times.

    Frames are shown one after another, each index exactly once. `due_ns` is when the next frame should go on
    screen. `presented(t)` takes when it really went on screen and returns the refreshes missed before it: 0 when it
    came within half a period of its time; else the frame before stayed on screen that many periods longer (a
    stretched bit).

    With vsync (`measure`) the display quantises the times: the period is measured from the display, the median of
    the intervals between presentations one refresh apart (a 59.94 Hz panel paces at 59.94 Hz), and after a miss
    the next frames are timed from this one. Without vsync (`origin_ns` given) the clock is the display: refresh
    slot s starts at origin_ns + s periods, a frame is due at the start of its slot and is on screen in the first
    slot whose middle it came before; a late one lands in a later slot and the frames after it keep to the grid.
    Whoever looks at the light once a refresh, in the middle of the slot (a camera, the emulator's grab), sees
    every frame once, whatever the phase the service started at (timed from the last presentation instead, one
    late frame moved every later one to wherever it happened to land: grabs in mid-refresh then raced the
    window, 620 repeats and 440 missing in a 60 s emulated run)."""

    WINDOW = 240          # intervals in the period's median

    def __init__(self, period_ns: float, measure: bool = False, origin_ns: int | None = None):
        self.period_ns = float(period_ns)
        self.measure = measure
        self.origin_ns = None if measure else origin_ns
        self.due_ns: float | None = None
        self.last_ns: int | None = None
        self.slot: int | None = None            # without vsync: the refresh slot of the last frame
        self.intervals: list[float] = []
        self.missed_total = 0
        self.presented_total = 0

    def start(self, slot: int) -> None:
        """Without vsync: the first frame is due at the start of refresh slot `slot`."""
        self.slot = slot - 1
        self.due_ns = self.slot_ns(slot)

    def slot_ns(self, slot: int) -> int:
        return self.origin_ns + int(round(slot * self.period_ns))

    def presented(self, t_ns: int) -> int:
        if self.origin_ns is not None:
            return self._on_grid(t_ns)
        p = self.period_ns
        missed = 0
        if self.last_ns is not None:
            dt = t_ns - self.last_ns
            if self.measure and 0.5 * p < dt < 1.5 * p:
                self.intervals.append(dt)
                if len(self.intervals) > self.WINDOW:
                    del self.intervals[0]
                if len(self.intervals) >= 10:
                    self.period_ns = p = sorted(self.intervals)[len(self.intervals) // 2]
            late = t_ns - self.due_ns
            if late >= 0.5 * p:
                missed = max(1, int(round(late / p)))
        self.due_ns = t_ns + p if missed or self.due_ns is None else self.due_ns + p
        return self._count(t_ns, missed)

    def _on_grid(self, t_ns: int) -> int:
        p = self.period_ns
        landed = math.ceil((t_ns - self.origin_ns - 0.5 * p) / p)      # the first slot whose middle is after t
        if self.slot is None:
            missed = 0
        else:
            landed = max(landed, self.slot + 1)
            missed = landed - self.slot - 1
        self.slot = landed
        self.due_ns = self.slot_ns(landed + 1)
        return self._count(t_ns, missed)

    def _count(self, t_ns: int, missed: int) -> int:
        self.last_ns = t_ns
        self.missed_total += missed
        self.presented_total += 1
        return missed

    @property
    def refresh_hz(self) -> float:
        return 1e9 / self.period_ns


def _homography(h) -> np.ndarray:
    H = np.asarray(h, np.float64)
    if H.shape not in ((3, 3), (9,)) or not np.all(np.isfinite(H)):
        raise ValueError(f"project: homography_cam_to_proj must be 3x3 finite numbers, not {np.shape(h)}")
    return H.reshape(3, 3)


def _transform(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return cv2.perspectiveTransform(pts, H)


def core_config(cfg: dict, homography_cam_to_proj, lockstep: bool) -> dict:
    """The core's config: [projector] (without its calibration's path) and the camera->projector homography the
    shell read from that file (None: none yet)."""
    return {**core_sections(cfg, ("projector",)), "homography_cam_to_proj": homography_cam_to_proj,
            "lockstep": lockstep}
