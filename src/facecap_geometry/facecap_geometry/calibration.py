"""Camera calibration (paper section 4: "a flexible camera calibration method proposed by Zhang
[26]"), through OpenCV's ``calibrateCamera``, from views of a checkerboard or a ChArUco board.

Per view: the board is detected (checkerboard: ``findChessboardCornersSB``, sub-pixel by
construction; ChArUco: ``CharucoDetector``), views where it is not found or that are blurred are
skipped with the reason, then Zhang's method gives K and the plumb_bob distortion, with the
reprojection error per view and overall. The result is a
:class:`~facecap_common.camera.CameraIntrinsics` (saved as a ROS camera_info YAML).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from facecap_common.camera import CameraIntrinsics
from facecap_common.errors import FacecapError

BOARD_KINDS = ("checkerboard", "charuco")
#: Zhang's method needs at least three views of a planar target for a full K.
MIN_VIEWS = 3
#: A ChArUco view with fewer corners than this gives no reliable homography.
MIN_CHARUCO_CORNERS = 6
#: Blur measure below which a view is skipped: the median over the board's corners of the
#: largest gradient magnitude near the corner over the local contrast (1 for an ideal step edge
#: sampled at 1 px). A sharp, anti-aliased board measures ~0.5; a Gaussian blur of sigma 1 px
#: 0.32, 1.5 px 0.24 (where corner positions lose their sub-pixel accuracy): skip below 0.25.
MIN_SHARPNESS = 0.25
#: Half-size (px) of the patch around each corner where the sharpness is measured.
SHARPNESS_PATCH_PX = 4


class CalibrationError(FacecapError):
    """Calibration cannot be done (no usable views, bad board description)."""


@dataclass(frozen=True)
class Board:
    """A planar calibration target.

    checkerboard: ``cols`` x ``rows`` *inner* corners, ``square_m`` the square size.
    charuco: ``cols`` x ``rows`` *squares*, ``square_m``, ``marker_m`` the ArUco marker size and
    ``dictionary`` an OpenCV name such as ``DICT_5X5_100``.
    """

    kind: str
    cols: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self):
        if self.kind not in BOARD_KINDS:
            raise CalibrationError(f"--board: {self.kind!r} is not one of "
                                   f"{', '.join(BOARD_KINDS)}")
        if self.cols < 2 or self.rows < 2 or not self.square_m > 0:
            raise CalibrationError("--cols, --rows must be >= 2 and --square-mm > 0")
        if self.kind == "charuco":
            if not 0 < self.marker_m < self.square_m:
                raise CalibrationError("--marker-mm: a ChArUco marker must be smaller than its "
                                       "square")
            if not hasattr(cv2.aruco, self.dictionary):
                raise CalibrationError(f"--dictionary: unknown ArUco dictionary "
                                       f"{self.dictionary!r} (e.g. DICT_5X5_100)")

    def charuco(self):
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, d)

    def object_points(self) -> np.ndarray:
        """(M, 3) the corners in the board frame (z = 0), metres."""
        if self.kind == "charuco":
            return np.asarray(self.charuco().getChessboardCorners(), float).reshape(-1, 3)
        g = np.mgrid[0:self.cols, 0:self.rows].T.reshape(-1, 2) * self.square_m
        return np.hstack([g, np.zeros((len(g), 1))])

    def detect(self, gray: np.ndarray):
        """(image points (M', 2), object points (M', 3)) or None when the board is not found."""
        if self.kind == "checkerboard":
            found, corners = cv2.findChessboardCornersSB(
                gray, (self.cols, self.rows),
                flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
                | cv2.CALIB_CB_ACCURACY)
            if not found:
                return None
            return corners.reshape(-1, 2).astype(float), self.object_points()
        board = self.charuco()
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
        if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
            return None
        obj, img = board.matchImagePoints(corners, ids)
        return img.reshape(-1, 2).astype(float), obj.reshape(-1, 3).astype(float)


def sharpness(gray: np.ndarray, corners: np.ndarray) -> float:
    """Mean gradient magnitude around the detected corners over the board's contrast (see
    :data:`MIN_SHARPNESS`)."""
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    mag = np.hypot(gx, gy)
    h, w = g.shape
    r = SHARPNESS_PATCH_PX
    peaks, lo, hi = [], [], []
    for x, y in np.round(corners).astype(int):
        if r <= x < w - r and r <= y < h - r:
            patch = g[y - r:y + r + 1, x - r:x + r + 1]
            peaks.append(mag[y - r:y + r + 1, x - r:x + r + 1].max())
            lo.append(patch.min())
            hi.append(patch.max())
    if not peaks:
        return 0.0
    contrast = max(float(np.median(hi) - np.median(lo)), 1.0)
    return float(np.median(peaks) / contrast)


@dataclass
class ViewReport:
    """One input view: its name, whether it was used, why not, and its reprojection error."""

    name: str
    used: bool = False
    reason: str = ""
    error_px: float = float("nan")
    sharpness: float = float("nan")


@dataclass
class CalibrationResult:
    camera: CameraIntrinsics
    rms_px: float
    views: list = field(default_factory=list)


def calibrate(views, board: Board, image_size=None, *, min_sharpness: float = MIN_SHARPNESS,
              fix_k3: bool = True, name: str = "facecap_camera") -> CalibrationResult:
    """Zhang calibration from ``views``: an iterable of (name, BGR or grey image)."""
    reports, obj_pts, img_pts = [], [], []
    size = image_size
    for view_name, image in views:
        rep = ViewReport(str(view_name))
        reports.append(rep)
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif (gray.shape[1], gray.shape[0]) != tuple(size):
            rep.reason = f"image is {gray.shape[1]}x{gray.shape[0]}, not {size[0]}x{size[1]}"
            continue
        found = board.detect(gray)
        if found is None:
            rep.reason = "board not found"
            continue
        img, obj = found
        rep.sharpness = sharpness(gray, img)
        if rep.sharpness < min_sharpness:
            rep.reason = f"blurred (sharpness {rep.sharpness:.2f} < {min_sharpness:.2f})"
            continue
        rep.used = True
        obj_pts.append(obj.astype(np.float32))
        img_pts.append(img.astype(np.float32))
    if len(obj_pts) < MIN_VIEWS:
        skipped = "; ".join(f"{r.name}: {r.reason}" for r in reports if not r.used)[:300]
        raise CalibrationError(f"only {len(obj_pts)} usable board view(s) of {len(reports)} "
                               f"(need {MIN_VIEWS}; {skipped or 'no input'}): check --board, "
                               f"--cols/--rows (inner corners for a checkerboard)")
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, K, D, rvecs, tvecs = cv2.calibrateCamera(obj_pts, img_pts, tuple(size), None, None,
                                                  flags=flags)
    used = [r for r in reports if r.used]
    for rep, obj, img, rv, tv in zip(used, obj_pts, img_pts, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, rv, tv, K, D)
        rep.error_px = float(np.sqrt(((proj.reshape(-1, 2) - img) ** 2).sum(1).mean()))
    cam = CameraIntrinsics(int(size[0]), int(size[1]), K, D.ravel()[:5].astype(float),
                           "plumb_bob", name)
    return CalibrationResult(cam, float(rms), reports)
