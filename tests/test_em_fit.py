"""EM (eq. 23): monotone likelihood, recovery of known Q, R, agreement with pykalman, guards."""

import numpy as np
import pytest

import drake_jointest.estimators.kkf_batch as kb
from drake_jointest.estimators.kkf_batch import em_fit, kalman_filter
from drake_jointest.validation import DataError


def simulate(seed, T, n, dt, Q, R):
    """Data from the model (18) itself with known Q (2×2) and R."""
    rng = np.random.default_rng(seed)
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([0.5 * dt * dt, dt])
    u = rng.normal(size=(T, n))
    w = rng.normal(size=(T, n, 2)) @ np.linalg.cholesky(Q).T
    x = np.zeros((T, n, 2))
    for k in range(T - 1):
        x[k + 1] = x[k] @ A.T + u[k][:, None] * B + w[k]
    y = x[:, :, 0] + rng.normal(size=(T, n)) * np.sqrt(R)
    return y, u


def test_em_loglik_never_decreases_and_result_is_consistent():
    dt = 0.01
    y, u = simulate(11, 3000, 2, dt, np.array([[1e-8, 3e-7], [3e-7, 1e-4]]), 1e-8)
    for diagonal in (False, True):
        e = em_fit(y, u, dt, x1=np.zeros(2), P1=np.eye(2) * 1e-2, Q=np.diag([3e-7, 3e-3]),
                   R=3e-7, max_iterations=60, tolerance=-np.inf, diagonal_q=diagonal)
        assert e.iterations == 60 and e.status == "max_iterations" and e.loglik.size == 61
        assert np.all(np.diff(e.loglik) >= -1e-9 * np.abs(e.loglik[1:]))
        assert e.loglik[-1] > e.loglik[0] + 100.0
        # The reported log-likelihood belongs to the returned parameters (independent pass).
        f = kalman_filter(y, u, dt, e.x1, e.P1, e.Q, e.R)
        assert f.loglik == pytest.approx(e.loglik[-1], rel=1e-12)
        if diagonal:
            np.testing.assert_array_equal(e.Q[:, 0, 1], 0.0)


def test_em_recovers_known_noise_covariances():
    """T = 20000 samples per joint, truth Q = diag(1e-8, 1e-4), R = 1e-8, Δt = 0.01.

    Tolerance: 4 asymptotic standard errors, taken from the observed Fisher information (a
    finite-difference Hessian of the exact log-likelihood in log-parameters at the estimate).
    Over 8 seeds the spread of the estimates was 10 % (Q11), 4 % (Q22), 3 % (R), in line with
    these standard errors; we also require the standard errors themselves to be small (< 15 %),
    so the test cannot pass by an uninformative fit.

    A diagonal Q: with a full Q the four numbers (Q11, Q12, Q22, R) are not identifiable from
    y alone — the second difference of y is an MA(2) process fixed by three autocovariances —
    so EM with a full Q drifts along a ridge of equal likelihood.
    """
    dt = 0.01
    Q_true, R_true = np.diag([1e-8, 1e-4]), 1e-8
    y, u = simulate(2, 20_000, 2, dt, Q_true, R_true)
    e = em_fit(y, u, dt, x1=np.zeros(2), P1=np.eye(2) * 1e-2, Q=np.diag([3e-8, 3e-4]),
               R=3e-8, max_iterations=300, tolerance=1e-6, diagonal_q=True)
    truth = np.log([Q_true[0, 0], Q_true[1, 1], R_true])
    for j in range(2):
        theta = np.log([e.Q[j, 0, 0], e.Q[j, 1, 1], e.R[j]])

        def loglik(th):
            return kalman_filter(y[:, j], u[:, j], dt, e.x1[j], e.P1[j],
                                 np.diag(np.exp(th[:2])), np.exp(th[2])).loglik

        h = 1e-3
        H = np.empty((3, 3))
        I3 = np.eye(3) * h
        for a in range(3):
            for b in range(3):
                H[a, b] = (loglik(theta + I3[a] + I3[b]) - loglik(theta + I3[a] - I3[b])
                           - loglik(theta - I3[a] + I3[b]) + loglik(theta - I3[a] - I3[b])
                           ) / (4 * h * h)
        se = np.sqrt(np.diag(np.linalg.inv(-H)))
        assert np.all(se < 0.15), se
        assert np.all(np.abs(theta - truth) < 4 * se), (np.exp(theta - truth), se)


@pytest.mark.parametrize("n_iter", [1, 7])
def test_em_matches_pykalman(n_iter):
    pykalman = pytest.importorskip("pykalman")
    dt = 0.01
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([0.5 * dt * dt, dt])
    y, u = simulate(1, 300, 2, dt, np.array([[1e-6, 1e-6], [1e-6, 1e-2]]), 1e-4)
    x1, P1, Q0, R0 = np.array([0.01, -0.1]), np.diag([1e-2, 1e-1]), np.eye(2) * 1e-3, 1e-3
    e = em_fit(y, u, dt, x1=x1, P1=P1, Q=Q0, R=R0, max_iterations=n_iter, tolerance=-np.inf)
    for j in range(2):
        kf = pykalman.KalmanFilter(
            transition_matrices=A, observation_matrices=np.array([[1.0, 0.0]]),
            transition_covariance=Q0, observation_covariance=np.array([[R0]]),
            # pykalman applies transition_offsets[t] on the step t → t+1, as our u_k (eq. 18a).
            transition_offsets=u[:-1, j, None] * B, observation_offsets=np.zeros(1),
            initial_state_mean=x1, initial_state_covariance=P1,
            em_vars=["transition_covariance", "observation_covariance",
                     "initial_state_mean", "initial_state_covariance"])
        kf = kf.em(y[:, j:j + 1], n_iter=n_iter)
        np.testing.assert_allclose(e.Q[j], kf.transition_covariance, rtol=1e-6)
        np.testing.assert_allclose(e.R[j], kf.observation_covariance[0, 0], rtol=1e-6)
        np.testing.assert_allclose(e.P1[j], kf.initial_state_covariance, rtol=1e-6)
        np.testing.assert_allclose(e.x1[j], kf.initial_state_mean, rtol=1e-6, atol=1e-12)
    # e.loglik is the sum over joints of the per-joint log-likelihoods.
    f_j = [kalman_filter(y[:, j], u[:, j], dt, e.x1[j], e.P1[j], e.Q[j], e.R[j]).loglik
           for j in range(2)]
    assert sum(f_j) == pytest.approx(e.loglik[-1], rel=1e-12)


def test_em_masks_non_finite_samples_and_reports_them():
    dt = 0.01
    y, u = simulate(5, 500, 2, dt, np.diag([1e-8, 1e-4]), 1e-8)
    y[[17, 40], 1] = np.nan
    y[90, 0] = np.inf
    u[33, 0] = np.nan
    e = em_fit(y, u, dt, max_iterations=5)
    assert (e.num_masked, e.first_masked_index, e.num_input_missing) == (3, 17, 1)
    assert np.all(np.isfinite(e.x_smooth)) and np.all(np.isfinite(e.Q))


def _corrupting(kernel, what, joints):
    """The M-step kernel (called once per joint and pass), made to corrupt R from the third
    M-step on."""
    def mstep(*args):
        kernel(*args)
        if mstep.calls >= 2 * joints:
            R = args[11]
            R[:] = np.nan if what == "nan" else R * 1e4  # 1e4 × R: far worse likelihood
        mstep.calls += 1
    mstep.calls = 0
    return mstep


@pytest.mark.parametrize("what,status", [("nan", "non_finite"),
                                         ("bad", "likelihood_decreased")])
def test_em_stops_at_last_good_iterate(monkeypatch, what, status):
    dt = 0.01
    y, u = simulate(6, 400, 2, dt, np.diag([1e-8, 1e-4]), 1e-8)
    kwargs = dict(x1=np.zeros(2), P1=np.eye(2) * 1e-2, Q=np.diag([3e-8, 3e-4]), R=3e-8,
                  tolerance=-np.inf)
    reference = em_fit(y, u, dt, max_iterations=2, **kwargs)
    monkeypatch.setattr(kb, "_mstep_kernel", _corrupting(kb._mstep_kernel, what, joints=2))
    e = em_fit(y, u, dt, max_iterations=10, **kwargs)
    assert e.status == status and not e.converged and e.iterations == 2
    np.testing.assert_array_equal(e.R, reference.R)
    np.testing.assert_array_equal(e.Q, reference.Q)
    np.testing.assert_array_equal(e.x_smooth, reference.x_smooth)
    np.testing.assert_array_equal(e.loglik, reference.loglik)


def test_em_refuses_mismatched_data():
    with pytest.raises(DataError, match="must match"):
        em_fit(np.zeros((100, 2)), np.zeros((99, 2)), 0.01)


def test_em_working_memory_is_one_joints_filter_and_smoother_plus_the_output():
    """EM runs each pass joint by joint (filter, smoother, that joint's M-step) in one joint's
    arrays, so its traced peak per sample is the data, one joint's filter (2 + 3 + 2 + 3 + 2
    values and a flag) and smoother (2 + 3 + 4 values), and the output: the smoothed states of
    every joint (2 values each) and, unless ``smoothed_covariance=False``, their covariances
    (3 packed values each, 4 once unpacked). Counted with tracemalloc, so a layout that keeps
    every joint's smoothed arrays for the M-step (9 values per joint) fails it."""
    import tracemalloc

    rng = np.random.default_rng(3)
    T, n = 4000, 6
    y = rng.normal(size=(T, n)) * 1e-3
    u = rng.normal(size=(T, n))
    em_fit(y, u, 1e-3, max_iterations=1)  # compiled outside the count

    def traced_peak_per_sample(**kwargs):
        tracemalloc.start()
        try:
            em_fit(y, u, 1e-3, max_iterations=2, **kwargs)
            return tracemalloc.get_traced_memory()[1] / T
        finally:
            tracemalloc.stop()

    data = n * (8 + 8 + 1 + 1)                   # y, u transposed and their flags
    one_joint = (12 + 9) * 8 + 1                 # one joint's filter and smoother arrays
    states = n * 2 * 8
    every_smoothed = n * 9 * 8
    lean = traced_peak_per_sample(smoothed_covariance=False)
    assert lean <= 1.1 * (data + one_joint + states) + 16, lean
    assert lean < data + every_smoothed, lean
    full = traced_peak_per_sample()
    assert full <= 1.1 * (data + one_joint + states + n * 7 * 8) + 16, full
