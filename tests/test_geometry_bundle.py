"""Bundle adjustment of the mirror planes (beyond the paper) and the R, t route (section 4.3)."""
from dataclasses import replace

import numpy as np
import pytest

from facecap_geometry.baseline_rt import RtRig
from facecap_geometry.bundle import bundle_adjust
from facecap_geometry.planes import Ruler3D, estimate_planes_linear
from facecap_geometry.projection import planes_from_truth, undistort_normalised, view_transforms
from facecap_geometry.triangulate import triangulate

from geometry_support import observations, rms_mm, session_for, simulator

FRAMES = range(0, 30, 2)


@pytest.fixture(scope="module")
def rig():
    sim = simulator()
    planes = planes_from_truth([np.append(m.u, m.d / 1000.0) for m in sim.rig.mirrors])
    session = session_for(sim)
    rulers = [Ruler3D(session.marker_index(r.markers[0]), session.marker_index(r.markers[1]),
                      r.length_mm / 1000.0) for r in session.rulers]
    return sim, planes, rulers


def _angle_deg(u, v):
    return float(np.degrees(np.arccos(np.clip(u @ v, -1, 1))))


def _start(sim, rulers, uv, camera=None):
    camera = camera or sim.rig.camera
    xy = undistort_normalised(uv, camera)
    est = estimate_planes_linear(xy, rulers)
    A, b = view_transforms(est.planes)
    X0 = np.stack([triangulate(x, A, b, 800.0).X for x in xy])
    return est, X0


def test_bundle_adjustment_keeps_exact_planes_exact(rig):
    sim, planes, rulers = rig
    uv, X = observations(sim, FRAMES)
    est, X0 = _start(sim, rulers, uv)
    ba = bundle_adjust(uv, sim.rig.camera, est.planes, X0, rulers)
    for got, want in zip(ba.planes, planes):
        assert _angle_deg(got.u, want.u) < 1e-6 and abs(got.d - want.d) < 1e-8
    assert rms_mm(ba.points, X) < 1e-4 and np.nanmax(ba.rms_after_px) < 1e-4


def test_bundle_adjustment_improves_the_linear_estimate(rig):
    """Noise of 1 px on 15 frames: the refined planes are closer to the truth than the linear
    ones (normal angle, over several noise draws), and the refined points fit the images
    better."""
    sim, planes, rulers = rig
    lin_err, ba_err = [], []
    for seed in range(3):
        uv, X = observations(sim, FRAMES, sigma_px=1.0, seed=seed)
        est, X0 = _start(sim, rulers, uv)
        ba = bundle_adjust(uv, sim.rig.camera, est.planes, X0, rulers)
        lin_err.append(max(_angle_deg(g.u, w.u) for g, w in zip(est.planes, planes)))
        ba_err.append(max(_angle_deg(g.u, w.u) for g, w in zip(ba.planes, planes)))
        assert ba.nfev < 100
    assert np.mean(ba_err) < 0.75 * np.mean(lin_err)


def test_bundle_adjustment_can_refine_the_focal_length(rig):
    sim, planes, rulers = rig
    uv, _ = observations(sim, range(0, 60, 4), sigma_px=0.2)
    cam = sim.rig.camera
    K = cam.K.copy()
    K[0, 0] *= 1.01
    K[1, 1] *= 1.01
    wrong = replace(cam, K=K)
    est, X0 = _start(sim, rulers, uv, wrong)
    ba = bundle_adjust(uv, wrong, est.planes, X0, rulers, refine_intrinsics=True)
    assert abs(ba.camera.K[0, 0] - cam.K[0, 0]) < 0.3 * abs(K[0, 0] - cam.K[0, 0])
    assert np.nanmax(ba.rms_after_px) < np.nanmax(ba.rms_before_px)


def test_rt_route_is_exact_without_noise(rig):
    sim, planes, rulers = rig
    uv, X = observations(sim, FRAMES)
    xy = undistort_normalised(uv, sim.rig.camera)
    rt = RtRig.estimate(xy, rulers)
    for cam, plane in zip(rt.cameras, planes):
        assert np.allclose(cam.R, np.diag([-1.0, 1, 1]) @ plane.householder, atol=1e-6)
    got = np.stack([rt.reconstruct(x) for x in xy])
    assert rms_mm(got, X) < 1e-3
