"""Head motion removal (paper section 4.2): Arun's method and the head frame."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facecap_common.stages import Markers3D
from facecap_geometry.head_pose import HeadMotion, arun


def _rot_deg(R1, R2):
    return np.degrees(Rotation.from_matrix(R1.T @ R2).magnitude())


def test_arun_recovers_a_rigid_motion_exactly_and_with_noise():
    rng = np.random.default_rng(0)
    P = rng.uniform(-0.08, 0.08, (6, 3))
    R = Rotation.from_euler("xyz", [10, -25, 5], degrees=True).as_matrix()
    t = np.array([0.01, -0.02, 0.6])
    Q = P @ R.T + t
    R_est, t_est = arun(P, Q)
    assert np.allclose(R_est, R, atol=1e-12) and np.allclose(t_est, t, atol=1e-12)
    errs = []
    for _ in range(50):
        R_est, _ = arun(P, Q + rng.normal(0, 2e-4, Q.shape))
        errs.append(_rot_deg(R_est, R))
    assert np.sqrt(np.mean(np.square(errs))) < 0.3


def test_arun_returns_a_proper_rotation_where_the_svd_gives_a_reflection():
    """Coplanar points and a mirror-image target: the plain SVD solution U V^T is a reflection
    (det -1); the corrected one is the best proper rotation."""
    P = np.array([[0.05, 0, 0], [-0.05, 0, 0], [0, 0.04, 0], [0, -0.04, 0.0]])
    Q = P * [1, 1, -1] + np.array([0, 0, 0.5])      # z flip: identical for coplanar points ...
    Q[:, 0] *= -1                                   # ... then an x flip: a true reflection
    R, t = arun(P, Q)
    assert np.isclose(np.linalg.det(R), 1.0) and np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    H = (P - P.mean(0)).T @ (Q - Q.mean(0))
    U, _, Vt = np.linalg.svd(H)
    assert np.linalg.det(Vt.T @ U.T) < 0          # the case really occurred


def _frames(n, rigid_pts, face_pts, motions):
    out = []
    for f, (R, t) in enumerate(motions):
        X = np.vstack([rigid_pts, face_pts]) @ R.T + t
        out.append(Markers3D(f, 1000 + f, X, np.zeros(len(X)), np.full(len(X), 5, np.uint8)))
    return out


@pytest.fixture
def scene():
    rng = np.random.default_rng(1)
    rigid = np.array([[0.077, -0.01, 0.0], [0.077, 0.03, 0.0], [-0.077, -0.01, 0.0],
                      [-0.077, 0.03, 0.0]]) + [0, 0, 0.58]
    face = rng.uniform(-0.05, 0.05, (8, 3)) + [0, 0.02, 0.5]
    motions = [(Rotation.from_euler("yx", [3 * f, -f], degrees=True).as_matrix(),
                np.array([0.002 * f, 0.0, 0.001 * f])) for f in range(6)]
    return rigid, face, motions


def test_head_frame_is_the_neutral_rigid_centroid_with_camera_axes(scene):
    rigid, face, motions = scene
    hm = HeadMotion(np.arange(4), 12)
    frames = _frames(6, rigid, face, motions)
    results = [hm.update(m) for m in frames]
    origin = rigid.mean(0)
    pose0, motion0 = results[0]
    assert np.allclose(pose0.R, np.eye(3)) and np.allclose(pose0.t_m, origin)
    for (R, t), (pose, motion) in zip(motions, results):
        # x_cam = R_pose x_head + t_pose; the true motion moves the neutral points by (R, t)
        assert _rot_deg(pose.R, R) < 1e-9
        assert np.allclose(pose.t_m, R @ origin + t, atol=1e-12)
        assert np.allclose(motion.xyz_m, np.vstack([rigid, face]) - origin, atol=1e-12)
        assert np.allclose(motion.displacement_m, 0.0, atol=1e-12) and not pose.held


def test_any_three_rigid_markers_give_the_pose_fewer_hold_it(scene):
    rigid, face, motions = scene
    hm = HeadMotion(np.arange(4), 12)
    frames = _frames(6, rigid, face, motions)
    hm.update(frames[0])
    X = frames[1].xyz_m.copy()
    X[0] = np.nan
    pose, _ = hm.update(Markers3D(1, 1, X, frames[1].residual_px, frames[1].views_used))
    assert not pose.held and pose.n_rigid == 3 and _rot_deg(pose.R, motions[1][0]) < 1e-9
    X = frames[2].xyz_m.copy()
    X[[0, 2]] = np.nan
    held, motion = hm.update(Markers3D(2, 2, X, frames[2].residual_px, frames[2].views_used))
    assert held.held and held.n_rigid == 2 and np.allclose(held.R, pose.R)
    assert np.isfinite(motion.xyz_m[4:]).all()     # the face still has head-frame positions


def test_neutral_frame_waits_for_three_rigid_markers(scene):
    rigid, face, motions = scene
    frames = _frames(6, rigid, face, motions)
    hm = HeadMotion(np.arange(4), 12, neutral_frame=2)
    assert hm.update(frames[0]) is None and hm.update(frames[1]) is None
    X = frames[2].xyz_m.copy()
    X[:2] = np.nan
    assert hm.update(Markers3D(2, 2, X, frames[2].residual_px, frames[2].views_used)) is None
    pose, motion = hm.update(frames[3])
    assert np.allclose(pose.R, np.eye(3)) and np.allclose(motion.displacement_m, 0.0)
    pose, _ = hm.update(frames[5])
    R_rel = motions[5][0] @ motions[3][0].T
    assert _rot_deg(pose.R, R_rel) < 1e-9


def test_weighted_fit_discounts_a_bad_rigid_marker(scene):
    rigid, face, motions = scene
    frames = _frames(6, rigid, face, motions)
    X = frames[3].xyz_m.copy()
    X[1] += [0.003, 0.0, 0.0]
    res = np.full(len(X), 0.2)
    res[1] = 5.0
    bad = Markers3D(3, 3, X, res, frames[3].views_used)
    errs = []
    for weighted in (False, True):
        hm = HeadMotion(np.arange(4), 12, weighted=weighted)
        hm.update(frames[0])
        errs.append(_rot_deg(hm.update(bad)[0].R, motions[3][0]))
    assert errs[1] < 0.2 * errs[0]


# ---- the reference shape refined over the frames (HeadMotion(refine=True)) ---------------------
_RIGID_8 = np.array([[0.077, -0.010, 0.010], [0.077, 0.015, 0.010], [-0.077, -0.010, 0.010],
                     [-0.077, 0.015, 0.010], [0.030, -0.085, -0.060], [-0.030, -0.085, -0.060],
                     [0.060, -0.080, -0.030], [-0.060, -0.080, -0.030]])   # ears and a headband


def _noisy_take(n, sigma_m, hide, seed):
    """A take of ``n`` frames of the 8 rigid markers (slow yaw, pitch, roll and translation),
    Gaussian noise ``sigma_m`` per axis, ``hide`` random rigid markers missing after frame 0;
    the frames and the true (R, t) of the camera-frame motion of the markers."""
    rng = np.random.default_rng(seed)
    frames, motions = [], []
    for f in range(n):
        R = Rotation.from_euler("yxz", [8 * np.sin(f / 40), 5 * np.sin(f / 55),
                                        2 * np.sin(f / 70)], degrees=True).as_matrix()
        t = np.array([0.01 * np.sin(f / 60), 0.005 * np.sin(f / 45), 0.58 + 0.01 * np.sin(f / 80)])
        X = _RIGID_8 @ R.T + t + rng.normal(0, sigma_m, _RIGID_8.shape)
        if hide and f:
            X[rng.choice(len(X), hide, replace=False)] = np.nan
        frames.append(Markers3D(f, f, X, np.zeros(len(X)), np.full(len(X), 5, np.uint8)))
        motions.append((R, t))
    return frames, motions


def _rotvecs_deg(hm, frames, motions):
    """(F, 3) rotation errors (deg) of the poses against the true motions (the head frame's
    axes are the camera's at frame 0, where the true R is the identity)."""
    return np.array([np.degrees(Rotation.from_matrix(hm.update(m)[0].R.T @ R).as_rotvec())
                     for m, (R, _) in zip(frames, motions)])


def test_refined_reference_removes_the_neutral_frames_shape_noise():
    """Rigid markers come and go (3 of 8 hidden at random): with the one noisy neutral frame as
    reference the pose jumps with the visible subset; the refined reference approaches an oracle
    with the exact shape (anchored in the same noisy neutral frame, so the same head frame)."""
    frames, motions = _noisy_take(300, 3e-4, hide=3, seed=3)
    single, refined = HeadMotion(np.arange(8), 8), HeadMotion(np.arange(8), 8, refine=True)
    oracle = HeadMotion(np.arange(8), 8)
    oracle.update(frames[0])
    Ra, ta = arun(_RIGID_8, oracle.rigid_head)       # the exact shape in that head frame
    oracle.rigid_head = _RIGID_8 @ Ra.T + ta
    e_single, e_refined, e_oracle = (_rotvecs_deg(hm, frames, motions)
                                     for hm in (single, refined, oracle))
    late = slice(50, None)               # after the mean has gathered 50 frames
    d_single = np.sqrt(np.mean(np.sum((e_single - e_oracle)[late] ** 2, 1)))
    d_refined = np.sqrt(np.mean(np.sum((e_refined - e_oracle)[late] ** 2, 1)))
    assert d_single > 0.08, d_single                     # the shape noise is really there ...
    assert d_refined < 0.25 * d_single, (d_refined, d_single)   # ... and the mean removes it
    # the shape itself: its non-rigid error (Procrustes residual against the truth), mm
    def shape_error_mm(S):
        R, t = arun(_RIGID_8, S)
        return 1000 * np.sqrt(np.mean(np.sum((_RIGID_8 @ R.T + t - S) ** 2, 1)))
    assert shape_error_mm(single.rigid_head) > 0.35
    assert shape_error_mm(refined.rigid_head) < 0.1
    # the head frame is the neutral frame's: origin = its rigid centroid, refined or not
    assert np.allclose(refined.origin, single.origin)
    assert np.abs(refined.rigid_head.mean(0)).max() < 1e-12


def test_refined_reference_keeps_the_head_frame_over_a_long_take():
    """3000 frames: the constant pose error (the neutral frame's own noise, which defines the
    head frame) is the same at the end as at the start (no drift of the head frame), and
    equals the error of fitting the exact shape to the neutral frame."""
    frames, motions = _noisy_take(3000, 2e-4, hide=2, seed=5)
    hm = HeadMotion(np.arange(8), 8, refine=True)
    err = _rotvecs_deg(hm, frames, motions)
    X0 = frames[0].xyz_m
    Ra, _ = arun(_RIGID_8, X0)           # the neutral frame's pose from the exact shape ...
    anchor_err = np.degrees(Rotation.from_matrix(Ra).as_rotvec())   # ... against R_0 = I
    start, end = err[100:600].mean(0), err[-500:].mean(0)
    # per-frame scatter ~0.15 deg: a 500-frame mean is good to ~0.01 deg per axis
    assert np.abs(end - start).max() < 0.03, (start, end)
    # head-frame coordinates are the neutral observation, ~ Ra x_exact: the estimated pose is
    # R_f Ra^T, its error R^T R_f = Ra
    assert np.abs(end - anchor_err).max() < 0.03, (end, anchor_err)


def test_refined_reference_ignores_a_mistracked_rigid_marker():
    frames, motions = _noisy_take(60, 2e-4, hide=0, seed=7)
    hm = HeadMotion(np.arange(8), 8, refine=True)
    for f, m in enumerate(frames):
        if f == 30:                      # one frame with a dot 5 mm off
            X = m.xyz_m.copy()
            X[4] += [0.005, 0.0, 0.0]
            m = Markers3D(m.frame, m.stamp_ns, X, m.residual_px, m.views_used)
        hm.update(m)
    R, t = arun(_RIGID_8, hm.rigid_head)
    assert np.linalg.norm(_RIGID_8[4] @ R.T + t - hm.rigid_head[4]) < 1e-4


def test_refined_reference_is_exact_on_exact_input(scene):
    rigid, face, motions = scene
    hm = HeadMotion(np.arange(4), 12, refine=True)
    origin = rigid.mean(0)
    for (R, t), m in zip(motions, _frames(6, rigid, face, motions)):
        pose, motion = hm.update(m)
        assert _rot_deg(pose.R, R) < 1e-9 and np.allclose(pose.t_m, R @ origin + t, atol=1e-12)
        assert np.allclose(motion.displacement_m, 0.0, atol=1e-12)
    assert np.allclose(hm.rigid_head, rigid - origin, atol=1e-12)


def test_outlier_rejection_leaves_out_a_mistracked_rigid_marker():
    """One of 8 rigid dots 5 mm off (a tracker on the wrong dot): the plain fit turns by
    ~1 deg, with ``outlier_m`` the dot is left out (n_rigid 7) and the pose is the clean one.
    Three markers cannot lose one: they give the pose when their shape agrees with the
    reference and hold it when it does not (a dot 10 mm off along their triangle)."""
    frames, motions = _noisy_take(2, 0.0, hide=0, seed=1)
    X = frames[1].xyz_m.copy()
    X[4] += [0.0, 0.005, 0.0]
    bad = Markers3D(1, 1, X, frames[1].residual_px, frames[1].views_used)
    errs, n_rigid = [], []
    for outlier_m in (0.0, 0.002):
        hm = HeadMotion(np.arange(8), 8, outlier_m=outlier_m)
        hm.update(frames[0])
        pose, _ = hm.update(bad)
        errs.append(_rot_deg(pose.R, motions[1][0]))
        n_rigid.append(pose.n_rigid)
    assert errs[0] > 0.5 and errs[1] < 1e-9, errs
    assert n_rigid == [8, 7]
    for offset_m, held in ((0.0, False), (0.010, True)):
        three = frames[1].xyz_m.copy()
        three[[0, 1, 2, 3, 5]] = np.nan              # dots 4, 6 and 7 remain
        three[4] += [offset_m, 0.0, 0.0]            # along the triangle: its shape changes
        hm = HeadMotion(np.arange(8), 8, outlier_m=0.002)
        first, _ = hm.update(frames[0])
        pose, _ = hm.update(Markers3D(1, 1, three, frames[1].residual_px,
                                      frames[1].views_used))
        assert pose.n_rigid == 3 and pose.held == held
        assert _rot_deg(pose.R, first.R if held else motions[1][0]) < 1e-9


# -- the pose refined on the rigid markers' images (refine_pose) --------------------------------
def _two_view_rig():
    """A camera and one mirror's virtual camera (x_view = A x + b), 8 rigid points 0.6 m away."""
    from facecap_geometry.mirror import MirrorPlane
    from facecap_geometry.projection import view_transforms

    u = np.array([0.9135, 0.0, -0.4067])
    A, b = view_transforms((MirrorPlane(u / np.linalg.norm(u), -0.3228), None))
    rng = np.random.default_rng(3)
    P = rng.uniform(-0.06, 0.06, (8, 3))
    R = Rotation.from_euler("xyz", [4, -12, 2], degrees=True).as_matrix()
    t = np.array([0.005, -0.01, 0.6])
    return A[:2], b[:2], P, R, t


def _images(A, b, X):
    from facecap_geometry.projection import project_views
    return project_views(X, A, b)                      # (V, R, 2)


def test_refine_pose_converges_to_the_exact_pose_from_a_rough_start():
    from facecap_geometry.head_pose import RigidViews, refine_pose

    A, b, P, R, t = _two_view_rig()
    xy = _images(A, b, P @ R.T + t)
    xy[1, :3] = np.nan                                # three markers seen in the front view only
    R0 = Rotation.from_rotvec([0.01, -0.02, 0.015]).as_matrix() @ R
    R1, t1 = refine_pose(R0, t + [0.002, -0.001, 0.003], P, RigidViews(xy, A, b, 0.01, 1.0 / 800),
                         np.ones(len(P), bool))
    assert _rot_deg(R1, R) < 1e-8 and np.abs(t1 - t).max() < 1e-10
    assert np.isclose(np.linalg.det(R1), 1.0) and np.allclose(R1 @ R1.T, np.eye(3), atol=1e-12)


def test_refine_pose_leaves_out_an_image_off_the_pose_and_unused_markers():
    from facecap_geometry.head_pose import RigidViews, refine_pose

    A, b, P, R, t = _two_view_rig()
    xy = _images(A, b, P @ R.T + t)
    xy[0, 2] += 0.02                                  # ~16 px off at f 800: a wrong dot
    xy[1, 5] -= 0.02
    use = np.ones(len(P), bool)
    use[5] = False                                    # e.g. a 3D outlier: its images not used
    R1, t1 = refine_pose(R, t, P, RigidViews(xy, A, b, 3.0 / 800, 1.0 / 800), use)
    assert _rot_deg(R1, R) < 1e-8 and np.abs(t1 - t).max() < 1e-10
    # fewer than three markers imaged: the given pose comes back
    few = np.zeros(len(P), bool)
    few[:2] = True
    R2, t2 = refine_pose(R, t + 0.001, P, RigidViews(xy, A, b, 3.0 / 800, 1.0 / 800), few)
    assert np.array_equal(R2, R) and np.array_equal(t2, t + 0.001)


def test_the_pose_refined_on_the_images_beats_arun_on_the_triangulated_points():
    """Gaussian image noise (0.5 px at f 800), the exact reference shape: Arun on the
    triangulated points against the pose refined on the images, over 200 draws; then the same
    with two markers seen in the front view only, which Arun cannot use."""
    from facecap_geometry.head_pose import RigidViews, refine_pose
    from facecap_geometry.triangulate import triangulate

    A, b, P, R, t = _two_view_rig()
    clean = _images(A, b, P @ R.T + t)
    rng = np.random.default_rng(11)
    for single in (0, 2):
        errs = {"arun": [], "images": []}
        for _ in range(200):
            xy = clean + rng.normal(0.0, 0.5 / 800, clean.shape)
            xy[1, :single] = np.nan
            X = triangulate(xy, A, b, 800.0).X
            ok = np.isfinite(X).all(1)
            Ra, ta = arun(P[ok], X[ok])
            Rr, _ = refine_pose(Ra, ta, P, RigidViews(xy, A, b, 3.0 / 800, 1.0 / 800),
                                np.ones(len(P), bool))
            errs["arun"].append(_rot_deg(Ra, R))
            errs["images"].append(_rot_deg(Rr, R))
        rms = {k: np.sqrt(np.mean(np.square(v))) for k, v in errs.items()}
        assert rms["images"] < 0.9 * rms["arun"], (single, rms)


# -- the pose from the rigid markers' images alone (pose_from_images) ---------------------------
def _posed_from_images(P, A, b, motion, images, **kw):
    """HeadMotion on a neutral frame (the rigid points P posed by ``_two_view_rig``'s R, t, all
    reconstructed) and then a frame moved by ``motion`` (Rm, tm) in which no rigid marker is
    reconstructed and ``images`` (V, R) bool of them are imaged; returns its pose and the true
    one."""
    from facecap_geometry.head_pose import RigidViews

    _, _, _, R, t = _two_view_rig()
    X0 = P @ R.T + t
    Rm, tm = motion
    X1 = X0 @ Rm.T + tm
    n = len(P)
    hm = HeadMotion(np.arange(n), n, **kw)
    hm.update(Markers3D(0, 0, X0, np.zeros(n), np.full(n, 2, np.uint8)))
    xy = _images(A, b, X1)
    xy[~images] = np.nan
    pose, _ = hm.update(Markers3D(1, 1, np.full((n, 3), np.nan), np.full(n, np.nan),
                                  np.zeros(n, np.uint8)), RigidViews(xy, A, b, 3.0 / 800, 1 / 800))
    return pose, (Rm, Rm @ X0.mean(0) + tm)


def test_a_frame_with_no_rigid_marker_reconstructed_is_posed_from_its_images():
    """The sample's ears: each rigid marker seen in one view only, so none is reconstructed and
    section 4.2 holds the pose (2 deg off after this motion). Posed from three images (one in
    the front view, two in the mirror), exact ones, it is within a third of that: the prior on
    the motion since the last pose shares the pose with the images where three images fix it
    only loosely (the price of not following their noise); with five images, within a tenth."""
    A, b, P, _, _ = _two_view_rig()
    motion = (Rotation.from_rotvec(np.radians([1.2, -1.5, 0.4])).as_matrix(),
              np.array([0.004, -0.002, 0.003]))
    images = np.zeros((2, len(P)), bool)
    images[0, 3] = images[1, 6] = images[1, 7] = True
    held, (R_true, t_true) = _posed_from_images(P, A, b, motion, images, images_pose=False)
    assert held.held and not held.from_images and _rot_deg(held.R, np.eye(3)) < 1e-12
    held_deg = _rot_deg(held.R, R_true)
    pose, _ = _posed_from_images(P, A, b, motion, images, images_pose=True)
    assert not pose.held and pose.from_images and pose.n_rigid == 3
    assert _rot_deg(pose.R, R_true) < held_deg / 3 and np.abs(pose.t_m - t_true).max() < 0.001
    images[0, 4] = images[1, 5] = True
    pose, _ = _posed_from_images(P, A, b, motion, images, images_pose=True)
    assert pose.n_rigid == 5 and _rot_deg(pose.R, R_true) < held_deg / 10


def test_the_pose_from_images_leaves_out_an_image_off_it_and_refuses_too_few():
    from facecap_geometry.head_pose import RigidViews, pose_from_images

    A, b, P, R, t = _two_view_rig()
    start = (Rotation.from_rotvec([0.01, 0.02, -0.01]).as_matrix() @ R, t + 0.003)
    xy = _images(A, b, P @ R.T + t)
    xy[1, 4:] = np.nan
    xy[0, 5] += 0.02                               # ~16 px off: a wrong dot
    use = np.ones(len(P), bool)
    R1, t1, markers = pose_from_images(*start, P, RigidViews(xy, A, b, 3.0 / 800, 1 / 800), use)
    # only the wrong image is left out (marker 5 had no other): the good ones it pulled off
    # in the first fit are kept, and the pose is within the prior's small pull of the exact one
    assert _rot_deg(R1, R) < 0.1 and np.abs(t1 - t).max() < 1e-4 and markers == 7
    two = np.zeros(len(P), bool)
    two[:2] = True                                 # two markers, four images: no pose
    assert pose_from_images(*start, P, RigidViews(xy, A, b, 3.0 / 800, 1 / 800), two) is None


def test_what_the_images_cannot_see_stays_at_the_last_pose():
    """Three markers on a line imaged in the front view: a turn about the line moves none of
    the images. From a last pose turned 3 deg about it (the images fit it exactly), the pose
    from the images stays there instead of wandering along the unseen direction; a last pose
    also shifted 2 mm sideways is brought back onto the images."""
    from facecap_geometry.head_pose import RigidViews, pose_from_images

    A, b, P, R, t = _two_view_rig()
    line = P.copy()
    line[2] = 2.0 * line[1] - line[0]
    X = line @ R.T + t
    xy = _images(A, b, X)
    xy[1] = np.nan
    three = np.zeros(len(P), bool)
    three[:3] = True
    axis = (X[1] - X[0]) / np.linalg.norm(X[1] - X[0])
    turn = Rotation.from_rotvec(np.radians(3.0) * axis).as_matrix()
    R0, t0 = turn @ R, turn @ (t - X[0]) + X[0]       # the same images
    views = RigidViews(xy, A, b, 3.0 / 800, 1 / 800)
    R1, t1, _ = pose_from_images(R0, t0, line, views, three)
    assert _rot_deg(R1, R0) < 1e-6 and np.abs(t1 - t0).max() < 1e-9
    R2, t2, _ = pose_from_images(R0, t0 + [0.002, 0.0, 0.0], line, views, three)
    moved = _images(A, b, line @ R2.T + t2)[0, :3]
    assert np.abs(moved - xy[0, :3]).max() < 0.05 / 800 and _rot_deg(R2, R0) < 0.5


def test_the_prior_keeps_three_noisy_images_from_turning_the_head(monkeypatch):
    """A still head, three rigid markers imaged one per view with 0.5 px of noise (the pose
    fixed to several degrees per pixel): over 200 draws the pose from the images with the
    prior on the motion is at least twice as close to the truth as without it."""
    import facecap_geometry.head_pose as head_pose

    A, b, P, R, t = _two_view_rig()
    clean = _images(A, b, P @ R.T + t)
    keep = np.zeros(clean.shape[:2], bool)
    keep[0, 4] = keep[1, 5] = keep[1, 7] = True     # 8.7 deg per px: as the sample's ears
    rng = np.random.default_rng(5)
    draws = [np.where(keep[..., None], clean + rng.normal(0.0, 0.5 / 800, clean.shape), np.nan)
             for _ in range(200)]

    def rms(turn_deg, move_mm):
        monkeypatch.setattr(head_pose, "HEAD_TURN_DEG", turn_deg)
        monkeypatch.setattr(head_pose, "HEAD_MOVE_MM", move_mm)
        poses = [head_pose.pose_from_images(R, t, P, head_pose.RigidViews(
            xy, A, b, 3.0 / 800, 1 / 800), np.ones(len(P), bool)) for xy in draws]
        errs = [_rot_deg(p[0], R) for p in poses if p is not None]
        return np.sqrt(np.mean(np.square(errs))), len(draws) - len(errs)

    with_prior, failed = rms(head_pose.HEAD_TURN_DEG, head_pose.HEAD_MOVE_MM)
    without, failed_without = rms(1e6, 1e6)     # (no prior: a few fits even run off the images)
    assert failed == 0 and with_prior < 0.5 * without, (with_prior, without, failed_without)


def test_a_steady_head_turn_posed_from_images_is_not_lagged_behind():
    """120 frames of a head turning steadily with no rigid marker reconstructed, exact images
    of three of them (one front, two mirror): the prior pulls toward the pose predicted at
    constant velocity, not toward the last pose, so the pose keeps up: within 0.02 deg from
    the sixth frame on (pulled toward the last pose it trailed the turn by 0.04-0.08 deg), and
    it stays a rotation (the prediction's product R1 R0^T R1, not taken through log and exp,
    doubled its rounding off SO(3) every frame and ran off by frame 43)."""
    from facecap_geometry.head_pose import RigidViews

    A, b, P, R, t = _two_view_rig()
    X0 = P @ R.T + t
    n = len(P)
    hm = HeadMotion(np.arange(n), n, images_pose=True)
    hm.update(Markers3D(0, 0, X0, np.zeros(n), np.full(n, 2, np.uint8)))
    keep = np.zeros((2, n), bool)
    keep[0, 3] = keep[1, 6] = keep[1, 7] = True
    step = Rotation.from_rotvec(np.radians([0.1, 0.5, 0.05])).as_matrix()
    centre = X0.mean(0)
    errs, off_so3 = [], []
    for f in range(1, 121):
        Rm = np.linalg.matrix_power(step, f)
        X = (X0 - centre) @ Rm.T + centre + np.array([0.0002, 0.0, 0.0]) * f
        xy = np.where(keep[..., None], _images(A, b, X), np.nan)
        pose, _ = hm.update(Markers3D(f, f, np.full((n, 3), np.nan), np.full(n, np.nan),
                                      np.zeros(n, np.uint8)),
                            RigidViews(xy, A, b, 3.0 / 800, 1 / 800))
        assert pose.from_images
        errs.append(_rot_deg(pose.R, Rm))
        off_so3.append(np.abs(pose.R @ pose.R.T - np.eye(3)).max())
    assert max(errs[5:]) < 0.02 and max(off_so3) < 1e-9, (np.round(errs[::10], 3),
                                                           max(off_so3))


def _turning_head(frames, step_deg=(0.1, 0.5, 0.05)):
    """Exact images (three rigid markers: one front, two mirror) of a head turning steadily
    from the neutral frame X0, and the true rotation since it, per frame."""
    A, b, P, R, t = _two_view_rig()
    X0 = P @ R.T + t
    keep = np.zeros((2, len(P)), bool)
    keep[0, 3] = keep[1, 6] = keep[1, 7] = True
    step = Rotation.from_rotvec(np.radians(step_deg)).as_matrix()
    centre = X0.mean(0)
    out = []
    for f in frames:
        Rm = np.linalg.matrix_power(step, f)
        X = (X0 - centre) @ Rm.T + centre + np.array([0.0002, 0.0, 0.0]) * f
        out.append((f, np.where(keep[..., None], _images(A, b, X), np.nan), Rm))
    return A, b, X0, out


def test_a_head_frame_taken_over_mid_take_goes_on_from_its_last_pose():
    """A reconstructor restarted mid-take (handover) on a head turning 0.5 deg per frame with
    no rigid marker in 3D: a fresh HeadMotion has no neutral frame, so it poses nothing. Given
    the head frame of the run that died 20 frames earlier (its last pose 10 deg behind), it
    keeps that run's neutral face exactly, and its first pose is within 0.2 deg of the truth
    (0.05; with the usual prior around that stale pose 1.1 deg), 0.02 deg from the third."""
    from facecap_geometry.head_pose import RigidViews

    A, b, X0, frames = _turning_head(range(1, 61))
    n = len(X0)
    none = (np.full((n, 3), np.nan), np.full(n, np.nan), np.zeros(n, np.uint8))
    first = HeadMotion(np.arange(n), n, images_pose=True)
    first.update(Markers3D(0, 0, X0, np.zeros(n), np.full(n, 2, np.uint8)))
    for f, xy, _ in frames[:20]:
        first.update(Markers3D(f, f, *none), RigidViews(xy, A, b, 3.0 / 800, 1 / 800))
    handed = first.head_frame()
    assert handed.last[0] == 20 and handed.neutral_frame == 0
    fresh = HeadMotion(np.arange(n), n, images_pose=True)
    assert fresh.update(Markers3D(40, 40, *none), RigidViews(frames[39][1], A, b, 3.0 / 800,
                                                             1 / 800)) is None
    fresh.resume(handed)
    errs = []
    for f, xy, Rm in frames[40:]:
        pose, motion = fresh.update(Markers3D(f, f, *none),
                                    RigidViews(xy, A, b, 3.0 / 800, 1 / 800))
        assert pose.from_images and np.array_equal(motion.neutral_m, first.neutral)
        errs.append(_rot_deg(pose.R, Rm))
    assert errs[0] < 0.2 and max(errs[2:]) < 0.02, np.round(errs, 3)
