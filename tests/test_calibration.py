"""Calibrations: the authors' real camera file, a camera calibration on rendered ChArUco views with known
intrinsics and distortion, the projector homography from the authors' projected board."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from swarmlight import calibration as cal

from conftest import SHARED_DATA

DATA = SHARED_DATA
REPO = Path(__file__).resolve().parent.parent
# the authors' homography (projector px -> camera px), from their repository
H_AUTHORS = np.array([[0.350, -0.007, 157.8], [-0.019, 0.333, 68.7], [-5.7e-6, -7.6e-5, 1.0]])


def test_c270_loads_as_the_authors_wrote_it():
    c = cal.load_camera_calibration(DATA / "c270Calib.xml")
    assert c.image_size == (640, 480)
    assert c.fx == pytest.approx(804.67778222359038) and c.fy == pytest.approx(801.43360872830135)
    assert c.cx == pytest.approx(325.27062373406415) and c.cy == pytest.approx(261.28329040927639)
    assert c.dist_coeffs.shape == (5,) and c.dist_coeffs[4] == pytest.approx(4.3309966227748351)
    assert c.rms_px == pytest.approx(0.61758020275414882)
    # the copy in config/ is the same file
    assert np.array_equal(cal.load_camera_calibration(REPO / "config" / "c270Calib.xml").camera_matrix, c.camera_matrix)


def test_broken_and_missing_files_are_named(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(cal.CalibrationError, match="nope.yaml.*does not exist"):
        cal.load_camera_calibration(missing)
    no_dist = tmp_path / "nodist.xml"
    text = (DATA / "c270Calib.xml").read_text()
    start, end = text.index("<distortion_coefficients"), text.index("</distortion_coefficients>")
    no_dist.write_text(text[:start] + text[end + len("</distortion_coefficients>"):])
    with pytest.raises(cal.CalibrationError, match=r"nodist.xml: missing field 'distortion_coefficients'"):
        cal.load_camera_calibration(no_dist)
    garbage = tmp_path / "garbage.yaml"
    garbage.write_text("this is : not : FileStorage [\n")
    with pytest.raises(cal.CalibrationError, match="garbage.yaml"):
        cal.load_camera_calibration(garbage)
    bad_proj = tmp_path / "projector.json"
    bad_proj.write_text(json.dumps({"homography_proj_to_cam": np.eye(3).tolist()}))
    with pytest.raises(cal.CalibrationError, match="projector.json: missing field 'projector_size'"):
        cal.load_projector_calibration(bad_proj)


def test_save_and_reload_yaml_and_xml(tmp_path):
    c = cal.load_camera_calibration(DATA / "c270Calib.xml")
    for name in ("cam.yaml", "cam.xml"):
        cal.save_camera_calibration(tmp_path / name, c)
        back = cal.load_camera_calibration(tmp_path / name)
        assert np.allclose(back.camera_matrix, c.camera_matrix) and np.allclose(back.dist_coeffs, c.dist_coeffs)
        assert back.image_size == c.image_size


def test_board_specs():
    b = cal.parse_board("charuco:9x6:0.03:0.022:4x4_50")
    assert (b.kind, b.cols, b.rows, b.square, b.marker, b.dictionary) == ("charuco", 9, 6, 0.03, 0.022, "DICT_4X4_50")
    assert cal.parse_board("chessboard:8x6:0.025").kind == "chessboard"
    for bad in ("charuco:9x6:0.03", "charuco:9by6:0.03:0.02:4x4_50", "charuco:9x6:0.03:0.04:4x4_50",
                "charuco:9x6:0.03:0.02:5x9_77", "square:3x3:1"):
        with pytest.raises(cal.CalibrationError):
            cal.parse_board(bad)


def test_board_image_is_the_authors_projected_board():
    board = cal.parse_projector_board("4x3", 256, 128, "4x4_50")
    mine = cal.make_board_image(board, (1024, 768))
    theirs = cv2.imread(str(DATA / "Charuco.jpg"), cv2.IMREAD_GRAYSCALE)
    assert mine.shape == theirs.shape == (768, 1024)
    assert np.count_nonzero(np.abs(mine.astype(int) - theirs) > 64) == 0


TRUE_K = np.array([[620.0, 0, 331.0], [0, 615.0, 236.0], [0, 0, 1]])
TRUE_D = np.array([-0.21, 0.06, 0.001, -0.0008, 0.0])
CAM_BOARD = "charuco:9x6:0.03:0.022:DICT_4X4_50"


def board_pose(rx, ry, rz, u, v, z, bw=0.27, bh=0.18):
    """rvec, tvec putting the board's centre on the ray through pixel (u, v) at depth z, tilted by rx, ry, rz deg."""
    r, _ = cv2.Rodrigues(np.radians([rx, ry, rz]))
    c = np.array([(u - TRUE_K[0, 2]) / TRUE_K[0, 0], (v - TRUE_K[1, 2]) / TRUE_K[1, 1], 1.0]) * z
    return cv2.Rodrigues(r)[0].ravel(), c - r @ np.array([bw / 2, bh / 2, 0])


VIEWS = [(0, 0, 0, 320, 240, 0.40), (30, 0, 0, 320, 240, 0.40), (-30, 0, 0, 320, 240, 0.40),
         (0, 30, 0, 320, 240, 0.40), (0, -30, 0, 320, 240, 0.40), (20, 20, 10, 200, 150, 0.45),
         (-20, 20, -10, 440, 150, 0.45), (20, -20, -10, 200, 330, 0.45), (-20, -20, 10, 440, 330, 0.45),
         (10, -25, 30, 320, 240, 0.36), (-25, 10, -30, 320, 240, 0.36), (35, 15, 5, 320, 260, 0.42)]


@pytest.fixture(scope="module")
def rendered_views(tmp_path_factory):
    """ChArUco views rendered through the true intrinsics and distortion, blurred, with noise; saved as PNGs."""
    truth = cal.CameraCalibration(TRUE_K, TRUE_D, (640, 480))
    board = cal.parse_board(CAM_BOARD)
    rng = np.random.default_rng(0)
    d = tmp_path_factory.mktemp("views")
    for i, spec in enumerate(VIEWS):
        v = cal.render_board_view(board, truth, *board_pose(*spec), (640, 480), px_per_unit=6000)
        v = np.clip(cv2.GaussianBlur(v.astype(float), (0, 0), 0.7) + rng.normal(0, 2, v.shape), 0, 255)
        cv2.imwrite(str(d / f"view{i:02d}.png"), v.astype(np.uint8))
    return d


def test_camera_calibration_recovers_known_intrinsics(rendered_views):
    files = sorted(rendered_views.glob("*.png"))
    images = [cv2.imread(str(f)) for f in files]
    r = cal.calibrate_camera(images, cal.parse_board(CAM_BOARD), [f.name for f in files])
    assert len(r.images) >= 10 and len(r.per_image_rms) == len(r.images)
    assert r.rms_px < 0.3 and max(r.per_image_rms) < 0.4
    for got, want in ((r.fx, 620.0), (r.fy, 615.0), (r.cx, 331.0), (r.cy, 236.0)):
        assert abs(got / want - 1) < 0.01, (got, want)
    assert r.dist_coeffs[0] == pytest.approx(TRUE_D[0], abs=0.03)


def test_calibrate_camera_command_writes_filestorage(rendered_views, tmp_path):
    out = tmp_path / "camera.yaml"
    cmd = [sys.executable, "-m", "swarmlight.cli", "calibrate", "camera", "--images", str(rendered_views / "*.png"),
           "--board", CAM_BOARD, "-o", str(out)]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "overall RMS" in p.stdout and p.stdout.count("RMS") >= 11
    c = cal.load_camera_calibration(out)
    assert abs(c.fx / 620 - 1) < 0.01 and c.image_size == (640, 480) and c.rms_px < 0.3


def camera_view_of_projector(h_proj_to_cam, size=(640, 480), seed=0, blur=1.0, noise=3.0, ss=4):
    """The authors' projected board as a camera sees it on a grey wall: warped through a known homography at ss x
    resolution and area-averaged (no aliasing), ambient light, blur, noise."""
    proj = cv2.imread(str(DATA / "Charuco.jpg"), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    t = np.array([[ss, 0, (ss - 1) / 2], [0, ss, (ss - 1) / 2], [0, 0, 1.0]])   # pixel centres under scaling
    big = cv2.warpPerspective(proj, t @ h_proj_to_cam, (size[0] * ss, size[1] * ss), flags=cv2.INTER_LINEAR)
    cam = cv2.resize(big, size, interpolation=cv2.INTER_AREA)
    cam = cv2.GaussianBlur(40 + 0.7 * cam, (0, 0), blur) + np.random.default_rng(seed).normal(0, noise, cam.shape)
    return np.clip(cam, 0, 255).astype(np.uint8)


def test_projector_homography_recovered_from_the_projected_board():
    board = cal.parse_projector_board("4x3", 256, 128, "4x4_50")
    img = camera_view_of_projector(H_AUTHORS)
    r = cal.find_projector_homography(img, board, (1024, 768))
    assert len(r.points_proj) == 30 and r.inliers.sum() >= 28      # 6 ChArUco corners + 6 markers x 4
    assert r.rms_px < 0.6
    # over the whole projector frame: camera px of the projector grid, and back in projector px
    assert cal.homography_grid_rms(r.homography_proj_to_cam, H_AUTHORS, (1024, 768)) < 0.5
    xs, ys = np.meshgrid(np.arange(0, 1024, 16.0), np.arange(0, 768, 16.0))
    grid = np.stack([xs.ravel(), ys.ravel()], -1).reshape(-1, 1, 2)
    back = cv2.perspectiveTransform(cv2.perspectiveTransform(grid, H_AUTHORS), r.homography_cam_to_proj)
    assert float(np.sqrt(np.mean(np.sum((back - grid) ** 2, axis=-1)))) < 0.5
    round_trip = r.homography_cam_to_proj @ r.homography_proj_to_cam
    assert np.allclose(round_trip / round_trip[2, 2], np.eye(3), atol=1e-9)


def test_eq4_rms_is_zero_for_the_true_homography():
    pts = np.array([[0, 0], [1023, 0], [1023, 767], [0, 767], [512, 384.0]])
    cam = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), H_AUTHORS).reshape(-1, 2)
    assert cal.back_projection_rms(H_AUTHORS, pts, cam) == pytest.approx(0.0, abs=1e-9)
    assert cal.back_projection_rms(H_AUTHORS, pts, cam + [3.0, 4.0]) == pytest.approx(5.0)


def test_calibrate_projector_command(tmp_path):
    photo = tmp_path / "photo.png"
    cv2.imwrite(str(photo), camera_view_of_projector(H_AUTHORS, seed=4))
    out = tmp_path / "projector.json"
    cmd = [sys.executable, "-m", "swarmlight.cli", "calibrate", "projector", "--image", str(photo), "--board", "4x3",
           "--square-px", "256", "--marker-px", "128", "--dict", "4x4_50", "--projector", "1024x768", "-o", str(out)]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    assert "RMS" in p.stdout
    doc = json.loads(out.read_text())
    assert set(doc) >= {"homography_proj_to_cam", "homography_cam_to_proj", "projector_size", "rms_px"}
    assert doc["projector_size"] == [1024, 768] and doc["rms_px"] < 0.6
    back = cal.load_projector_calibration(out)
    assert cal.homography_grid_rms(back.proj_to_cam, H_AUTHORS, (1024, 768)) < 0.5


def test_projector_calibration_without_the_board_says_so():
    board = cal.parse_projector_board("4x3", 256, 128, "4x4_50")
    with pytest.raises(cal.CalibrationError, match="board points"):
        cal.find_projector_homography(np.full((480, 640), 90, np.uint8), board, (1024, 768))


def test_intrinsics_of_another_mode_scale_by_the_width_and_crop_the_height():
    from swarmlight.calibration import scaled_intrinsics
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    assert np.array_equal(scaled_intrinsics(K, (640, 480), (640, 480)), K)
    assert np.allclose(scaled_intrinsics(K, (640, 480), (1280, 960)), [[1600, 0, 640], [0, 1600, 480], [0, 0, 1]])
    # 1280x720 is the middle 720 rows of the 1280x960 the sensor gives at that scale
    assert np.allclose(scaled_intrinsics(K, (640, 480), (1280, 720)), [[1600, 0, 640], [0, 1600, 360], [0, 0, 1]])
