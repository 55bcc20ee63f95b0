"""The compiled loop law of MotorSideController against the same law written in numpy (the
update it replaced), with every option on: filter, integral, correction input, saturation."""

import numpy as np
import pytest

from drake_jointest.control.controller import _motor_loop


def numpy_law(q_m, reference, tau_ff, correction, mem, *, kp, kd, ki, limit, h, alpha,
              integral, corrected, saturate):
    n = q_m.size
    mem = mem.copy()
    v_m = (q_m - mem[:n]) * ((1.0 / h) if mem[3 * n] > 0.0 else 0.0)
    if alpha:
        v_m = alpha * mem[n:2 * n] + (1.0 - alpha) * v_m
    e = reference[:n] - q_m
    tau = tau_ff + kp * e + kd * (reference[n:2 * n] - v_m)
    if integral:
        mem[2 * n:3 * n] += e * h
        tau += ki * mem[2 * n:3 * n]
    if corrected:
        tau = tau + correction
    if saturate:
        tau = np.clip(tau, -limit, limit)
    mem[:n] = q_m
    mem[n:2 * n] = v_m
    mem[3 * n] = 1.0
    return tau, mem


@pytest.mark.parametrize("alpha, integral, corrected, saturate, started", [
    (0.0, False, False, False, False), (0.0, False, False, False, True),
    (0.7, True, True, True, True), (0.3, True, False, True, True)])
def test_compiled_loop_law_equals_numpy(alpha, integral, corrected, saturate, started):
    rng = np.random.default_rng(11)
    n, h = 6, 1e-3
    kp, kd, ki = rng.uniform(1, 50, n), rng.uniform(0.1, 2, n), rng.uniform(0, 30, n)
    limit = rng.uniform(0.5, 2.0, n)
    P = np.vstack([kp, kd, ki, limit])
    flags = np.array([1.0 / h, h, alpha, float(integral), float(corrected), float(saturate)])
    mem = np.concatenate([rng.normal(size=3 * n), [1.0 if started else 0.0]])
    for _ in range(20):
        q_m, reference = rng.normal(size=n), rng.normal(size=3 * n)
        tau_ff, correction = rng.normal(size=n), rng.normal(size=n)
        expected, mem_expected = numpy_law(q_m, reference, tau_ff, correction, mem, kp=kp,
                                           kd=kd, ki=ki, limit=limit, h=h, alpha=alpha,
                                           integral=integral, corrected=corrected,
                                           saturate=saturate)
        tau = np.full(n, np.nan)
        _motor_loop(q_m, reference, tau_ff, correction, mem, P, flags, tau)
        np.testing.assert_array_equal(tau, expected)
        np.testing.assert_array_equal(mem, mem_expected)
    if saturate:
        assert np.all(np.abs(tau) <= limit)
