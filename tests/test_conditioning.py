"""Butterworth conditioning (§V-B): -3 dB at the cut-off, zero phase, causal = sosfilt."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial
from scipy import signal

from drake_jointest.estimators.prefilter import (
    AddDiscreteLowPassFilter,
    butterworth_sos,
    zero_phase_lowpass,
)
from drake_jointest.validation import ConfigError, DataError

FS = 1000.0


def _run_filter(x, *, cutoff_hz, order, initial_value=None):
    """Samples x (T, m) through a ZOH source into the filter; returns y after each tick."""
    T, m = x.shape
    builder = DiagramBuilder()
    t = np.arange(T + 1) / FS
    src = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        t, np.vstack([x, x[-1:]]).T)))
    lp = AddDiscreteLowPassFilter(builder, width=m, cutoff_hz=cutoff_hz, sample_rate_hz=FS,
                                  order=order, initial_value=initial_value, name="lp")
    builder.Connect(src.get_output_port(), lp.get_input_port())
    simulator = Simulator(builder.Build())
    context = lp.GetMyContextFromRoot(simulator.get_mutable_context())
    out = []
    for k in range(T):
        simulator.AdvanceTo((k + 0.5) / FS)
        out.append(lp.get_output_port().Eval(context).copy())
    return lp, np.array(out)


def _amplitude_phase(t, x, f):
    """Least-squares fit x ≈ a sin(2πft) + b cos(2πft)."""
    M = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
    a, b = np.linalg.lstsq(M, x, rcond=None)[0]
    return np.hypot(a, b), np.arctan2(b, a)


@pytest.mark.parametrize("order", [2, 4])
def test_causal_filter_is_minus_3_db_at_cutoff(order):
    fc = 100.0
    _, H = signal.sosfreqz(butterworth_sos(cutoff_hz=fc, sample_rate_hz=FS, order=order),
                           worN=[fc], fs=FS)
    assert 20 * np.log10(abs(H[0])) == pytest.approx(-10 * np.log10(2), abs=1e-9)
    # The Drake system, driven by a sinusoid at the cut-off, settles at 1/√2 amplitude.
    t = np.arange(400) / FS
    _, y = _run_filter(np.sin(2 * np.pi * fc * t)[:, None], cutoff_hz=fc, order=order)
    amplitude, _ = _amplitude_phase(t[200:], y[200:, 0], fc)
    assert amplitude == pytest.approx(1 / np.sqrt(2), rel=1e-6)


def test_zero_phase_filter_has_no_phase_shift():
    f, fc = 20.0, 30.0
    t = np.arange(3000) / FS
    x = np.sin(2 * np.pi * f * t)
    y = zero_phase_lowpass(np.column_stack([x, 2 * x]), cutoff_hz=fc, sample_rate_hz=FS)
    _, H = signal.sosfreqz(butterworth_sos(cutoff_hz=fc, sample_rate_hz=FS), worN=[f], fs=FS)
    mid = slice(1000, 2000)  # away from the edges
    amplitude, phase = _amplitude_phase(t[mid], y[mid, 0], f)
    assert abs(phase) < 1e-6
    assert amplitude == pytest.approx(abs(H[0]) ** 2, rel=1e-6)
    np.testing.assert_allclose(y[:, 1], 2 * y[:, 0], rtol=1e-12)
    # The causal filter, by contrast, lags: its phase at f is the design's phase.
    causal = signal.sosfilt(butterworth_sos(cutoff_hz=fc, sample_rate_hz=FS), x)
    _, causal_phase = _amplitude_phase(t[mid], causal[mid], f)
    assert causal_phase == pytest.approx(np.angle(H[0]), abs=1e-6)


@pytest.mark.parametrize("initial_value", [None, [0.5, -1.0, 2.0]])
def test_causal_system_equals_sosfilt(initial_value):
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(size=(300, 3)), axis=0)
    lp, y = _run_filter(x, cutoff_hz=100.0, order=4, initial_value=initial_value)
    start = x[0] if initial_value is None else np.asarray(initial_value)
    zi = signal.sosfilt_zi(lp.sos)[:, :, None] * start[None, None, :]
    expected, _ = signal.sosfilt(lp.sos, x, axis=0, zi=zi)
    np.testing.assert_allclose(y, expected, rtol=1e-12, atol=1e-12)


def test_static_start_has_no_transient_and_nan_holds():
    x = np.full((50, 2), 3.25)
    x[20, 1] = np.nan
    _, y = _run_filter(x, cutoff_hz=30.0, order=2)
    np.testing.assert_allclose(y, 3.25, rtol=1e-13)


def test_invalid_settings_are_refused():
    with pytest.raises(ConfigError, match="cutoff_hz must be in"):
        butterworth_sos(cutoff_hz=500.0, sample_rate_hz=FS)
    with pytest.raises(ConfigError, match="order"):
        butterworth_sos(cutoff_hz=10.0, sample_rate_hz=FS, order=0)
    with pytest.raises(DataError, match="non-finite sample at index"):
        zero_phase_lowpass(np.array([0.0, np.nan] * 20), cutoff_hz=10.0, sample_rate_hz=FS)
    with pytest.raises(DataError, match="need more than"):
        zero_phase_lowpass(np.zeros(5), cutoff_hz=10.0, sample_rate_hz=FS)
