"""`swarmlight calibrate camera|projector`.

camera:    --images GLOB --board charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT | chessboard:COLSxROWS:SQUARE_M
           -o camera.yaml   (intrinsics + distortion, RMS per image and overall, OpenCV FileStorage)
projector: --image PATH --board 4x3 --square-px 256 --marker-px 128 --dict 4x4_50 --projector 1024x768
           -o projector.json   (offline, from a camera photo of the projected ChArUco board)
"""
from __future__ import annotations

import json
import time

import cv2

from .. import calibration as cal
from .. import config as configmod
from ..bus import add_bus_args
from ..startup import LIVE_BOARD, OFFLINE_BOARD


def run_camera(args) -> int:
    board = cal.parse_board(args.board)
    files = cal.glob_images(args.images)
    result = cal.calibrate_camera([im for _, im in files], board, [f for f, _ in files])
    skipped = [f for f, _ in files if f not in result.images]
    for name, e in zip(result.images, result.per_image_rms):
        print(f"  {name}: RMS {e:.3f} px")
    for name in skipped:
        print(f"  {name}: board not found, skipped")
    print(f"overall RMS {result.rms_px:.3f} px over {len(result.images)} of {len(files)} images; "
          f"fx {result.fx:.2f} fy {result.fy:.2f} cx {result.cx:.2f} cy {result.cy:.2f}; "
          f"dist {[round(float(v), 5) for v in result.dist_coeffs]}")
    cal.save_camera_calibration(args.output, result)
    print(f"wrote {args.output}")
    return 0


def live_projector(args, board, size) -> "cal.ProjectorCalibration":
    """Have the running project service show the board, take the camera frames that saw it, fit the homography
    on each and keep the one with the smallest back-projection error; then give the projector back."""
    from ..bus import Bus, bus_config_from_args
    from ..startup import Session
    with Bus(bus_config_from_args(args), "calibrate") as bus:
        session = Session(bus)
        missing = bus.wait_for(["project", "capture"], args.wait)
        if missing:
            raise cal.CalibrationError(f"live calibration needs the project and capture services running; "
                                       f"not found: {', '.join(missing)}")
        result = session.fit_projector(board.with_last_ids(), size, args.frames, args.wait)
        time.sleep(0.2)
    return result


def run_projector(args) -> int:
    dflt = OFFLINE_BOARD if args.image else LIVE_BOARD
    board = cal.parse_projector_board(args.board or dflt[0], args.square_px or dflt[1], args.marker_px or dflt[2],
                                      args.dict)
    if not args.image:
        size = cal.parse_size(args.projector, "--projector")
        result = live_projector(args, board, size)
        print(f"live: best back-projection RMS (eq. 4) {result.rms_px:.3f} px")
        cal.save_projector_calibration(args.output, result)
        print(f"wrote {args.output}")
        if args.json:
            print(json.dumps(result.to_json()))
        return 0
    size = cal.parse_size(args.projector, "--projector")
    img = cv2.imread(args.image, cv2.IMREAD_COLOR)
    if img is None:
        raise cal.CalibrationError(f"image {args.image} cannot be read")
    result = cal.find_projector_homography(img, board, size)
    n, k = len(result.points_proj), int(result.inliers.sum())
    print(f"{args.image}: {k} of {n} board points inliers; back-projection RMS (eq. 4) {result.rms_px:.3f} px")
    print("homography projector -> camera:\n" + "\n".join(
        "  [" + ", ".join(f"{v: .6g}" for v in row) + "]" for row in result.homography_proj_to_cam))
    cal.save_projector_calibration(args.output, result)
    print(f"wrote {args.output}")
    if args.json:
        print(json.dumps(result.to_json()))
    return 0


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="camera intrinsics, the projector-to-camera homography, or the arena frame")
    s = p.add_subparsers(dest="what", metavar="camera|projector|arena", required=True)
    c = s.add_parser("camera", help="intrinsics and distortion from images of a board")
    c.add_argument("--images", required=True, metavar="GLOB", help="the board's photos, a shell glob in quotes "
                   "(15-20 angles), e.g. 'calib/*.png'")
    c.add_argument("--board", required=True,
                   help="charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT or chessboard:COLSxROWS:SQUARE_M (squares)")
    c.add_argument("-o", "--output", required=True, metavar="camera.yaml", help=".yaml, .yml, .xml or .json")
    c.set_defaults(func=run_camera)
    j = s.add_parser("projector", help="projector-to-camera homography from a ChArUco board")
    j.add_argument("--image", metavar="PATH", help="a camera photo of the projected board (offline)")
    j.add_argument("--board", metavar="COLSxROWS", help="default 4x3 with --image (the paper's), else 8x6")
    j.add_argument("--square-px", type=float, help="default 256 with --image, else 128")
    j.add_argument("--marker-px", type=float, help="default 128 with --image, else 96")
    j.add_argument("--dict", default="4x4_50", help="the board's ArUco dictionary")
    j.add_argument("--projector", default="1024x768", metavar="WxH", help="the projector's resolution, pixels")
    j.add_argument("-o", "--output", default="projector.json", metavar="projector.json",
                   help="where the homography is saved")
    j.add_argument("--json", action="store_true", help="also print the saved JSON")
    j.add_argument("--frames", type=int, default=5, help="live: camera frames to fit")
    j.add_argument("--wait", type=float, default=20.0, help="live: seconds to wait for services and frames")
    add_bus_args(j)
    j.set_defaults(func=run_projector)
    f = s.add_parser("arena", help="the arena frame (poses in metres on the floor) from tags at known positions; "
                     "with [tiles] layout every tile camera at once, through the tags their overlaps share "
                     "(docs/tiles.md), into [tiles] calibration")
    g = f.add_mutually_exclusive_group(required=True)
    g.add_argument("--reference", metavar="REF.json", help='{"tags": {"ID": [x, y]}, "floor_m": [w, h]}: where '
                   "the tags lie on the floor, metres")
    g.add_argument("--truth", action="store_true", help="the simulated arena: its ground truth is the reference")
    f.add_argument("--floor", type=float, nargs=2, metavar=("W", "H"), help="the floor's size, metres")
    f.add_argument("-o", "--output", metavar="arena.json", help="default [app] arena_frame")
    f.add_argument("--frames", type=int, default=10, help="camera frames to fit")
    f.add_argument("--wait", type=float, default=20.0, help="seconds to wait for the camera's detections")
    configmod.add_config_args(f)
    add_bus_args(f)
    f.set_defaults(func=lambda a: __import__("swarmlight.app.calibrate", fromlist=["run_arena"]).run_arena(a))
