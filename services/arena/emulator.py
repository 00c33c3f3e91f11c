"""What `swarmlight emulate` knows of the world it stands in for, pure (the real-time shell is
swarmlight/commands/emulate.py): the projector frames the grabs saw (by their frame code), the commands the
light really carried to each robot against the ones the robot executed, and how far a saved projector
calibration is from the arena's true geometry.

The emulator is the physical world: it never joins the bus, so what "right" means comes from the light itself.
An executed command is right when the light on that robot's panel could have carried it: in the frames before it
(ending within the robot's ACK wait) a run of slots that is the command's frame (either seq), each 1 lit and
each 0 dark. Lit and dark are kept apart by a band (CARRIED_1, CARRIED_0): a spot that trails a moving robot
by the camera's latency lights part of its panel, which one front end reads as a 1 and another not (the robot's
comparator needs about 0.3 of its disc from dark), so a level in the band counts either way, and only light
that no robot could read that way makes a command wrong: a shifted bit, a neighbour's spot. Otherwise wrong
(the same rule as swarmlight/summary.py, with the light standing in for the link events).

The packets the light carried (for the report's description of a wrong command) come from an ideal receiver:
a panel lit past LIT_FRACTION (swarmlight/commands/emulate.py) is a 1, a header that passes parity starts a packet.
"""
from __future__ import annotations

import math
from collections import deque

import cv2
import numpy as np

from swarmlight import link as linkmod
from swarmlight.projector_image import FRAME_CODE_BITS

CODE_SPAN = 1 << FRAME_CODE_BITS
WRONG_KEPT = 20          # wrong executions described in the report
LEVELS_KEPT = 48         # bits of panel light shown with a wrong execution
CARRIED_1 = 0.1          # a slot of a carried frame: its 1s lit above this fraction of the panel ...
CARRIED_0 = 0.6          # ... and its 0s below this
IN_ACK = -1              # a receiver's wait state: the ACK seen, its lit run not over


def reference_tags(core) -> dict:
    """Where the world's tags lie now, as `swarmlight calibrate arena --reference` reads it (a tape measure's
    figures on hardware): {"tags": {"ID": [x, y, heading]}, "floor_m": [w, h]}, metres and radians."""
    return {"tags": {str(i): [round(float(core.x[i]), 5), round(float(core.y[i]), 5), round(float(core.h[i]), 5)]
                     for i in range(core.n)}, "floor_m": [float(core.floor_w), float(core.floor_h)]}


def plane_errors(img: np.ndarray, bits) -> int:
    """Bit-plane mode: the planes the path to the screen changed in a grab (RGB), read off the frame code, whose every
    cell is lit in all 24 planes or in none (projector_image.draw_frame_code): a cell's planes that disagree with the
    most of its planes are errors (a scaled, dithered, limited-range or colour-managed path flips some; 0 when every
    pixel arrives as drawn). One pixel a cell, at its centre."""
    from swarmlight.projector_image import FRAME_CODE_CELL, FRAME_CODE_CELLS, packed_values, unpack_planes
    c = FRAME_CODE_CELL
    if img.ndim != 3 or img.shape[0] < c or img.shape[1] < FRAME_CODE_CELLS * c:
        return 0
    centres = img[c // 2, [k * c + c // 2 for k in range(FRAME_CODE_CELLS)]]
    planes = unpack_planes(packed_values(centres), bits).astype(int)       # (cells, planes)
    ones = planes.sum(axis=1)
    return int(np.minimum(ones, planes.shape[1] - ones).sum())


class FrameCodeLog:
    """The projector frame indices read from successive grabs (one grab a projector refresh).

    repeats: grabs that saw the same index as the grab before (a frame on screen for two refreshes);
    missing: indices between the first and the last seen that no grab saw, but for those of refreshes the world
    itself did not look at (the refresh slots between two grabs: it fell behind, lit the floor as last seen, or
    grabbed late), counted apart as not_looked: the screen may well have shown them (in one run every one of 8
    "missing" frames was such a refresh of the world's). Unreadable grabs (no window yet, a frame without its
    code) are counted apart and break no run."""

    def __init__(self) -> None:
        self.first: int | None = None
        self.last: int | None = None
        self.seen: set[int] = set()
        self.repeats = 0
        self.unreadable = 0
        self.backwards = 0
        self.lags: list[int] = []      # per grab: the frame due on screen then minus the frame seen (frames)
        self.pending_skips = 0         # refresh slots not looked at since the last readable grab
        self.not_looked = 0            # indices unseen because the world did not look then
        self.last_slot: int | None = None

    def saw(self, code: int | None, due: int | None = None, slot: int | None = None) -> int | None:
        """One grab's code (modulo 2**FRAME_CODE_BITS, or None): returns the unwrapped index. due: the projector
        frame index the grab was made for (the epoch's frames, as the project service counts them): how late the
        screen showed it, the path project -> X server -> screen, which the camera's latency adds to. slot: the
        refresh (the same count, by the wall clock) the grab was really made in: slots between two grabs were not
        looked at."""
        if slot is not None:
            if self.last_slot is not None and slot > self.last_slot + 1:
                self.pending_skips += slot - self.last_slot - 1
            self.last_slot = slot
        if code is None:
            self.unreadable += 1
            return None
        if due is not None:
            lag = (int(due) - int(code)) % CODE_SPAN
            self.lags.append(lag - CODE_SPAN if lag >= CODE_SPAN // 2 else lag)
        if self.last is None:
            index = int(code)
            self.first = index
        else:
            step = (int(code) - self.last) % CODE_SPAN
            if step >= CODE_SPAN // 2:
                step -= CODE_SPAN
            index = self.last + step
            if step == 0:
                self.repeats += 1
            elif step < 0:
                self.backwards += 1
                self.pending_skips = 0
                return index
            self.not_looked += min(max(step - 1, 0), self.pending_skips)
        self.pending_skips = 0
        self.seen.add(index)
        self.last = max(index, self.last if self.last is not None else index)
        return index

    def report(self) -> dict:
        span = 0 if self.first is None else self.last - self.first + 1
        lags = sorted(self.lags)
        return {"frames_seen": len(self.seen), "repeats": self.repeats,
                "missing": span - len(self.seen) - self.not_looked, "not_looked": self.not_looked,
                "lag_frames": {"median": lags[len(lags) // 2], "max": lags[-1]} if lags else None}


class LightReceiver:
    """Every robot's ideal receiver, one bit a projector frame: which packets the light carried.

    After a frame that passes parity the robot waits for the ACK; a lit frame in that time is the ACK, not a new
    header. That time is the robot's: until the latest a robot gives up (LinkTiming.ack_deadline_bits), after which
    the base station may send the next header (retry_frame). Waiting longer (it waited 37 bits, the robots ~17)
    took the header of the packet after an unacknowledged one for an ACK and missed that packet: a robot that then
    executed it was judged wrong (4-8 "wrong" commands in loaded runs, each the command after a failed one).
    frames_per_bit projector frames make a bit (read at the middle one). layout: the receiver's ([link] layout); a
    dual receiver's commands are parsed and judged in its command layout, its setpoints in its stream's."""

    def __init__(self, n: int, layout: str = linkmod.DEFAULT_LAYOUT, frames_per_bit: int = 1,
                 timing: linkmod.LinkTiming | None = None):
        self.layout = linkmod.command_layout(layout)
        self.sp_layout = linkmod.get_layout(linkmod.receiver_layouts(layout)[0])
        self.fpb = max(1, int(frames_per_bit))
        self.slots = self.layout.frame_slots
        timing = timing or linkmod.LinkTiming()
        self.ack_wait = math.ceil(timing.ack_deadline_bits(self.slots)[1]) - self.slots     # bits after the frame
        self.frame = 0
        self.bits: list[list[int]] = [[] for _ in range(n)]     # slots of the frame being received
        self.wait: list[int] = [0] * n                           # bits left to wait for the ACK
        self.sent: list[list[tuple[int, linkmod.Command]]] = [[] for _ in range(n)]   # (t_ns, packet) by light
        self.right = 0
        self.wrong = 0
        self.wrongs: list[dict] = []       # the first WRONG_KEPT wrong executions, with the light's last packets
        self.packets = 0
        self.acks = 0
        # Link 2's streamed setpoints (no ACK, no ideal packet parse): judged only by the light that carried them
        self.streamed = self.layout.mapping == "setpoint"
        self.setpoints_right = 0
        self.setpoints_wrong = 0
        # each robot's panel light, a bit a frame (the middle frame of each bit): (t_ns, level), long enough for a
        # frame and its ACK wait, and for the report of a wrong execution
        self.history = [deque(maxlen=max(self.slots + self.ack_wait + 4, LEVELS_KEPT)) for _ in range(n)]

    def step(self, lit: np.ndarray, t_ns: int, level: np.ndarray | None = None) -> None:
        """One projector frame: lit[i] = robot i's panel lit (a bool a robot); level: the light it was read from
        (what the judge reads; without it, lit as 0 or 1)."""
        k, self.frame = self.frame, self.frame + 1
        if k % self.fpb != self.fpb // 2:
            return
        lv = np.asarray(level if level is not None else lit, float).tolist()
        for q, v in zip(self.history, lv):
            q.append((t_ns, v))
        for i, on in enumerate(np.asarray(lit, bool).tolist()):
            got = self.bits[i]
            if self.wait[i] > 0:
                self.wait[i] -= 1
                if on:
                    self.wait[i] = IN_ACK
                    self.acks += 1
                continue
            if self.wait[i] == IN_ACK:     # the rest of the ACK's lit run is the ACK: a refresh shown twice (or an
                if not on:                 # ACK bit over two frames) is one long bit to a robot, not ACK + header
                    self.wait[i] = 0
                continue
            if self.streamed or (not got and not on):
                continue
            got.append(int(on))
            hdr = self.layout.header
            if len(got) <= len(hdr) and got[-1] != hdr[len(got) - 1]:   # not the header (1 0, motion8crc's 1 1 0,
                got[:] = [1] if on else []        # a dual's setpoint 1 0 ...): start again, a lit slot as its 1
            if len(got) == self.slots:
                try:
                    # a frame with no 1 in its data (a lone 1: an ACK the receiver was not waiting for) is no packet
                    # (link.NoData), else waiting for its "ACK" would take the next real header for it, and so on
                    cmd = linkmod.decode(got, self.layout)
                except (linkmod.FrameError, linkmod.CommandError):
                    cmd = None
                got.clear()
                if cmd is not None:
                    self.packets += 1
                    self.sent[i].append((t_ns, cmd))
                    self.wait[i] = self.ack_wait

    def carried(self, robot: int, command: dict, t_ns: int) -> bool:
        """The light on the robot's panel before t_ns could have carried this command's frame (either seq)."""
        try:
            cmd = linkmod.Command(int(command["left"]), int(command["right"]), int(command["duration_ms"]))
            frames = {tuple(linkmod.encode(cmd, self.layout, seq)) for seq in (0, 1)}
        except (KeyError, TypeError, ValueError):
            return False
        return self._carried(robot, frames, t_ns)

    def _carried(self, robot: int, frames, t_ns: int) -> bool:
        """Some run of the panel's light before t_ns is one of these frames: each 1 lit, each 0 dark."""
        hist = [(ts, v) for ts, v in self.history[robot] if ts < t_ns]
        n = len(next(iter(frames)))
        for end in range(len(hist), n - 1, -1):
            window = [v for _, v in hist[end - n:end]]
            if any(all(v > CARRIED_1 if b else v < CARRIED_0 for b, v in zip(f, window)) for f in frames):
                return True
        return False

    def setpoint(self, event: dict) -> bool:
        """A `setpoint` firmware event (Link 2): right when the light on the robot's panel before it could have
        carried that setpoint's frame (link.encode_setpoint: the values and the counter)."""
        r, t, c = int(event["robot"]), int(event["t_ns"]), event.get("command") or {}
        try:
            frame = linkmod.encode_setpoint(linkmod.Setpoint(int(c["left"]), int(c["right"]), int(c["hold_ms"]),
                                                             int(c["counter"])), self.sp_layout)
        except (KeyError, TypeError, ValueError):
            frame = None
        ok = frame is not None and 0 <= r < len(self.history) and self._carried(r, [frame], t)
        return self._count(ok, "setpoints_", r, t, {"setpoint": c})

    def executed(self, event: dict) -> bool:
        """An `executed` firmware event: right (True) when the light on the robot's panel could have carried it
        (carried); a wrong one is described with the packets the ideal receiver read and the panel's light."""
        r, t = int(event["robot"]), int(event["t_ns"])
        got = event.get("command") or {}
        prior = [(s, c) for s, c in self.sent[r] if s <= t] if 0 <= r < len(self.sent) else []
        ok = 0 <= r < len(self.history) and self.carried(r, got, t)
        return self._count(ok, "", r, t, {"executed": got, "light_carried": [
            {"t_s": round(s / 1e9, 3), "left": c.left, "right": c.right, "duration_ms": c.duration_ms}
            for s, c in prior[-3:]]})

    def _count(self, ok: bool, kind: str, r: int, t: int, described: dict) -> bool:
        """One execution judged: counted right or wrong (`kind`: "" commands, "setpoints_"); the first WRONG_KEPT
        wrong ones described, with the panel's last light."""
        name = f"{kind}{'right' if ok else 'wrong'}"
        setattr(self, name, getattr(self, name) + 1)
        if not ok and len(self.wrongs) < WRONG_KEPT:
            light = list(self.history[r])[-LEVELS_KEPT:] if 0 <= r < len(self.history) else []
            self.wrongs.append({"robot": r, "t_s": round(t / 1e9, 3), **described,
                                "panel_light": [round(v, 2) for _, v in light]})
        return ok


def calibration_error_px(h_cam_to_proj, h_floor_to_proj: np.ndarray, floor_to_camera, floor_size: tuple[float, float],
                         step_m: float = 0.02) -> float:
    """Mean distance, in camera px, over a grid on the arena floor, between where the camera sees each floor point
    and where a projector calibration (camera px -> projector px) puts the camera pixel of the light the
    projector really sends there: |H_cal^-1 (H_true X) - camera(X)|. floor_to_camera: (N, 3) world -> (N, 2) px."""
    fw, fh = floor_size
    xs, ys = np.meshgrid(np.arange(step_m / 2, fw, step_m), np.arange(step_m / 2, fh, step_m))
    floor = np.stack([xs.ravel(), ys.ravel()], -1)
    proj = cv2.perspectiveTransform(floor.reshape(-1, 1, 2), np.asarray(h_floor_to_proj, float)).reshape(-1, 2)
    h_inv = np.linalg.inv(np.asarray(h_cam_to_proj, float).reshape(3, 3))
    cam_est = cv2.perspectiveTransform(proj.reshape(-1, 1, 2), h_inv).reshape(-1, 2)
    cam_true = np.asarray(floor_to_camera(np.column_stack([floor, np.zeros(len(floor))])), float).reshape(-1, 2)
    return float(np.mean(np.linalg.norm(cam_est - cam_true, axis=1)))
