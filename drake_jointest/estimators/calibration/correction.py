"""Applying an accelerometer calibration to a log's reading before the estimator runs.

The estimator's stages read ``ee_accel`` as the specific force at S. A calibrated reading is
f = (f_raw − b) / s per axis (``IdkConfig.accel_bias``, ``accel_scale``), and a reading that
lags the encoders by d is read d later (``IdkConfig.accel_delay_s``, a cubic spline through the
samples). Reading ahead is acausal: it serves the offline path (KKF-Offline); the online
estimator gets bias and scale only.
"""

import dataclasses as dc

import numpy as np

from drake_jointest.estimators.calibration.stages import shift_signal
from drake_jointest.estimators.idk import IdkConfig
from drake_jointest.logs.format import Log


def has_accel_correction(idk: IdkConfig, *, delay: bool) -> bool:
    """Whether ``idk`` changes the reading (with its delay when ``delay``)."""
    return (any(b != 0.0 for b in idk.accel_bias) or any(s != 1.0 for s in idk.accel_scale)
            or (delay and idk.accel_delay_s != 0.0))


def corrected_accel_log(log: Log, idk: IdkConfig, *, delay: bool) -> Log:
    """``log`` with ``ee_accel`` calibrated by ``idk`` (module doc); the same object when
    there is nothing to correct. Non-finite rows stay non-finite."""
    if not has_accel_correction(idk, delay=delay):
        return log
    f = (np.asarray(log.channel("ee_accel"), float) - np.asarray(idk.accel_bias, float)) \
        / np.asarray(idk.accel_scale, float)
    if delay and idk.accel_delay_s != 0.0:
        missing = ~np.isfinite(f).all(axis=1)
        if missing.any():  # the spline needs every sample: bridge the gaps, then restore them
            k = np.arange(f.shape[0])
            for j in range(3):
                f[missing, j] = np.interp(k[missing], k[~missing], f[~missing, j])
        f = shift_signal(t=log.t, x=f, delay=idk.accel_delay_s)
        f[missing] = np.nan
    channels = dict(log.channels)
    channels["ee_accel"] = f
    return dc.replace(log, channels=channels)
