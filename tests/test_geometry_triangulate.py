"""Per-frame triangulation across the real and virtual cameras (planes fixed)."""
import numpy as np
import pytest

from facecap_geometry.projection import (planes_from_truth, project_pixels, project_views,
                                         undistort_normalised, view_transforms)
from facecap_geometry.triangulate import _project_jacobian, triangulate

from geometry_support import observations, rms_mm, simulator


@pytest.fixture(scope="module", params=[False, True], ids=["pinhole", "distorted"])
def rig(request):
    sim = simulator(distortion=request.param)
    planes = planes_from_truth([np.append(m.u, m.d / 1000.0) for m in sim.rig.mirrors])
    return sim, planes


def test_round_trip_project_then_triangulate(rig):
    sim, planes = rig
    uv, X = observations(sim, [0, 40])
    A, b = view_transforms(planes)
    for f in range(2):
        # the rig's own projection and ours agree (independent code paths)
        vis = np.isfinite(uv[f]).all(-1)
        ours = project_pixels(X[f], planes, sim.rig.camera)
        assert np.abs(ours[vis] - uv[f][vis]).max() < 1e-6
        tri = triangulate(undistort_normalised(uv[f], sim.rig.camera), A, b, 800.0)
        assert rms_mm(tri.X, X[f]) < 1e-6 and np.nanmax(tri.residual_px) < 1e-5
        assert np.array_equal(tri.used, vis)
        assert np.array_equal(tri.views_used, (vis * [[1], [2], [4]]).sum(0))


def test_noise_gives_sub_millimetre_points_and_pixel_residuals(rig):
    sim, planes = rig
    uv, X = observations(sim, range(0, 60, 6), sigma_px=0.5, seed=1)
    A, b = view_transforms(planes)
    tris = [triangulate(undistort_normalised(u, sim.rig.camera), A, b, 800.0) for u in uv]
    assert rms_mm(np.stack([t.X for t in tris]), X) < 0.6
    res = np.concatenate([t.residual_px for t in tris])
    assert 0.15 < np.nanmedian(res) < 0.6


def test_a_marker_seen_in_one_view_gets_no_point(rig):
    sim, planes = rig
    uv, _ = observations(sim, [0])
    uv = uv[0]
    uv[1:, 0] = np.nan                 # marker 0: front view only
    uv[0, 1] = uv[2, 1] = np.nan       # marker 1: mirror_left only
    uv[0, 2] = np.nan                  # marker 2: both mirrors, no front view: still a point
    A, b = view_transforms(planes)
    tri = triangulate(undistort_normalised(uv, sim.rig.camera), A, b, 800.0)
    assert np.isnan(tri.X[:2]).all() and np.isnan(tri.residual_px[:2]).all()
    assert not tri.used[:, :2].any()
    if np.isfinite(uv[1:, 2]).all():
        assert np.isfinite(tri.X[2]).all()


def test_a_view_without_a_plane_is_ignored(rig):
    sim, planes = rig
    uv, X = observations(sim, [0])
    A, b = view_transforms((planes[0], None))
    tri = triangulate(undistort_normalised(uv[0], sim.rig.camera), A, b, 800.0)
    assert not tri.used[2].any()
    ok = np.isfinite(tri.X).all(1)
    assert ok.sum() > 30 and rms_mm(tri.X, X[0]) < 1e-6


def test_jacobian_matches_finite_differences(rig):
    sim, planes = rig
    _, X = observations(sim, [0])
    A, b = view_transforms(planes)
    Xp = X[0][:5]
    proj, J, _ = _project_jacobian(Xp, A, b)
    assert np.allclose(proj, project_views(Xp, A, b).transpose(1, 0, 2))
    h = 1e-7
    for k in range(3):
        dX = np.zeros(3)
        dX[k] = h
        p1, _, _ = _project_jacobian(Xp + dX, A, b)
        p0, _, _ = _project_jacobian(Xp - dX, A, b)
        assert np.allclose((p1 - p0) / (2 * h), J[..., k], rtol=1e-5, atol=1e-6)


def test_reported_residual_is_the_true_reprojection_error(rig):
    sim, planes = rig
    uv, _ = observations(sim, [10], sigma_px=1.0, seed=3)
    A, b = view_transforms(planes)
    xy = undistort_normalised(uv[0], sim.rig.camera)
    tri = triangulate(xy, A, b, 800.0)
    ok = np.isfinite(tri.X).all(1)
    r = project_views(tri.X[ok], A, b) - xy[:, ok]
    e2 = np.where(tri.used[:, ok], (r * r).sum(-1), 0.0).sum(0) / tri.used[:, ok].sum(0)
    assert np.allclose(tri.residual_px[ok], 800.0 * np.sqrt(e2), rtol=0.02, atol=0.01)


def test_a_degenerate_marker_does_not_break_the_frame(rig):
    """Two views with the same ray (a second copy of the real camera): the normal equations of
    a marker seen only there are singular; a marker also seen in a mirror is still exact."""
    sim, planes = rig
    uv, X = observations(sim, [0])
    A, b = view_transforms(planes)
    A, b = A.copy(), b.copy()
    A[2], b[2] = np.eye(3), 0.0                 # mirror_right replaced by a copy of the camera
    full = undistort_normalised(uv[0], sim.rig.camera)
    xy = full.copy()
    xy[2] = xy[0]                               # the same ray twice
    healthy = int(np.nonzero(np.isfinite(full[1]).all(-1))[0][0])
    xy[1] = np.nan                              # mirror_left only for the healthy marker
    xy[1, healthy] = full[1, healthy]
    tri = triangulate(xy, A, b, 800.0)
    assert tri.X.shape == (len(X[0]), 3)
    assert np.linalg.norm(tri.X[healthy] - X[0][healthy]) < 1e-6
