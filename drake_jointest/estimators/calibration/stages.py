"""Closed-form stages of the accelerometer calibration (the starting point of the batch fit).

* :func:`static_window` — the static start of the log (Remark 1 of Chen & Tomizuka 2014: the
  data start at rest), from the encoders alone.
* :func:`fractional_delay` — the delay of one signal behind another: the peak of their
  cross-correlation, refined below one sample by a parabola through the peak and its
  neighbours.
* :func:`wahba_rotation` — the rotation R_SF that best maps predicted vectors (in F) onto the
  measured ones (in S), with the constant bias removed first (Kabsch/Wahba by SVD). At a single
  rest posture only the gravity direction is seen: two of the three rotation angles, and those
  two are indistinguishable from a bias (the caller flags that); the motion supplies the rest.
* :func:`shift_signal` — a sampled signal read ``delay`` later (cubic spline), so a delayed
  reading can be compared with an undelayed prediction at a fractional delay.
"""

import numpy as np

from drake_jointest.validation import DataError


def static_window(*, motor_position: np.ndarray, gear_ratio: np.ndarray,
                  max_link_motion_rad: float = 1e-3) -> int:
    """Number of samples from the start during which no joint has moved more than
    ``max_link_motion_rad`` at the link from its first sample (well above the settling of
    the sag under gravity, well below the motion of a path)."""
    q = np.asarray(motor_position, float) / np.asarray(gear_ratio, float)
    moved = np.abs(q - q[0]).max(axis=1) > max_link_motion_rad
    return int(np.argmax(moved)) if moved.any() else q.shape[0]


def fractional_delay(*, reference: np.ndarray, delayed: np.ndarray, sample_period: float,
                     max_lag: int) -> float:
    """Delay [s] (positive: ``delayed`` lags ``reference``) maximising the cross-correlation
    of the two (T,) or (T, m) signals (means removed, summed over columns) over integer lags
    |k| <= ``max_lag``, refined by a parabola through the peak."""
    x = np.asarray(reference, float)
    y = np.asarray(delayed, float)
    x = (x - x.mean(axis=0)).reshape(x.shape[0], -1)
    y = (y - y.mean(axis=0)).reshape(y.shape[0], -1)
    T = x.shape[0]
    if T <= 2 * max_lag + 2:
        raise DataError(f"a delay search over ±{max_lag} samples needs more than "
                        f"{2 * max_lag + 2} samples, got {T}")
    lags = np.arange(-max_lag, max_lag + 1)
    core = slice(max_lag, T - max_lag)
    c = np.array([np.sum(x[core] * y[max_lag + k:T - max_lag + k]) for k in lags])
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < len(c) - 1:
        denom = c[i - 1] - 2.0 * c[i] + c[i + 1]
        if denom < 0.0:
            frac = 0.5 * (c[i - 1] - c[i + 1]) / denom
    return float((lags[i] + frac) * sample_period)


def wahba_rotation(*, predicted_F: np.ndarray, measured_S: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(R_SF, bias, singular values) minimising Σ‖m_k − R_SF p_k − b‖² over rotations R_SF and
    a constant b, for (T, 3) predicted p (in F) and measured m (in S). The singular values of
    the centred cross-covariance say how many directions the data span (a rank below 2 leaves
    the rotation undetermined about the one direction seen)."""
    P = np.asarray(predicted_F, float)
    M = np.asarray(measured_S, float)
    Pc, Mc = P - P.mean(axis=0), M - M.mean(axis=0)
    B = Mc.T @ Pc                               # Σ m p^T
    U, sv, Vt = np.linalg.svd(B)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])   # a proper rotation
    R_SF = U @ D @ Vt
    b = M.mean(axis=0) - R_SF @ P.mean(axis=0)
    return R_SF, b, sv


def shift_signal(*, t: np.ndarray, x: np.ndarray, delay: float,
                 derivative: bool = False) -> np.ndarray:
    """x(t + delay) (or its time derivative) by a cubic spline through the samples (T,) or
    (T, m); the ends hold the first/last value (no extrapolation)."""
    # Imported here: scipy.interpolate (with the scipy.optimize it loads) is ~0.7 s of CPU,
    # and every estimate imports this module (calibration.correction) but only a calibrated
    # delay calls it.
    from scipy.interpolate import CubicSpline

    t = np.asarray(t, float)
    spline = CubicSpline(t, np.asarray(x, float), axis=0)
    ts = np.clip(t + delay, t[0], t[-1])
    return spline(ts, 1) if derivative else spline(ts)
