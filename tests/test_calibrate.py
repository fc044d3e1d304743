"""Zhang calibration (paper section 4) on boards rendered with a known camera and distortion, and
the ``facecap calibrate`` verb."""
from functools import lru_cache

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facecap_bringup.cli import main
from facecap_common.camera import CameraIntrinsics
from facecap_geometry.calibration import Board, CalibrationError, calibrate

W, H = 640, 480
K = np.array([[600.0, 0, 322.0], [0, 605.0, 241.0], [0, 0, 1]])
D = np.array([-0.21, 0.07, 0.0012, -0.0007, 0.0])
#: tolerances of the issue: focal length within 0.5 %, principal point within 1 px
TOLERANCE = {"f_rel": 0.005, "c_px": 1.0}
#: (rx, ry, rz) degrees, board centre (x, y, z) metres: tilts up to 40 deg, boards near the
#: image corners, two distances (the principal point's uncertainty falls with all three).
POSES = [(-35, 10, 0, 0, 0, .45), (30, -15, 5, 0, 0, .45), (0, 38, -5, 0, 0, .5),
         (10, -38, 20, 0, 0, .5), (-20, -20, -10, -.06, -.05, .45), (25, 20, 0, .06, .05, .45),
         (0, 0, 10, -.08, .06, .55), (0, 0, -10, .08, -.06, .55), (-25, 25, 30, 0, 0, .42),
         (20, 20, -30, 0, 0, .42), (-30, -25, 15, .05, -.05, .5), (30, 30, -15, -.05, .05, .5)]
SUPERSAMPLE = 2      # render at twice the resolution and average: anti-aliased edges


def _texture(board: Board, px_per_m: float):
    """The board's printed image and the board-frame position (m) of texture pixel (0, 0)."""
    if board.kind == "charuco":
        size = (int(board.cols * board.square_m * px_per_m),
                int(board.rows * board.square_m * px_per_m))
        img = board.charuco().generateImage(size, marginSize=0)
        return cv2.copyMakeBorder(img, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255), \
            -40 / px_per_m
    s = board.square_m * px_per_m
    n_x, n_y = board.cols + 1, board.rows + 1
    margin = int(s)
    img = np.full((int(n_y * s) + 2 * margin, int(n_x * s) + 2 * margin), 255, np.uint8)
    for j in range(n_y):
        for i in range(n_x):
            if (i + j) % 2 == 0:
                img[margin + int(j * s):margin + int((j + 1) * s),
                    margin + int(i * s):margin + int((i + 1) * s)] = 0
    return img, -(margin / px_per_m + board.square_m)


@lru_cache(maxsize=1)
def _pixel_rays() -> np.ndarray:
    """(H * W * SUPERSAMPLE^2, 3) undistorted rays of the supersampled pixel centres (the same
    for every pose: computed once)."""
    h, w = H * SUPERSAMPLE, W * SUPERSAMPLE
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    uv = np.stack([(u + 0.5) / SUPERSAMPLE - 0.5, (v + 0.5) / SUPERSAMPLE - 0.5], -1)
    xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), K, D,
                             criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40,
                                       1e-12)).reshape(-1, 2)
    return np.hstack([xy, np.ones((len(xy), 1))])


def render(board: Board, rvec, tvec, blur_px: float = 0.0) -> np.ndarray:
    """The board seen by camera (K, D) at pose (rvec, tvec): every pixel's ray (undistorted)
    meets the board plane, which is sampled there."""
    px_per_m = 4000.0
    tex, origin = _texture(board, px_per_m)
    h, w = H * SUPERSAMPLE, W * SUPERSAMPLE
    R = Rotation.from_rotvec(rvec).as_matrix()
    d = _pixel_rays() @ R                                     # R^T d
    o = R.T @ tvec                                            # R^T t
    lam = o[2] / d[:, 2]
    p = lam[:, None] * d - o
    # texture pixel i spans [i, i + 1) of the board: remap samples pixel centres at i
    mx = ((p[:, 0] - origin) * px_per_m - 0.5).reshape(h, w).astype(np.float32)
    my = ((p[:, 1] - origin) * px_per_m - 0.5).reshape(h, w).astype(np.float32)
    big = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderValue=255)
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
    if blur_px:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    return img


def views(board: Board, poses=POSES):
    centre = board.object_points()[:, :2].mean(0)
    out = []
    for k, (ax, ay, az, x, y, z) in enumerate(poses):
        R = Rotation.from_euler("xyz", [ax, ay, az], degrees=True)
        t = np.array([x, y, z]) - R.apply(np.append(centre, 0.0))
        out.append((f"view{k}.png", render(board, R.as_rotvec(), t)))
    return out


@pytest.fixture(scope="module")
def checker_views():
    return views(Board("checkerboard", 9, 6, 0.03))


def _check(cam: CameraIntrinsics):
    f_err = max(abs(cam.K[0, 0] / K[0, 0] - 1), abs(cam.K[1, 1] / K[1, 1] - 1))
    c_err = max(abs(cam.K[0, 2] - K[0, 2]), abs(cam.K[1, 2] - K[1, 2]))
    assert f_err < TOLERANCE["f_rel"] and c_err < TOLERANCE["c_px"], (f_err, c_err)


def test_checkerboard_recovers_the_rendering_camera(checker_views):
    res = calibrate(checker_views, Board("checkerboard", 9, 6, 0.03))
    _check(res.camera)
    assert res.rms_px < 0.3 and all(v.used and v.error_px < 0.5 for v in res.views)
    assert abs(res.camera.D[0] - D[0]) < 0.03


def test_charuco_recovers_the_rendering_camera():
    board = Board("charuco", 8, 6, 0.035, 0.026)
    res = calibrate(views(board), board)
    _check(res.camera)


def test_missing_and_blurred_views_are_skipped_and_named(checker_views):
    board = Board("checkerboard", 9, 6, 0.03)
    blank = np.full((H, W), 128, np.uint8)
    R = Rotation.from_euler("x", 10, degrees=True)
    c = board.object_points()[:, :2].mean(0)
    t = np.array([0.0, 0.0, 0.5]) - R.apply(np.append(c, 0.0))
    blurred = render(board, R.as_rotvec(), t, blur_px=1.5)   # still detected
    res = calibrate(checker_views + [("blank.png", blank), ("blurred.png", blurred)], board)
    by_name = {v.name: v for v in res.views}
    assert by_name["blank.png"].reason == "board not found"
    assert by_name["blurred.png"].reason.startswith("blurred (sharpness")
    assert not by_name["blurred.png"].used
    _check(res.camera)
    with pytest.raises(CalibrationError, match="only 0 usable"):
        calibrate([("blank.png", blank)] * 3, board)


def test_calibrate_verb_writes_camera_info_and_refuses_to_overwrite(checker_views, tmp_path,
                                                                    capsys):
    folder = tmp_path / "boards"
    folder.mkdir()
    for name, img in checker_views:
        cv2.imwrite(str(folder / name), img)
    out = tmp_path / "camera_info.yaml"
    argv = ["calibrate", str(folder), "--board", "checkerboard", "--cols", "9", "--rows", "6",
            "--square-mm", "30", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "view0.png" in text and "RMS" in text
    _check(CameraIntrinsics.load(out))
    assert main(argv) == 2
    assert "exists" in capsys.readouterr().err


def test_calibrate_verb_reads_a_video(checker_views, tmp_path, capsys):
    video = tmp_path / "board.mkv"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 10.0, (W, H))
    assert w.isOpened()
    for _, img in checker_views:
        w.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    w.release()
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", str(video), "--cols", "9", "--rows", "6", "--square-mm", "30",
                 "--every", "1", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "board.mkv#11" in text and f"{len(checker_views)} of {len(checker_views)} views" in text
    _check(CameraIntrinsics.load(out))
