"""Issue #15 part 2: where the online prefilter acts (``online_prefilter.mode``).

The deflection mode is checked against an independent computation: the estimator's unfiltered
path on a log whose channels were filtered beforehand by ``scipy.signal.sosfilt`` gives δ̂_f,
and the deflection mode must publish N⁻¹q_m − δ̂_f (the paper mode that run's q̂_l° itself).
"""

import dataclasses as dc

import numpy as np
import pytest
from scipy import signal

from drake_jointest.config import load_config
from drake_jointest.estimators.load_side import EstimatorConfig, PrefilterConfig
from drake_jointest.logs.format import Log
from drake_jointest.station.estimation_diagram import (
    configure_for_log,
    estimate_from_log,
)
from drake_jointest.validation import ConfigError

FILTERED = ("motor_position", "motor_torque", "ee_accel")
SAMPLES = 1500  # the 0.5 s static start and 1 s of motion


def _head(log: Log, k: int = SAMPLES) -> Log:
    return Log(t=log.t[:k].copy(), channels={c: v[:k].copy() for c, v in log.channels.items()},
               meta=log.meta)


def _prefiltered(log: Log, cutoff_hz: float = 100.0) -> Log:
    """The sensor channels through the causal Butterworth, started in steady state at the
    first sample (what the estimator's filter does), by scipy alone."""
    sos = signal.butter(2, cutoff_hz, fs=1.0 / log.sample_period, output="sos")
    channels = dict(log.channels)
    for name in FILTERED:
        x = log.channels[name]
        zi = signal.sosfilt_zi(sos)[:, :, None] * x[0][None, None, :]
        channels[name] = signal.sosfilt(sos, x, axis=0, zi=zi)[0]
    return Log(t=log.t, channels=channels, meta=log.meta)


def _config(mode: str) -> EstimatorConfig:
    return EstimatorConfig(online_prefilter=PrefilterConfig(mode=mode))


@pytest.fixture(scope="module")
def short_log(square_path_log):
    return _head(square_path_log)


@pytest.fixture(scope="module")
def reference(short_log):
    """The unfiltered path on the scipy-filtered log: q̂_l° = N⁻¹q_m,f − δ̂_f."""
    return estimate_from_log(_prefiltered(short_log), EstimatorConfig(), prefilter=False).outputs


def test_paper_mode_is_the_rough_estimate_of_the_filtered_signals(short_log, reference):
    out = estimate_from_log(short_log, _config("paper"), prefilter=True).outputs
    np.testing.assert_allclose(out["q_rough"], reference["q_rough"], rtol=0, atol=1e-12)


def test_deflection_mode_puts_the_unfiltered_encoder_back(short_log, reference):
    config, _ = configure_for_log(EstimatorConfig(), short_log)
    inv_N = 1.0 / np.asarray(config.nominal_drives().gear_ratio, float)
    q_m, q_mf = (log.channels["motor_position"] for log in (short_log,
                                                            _prefiltered(short_log)))
    delta_f = inv_N * q_mf - reference["q_rough"]
    expected = inv_N * q_m - delta_f
    out = estimate_from_log(short_log, _config("deflection"), prefilter=True).outputs
    np.testing.assert_allclose(out["q_rough"], expected, rtol=0, atol=1e-12)
    # q̂̇_l° is the Euler difference of the published q̂_l° (eq. 3), the first sample at rest.
    v = np.diff(out["q_rough"], axis=0) / short_log.sample_period
    np.testing.assert_allclose(out["v_rough"][1:], v, rtol=0, atol=1e-6)
    # The moving robot makes the two modes differ by the filter's lag of N⁻¹q_m.
    paper = estimate_from_log(short_log, _config("paper"), prefilter=True).outputs
    assert np.abs(out["q_rough"] - paper["q_rough"]).max() > 1e-5


@pytest.mark.parametrize("mode", ["deflection", "paper"])
def test_causal_and_one_sample_after_its_sensor_sample(short_log, mode):
    """A change of sensor sample k changes row k of every estimate (published at tick k+1,
    the estimator's latency of one sample) and no row before it."""
    k = 1000
    base = estimate_from_log(short_log, _config(mode), prefilter=True).outputs
    bumped = _head(short_log)
    bumped.channels["motor_position"][k:] += 1e-3
    bumped.channels["ee_accel"][k:] += 0.5
    out = estimate_from_log(bumped, _config(mode), prefilter=True).outputs
    for name in ("q_rough", "q_estimate", "v_estimate", "a_estimate"):
        np.testing.assert_array_equal(out[name][:k], base[name][:k], err_msg=name)
        assert np.abs(out[name][k] - base[name][k]).max() > 0.0, name


def test_yaml_keys_stay_backward_compatible():
    old = load_config(EstimatorConfig, data="online_prefilter:\n  cutoff_hz: 100.0\n"
                                            "  order: 2\n")
    assert old.online_prefilter.mode == "deflection"
    paper = load_config(EstimatorConfig, data="online_prefilter: {mode: paper}\n")
    assert paper.online_prefilter.mode == "paper" and paper.online_prefilter.cutoff_hz == 100.0
    with pytest.raises(ConfigError, match=r"online_prefilter\.mode.*'literal'"):
        dc.replace(EstimatorConfig(), online_prefilter=PrefilterConfig(mode="literal")
                   ).validate("estimator")
