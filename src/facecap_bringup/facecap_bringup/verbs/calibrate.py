"""``facecap calibrate INPUT... --board checkerboard|charuco --cols C --rows R --square-mm S
--out camera_info.yaml``: Zhang camera calibration (paper section 4) to a ROS camera_info YAML.

INPUT: image files, folders of images, or a video file (every ``--every``-th frame). Views where
the board is not found or is blurred are skipped, each named with the reason; the per-view and
overall reprojection errors are printed. The session's ``camera.camera_info`` reads the output.
"""
from __future__ import annotations

from pathlib import Path

import cv2

from facecap_common.errors import FacecapError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
#: Views taken from a video when --every is not given: about this many, evenly spaced.
VIDEO_TARGET_VIEWS = 40


def add_parser(sub) -> None:
    from facecap_geometry.calibration import MIN_SHARPNESS

    p = sub.add_parser(
        "calibrate", help="camera calibration from board images or a video -> camera_info YAML",
        description="Zhang calibration (OpenCV) from views of a checkerboard or ChArUco board. "
                    "Prints each view's reprojection error (or why it was skipped) and writes "
                    "a camera_info YAML (camera_calibration_parsers format).")
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="image files, folders of images, or a video file")
    p.add_argument("--board", choices=("checkerboard", "charuco"), default="checkerboard")
    p.add_argument("--cols", type=int, required=True,
                   help="checkerboard: inner corners across; charuco: squares across")
    p.add_argument("--rows", type=int, required=True,
                   help="checkerboard: inner corners down; charuco: squares down")
    p.add_argument("--square-mm", type=float, required=True, help="square size (mm)")
    p.add_argument("--marker-mm", type=float, default=0.0, help="charuco: ArUco marker size")
    p.add_argument("--dictionary", default="DICT_5X5_100", help="charuco: ArUco dictionary")
    p.add_argument("--every", type=int, default=0,
                   help=f"video: use every N-th frame (default: ~{VIDEO_TARGET_VIEWS} views)")
    p.add_argument("--min-sharpness", type=float, default=MIN_SHARPNESS,
                   help="skip views blurrier than this (corner gradient / contrast)")
    p.add_argument("--k3", action="store_true", help="also estimate k3 (wide-angle lenses)")
    p.add_argument("--name", default="facecap_camera", help="camera_name in the YAML")
    p.add_argument("--out", required=True, help="camera_info YAML to write")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.set_defaults(func=run)


def _views(inputs, every: int):
    """(name, image) pairs from image files, folders and videos, in the order given."""
    for item in inputs:
        path = Path(item).expanduser()
        if path.is_dir():
            files = sorted(f for f in path.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise FacecapError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)})")
            for f in files:
                yield from _image(f)
        elif path.suffix.lower() in IMAGE_SUFFIXES:
            yield from _image(path)
        elif path.is_file():
            yield from _video(path, every)
        else:
            raise FacecapError(f"{path}: no such file or folder")


def _image(path: Path):
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise FacecapError(f"{path}: cannot read the image")
    yield path.name, img


def _video(path: Path, every: int):
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise FacecapError(f"{path}: cannot open as a video (or it is not an image)")
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or 0
        step = every if every > 0 else max(1, n // VIDEO_TARGET_VIEWS)
        i = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            if i % step == 0:
                yield f"{path.name}#{i}", img
            i += 1
    finally:
        cap.release()


def run(args) -> int:
    from facecap_geometry.calibration import Board, calibrate

    out = Path(args.out).expanduser()
    if out.exists() and not args.force:
        raise FacecapError(f"{out}: exists; not overwriting it (use --force to replace it)")
    if not out.parent.is_dir():
        raise FacecapError(f"{out}: folder {out.parent} does not exist")
    board = Board(args.board, args.cols, args.rows, args.square_mm / 1000.0,
                  args.marker_mm / 1000.0, args.dictionary)
    res = calibrate(_views(args.inputs, args.every), board, min_sharpness=args.min_sharpness,
                    fix_k3=not args.k3, name=args.name)
    for v in res.views:
        print(f"  {v.name}: {f'{v.error_px:.3f} px' if v.used else 'skipped, ' + v.reason}")
    cam = res.camera
    used = sum(v.used for v in res.views)
    print(f"facecap calibrate: {used} of {len(res.views)} views, RMS reprojection error "
          f"{res.rms_px:.3f} px; fx {cam.K[0, 0]:.2f} fy {cam.K[1, 1]:.2f} cx {cam.K[0, 2]:.2f} "
          f"cy {cam.K[1, 2]:.2f}, D {', '.join(f'{d:.4f}' for d in cam.D)}; wrote {out}")
    cam.save(out)
    return 0
