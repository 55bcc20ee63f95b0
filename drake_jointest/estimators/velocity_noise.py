"""The motor encoder's velocity as a measurement of the link's, shared by the KKF bank and the
IMU-encoder fusion.

N⁻¹q̇_m differs from q̇_l by the deflection rate δ̇ alone: a few 1e-2 rad/s while the arm
rings after a move, nothing while it rests. So its noise is not a constant: each filter tracks
the deflection rate's variance s as it runs, from a residual of the encoder velocity against a
velocity that does not contain it, less that velocity's own variance
(:func:`track_velocity_noise`). s rises fast (``attack``: the first swing of a move is not
fused with the calm before it) and falls slowly (``window``); the measurement noise is
scale² max(s, floor²), the scale standing for the correlation of a rate that rings at the
modes, which a white model ignores. The KKF also gates it (:func:`kkf_velocity_step`: an
encoder glitch's spike is neither taken nor tracked); the fusion's tracker runs only on IMU
samples, against the gyro, and has no gate (an encoder glitch was not measured there).
"""

import numpy as np

from drake_jointest.jit import kernel
from drake_jointest.validation import ConfigError, require_number, require_positive

#: The settings of the rule, as both filters' configs name them.
VELOCITY_NOISE_FIELDS = ("velocity_noise_scale", "velocity_noise_window_s",
                         "velocity_noise_attack_s", "velocity_noise_floor")


def validate_velocity_noise(config, prefix: str) -> None:
    """Refuses a config whose :data:`VELOCITY_NOISE_FIELDS` are not positive numbers or whose
    ``use_motor_velocity`` is not a bool, naming the field (``prefix``: the config's, with its
    trailing dot, or "")."""
    for name in VELOCITY_NOISE_FIELDS:
        require_number(f"{prefix}{name}", getattr(config, name))
        require_positive(f"{prefix}{name}", getattr(config, name))
    if not isinstance(config.use_motor_velocity, bool):
        raise ConfigError(f"{prefix}use_motor_velocity must be true or false, got "
                          f"{config.use_motor_velocity!r}")


def encoder_velocity(*, t: np.ndarray, motor_position: np.ndarray,
                     gear_ratio: np.ndarray) -> np.ndarray:
    """N⁻¹q_m's backward difference (T, n) over the log's ticks ``t`` (causal: tick k uses
    ticks k-1 and k; NaN on the first tick and next to a missing sample). ``motor_position``
    (T, n) at the motor, ``gear_ratio`` (n,)."""
    q = np.asarray(motor_position, dtype=float) / np.asarray(gear_ratio, dtype=float)
    v = np.full(q.shape, np.nan)
    v[1:] = np.diff(q, axis=0) / np.diff(np.asarray(t, dtype=float))[:, None]
    return v


def velocity_noise_weights(*, rate_hz, window_s: float, attack_s: float, scale: float,
                           floor: float, gate: float = 0.0) -> np.ndarray:
    """[fall, rise, scale², floor², gate] of :func:`track_velocity_noise` and
    :func:`kkf_velocity_step` for residuals at ``rate_hz`` (a number or one per joint; shape
    (5,) or (n, 5)): the running variance moves 1 / (samples in the window) of the way per
    sample."""
    rate = np.asarray(rate_hz, dtype=float)
    return np.stack(np.broadcast_arrays(np.minimum(1.0, 1.0 / (rate * window_s)),
                                        np.minimum(1.0, 1.0 / (rate * attack_s)),
                                        scale ** 2, floor ** 2, gate), axis=-1).astype(float)


@kernel
def track_velocity_noise(sv, residual, var, vpar):
    """The deflection rate's running variance ``sv`` (a one-element view) after one residual
    (the encoder velocity less a velocity without it) whose own variance is ``var``; ``vpar``
    of :func:`velocity_noise_weights`."""
    e2 = residual * residual - var
    lam = vpar[1] if e2 > sv[0] else vpar[0]
    sv[0] += lam * (e2 - sv[0])


@kernel
def velocity_noise_variance(sv, vpar):
    """The measurement's noise variance scale² max(s, floor²) for the tracked variance s."""
    return vpar[2] * max(sv, vpar[3])


@kernel
def kkf_velocity_step(xq, xv, p11, p12, p22, z, sv, vpar):
    """The KKF's second measurement, after the y update of the same tick: z = N⁻¹q̇_m of q̇_l
    (H = [0, 1]), its noise tracked from the innovation z − q̂̇_l, whose own variance is P22.
    ``vpar`` = [fall, rise, scale², floor², gate]: an innovation with e²/S above ``gate``
    (S with the noise before this sample; gate 0 = off) is no measurement, and the tracker
    skips it too: an encoder glitch's velocity spike would otherwise hold the noise up, and
    the filter off the encoder, for seconds after it (fault suite: the velocity error 0.1-0.6
    s after a 5 ms glitch 1.15x the clean run's with the spike tracked, 1.02x skipped; a
    rejected sample leaves the filter as it is without the encoder). Returns the posterior
    (xq, xv, p11, p12, p22); ``sv`` is updated in place."""
    e = z - xv
    gate = vpar[4]
    s0 = p22 + velocity_noise_variance(sv[0], vpar)
    if gate > 0.0 and e * e > gate * s0:
        return xq, xv, p11, p12, p22
    track_velocity_noise(sv, e, p22, vpar)
    r = velocity_noise_variance(sv[0], vpar)
    s = p22 + r
    ka, kb = p12 / s, p22 / s
    # Joseph form (I − KH) P (I − KH)ᵀ + K r Kᵀ, I − KH = [[1, −ka], [0, 1 − kb]] (PSD for
    # any gain, as update_step's).
    b = 1.0 - kb
    f11 = p11 - 2.0 * ka * p12 + ka * ka * s
    f12 = b * (p12 - ka * p22) + ka * kb * r
    f22 = b * b * p22 + kb * kb * r
    return xq + ka * e, xv + kb * e, f11, f12, f22


__all__ = ["VELOCITY_NOISE_FIELDS", "encoder_velocity", "kkf_velocity_step",
           "track_velocity_noise", "validate_velocity_noise", "velocity_noise_variance",
           "velocity_noise_weights"]
