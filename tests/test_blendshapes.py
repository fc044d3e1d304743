"""ARKit-52 basis on the generic face model and the bounded least-squares solver.

The rig's markers are attached to the generic model (as a session's would be); the solver must
recover known weights of synthetic combinations of the basis, keep every weight in [0, 1], not
jump when a marker is occluded, keep unobservable shapes at 0, hold given blinks, and follow the
rig's own facial activations (the full table is bench/blendshapes.py).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from facecap_animator.arkit import ARKIT_NAMES, INDEX, UNOBSERVABLE
from facecap_animator.blendshapes import (BlendshapeSolver, generic_basis, marker_basis,
                                          solve_box_qp)
from facecap_common.stages import FacialMotion

RECOVERY_TOL = 0.02
JUMP_TOL = 0.005          # largest weight change when one marker drops out (exact data)
HOLD_TOL = 0.03           # drift of a held weight over 20 occluded frames
SYMMETRY_TOL_MM = 0.5     # left shape mirrored vs right shape, at mirrored rig markers
NOISE_MM = 0.2
ANTAGONISTS = (("jawLeft", "jawRight"), ("mouthLeft", "mouthRight"))
RIG_FRAMES = 150
RIG_MIN_CORRELATION = 0.9


@pytest.fixture(scope="module")
def rig():
    from facecap_sim.capture import Simulator
    from facecap_sim.config import PRESETS
    return Simulator(PRESETS["default"])


@pytest.fixture(scope="module")
def basis(rig):
    from facecap_animator.attach import attach_markers
    from facecap_animator.face_model import generic_model
    head = rig.rig.head
    attachment = attach_markers(generic_model(), head.neutral * 1e-3, head.regions, head.names)
    return marker_basis(generic_basis(), attachment)


def displacement(basis, w) -> np.ndarray:
    """(N, 3) metres of weights (52,) (NaN rows for markers off the model)."""
    return np.einsum("nck,k->nc", basis.B_m, w)


def steady(solver, d, frames=30):
    for _ in range(frames):
        w = solver.solve(d)
    return w


def test_basis_fields():
    b = generic_basis()
    assert b.names == ARKIT_NAMES and b.fields_m.shape[0] == 52
    from facecap_animator.face_model import generic_model
    model = generic_model()
    F = dict(zip(ARKIT_NAMES, b.fields_m))
    assert not F["tongueOut"].any()
    balls = np.zeros(model.n_vertices, bool)
    balls[model.eyeball_vertices] = True
    for name in ARKIT_NAMES:
        moved = np.abs(F[name]).max(axis=1) > 0
        if name.startswith("eyeLook"):       # the eyeballs turn, nothing else
            assert moved.any() and not moved[~balls].any(), name
        elif name != "tongueOut":
            assert moved.any() and not moved[balls].any(), name
    # closing the lids: the upper lids move down (+y)
    for eye, name in zip(model.eyes, ("eyeBlinkLeft", "eyeBlinkRight")):
        assert F[name][eye.upper_lid, 1].mean() > 2e-3


def test_marker_basis_directions(rig, basis):
    head = rig.rig.head
    B = dict(zip(ARKIT_NAMES, np.moveaxis(basis.B_m, 2, 0)))      # name -> (N, 3) m
    chin = head.names.index("mouth_09")
    assert B["jawOpen"][chin, 1] > 0.015 and B["jawOpen"][chin, 2] > 0   # down and back
    corner = int(np.argmax(np.where(np.array(head.groups) == "lip_contour", head.neutral[:, 0],
                                    -np.inf)))                    # the subject's left corner
    d = B["mouthSmileLeft"][corner]
    assert d[0] > 0 and d[1] < 0 and d[2] > 0                      # out, up, back
    assert np.abs(B["mouthSmileRight"][corner]).max() < 0.2 * np.abs(d).max()
    fore = np.array(head.groups) == "forehead"
    assert (B["browInnerUp"][fore, 1] < 0).all()                   # up
    assert not basis.attached[np.array(head.groups) == "ear"].any()
    # left/right shapes mirror each other at mirrored markers
    P = head.neutral
    mirror = [int(np.argmin(np.linalg.norm(P - p * [-1, 1, 1], axis=1))) for p in P]
    M = np.diag([-1.0, 1.0, 1.0])
    for name in ARKIT_NAMES:
        if name.endswith("Left"):
            other = name[:-4] + "Right"
            a = B[name][basis.attached] @ M
            b = B[other][np.array(mirror)][basis.attached]
            assert np.abs(a - b).max() * 1e3 < SYMMETRY_TOL_MM, name


def test_unobservable_shapes(basis):
    s = BlendshapeSolver(basis)
    names = {n for n, o in zip(s.names, s.observable) if not o}
    assert set(UNOBSERVABLE) <= names                 # gaze and tongue: no marker sees them
    rng = np.random.default_rng(0)
    d = displacement(basis, rng.uniform(0, 1, 52))
    w = s.solve(d)
    assert np.all(w[[INDEX[n] for n in names]] == 0.0)


def identifiable_combination(rng, observable, k=6):
    names = [ARKIT_NAMES[j] for j in observable]
    while True:
        pick = set(rng.choice(names, k, replace=False))
        if not any(a in pick and b in pick for a, b in ANTAGONISTS):
            w = np.zeros(52)
            w[[INDEX[n] for n in pick]] = rng.uniform(0.1, 0.9, k)
            return w


def test_recovers_synthetic_combinations(basis):
    rng = np.random.default_rng(7)
    observable = np.flatnonzero(BlendshapeSolver(basis).observable)
    worst = 0.0
    for _ in range(60):
        w = identifiable_combination(rng, observable)
        s = BlendshapeSolver(basis)
        worst = max(worst, np.abs(steady(s, displacement(basis, w)) - w).max())
    assert worst < RECOVERY_TOL


def test_bounds_hold(basis):
    rng = np.random.default_rng(1)
    s = BlendshapeSolver(basis)
    for scale in (0.5, 3.0, -1.0):
        for _ in range(10):
            d = displacement(basis, scale * rng.uniform(0, 1, 52)) \
                + rng.normal(0, 1e-3, (basis.B_m.shape[0], 3))
            w = s.solve(d)
            assert w.min() >= 0.0 and w.max() <= 1.0
    # far beyond full activation: held at exactly 1; the opposite direction: exactly 0
    s = BlendshapeSolver(basis)
    only = np.zeros(52)
    only[INDEX["jawOpen"]] = 2.5
    assert steady(s, displacement(basis, only))[INDEX["jawOpen"]] == 1.0
    assert steady(s, -displacement(basis, only))[INDEX["jawOpen"]] == 0.0


def test_occluded_marker_does_not_jump(basis):
    """Exact data: losing any one marker moves no weight by more than JUMP_TOL; a shape that only
    the lost marker observes keeps its weight while the marker stays occluded."""
    rng = np.random.default_rng(2)
    observable = np.flatnonzero(BlendshapeSolver(basis).observable)
    w = identifiable_combination(rng, observable)
    d = displacement(basis, w)
    worst = 0.0
    for i in np.flatnonzero(basis.attached):
        s = BlendshapeSolver(basis)
        before = steady(s, d)
        occluded = d.copy()
        occluded[i] = np.nan                        # this marker has no position this frame
        worst = max(worst, np.abs(s.solve(occluded) - before).max())
        assert s.stats.rows_dropped == 1
    assert worst < JUMP_TOL
    # the cheek marker that alone sees cheekSquint: occluded for 20 frames, the weight holds
    sees = np.abs(basis.B_m[:, :, INDEX["cheekSquintRight"]]).max(axis=1)
    alone = int(np.nanargmax(sees))
    w = np.zeros(52)
    w[INDEX["cheekSquintRight"]], w[INDEX["jawOpen"]] = 0.6, 0.3
    s = BlendshapeSolver(basis)
    held = steady(s, displacement(basis, w))[INDEX["cheekSquintRight"]]
    occluded = displacement(basis, w)
    occluded[alone] = np.nan
    for _ in range(20):   # only lambda pulls it, ~0.2 % per frame (dropping the rows: ~3 %)
        assert abs(s.solve(occluded)[INDEX["cheekSquintRight"]] - held) < HOLD_TOL


def test_occlusion_onset_within_noise(basis):
    """Noisy frames: the step when a marker is lost is no larger than the noise's own steps."""
    rng = np.random.default_rng(5)
    observable = np.flatnonzero(BlendshapeSolver(basis).observable)
    w = identifiable_combination(rng, observable)
    n = basis.B_m.shape[0]
    for i in rng.choice(np.flatnonzero(basis.attached), 6, replace=False):
        s = BlendshapeSolver(basis)
        prev, steps = None, []
        for f in range(60):
            d = displacement(basis, w) + rng.normal(0, NOISE_MM * 1e-3, (n, 3))
            if f >= 40:
                d[i] = np.nan
            cur = s.solve(d)
            if prev is not None and f >= 20:
                steps.append(np.abs(cur - prev).max())
            prev = cur
        noise_steps, onset = np.array(steps[:19]), steps[19]
        assert onset <= 1.5 * noise_steps.max()


def test_blink_from_another_source(basis):
    s = BlendshapeSolver(basis)
    w = s.solve(displacement(basis, np.zeros(52)), blink=(0.8, 0.25))
    assert w[INDEX["eyeBlinkLeft"]] == 0.8 and w[INDEX["eyeBlinkRight"]] == 0.25
    assert np.all(np.delete(w, [INDEX["eyeBlinkLeft"], INDEX["eyeBlinkRight"]]) == 0)
    assert s.solve(displacement(basis, np.zeros(52)))[INDEX["eyeBlinkLeft"]] == 0.0


def test_update_returns_blendshapes(basis):
    s = BlendshapeSolver(basis)
    n = basis.B_m.shape[0]
    neutral = np.zeros((n, 3))
    w = np.zeros(52)
    w[INDEX["jawOpen"]] = 0.5
    out = s.update(FacialMotion(12, 34_000, neutral + displacement(basis, w), neutral))
    assert (out.frame, out.stamp_ns, out.names) == (12, 34_000, ARKIT_NAMES)
    assert out.weights.shape == (52,)
    assert out.weights[INDEX["jawOpen"]] == pytest.approx(0.5, abs=0.01)   # mu: 1 frame lag


@pytest.mark.parametrize("seed", range(20))
def test_box_qp_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(60, 30))
    b = rng.normal(size=60) * 3
    H, g = A.T @ A + 0.01 * np.eye(30), A.T @ b
    x, it = solve_box_qp(H, g, rng.uniform(0, 1, 30))
    assert it > 0
    L = np.linalg.cholesky(H)
    ref = lsq_linear(L.T, np.linalg.solve(L, g), bounds=(0, 1), method="bvls", tol=1e-12).x
    assert np.abs(x - ref).max() < 1e-6


def test_follows_the_rig(rig, basis):
    """jawOpen, pucker + funnel, smile L + R and browInnerUp follow the rig's activations."""
    head = rig.rig.head
    neutral = head.neutral * 1e-3
    s = BlendshapeSolver(basis)
    t = np.arange(RIG_FRAMES) / rig.fps
    truth = np.array([rig.motion.weights(ti) for ti in t])                 # (F, 4)
    out = np.array([s.update(FacialMotion(i, 0, neutral + rig.motion.displacement(ti) * 1e-3,
                                          neutral)).weights for i, ti in enumerate(t)])
    groups = (["jawOpen"], ["mouthPucker", "mouthFunnel"], ["mouthSmileLeft", "mouthSmileRight"],
              ["browInnerUp"])
    for k, names in enumerate(groups):
        y = out[:, [INDEX[n] for n in names]].sum(axis=1)
        assert np.corrcoef(y, truth[:, k])[0, 1] >= RIG_MIN_CORRELATION, names
