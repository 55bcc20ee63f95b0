"""KKF-Offline (Chen & Tomizuka 2014 §V-B 1): the acausal path on a whole sensor log.

30 Hz zero-phase pre-filter on f_a and q̂_l°, the IDK (eq. 12-16) on the filtered signals
through its LeafSystem, then the RTS smoother inside EM (eq. 19-23,
:func:`drake_jointest.estimators.kkf_batch.em_fit`). The rough estimate q̂_l° comes from the
causal stages run without their online pre-filter (the caller passes it in).
"""

from __future__ import annotations

import dataclasses as dc
import warnings

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.estimators.idk import AddInverseDifferentialKinematics
from drake_jointest.estimators.kkf_batch import EmResult, em_fit
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.estimators.prefilter import zero_phase_lowpass
from drake_jointest.logs.format import Log
from drake_jointest.logs.playback import AddLogPlayback, SampleGrid
from drake_jointest.validation import DataError


@dc.dataclass
class OfflineResult:
    """What the KKF-Offline path computed (kept for diagnostics and figures)."""

    y: np.ndarray           # (T, n) zero-phase filtered q̂_l°
    u: np.ndarray           # (T, n) q̂̈_l from the IDK on the filtered signals
    em: EmResult            # without the smoothed covariances (P_smooth None)


def run_idk_on_arrays(*, t: np.ndarray, q_rough: np.ndarray, v_rough: np.ndarray,
                      ee_accel: np.ndarray, config: EstimatorConfig) -> np.ndarray:
    """The IDK stage (eq. 12-16) on already aligned arrays, through its LeafSystem.

    All three inputs are sample-aligned, so no alignment delay is needed; the output row
    k + 1 of the stage's log is the estimate for sample k.
    """
    channels = {"q_rough": q_rough, "v_rough": v_rough, "ee_accel": ee_accel}
    log = Log(t=np.asarray(t, float), channels=channels, meta={})
    h = float(log.sample_period)
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=log, period=h, name="offline_playback")
    idk = AddInverseDifferentialKinematics(builder, config=config.idk, time_step=h,
                                           model=config.model,
                                           name="offline_idk")
    for name in channels:
        builder.Connect(playback.GetOutputPort(name), idk.GetInputPort(name))
    sink = LogVectorOutput(idk.GetOutputPort("a_estimate"), builder, publish_period=h)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    T = log.t.shape[0]
    # The sink at its final size up front: a growing VectorLog doubles its storage (and
    # copies every sample at each doubling), 3x the samples at the worst moment.
    sink.FindMutableLog(simulator.get_mutable_context()).Reserve(T + 2)
    simulator.AdvanceTo(T * h + 1e-9 * h)
    a = sink.FindLog(simulator.get_context()).data().T[1:T + 1].copy()
    # pydrake keeps a diagram that holds Python systems until the process ends: free the
    # playback's samples and the sink's log by hand.
    playback.release()
    sink.FindMutableLog(simulator.get_mutable_context()).Clear()
    return a


def interpolate_missing(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(``x`` with non-finite rows linearly interpolated from their finite neighbours, the
    mask of those rows): a zero-phase filter needs every sample."""
    x = np.array(x, dtype=float)
    missing = ~np.isfinite(x).all(axis=1)
    if missing.all():
        raise DataError("a channel has no finite sample")
    if missing.any():
        k = np.arange(x.shape[0])
        for j in range(x.shape[1]):
            x[missing, j] = np.interp(k[missing], k[~missing], x[~missing, j])
    return x, missing


def kkf_offline(log: Log, config: EstimatorConfig, *, q_rough: np.ndarray,
                rough_valid: np.ndarray | None = None,
                grid: SampleGrid | None = None) -> OfflineResult:
    """KKF-Offline (§V-B 1): zero-phase pre-filter, IDK, then EM + RTS smoother.

    Missing samples (non-finite accelerometer rows, rough estimates the causal stage held)
    are interpolated for the filter only: the EM masks those measurements and treats those
    inputs as missing (prediction with inflated covariance). ``grid``: the tick grid the
    causal stages ran on (the nominal period of a jittered log); default the median period.
    """
    h = float(log.sample_period) if grid is None else float(grid.period)
    rate = 1.0 / h
    f = config.offline_prefilter

    def prefilter(x: np.ndarray) -> np.ndarray:
        if f.cutoff_hz <= 0.0:
            return np.asarray(x, float).copy()
        return zero_phase_lowpass(x, cutoff_hz=f.cutoff_hz, sample_rate_hz=rate,
                                  order=f.order)

    y_missing = (np.zeros(q_rough.shape[0], bool) if rough_valid is None
                 else np.asarray(rough_valid).reshape(-1) < 0.5)
    q_rough = np.array(q_rough, dtype=float)
    q_rough[y_missing] = np.nan
    y = prefilter(interpolate_missing(q_rough)[0])
    accel_filled, accel_missing = interpolate_missing(log.channel("ee_accel"))
    accel = prefilter(accel_filled)
    # Euler differentiation of q̂_l° (§II-A), started at rest (Remark 1).
    v = np.vstack([np.zeros((1, y.shape[1])), np.diff(y, axis=0) / h])
    # On the nominal grid: the samples are equally spaced for the filter and the KKF model.
    u = run_idk_on_arrays(t=log.t[0] + h * np.arange(log.t.shape[0]), q_rough=y, v_rough=v,
                          ee_accel=accel, config=config)
    del q_rough, accel_filled, accel, v  # EM's work arrays are the peak of `estimate`
    u_em = u
    if accel_missing.any():
        u_em = u.copy()
        u_em[accel_missing] = np.nan  # a missing input: em_fit predicts with inflated covariance
    static_samples = max(10, int(round(config.kkf.static_duration_s / h)))
    mask = np.repeat(y_missing[:, None], y.shape[1], axis=1) if y_missing.any() else None
    result = em_fit(y, u_em, h, mask=mask, max_iterations=config.em.max_iterations,
                    tolerance=config.em.tolerance, diagonal_q=config.em.diagonal_q,
                    static_samples=min(static_samples, y.shape[0]), smoothed_covariance=False)
    if result.status in ("non_finite", "likelihood_decreased"):
        # em_fit returns the last good iterate; say so rather than hide it.
        warnings.warn(f"KKF-Offline EM stopped early ({result.status}) after "
                      f"{result.iterations} iterations; the last good iterate is used")
    return OfflineResult(y=y, u=u, em=result)
