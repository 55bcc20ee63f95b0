"""Property-based tests (hypothesis, derandomized) of the kinematic Kalman filter invariants
over random valid models: symmetric positive definite covariances from the filter and the
RTS smoother, smoother covariance ≤ filter covariance (Loewner order), EM log-likelihood
monotone, and an independent check of the smoother against the information-form solve."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_jointest.estimators.kkf_batch import em_fit, kalman_filter, rts_smoother

PROPERTY_SETTINGS = settings(derandomize=True, max_examples=60, deadline=None)


def spd(rng, log_scale):
    """A random SPD 2×2 matrix with eigenvalues around 10**log_scale (condition ≤ 1e4)."""
    angle = rng.uniform(0.0, np.pi)
    c, s = np.cos(angle), np.sin(angle)
    V = np.array([[c, -s], [s, c]])
    eig = 10.0 ** (log_scale + rng.uniform(-2.0, 2.0, size=2))
    return V @ np.diag(eig) @ V.T


@st.composite
def models(draw):
    """dt, x1, P1, Q, R (n joints) and data y, u of T samples (y drawn from the model, with
    a few masked samples and non-finite inputs)."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(1, 3))
    T = draw(st.integers(3, 80))
    dt = 10.0 ** draw(st.floats(-4.0, -1.0))
    q_scale = draw(st.floats(-14.0, -2.0))
    r_scale = draw(st.floats(-10.0, -1.0))
    R = 10.0 ** (r_scale + rng.uniform(-1.0, 1.0, size=n))
    # A prior on the scale of the data: position to ~√R, velocity to ~√R/dt (a prior far
    # wider than that, with a tiny R, hits the cancellation of
    # test_smoother_covariance_of_an_ill_conditioned_prior_stays_psd).
    P1 = np.stack([np.diag([1.0, 1.0 / dt]) * np.sqrt(r) @ spd(rng, draw(st.floats(-2.0, 2.0)))
                   @ np.diag([1.0, 1.0 / dt]) * np.sqrt(r) for r in R])
    Q = np.stack([spd(rng, q_scale) for _ in range(n)])
    x1 = rng.normal(size=(n, 2))
    u = rng.normal(scale=10.0, size=(T, n))
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([0.5 * dt * dt, dt])
    x = x1 + np.einsum("nij,nj->ni", np.linalg.cholesky(P1), rng.normal(size=(n, 2)))
    y = np.empty((T, n))
    LQ = np.linalg.cholesky(Q)
    for k in range(T):
        y[k] = x[:, 0] + np.sqrt(R) * rng.normal(size=n)
        x = x @ A.T + np.outer(u[k], B) + np.einsum("nij,nj->ni", LQ, rng.normal(size=(n, 2)))
    if draw(st.booleans()):
        y[rng.random(size=(T, n)) < 0.2] = np.nan
        u[rng.random(size=(T, n)) < 0.05] = np.nan
    return dict(y=y, u=u, dt=dt, x1=x1, P1=P1, Q=Q, R=R)


def assert_spd(P, what):
    """Every (.., 2, 2) matrix symmetric and positive definite (up to round-off relative to
    its largest eigenvalue)."""
    np.testing.assert_array_equal(P, np.swapaxes(P, -1, -2), err_msg=what)
    eig = np.linalg.eigvalsh(P)
    assert np.all(np.isfinite(eig)), what
    assert np.all(eig[..., 0] > -1e-12 * eig[..., 1]), (what, eig[..., 0].min())
    assert np.all(eig[..., 1] > 0.0), what


@PROPERTY_SETTINGS
@given(models())
def test_filter_covariances_are_spd_and_the_update_never_adds_variance(m):
    f = kalman_filter(m["y"], m["u"], m["dt"], m["x1"], m["P1"], m["Q"], m["R"])
    assert_spd(f.P_pred, "P_pred")
    assert_spd(f.P_filt, "P_filt")
    scale = np.linalg.eigvalsh(f.P_pred)[..., 1]
    assert np.all(np.linalg.eigvalsh(f.P_pred - f.P_filt)[..., 0] >= -1e-9 * scale)
    assert np.all(np.isfinite(f.x_filt))


@PROPERTY_SETTINGS
@given(models())
def test_smoother_covariances_are_spd_and_below_the_filter_covariances(m):
    result = rts_smoother(m["y"], m["u"], m["dt"], m["x1"], m["P1"], m["Q"], m["R"])
    assert_spd(result.P_smooth, "P_smooth")
    # Loewner order: P_filt - P_smooth is positive semidefinite (more data, less variance).
    P_filt = result.filter.P_filt
    scale = np.linalg.eigvalsh(P_filt)[..., 1]
    assert np.all(np.linalg.eigvalsh(P_filt - result.P_smooth)[..., 0] >= -1e-9 * scale)
    assert np.all(np.isfinite(result.x_smooth))


@PROPERTY_SETTINGS
@given(models(), st.integers(1, 50), st.integers(1, 50))
def test_adaptive_filter_covariances_stay_spd(m, window_q, window_r):
    """eq. (24)-(25) adapt Q, R from the data; P, Q, R stay SPD for any window."""
    f = kalman_filter(m["y"], m["u"], m["dt"], m["x1"], m["P1"], m["Q"], m["R"],
                      window_q=window_q, window_r=window_r)
    assert_spd(f.P_filt, "P_filt")
    assert_spd(f.P_pred, "P_pred")
    QR = f.noise_covariance
    Qm = np.stack([np.stack([QR[..., 0], QR[..., 1]], -1),
                   np.stack([QR[..., 1], QR[..., 2]], -1)], -2)
    assert_spd(Qm, "Q adapted")
    assert np.all(QR[..., 3] > 0.0)


@PROPERTY_SETTINGS
@given(models())
def test_smoother_equals_the_batch_information_form_solve(m):
    """For one joint without masking, the RTS means are the Gaussian posterior mean of the
    whole trajectory: the solve of the stacked normal equations (independent of the code)."""
    y, u, dt = m["y"][:, :1], m["u"][:, :1], m["dt"]
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        return
    T = y.shape[0]
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([0.5 * dt * dt, dt])
    Qi, P1i, r = np.linalg.inv(m["Q"][0]), np.linalg.inv(m["P1"][0]), m["R"][0]
    H = np.zeros((2 * T, 2 * T))
    g = np.zeros(2 * T)
    H[:2, :2] += P1i
    g[:2] += P1i @ m["x1"][0]
    for k in range(T):
        H[2 * k, 2 * k] += 1.0 / r
        g[2 * k] += y[k, 0] / r
        if k + 1 < T:
            # (x_{k+1} - A x_k - B u_k)ᵀ Q⁻¹ (…): blocks of [-A, I]
            M = np.hstack([-A, np.eye(2)])
            s = slice(2 * k, 2 * k + 4)
            H[s, s] += M.T @ Qi @ M
            g[s] += M.T @ Qi @ (B * u[k, 0])
    x_ref = np.linalg.solve(H, g).reshape(T, 2)
    result = rts_smoother(y, u, dt, m["x1"][:1], m["P1"][:1], m["Q"][:1], m["R"][:1])
    scale = np.abs(x_ref).max(axis=0) + 1e-12
    err = np.abs(result.x_smooth[:, 0] - x_ref).max(axis=0) / scale
    cond = np.linalg.cond(H)
    assert np.all(err < 1e-12 * cond + 1e-9), (err, cond)


@settings(derandomize=True, max_examples=25, deadline=None)
@given(models(), st.booleans())
def test_em_log_likelihood_is_monotone(m, diagonal_q):
    fit = em_fit(m["y"], m["u"], m["dt"], x1=m["x1"], P1=m["P1"], Q=m["Q"], R=m["R"],
                 max_iterations=15, tolerance=-1.0, diagonal_q=diagonal_q)
    assert fit.status != "likelihood_decreased", fit.loglik
    ll = fit.loglik
    assert np.all(np.diff(ll) >= -1e-9 * np.abs(ll[1:]))
    assert_spd(fit.Q, "Q")
    assert_spd(fit.P1, "P1")
    assert np.all(fit.R > 0)


def test_smoother_covariance_of_an_ill_conditioned_prior_stays_psd():
    """The shrunk counterexample hypothesis found (wide prior, R ~ 1e-9): the smoothed P_0
    against a 50-digit mpmath evaluation of the same recursion."""
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 50
    y = np.array([[-3.6970528], [-4.26765917], [-4.71774198]])
    u = np.array([[10.42513369], [13.66463471], [3.5151007]])
    dt, x1 = 0.1, np.array([[-0.54425898, -0.31630016]])
    P1 = np.array([[[1.79817578e+01, -1.39236853e+00], [-1.39236853e+00, 4.47012692e+01]]])
    Q = np.array([[[1.75884899e-09, -3.63610652e-10], [-3.63610652e-10, 7.62394145e-11]]])
    R = np.array([1.16726953e-09])
    result = rts_smoother(y, u, dt, x1, P1, Q, R)
    A, C = mp.matrix([[1, dt], [0, 1]]), mp.matrix([[1, 0]])
    P, Qm, PF, PP = mp.matrix(P1[0].tolist()), mp.matrix(Q[0].tolist()), [], []
    for k in range(3):
        if k:
            P = A * P * A.T + Qm
        PP.append(P)
        K = P * C.T / ((C * P * C.T)[0] + R[0])
        P = (mp.eye(2) - K * C) * P
        PF.append(P)
    PS = PF[-1]
    for k in (1, 0):
        L = PF[k] * A.T * mp.inverse(PP[k + 1])
        PS = PF[k] + L * (PS - PP[k + 1]) * L.T
    ref = np.array(PS.tolist(), dtype=float)
    np.testing.assert_allclose(result.P_smooth[0, 0], ref, rtol=1e-6, atol=1e-18)
