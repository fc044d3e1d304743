"""Mirror plane and Householder reflection (paper section 4.1, eqs. 4, 5, 12, 15)."""
import numpy as np
import pytest

from facecap_geometry.mirror import MirrorPlane


@pytest.fixture
def plane():
    return MirrorPlane.from_point_normal([-0.11, 0.0, 0.47], [0.92, 0.05, -0.39])


def test_normal_is_unit_with_negative_c_whichever_sign_is_given(plane):
    flipped = MirrorPlane(-plane.u * 3.0, -plane.d * 3.0)
    for p in (plane, flipped):
        assert np.isclose(np.linalg.norm(p.u), 1.0) and p.u[2] < 0
    assert np.allclose(flipped.u, plane.u) and np.isclose(flipped.d, plane.d)


def test_reflection_matches_householder_form_and_is_an_involution(plane):
    rng = np.random.default_rng(0)
    m = rng.uniform(-0.2, 0.2, (50, 3)) + [0, 0, 0.5]
    H, theta = plane.householder, plane.theta
    m_virtual = plane.reflect(m)
    assert np.allclose(m_virtual - theta, (m - theta) @ H.T, atol=1e-12)       # eq. 12
    assert np.allclose(plane.reflect(m_virtual), m, atol=1e-12)               # eq. 15
    k = (m_virtual - m) @ plane.u
    assert np.allclose(m_virtual, m + k[:, None] * plane.u, atol=1e-12)      # eq. 5
    assert np.allclose(H @ H, np.eye(3)) and np.isclose(np.linalg.det(H), -1.0)
    assert np.allclose(plane.signed_distance(m), -plane.signed_distance(m_virtual))


def test_theta_lies_on_the_plane_and_the_virtual_camera_is_behind_it(plane):
    assert np.isclose(plane.signed_distance(plane.theta), 0.0)
    assert plane.signed_distance(np.zeros(3)) > 0 > plane.signed_distance(
        plane.virtual_camera_centre)


def test_degenerate_normal_is_refused():
    with pytest.raises(ValueError, match="non-zero"):
        MirrorPlane([0.0, 0.0, 0.0], 1.0)
