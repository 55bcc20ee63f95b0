"""InverseDifferentialKinematics (Chen & Tomizuka 2014 eq. 12-16): kinematics against finite
differences, eq. (15) against an independent KKT solve, statics end to end, singularities,
bad input."""

import dataclasses as dc

import numpy as np
import pytest
import scipy.optimize
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput
from test_rough import DT, fanuc_test_drives, outputs, static_equilibrium, step

from drake_jointest.estimators.gating import ConstraintGateConfig
from drake_jointest.estimators.idk import (
    AddInverseDifferentialKinematics,
    ConnectRoughEstimates,
    DampingConfig,
    IdkConfig,
    InverseDifferentialKinematics,
    SensorMount,
)
from drake_jointest.estimators.load_side import EstimatorConfig, LoadSideEstimatorCore
from drake_jointest.estimators.rough import (
    AddMotorSideRoughEstimator,
    RoughEstimatorConfig,
)
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.sensors.faults import FaultConfig, apply_faults
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.scenario import load_scenario
from drake_jointest.station.sim_cell import simulate
from drake_jointest.validation import ConfigError

MOUNT = SensorMount(body="link_6", xyz=[0.1, -0.03, 0.05], rpy=[0.3, -0.2, 0.5])
PLANAR_TIP = SensorMount(body="link_2", xyz=[0.4, 0.0, 0.0])


class Reference:
    """Independent kinematics of a sensor point: a separate plant, forward kinematics and
    Drake's spatial-acceleration shift (no Jacobians)."""

    def __init__(self, model: str, mount: SensorMount):
        self.plant = MakeRigidRobot(model).plant
        self.context = self.plant.CreateDefaultContext()
        self.body = self.plant.GetBodyByName(mount.body)
        self.X_BS = mount.X_BS()
        self.n = self.plant.num_positions()

    def set(self, q, v=None):
        self.plant.SetPositions(self.context, q)
        self.plant.SetVelocities(self.context, np.zeros(self.n) if v is None else v)

    def X_WS(self, q):
        self.set(q)
        return self.plant.EvalBodyPoseInWorld(self.context, self.body) @ self.X_BS

    def specific_force_S(self, q, v, vdot):
        """f_S = R_SW (a_WS − g_W), what a noise-free accelerometer at S reads."""
        self.set(q, v)
        X_WB = self.plant.EvalBodyPoseInWorld(self.context, self.body)
        w_WB = self.plant.EvalBodySpatialVelocityInWorld(self.context, self.body).rotational()
        A_WB = self.plant.CalcSpatialAccelerationsFromVdot(self.context, vdot)[
            int(self.body.index())]
        a_WS = A_WB.Shift(X_WB.rotation() @ self.X_BS.translation(), w_WB).translational()
        g_W = self.plant.gravity_field().gravity_vector()
        return (X_WB.rotation() @ self.X_BS.rotation()).inverse() @ (a_WS - g_W)


def make_idk(model="fanuc_m16ib20", mount=MOUNT, **damping):
    system = InverseDifferentialKinematics(
        config=IdkConfig(accel=mount, damping=DampingConfig(**damping)),
        time_step=DT, model=model)
    return system, system.CreateDefaultContext()


def random_state(seed, n=6):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, n), rng.normal(0, 1.0, n), rng.normal(0, 3.0, n)


def kkt_solution(A, b, prior):
    """argmin ½‖x − prior‖² s.t. Ax = b from the full KKT system [[I, Aᵀ], [A, 0]]."""
    n, m = A.shape[1], A.shape[0]
    K = np.block([[np.eye(n), A.T], [A, np.zeros((m, m))]])
    return np.linalg.solve(K, np.concatenate((prior, b)))[:n]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_jacobian_and_bias_match_finite_differences(seed):
    idk, _ = make_idk()
    ref = Reference("fanuc_m16ib20", MOUNT)
    kin = idk.kinematics
    q, v, _ = random_state(seed)
    kin.set_state(q, v)
    J, bias, R_WS = kin.Jv_v_WS(), kin.abias_WS_W(), kin.R_WS()
    p = lambda q_: ref.X_WS(q_).translation()  # noqa: E731
    h = 1e-6
    J_fd = np.column_stack([(p(q + h * e) - p(q - h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(J, J_fd, atol=1e-6)
    # J̄̇ v = d²/dt² p(q + v t) at t = 0 (v̇ = 0).
    h = 1e-4
    bias_fd = (p(q + h * v) - 2 * p(q) + p(q - h * v)) / h ** 2
    np.testing.assert_allclose(bias, bias_fd, atol=1e-6)
    np.testing.assert_allclose(R_WS, ref.X_WS(q).rotation().matrix(), atol=1e-12)


@pytest.mark.parametrize("seed", [4, 5, 6])
def test_eq15_matches_an_independent_kkt_solve(seed):
    idk, _ = make_idk()
    ref = Reference("fanuc_m16ib20", MOUNT)
    q, v, vdot = random_state(seed)
    f_S = ref.specific_force_S(q, v, vdot)
    v_prev = v - DT * np.random.default_rng(seed).normal(0, 2.0, 6)
    a, residual, singular = idk.solve(q, v, f_S, v_prev)
    assert not singular
    idk.kinematics.set_state(q, v)
    A = idk.kinematics.Jv_v_WS()
    b = A @ vdot  # the true acceleration satisfies eq. (6): p̈_e − J̄̇q̇ = J̄ q̈
    dq = (v - v_prev) / DT  # eq. (12)-(13)
    np.testing.assert_allclose(A @ a, b, atol=1e-9)
    assert residual < 1e-9
    np.testing.assert_allclose(a, kkt_solution(A, b, dq), atol=1e-9)
    P = np.eye(6) - np.linalg.pinv(A) @ A  # null-space projector: the homogeneous part
    np.testing.assert_allclose(P @ a, P @ dq, atol=1e-9)


def test_gravity_compensated_acceleration_is_zero_at_rest():
    idk, _ = make_idk()
    ref = Reference("fanuc_m16ib20", MOUNT)
    q = np.array([0.2, -0.3, 0.4, 1.0, -0.6, 0.3])
    f_S = ref.specific_force_S(q, np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(np.linalg.norm(f_S), 9.81, rtol=1e-12)  # reads +g up
    idk.kinematics.set_state(q, np.zeros(6))
    p_ddot = idk.kinematics.R_WS() @ f_S + idk.kinematics.g_W  # eq. (16)
    np.testing.assert_allclose(p_ddot, 0.0, atol=1e-12)


def test_static_robot_end_to_end_rough_and_idk_in_a_diagram():
    drives = fanuc_test_drives()
    q_l = np.array([0.3, -0.4, 0.5, 0.2, -0.7, 1.1])
    q_m, tau_m = static_equilibrium(q_l, drives)
    f_S = Reference("fanuc_m16ib20", MOUNT).specific_force_S(q_l, np.zeros(6), np.zeros(6))
    builder = DiagramBuilder()
    rough = AddMotorSideRoughEstimator(builder, config=RoughEstimatorConfig(drives=drives),
                                       time_step=DT)
    idk = AddInverseDifferentialKinematics(builder, config=IdkConfig(accel=MOUNT),
                                           time_step=DT, name="idk")
    for port, value in (("motor_position", q_m), ("motor_torque", tau_m)):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        rough.GetInputPort(port))
    builder.Connect(builder.AddSystem(ConstantVectorSource(f_S)).get_output_port(),
                    idk.GetInputPort("ee_accel"))
    # The IDK holds until the rough estimator's first sample (its state is zero before).
    ConnectRoughEstimates(builder, rough, idk)
    logs = {name: LogVectorOutput(idk.GetOutputPort(name), builder, publish_period=DT)
            for name in ("a_estimate", "residual", "singular", "v_integral", "sample_valid")}
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.03)
    data = {k: log.FindLog(simulator.get_context()).data() for k, log in logs.items()}
    # Log sample j shows the state after the tick at t_(j-1): the IDK held at t_0 (the rough
    # estimate did not exist yet) and runs from t_1 on.
    np.testing.assert_array_equal(data["sample_valid"][0, :3], [0.0, 0.0, 1.0])
    data = {k: d[:, 2:] for k, d in data.items()}
    np.testing.assert_allclose(data["a_estimate"], 0.0, atol=1e-9)
    np.testing.assert_allclose(data["v_integral"], 0.0, atol=1e-9)
    assert data["residual"].max() < 1e-9 and not data["singular"].any()


def test_planar_arm_structural_rank_and_exact_recovery():
    # A planar arm's translational Jacobian has a zero row: structural, not flagged, and the
    # two remaining constraints fix both accelerations whatever the prior.
    idk, _ = make_idk("planar_2link", PLANAR_TIP)
    assert idk.structural_rank == 2
    ref = Reference("planar_2link", PLANAR_TIP)
    q, v, vdot = np.array([0.4, 0.9]), np.array([0.5, -1.2]), np.array([2.0, -3.0])
    a, residual, singular = idk.solve(q, v, ref.specific_force_S(q, v, vdot), v + 0.01)
    assert not singular and residual < 1e-9
    np.testing.assert_allclose(a, vdot, atol=1e-9)


def check_damped_singular_step(idk, q, v, f_S, v_prev, eps, lam_max):
    """At a singular configuration: finite, flagged, residual ≤ ‖b − AΔq‖ and the correction
    ‖q̂̈ − Δq‖ ≤ ‖b − AΔq‖ / (2λ) (λ from the documented rule)."""
    a, residual, singular = idk.solve(q, v, f_S, v_prev)
    kin = idk.kinematics
    kin.set_state(q, v)
    A = kin.Jv_v_WS()
    b = kin.R_WS() @ f_S + kin.g_W - kin.abias_WS_W()
    dq = (v - v_prev) / DT
    s = np.linalg.svd(A, compute_uv=False)[idk.structural_rank - 1]
    lam = lam_max * np.sqrt(1 - (s / eps) ** 2)
    mismatch = np.linalg.norm(b - A @ dq)
    assert singular and np.isfinite(a).all()
    assert mismatch > 1.0  # the prior disagrees with the sensor, so damping matters
    assert residual <= mismatch
    assert np.linalg.norm(a - dq) <= mismatch / (2 * lam) * (1 + 1e-9)
    return a


def test_stretched_planar_arm_is_singular_and_damped():
    idk, _ = make_idk("planar_2link", PLANAR_TIP)
    ref = Reference("planar_2link", PLANAR_TIP)
    q, v = np.array([0.4, 0.0]), np.array([0.5, 0.2])
    f_S = ref.specific_force_S(q, v, np.array([3.0, -4.0])) + np.array([0.5, 0.0, 0.7])
    check_damped_singular_step(idk, q, v, f_S, v - 0.02, 0.05, 0.05)
    assert not idk.solve(np.array([0.4, 0.8]), v, f_S, v - 0.02)[2]


def test_fanuc_translational_singularity_at_full_reach():
    # Maximal distance of the sensor point from the J2 axis: no joint moves it radially, so
    # the 3-row Jacobian loses rank (found numerically, independently of the estimator).
    ref = Reference("fanuc_m16ib20", MOUNT)

    def minus_reach(x):
        p = ref.X_WS(np.concatenate(([0.0], x))).translation()
        return -((p[0] - 0.15) ** 2 + (p[2] - 0.525) ** 2)

    x = scipy.optimize.minimize(minus_reach, [0.1, -1.4, 0.1, 0.1, 0.1], method="BFGS",
                                options=dict(gtol=1e-12)).x
    q = np.concatenate(([0.0], x))
    idk, _ = make_idk()
    idk.kinematics.set_state(q)
    assert np.linalg.svd(idk.kinematics.Jv_v_WS(), compute_uv=False)[-1] < 1e-4
    v = np.full(6, 0.1)
    f_S = ref.specific_force_S(q, v, np.ones(6)) + np.array([2.0, -1.0, 1.5])
    check_damped_singular_step(idk, q, v, f_S, v - 0.01, 0.05, 0.05)


def test_wrist_singularity_keeps_the_translational_jacobian_regular():
    # J5 = 0 aligns the J4 and J6 axes: the 6x6 Jacobian loses rank, eq. (15)'s 3 rows do not.
    idk, _ = make_idk()
    q = np.array([0.1, 0.2, -0.3, 0.5, 0.0, 0.4])
    kin = idk.kinematics
    kin.set_state(q)
    J6 = kin.plant.CalcJacobianSpatialVelocity(kin.context, JacobianWrtVariable.kV,
                                               kin.frame_B, kin.p_BS_B, kin.frame_W,
                                               kin.frame_W)
    assert np.linalg.svd(J6, compute_uv=False)[-1] < 1e-9
    assert np.linalg.svd(kin.Jv_v_WS(), compute_uv=False)[-1] > 0.05
    assert not idk.solve(q, np.zeros(6), np.array([0.0, 0.0, 9.81]), np.zeros(6))[2]


def test_non_finite_accelerometer_sample_is_held_and_flagged():
    idk, context = make_idk()
    ref = Reference("fanuc_m16ib20", MOUNT)
    q, v, vdot = random_state(7)
    inputs = {"q_rough": q, "v_rough": v, "ee_accel": ref.specific_force_S(q, v, vdot)}
    step(idk, context, inputs, steps=3)
    held = outputs(idk, context, "a_estimate", "v_integral")
    step(idk, context, {"ee_accel": [0.0, np.nan, 9.81]})
    a, v_int, valid = outputs(idk, context, "a_estimate", "v_integral", "sample_valid")
    assert valid[0] == 0.0
    np.testing.assert_array_equal(a, held[0])
    np.testing.assert_array_equal(v_int, held[1])
    step(idk, context, inputs)
    assert outputs(idk, context, "sample_valid")[0][0] == 1.0
    # eq. (12): the running integral advances by q̂̈ Δt.
    a_new, v_int_new = outputs(idk, context, "a_estimate", "v_integral")
    np.testing.assert_allclose(v_int_new, held[1] + DT * a_new, atol=1e-12)


@pytest.mark.parametrize("config, match", [
    (IdkConfig(accel=SensorMount(body="link_9")), "link_9"),
    (IdkConfig(accel=SensorMount(xyz=[0.1, 0.0])), r"accel\.xyz must have 3"),
    (IdkConfig(accel=SensorMount(rpy=[0.0, float("nan"), 0.0])), r"accel\.rpy\[1\]"),
    (IdkConfig(damping=DampingConfig(singular_value_threshold=0.0)),
     "singular_value_threshold"),
    (IdkConfig(damping=DampingConfig(max_damping=-1.0)), "max_damping"),
    (IdkConfig(), r"idk\.accel is not set"),
    (IdkConfig(accel=SensorMount(xyz=[0.1, 0.0, 0.05])), r"accel\.body must name"),
])
def test_bad_config_raises_config_error(config, match):
    with pytest.raises(ConfigError, match=match):
        InverseDifferentialKinematics(config=config, time_step=DT)


def test_wrong_port_size_is_refused_when_connecting():
    builder = DiagramBuilder()
    idk = AddInverseDifferentialKinematics(builder, config=IdkConfig(accel=MOUNT), time_step=DT)
    source = builder.AddSystem(ConstantVectorSource(np.zeros(5)))
    with pytest.raises(RuntimeError, match="size"):
        builder.Connect(source.get_output_port(), idk.GetInputPort("q_rough"))


@pytest.mark.parametrize("model, mount, seed", [("fanuc_m16ib20", MOUNT, 7),
                                                ("fanuc_m16ib20", SensorMount(body="tcp"), 8),
                                                ("planar_2link", PLANAR_TIP, 9)])
def test_compiled_chain_constraint_equals_the_plant_queries(model, mount, seed):
    """The run-time kinematics (forward recursion in the sensor link's frame J) against the
    plant's Jacobian, bias acceleration and R_WS: A_J = R_JW J̄, b_J = R_JW (R_WS f + g − J̄̇v)."""
    idk, _ = make_idk(model=model, mount=mount)
    kin = idk.kinematics
    n = kin.num_joints
    q, v, _ = random_state(seed, n)
    f_S = np.random.default_rng(seed).normal(0.0, 5.0, 3)
    A_J, b_J = idk.chain.constraint(q, v, f_S)
    kin.set_state(q, v)
    R_JS = idk.chain.arrays[5]
    R_JW = R_JS @ kin.R_WS().T
    np.testing.assert_allclose(A_J, R_JW @ kin.Jv_v_WS(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(b_J, R_JW @ (kin.R_WS() @ f_S + kin.g_W - kin.abias_WS_W()),
                               rtol=0, atol=1e-12)


# ------------------------------------------------------------ issue 10: gate and saturation
def gate_config(**gate):
    return IdkConfig(accel=MOUNT, gate=ConstraintGateConfig(**gate))


def innovation_from_the_plant(idk, q, v, f_S, a_prev):
    """‖ν‖ = ‖J̄ q̂̈_{k−1} + J̄̇q̇ − (R_WS f_S + g_W)‖ from plant queries (eq. 14, 16 in W;
    the compiled kernel works in the sensor link's frame, the norm is the same)."""
    kin = idk.kinematics
    kin.set_state(q, v)
    nu = kin.R_WS() @ f_S + kin.g_W - kin.abias_WS_W() - kin.Jv_v_WS() @ a_prev
    return float(np.linalg.norm(nu))


def test_gate_rejects_a_spike_replaces_it_by_its_prediction_and_escapes_after_m():
    """Constant (q, v): a 10 σ spike is rejected (the estimate keeps satisfying the old
    reading, A q̂̈ = b_old), the next clean reading passes; a persistent change is rejected
    M times, then accepted (A q̂̈ = b_new) and stays accepted."""
    M = 3
    idk, context = make_idk()
    idk_ref = InverseDifferentialKinematics(config=gate_config(threshold=0.0), time_step=DT)
    ref = Reference("fanuc_m16ib20", MOUNT)
    q, v, vdot = random_state(11)
    f0 = ref.specific_force_S(q, v, vdot)
    chain = idk.chain
    step(idk, context, {"q_rough": q, "v_rough": v, "ee_accel": f0}, steps=5)
    a0 = outputs(idk, context, "a_estimate")[0]
    spike = f0 + 10.0 * 0.155 * np.array([1.0, -1.0, 1.0])
    step(idk, context, {"ee_accel": spike})
    a, gated, residual = outputs(idk, context, "a_estimate", "gated", "residual")
    assert gated[0] == 1.0
    # The residual of a rejected reading is ‖ν‖ (independent plant-based value), and
    # d² = ‖ν‖²/σ² is beyond the threshold.
    assert residual[0] == pytest.approx(innovation_from_the_plant(idk, q, v, spike, a0),
                                        rel=1e-9)
    gate = ConstraintGateConfig()
    assert (residual[0] / gate.sigma) ** 2 > gate.threshold
    A, b_old = chain.constraint(q, v, f0)
    np.testing.assert_allclose(A @ a, b_old, atol=1e-9)  # the prediction, not the spike
    step(idk, context, {"ee_accel": f0})
    assert outputs(idk, context, "gated")[0][0] == 0.0
    # A persistent change of 3 m/s² per axis (a real event): M rejections, then through.
    f1 = f0 + 3.0
    _, b_new = chain.constraint(q, v, f1)
    flags = []
    for _ in range(M + 4):
        step(idk, context, {"ee_accel": f1})
        a, gated = outputs(idk, context, "a_estimate", "gated")
        flags.append(gated[0])
        np.testing.assert_allclose(A @ a, b_old if gated[0] else b_new, atol=1e-9)
    assert flags == [1.0] * M + [0.0] * 4
    # With the gate off the same stage never flags.
    ctx_ref = idk_ref.CreateDefaultContext()
    step(idk_ref, ctx_ref, {"q_rough": q, "v_rough": v, "ee_accel": spike}, steps=3)
    assert outputs(idk_ref, ctx_ref, "gated")[0][0] == 0.0


def test_saturated_axis_is_flagged_and_used_as_a_bound():
    """An axis within one LSB of the full scale is flagged; a prediction inside the rail
    leaves the clipped reading in use (the output equals the detection-off stage's), one
    beyond the rail replaces it on that axis only."""
    ref = Reference("fanuc_m16ib20", MOUNT)
    q, v, vdot = random_state(12)
    f = ref.specific_force_S(q, v, vdot)
    full_scale, lsb = abs(f[0]) + 0.5, 0.01
    systems = [InverseDifferentialKinematics(
        config=IdkConfig(accel=MOUNT, accel_full_scale=fs, accel_lsb=lsb,
                         gate=ConstraintGateConfig(threshold=0.0)), time_step=DT)
        for fs in (full_scale, 0.0)]
    contexts = [s.CreateDefaultContext() for s in systems]
    pinned = f.copy()
    pinned[0] = np.sign(f[0]) * (full_scale - 0.5 * lsb)  # within one LSB of the rail
    below = pinned.copy()
    below[0] = np.sign(f[0]) * (full_scale - 1.5 * lsb)  # more than one LSB below: trusted
    for s, c in zip(systems, contexts):
        step(s, c, {"q_rough": q, "v_rough": v, "ee_accel": f}, steps=3)
    for s, c in zip(systems, contexts):
        step(s, c, {"ee_accel": below})
    assert outputs(systems[0], contexts[0], "saturated")[0][0] == 0.0
    # The previous estimate predicts |f_x| = |f[0]| < the rail: the rail reading is used.
    for s, c in zip(systems, contexts):
        step(s, c, {"ee_accel": pinned})
    (a, sat, valid), (a_off, sat_off) = (outputs(systems[0], contexts[0], "a_estimate",
                                                 "saturated", "sample_valid"),
                                         outputs(systems[1], contexts[1], "a_estimate",
                                                 "saturated"))
    assert sat[0] == 1.0 and sat_off[0] == 0.0 and valid[0] == 1.0
    np.testing.assert_array_equal(a, a_off)
    # A rail below the predicted |f_x|: the x axis takes the prediction, y and z the reading.
    low = InverseDifferentialKinematics(
        config=IdkConfig(accel=MOUNT, accel_full_scale=abs(f[0]) - 1.0, accel_lsb=lsb,
                         gate=ConstraintGateConfig(threshold=0.0)), time_step=DT)
    c = low.CreateDefaultContext()
    step(low, c, {"q_rough": q, "v_rough": v, "ee_accel": f}, steps=3)
    a_prev = outputs(low, c, "a_estimate")[0]
    clipped = f.copy()
    clipped[0] = np.sign(f[0]) * (abs(f[0]) - 1.0)
    step(low, c, {"ee_accel": clipped})
    a, sat = outputs(low, c, "a_estimate", "saturated")
    assert sat[0] == 1.0
    A, b_pred = low.chain.constraint(q, v, f)  # the prediction of x from a_prev reads f_x
    R_JS = low.chain.arrays[5]
    f_pred_x = (R_JS.T @ (A @ a_prev + (R_JS @ f - b_pred)))[0]
    expected_f = clipped.copy()
    expected_f[0] = f_pred_x
    _, b_expected = low.chain.constraint(q, v, expected_f)
    np.testing.assert_allclose(A @ a, b_expected, atol=1e-9)


@pytest.mark.parametrize("config, match", [
    (IdkConfig(accel=MOUNT, gate=ConstraintGateConfig(sigma=0.0)), r"idk\.gate\.sigma"),
    (IdkConfig(accel=MOUNT, gate=ConstraintGateConfig(max_consecutive_rejections=0)),
     r"idk\.gate\.max_consecutive_rejections"),
    (IdkConfig(accel=MOUNT, accel_full_scale=-1.0), r"idk\.accel_full_scale"),
    (IdkConfig(accel=MOUNT, accel_full_scale=1.0, accel_lsb=2.0), r"idk\.accel_lsb"),
])
def test_bad_gate_and_saturation_config_names_the_field(config, match):
    with pytest.raises(ConfigError, match=match):
        InverseDifferentialKinematics(config=config, time_step=DT)


# The square path: the gate against 10 σ spikes on 0.5 % of the samples.
@pytest.fixture(scope="module")
def square_path():
    scenario = load_scenario("ideal")
    log = simulate(scenario)
    spiky, record = apply_faults({"ee_accel": log.channels["ee_accel"]}, log.t,
                                 FaultConfig(accel_spike_fraction=0.005,
                                             accel_spike_sigma=10.0, seed=2),
                                 sensor_config=scenario.sensors_seeded)
    return log, spiky["ee_accel"], record["accel_spike"]


def with_gate(gate: ConstraintGateConfig) -> EstimatorConfig:
    config = configure_for_scenario(EstimatorConfig(), load_scenario("ideal"))
    return dc.replace(config, idk=dc.replace(config.idk, gate=gate))


def run_core(channels: dict, *, config: EstimatorConfig, prefilter: bool) -> dict:
    """The fused estimator stepped over sensor ``channels`` (T rows each) after the warm start
    of diagrams.run_estimation (three settling steps on the first sample, KKF not run);
    returns output name -> (T, size)."""
    core = LoadSideEstimatorCore(config=config, time_step=DT, prefilter=prefilter)
    context = core.CreateDefaultContext()
    Y = context.get_discrete_state(0).get_value().copy()
    X = context.get_discrete_state(1).get_value().copy()
    first = {name: x[0] for name, x in channels.items()}
    for _ in range(3):
        core.step(Y, X, first, run_kkf=False)
    T = next(iter(channels.values())).shape[0]
    rows = np.empty((T, Y.size))
    for k in range(T):
        core.step(Y, X, {name: x[k] for name, x in channels.items()})
        rows[k] = Y
    return {name: rows[:, s] for name, s in core.output_slices.items()}


def sensor_channels(log: Log, accel: np.ndarray) -> dict:
    return {"motor_position": log.channels["motor_position"],
            "motor_torque": log.channels["motor_torque"], "ee_accel": accel}


def test_gate_on_the_square_path_removes_spikes_and_leaves_the_clean_run(square_path):
    """Unfiltered (the IDK on raw readings): every spike is rejected, the spikes' effect on
    q̂̈_l at the spiked samples shrinks at least 3x, and the clean run keeps its error (1 %).
    Behind the online 100 Hz prefilter the gate rejects nothing, and the clean run is the
    gate-off run exactly."""
    log, spiky, spiked = square_path
    truth = log.channels["a_load"]
    late = log.t >= 0.6
    off, on = ConstraintGateConfig(threshold=0.0), ConstraintGateConfig()
    runs = {(g, d): run_core(sensor_channels(log, accel), config=with_gate(gate),
                             prefilter=False)
            for g, gate in (("off", off), ("on", on))
            for d, accel in (("clean", log.channels["ee_accel"]), ("spiky", spiky))}

    def rms(x, mask=late):
        return float(np.sqrt(np.mean(x[mask] ** 2)))

    gated = {key: r["idk_gated"][:, 0] > 0.5 for key, r in runs.items()}
    assert not gated["off", "spiky"].any()
    assert gated["on", "spiky"][spiked].all()
    assert gated["on", "clean"].mean() < 0.01
    clean_a = runs["off", "clean"]["a_estimate"]
    effect = {g: rms(runs[g, "spiky"]["a_estimate"] - clean_a, spiked) for g in ("off", "on")}
    assert effect["on"] < effect["off"] / 3.0, effect
    err = {key: rms(r["a_estimate"] - truth) for key, r in runs.items()}
    assert err["on", "clean"] <= 1.01 * err["off", "clean"], err
    assert err["on", "spiky"] <= err["off", "spiky"], err
    clean = sensor_channels(log, log.channels["ee_accel"])
    filtered = run_core(clean, config=with_gate(on), prefilter=True)
    filtered_off = run_core(clean, config=with_gate(off), prefilter=True)
    assert not filtered["idk_gated"].any()
    for name in ("a_estimate", "q_estimate", "v_estimate"):
        np.testing.assert_array_equal(filtered[name], filtered_off[name], name)


def test_fused_estimator_flags_a_saturated_raw_reading(square_path):
    """A range below the path's peaks: ``accel_saturated`` is exactly the clipped samples
    (the raw reading is tested, before the prefilter)."""
    log, _, _ = square_path
    rail = 2.0 * 9.80665
    clipped, record = apply_faults({"ee_accel": log.channels["ee_accel"][:2000]},
                                   log.t[:2000], FaultConfig(accel_saturation_range=rail),
                                   sensor_config=load_scenario("ideal").sensors_seeded)
    assert record["accel_clipped"].sum() > 10
    config = configure_for_scenario(EstimatorConfig(), load_scenario("ideal"))
    config = dc.replace(config, idk=dc.replace(config.idk, accel_full_scale=rail))
    channels = {name: x[:2000] for name, x in sensor_channels(log, log.channels["ee_accel"])
                .items()}
    channels["ee_accel"] = clipped["ee_accel"]
    flags = run_core(channels, config=config, prefilter=True)["accel_saturated"][:, 0]
    np.testing.assert_array_equal(np.array(flags) > 0.5, record["accel_clipped"])
