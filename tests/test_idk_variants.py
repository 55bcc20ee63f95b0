"""Gyroscope (eq. 26) and position-sensor (eq. 28-29) variants of the IDK stage, on noise-free
synthetic data from an independent plant."""

import numpy as np
import pytest
import scipy.optimize
from pydrake.systems.framework import DiagramBuilder
from test_idk import MOUNT, Reference, kkt_solution, random_state
from test_rough import DT, outputs, step

from drake_jointest.estimators.idk import SensorMount
from drake_jointest.estimators.idk_variants import (
    AddGyroscopeDifferentialKinematics,
    AddPositionInverseKinematics,
    GyroIdkConfig,
    GyroscopeDifferentialKinematics,
    PositionIdkConfig,
    PositionInverseKinematics,
)
from drake_jointest.validation import ConfigError

TCP = SensorMount(body="tcp", xyz=[0.0, 0.0, 0.0])


def make_gyro():
    return GyroscopeDifferentialKinematics(config=GyroIdkConfig(gyro=MOUNT), time_step=DT)


def make_position(model="fanuc_m16ib20", **config):
    return PositionInverseKinematics(config=PositionIdkConfig(model=model, point=TCP, **config),
                                     time_step=DT)


def gyro_reading_S(ref: Reference, q, v):
    """ω_WS_S from the reference plant's body velocity (no Jacobian)."""
    ref.set(q, v)
    w_WB_W = ref.plant.EvalBodySpatialVelocityInWorld(ref.context, ref.body).rotational()
    return ref.X_WS(q).rotation().inverse() @ w_WB_W


def tcp_position(model, q):
    ref = Reference(model, SensorMount(body="link_2" if model == "planar_2link" else "link_6",
                                       xyz=[0.0, 0.0, 0.0]))
    tcp = ref.plant.GetFrameByName("tcp")
    ref.set(q)
    return ref.plant.CalcRelativeTransform(ref.context, ref.plant.world_frame(),
                                           tcp).translation()


@pytest.mark.parametrize("seed", [11, 12])
def test_gyro_variant_recovers_the_velocity_and_matches_kkt(seed):
    gyro = make_gyro()
    ref = Reference("fanuc_m16ib20", MOUNT)
    q, v, _ = random_state(seed)
    w_S = gyro_reading_S(ref, q, v)
    kin = gyro.kinematics
    kin.set_state(q)
    J_w = kin.Jw_v_WS()
    w_W = kin.R_WS() @ w_S
    np.testing.assert_allclose(J_w @ v, w_W, atol=1e-12)  # Jacobian vs body velocity
    # A rough velocity wrong only in the row space of J_ω is corrected exactly.
    c = np.random.default_rng(seed).normal(0, 0.1, 3)
    v_hat, residual, singular = gyro.solve(q, v + J_w.T @ c, w_S)
    assert not singular and residual < 1e-12
    np.testing.assert_allclose(v_hat, v, atol=1e-12)
    # Any rough velocity: eq. (26) equals the independent KKT solve.
    v_rough = v + np.random.default_rng(seed + 100).normal(0, 0.2, 6)
    v_hat, _, _ = gyro.solve(q, v_rough, w_S)
    np.testing.assert_allclose(v_hat, kkt_solution(J_w, w_W, v_rough), atol=1e-12)


def test_gyro_variant_in_a_diagram_and_holds_non_finite_samples():
    builder = DiagramBuilder()
    gyro = AddGyroscopeDifferentialKinematics(builder, config=GyroIdkConfig(gyro=MOUNT),
                                              time_step=DT, name="gyro")
    assert gyro.get_name() == "gyro"
    context = gyro.CreateDefaultContext()
    q, v, _ = random_state(13)
    w_S = gyro_reading_S(Reference("fanuc_m16ib20", MOUNT), q, v)
    step(gyro, context, {"q_rough": q, "v_rough": v, "ee_gyro": w_S})
    np.testing.assert_allclose(outputs(gyro, context, "v_estimate")[0], v, atol=1e-12)
    step(gyro, context, {"ee_gyro": [np.inf, 0.0, 0.0]})
    v_hat, valid = outputs(gyro, context, "v_estimate", "sample_valid")
    assert valid[0] == 0.0
    np.testing.assert_allclose(v_hat, v, atol=1e-12)
    step(gyro, context, {"ee_gyro": w_S, "rough_valid": [0.0]})  # upstream not valid
    assert outputs(gyro, context, "sample_valid")[0][0] == 0.0


def test_position_variant_recovers_a_planar_arm_exactly():
    pos = make_position("planar_2link")
    q_true = np.array([0.4, 0.9])
    q_hat, residual, converged, iterations, singular = pos.solve(
        q_true + np.array([0.03, -0.05]), tcp_position("planar_2link", q_true))
    assert converged and not singular and 1 < iterations <= 10
    assert residual < 1e-12
    np.testing.assert_allclose(q_hat, q_true, atol=1e-10)


@pytest.mark.parametrize("seed", [21, 22])
def test_position_variant_solves_the_nonlinear_problem_28(seed):
    pos = make_position()
    rng = np.random.default_rng(seed)
    q_true = rng.uniform(-1.2, 1.2, 6)
    q_rough = q_true + rng.normal(0, 0.02, 6)
    p_e = tcp_position("fanuc_m16ib20", q_true)
    q_hat, residual, converged, _, _ = pos.solve(q_rough, p_e)
    assert converged and residual < 1e-10
    # First-order optimality of min ½‖q − q°‖² s.t. fk(q) = p_e: q̂ − q° ∈ range(J̄(q̂)ᵀ).
    pos.kinematics.set_state(q_hat)
    J = pos.kinematics.Jv_v_WS()
    P = np.eye(6) - np.linalg.pinv(J) @ J
    np.testing.assert_allclose(P @ (q_hat - q_rough), 0.0, atol=1e-9)
    # Against an independent general-purpose solver.
    result = scipy.optimize.minimize(
        lambda q: 0.5 * np.sum((q - q_rough) ** 2), q_rough, jac=lambda q: q - q_rough,
        method="SLSQP", constraints=[{"type": "eq",
                                      "fun": lambda q: tcp_position("fanuc_m16ib20", q) - p_e}],
        options=dict(ftol=1e-14, maxiter=200))
    np.testing.assert_allclose(q_hat, result.x, atol=1e-6)


def test_position_variant_first_iterate_is_eq29_and_flags_non_convergence():
    pos = make_position(max_iterations=1)
    rng = np.random.default_rng(23)
    q_true = rng.uniform(-1.2, 1.2, 6)
    q_rough = q_true + rng.normal(0, 0.02, 6)
    p_e = tcp_position("fanuc_m16ib20", q_true)
    q_hat, _, converged, iterations, _ = pos.solve(q_rough, p_e)
    pos.kinematics.set_state(q_rough)
    J = pos.kinematics.Jv_v_WS()
    eq29 = np.linalg.pinv(J) @ (p_e - tcp_position("fanuc_m16ib20", q_rough)) + q_rough
    np.testing.assert_allclose(q_hat, eq29, atol=1e-12)
    assert not converged and iterations == 1


def test_position_variant_system_outputs_and_bad_data():
    builder = DiagramBuilder()
    pos = AddPositionInverseKinematics(builder, config=PositionIdkConfig(point=TCP),
                                       time_step=DT)
    context = pos.CreateDefaultContext()
    q_true = np.array([0.1, 0.3, -0.2, 0.4, 0.5, -0.6])
    step(pos, context, {"q_rough": q_true + 0.01,
                        "tcp_position": tcp_position("fanuc_m16ib20", q_true)})
    q_hat, converged, valid = outputs(pos, context, "q_estimate", "converged", "sample_valid")
    assert converged[0] == 1.0 and valid[0] == 1.0
    step(pos, context, {"tcp_position": [np.nan, 0.0, 1.0]})
    held, valid = outputs(pos, context, "q_estimate", "sample_valid")
    assert valid[0] == 0.0
    np.testing.assert_array_equal(held, q_hat)


@pytest.mark.parametrize("make, match", [
    (lambda: make_position(max_iterations=0), "max_iterations.*0"),
    (lambda: make_position(step_tolerance=-1.0), "step_tolerance"),
    (lambda: PositionInverseKinematics(
        config=PositionIdkConfig(point=SensorMount(body="tcp9")), time_step=DT), "tcp9"),
    (lambda: GyroscopeDifferentialKinematics(
        config=GyroIdkConfig(gyro=SensorMount(xyz=[0.0])), time_step=DT), "gyro.xyz"),
])
def test_bad_variant_config_raises_config_error(make, match):
    with pytest.raises(ConfigError, match=match):
        make()
