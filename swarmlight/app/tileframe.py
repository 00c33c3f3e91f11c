"""`swarmlight calibrate arena --tiles`: every tile camera fitted to one arena frame at once (docs/tiles.md).

Reference tags lie at known floor positions (the reference file, as for one camera); no camera needs to see four
of them. A camera that sees enough is fitted from them (swarmlight/app/frame.py fit_arena_frame); then every
tag a fitted camera sees becomes a reference for the cameras it shares with (where the fitted camera puts it, its
mean over the frames), and so on across the seams until every camera is fitted. A camera the chain never reaches
is named with what it sees. The chain is then refined as one least-squares problem (scipy's least_squares): every
camera's homography and every tag's floor point not in the reference, so each seam's tags agree and an error is
spread over the cameras rather than passed down the chain (through one camera, then the next, it grew to 8.5 mm
at the far camera; refined, docs/tiles.md). Pure: detections in, the fits and the seams' agreement out.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import NoArenaFrame
from .frame import ArenaFrame, fit_arena_frame, pairs_from_reference


@dataclass
class TileFit:
    frames: list[ArenaFrame]                    # camera k -> floor
    via: list[str]                              # how each camera was fitted: "reference" or "through camera j"
    seams: dict = field(default_factory=dict)   # "j-k" -> a tag seen by both: their floor points apart, mm

    def calibration(self, base: dict | None = None) -> dict:
        """The [tiles] calibration file's content with these cameras' floor fits (cam_to_floor of undistorted
        px, each camera's lens), BASE's other entries (the projectors' cam_to_proj) kept."""
        out = dict(base or {})
        out["cam_to_floor"] = [np.asarray(f.homography, float).tolist() for f in self.frames]
        out["camera_matrix"] = [np.asarray(f.camera_matrix, float).tolist() for f in self.frames]
        out["dist_coeffs"] = [np.asarray(f.dist_coeffs, float).ravel().tolist() for f in self.frames]
        f0 = self.frames[0].floor
        out["floor_m"] = [float(f0[2] - f0[0]), float(f0[3] - f0[1])]
        out["rms_floor_mm"] = [round(f.rms_m * 1000, 3) for f in self.frames]
        return out


def _mean_centres(dets: list[dict], to_point, only=None) -> dict[int, np.ndarray]:
    """Each tag's centre over the frames of DETS, mapped by to_point(corners) -> points and averaged (the tags in
    ONLY, if given)."""
    pts: dict[int, list] = {}
    for d in dets:
        for m in d.get("markers", []):
            if m.get("corners") and (only is None or int(m["id"]) in only):
                pts.setdefault(int(m["id"]), []).append(to_point(m["corners"]).mean(axis=0))
    return {k: np.mean(v, axis=0) for k, v in pts.items()}


def _centres(frame: ArenaFrame, dets: list[dict]) -> dict[int, np.ndarray]:
    """Each tag's floor point in FRAME, its mean over the frames."""
    return _mean_centres(dets, frame.to_floor)


def fit_tiles(dets: list[list[dict]], reference: dict[int, tuple], camera_matrix, dist_coeffs, image_size,
              floor: tuple[float, float]) -> TileFit:
    """DETS[k]: camera k's detections messages. Every camera fitted to the floor, through the seams where it sees
    too few reference tags; a NoArenaFrame naming the cameras no chain reaches."""
    n = len(dets)
    box = (0.0, 0.0, float(floor[0]), float(floor[1]))
    frames: list[ArenaFrame | None] = [None] * n
    via = [""] * n
    known: dict[int, tuple] = {int(k): tuple(v) for k, v in reference.items()}   # tag -> floor point
    source: dict[int, str] = {k: "reference" for k in known}
    while True:
        progress = False
        for k in range(n):
            if frames[k] is not None:
                continue
            pairs = pairs_from_reference(dets[k], known)
            try:
                frames[k] = fit_arena_frame(pairs, camera_matrix, dist_coeffs, image_size, box,
                                            source=f"tile {k}")
            except NoArenaFrame:
                continue
            ids = {int(m["id"]) for d in dets[k] for m in d.get("markers", []) if int(m["id"]) in known}
            via[k] = "reference" if all(source[i] == "reference" for i in ids) else \
                "through " + ", ".join(sorted({source[i] for i in ids if source[i] != "reference"}))
            for tag, p in _centres(frames[k], dets[k]).items():    # what camera k now places for the others
                if tag not in known:
                    known[tag], source[tag] = (float(p[0]), float(p[1])), f"camera {k}"
            progress = True
        if all(f is not None for f in frames) or not progress:
            break
    left = [k for k in range(n) if frames[k] is None]
    if left:
        seen = {k: sorted({int(m["id"]) for d in dets[k] for m in d.get("markers", [])}) for k in left}
        raise NoArenaFrame("calibrate arena --tiles: no chain of reference tags reaches camera(s) "
                           + "; ".join(f"{k} (sees tags {seen[k][:12] or 'none'})" for k in left)
                           + ": put reference tags where it sees them, or robots in its overlaps")
    _refine(frames, dets, {int(k): tuple(v) for k, v in reference.items()}, known)
    fit = TileFit(frames, via)
    centres = [_centres(f, d) for f, d in zip(frames, dets)]
    for j in range(n):
        for k in range(j + 1, n):
            both = set(centres[j]) & set(centres[k])
            if both:
                d = sorted(float(np.linalg.norm(centres[j][t] - centres[k][t])) * 1000 for t in both)
                fit.seams[f"{j}-{k}"] = {"tags": len(d), "median_mm": round(d[len(d) // 2], 3),
                                         "max_mm": round(d[-1], 3)}
    return fit


def _refine(frames: list[ArenaFrame], dets: list[list[dict]], reference: dict[int, tuple],
            start: dict[int, tuple]) -> None:
    """Every camera's homography (undistorted px -> floor m) and every tag's floor point not in REFERENCE fitted
    at once to every sighting (a tag's mean undistorted centre in each camera), from the chain's (START); the
    frames' homography and rms_m replaced."""
    from scipy.optimize import least_squares
    obs = []                                        # (camera, tag, undistorted centre px)
    for k, (f, ds) in enumerate(zip(frames, dets)):
        obs += [(k, t, u) for t, u in _mean_centres(ds, f.undistort, start).items()]
    free = sorted({t for _, t, _ in obs} - set(reference))
    slot = {t: i for i, t in enumerate(free)}
    n = len(frames)
    if len(obs) * 2 <= 8 * n + 2 * len(free):
        return                                      # no more sightings than unknowns: the chain is all there is
    H0 = [np.asarray(f.homography, float) / f.homography[2, 2] for f in frames]
    x0 = np.concatenate([np.concatenate([h.ravel()[:8] for h in H0]),
                         np.asarray([start[t] for t in free], float).ravel()])
    cams = np.array([k for k, _, _ in obs])
    tags = [t for _, t, _ in obs]
    uv = np.array([u for _, _, u in obs])
    fixed = np.array([reference.get(t, (np.nan, np.nan)) for t in tags], float)
    which = np.array([slot.get(t, -1) for t in tags])

    def residuals(x):
        Hs = np.c_[x[:8 * n].reshape(n, 8), np.ones(n)].reshape(n, 3, 3)[cams]
        q = np.einsum("nij,nj->ni", Hs, np.c_[uv, np.ones(len(uv))])
        p = q[:, :2] / q[:, 2:3]
        X = fixed.copy()
        X[which >= 0] = x[8 * n:].reshape(-1, 2)[which[which >= 0]]
        return (p - X).ravel()

    r = least_squares(residuals, x0, x_scale="jac", method="lm" if len(x0) <= 2 * len(obs) else "trf")
    res = residuals(r.x).reshape(-1, 2)
    for k, f in enumerate(frames):
        f.homography = np.r_[r.x[8 * k:8 * k + 8], 1.0].reshape(3, 3)
        mine = res[cams == k]
        f.rms_m = float(np.sqrt((mine ** 2).sum(axis=1).mean())) if len(mine) else f.rms_m
