"""The paper's linear mirror method (section 4.1, eqs. 6-15) against the rig's ground truth."""
import numpy as np
import pytest

from facecap_geometry.mirror import MirrorPlane
from facecap_geometry.planes import (PlaneEstimationError, Ruler3D, depths, estimate_planes_linear,
                                     fuse, mirror_points, plane_normal, solve_scales)
from facecap_geometry.projection import planes_from_truth, rays, undistort_normalised

from geometry_support import observations, rms_mm, session_for, simulator

FRAMES = range(0, 30, 3)


@pytest.fixture(scope="module")
def rig():
    sim = simulator()
    planes = planes_from_truth([np.append(m.u, m.d / 1000.0) for m in sim.rig.mirrors])
    session = session_for(sim)
    rulers = [Ruler3D(session.marker_index(r.markers[0]), session.marker_index(r.markers[1]),
                      r.length_mm / 1000.0) for r in session.rulers]
    return sim, planes, rulers


def _pairs(sim, sigma=0.0, view=1, seed=0):
    uv, X = observations(sim, FRAMES, sigma, seed)
    xy = undistort_normalised(uv, sim.rig.camera)
    seen = np.isfinite(xy[:, 0]).all(-1) & np.isfinite(xy[:, view]).all(-1)
    return xy, X, rays(xy[:, 0][seen]), rays(xy[:, view][seen]), X[seen]


def _angle_deg(u, v):
    return np.degrees(np.arccos(np.clip(abs(u @ v), -1, 1)))


@pytest.mark.parametrize("view", [1, 2])
def test_plane_normal_is_the_smallest_eigenvector_with_c_negative(rig, view):
    sim, planes, _ = rig
    _, _, p, pm, _ = _pairs(sim, view=view)
    u, residual = plane_normal(p, pm)
    assert u[2] < 0 and np.isclose(np.linalg.norm(u), 1.0)
    assert np.allclose(u, planes[view - 1].u, atol=1e-9) and residual < 1e-7
    _, _, p, pm, _ = _pairs(sim, sigma=0.5, view=view)
    assert _angle_deg(plane_normal(p, pm)[0], planes[view - 1].u) < 0.3


def test_depths_of_eq_14_are_the_true_depths_and_scale_with_d(rig):
    sim, planes, _ = rig
    _, _, p, pm, X = _pairs(sim)
    z, zm = depths(planes[0], p, pm)
    assert np.allclose(z, X[:, 2], atol=1e-9)
    assert np.allclose(zm[:, None] * pm, planes[0].reflect(X), atol=1e-9)   # m' = H (m - Θ) + Θ
    z2, _ = depths(MirrorPlane(planes[0].u, 2 * planes[0].d), p, pm)
    assert np.allclose(z2, 2 * z)


def test_mirrored_back_average_of_eq_15_reduces_a_front_view_error(rig):
    """Noise only in the front view: the average of m and the mirrored-back m'' is their
    midpoint and has less error than m alone (eq. 15's purpose)."""
    sim, planes, _ = rig
    _, _, p, pm, X = _pairs(sim)
    rng = np.random.default_rng(3)
    p_noisy = p.copy()
    p_noisy[:, :2] += rng.normal(0, 1.0 / 800.0, (len(p), 2))        # 1 px in the front view
    z, _ = depths(planes[0], p_noisy, pm)
    err_m = rms_mm(z[:, None] * p_noisy, X)
    z, zm = depths(planes[0], p_noisy, pm)
    avg = mirror_points(planes[0], p_noisy, pm)
    assert np.allclose(avg, 0.5 * (z[:, None] * p_noisy + planes[0].reflect(zm[:, None] * pm)))
    assert rms_mm(avg, X) < 0.85 * err_m


def test_linear_estimate_recovers_both_planes_and_the_ruler_scale(rig):
    sim, planes, rulers = rig
    uv, X = observations(sim, FRAMES)
    xy = undistort_normalised(uv, sim.rig.camera)
    est = estimate_planes_linear(xy, rulers)
    for got, want in zip(est.planes, planes):
        assert np.allclose(got.u, want.u, atol=1e-9) and np.isclose(got.d, want.d, rtol=1e-9)
    assert rms_mm(est.points, X) < 1e-6
    # the fusion: every marker seen in the front view and a mirror has a point
    seen = np.isfinite(xy[:, 0]).all(-1) & (np.isfinite(xy[:, 1]).all(-1)
                                            | np.isfinite(xy[:, 2]).all(-1))
    assert np.array_equal(np.isfinite(est.points).all(-1), seen)
    noisy = estimate_planes_linear(undistort_normalised(observations(sim, FRAMES, 0.5)[0],
                                                        sim.rig.camera), rulers)
    for got, want in zip(noisy.planes, planes):
        assert _angle_deg(got.u, want.u) < 0.2
        assert abs(got.d - want.d) / abs(want.d) < 0.01              # ruler scale within 1 %


def test_scale_uses_every_ruler_and_ties_the_mirrors_through_shared_markers(rig):
    sim, planes, rulers = rig
    uv, X = observations(sim, FRAMES)
    xy = undistort_normalised(uv, sim.rig.camera)
    unit = {1: 0.5 * X.copy(), 2: 2.0 * X.copy()}
    unit[2][:, rulers[0].i] = np.nan          # mirror 2 sees no whole ruler ...
    unit[2][:, rulers[1].j] = np.nan
    s = solve_scales(unit, rulers)             # ... its scale comes from the shared markers
    assert np.isclose(s[1], 2.0) and np.isclose(s[2], 0.5)
    alone = {1: unit[1], 2: np.where(np.isfinite(unit[1]), np.nan, unit[2])}
    with pytest.raises(PlaneEstimationError, match="view 2.*ruler"):
        solve_scales(alone, rulers)
    with pytest.raises(PlaneEstimationError, match="mirror_left"):
        estimate_planes_linear(xy, [], ["front", "mirror_left", "mirror_right"])


def test_fuse_averages_the_mirrors_and_ignores_nan():
    a = np.array([[0.0, 0.0, 1.0], [np.nan] * 3, [np.nan] * 3])
    b = np.array([[0.0, 0.0, 3.0], [1.0, 1.0, 1.0], [np.nan] * 3])
    f = fuse(np.stack([a, b]))
    assert np.allclose(f[:2], [[0, 0, 2], [1, 1, 1]]) and np.isnan(f[2]).all()


def test_too_few_correspondences_are_refused_naming_the_mirror(rig):
    sim, _, rulers = rig
    uv, _ = observations(sim, [0])
    uv[:, 1, 3:] = np.nan
    with pytest.raises(PlaneEstimationError, match="mirror_left: only 3 markers"):
        estimate_planes_linear(undistort_normalised(uv, sim.rig.camera), rulers,
                               ["front", "mirror_left", "mirror_right"])
