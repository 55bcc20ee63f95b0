"""Motor and InvKine baselines over logged arrays."""

import numpy as np
import pytest

from drake_jointest.estimators.baselines import (
    central_derivatives,
    invkine_baseline,
    motor_baseline,
)
from drake_jointest.validation import DataError


def test_central_differences_are_exact_for_quadratics_on_a_nonuniform_grid():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.5e-3, 1.5e-3, 50))
    c = rng.normal(size=(3, 4))
    y = c[0] + c[1] * t[:, None] + c[2] * t[:, None] ** 2
    v, a = central_derivatives(t, y)
    np.testing.assert_allclose(v, c[1] + 2 * c[2] * t[:, None], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(a, np.tile(2 * c[2], (50, 1)), rtol=1e-5)


def test_motor_baseline_on_a_sine_meets_the_truncation_error_bounds():
    dt, w = 1e-3, 2 * np.pi * 2.0
    t = np.arange(0.0, 1.0, dt)
    N = np.array([120.0, 50.0])
    q_l = np.column_stack([0.5 * np.sin(w * t), 0.2 * np.cos(w * t)])
    est = motor_baseline(t=t, motor_position=q_l * N, gear_ratio=N)
    np.testing.assert_allclose(est.q, q_l, rtol=1e-14)
    amp = np.array([0.5, 0.2])
    inner = slice(1, -1)
    # Central differences: |error| ≤ h² max|y'''|/6 and h² max|y''''|/12.
    v_true = np.column_stack([0.5 * w * np.cos(w * t), -0.2 * w * np.sin(w * t)])
    a_true = -w ** 2 * q_l
    assert (np.abs(est.v - v_true)[inner] <= dt ** 2 * amp * w ** 3 / 6).all()
    assert (np.abs(est.a - a_true)[inner] <= dt ** 2 * amp * w ** 4 / 12).all()
    # The one-sided end formulas are second order for v, first order for a.
    assert (np.abs(est.v - v_true)[[0, -1]] <= dt ** 2 * amp * w ** 3 / 3).all()
    assert (np.abs(est.a - a_true)[[0, -1]] <= dt * amp * w ** 3 * 1.01).all()


def test_invkine_baseline_passes_the_stage_outputs_through():
    t = np.arange(5) * 1e-3
    q, v, a = (np.full((5, 2), x) for x in (1.0, 2.0, 3.0))
    est = invkine_baseline(t=t, q_rough=q, v_rough=v, a_estimate=a)
    for got, want in ((est.q, q), (est.v, v), (est.a, a)):
        np.testing.assert_array_equal(got, want)
    with pytest.raises(DataError, match="one shape"):
        invkine_baseline(t=t, q_rough=q, v_rough=v[:, :1], a_estimate=a)


@pytest.mark.parametrize("t, q_m, N, match", [
    (np.array([0.0, 1e-3, 1e-3, 3e-3]), np.zeros((4, 1)), [100.0],
     r"strictly increasing: t\[2\]"),
    (np.arange(4) * 1e-3, np.zeros((3, 1)), [100.0], "T = 4"),
    (np.arange(4) * 1e-3, np.array([[0.0], [0.0], [np.nan], [0.0]]), [100.0],
     r"motor_position\[2, 0\] \(sample 2, joint 0\)"),
    (np.arange(4) * 1e-3, np.zeros((4, 2)), [100.0, 0.0], "gear_ratio"),
])
def test_motor_baseline_rejects_bad_data(t, q_m, N, match):
    with pytest.raises(DataError, match=match):
        motor_baseline(t=t, motor_position=q_m, gear_ratio=N)
