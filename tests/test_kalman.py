"""The batched tracker filter equals filterpy's KalmanFilter run per marker (paper section 3.2)."""
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from facecap_tracker.kalman import BatchedKalman, observation, process_noise, transition

TOL = 1e-9


def _reference(n, velocity_sigma, dt, x0, p0_sigma, v0_sigma):
    filters = []
    for i in range(n):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.F = transition(dt)
        kf.H = observation()
        kf.Q = process_noise(velocity_sigma, dt)
        kf.x = np.array([x0[i, 0], 0.0, x0[i, 1], 0.0])
        kf.P = np.diag([p0_sigma ** 2, v0_sigma ** 2, p0_sigma ** 2, v0_sigma ** 2])
        filters.append(kf)
    return filters


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_batched_filter_equals_filterpy_per_marker(dt):
    """States and covariances agree to 1e-9 over 60 steps with per-marker, per-frame
    measurement variances and skipped updates (occluded markers)."""
    rng = np.random.default_rng(5)
    n, sigma_v = 165, 2.0
    x0 = rng.uniform(0, 700, (n, 2))
    kf = BatchedKalman(n, sigma_v, dt=dt)
    kf.initialise(np.arange(n), x0, 1.0, 3.0)
    ref = _reference(n, sigma_v, dt, x0, 1.0, 3.0)
    truth = x0.copy()
    vel = rng.normal(0, 2, (n, 2))
    for step in range(60):
        truth += vel * dt
        vel += rng.normal(0, 0.5, (n, 2))
        kf.predict()
        for f in ref:
            f.predict()
        z = truth + rng.normal(0, 0.7, (n, 2))
        var = 0.25 + 4.0 * rng.uniform(0, 1.5, n)          # sigma_base^2 + alpha * Cost
        mask = rng.uniform(size=n) > 0.2                    # ~20 % skipped each step
        kf.update(z, var, mask)
        for i, f in enumerate(ref):
            if mask[i]:
                f.update(z[i], R=np.eye(2) * var[i])
            else:
                f.update(None)
        want_x = np.array([f.x for f in ref])
        want_P = np.array([f.P for f in ref])
        np.testing.assert_allclose(kf.x, want_x, rtol=0, atol=TOL * np.abs(want_x).max())
        np.testing.assert_allclose(kf.P, want_P, rtol=0, atol=TOL * np.abs(want_P).max())


def test_process_noise_is_the_velocity_change_over_one_frame():
    """Q's velocity variance is velocity_sigma^2 per frame, so two fields add up to a frame."""
    q1 = process_noise(2.0, 1.0)
    assert q1[1, 1] == pytest.approx(4.0) and q1[3, 3] == pytest.approx(4.0)
    assert process_noise(2.0, 0.5)[1, 1] * 2 == pytest.approx(q1[1, 1])
    assert q1[0, 2] == 0 and q1[1, 3] == 0                 # x and y independent


@pytest.mark.parametrize("dt", [1.0, 0.5, 0.25])
def test_process_noise_equals_filterpys_continuous_white_noise(dt):
    """kalman.py writes filterpy's Q in closed form (the node need not import filterpy)."""
    from filterpy.common import Q_continuous_white_noise

    want = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=1.7 ** 2, block_size=2,
                                    order_by_dim=True)
    np.testing.assert_allclose(process_noise(1.7, dt), want, rtol=1e-12, atol=0)


def test_reinitialise_one_track_leaves_the_others():
    kf = BatchedKalman(3, 1.0)
    kf.initialise(np.arange(3), np.array([[1.0, 2], [3, 4], [5, 6]]), 1.0, 1.0,
                  velocity=np.ones((3, 2)))
    kf.predict()
    before = kf.x
    kf.initialise([1], np.array([[10.0, 20.0]]), 0.5, 2.0)
    after = kf.x
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(after[1], [10.0, 0.0, 20.0, 0.0])
    np.testing.assert_allclose(kf.P[1], np.diag([0.25, 4.0, 0.25, 4.0]))


def test_gate_shrinks_with_measurements_and_grows_while_coasting():
    """The predicted position sigma (which sizes the search window) drops as measurements come
    in and grows each frame without one."""
    kf = BatchedKalman(1, 1.0)
    kf.initialise([0], np.zeros((1, 2)), 2.0, 3.0)
    sig = []
    for _ in range(10):
        kf.predict()
        sig.append(kf.position_sigma[0, 0])
        kf.update(np.zeros((1, 2)), np.array([0.25]))
    assert sig[-1] < sig[0] / 2
    coast = []
    for _ in range(5):
        kf.predict()
        coast.append(kf.position_sigma[0, 0])
    assert np.all(np.diff(coast) > 0)


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_the_compiled_filter_steps_equal_the_batched_filter_bit_for_bit(dt):
    """step_kernel.predict / update (the compiled tracker step's filter) against
    BatchedKalman.predict / update on the same states: equal bit for bit over 40 steps with
    per-track variances and skipped updates, so the filterpy equivalence above holds for them."""
    step_kernel = pytest.importorskip("facecap_tracker.step_kernel")
    if step_kernel.numba is None:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(8)
    n = 97
    ref = BatchedKalman(n, 2.0, dt=dt)
    ref.initialise(np.arange(n), rng.uniform(0, 700, (n, 2)), 0.5, 2.0,
                   velocity=rng.normal(0, 3, (n, 2)))
    s, cov = ref.s.copy(), ref.cov.copy()
    for step in range(40):
        ref.predict()
        step_kernel.predict(s, cov, ref.dt, *ref._q)
        np.testing.assert_array_equal(s, ref.s)
        np.testing.assert_array_equal(cov, ref.cov)
        mask = rng.random(n) < 0.8
        z = ref.position + rng.normal(0, 1.5, (n, 2))
        var = 0.25 + 4.0 * rng.random(n)
        ref.update(z, var, mask)
        idx = np.flatnonzero(mask)
        step_kernel.update(s, cov, idx, np.ascontiguousarray(z[idx]), var[idx])
        np.testing.assert_array_equal(s, ref.s)
        np.testing.assert_array_equal(cov, ref.cov)
