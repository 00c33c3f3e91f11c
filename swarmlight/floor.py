"""The floor frame of the services: camera pixels to metres in the arena frame, so the mission's safety filter
(swarmlight/safety.py MoveFilter) can keep bodies apart and on the floor, and the live view can say how near they
come. Pure (numpy, OpenCV), but for `read_arena_frame`, which a shell calls.

Detect's `pose` is not the arena frame: it is solvePnP's, in the camera's own frame (on the simulated arena, 8 robots,
30 s: mirrored in y, its scale 3 % short, 1.1 cm off at worst after the best affine fit to the truth), so the
mission maps each tag's corners (camera px) through a floor homography instead, as the Swarm's arena frame does
(swarmlight/app/frame.py):
- on the simulated arena, fitted once from the first detections message with tags and the arena's ground truth of
  the same stamp (each tag's 4 corners where the truth's pose puts them: the floor's tape measure, as the Swarm
  calibrates its arena frame), the floor the truth's floor_m: 2.2 mm at worst against the truth (distorted pixels:
  the simulated lens is near enough to a pinhole for the floor's homography);
- on hardware, the arena frame file (`[app] arena_frame`, `swarmlight calibrate arena`) as the shell read it into
  its core's config (a core reads no file): its homography of undistorted pixels, its floor_m."""
from __future__ import annotations

import math

import numpy as np

from . import config as configmod

def read_arena_frame(cfg: dict) -> dict | None:
    """The arena frame file's content ([app] arena_frame, `swarmlight calibrate arena`) for a core's config, or None
    where there is none; a broken one is a CalibrationError naming the file and what is wrong."""
    from pathlib import Path

    from .calibration import CalibrationError, read_json_file
    path = configmod.resolve_path(str(cfg.get("app", {}).get("arena_frame") or ""))
    if not path or not Path(path).is_file():
        return None
    d = read_json_file(path, "arena frame (`swarmlight calibrate arena` makes it)")
    if not isinstance(d, dict) or not {"homography", "floor_m"} <= set(d):
        raise CalibrationError(f"arena frame {path}: expected an object with homography and floor_m")
    return d


# a tag's corners in its own frame (tag-side units), ArUco order, as the arena draws them (services/arena/geometry.py
# tag_to_floor)
TAG_CORNERS = ((-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5))


def tag_corners_on_floor(x: float, y: float, heading: float, tag_m: float) -> np.ndarray:
    """A tag's 4 corners on the floor (m) for a robot at x, y facing heading: as the arena draws it."""
    fx, fy = math.cos(heading), math.sin(heading)
    rx, ry = fy, -fx
    return np.array([[x + tag_m * (rx * u - fx * v), y + tag_m * (ry * u - fy * v)] for u, v in TAG_CORNERS])


def fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The least-squares homography taking SRC (N >= 4, 2) to DST (OpenCV's, all points, no outlier rejection)."""
    import cv2
    H, _ = cv2.findHomography(np.asarray(src, np.float64), np.asarray(dst, np.float64), 0)
    return H


def apply(H: np.ndarray, p) -> np.ndarray:
    """Points P (N, 2, or any shape of N x 2 numbers) through the homography H: (N, 2)."""
    p = np.asarray(p, float).reshape(-1, 2)
    H = np.asarray(H, float)
    q = p @ H[:, :2].T + H[:, 2]
    return q[:, :2] / q[:, 2:3]


def quad_centre(c: np.ndarray) -> np.ndarray:
    """Where the quadrilateral's diagonals (0-2, 1-3) cross: the centre of a square seen in perspective."""
    p, r, q, s = c[0], c[2] - c[0], c[1], c[3] - c[1]
    den = r[0] * s[1] - r[1] * s[0]
    if abs(den) < 1e-15:
        return c.mean(axis=0)
    return p + ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / den * r


def tag_pose(c: np.ndarray) -> tuple[float, float, float]:
    """A tag's (x, y, heading) from its 4 corners on the floor: the centre where the diagonals cross, the heading
    from the tag's bottom edge to its top edge (the robot drives along the tag's -y, config [robot_types])."""
    centre = quad_centre(c)
    top, bottom = (c[0] + c[1]) / 2, (c[2] + c[3]) / 2
    return float(centre[0]), float(centre[1]), math.atan2(top[1] - bottom[1], top[0] - bottom[0])


class FloorFrame:
    """Camera px (distorted, as detect gives them) -> floor metres (the arena frame), and the floor's edges
    (x0, y0, x1, y1). The one mapping of the services and the Swarm (swarmlight/app/frame.py ArenaFrame)."""

    def __init__(self, homography, floor, camera_matrix=None, dist_coeffs=None):
        self.H = np.asarray(homography, float).reshape(3, 3)
        self.floor = tuple(float(v) for v in floor)
        self.K = None if camera_matrix is None else np.asarray(camera_matrix, float).reshape(3, 3)
        self.dist = None if dist_coeffs is None else np.asarray(dist_coeffs, float).ravel()

    @classmethod
    def from_truth(cls, markers: list[dict], truth: dict, tag_m: float, camera_matrix=None,
                   dist_coeffs=None) -> "FloorFrame | None":
        """From a detections message's tags and the arena's truth of the same stamp; None with no tag in both. With
        the camera's lens (camera_matrix, dist_coeffs) the homography is fitted on undistorted pixels and to_floor
        undistorts: a lens's distortion is no plane's homography (the C270's puts a tile camera's corners ~7 mm off
        the floor, docs/tiles.md)."""
        robots = {int(r["id"]): r for r in truth.get("robots", [])}
        src, dst = [], []
        for m in markers:
            r = robots.get(int(m["id"]))
            if r is None or not m.get("corners") or "heading_rad" not in r:
                continue
            src.extend(np.asarray(m["corners"], float).reshape(4, 2))
            dst.extend(tag_corners_on_floor(r["x_m"], r["y_m"], r["heading_rad"], tag_m))
        fw = truth.get("floor_m")
        if not src or not fw:
            return None
        lens = cls(np.eye(3), (0.0, 0.0, 1.0, 1.0), camera_matrix, dist_coeffs)
        return cls(fit_homography(lens.undistorted(src), np.array(dst)), (0.0, 0.0, float(fw[0]), float(fw[1])),
                   camera_matrix, dist_coeffs)

    @classmethod
    def from_arena_frame(cls, d: dict) -> "FloorFrame":
        """The arena frame file's content (swarmlight/app/frame.py ArenaFrame.to_json)."""
        return cls(d["homography"], d["floor_m"], d.get("camera_matrix"), d.get("dist_coeffs"))

    def undistorted(self, px) -> np.ndarray:
        """Camera px (distorted) -> the pinhole's px of the same camera (unchanged without a lens)."""
        p = np.asarray(px, float).reshape(-1, 2)
        if self.K is not None and self.dist is not None and np.any(self.dist):
            import cv2
            p = cv2.undistortPoints(p.reshape(-1, 1, 2), self.K, self.dist, P=self.K).reshape(-1, 2)
        return p

    def to_floor(self, px) -> np.ndarray:
        return apply(self.H, self.undistorted(px))

    def poses(self, markers: list[dict]) -> dict[int, tuple[float, float, float]]:
        """Each tag's (x, y, heading) on the floor from its corners (all of them through the lens and the
        homography at once: one call a tag was a tenth of the Swarm's step)."""
        ms = [m for m in markers if m.get("corners")]
        if not ms:
            return {}
        q = self.to_floor([c for m in ms for c in m["corners"]]).reshape(len(ms), 4, 2)
        return {int(m["id"]): tag_pose(c) for m, c in zip(ms, q)}
