"""`swarmlight calibrate camera|projector`.

camera:    --images GLOB --board charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT | chessboard:COLSxROWS:SQUARE_M
           -o camera.yaml   (intrinsics + distortion, RMS per image and overall, OpenCV FileStorage)
projector: --image PATH --board 4x3 --square-px 256 --marker-px 128 --dict 4x4_50 --projector 1024x768
           -o projector.json   (offline, from a camera photo of the projected ChArUco board)
"""
from __future__ import annotations

import json
import sys

import cv2

from .. import calibration as cal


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


def run_projector(args) -> int:
    if not args.image:
        print("swarmlight calibrate projector: the live calibration (through the project service) is not here "
              "yet; give --image PATH for the offline one", file=sys.stderr)
        return 2
    board = cal.parse_projector_board(args.board, args.square_px, args.marker_px, args.dict)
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
    p = sub.add_parser("calibrate", help="camera intrinsics, or the projector-to-camera homography")
    s = p.add_subparsers(dest="what", metavar="camera|projector", required=True)
    c = s.add_parser("camera", help="intrinsics and distortion from images of a board")
    c.add_argument("--images", required=True, metavar="GLOB")
    c.add_argument("--board", required=True,
                   help="charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT or chessboard:COLSxROWS:SQUARE_M (squares)")
    c.add_argument("-o", "--output", required=True, metavar="camera.yaml", help=".yaml, .yml, .xml or .json")
    c.set_defaults(func=run_camera)
    j = s.add_parser("projector", help="projector-to-camera homography from a ChArUco board")
    j.add_argument("--image", metavar="PATH", help="a camera photo of the projected board (offline)")
    j.add_argument("--board", default="4x3", metavar="COLSxROWS")
    j.add_argument("--square-px", type=float, default=256.0)
    j.add_argument("--marker-px", type=float, default=128.0)
    j.add_argument("--dict", default="4x4_50")
    j.add_argument("--projector", default="1024x768", metavar="WxH")
    j.add_argument("-o", "--output", default="projector.json", metavar="projector.json")
    j.add_argument("--json", action="store_true", help="also print the saved JSON")
    j.set_defaults(func=run_projector)
