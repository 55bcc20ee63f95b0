"""Baseline estimates over logged data, for the evaluation (Chen & Tomizuka 2014, §V).

``Motor``: what a user without load-side sensing does: take the load side as the motor side
divided by the gear ratio, q_l ≈ N⁻¹ q_m, and differentiate the encoder signal. Velocity and
acceleration use the three-point central differences on the (possibly non-uniform) time grid,

    v_k = [h₋² (y_k+1 − y_k) + h₊² (y_k − y_k−1)] / (h₋ h₊ (h₋ + h₊))
    a_k = 2 [h₋ (y_k+1 − y_k) − h₊ (y_k − y_k−1)] / (h₋ h₊ (h₋ + h₊))

(h₋ = t_k − t_k−1, h₊ = t_k+1 − t_k; on a uniform grid (y_k+1 − y_k−1)/2h and
(y_k+1 − 2y_k + y_k−1)/h²), and the same second-order three-point formulas one-sided at the two
end samples. All are exact for quadratics. Central differences are non-causal by one sample,
which a user post-processing a log can afford; they amplify encoder quantization by 1/(2h) for
v and 4/h² for a (e.g. 6.3e-6 rad / N → ±3 rad/s² at 1 kHz for N = 120).

``InvKine``: the IDK stage outputs alone, q̂_l°, q̂̇_l° (MotorSideRoughEstimator) and q̂̈_l
(InverseDifferentialKinematics), logged as they are: nothing is computed, see
:func:`invkine_baseline`.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from drake_jointest.validation import DataError


@dc.dataclass(frozen=True)
class BaselineEstimate:
    """Load-side position, velocity, acceleration, each of shape (T, n)."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray


def _check_signal(name: str, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] != t.shape[0]:
        raise DataError(f"{name} must have shape (T, n) with T = {t.shape[0]} samples, "
                        f"got {y.shape}")
    bad = np.argwhere(~np.isfinite(y))
    if bad.size:
        k, j = (int(i) for i in bad[0])
        raise DataError(f"{name}[{k}, {j}] (sample {k}, joint {j}) is not finite: {y[k, j]!r}")
    return y


def _check_time(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.shape[0] < 3:
        raise DataError(f"t must be a 1-D array of at least 3 samples, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise DataError(f"t[{int(np.flatnonzero(~np.isfinite(t))[0])}] is not finite")
    steps = np.diff(t)
    if (steps <= 0.0).any():
        k = int(np.flatnonzero(steps <= 0.0)[0]) + 1
        raise DataError(f"t must be strictly increasing: t[{k}] = {t[k]!r} after "
                        f"t[{k - 1}] = {t[k - 1]!r}")
    return t


def central_derivatives(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First and second derivatives of ``y`` (T, n) on the grid ``t`` (T,) by the three-point
    formulas of the module docstring (one-sided at the ends). Exact for quadratics."""
    # Each stencil uses samples (k-1, k, k+1) = (i0, i1, i2) and evaluates at t[k_eval].
    T = t.shape[0]
    centre = np.clip(np.arange(T), 1, T - 2)
    t0, t1, t2 = t[centre - 1][:, None], t[centre][:, None], t[centre + 1][:, None]
    y0, y1, y2 = y[centre - 1], y[centre], y[centre + 1]
    # Derivative of the Lagrange interpolant through the three points, at s = t[k].
    s = t[:, None]
    d0 = (2 * s - t1 - t2) / ((t0 - t1) * (t0 - t2))
    d1 = (2 * s - t0 - t2) / ((t1 - t0) * (t1 - t2))
    d2 = (2 * s - t0 - t1) / ((t2 - t0) * (t2 - t1))
    v = d0 * y0 + d1 * y1 + d2 * y2
    a = 2 * (y0 / ((t0 - t1) * (t0 - t2)) + y1 / ((t1 - t0) * (t1 - t2))
             + y2 / ((t2 - t0) * (t2 - t1)))
    return v, a


def motor_baseline(*, t: np.ndarray, motor_position: np.ndarray,
                   gear_ratio: np.ndarray) -> BaselineEstimate:
    """The ``Motor`` baseline: q_l = N⁻¹ q_m, v and a by central differences of the encoder.

    ``motor_position`` (T, n) at the motor, ``gear_ratio`` (n,). Raises DataError naming the
    channel and sample for non-finite data, a bad time grid or mismatched shapes.
    """
    t = _check_time(t)
    q_m = _check_signal("motor_position", t, motor_position)
    N = np.asarray(gear_ratio, dtype=float).reshape(-1)
    if N.shape[0] != q_m.shape[1] or not (np.isfinite(N).all() and (N > 0).all()):
        raise DataError(f"gear_ratio must hold {q_m.shape[1]} positive finite values, "
                        f"got {N.tolist()}")
    q = q_m / N
    v, a = central_derivatives(t, q)
    return BaselineEstimate(q=q, v=v, a=a)


def invkine_baseline(*, t: np.ndarray, q_rough: np.ndarray, v_rough: np.ndarray,
                     a_estimate: np.ndarray) -> BaselineEstimate:
    """The ``InvKine`` baseline: the logged stage outputs q̂_l°, q̂̇_l°, q̂̈_l, validated and
    returned unchanged."""
    t = _check_time(t)
    q = _check_signal("q_rough", t, q_rough)
    v = _check_signal("v_rough", t, v_rough)
    a = _check_signal("a_estimate", t, a_estimate)
    if not (q.shape == v.shape == a.shape):
        raise DataError(f"q_rough, v_rough, a_estimate must have one shape, got {q.shape}, "
                        f"{v.shape}, {a.shape}")
    return BaselineEstimate(q=q, v=v, a=a)
