"""The reducer soft zone δ(τ) = τ/K_J + c tanh(τ/T_t): the compliance function against closed
forms and finite differences, the rough estimator (eq. 3) with it at a static torque, the
default (no soft zone) bit-identical, config validation, and the calibration's soft-zone fit
on a reading made by the model with a known soft zone."""

import dataclasses as dc

import numpy as np
import pytest

from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.estimators.rough import (
    RoughEstimatorConfig,
    reducer_deflection,
    reducer_torque,
)
from drake_jointest.validation import ConfigError
from tests.test_rough import (
    fanuc_test_drives,
    make_rough,
    outputs,
    static_equilibrium,
    step,
)

K = np.array([2e5, 1e6, 4e4])
C = np.array([2e-4, 1.2e-4, 0.0])
T = np.array([12.0, 90.0, 5.0])


def test_deflection_closed_form_limits_and_derivatives():
    tau = np.linspace(-2000.0, 2000.0, 4001)[:, None]
    d = reducer_deflection(tau, stiffness=K, offset=C, transition_torque=T)
    # Far beyond T_t: the stiff branch τ/K ± c; at zero torque: zero deflection.
    far = np.abs(tau[:, 0]) > 20 * T.max()
    np.testing.assert_allclose(d[far], (tau / K + C * np.sign(tau))[far], rtol=0, atol=1e-16)
    np.testing.assert_array_equal(reducer_deflection(0.0, stiffness=K, offset=C,
                                                     transition_torque=T), 0.0)
    # c = 0: the linear compliance, bit for bit.
    np.testing.assert_array_equal(d[:, 2], tau[:, 0] / K[2])
    # Slope at zero: 1/K + c/T (the low-torque stiffness's inverse).
    np.testing.assert_allclose(
        reducer_deflection(0.0, stiffness=K, offset=C, transition_torque=T, derivative=1),
        1 / K + C / T, rtol=1e-15)
    # Derivatives against central differences.
    h = 1e-3
    for order in (1, 2):
        lower, upper = (reducer_deflection(tau + s, stiffness=K, offset=C, transition_torque=T,
                                           derivative=order - 1) for s in (-h, h))
        fd = (upper - lower) / (2 * h)
        exact = reducer_deflection(tau, stiffness=K, offset=C, transition_torque=T,
                                   derivative=order)
        scale = np.abs(exact).max(axis=0)
        assert np.all(np.abs(fd - exact).max(axis=0) <= 1e-6 * scale)
    with pytest.raises(ValueError, match="derivative"):
        reducer_deflection(tau, stiffness=K, offset=C, transition_torque=T, derivative=3)


def test_torque_inverts_the_deflection():
    rng = np.random.default_rng(5)
    tau = rng.uniform(-1500.0, 1500.0, size=(500, 3))
    tau[:10] = rng.uniform(-1.0, 1.0, size=(10, 3))       # inside the soft zone
    d = reducer_deflection(tau, stiffness=K, offset=C, transition_torque=T)
    back = reducer_torque(d, stiffness=K, offset=C, transition_torque=T)
    np.testing.assert_allclose(back, tau, rtol=1e-11, atol=1e-9)


def test_rough_estimate_at_a_static_torque_has_the_closed_form_deflection():
    drives = fanuc_test_drives()
    q_l = np.array([0.3, -0.4, 0.5, 0.2, -0.7, 1.1])
    c = [2e-4, 1.5e-4, 3e-4, 0.0, 1e-4, 2e-4]
    t_t = [30.0, 80.0, 40.0, 5.0, 3.0, 1.0]
    q_m_lin, tau_m = static_equilibrium(q_l, drives)
    p = drives.arrays()
    N, Kj = p["gear_ratio"], p["joint_stiffness"]
    spring = tau_m * N
    # The motor angle of a reducer with the soft zone holding the same gravity torque.
    q_m = N * (q_l + reducer_deflection(spring, stiffness=Kj, offset=np.array(c),
                                        transition_torque=np.array(t_t)))
    system, context = make_rough(drives, soft_zone_offset_rad=c, soft_zone_torque_nm=t_t)
    step(system, context, {"motor_position": q_m, "motor_torque": tau_m}, steps=20)
    q, v = outputs(system, context, "q_rough", "v_rough")
    assert np.abs(q_m / N - q_m_lin / N).max() > 1e-4   # the soft zone matters here
    np.testing.assert_allclose(q, q_l, atol=1e-12)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)
    # The linear estimator on the same readings misses the offset by c tanh(τ/T_t).
    linear, lin_context = make_rough(drives)
    step(linear, lin_context, {"motor_position": q_m, "motor_torque": tau_m}, steps=20)
    (q_linear,) = outputs(linear, lin_context, "q_rough")
    np.testing.assert_allclose(q - q_linear, -np.array(c) * np.tanh(spring / np.array(t_t)),
                               atol=1e-12)


def test_zero_offset_soft_zone_is_bit_identical_to_the_linear_estimator():
    drives = fanuc_test_drives()
    runs = []
    off = {"soft_zone_offset_rad": [0.0] * 6, "soft_zone_torque_nm": [50.0] * 6}
    for extra in ({}, off):
        system, context = make_rough(drives, **extra)
        rng = np.random.default_rng(11)
        trace = []
        for k in range(200):
            q_m = 100.0 * np.sin(0.01 * k + np.arange(6)) + 1e-3 * rng.normal(size=6)
            step(system, context, {"motor_position": q_m,
                                   "motor_torque": np.cos(0.02 * k + np.arange(6))})
            trace.append(np.concatenate(outputs(system, context, "q_rough", "v_rough")))
        runs.append(np.array(trace))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("fields, match", [
    ({"soft_zone_offset_rad": [1e-4] * 6}, "given together"),
    ({"soft_zone_offset_rad": [-1e-4] * 6, "soft_zone_torque_nm": [10.0] * 6},
     r"soft_zone_offset_rad\[0\]"),
    ({"soft_zone_offset_rad": [1e-4] * 6, "soft_zone_torque_nm": [10.0] * 5 + [0.0]},
     r"soft_zone_torque_nm\[5\]"),
    ({"soft_zone_offset_rad": [1e-4] * 5, "soft_zone_torque_nm": [10.0] * 5},
     "needs 6 entries"),
])
def test_soft_zone_fields_are_validated(fields, match):
    with pytest.raises(ConfigError, match=match):
        make_rough(fanuc_test_drives(), **fields)


def test_estimator_config_carries_the_soft_zone_through_yaml(tmp_path):
    from drake_jointest.config import dump_config, load_config

    cfg = EstimatorConfig()
    cfg = dc.replace(cfg, rough=dc.replace(cfg.rough, soft_zone_offset_rad=[1e-4] * 6,
                                           soft_zone_torque_nm=[20.0] * 6))
    path = tmp_path / "est.yaml"
    path.write_text(dump_config(cfg))
    back = load_config(EstimatorConfig, filename=str(path))
    assert back.rough.soft_zone_offset_rad == [1e-4] * 6
    assert back.rough.soft_zone_torque_nm == [20.0] * 6
    assert RoughEstimatorConfig().soft_zone(6)[0].tolist() == [0.0] * 6
