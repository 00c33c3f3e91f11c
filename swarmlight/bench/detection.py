"""Detection section: tags found per frame against their size in pixels a cell, ours beside OpenCV's defaults
in the same run, on the arena's camera model (services/arena: its lens, blur, exposure, gamma and sensor noise)
and on perturbed real frames (the authors' srcImg.jpg).

A scene of the arena's camera model: `scene(n, px_per_cell, seed)` is the arena of n robots whose camera's
resolution is scaled so that its tags are px_per_cell pixels a cell at the floor's centre; each frame moves
every robot as the arena's drive would (each its own speed, up to 0.12 tag sides a frame, and turn rate; three in
ten stand still), drawing fresh sensor noise and ambient light. A found tag is
one with a true robot's id whose corners lie within a cell of that robot's true corners; any other detection
is a false identity.

Perturbed real frames: srcImg.jpg (../shared/data/swarmbot-2017, eight tags of ~31 px, 5.2 px a cell) scaled to
each px a cell, then each of `perturbations` (sensor noise, heavy JPEG, defocus, rotation, gamma, all at once).
Cost: CPU ms of DetectCore.detect_image a camera frame at 256 tags, 1920x1080 (the scaling section's moving scene,
tracking on as there), now beside the same core without this section's additions (no upsampled search, no
verification, spots not clipped: "before") and OpenCV's defaults' detectMarkers alone, interleaved frame by frame.
"""
from __future__ import annotations

import statistics
from pathlib import Path

import cv2
import numpy as np

from services.arena import motion
from services.arena.core import ArenaCore
from services.arena.geometry import tag_to_floor
from services.detect.core import DetectCore
from swarmlight.calibration import aruco_dictionary, dictionary_for

from .common import Clock, base_config, scene, stats

CELLS = 6                     # cells across a 4x4 tag: the bits and the black border


class Scene:
    """The arena's camera model of n robots, its resolution scaled to tags of px_per_cell pixels a cell."""

    def __init__(self, n: int, px_per_cell: float, seed: int, sets: list[str] | None = None, base: int = 640):
        probe = ArenaCore(base_config([f"arena.robots={n}", f"arena.seed={seed}",
                                       f"camera.dictionary=\"{dictionary_for(n)}\"", *(sets or [])]))
        s = px_per_cell / self._ppc(probe)
        w = int(round(base * s / 2)) * 2
        h = int(round(w * 3 / 4 / 2)) * 2
        self.cfg = base_config([f"arena.robots={n}", f"arena.seed={seed}", f"camera.width={w}",
                                f"camera.height={h}", f"camera.dictionary=\"{dictionary_for(n)}\"",
                                f"arena.floor_width_m={probe.floor_w}", f"arena.floor_height_m={probe.floor_h}",
                                *(sets or [])])
        self.arena = ArenaCore(self.cfg)
        self.px_per_cell = self._ppc(self.arena)
        self.size = (w, h)
        self.rng = np.random.default_rng([seed, 99])
        self.k = 0

    @staticmethod
    def _ppc(a: ArenaCore) -> float:
        c = np.array([a.camera_pixels(a.tag_corners_world(i)) for i in range(a.n)])
        return float(np.median(np.linalg.norm(c - np.roll(c, -1, axis=1), axis=2).mean(axis=1))) / CELLS

    def true_corners(self) -> np.ndarray:
        return np.array([self.arena.camera_pixels(self.arena.tag_corners_world(i)) for i in range(self.arena.n)])

    def frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The next frame (bgr8) and the true corners (n,4,2) of every robot's tag in it."""
        a, r = self.arena, self.rng
        if self.k:      # each robot drives on at its own speed (up to 0.12 tag sides a frame) and turn rate
            if self.k == 1:
                self.speed = r.uniform(0, 0.12 * a.tag_m, a.n) * (r.random(a.n) < 0.7)
                self.turn = r.uniform(-0.04, 0.04, a.n)
            x, y = motion.separate(a.x + self.speed * np.cos(a.h), a.y + self.speed * np.sin(a.h), a.body_r_m)
            a.x, a.y = motion.keep_inside(x, y, a.floor_w, a.floor_h, a.body_r_m)
            a.h = a.h + self.turn
        self.k += 1
        A = tag_to_floor(a.x, a.y, a.h, a.tag_m)
        amb = a.front.ambient_level(int(self.k * 33e6)) * float(r.uniform(0.8, 1.2))
        led = [None] * a.n
        img = a.renderer.render([], amb, a.ids, A, led, np.random.default_rng([a.seed, 5, self.k]))
        return img, self.true_corners()


def score(ids: np.ndarray, corners: np.ndarray, truth: np.ndarray) -> tuple[int, int]:
    """(tags found, false identities). Found: the id is a robot's and every corner within a cell of that robot's
    true corners. False: the id is no robot's, or the tag is half a tag side or more away from that robot's
    true tag (somewhere else), or the id is found twice. A right tag with a corner between a cell and half a
    side off is neither (`misplaced`)."""
    found, false, _ = score3(ids, corners, truth)
    return found, false


def score3(ids, corners, truth) -> tuple[int, int, int]:
    """(found, false, misplaced): see score."""
    found = false = misplaced = 0
    side = np.linalg.norm(truth - np.roll(truth, -1, axis=1), axis=2).mean(axis=1)
    seen = set()
    for i, c in zip(np.asarray(ids).tolist(), np.asarray(corners).reshape(-1, 4, 2)):
        if not 0 <= i < len(truth) or i in seen:
            false += 1
            continue
        seen.add(i)
        err = np.abs(c - truth[i]).max()
        if err < side[i] / CELLS:
            found += 1
        elif np.abs(c.mean(axis=0) - truth[i].mean(axis=0)).max() < side[i] / 2:
            misplaced += 1
        else:
            false += 1
    return found, false, misplaced


class OpenCVDefaults:
    """OpenCV's ArucoDetector with its default parameters."""
    name = "opencv"

    def __init__(self, dictionary: str):
        self.det = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), cv2.aruco.DetectorParameters())

    def __call__(self, img, stamp):
        corners, ids, _ = self.det.detectMarkers(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
        if ids is None:
            return np.zeros(0, int), np.zeros((0, 4, 2))
        return ids.ravel(), np.asarray(corners).reshape(-1, 4, 2)


class Ours:
    """DetectCore's tags (tracking as configured; a frame without a stamp is a full search of it alone)."""
    name = "ours"

    def __init__(self, cfg: dict):
        self.core = DetectCore(cfg)

    def __call__(self, img, stamp):
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if self.core.tracking and stamp is not None:
            return self.core.track_tags(gray, stamp)
        return self.core.find_tags(gray)



SRC_IMG = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "swarmbot-2017" / "srcImg.jpg"
SRC_IDS = (1, 2, 4, 5, 6, 8, 9, 10)
SRC_PPC = 31.0 / CELLS
BEFORE = ["detect.upsample=1", "detect.verify_bit_errors=-1", "detect.spot_clearance=-1"]


def perturbations(img: np.ndarray, seed: int = 13):
    """(name, image): our own perturbations of a real frame, each seeded."""
    rng = np.random.default_rng(seed)
    f = img.astype(np.float32)
    h, w = img.shape[:2]
    yield "noise", np.clip(f + rng.normal(0, 12, f.shape), 0, 255).astype(np.uint8)
    yield "jpeg", cv2.imdecode(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 12])[1], cv2.IMREAD_COLOR)
    k = np.zeros((7, 7), np.float32)
    cv2.circle(k, (3, 3), 3, 1.0, -1)                       # a defocus disc, radius 3 px
    yield "defocus", cv2.filter2D(img, -1, k / k.sum())
    for angle in (17.0, 45.0, 130.0):
        m = cv2.getRotationMatrix2D((w / 2, h / 2), angle, 0.85)
        yield f"rotate{angle:.0f}", cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR,
                                                    borderMode=cv2.BORDER_REPLICATE)
    for g in (0.45, 2.2):
        lut = (255.0 * (np.arange(256) / 255.0) ** g).astype(np.uint8)
        yield f"gamma{g}", cv2.LUT(img, lut)
    both = cv2.GaussianBlur(img, (0, 0), 1.2).astype(np.float32) * 0.6 + rng.normal(0, 8, img.shape)
    yield "dim_blur_noise_jpeg", cv2.imdecode(cv2.imencode(".jpg", np.clip(both, 0, 255).astype(np.uint8),
                                                           [cv2.IMWRITE_JPEG_QUALITY, 25])[1], cv2.IMREAD_COLOR)


def detectors(cfg: dict, dictionary: str) -> dict:
    return {"ours": Ours(cfg), "opencv": OpenCVDefaults(dictionary)}


def arena_sweep(ppcs, n: int = 16, seeds=(1,), frames: int = 10, sets: list[str] | None = None) -> list[dict]:
    """Found rate and false identities a px a cell on the arena's camera model, ours and OpenCV's defaults on
    the same frames."""
    rows = []
    for ppc in ppcs:
        tot: dict[str, list[int]] = {}
        got = []
        for seed in seeds:
            sc = Scene(n, ppc, seed, sets)
            got.append(sc.px_per_cell)
            dets = detectors(sc.cfg, dictionary_for(n))
            for k in range(frames):
                img, truth = sc.frame()
                for d, f in dets.items():
                    fo, fa = score(*f(img, (k + 1) * 33_333_333), truth)
                    t = tot.setdefault(d, [0, 0, 0])
                    t[0] += fo
                    t[1] += fa
                    t[2] += int(fo == n)
        m = n * frames * len(seeds)
        rows.append({"px_per_cell": round(float(np.mean(got)), 2), "tags": n, "frames": frames * len(seeds),
                     **{d: {"found_rate": round(v[0] / m, 4), "false": v[1],
                            "frames_all_found": round(v[2] / (frames * len(seeds)), 4)} for d, v in tot.items()}})
    return rows


def real_sweep(ppcs, cfg: dict) -> list[dict]:
    """srcImg.jpg scaled to each px a cell, each perturbation: tags found of its eight, ours and OpenCV's."""
    img = cv2.imread(str(SRC_IMG), cv2.IMREAD_COLOR)
    if img is None:
        raise FileNotFoundError(f"{SRC_IMG}: the authors' frame is not there")
    dets = detectors(cfg, "DICT_4X4_50")
    rows = []
    for ppc in ppcs:
        s = ppc / SRC_PPC
        scaled = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        for name, p in [("clean", scaled), *perturbations(scaled)]:
            row = {"px_per_cell": round(ppc, 2), "perturbation": name}
            for d, f in dets.items():
                ids, _ = f(p, None)
                got = set(np.asarray(ids).tolist())
                row[d] = {"found": len(got & set(SRC_IDS)), "false": len(got - set(SRC_IDS))}
            rows.append(row)
    return rows


def false_identities(frames: int, n: int = 16, ppc: float = 3.0, seeds_every: int = 1000, sets=None,
                     progress=None) -> dict:
    """Ours over `frames` frames of the arena's camera model (a new scene every seeds_every frames, its robots
    driving on and its sensor noise and ambient light drawn afresh every frame): detections that are not a true
    robot's tag where it is, and the found rate. A frame costs the arena's render (most of it) and ours; a new
    scene two arenas built (about a second): 10,000 frames in ten scenes."""
    found = false = 0
    k = 0
    seed = 0
    while k < frames:
        seed += 1
        sc = Scene(n, ppc, 1000 + seed, sets)
        ours = Ours(sc.cfg)
        for _ in range(min(seeds_every, frames - k)):
            img, truth = sc.frame()
            fo, fa = score(*ours(img, (k + 1) * 33_333_333), truth)
            found += fo
            false += fa
            k += 1
        if progress:         # after each scene: the figures so far
            progress({"frames": k, "found_rate": round(found / (n * k), 5), "false_identities": false})
    return {"frames": frames, "tags": n, "px_per_cell": ppc, "found_rate": round(found / (n * frames), 5),
            "false_identities": false}


def cost(cfg_sets: list[str], frames: int = 30, n: int = 256, size=(1920, 1080)) -> dict:
    """CPU ms a camera frame: DetectCore.detect_image now and before this section's additions, OpenCV's defaults'
    detectMarkers alone, interleaved on the same frames."""
    sc = scene(n, size[0], size[1])
    over = [f"detect.dictionary=\"{sc.dictionary}\""]
    cores = {"ours": DetectCore(base_config(cfg_sets + over)),
             "before": DetectCore(base_config(cfg_sets + over + BEFORE))}
    cv = OpenCVDefaults(sc.dictionary)
    out: dict[str, list[float]] = {k: [] for k in (*cores, "opencv")}
    found: dict[str, list[int]] = {k: [] for k in out}
    from swarmlight.frames import decode_frame
    for k in range(frames + 2):
        msg = sc.frame(k)
        img = decode_frame(msg)
        for name, core in cores.items():
            with Clock() as c:
                m = core.detect_image(img, msg["stamp_ns"])
            if k >= 2:
                out[name].append(c.cpu_ms)
                found[name].append(len(m))
        with Clock() as c:
            ids, _ = cv(img, None)
        if k >= 2:
            out["opencv"].append(c.cpu_ms)
            found["opencv"].append(len(ids))
    res = {"tags": n, "size": list(size), "frames": frames, "tracking": cores["ours"].tracking,
           **{k: {"cpu_ms": stats(v), "found_min": min(found[k]) / n} for k, v in out.items()}}
    res["ratio_ours_before"] = round(statistics.fmean(out["ours"]) / statistics.fmean(out["before"]), 3)
    res["within_camera_period"] = res["ours"]["cpu_ms"]["mean"] <= 1000.0 / 30.0
    return res


def run(plan: dict, sets: list[str]) -> dict:
    cfg = base_config(sets)
    return {"arena": arena_sweep(plan["ppcs"], plan["tags"], tuple(plan["seeds"]), plan["frames"], sets),
            "real": real_sweep(plan["ppcs"], cfg),
            "false_identities": false_identities(plan["false_frames"], sets=sets) if plan["false_frames"] else None,
            "cost": cost(sets, plan["cost_frames"], plan["cost_tags"], tuple(plan["cost_size"]))
            if plan["cost_frames"] else None}


def print_table(r: dict) -> None:
    print("\nDetection: tags found a frame against px a cell (ours / OpenCV's defaults)")
    print("  arena camera model:")
    for row in r["arena"]:
        o, c = row["ours"], row["opencv"]
        print(f"    {row['px_per_cell']:5.2f} px/cell, {row['tags']} tags x {row['frames']} frames: found "
              f"{o['found_rate']:.4f} / {c['found_rate']:.4f}, every tag in {o['frames_all_found']:.2f} / "
              f"{c['frames_all_found']:.2f} of frames, false {o['false']} / {c['false']}")
    print("  srcImg.jpg perturbed (of 8 tags):")
    for ppc in sorted({row["px_per_cell"] for row in r["real"]}):
        rs = [row for row in r["real"] if row["px_per_cell"] == ppc]
        print(f"    {ppc:5.2f} px/cell: " + " ".join(f"{row['perturbation']} {row['ours']['found']}/"
                                                    f"{row['opencv']['found']}" for row in rs)
              + f"; false {sum(row['ours']['false'] for row in rs)} / {sum(row['opencv']['false'] for row in rs)}")
    if r.get("false_identities"):
        f = r["false_identities"]
        print(f"  {f['frames']} frames of {f['tags']} tags at {f['px_per_cell']} px/cell: found {f['found_rate']}, "
              f"false identities {f['false_identities']}")
    if r.get("cost"):
        c = r["cost"]
        print(f"  cost, {c['tags']} tags {c['size'][0]}x{c['size'][1]} (tracking {c['tracking']}), CPU ms a frame: "
              f"ours {c['ours']['cpu_ms']['mean']}, before {c['before']['cpu_ms']['mean']} "
              f"(ratio {c['ratio_ours_before']}), OpenCV's detectMarkers {c['opencv']['cpu_ms']['mean']}; "
              f"found (min a frame) {c['ours']['found_min']} / {c['before']['found_min']} / {c['opencv']['found_min']}")


def plot(r: dict, out: Path, plt) -> list[str]:
    files = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    xs = [row["px_per_cell"] for row in r["arena"]]
    for d, fmt, lab in (("ours", "o-", "swarmlight"), ("opencv", "s--", "OpenCV defaults")):
        ax.plot(xs, [row[d]["found_rate"] for row in r["arena"]], fmt, label=lab)
    ax.set_title("arena camera model", fontsize=9)
    ax = axes[1]
    ppcs = sorted({row["px_per_cell"] for row in r["real"]})
    for d, fmt, lab in (("ours", "o-", "swarmlight"), ("opencv", "s--", "OpenCV defaults")):
        ax.plot(ppcs, [np.mean([row[d]["found"] / len(SRC_IDS) for row in r["real"] if row["px_per_cell"] == p])
                       for p in ppcs], fmt, label=lab)
    ax.set_title("srcImg.jpg, perturbed (mean of 10 versions)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("px a cell")
        ax.set_ylabel("fraction of tags found a frame")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "detection_found.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(str(path))
    return files
