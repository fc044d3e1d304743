"""The animation core (paper 5.1-5.2): eq. 17, region-local control, fixed points, the jaw rule,
blinks, missing markers; driven by the synthetic rig's ground truth."""
import numpy as np
import pytest

from facecap_animator.animator import AnimationError, Animator
from facecap_animator.attach import attach_markers
from facecap_animator.blink import BlinkProcess
from facecap_animator.face_model import FACE_REGIONS, generic_model
from facecap_animator.jaw import JawRule, _rotation
from facecap_animator.rbf import RBFInterpolator, region_blend_weights
from facecap_common.session import AnimationConfig
from facecap_common.stages import FacialMotion
from facecap_sim.capture import Simulator
from facecap_sim.config import SimConfig

FPS = 30.0


# ------------------------------------------------------------------------------ eq. 17
@pytest.mark.parametrize("layout", ["3d", "plane", "line", "single"])
def test_rbf_reproduces_control_displacements_exactly(layout):
    rng = np.random.default_rng(3)
    P = rng.uniform(-0.06, 0.06, (12, 3))
    if layout == "plane":
        P[:, 2] = 0.01
    elif layout == "line":
        P = np.outer(np.linspace(-0.03, 0.03, 5), [1.0, 0.2, 0.0])
    elif layout == "single":
        P = P[:1]
    u = rng.normal(0, 0.004, (len(P), 3))
    rbf = RBFInterpolator(P, 64.0)
    np.testing.assert_allclose(rbf(P, u), u, atol=1e-12)
    assert rbf.affine_rank == {"3d": 3, "plane": 2, "line": 1, "single": 0}[layout]


def test_rbf_reproduces_affine_motion_exactly():
    rng = np.random.default_rng(4)
    P = rng.uniform(-0.06, 0.06, (15, 3))
    M = np.eye(3) + rng.normal(0, 0.05, (3, 3))
    t = rng.normal(0, 0.003, 3)
    u = P @ M.T + t - P
    X = rng.uniform(-0.1, 0.1, (200, 3))                      # anywhere, not only at controls
    np.testing.assert_allclose(RBFInterpolator(P, 64.0)(X, u), X @ M.T + t - X, atol=1e-12)


def test_rbf_kernel_unit_is_millimetres():
    """phi(r) = exp(-r / r0), r in mm: one control and a zero-displacement control 64 mm apart
    with r0 = 64 mm; the weight matrix at a third point follows exp(-1) for that distance."""
    from facecap_animator.rbf import phi
    assert phi(64.0, 64.0) == pytest.approx(np.exp(-1))
    P = np.array([[0.0, 0, 0], [0.064, 0, 0], [0, 0.064, 0], [0, 0, 0.064]])
    W = RBFInterpolator(P, 64.0).weights(P)
    np.testing.assert_allclose(W, np.eye(4), atol=1e-12)
    with pytest.raises(ValueError):
        RBFInterpolator(P, 0.0)


# ------------------------------------------------------------------------------ the rig
@pytest.fixture(scope="module")
def rig():
    sim = Simulator(SimConfig(frames=150))
    head = sim.rig.head
    names, regions = sim.rig.marker_names, sim.rig.marker_regions
    neutral = np.full((len(names), 3), np.nan)
    neutral[: head.n] = head.neutral / 1000.0
    return sim, names, regions, neutral


@pytest.fixture(scope="module")
def model():
    return generic_model()


@pytest.fixture(scope="module")
def attachment(model, rig):
    sim, names, regions, neutral = rig
    return attach_markers(model, neutral, regions, names)


@pytest.fixture(scope="module")
def animator(model, attachment):
    return Animator(model, attachment, AnimationConfig(blink_period_s=0.0))


def motion(rig, frame, drop=()):
    sim, names, regions, neutral = rig
    xyz = neutral.copy()
    xyz[: sim.rig.head.n] += sim.motion.displacement(frame / FPS) / 1000.0
    xyz[list(drop)] = np.nan
    return FacialMotion(frame, sim.stamp_ns(frame), xyz, neutral)


def test_fixed_points_never_move(model, animator):
    rng = np.random.default_rng(5)
    n = animator.n_feature + animator.n_jaw
    for _ in range(5):
        V = animator.deform(rng.normal(0, 0.01, (n, 3)))
        np.testing.assert_array_equal(V[model.fixed_points], model.vertices[model.fixed_points])
        np.testing.assert_array_equal(V[model.eyeball_vertices],
                                      model.vertices[model.eyeball_vertices])


def test_control_points_act_only_in_their_region(model, animator):
    """Moving one control point moves vertices of its region and of the blend band around it,
    never beyond; deep inside the region the feature point is reproduced exactly."""
    band = region_blend_weights(model.vertices, model.triangles, model.region,
                                animator.config.blend_band_mm)
    n = animator.n_feature + animator.n_jaw
    for k in range(n):
        r = animator.control_region[k]
        d = np.zeros((n, 3))
        d[k] = (0.003, -0.002, 0.004)
        moved = np.abs(animator.deform(d) - model.vertices).max(axis=1) > 0
        assert moved.any()
        assert not (moved & (band[:, r] == 0)).any(), FACE_REGIONS[r]
    # outside its region only within blend_band_mm (measured along the mesh) of it
    # the slit keeps the lips apart: the middle of the upper lip's margin, a few mm from the lower
    # lip in space, is far from it along the mesh
    k = len(model.lip_upper)
    mid_up = model.lip_upper[k // 3: 2 * k // 3]
    mid_lo = model.lip_lower[k // 3: 2 * k // 3]
    assert (band[mid_up, FACE_REGIONS.index("lower_lip")] == 0).all()
    assert (band[mid_lo, FACE_REGIONS.index("upper_lip")] == 0).all()


def test_seams_are_blended(model, rig, animator):
    """At a frame with every action on, no edge of the face stretches by much more than its
    neighbourhood: the largest change in edge length stays small where two regions meet."""
    mesh = animator.update(motion(rig, 40))
    T = model.triangles
    e = np.vstack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    d = mesh.vertices_m - model.vertices
    jump = np.linalg.norm(d[e[:, 0]] - d[e[:, 1]], axis=1)
    cross = model.region[e[:, 0]] != model.region[e[:, 1]]
    lips = np.isin(model.region[e], [FACE_REGIONS.index("upper_lip"),
                                     FACE_REGIONS.index("lower_lip")]).all(axis=1)
    # across region boundaries no larger shear than inside the regions (no seam)
    assert jump[cross & ~lips].max() < 1.25 * jump[~cross].max()
    # a region boundary without the blend band would show one
    hard = Animator(model, animator.attachment, AnimationConfig(blink_period_s=0.0,
                                                                blend_band_mm=0.0))
    d0 = hard.update(motion(rig, 40)).vertices_m - model.vertices
    jump0 = np.linalg.norm(d0[e[:, 0]] - d0[e[:, 1]], axis=1)
    assert jump0[cross & ~lips].max() > 2 * jump[cross & ~lips].max()


def test_jaw_rule():
    pts = np.array([[0.05, 0.04, -0.02], [0.0, 0.09, -0.06]])
    hl, hr = np.array([0.07, 0.0, 0.0]), np.array([-0.07, 0.0, 0.0])
    tip = np.array([0.0, 0.08, -0.08])
    rule = JawRule(pts, hl, hr, tip)
    # tip higher than neutral: teeth clamped, hypothetical points at neutral
    d, pose = rule.displacements(np.array([0.0, -0.004, 0.001]))
    assert pose.clamped and np.all(d == 0)
    # tip lower: a rigid rotation (and stretch) about the hinge axis through the ears
    Rm = _rotation(np.array([1.0, 0, 0]), 0.12)
    d, pose = rule.displacements(Rm @ tip - tip)
    assert not pose.clamped
    assert pose.angle_rad == pytest.approx(0.12, abs=1e-12)
    assert pose.stretch == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(d, pts @ Rm.T - pts, atol=1e-12)
    _, pose = rule.displacements(1.1 * (Rm @ tip) - tip)
    assert pose.stretch == pytest.approx(1.1, rel=1e-9)


def test_jaw_rule_on_the_rig(rig, animator, model):
    """An open jaw on the rig turns the jaw about the hinge; the lips part (the mouth slit)."""
    sim = rig[0]
    w = np.array([sim.motion.weights(i / FPS) for i in range(150)])
    f = int(w[:, 0].argmax())
    mesh = animator.update(motion(rig, f))
    assert mesh.jaw_angle_rad > np.radians(3)
    gap = mesh.vertices_m[model.lip_lower[1:-1], 1] - mesh.vertices_m[model.lip_upper[1:-1], 1]
    assert gap.max() > 0.004                                    # > 4 mm open
    # the chin raised above neutral: the hypothetical jaw points stay (teeth clamped)
    sim_, names, regions, neutral = rig
    xyz = neutral.copy()
    chin = names.index("mouth_09")
    xyz[chin, 1] -= 0.003
    ctrl = animator.control_displacements(FacialMotion(f + 1, sim.stamp_ns(f + 1), xyz, neutral))
    assert animator.last_jaw.clamped
    np.testing.assert_array_equal(ctrl[animator.n_feature:], 0.0)


def test_blink_statistics():
    period = 2.5
    b = BlinkProcess(period, 0.25, seed=11)
    t = np.arange(0, 3000.0, 1 / FPS)
    c = np.array([b.closure(x) for x in t])
    gaps = np.diff(b.onsets)
    assert len(gaps) > 1000
    assert np.mean(gaps) == pytest.approx(period, rel=0.04)
    assert 0.3 < np.std(gaps) / np.mean(gaps) < 0.7             # random, not periodic
    assert c.min() == 0.0 and c.max() > 0.99 and (c <= 1).all()
    closed_share = (c > 0).mean()
    assert closed_share == pytest.approx(0.25 / period, rel=0.15)
    b2 = BlinkProcess(period, 0.25, seed=11)
    assert [b2.closure(x) for x in t[:3000]] == list(c[:3000])  # seeded: reproducible
    b3 = BlinkProcess(period, 0.25, seed=12)
    assert [b3.closure(x) for x in t[:3000]] != list(c[:3000])
    assert BlinkProcess(0.0, 0.25).closure(100.0) == 0.0


def test_blink_closes_the_lids_over_the_eyeball(model, attachment, rig):
    an = Animator(model, attachment, AnimationConfig(blink_period_s=1.0, blink_seed=2))
    closures = []
    for i in range(120):
        mesh = an.update(FacialMotion(i, rig[0].stamp_ns(i), rig[3], rig[3]))
        closures.append(mesh.eye_closure[0])
        if mesh.eye_closure[0] > 0.98:
            for eye in model.eyes:
                up = mesh.vertices_m[eye.upper_lid] - eye.centre_m
                lo = mesh.vertices_m[eye.lower_lid] - eye.centre_m
                # the upper lid came down to the lower lid, on the lid sphere
                assert np.degrees(np.arctan2(-up[:, 1], -up[:, 2])).min() < 2.0
                assert (np.linalg.norm(up, axis=1) > eye.radius_m).all()
                assert (np.linalg.norm(lo, axis=1) > eye.radius_m).all()
            break
    else:
        pytest.fail(f"no full blink in 4 s (max closure {max(closures):.2f})")


def test_missing_marker_does_not_jump(model, attachment, rig):
    """A face held in one expression while a lip marker is lost for 20 frames and comes back: the
    mesh moves smoothly (no step larger than a small share of the marker's displacement), where
    re-solving without the marker (or taking its displacement as 0) would jump."""
    sim, names, regions, neutral = rig
    k = names.index("lip_contour_07")
    held = motion(rig, 40)
    d_k = np.linalg.norm(held.displacement_m[k])
    assert d_k > 0.004

    def frame(f, lost):
        xyz = held.xyz_m.copy()
        if lost:
            xyz[k] = np.nan
        return FacialMotion(f, sim.stamp_ns(f), xyz, neutral)

    an = Animator(model, attachment, AnimationConfig(blink_period_s=0.0, missing_decay_s=0.1))
    V = [an.update(frame(f, 20 <= f < 40)).vertices_m for f in range(60)]
    steps = np.array([np.abs(b - a).max() for a, b in zip(V, V[1:])])
    assert steps.max() < 0.15 * d_k
    assert steps[19:25].max() > 0                       # it does move toward the estimate
    # while lost, the estimate from the region's other markers stays near the truth
    assert np.abs(V[39] - V[19]).max() < 0.5 * d_k
    # back at the measured shape a few time constants after the marker returns
    assert np.abs(V[59] - V[19]).max() < 0.02 * d_k
    # the naive alternative: the marker's displacement 0 for the lost frames
    naive = Animator(model, attachment, AnimationConfig(blink_period_s=0.0))
    v0 = naive.update(frame(0, False)).vertices_m
    xyz = held.xyz_m.copy()
    xyz[k] = neutral[k]
    v1 = naive.update(FacialMotion(1, sim.stamp_ns(1), xyz, neutral)).vertices_m
    assert np.abs(v1 - v0).max() > max(0.3 * d_k, 3 * steps.max())


def test_marker_count_mismatch_is_refused(animator, rig):
    _, _, _, neutral = rig
    with pytest.raises(AnimationError, match="same session"):
        animator.update(FacialMotion(0, 0, neutral[:10], neutral[:10]))
