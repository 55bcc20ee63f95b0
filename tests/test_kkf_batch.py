"""Batch Kalman filter / RTS smoother (eq. 19-20) against dense Gaussian conditioning."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from drake_jointest.estimators.kkf_batch import (
    adapt_step,
    floor_spd,
    initial_conditions_from_static,
    kalman_filter,
    rts_smoother,
)
from drake_jointest.validation import ConfigError, DataError

DT = 0.1
A = np.array([[1.0, DT], [0.0, 1.0]])
B = np.array([0.5 * DT * DT, DT])


def _params(n):
    x1 = np.array([[0.3, -0.2], [1.0, 0.5]])[:n]
    P1 = np.array([[[0.5, 0.1], [0.1, 0.8]], [[0.2, -0.05], [-0.05, 0.3]]])[:n]
    Q = np.array([[[0.02, 0.01], [0.01, 0.05]], [[0.01, 0.0], [0.0, 0.2]]])[:n]
    R = np.array([0.1, 0.3])[:n]
    return x1, P1, Q, R


def _dense(y, u, x1, P1, Q, R, observed):
    """Joint Gaussian of X = [x_1..x_T] and the observed y's of one joint, by stacking."""
    T = y.shape[0]
    mean = np.zeros((T, 2))
    mean[0] = x1
    for k in range(T - 1):
        mean[k + 1] = A @ mean[k] + B * u[k]
    # X - mean = G ε, ε = [x_1 - x̂_1, w_1, ..., w_{T-1}].
    G = np.zeros((2 * T, 2 * T))
    for k in range(T):
        for i in range(k + 1):
            G[2 * k:2 * k + 2, 2 * i:2 * i + 2] = np.linalg.matrix_power(A, k - i)
    D = np.kron(np.eye(T), Q)
    D[:2, :2] = P1
    Sxx = G @ D @ G.T
    H = np.zeros((T, 2 * T))
    H[np.arange(T), 2 * np.arange(T)] = 1.0
    return mean.ravel(), Sxx, H, observed


def _condition(mean, Sxx, H, R, y, rows):
    if len(rows) == 0:
        return mean, Sxx
    Hs = H[rows]
    Syy = Hs @ Sxx @ Hs.T + R * np.eye(len(rows))
    K = Sxx @ Hs.T @ np.linalg.inv(Syy)
    return mean + K @ (y[rows] - Hs @ mean), Sxx - K @ Hs @ Sxx


@pytest.mark.parametrize("masked", [False, True])
def test_filter_and_smoother_equal_dense_conditioning(masked):
    rng = np.random.default_rng(3)
    T, n = 8, 2
    x1, P1, Q, R = _params(n)
    y = rng.normal(size=(T, n))
    u = rng.normal(size=(T, n))
    mask = np.zeros((T, n), bool)
    if masked:
        mask[2, 0] = mask[5, 1] = True
        y[6, 0] = np.nan  # non-finite is masked too
        mask[6, 0] = True
    f = kalman_filter(y, u, DT, x1, P1, Q, R, mask=mask)
    s = rts_smoother(y, u, DT, x1, P1, Q, R, mask=mask)
    for j in range(n):
        obs = np.flatnonzero(~mask[:, j])
        mean, Sxx, H, _ = _dense(y[:, j], u[:, j], x1[j], P1[j], Q[j], R[j], obs)
        yj = np.nan_to_num(y[:, j])
        for k in range(T):
            for rows, xr, Pr in ((obs[obs <= k], f.x_filt, f.P_filt),
                                 (obs[obs < k], f.x_pred, f.P_pred)):
                m, S = _condition(mean, Sxx, H, R[j], yj, rows)
                np.testing.assert_allclose(xr[k, j], m[2 * k:2 * k + 2], atol=1e-9, rtol=0)
                np.testing.assert_allclose(Pr[k, j], S[2 * k:2 * k + 2, 2 * k:2 * k + 2],
                                           atol=1e-9, rtol=0)
            if k > 0:  # eq. (19f) filtered cross covariance Cov(x_k, x_{k-1} | y_1..k)
                m, S = _condition(mean, Sxx, H, R[j], yj, obs[obs <= k])
                np.testing.assert_allclose(f.P_cross[k, j],
                                           S[2 * k:2 * k + 2, 2 * k - 2:2 * k], atol=1e-9)
        m, S = _condition(mean, Sxx, H, R[j], yj, obs)
        np.testing.assert_allclose(s.x_smooth[:, j].ravel(), m, atol=1e-9, rtol=0)
        for k in range(T):
            np.testing.assert_allclose(s.P_smooth[k, j], S[2 * k:2 * k + 2, 2 * k:2 * k + 2],
                                       atol=1e-9, rtol=0)
            if k > 0:  # eq. (20d) smoothed lag-one cross covariance
                np.testing.assert_allclose(s.P_cross_smooth[k, j],
                                           S[2 * k:2 * k + 2, 2 * k - 2:2 * k], atol=1e-9)
        # Log-likelihood from the innovations = log N(y_obs; H mean, H Sxx Hᵀ + R I).
        Hs = H[obs]
        ll = multivariate_normal(Hs @ mean, Hs @ Sxx @ Hs.T + R[j] * np.eye(len(obs))
                                 ).logpdf(yj[obs])
        assert f.loglik_per_joint[j] == pytest.approx(ll, rel=1e-11)
        assert not f.measurement_used[mask[:, j], j].any()


def test_gate_rejects_outlier_like_a_mask():
    rng = np.random.default_rng(4)
    T, n = 40, 2
    x1, P1, Q, R = _params(n)
    y = rng.normal(scale=0.3, size=(T, n))
    u = np.zeros((T, n))
    y_out = y.copy()
    y_out[20, 1] += 50.0  # ≫ sqrt(10.83 · s)
    gated = kalman_filter(y_out, u, DT, x1, P1, Q, R, gate_chi2=10.83)
    mask = np.zeros((T, n), bool)
    mask[20, 1] = True
    masked = kalman_filter(y, u, DT, x1, P1, Q, R, mask=mask)
    np.testing.assert_array_equal(gated.x_filt, masked.x_filt)
    assert not gated.measurement_used[20, 1] and gated.measurement_used.sum() == T * n - 1
    assert gated.innovation[20, 1] > 40.0  # the rejected innovation is reported


def test_missing_input_predicts_with_zero_and_inflates_along_B():
    x1, P1, Q, R = _params(1)
    y = np.full((3, 1), np.nan)
    u = np.array([[np.nan], [0.0], [0.0]])
    var = 7.0
    f = kalman_filter(y, u, DT, x1, P1, Q, R, input_missing_variance=var)
    P = P1[0]
    expected = A @ P @ A.T + Q[0] + var * np.outer(B, B)
    np.testing.assert_allclose(f.P_pred[1, 0], expected, rtol=1e-14)
    np.testing.assert_allclose(f.x_pred[1, 0], A @ x1[0], rtol=1e-14)


def test_joseph_covariance_stays_positive_definite_long_run():
    rng = np.random.default_rng(5)
    T, n, dt = 100_000, 3, 1e-3
    y = np.cumsum(rng.normal(size=(T, n)) * 1e-4, axis=0)
    y[rng.random((T, n)) < 0.05] = np.nan  # 5 % dropouts
    u = rng.normal(size=(T, n))
    # Badly scaled on purpose: R ≪ P and tiny Q make the naive (I-KC)P update lose symmetry/PD.
    f = kalman_filter(y, u, dt, np.zeros(2), np.diag([1.0, 1e4]),
                      np.diag([1e-16, 1e-12]), np.full(n, 1e-14))
    P = f.P_filt
    assert np.all(np.isfinite(P))
    np.testing.assert_array_equal(P, np.swapaxes(P, -1, -2))
    assert np.all(P[..., 0, 0] > 0)
    assert np.all(np.linalg.eigvalsh(P)[..., 0] > 0)


def test_static_initial_conditions_match_remark_1():
    rng = np.random.default_rng(6)
    dt, N = 1e-3, 400
    y = 2.0 + rng.normal(scale=1e-3, size=(N + 50, 2))
    u = rng.normal(scale=0.5, size=(N + 50, 2))
    x1, P1, Q, R = initial_conditions_from_static(y, u, dt, static_samples=N)
    vy, vu = y[:N].var(axis=0), u[:N].var(axis=0)
    b = np.array([0.5 * dt * dt, dt])
    np.testing.assert_allclose(x1[:, 0], y[:N].mean(axis=0), rtol=1e-13)
    np.testing.assert_array_equal(x1[:, 1], 0.0)
    np.testing.assert_allclose(R, vy, rtol=1e-10)
    for j in range(2):
        np.testing.assert_allclose(P1[j], np.diag([vy[j], dt * dt * vu[j]]), rtol=1e-10)
        # Q = B Bᵀ var(u), rank one: the floor lifts only the null eigenvalue.
        np.testing.assert_allclose(Q[j], np.outer(b, b) * vu[j], rtol=1e-9, atol=1e-17)
        assert np.linalg.eigvalsh(Q[j])[0] > 0


def test_bad_inputs_are_refused_with_clear_messages():
    x1, P1, Q, R = _params(2)
    y, u = np.zeros((10, 2)), np.zeros((10, 2))
    with pytest.raises(DataError, match="u .*shape"):
        kalman_filter(y, u[:9], DT, x1, P1, Q, R)
    with pytest.raises(ConfigError, match="dt must be positive"):
        kalman_filter(y, u, 0.0, x1, P1, Q, R)
    with pytest.raises(ConfigError, match=r"P1\[1\] must be positive definite"):
        kalman_filter(y, u, DT, x1, np.array([P1[0], -P1[1]]), Q, R)
    with pytest.raises(ConfigError, match=r"R\[0\] must be positive"):
        kalman_filter(y, u, DT, x1, P1, Q, [0.0, 1.0])
    with pytest.raises(DataError, match="longer than the data"):
        initial_conditions_from_static(y, u, DT, static_samples=20)


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3),
       st.floats(1e-12, 1.0))
def test_floor_spd_floors_eigenvalues_and_keeps_eigenvectors(a, b, c, floor):
    M = np.array([[a, b], [b, c]])
    out = np.array(floor_spd(a, b, c, floor))
    F = np.array([[out[0], out[1]], [out[1], out[2]]])
    w, V = np.linalg.eigh(M)
    expected = V @ np.diag(np.maximum(w, floor)) @ V.T  # independent eigendecomposition
    scale = max(1.0, np.abs(M).max())
    np.testing.assert_allclose(F, expected, atol=1e-9 * scale)
    if w[0] > floor * (1.0 + 1e-9):  # clearly above the floor (at equality rounding decides)
        np.testing.assert_array_equal(F, M)


# ---------------------------------------------------------------- adaptive Q (24a) after gaps
def test_eq24a_is_the_exact_lag_one_moment_plus_the_derived_excess():
    """kkf_batch.adapt_q_allowed's derivation, checked with independent Gaussian
    conditioning: E[w wᵀ | Y_k] from the joint prior of (x_{k-1}, w_{k-1}) given Y_{k-1}
    conditioned on y_k, plus (e²/s²)[(M+Q)CᵀC(M+Q) − QCᵀCQ] + M CᵀC M / s, equals (24a) as
    the kernel computes it (read back through (25a) with N_Q = 2)."""
    rng = np.random.default_rng(11)
    C = np.array([[1.0, 0.0]])
    for _ in range(5):
        L = rng.normal(size=(2, 2))
        P = L @ L.T + 0.1 * np.eye(2)                      # P_{k-1|k-1}
        G = rng.normal(size=(2, 2))
        Q = G @ G.T + 0.1 * np.eye(2)
        r, x, u = 0.3, rng.normal(size=2), 0.7
        y = float((A @ x + B * u)[0] + rng.normal())
        # Kalman step (19a-f) in numpy.
        M = A @ P @ A.T
        Pp = M + Q
        s = (C @ Pp @ C.T).item() + r
        K = Pp @ C.T / s
        e = y - float((A @ x + B * u)[0])
        xf = A @ x + B * u + K[:, 0] * e
        Pf = (np.eye(2) - K @ C) @ Pp
        Pc = (np.eye(2) - K @ C) @ A @ P
        # Exact E[w wᵀ | Y_k]: z = [x_{k-1}, w] ~ N([x, 0], blkdiag(P, Q)), y = H z + v.
        H = np.hstack([C @ A, C])
        S = np.block([[P, np.zeros((2, 2))], [np.zeros((2, 2)), Q]])
        gain = S @ H.T / ((H @ S @ H.T).item() + r)
        mean_w = (gain[:, 0] * e)[2:]
        cov_w = (S - gain @ H @ S)[2:, 2:]
        exact = np.outer(mean_w, mean_w) + cov_w
        excess = (e * e / s ** 2) * (Pp @ C.T @ C @ Pp - Q @ C.T @ C @ Q) + M @ C.T @ C @ M / s
        expected = exact + excess
        assert np.all(np.linalg.eigvalsh(expected) > 0)
        q = np.array([Q[0, 0], Q[0, 1], Q[1, 1]])
        adapt_step(q, r, xf[0], xf[1], Pf[0, 0], Pf[0, 1], Pf[1, 1], x[0], x[1], P[0, 0],
               P[0, 1], P[1, 1], Pc[0, 0], Pc[0, 1], Pc[1, 0], Pc[1, 1], u, y, DT, 0.5, 0.0,
               1e-300, 0.0)
        o = 2.0 * q - np.array([Q[0, 0], Q[0, 1], Q[1, 1]])
        np.testing.assert_allclose(o, [expected[0, 0], expected[0, 1], expected[1, 1]],
                                   rtol=1e-9, atol=1e-12)
        # The exact moment has mean Q over e ~ N(0, s): Q + (e²/s² - 1/s) Q Cᵀ C Q.
        np.testing.assert_allclose(exact, Q + (e * e / s ** 2 - 1 / s) * Q @ C.T @ C @ Q,
                                   rtol=1e-9, atol=1e-12)


def test_adaptive_q_skips_the_step_after_a_prediction_only_step():
    """Q (not R) stays put on the first update after a gap (y masked, or u missing before
    the previous update) and adapts again on the next one."""
    rng = np.random.default_rng(12)
    T = 30
    y = np.cumsum(rng.normal(size=T)) * 0.01
    u = rng.normal(size=T)
    y[10] = np.nan        # step 10 predicts only
    u[19] = np.nan        # step 20's prediction has no input, step 21 follows it
    x1, P1, Q, R = _params(1)
    f = kalman_filter(y, u, DT, x1[0], P1[0], Q[0], R[0], window_q=5, window_r=5)
    QR = f.noise_covariance[:, 0]      # QR[k] = what step k used, i.e. after step k-1

    def changed(k):                    # did step k change Q, R?
        return (not np.array_equal(QR[k + 1, :3], QR[k, :3]), QR[k + 1, 3] != QR[k, 3])

    assert changed(9) == (True, True)
    assert changed(10) == (False, False)   # prediction only
    assert changed(11) == (False, True)    # first update after the gap: R only
    assert changed(12) == (True, True)
    assert changed(20) == (False, False)   # missing input u_19: no (24) at all
    assert changed(21) == (False, True)    # P_{20|20} came from the inflated prediction
    assert changed(22) == (True, True)
