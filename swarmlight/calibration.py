"""Calibrations: the camera's intrinsics (paper eq. 1-2) and the projector-to-camera homography (eq. 3-4).

Files:
- camera: OpenCV FileStorage (YAML, XML or JSON) with `camera_matrix` and `distortion_coefficients`, read as
  OpenCV writes them (the authors' c270Calib.xml loads as it is); `image_width`, `image_height`,
  `avg_reprojection_error` are optional.
- projector: JSON {homography_proj_to_cam, homography_cam_to_proj, projector_size [w, h], rms_px, ...}.

Pure pieces (no I/O) for the live calibration and the simulated arena: `parse_board`, `make_board_image`,
`find_projector_homography`, `back_projection_rms`, `calibrate_camera`.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np


class CalibrationError(ValueError):
    """A calibration file or board that is missing, broken or unusable (the message names which)."""


# ---------------------------------------------------------------------------------------------- dictionaries

def aruco_dictionary_id(name: str) -> int:
    """'DICT_4X4_50', '4x4_50', '4X4_50', 'apriltag_36h11' -> the cv2.aruco predefined dictionary id."""
    s = str(name).strip()
    key = s.upper()
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    if not hasattr(cv2.aruco, key):
        names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise CalibrationError(f"unknown ArUco dictionary {name!r}; known: {', '.join(names)}")
    return int(getattr(cv2.aruco, key))


def aruco_dictionary_name(name: str) -> str:
    """Canonical spelling 'DICT_4X4_50' of a dictionary name."""
    aruco_dictionary_id(name)
    key = str(name).strip().upper()
    return key if key.startswith("DICT_") else "DICT_" + key


def aruco_dictionary(name: str):
    return cv2.aruco.getPredefinedDictionary(aruco_dictionary_id(name))


# The predefined dictionaries a swarm's tags are drawn from, smallest first: ids 0..N-1 of the first that holds N.
# 4x4 tags (6 cells across with the border) up to 1000 ids, then the original ArUco's 1024 5x5 (7 cells across: at
# the same side, each cell 6/7 the size; swarmlight/scenes.py scales the camera to keep the cell's pixels).
TAG_DICTIONARIES = ("DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000", "DICT_ARUCO_ORIGINAL")


def dictionary_ids(name: str) -> int:
    """How many ids the dictionary holds."""
    return int(aruco_dictionary(name).bytesList.shape[0])


def dictionary_for(ids: int) -> str:
    """The smallest of TAG_DICTIONARIES holding ids 0..ids-1; a CalibrationError where none does."""
    for name in TAG_DICTIONARIES:
        if ids <= dictionary_ids(name):
            return name
    raise CalibrationError(f"{ids} tag ids: the largest predefined ArUco dictionary ({TAG_DICTIONARIES[-1]}) holds "
                           f"{dictionary_ids(TAG_DICTIONARIES[-1])}; more robots need a larger (custom) dictionary")


# ---------------------------------------------------------------------------------------------- boards

@dataclass(frozen=True)
class BoardSpec:
    """A calibration board. kind 'charuco' or 'chessboard'; cols x rows squares; lengths in the board's unit
    (metres for a printed board, projector pixels for a projected one)."""
    kind: str
    cols: int
    rows: int
    square: float
    marker: float = 0.0
    dictionary: str = "DICT_4X4_50"
    first_id: int = 0          # the board's markers are ids first_id, first_id + 1, ...

    @property
    def n_markers(self) -> int:
        return (self.cols * self.rows) // 2

    def charuco(self):
        if self.kind != "charuco":
            raise CalibrationError(f"board {self} is not a ChArUco board")
        d = aruco_dictionary(self.dictionary)
        ids = np.arange(self.first_id, self.first_id + self.n_markers, dtype=np.int32)
        if self.first_id < 0 or ids[-1] >= d.bytesList.shape[0]:
            raise CalibrationError(f"board markers {self.first_id}..{ids[-1]} are not all ids of {self.dictionary}")
        return cv2.aruco.CharucoBoard((self.cols, self.rows), float(self.square), float(self.marker), d, ids)

    def with_last_ids(self) -> "BoardSpec":
        """The same board on the dictionary's last ids: robots wear the first ones (0..N-1), and a robot's tag
        read as a board marker would spoil the fit."""
        from dataclasses import replace
        return replace(self, first_id=int(aruco_dictionary(self.dictionary).bytesList.shape[0]) - self.n_markers)


def parse_size(text: str, what: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise CalibrationError(f"{what}: {text!r} is not COLSxROWS (e.g. 5x7)")
    return int(m.group(1)), int(m.group(2))


def parse_board(spec: str) -> BoardSpec:
    """'charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT' or 'chessboard:COLSxROWS:SQUARE_M' -> BoardSpec.
    For a chessboard COLSxROWS counts squares (inner corners are (COLS-1)x(ROWS-1)), as for ChArUco."""
    parts = spec.split(":")
    kind = parts[0].strip().lower()
    try:
        if kind == "charuco" and len(parts) == 5:
            cols, rows = parse_size(parts[1], "board size")
            b = BoardSpec("charuco", cols, rows, float(parts[2]), float(parts[3]),
                          aruco_dictionary_name(parts[4]))
            if not 0 < b.marker < b.square:
                raise CalibrationError(f"board {spec!r}: marker length {b.marker} must be in (0, square {b.square})")
            return b
        if kind == "chessboard" and len(parts) == 3:
            cols, rows = parse_size(parts[1], "board size")
            return BoardSpec("chessboard", cols, rows, float(parts[2]))
    except ValueError as e:
        if isinstance(e, CalibrationError):
            raise
        raise CalibrationError(f"board {spec!r}: {e}") from None
    raise CalibrationError(f"board {spec!r}: expected charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT "
                           f"or chessboard:COLSxROWS:SQUARE_M")


def make_board_image(board: BoardSpec, size: tuple[int, int]) -> np.ndarray:
    """The ChArUco board drawn centred in a black-bordered mono8 image of size (w, h), one board unit = one
    pixel (so a 4x3 board of 256 px squares fills a 1024x768 projector frame exactly)."""
    w, h = int(size[0]), int(size[1])
    bw, bh = int(round(board.cols * board.square)), int(round(board.rows * board.square))
    if bw > w or bh > h:
        raise CalibrationError(f"board {bw}x{bh} px does not fit in {w}x{h}")
    img = np.zeros((h, w), np.uint8)
    ox, oy = board_offset(board, size)
    img[oy:oy + bh, ox:ox + bw] = board.charuco().generateImage((bw, bh), marginSize=0, borderBits=1)
    return img


def board_offset(board: BoardSpec, size: tuple[int, int]) -> tuple[int, int]:
    """Top-left pixel of the board in an image of size (w, h) made by make_board_image."""
    bw, bh = int(round(board.cols * board.square)), int(round(board.rows * board.square))
    return (int(size[0]) - bw) // 2, (int(size[1]) - bh) // 2


# ---------------------------------------------------------------------------------------------- camera files

@dataclass
class CameraCalibration:
    camera_matrix: np.ndarray               # 3x3
    dist_coeffs: np.ndarray                 # (n,) n in 4, 5, 8, 12, 14
    image_size: tuple[int, int] | None = None   # (w, h)
    rms_px: float | None = None
    per_image_rms: list[float] = field(default_factory=list)
    images: list[str] = field(default_factory=list)
    path: str | None = None

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    def to_dict(self) -> dict:
        """Plain numbers, for a core's config (so replay needs no file)."""
        return {"camera_matrix": self.camera_matrix.tolist(), "dist_coeffs": self.dist_coeffs.ravel().tolist(),
                "image_size": list(self.image_size) if self.image_size else None, "rms_px": self.rms_px}

    @classmethod
    def from_dict(cls, d: dict, where: str = "camera intrinsics") -> "CameraCalibration":
        try:
            k = np.asarray(d["camera_matrix"], float).reshape(3, 3)
            dist = np.asarray(d.get("dist_coeffs", []), float).ravel()
        except KeyError as e:
            raise CalibrationError(f"{where}: missing field {e.args[0]!r}") from None
        except ValueError as e:
            raise CalibrationError(f"{where}: camera_matrix must be 3x3 numbers ({e})") from None
        size = d.get("image_size")
        return cls(k, dist, tuple(int(v) for v in size) if size else None, d.get("rms_px"))


def camera_lens(cam: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """The [camera] section's lens for its own mode, (K, dist_coeffs), from its embedded intrinsics
    (embed_camera_calibration); None without them."""
    intr = cam.get("intrinsics")
    if not intr:
        return None
    c = CameraCalibration.from_dict(intr, "[camera] intrinsics")
    return scaled_intrinsics(c.camera_matrix, c.image_size, (int(cam["width"]), int(cam["height"]))), c.dist_coeffs


def scaled_intrinsics(K, calib_size: tuple[int, int] | None, frame_size: tuple[int, int]) -> np.ndarray:
    """The intrinsics of a calibration made at calib_size (w, h) for the camera's frame_size mode: scaled by
    the width, then centre-cropped vertically, as a webcam's modes share its sensor (the C270's 4:3 modes and
    its 16:9 1280x720 share the sensor's middle; scaling x and y apart would put 1280x720 tags 23 % too near).
    The distortion coefficients, in normalised coordinates, stay as they are. One model for the arena's true
    camera and for detect's poses."""
    K = np.asarray(K, float).copy()
    if not calib_size or tuple(calib_size) == tuple(frame_size):
        return K
    (cw, ch), (width, height) = calib_size, frame_size
    s = width / cw
    K[0, 0] *= s
    K[1, 1] *= s
    K[0, 2] *= s
    K[1, 2] = K[1, 2] * s - (ch * s - height) / 2.0
    return K


_MATRIX_NAMES = ("camera_matrix", "cameraMatrix", "K")
_DIST_NAMES = ("distortion_coefficients", "dist_coeffs", "distCoeffs", "D")


def load_camera_calibration(path: str | Path) -> CameraCalibration:
    """Read an OpenCV FileStorage calibration (YAML, XML, JSON) as OpenCV writes it."""
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"camera calibration file {p} does not exist")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error as e:
        raise CalibrationError(f"camera calibration file {p} is not OpenCV FileStorage: "
                               f"{str(e).strip().splitlines()[-1]}") from None
    if not fs.isOpened():
        raise CalibrationError(f"camera calibration file {p} cannot be opened as OpenCV FileStorage")
    try:
        def mat(names, what):
            for n in names:
                node = fs.getNode(n)
                if not node.empty():
                    m = node.mat()
                    if m is None:
                        raise CalibrationError(f"camera calibration file {p}: field {n!r} is not a matrix")
                    return n, np.asarray(m, float)
            raise CalibrationError(f"camera calibration file {p}: missing field {names[0]!r} ({what})")

        kn, k = mat(_MATRIX_NAMES, "the 3x3 intrinsic matrix")
        if k.shape != (3, 3):
            raise CalibrationError(f"camera calibration file {p}: field {kn!r} is {k.shape[0]}x{k.shape[1]}, not 3x3")
        dn, dist = mat(_DIST_NAMES, "the distortion coefficients")
        dist = dist.ravel()
        if dist.size not in (4, 5, 8, 12, 14):
            raise CalibrationError(f"camera calibration file {p}: field {dn!r} has {dist.size} values, "
                                   f"expected 4, 5, 8, 12 or 14")
        w, h = fs.getNode("image_width"), fs.getNode("image_height")
        size = (int(w.real()), int(h.real())) if not w.empty() and not h.empty() else None
        e = fs.getNode("avg_reprojection_error")
        rms = None if e.empty() else float(e.real())
    finally:
        fs.release()
    if not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(f"camera calibration file {p}: field {kn!r} has no positive fx, fy")
    return CameraCalibration(k, dist, size, rms, path=str(p))


def save_camera_calibration(path: str | Path, calib: CameraCalibration) -> None:
    """Write OpenCV FileStorage; the format follows the suffix (.yaml/.yml, .xml, .json)."""
    p = Path(path)
    if p.suffix.lower() not in (".yaml", ".yml", ".xml", ".json"):
        raise CalibrationError(f"camera calibration file {p}: suffix must be .yaml, .yml, .xml or .json")
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
    if not fs.isOpened():
        raise CalibrationError(f"camera calibration file {p} cannot be written")
    try:
        if calib.image_size:
            fs.write("image_width", int(calib.image_size[0]))
            fs.write("image_height", int(calib.image_size[1]))
        fs.write("flags", 0)
        fs.write("camera_matrix", np.asarray(calib.camera_matrix, float))
        fs.write("distortion_coefficients", np.asarray(calib.dist_coeffs, float).reshape(1, -1))
        if calib.rms_px is not None:
            fs.write("avg_reprojection_error", float(calib.rms_px))
        if calib.per_image_rms:
            fs.write("per_view_reprojection_errors", np.asarray(calib.per_image_rms, float).reshape(-1, 1))
    finally:
        fs.release()


# ---------------------------------------------------------------------------------------------- camera calibration

def board_points(image: np.ndarray, board: BoardSpec) -> tuple[np.ndarray, np.ndarray] | None:
    """(object points Nx3, image points Nx2) of the board's corners found in one image, or None."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if board.kind == "charuco":
        cb = board.charuco()
        cc, ci, _, _ = cv2.aruco.CharucoDetector(cb).detectBoard(gray)
        if ci is None or len(ci) < 6:
            return None
        obj, img = cb.matchImagePoints(cc, ci)
        return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)
    pattern = (board.cols - 1, board.rows - 1)
    ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_ACCURACY)
    if not ok:
        return None
    grid = np.mgrid[0:pattern[0], 0:pattern[1]].T.reshape(-1, 2) * board.square
    obj = np.hstack([grid, np.zeros((len(grid), 1))]).astype(np.float32)
    return obj, corners.reshape(-1, 2).astype(np.float32)


def calibrate_camera(images: Sequence[np.ndarray], board: BoardSpec, names: Sequence[str] | None = None,
                     flags: int = 0) -> CameraCalibration:
    """Intrinsics and distortion from views of a board. rms_px overall, per_image_rms per used view
    (names of the used views in .images). Raises CalibrationError if fewer than 3 views show the board."""
    names = list(names) if names is not None else [f"image {i}" for i in range(len(images))]
    objs, imgs, used, size = [], [], [], None
    for im, name in zip(images, names):
        s = (im.shape[1], im.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise CalibrationError(f"{name}: size {s[0]}x{s[1]} differs from the first image's {size[0]}x{size[1]}")
        found = board_points(im, board)
        if found is not None:
            objs.append(found[0])
            imgs.append(found[1])
            used.append(name)
    if len(objs) < 3:
        raise CalibrationError(f"the board was found in {len(objs)} of {len(names)} images; need at least 3")
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(objs, imgs, size, None, None, flags=flags)
    per = []
    for o, i, r, t in zip(objs, imgs, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, k, dist)
        per.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - i) ** 2, axis=1)))))
    return CameraCalibration(np.asarray(k, float), np.asarray(dist, float).ravel(), size, float(rms), per, used)


def render_board_view(board: BoardSpec, calib: CameraCalibration, rvec, tvec, size: tuple[int, int],
                      px_per_unit: float = 2000.0) -> np.ndarray:
    """A mono8 camera image of a (printed, white-margined) board at pose rvec, tvec (board units) through a
    camera with calib's intrinsics and distortion: exact per-pixel ray casting, for testing calibrations."""
    bw, bh = board.cols * board.square, board.rows * board.square
    margin = board.square
    tex_w, tex_h = int(round((bw + 2 * margin) * px_per_unit)), int(round((bh + 2 * margin) * px_per_unit))
    tex = np.full((tex_h, tex_w), 255, np.uint8)
    m = int(round(margin * px_per_unit))
    inner = (int(round(bw * px_per_unit)), int(round(bh * px_per_unit)))
    if board.kind == "charuco":
        tex[m:m + inner[1], m:m + inner[0]] = board.charuco().generateImage(inner, marginSize=0, borderBits=1)
    else:
        sq = board.square * px_per_unit
        yy, xx = np.mgrid[0:inner[1], 0:inner[0]]
        tex[m:m + inner[1], m:m + inner[0]] = np.where(((xx // sq + yy // sq) % 2) == 0, 0, 255).astype(np.uint8)
    w, h = size
    pix = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), -1).reshape(-1, 1, 2)
    norm = cv2.undistortPoints(pix, calib.camera_matrix, calib.dist_coeffs, None, None, None,
                                   (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)).reshape(-1, 2)
    r, _ = cv2.Rodrigues(np.asarray(rvec, float))
    hmat = np.column_stack([r[:, 0], r[:, 1], np.asarray(tvec, float).ravel()])
    bp = np.linalg.solve(hmat, np.column_stack([norm, np.ones(len(norm))]).T).T
    bx, by = bp[:, 0] / bp[:, 2], bp[:, 1] / bp[:, 2]
    # board unit coordinate X -> texture pixel centre (X + margin) * ppu - 0.5
    mapx = ((bx + margin) * px_per_unit - 0.5).reshape(h, w).astype(np.float32)
    mapy = ((by + margin) * px_per_unit - 0.5).reshape(h, w).astype(np.float32)
    # supersample-free area filter: blur the texture to about one camera pixel's footprint first
    scale = px_per_unit * float(np.median(np.abs(bp[:, 2]))) / calib.fx if len(bp) else 1.0
    if scale > 1.5:
        k = int(scale) | 1
        tex = cv2.blur(tex, (k, k))
    return cv2.remap(tex, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=128)


# ---------------------------------------------------------------------------------------------- projector homography

@dataclass
class ProjectorCalibration:
    homography_proj_to_cam: np.ndarray      # 3x3: x_cam = H x_proj (paper eq. 3)
    homography_cam_to_proj: np.ndarray
    projector_size: tuple[int, int]
    rms_px: float                           # eq. 4 back-projection RMS in camera px, over the inliers
    points_proj: np.ndarray                 # Nx2 projector px of the points used
    points_cam: np.ndarray                  # Nx2 camera px
    inliers: np.ndarray                     # N bools

    def to_json(self) -> dict:
        return {"homography_proj_to_cam": self.homography_proj_to_cam.tolist(),
                "homography_cam_to_proj": self.homography_cam_to_proj.tolist(),
                "projector_size": [int(v) for v in self.projector_size],
                "rms_px": float(self.rms_px),
                "points": int(len(self.points_proj)), "inliers": int(np.count_nonzero(self.inliers))}


def parse_projector_board(board: str, square_px: float, marker_px: float, dictionary: str) -> BoardSpec:
    cols, rows = parse_size(board, "--board")
    if not 0 < marker_px < square_px:
        raise CalibrationError(f"marker {marker_px} px must be in (0, square {square_px} px)")
    return BoardSpec("charuco", cols, rows, float(square_px), float(marker_px), aruco_dictionary_name(dictionary))


def back_projection_rms(h_proj_to_cam: np.ndarray, points_proj: np.ndarray, points_cam: np.ndarray) -> float:
    """Paper eq. 4 as an RMS: sqrt(mean |x'_i - H x_i|^2) in camera pixels."""
    if len(points_proj) == 0:
        return float("nan")
    mapped = cv2.perspectiveTransform(np.asarray(points_proj, np.float64).reshape(-1, 1, 2), h_proj_to_cam)
    d = mapped.reshape(-1, 2) - np.asarray(points_cam, np.float64).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def projector_board_points(camera_image: np.ndarray, board: BoardSpec, projector_size: tuple[int, int]):
    """Correspondences (projector px Nx2, camera px Nx2): the ChArUco chessboard corners and the corners of
    every ArUco marker found. Projector px use OpenCV's convention (pixel centres at integers)."""
    gray = camera_image if camera_image.ndim == 2 else cv2.cvtColor(camera_image, cv2.COLOR_BGR2GRAY)
    cb = board.charuco()
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.CharucoDetector(cb, cv2.aruco.CharucoParameters(), params)
    cc, ci, mc, mi = det.detectBoard(gray)
    ox, oy = board_offset(board, projector_size)
    off = np.array([ox - 0.5, oy - 0.5])   # board unit X sits on the edge between pixels X-1 and X
    proj, cam = [], []
    if ci is not None and len(ci):
        obj, img = cb.matchImagePoints(cc, ci)
        proj.append(obj.reshape(-1, 3)[:, :2] + off)
        cam.append(img.reshape(-1, 2))
    if mi is not None and len(mi):
        ids = list(cb.getIds().ravel())
        objp = cb.getObjPoints()
        for corners, mid in zip(mc, mi.ravel()):
            if mid in ids:
                proj.append(np.asarray(objp[ids.index(mid)]).reshape(-1, 3)[:, :2] + off)
                cam.append(np.asarray(corners).reshape(-1, 2))
    if not proj:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.vstack(proj).astype(np.float64), np.vstack(cam).astype(np.float64)


def find_projector_homography(camera_image: np.ndarray, board: BoardSpec, projector_size: tuple[int, int],
                              ransac_px: float = 2.0) -> ProjectorCalibration:
    """Find the projected ChArUco board in a camera image and fit x_cam = H x_proj with RANSAC, refined on the
    inliers by minimising eq. 4 (Levenberg-Marquardt). Raises CalibrationError with too few points."""
    pp, pc = projector_board_points(camera_image, board, projector_size)
    if len(pp) < 8:
        raise CalibrationError(f"found {len(pp)} board points in the camera image; need at least 8 "
                               f"(is the {board.cols}x{board.rows} {board.dictionary} board in view?)")
    h, mask = cv2.findHomography(pp, pc, cv2.RANSAC, ransac_px, maxIters=5000, confidence=0.999)
    if h is None:
        raise CalibrationError("no homography fits the board points")
    inl = mask.ravel().astype(bool)
    h, _ = cv2.findHomography(pp[inl], pc[inl], 0)   # least squares + LM refinement on the inliers
    h = h / h[2, 2]
    hinv = np.linalg.inv(h)
    return ProjectorCalibration(h, hinv / hinv[2, 2], (int(projector_size[0]), int(projector_size[1])),
                                back_projection_rms(h, pp[inl], pc[inl]), pp, pc, inl)


def homography_grid_rms(h_est: np.ndarray, h_true: np.ndarray, size: tuple[int, int], step: int = 16) -> float:
    """RMS distance (in the target frame) between two homographies' images of a grid over a (w, h) frame."""
    xs, ys = np.meshgrid(np.arange(0, size[0], step, dtype=float), np.arange(0, size[1], step, dtype=float))
    pts = np.stack([xs.ravel(), ys.ravel()], -1).reshape(-1, 1, 2)
    a = cv2.perspectiveTransform(pts, h_est).reshape(-1, 2)
    b = cv2.perspectiveTransform(pts, h_true).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def save_projector_calibration(path: str | Path, calib: ProjectorCalibration) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(calib.to_json(), indent=2) + "\n")


def projector_calibration_path(config: dict) -> str:
    """The projector calibration a hardware run uses: [projector] calibration when set, else the file `up`'s
    first-run calibration saves and later runs reuse ([projector] calibration_default); relative to the
    repository root."""
    from .config import resolve_path
    proj = config.get("projector") or {}
    return resolve_path(str(proj.get("calibration") or proj.get("calibration_default") or "calibration/projector.json"))


@dataclass(frozen=True)
class ProjectorHomography:
    proj_to_cam: np.ndarray
    cam_to_proj: np.ndarray
    projector_size: tuple[int, int]
    rms_px: float | None


def read_json_file(path: str | Path, what: str, error: type[Exception] = CalibrationError):
    """The JSON document of a calibration file, or `error` naming the file and what is wrong with it."""
    p = Path(path)
    if not p.is_file():
        raise error(f"{what} {p} does not exist")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise error(f"{what} {p} is not valid JSON: {e}") from None


def load_projector_calibration(path: str | Path) -> ProjectorHomography:
    p = Path(path)
    doc = read_json_file(p, "projector calibration file")
    if not isinstance(doc, dict):
        raise CalibrationError(f"projector calibration file {p}: top level is not an object")
    for f in ("homography_proj_to_cam", "projector_size"):
        if f not in doc:
            raise CalibrationError(f"projector calibration file {p}: missing field {f!r}")
    try:
        h = np.asarray(doc["homography_proj_to_cam"], float).reshape(3, 3)
    except (ValueError, TypeError):
        raise CalibrationError(f"projector calibration file {p}: field 'homography_proj_to_cam' "
                               "is not 3x3 numbers") from None
    if "homography_cam_to_proj" in doc:
        try:
            hinv = np.asarray(doc["homography_cam_to_proj"], float).reshape(3, 3)
        except (ValueError, TypeError):
            raise CalibrationError(f"projector calibration file {p}: field 'homography_cam_to_proj' "
                                   "is not 3x3 numbers") from None
    else:
        hinv = np.linalg.inv(h)
    size = doc["projector_size"]
    if not (isinstance(size, list) and len(size) == 2):
        raise CalibrationError(f"projector calibration file {p}: field 'projector_size' must be [w, h]")
    return ProjectorHomography(h, hinv, (int(size[0]), int(size[1])), doc.get("rms_px"))


def load_cam_to_proj(path: str) -> list:
    """The camera->projector homography of a projector.json, as the project service's core takes it; ValueError
    naming the file and what is wrong."""
    try:
        with open(path) as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"projector calibration {path} does not exist (run `swarmlight calibrate projector`)")
    except json.JSONDecodeError as e:
        raise ValueError(f"projector calibration {path} is not valid JSON: {e}")
    if "homography_cam_to_proj" not in doc:
        raise ValueError(f"projector calibration {path} has no field homography_cam_to_proj")
    return doc["homography_cam_to_proj"]


def glob_images(pattern: str) -> list[tuple[str, np.ndarray]]:
    """Read every image matching a glob (sorted); CalibrationError naming the pattern or the unreadable file."""
    import glob as _glob
    files = sorted(_glob.glob(pattern))
    if not files:
        raise CalibrationError(f"no images match {pattern!r}")
    out = []
    for f in files:
        im = cv2.imread(f, cv2.IMREAD_COLOR)
        if im is None:
            raise CalibrationError(f"image {f} cannot be read")
        out.append((f, im))
    return out


def embed_camera_calibration(config: dict, base_dir: str | Path | None = None) -> dict:
    """A copy of a full config with `camera.intrinsics` filled from the file `camera.calibration` (so a core
    and its published config need no file). A relative path is relative to base_dir (default: the repository
    root). No file named: unchanged. The shell calls this, not the core."""
    import copy
    out = copy.deepcopy(config)
    cam = out.setdefault("camera", {})
    path = cam.get("calibration") or ""
    if path and not cam.get("intrinsics"):
        p = Path(path)
        if not p.is_absolute():
            if base_dir is None:
                from .config import ROOT as base_dir
            p = Path(base_dir) / p
        cam["intrinsics"] = load_camera_calibration(p).to_dict()
    return out
