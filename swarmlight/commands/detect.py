"""`swarmlight detect --image PATH [--calib FILE] [--dict NAME] [--json] [--draw OUT.png]`: the detections of
one image, by the same core the detect service runs."""
from __future__ import annotations

import json
import sys

import cv2
import numpy as np

from .. import config as configmod
from ..calibration import CalibrationError, embed_camera_calibration


def detect_file(path: str, cfg: dict) -> tuple[np.ndarray, dict, dict]:
    """(image, detections body, stage times ms) of an image file."""
    from services.detect.core import DetectCore
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise CalibrationError(f"image {path} cannot be read")
    core = DetectCore(cfg)
    body = core.detections(img)
    return img, body, dict(core.last_times_ms)


def draw_detections(img: np.ndarray, body: dict) -> np.ndarray:
    """A copy of img with each tag's outline, id, heading, panel spot and LED sample drawn."""
    out = img.copy() if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    for m in body["markers"]:
        c = np.array(m["corners"], np.float32)
        cv2.polylines(out, [np.round(c).astype(np.int32)], True, (0, 255, 0), 1, cv2.LINE_AA)
        cv2.circle(out, tuple(int(round(v)) for v in c[0]), 3, (0, 0, 255), -1)   # corner 0
        ctr = np.array(m["centre"])
        side = float(np.linalg.norm(c[1] - c[0]))
        tip = ctr + 0.8 * side * np.array([np.cos(m["heading_rad"]), np.sin(m["heading_rad"])])
        cv2.arrowedLine(out, tuple(np.round(ctr).astype(int)), tuple(np.round(tip).astype(int)), (255, 128, 0), 1,
                        cv2.LINE_AA, tipLength=0.3)
        cv2.putText(out, str(m["id"]), tuple(np.round(ctr + [-6, 4]).astype(int)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 255), 1, cv2.LINE_AA)
        if m.get("spot"):
            cv2.polylines(out, [np.round(np.array(m["spot"]["outline"])).astype(np.int32)], True, (0, 255, 255), 1,
                          cv2.LINE_AA)
        led = m.get("led")
        if led:
            p = tuple(int(round(v)) for v in led["centre"])
            r, g, b = (int(round(v)) for v in led["rgb"])
            cv2.circle(out, p, 4, (b, g, r), -1)
            cv2.circle(out, p, 5, (255, 255, 255), 1)
            if led.get("colour"):
                cv2.putText(out, f"{led['colour']} {led['confidence']:.2f}", (p[0] + 7, p[1] + 4),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def run(args) -> int:
    cfg = configmod.load(args.config, args.set)
    cam = cfg.setdefault("camera", {})
    if args.calib is not None:
        cam["calibration"] = args.calib
        cam.pop("intrinsics", None)
    if cam.get("calibration"):
        cam["calibration"] = configmod.resolve_path(cam["calibration"])
    if args.dict:
        cfg.setdefault("detect", {})["dictionary"] = args.dict
    cfg = embed_camera_calibration(cfg)
    img, body, times = detect_file(args.image, cfg)
    body = {"image": args.image, **body, "times_ms": {k: round(v, 3) for k, v in times.items()}}
    if args.draw:
        if not cv2.imwrite(args.draw, draw_detections(img, body)):
            raise CalibrationError(f"cannot write {args.draw}")
    if args.json:
        json.dump(body, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"{args.image}: {len(body['markers'])} tags ({body['dictionary']}), "
              f"detect {times['detect']:.1f} ms, pose {times['pose']:.2f} ms, colour {times['colour']:.2f} ms")
        for m in body["markers"]:
            pose = m["pose"]
            where = f"x {pose['x_m']:+.3f} m y {pose['y_m']:+.3f} m" if pose else "no pose (no calibration)"
            led = m["led"]
            col = (f"led {led['colour'] or '?'} ({led['confidence']:.2f}) rgb {[round(v) for v in led['rgb']]}"
                   if led else "led outside")
            print(f"  id {m['id']:3d} centre ({m['centre'][0]:.1f}, {m['centre'][1]:.1f}) "
                  f"heading {np.degrees(m['heading_rad']):+6.1f} deg  {where}  {col}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("detect", help="detect the tags, spots and LED colours in one image")
    p.add_argument("--image", required=True, metavar="PATH", help="the camera image to read (PNG, JPEG, ...)")
    p.add_argument("--calib", metavar="FILE", default=None,
                   help="camera calibration (OpenCV FileStorage); default camera.calibration; '' for none")
    p.add_argument("--dict", metavar="NAME", help="ArUco dictionary (default camera.dictionary, DICT_4X4_50)")
    p.add_argument("--json", action="store_true", help="print the detections as JSON")
    p.add_argument("--draw", metavar="OUT.png", help="write the image with the detections drawn")
    configmod.add_config_args(p)
    p.set_defaults(func=run)
