"""InverseDifferentialKinematics (Chen & Tomizuka 2014 eq. 12-16): kinematics against finite
differences, eq. (15) against an independent KKT solve, statics end to end, singularities,
bad input."""

import numpy as np
import pytest
import scipy.optimize
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_jointest.estimators.idk import (AddInverseDifferentialKinematics,
                                           ConnectRoughEstimates, DampingConfig, IdkConfig,
                                           InverseDifferentialKinematics, SensorMount)
from drake_jointest.estimators.rough import AddMotorSideRoughEstimator, RoughEstimatorConfig
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError
from test_rough import DT, fanuc_test_drives, outputs, static_equilibrium, step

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
        config=IdkConfig(model=model, accel=mount, damping=DampingConfig(**damping)),
        time_step=DT)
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
])
def test_bad_config_raises_config_error(config, match):
    with pytest.raises(ConfigError, match=match):
        InverseDifferentialKinematics(config=config, time_step=DT)


def test_wrong_port_size_is_refused_when_connecting():
    builder = DiagramBuilder()
    idk = AddInverseDifferentialKinematics(builder, config=IdkConfig(), time_step=DT)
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
