"""Unscented transform (Julier & Uhlmann 1997; Wan & van der Merwe 2000) and the study of §5
of Wang, Chen & Tomizuka (2013): how well the first-order linearisation (FOL) and the UT carry
X ~ N(x_hat, Lambda_xx) through the accelerometer model h (eq. 20-25)."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from drake_jointest.kinematics.recursion import (
    measurement,
    measurement_batch,
    measurement_jacobian,
)

#: The operating point of §5.1 ("from the real data").
PAPER_POINT = dict(w=[0.0, 1.2498, 0.0], a=[0.0, -0.2279, 0.0], p=[-6.6696, 0.0, -7.2059],
                   d=[-0.029, 0.003, 0.051])
#: The four prior means of §5.2 (Fig. 10-13), [theta, theta_dot, theta_ddot].
PAPER_CASES = ([0.0, 0.0, 0.0], [math.pi / 2, 0.0, 0.0], [0.0, 0.5, 0.0],
               [math.pi / 2, 0.3, 0.3])


def unscented_weights(alpha: float, beta: float, kappa: float, dim: int = 3):
    """Sigma-point weights (Wm, Wc) and spread gamma = sqrt(dim + lambda) for 2 dim + 1
    points ordered [mean, +columns of chol(P), -columns]."""
    lam = alpha ** 2 * (dim + kappa) - dim
    Wm = np.full(2 * dim + 1, 0.5 / (dim + lam))
    Wc = Wm.copy()
    Wm[0] = lam / (dim + lam)
    Wc[0] = Wm[0] + 1.0 - alpha ** 2 + beta
    return Wm, Wc, math.sqrt(dim + lam)


def unscented_transform(f: Callable[[np.ndarray], np.ndarray], mean, cov, *, alpha: float = 1.0,
                        beta: float = 2.0, kappa: float = 0.0):
    """(y_mean, Lambda_yy, Lambda_xy) of y = f(x), x ~ N(mean, cov); f maps (M, dim) rows."""
    mean = np.asarray(mean, dtype=float)
    Wm, Wc, gamma = unscented_weights(alpha, beta, kappa, mean.size)
    L = np.linalg.cholesky(np.asarray(cov, dtype=float))
    E = np.vstack([np.zeros(mean.size), gamma * L.T, -gamma * L.T])
    Y = f(mean + E)
    y = Wm @ Y
    dY = Y - y
    return y, (Wc[:, None] * dY).T @ dY, (Wc[:, None] * E).T @ dY


def ut_study(*, seed: int, num_samples: int = 10_000, x_hat=(0.0, 0.0, 0.0), variance: float = 1e-3,
             alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0, **point) -> dict:
    """§5.1-5.2 at one prior mean: samples of X ~ N(x_hat, variance I) through h, the sample
    mean/covariance (eq. 21-22), the FOL (eq. 23) and UT approximations, and the conditional
    mean residuals X|y_i - x_i (eq. 25) of both. ``point`` overrides PAPER_POINT (w, a, p, d).
    Returns arrays in a dict (X, Y, and per method "mean", "cov", "cross", "residuals")."""
    pt = {k: np.asarray(v, dtype=float) for k, v in {**PAPER_POINT, **point}.items()}
    x_hat = np.asarray(x_hat, dtype=float)
    cov = variance * np.eye(3)
    rng = np.random.default_rng(seed)
    X = x_hat + rng.normal(size=(num_samples, 3)) * math.sqrt(variance)
    h = lambda rows: measurement_batch(pt["w"], pt["a"], pt["p"], np.ascontiguousarray(rows),
                                       pt["d"])
    Y = h(X)
    H = measurement_jacobian(pt["w"], pt["a"], pt["p"], *x_hat, pt["d"])
    out = {"X": X, "Y": Y,
           "sample": {"mean": Y.mean(axis=0), "cov": np.cov(Y.T, ddof=1)},            # (21-22)
           "FOL": {"mean": measurement(pt["w"], pt["a"], pt["p"], *x_hat, pt["d"]),  # (23)
                   "cov": H @ cov @ H.T, "cross": cov @ H.T}}
    y, Pyy, Pxy = unscented_transform(h, x_hat, cov, alpha=alpha, beta=beta, kappa=kappa)
    out["UT"] = {"mean": y, "cov": Pyy, "cross": Pxy}
    for name in ("FOL", "UT"):
        m = out[name]
        gain = np.linalg.solve(m["cov"], m["cross"].T).T        # Lambda_xy Lambda_yy^-1
        m["residuals"] = x_hat + (Y - m["mean"]) @ gain.T - X   # eq. (25) minus the truth
    return out
