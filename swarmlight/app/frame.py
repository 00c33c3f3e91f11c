"""The arena frame: poses in metres on the floor, the frame of the simulator's ground truth.

A floor calibration fits one homography from the camera's undistorted pixels to the plane of the robots' tags,
in floor metres, from reference tags at known floor positions (`swarmlight calibrate arena`: on hardware a file
of where the user put them; on the simulated arena the arena's own ground truth, which is what a user's tape
measure is on the real floor). Saved as JSON (calibration/arena.json, like calibration/projector.json) and
reused. A tag's pose: its corners undistorted, mapped, the centre where the diagonals cross, the heading from
the tag's bottom edge to its top edge (the robot drives along the tag's -y, config [robot_types]).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..floor import FloorFrame, quad_centre, tag_corners_on_floor, tag_pose
from .errors import NoArenaFrame


@dataclass(frozen=True)
class Pose:
    """A robot on the floor: metres in the arena frame, heading in radians (0 along +x, counter-clockwise),
    stamp_ns the camera frame's stamp (simulated time on the simulated arena)."""
    x_m: float
    y_m: float
    heading_rad: float
    stamp_ns: int


@dataclass
class ArenaFrame:
    homography: np.ndarray            # undistorted camera px -> floor m (the tags' plane)
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    image_size: tuple[int, int]       # the camera frame size the pixels are of
    floor: tuple[float, float, float, float]   # x0, y0, x1, y1: where bodies may be, metres
    rms_m: float = 0.0
    points: int = 0
    source: str = ""

    # -- mapping
    def undistort(self, px) -> np.ndarray:
        p = np.asarray(px, np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(p, self.camera_matrix, self.dist_coeffs, P=self.camera_matrix).reshape(-1, 2)

    def floor_frame(self) -> FloorFrame:
        """The mapping itself, as the services use it (swarmlight/floor.py)."""
        return FloorFrame(self.homography, self.floor, self.camera_matrix, self.dist_coeffs)

    def to_floor(self, px) -> np.ndarray:
        """Camera px (distorted, as detect gives them) -> floor metres, (N, 2)."""
        return self.floor_frame().to_floor(px)

    def pose(self, corners, stamp_ns: int) -> Pose:
        return Pose(*tag_pose(self.to_floor(corners)), int(stamp_ns))

    def poses(self, detections: dict) -> dict[int, Pose]:
        stamp = int(detections["stamp_ns"])
        return {i: Pose(*p, stamp) for i, p in self.floor_frame().poses(detections.get("markers", [])).items()}

    def inside(self, x: float, y: float, radius: float) -> bool:
        x0, y0, x1, y1 = self.floor
        return x0 + radius <= x <= x1 - radius and y0 + radius <= y <= y1 - radius

    # -- files
    def to_json(self) -> dict:
        return {"kind": "swarmlight arena frame", "homography": self.homography.tolist(),
                "camera_matrix": self.camera_matrix.tolist(), "dist_coeffs": self.dist_coeffs.ravel().tolist(),
                "image_size": list(self.image_size), "floor_m": list(self.floor), "rms_m": self.rms_m,
                "points": self.points, "source": self.source}

    @classmethod
    def from_json(cls, d: dict, where: str = "arena frame") -> "ArenaFrame":
        try:
            H = np.asarray(d["homography"], np.float64).reshape(3, 3)
            K = np.asarray(d["camera_matrix"], np.float64).reshape(3, 3)
            dist = np.asarray(d.get("dist_coeffs", []), np.float64).ravel()
            size = tuple(int(v) for v in d["image_size"])
            floor = tuple(float(v) for v in d["floor_m"])
        except (KeyError, TypeError, ValueError) as e:
            raise NoArenaFrame(f"{where}: not an arena frame ({type(e).__name__}: {e}); make one with "
                               f"`swarmlight calibrate arena`") from None
        if len(size) != 2 or len(floor) != 4 or not np.all(np.isfinite(H)):
            raise NoArenaFrame(f"{where}: image_size needs 2 numbers, floor_m 4, the homography finite numbers")
        return cls(H, K, dist, size, floor, float(d.get("rms_m", 0.0)), int(d.get("points", 0)),
                   str(d.get("source", "")))

    def save(self, path: str | Path) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(self.to_json(), indent=2) + "\n")


def load_arena_frame(path: str | Path) -> ArenaFrame:
    from swarmlight.calibration import read_json_file
    d = read_json_file(path, "arena frame (`swarmlight calibrate arena` makes it)", NoArenaFrame)
    if not isinstance(d, dict):
        raise NoArenaFrame(f"arena frame {path}: top level is not an object")
    return ArenaFrame.from_json(d, str(path))


def fit_arena_frame(pairs, camera_matrix, dist_coeffs, image_size, floor, tag_m: float | None = None,
                    source: str = "") -> ArenaFrame:
    """The arena frame from reference sightings: pairs of (detected corners (4, 2) px, (x, y[, heading]) on the
    floor). With a heading and the tag size, all four corners are reference points; else the centre."""
    img, flo = [], []
    K, dist = np.asarray(camera_matrix, float), np.asarray(dist_coeffs, float).ravel()
    frame = ArenaFrame(np.eye(3), K, dist, tuple(image_size), tuple(floor))
    for corners, ref in pairs:
        u = frame.undistort(corners)
        if len(ref) >= 3 and tag_m:
            img += list(u)
            flo += list(tag_corners_on_floor(ref[0], ref[1], ref[2], tag_m))
        else:
            img.append(quad_centre(u))
            flo.append(ref[:2])
    if len(img) < 4:
        raise NoArenaFrame(f"arena calibration: {len(img)} reference points; at least 4 (4 tags without a "
                           f"heading, 1 with one) are needed")
    img, flo = np.asarray(img, float), np.asarray(flo, float)
    H, _ = cv2.findHomography(img, flo, 0)
    if H is None:
        raise NoArenaFrame("arena calibration: the reference points are degenerate (all on a line?)")
    frame.homography = H
    res = cv2.perspectiveTransform(img.reshape(-1, 1, 2), H).reshape(-1, 2) - flo
    frame.rms_m = float(np.sqrt((res ** 2).sum(axis=1).mean()))
    frame.points, frame.source = len(img), source
    return frame


def pairs_from_truth(dets: dict[int, dict], truths: dict[int, dict],
                     heading: bool = False) -> tuple[list, tuple[float, float] | None]:
    """Reference sightings from the simulated arena: each tag seen in a camera frame, with where the arena's
    ground truth says it was at that frame's stamp: its centre (whatever the tag size), or with HEADING its pose
    (x, y, heading: its four corners, for fewer than 4 robots). Returns (pairs, floor width and height)."""
    pairs, floor = [], None
    for s in sorted(set(dets) & set(truths)):
        truth = {r["id"]: r for r in truths[s]["robots"]}
        floor = truths[s].get("floor_m") or floor
        for m in dets[s].get("markers", []):
            r = truth.get(int(m["id"]))
            if r is not None and m.get("corners"):
                ref = (r["x_m"], r["y_m"], r["heading_rad"]) if heading and "heading_rad" in r else (r["x_m"], r["y_m"])
                pairs.append((m["corners"], ref))
    return pairs, (tuple(floor) if floor else None)


def pairs_from_reference(dets: list[dict], reference: dict[int, tuple]) -> list:
    """Reference sightings on hardware: the tags of REFERENCE ({id: (x, y[, heading])}, where the user put
    them) in every camera frame."""
    return [(m["corners"], tuple(reference[int(m["id"])])) for d in dets for m in d.get("markers", [])
            if int(m["id"]) in reference and m.get("corners")]


def load_reference(path: str | Path) -> tuple[dict[int, tuple], tuple[float, float] | None]:
    """A reference file: {"tags": {"ID": [x, y] or [x, y, heading]}, "floor_m": [width, height]} (JSON)."""
    p = Path(path)
    try:
        d = json.loads(p.read_text())
        tags = {int(k): tuple(float(v) for v in xy) for k, xy in d["tags"].items()}
        floor = tuple(float(v) for v in d["floor_m"]) if d.get("floor_m") else None
    except FileNotFoundError:
        raise NoArenaFrame(f"reference file {p} does not exist") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise NoArenaFrame(f"reference file {p}: expected {{\"tags\": {{\"ID\": [x, y]}}, \"floor_m\": [w, h]}}, "
                           f"({type(e).__name__}: {e})") from None
    bad = [k for k, v in tags.items() if len(v) not in (2, 3)]
    if bad:
        raise NoArenaFrame(f"reference file {p}: tag {bad[0]} needs [x, y] or [x, y, heading]")
    return tags, floor
