"""Geometry of the simulated arena: the floor, the true camera and the true projector as pinholes.

World frame: metres, the floor is z = 0 over [0, width] x [0, height], x right, y up, z up (towards the camera).
A robot's heading is measured counter-clockwise from +x. A robot type's own frame is the tag's (tag-side
units, +x corner 0 -> 1, +y corner 0 -> 3, heading along -y), so seen from above tag +x is the robot's right.

The projector's TRUE homography floor (m) -> projector px is `Pinhole.floor_homography(0)`; the calibration
of the system has to find it (through the camera) without being told.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], float)


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], float)


# camera axes (x right, y down, z forward) of a device looking straight down, image top towards world +y
LOOK_DOWN = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1]], float)


@dataclass
class Pinhole:
    """A pinhole device (camera or projector): intrinsics K, world->device rotation R and translation t."""
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int

    @classmethod
    def looking_down(cls, K, width, height, centre_xyz, yaw_rad: float, tilt_rad: float) -> "Pinhole":
        r_cw = rot_z(yaw_rad) @ LOOK_DOWN @ rot_x(tilt_rad)   # device axes in world coordinates
        R = r_cw.T
        return cls(np.asarray(K, float), R, -R @ np.asarray(centre_xyz, float), int(width), int(height))

    @classmethod
    def aimed(cls, K, width, height, aim_xy, h: float, yaw_rad: float, tilt_rad: float) -> "Pinhole":
        """Mounted at height h, tilted, its optical axis through the floor point aim_xy."""
        d = rot_z(yaw_rad) @ LOOK_DOWN @ rot_x(tilt_rad) @ np.array([0.0, 0.0, 1.0])
        c = np.asarray(aim_xy, float) - h * d[:2] / -d[2]
        return cls.looking_down(K, width, height, (c[0], c[1], h), yaw_rad, tilt_rad)

    def project(self, pts: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> pixels (..., 2); points behind the device give nan."""
        p = np.asarray(pts, float)
        c = p @ self.R.T + self.t
        z = c[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (c @ self.K.T)[..., :2] / np.where(z > 1e-9, z, np.nan)
        return uv

    def plane_homography(self, z: float) -> np.ndarray:
        """Homography from the plane z (world x, y in m) to pixels."""
        M = np.column_stack([self.R[:, 0], self.R[:, 1], self.R[:, 2] * z + self.t])
        H = self.K @ M
        return H / H[2, 2]

    def floor_homography(self) -> np.ndarray:
        return self.plane_homography(0.0)


def apply_h(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Homography on points (..., 2)."""
    p = np.asarray(pts, float)
    q = p @ H[:, :2].T + H[:, 2]
    return q[..., :2] / q[..., 2:3]


def fits(dev: Pinhole, corners_xyz: np.ndarray, margin: float) -> bool:
    uv = dev.project(corners_xyz)
    if not np.all(np.isfinite(uv)):
        return False
    mx, my = margin * dev.width, margin * dev.height
    return bool(np.all((uv[:, 0] >= mx) & (uv[:, 0] <= dev.width - 1 - mx)
                       & (uv[:, 1] >= my) & (uv[:, 1] <= dev.height - 1 - my)))


def mount_height(K, width, height, xy, yaw, tilt, corners_xyz, margin, what: str) -> float:
    """The lowest mounting height (m, by bisection) at which the device, aimed at xy, sees/covers all corners
    with margin."""
    def dev(h):
        return Pinhole.aimed(K, width, height, xy, h, yaw, tilt)
    lo, hi = 0.05, 200.0
    if not fits(dev(hi), corners_xyz, margin):
        raise ValueError(f"arena: the {what} cannot cover the floor at any height (yaw/tilt/margin too large)")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if fits(dev(mid), corners_xyz, margin):
            hi = mid
        else:
            lo = mid
    return hi


def distortion_maps(K: np.ndarray, dist: np.ndarray, width: int, height: int):
    """cv2.remap maps taking an ideal (pinhole, distortion-free) image to the distorted image the real lens
    makes. The ideal image is rendered with its principal point shifted by +pad so the lens never reads
    outside it. Returns (map1, map2, pad)."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9)
    ideal = cv2.undistortPoints(pts, K, dist, P=K, criteria=crit).reshape(height, width, 2)
    over = max(0.0, -float(ideal.min()), float((ideal[..., 0] - (width - 1)).max()),
               float((ideal[..., 1] - (height - 1)).max()))
    pad = int(math.ceil(over)) + 2
    m1, m2 = cv2.convertMaps((ideal[..., 0] + pad).astype(np.float32), (ideal[..., 1] + pad).astype(np.float32),
                             cv2.CV_16SC2)
    return m1, m2, pad


def sunflower(n: int) -> np.ndarray:
    """n points spread evenly over the unit disc (for sampling the light on a panel)."""
    k = np.arange(n) + 0.5
    r = np.sqrt(k / n)
    a = k * math.pi * (3 - math.sqrt(5))
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def tag_to_floor(x, y, heading, tag_size_m):
    """Per robot 3x3 affine maps from tag-side units to floor metres (N x 3 x 3)."""
    x, y, h = (np.asarray(a, float) for a in (x, y, heading))
    fx, fy = np.cos(h), np.sin(h)           # forward (tag -y)
    rx, ry = fy, -fx                        # right (tag +x)
    A = np.zeros((len(x), 3, 3))
    A[:, 0, 0], A[:, 0, 1], A[:, 0, 2] = tag_size_m * rx, -tag_size_m * fx, x
    A[:, 1, 0], A[:, 1, 1], A[:, 1, 2] = tag_size_m * ry, -tag_size_m * fy, y
    A[:, 2, 2] = 1.0
    return A
