"""A faithful re-implementation of the paper's loop (Holland & McNeely 2017; github.com/behollan/SwarmBot), to
time it beside ours on the same machine, frames and tags.

One iteration of the loop is one bit, for every robot at once (the loop is the bit clock):
1. decode the latest camera frame, to grey;
2. detect every tag with cv2.aruco's detector at its default parameters (no corner refinement, three
   adaptive-threshold windows 3, 13, 23 px), the whole frame, every bit;
3. estimate each tag's pose on its own: cv2.solvePnP (SOLVEPNP_ITERATIVE, what estimatePoseSingleMarkers ran),
   then project the data spot's centre, offset from the tag, with cv2.projectPoints;
4. draw the spots of the robots whose bit is 1 as filled circles on a black canvas (at least the projector's
   1024x768, in camera pixels), and cv2.warpPerspective the whole canvas to the projector through the
   camera->projector homography.
The authors showed the image with imshow/waitKey; no display here, for them as for us.
"""
from __future__ import annotations

import cv2
import numpy as np

from swarmlight.frames import decode_frame
from swarmlight.calibration import aruco_dictionary

from .common import Clock, Scene, cam_to_proj


class PaperPipeline:
    def __init__(self, cfg: dict, sc: Scene):
        self.scene = sc
        self.detector = cv2.aruco.ArucoDetector(aruco_dictionary(sc.dictionary), cv2.aruco.DetectorParameters())
        intr = cfg["camera"]["intrinsics"]
        k = np.asarray(intr["camera_matrix"], np.float64).reshape(3, 3)
        csize = intr.get("image_size") or sc.size
        self.k = k.copy()
        self.k[0] *= sc.size[0] / csize[0]
        self.k[1] *= sc.size[1] / csize[1]
        self.dist = np.asarray(intr.get("dist_coeffs", []), np.float64).ravel()
        robot = cfg["robot_types"]["swarmbot"]
        s = float(robot["tag_size_m"])
        self.tag_m = s
        self.obj = np.array([[-s / 2, s / 2, 0], [s / 2, s / 2, 0], [s / 2, -s / 2, 0], [-s / 2, -s / 2, 0]],
                            np.float64)
        # the panel centre in the tag's own frame (tag-side units, +y = corner 0 -> 3) as an object point (m)
        px, py = robot["panel_offset"]
        self.spot_obj = np.array([[px * s, -py * s, 0.0]], np.float64)
        self.spot_r_m = float(robot["panel_radius"]) * s
        proj = cfg["projector"]
        self.proj_size = (int(proj["width"]), int(proj["height"]))
        self.canvas_size = (max(sc.size[0], self.proj_size[0]), max(sc.size[1], self.proj_size[1]))
        self.H = cam_to_proj(sc.size)
        self.k_frame = 0

    def bit(self, levels: int = 1) -> dict:
        """One loop iteration = one bit (every robot's bit is `levels`); CPU and wall ms per stage."""
        msg = self.scene.frame(self.k_frame)
        self.k_frame += 1
        with Clock() as c_dec:
            img = decode_frame(msg)
            gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        with Clock() as c_det:
            corners, ids, _ = self.detector.detectMarkers(gray)
        spots = []
        with Clock() as c_pose:
            for c in corners if ids is not None else ():
                ok, rvec, tvec = cv2.solvePnP(self.obj, c.reshape(4, 1, 2).astype(np.float64), self.k, self.dist)
                if not ok:
                    continue
                pts, _ = cv2.projectPoints(self.spot_obj, rvec, tvec, self.k, self.dist)
                side = float(np.linalg.norm(c[0, 0] - c[0, 1]))
                spots.append((pts.reshape(2), self.spot_r_m / self.tag_m * side))
        with Clock() as c_h:
            canvas = np.zeros((self.canvas_size[1], self.canvas_size[0], 3), np.uint8)
            if levels:
                for (x, y), r in spots:
                    if np.isfinite(x) and np.isfinite(y):
                        cv2.circle(canvas, (int(round(x)), int(round(y))), max(1, int(round(r))), (255, 255, 255), -1)
            out = cv2.warpPerspective(canvas, self.H, self.proj_size)
        del out
        cpu = c_dec.cpu_ms + c_det.cpu_ms + c_pose.cpu_ms + c_h.cpu_ms
        wall = c_dec.wall_ms + c_det.wall_ms + c_pose.wall_ms + c_h.wall_ms
        return {"decode": c_dec.cpu_ms, "detect": c_det.cpu_ms, "pose": c_pose.cpu_ms, "homography": c_h.cpu_ms,
                "bit_cpu": cpu, "bit_wall": wall, "found": 0 if ids is None else len(ids)}


def run_paper(pipe: PaperPipeline, bits: int) -> dict:
    out: dict[str, list[float]] = {}
    for _ in range(bits):
        for k, v in pipe.bit().items():
            out.setdefault(k, []).append(v)
    return out
