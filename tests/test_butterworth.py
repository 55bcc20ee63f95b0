"""drake_jointest.sensors.butterworth against scipy.signal, which it replaces at run time (its import is a fifth
of a fresh ``estimate``): the Butterworth sections, their steady states, forward-backward
filtering and the linear detrend. On SciPy 1.17.1 they are equal to the bit (measured); the
tests allow 1e-12 so that another SciPy release's rounding does not fail them."""

import numpy as np
import pytest
from scipy import signal

from drake_jointest.sensors import butterworth as iir

DESIGNS = [(fc, fs) for fs in (1000.0, 75.0, 400.0) for fc in (0.05 * fs, 0.03 * fs, 0.1 * fs,
                                                                0.24 * fs, 0.26 * fs, 0.45 * fs,
                                                                0.001 * fs)]


@pytest.mark.parametrize("order", range(1, 13))
def test_sections_and_steady_states_are_scipys_to_the_bit(order):
    for fc, fs in DESIGNS:
        expected = signal.butter(order, fc, fs=fs, output="sos")
        got = iir.butter_lowpass_sos(order, fc, fs)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-15,
                                   err_msg=f"order {order}, {fc} / {fs} Hz")
        np.testing.assert_allclose(iir.sosfilt_zi(got), signal.sosfilt_zi(expected),
                                   rtol=1e-12, atol=1e-15,
                                   err_msg=f"zi, order {order}, {fc} / {fs} Hz")


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 8])
def test_forward_backward_filtering_is_scipys_to_the_bit(order):
    rng = np.random.default_rng(order)
    sos = signal.butter(order, 30.0, fs=1000.0, output="sos")
    x = np.cumsum(rng.normal(size=(900, 5)), axis=0) + 3.0
    close = dict(rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(iir.sosfiltfilt(sos, x), signal.sosfiltfilt(sos, x, axis=0),
                               **close)
    np.testing.assert_allclose(iir.sosfiltfilt(sos, x[:, 2]),
                               signal.sosfiltfilt(sos, x[:, 2]), **close)
    edge = iir.padding_length(sos)
    short = x[:edge + 1]
    np.testing.assert_allclose(iir.sosfiltfilt(sos, short),
                               signal.sosfiltfilt(sos, short, axis=0), **close)
    with pytest.raises(ValueError, match="padding"):
        iir.sosfiltfilt(sos, x[:edge])


def test_linear_detrend_is_scipys():
    rng = np.random.default_rng(7)
    x = rng.normal(size=(640, 3)) + np.linspace(-2.0, 5.0, 640)[:, None] * [1.0, -3.0, 0.5]
    np.testing.assert_allclose(iir.linear_detrend(x), signal.detrend(x, axis=0),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(iir.linear_detrend(x[:, 1]), signal.detrend(x[:, 1]),
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 6])
def test_dc_group_delay_is_scipys_group_delay_near_zero_frequency(order):
    """Against scipy.signal.group_delay at 1e-5 rad/sample, section by section (the whole
    high-order polynomial is ill-conditioned there; group delays add along a cascade)."""
    for fc in (5.0, 30.0, 100.0):
        sos = signal.butter(order, fc, fs=1000.0, output="sos")
        expected = sum(float(signal.group_delay((s[:3], s[3:]), w=[1e-5])[1][0]) for s in sos)
        assert iir.dc_group_delay(sos) == pytest.approx(expected, rel=1e-6)
