"""The elastic-joint plant: eq. (1)-(2) exactly, equilibrium, resonance, energy, ground truth."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.geometry import Role, SceneGraph
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_jointest.config import load_config
from drake_jointest.plant.drives import load_drive_parameters
from drake_jointest.plant.elastic import AddElasticRobot, RobotConfig
from drake_jointest.plant.models import MODELS_DIR
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError, DataError

SINGLE_JOINT = str(MODELS_DIR / "single_joint" / "single_joint.urdf")


def frictionless(model, **overrides):
    """The model's drives with every damping and friction term zero, then ``overrides``."""
    d = load_drive_parameters(model)
    zero = [0.0] * d.num_joints
    return dc.replace(d, motor_damping=zero, motor_coulomb=zero, joint_damping=zero,
                      load_damping=zero, load_coulomb=zero, **overrides)


def build(config, tau=None, wrench=None):
    """Robot + constant motor torque (+ constant TCP wrench); returns robot, simulator,
    plant context."""
    builder = DiagramBuilder()
    robot = AddElasticRobot(builder, config=config)
    tau = np.zeros(robot.num_joints) if tau is None else tau
    source = builder.AddSystem(ConstantVectorSource(np.asarray(tau, dtype=float)))
    builder.Connect(source.get_output_port(), robot.motor_torque_input)
    if wrench is not None:
        w = builder.AddSystem(ConstantVectorSource(np.asarray(wrench, dtype=float)))
        builder.Connect(w.get_output_port(), robot.f_ext_input)
    simulator = Simulator(builder.Build())
    return robot, simulator, robot.plant.GetMyContextFromRoot(simulator.get_mutable_context())


def rigid_gravity(model, q_l):
    """Drake's gravity generalized force τ_g(q_l) of the rigid plant (G = −τ_g)."""
    rigid = MakeRigidRobot(model)
    context = rigid.plant.CreateDefaultContext()
    rigid.plant.SetPositions(context, q_l)
    return rigid.plant, context, rigid.plant.CalcGravityGeneralizedForces(context)


def test_mass_matrix_is_rigid_link_plus_reflected_rotor():
    """In [q_l; θ] the plant's inertia is blockdiag(M_l(q_l), N² J_m): the rotor chain adds
    exactly the reflected inertia of eq. (2) and nothing else."""
    robot, _, context = build(RobotConfig(model="fanuc_m16ib20"))
    q_l = np.array([0.3, -0.4, 0.5, 0.2, -0.7, 0.9])
    robot.set_state(context, q_load=q_l, q_motor=robot.drives.arrays()["gear_ratio"] * q_l)
    c = robot.coordinates
    T = c.load_motor_jacobian()  # [q_l; θ] = T q, T invertible
    Tinv = np.linalg.inv(T)
    M_spong = Tinv.T @ robot.plant.CalcMassMatrix(context) @ Tinv
    rigid = MakeRigidRobot("fanuc_m16ib20")
    rc = rigid.plant.CreateDefaultContext()
    rigid.plant.SetPositions(rc, q_l)
    p = robot.drives.arrays()
    expected = np.zeros((12, 12))
    expected[:6, :6] = rigid.plant.CalcMassMatrix(rc)
    expected[6:, 6:] = np.diag(p["gear_ratio"]**2 * p["motor_inertia"])
    np.testing.assert_allclose(M_spong, expected, atol=1e-10)


def test_each_step_satisfies_eq1_and_eq2():
    """Each step obeys eq. (2) at the motor, J_m q̈_m + D_m q̇_m + F_mc tanh(q̇_m/(N v_s)) =
    τ_m − N⁻¹[K_J(N⁻¹q_m − q_l) + D_J(N⁻¹q̇_m − q̇_l)], and eq. (1) at the link with the
    rigid plant's M_l, C, G (inverse dynamics), under Drake's discretization: springs,
    friction, gravity and Coriolis at the step start, joint damping at the step end,
    q̈ = Δq̇/h. This pins the gear ratio's place and every sign."""
    config = RobotConfig(model="planar_2link")
    tau = np.array([0.3, -0.2])
    robot, simulator, context = build(config, tau=tau)
    robot.set_state(context, q_load=[0.2, -0.3], q_motor=[21.0, -29.0], v_load=[0.5, -1.0],
                    v_motor=[40.0, -90.0])
    p, h, v_s = robot.drives.arrays(), config.time_step, config.friction_velocity_scale
    N, K, D_J = p["gear_ratio"], p["joint_stiffness"], p["joint_damping"]
    rigid = MakeRigidRobot("planar_2link")
    rc = rigid.plant.CreateDefaultContext()
    c = robot.coordinates
    history = []
    for k in range(30):
        if k:
            simulator.AdvanceTo(k * h)
        x = robot.plant.GetPositionsAndVelocities(context)
        history.append((c.load(x[:4]), c.motor(x[:4]), c.load(x[4:]), c.motor(x[4:])))
    for (ql0, qm0, vl0, vm0), (_, _, vl1, vm1) in zip(history[:-1], history[1:]):
        reducer = K * (qm0 / N - ql0) + D_J * (vm1 / N - vl1)
        lhs2 = (p["motor_inertia"] * (vm1 - vm0) / h + p["motor_damping"] * vm1
                + p["motor_coulomb"] * np.tanh(vm0 / (N * v_s)))
        np.testing.assert_allclose(lhs2, tau - reducer / N, rtol=1e-9, atol=1e-9)  # eq. (2)
        rigid.plant.SetPositions(rc, ql0)
        rigid.plant.SetVelocities(rc, vl0)
        # M_l q̈_l + C q̇_l + G(q_l): inverse dynamics with the force elements (gravity).
        forces = MultibodyForces(rigid.plant)
        rigid.plant.CalcForceElementsContribution(rc, forces)
        lhs1 = (rigid.plant.CalcInverseDynamics(rc, (vl1 - vl0) / h, forces)
                + p["load_damping"] * vl0 + p["load_coulomb"] * np.tanh(vl0 / v_s))
        np.testing.assert_allclose(lhs1, reducer, rtol=1e-8, atol=1e-8)  # eq. (1)


@pytest.mark.parametrize("model,q_l", [
    ("fanuc_m16ib20", [0.0, 0.3, -0.3, 0.0, -1.27, 0.0]),
    ("planar_2link", [0.4, -0.7])])
def test_static_equilibrium_holds_under_gravity(model, q_l):
    q_l = np.asarray(q_l)
    robot, simulator, context = build(RobotConfig(model=model))
    q_m, tau_m = robot.static_equilibrium(q_l)
    _, _, tau_g = rigid_gravity(model, q_l)
    p = robot.drives.arrays()
    # eq. (1) at rest: K_J (N⁻¹ q_m − q_l) = G(q_l) = −τ_g; eq. (2): τ_m = N⁻¹ G.
    np.testing.assert_allclose(q_m / p["gear_ratio"] - q_l, -tau_g / p["joint_stiffness"],
                               rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(tau_m, -tau_g / p["gear_ratio"], rtol=1e-6, atol=1e-12)
    # The simulated robot (friction on) stays put with the holding torque.
    robot, simulator, context = build(RobotConfig(model=model), tau=tau_m)
    robot.set_state(context, q_load=q_l, q_motor=q_m)
    simulator.AdvanceTo(0.3)
    x = robot.plant.GetPositionsAndVelocities(context)
    c = robot.coordinates
    n = robot.plant.num_positions()
    np.testing.assert_allclose(c.load(x[:n]), q_l, atol=1e-9)
    np.testing.assert_allclose(c.motor(x[:n]), q_m, atol=1e-7)
    np.testing.assert_allclose(x[n:], 0.0, atol=1e-8)


def test_tcp_wrench_shifts_the_equilibrium_by_jacobian_transpose():
    """A constant TCP force F (world) adds J_Tᵀ F to the link side: the arm rests at q_l with
    τ_m = N⁻¹(G − J_Tᵀ F) and q_m = N(q_l + K_J⁻¹(G − J_Tᵀ F)) (J from the rigid plant)."""
    model, q_l = "planar_2link", np.array([0.4, -0.7])
    F = np.array([0.0, 0.0, 0.0, 30.0, 0.0, -20.0])  # [torque; force] at the TCP
    plant, rc, tau_g = rigid_gravity(model, q_l)
    J = plant.CalcJacobianSpatialVelocity(rc, JacobianWrtVariable.kV, plant.GetFrameByName("tcp"),
                                          np.zeros(3), plant.world_frame(), plant.world_frame())
    tau_ext = J.T @ np.concatenate([F[:3], F[3:]])  # Drake's spatial order is [rot; trans] too
    d = load_drive_parameters(model).arrays()
    N, K = d["gear_ratio"], d["joint_stiffness"]
    G = -tau_g - tau_ext
    robot, simulator, context = build(RobotConfig(model=model), tau=G / N, wrench=F)
    robot.set_state(context, q_load=q_l, q_motor=N * (q_l + G / K))
    simulator.AdvanceTo(0.2)
    q = robot.plant.GetPositions(context)
    np.testing.assert_allclose(robot.coordinates.load(q), q_l, atol=1e-9)
    assert np.linalg.norm(tau_ext) > 1.0  # the force matters at this posture


def test_single_joint_rings_at_two_mass_frequency_and_decays_at_its_rate():
    d = load_drive_parameters(SINGLE_JOINT).arrays()
    J_l = 10.0 * 0.6**2 / 3.0  # uniform rod about its end (the URDF)
    J_r = d["gear_ratio"][0]**2 * d["motor_inertia"][0]
    inv_mass = 1.0 / J_l + 1.0 / J_r
    omega = np.sqrt(d["joint_stiffness"][0] * inv_mass)
    sigma = 0.5 * d["joint_damping"][0] * inv_mass  # envelope e^{-σ t} of the deflection
    robot, simulator, context = build(RobotConfig(model=SINGLE_JOINT))
    robot.set_state(context, q_load=[0.01], q_motor=[0.0])
    h = robot.plant.time_step()
    t = np.arange(1, 1001) * h
    delta = np.empty(t.size)
    for k, tk in enumerate(t):
        simulator.AdvanceTo(tk)
        q = robot.plant.GetPositions(context)
        delta[k] = robot.coordinates.load(q)[0] - robot.coordinates.motor(q)[0] / 100.0
    # Damped period from zero crossings (linear interpolation), envelope from the peaks.
    s = np.flatnonzero(np.sign(delta[:-1]) != np.sign(delta[1:]))
    crossings = t[s] - delta[s] * h / (delta[s + 1] - delta[s])
    omega_d = np.pi / np.mean(np.diff(crossings))
    peaks = [k for k in range(1, t.size - 1)
             if abs(delta[k]) >= abs(delta[k - 1]) and abs(delta[k]) >= abs(delta[k + 1])]
    slope = np.polyfit(t[peaks], np.log(np.abs(delta[peaks])), 1)[0]
    assert np.sqrt(omega_d**2 + sigma**2) == pytest.approx(omega, rel=0.02)
    assert -slope == pytest.approx(sigma, rel=0.05)


def test_energy_is_conserved_to_first_order_without_dissipation():
    """Drake's step is symplectic Euler for the springs and gravity (explicit forces, then
    q⁺ = q + h v⁺), which conserves a modified energy H̃ = H + (h/2) vᵀ τ + O(h²) with τ the
    conservative generalized force. So |E_k − E_0| ≲ (h/2)(|P_k| + |P_0|) with P = vᵀτ, and the
    error halves with h. Checked on the swinging 2-link arm with gravity."""
    def max_error_and_bound(h):
        config = RobotConfig(model="planar_2link", drives=frictionless("planar_2link"),
                             time_step=h)
        robot, simulator, context = build(config)
        robot.set_state(context, q_load=[0.3, 0.5], q_motor=[30.5, 50.0])
        K = np.zeros(4)
        K[robot.coordinates.elastic_index] = config.drives.joint_stiffness
        E, P = [], []
        plant = robot.plant
        for k in range(int(round(1.0 / h)) + 1):
            if k:
                simulator.AdvanceTo(k * h)
            q, v = plant.GetPositions(context), plant.GetVelocities(context)
            E.append(0.5 * v @ plant.CalcMassMatrix(context) @ v
                     + plant.CalcPotentialEnergy(context))  # gravity + RevoluteSpring
            P.append(v @ (plant.CalcGravityGeneralizedForces(context) - K * q))
        E, P = np.array(E), np.abs(P)
        return np.max(np.abs(E - E[0])), np.max(h / 2 * (P + P[0]))

    err1, bound1 = max_error_and_bound(1e-3)
    err2, _ = max_error_and_bound(5e-4)
    assert err1 < 1.25 * bound1
    assert 1.7 < err1 / err2 < 2.3


def test_ground_truth_matches_plant_and_rigid_kinematics():
    """Truth outputs after each tick equal the plant's state mapped to q_l, q_m; a_load is the
    step's Δv/h; the TCP pose equals the rigid plant's forward kinematics at q_l; the TCP
    velocity and acceleration agree with finite differences."""
    config = RobotConfig(model="planar_2link")
    robot, simulator, context = build(config, tau=[0.5, -0.3])
    robot.set_state(context, q_load=[0.2, -0.3], q_motor=[20.5, -31.0])
    truth_context = robot.truth.GetMyContextFromRoot(simulator.get_mutable_context())
    rigid = MakeRigidRobot("planar_2link")
    rc = rigid.plant.CreateDefaultContext()
    tcp = rigid.plant.GetFrameByName("tcp")
    h, c = config.time_step, robot.coordinates
    rows = []
    for k in range(1, 120):
        simulator.AdvanceTo(k * h)
        x = robot.plant.GetPositionsAndVelocities(context)
        out = {name: getattr(robot, name).Eval(truth_context) for name in (
            "q_load", "v_load", "a_load", "q_motor", "v_motor", "tcp_pose", "tcp_velocity",
            "tcp_acceleration")}
        np.testing.assert_array_equal(out["q_load"], c.load(x[:4]))
        np.testing.assert_array_equal(out["v_motor"], c.motor(x[4:]))
        rigid.plant.SetPositions(rc, out["q_load"])
        X_WT = tcp.CalcPoseInWorld(rc)
        np.testing.assert_allclose(out["tcp_pose"][:3], X_WT.translation(), atol=1e-12)
        np.testing.assert_allclose(out["tcp_pose"][3:],
                                   X_WT.rotation().ToQuaternion().wxyz(), atol=1e-12)
        rows.append(out)
    v = np.array([r["v_load"] for r in rows])
    a = np.array([r["a_load"] for r in rows])
    np.testing.assert_allclose(a[1:] * h, np.diff(v, axis=0), atol=1e-15)
    p = np.array([r["tcp_pose"][:3] for r in rows])
    vt = np.array([r["tcp_velocity"][:3] for r in rows])
    at = np.array([r["tcp_acceleration"][:3] for r in rows])
    # q⁺ = q + h v⁺ (same for the TCP to first order), v⁺ = v + h a.
    np.testing.assert_allclose(np.diff(p, axis=0) / h, vt[1:], atol=2e-3 * np.abs(vt).max())
    np.testing.assert_allclose(np.diff(vt, axis=0) / h, at[1:], atol=2e-2 * np.abs(at).max())


def test_scene_graph_gets_the_visuals():
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    robot = AddElasticRobot(builder, config=RobotConfig(model="planar_2link"),
                            scene_graph=scene_graph)
    builder.Build()
    inspector = scene_graph.model_inspector()
    assert inspector.NumGeometriesWithRole(Role.kIllustration) == 2
    assert robot.plant.geometry_source_is_registered()


def test_config_loads_from_yaml_and_rejects_bad_values():
    config = load_config(RobotConfig, data="""
model: planar_2link
time_step: 0.0005
drives:
  gear_ratio: [50, 60]
  motor_inertia: [1e-4, 1e-4]
  motor_damping: [0, 0]
  motor_coulomb: [0, 0]
  joint_stiffness: [3000, 2000]
  joint_damping: [1, 1]
  load_damping: [0, 0]
  load_coulomb: [0, 0]
""")
    robot = AddElasticRobot(DiagramBuilder(), config=config)
    actuator = robot.plant.get_joint_actuator(robot.plant.GetJointActuatorIndices()[1])
    assert actuator.default_gear_ratio() == 60.0
    assert robot.plant.time_step() == 0.0005
    with pytest.raises(ConfigError, match=r"time_step.*-0\.001"):
        load_config(RobotConfig, data="time_step: -0.001\n")
    with pytest.raises(ConfigError, match="model"):
        RobotConfig(model="no_such_robot").validate("robot")
    with pytest.raises(ConfigError, match="6 revolute joints"):
        AddElasticRobot(DiagramBuilder(), config=dc.replace(config, model="fanuc_m16ib20"))
    with pytest.raises(DataError, match="q_load"):
        robot.set_state(robot.plant.CreateDefaultContext(), q_load=[0.0], q_motor=[0.0, 0.0])


def test_unstable_step_is_refused_and_the_bound_is_real():
    """ω·h just below 2 simulates boundedly; just above, AddElasticRobot refuses the config
    (the spectral radius of the discrete step exceeds 1)."""
    d = load_drive_parameters(SINGLE_JOINT).arrays()
    inv_mass = 1.0 / 1.2 + 1.0 / (d["gear_ratio"][0]**2 * d["motor_inertia"][0])

    def config(omega_h):
        K = (omega_h / 1e-3)**2 / inv_mass
        return RobotConfig(model=SINGLE_JOINT,
                           drives=frictionless(SINGLE_JOINT, joint_stiffness=[K]))

    with pytest.raises(ConfigError, match="time_step"):
        AddElasticRobot(DiagramBuilder(), config=config(2.05))
    robot, simulator, context = build(config(1.95))
    robot.set_state(context, q_load=[1e-3], q_motor=[0.0])
    simulator.AdvanceTo(0.5)
    assert np.max(np.abs(robot.plant.GetPositions(context))) < 1e-2


def test_truth_starts_initialized_and_motor_angle_is_the_current_state():
    """Initialize alone (no patching of the sampler) makes every truth output hold the initial
    plant state; ``motor_angle`` is N θ of the plant's current state at any time (between
    ticks the sampler's ``q_motor`` shows the same state: it sampled the plant output at the
    last tick, the value the encoders and the accelerometer sampled then)."""
    config = RobotConfig(model="planar_2link")
    robot, simulator, context = build(config, tau=[0.5, -0.3])
    robot.set_state(context, q_load=[0.2, -0.3], q_motor=[20.5, -31.0], v_load=[0.1, 0.2],
                    v_motor=[3.0, -4.0])
    simulator.Initialize()
    root = simulator.get_context()
    truth_context = robot.truth.GetMyContextFromRoot(root)
    angle_context = robot.motor_angle.get_system().GetMyContextFromRoot(root)
    c = robot.coordinates
    np.testing.assert_array_equal(robot.q_load.Eval(truth_context), [0.2, -0.3])
    np.testing.assert_allclose(robot.q_motor.Eval(truth_context), [20.5, -31.0], rtol=1e-15)
    np.testing.assert_allclose(robot.v_load.Eval(truth_context), [0.1, 0.2], rtol=1e-15)
    np.testing.assert_allclose(robot.motor_angle.Eval(angle_context), [20.5, -31.0],
                               rtol=1e-15)
    start = robot.motor_angle.Eval(angle_context).copy()
    simulator.AdvanceTo(10.5 * config.time_step)
    now = c.motor(robot.plant.GetPositions(context))
    assert np.max(np.abs(now - start)) > 1e-3    # it moved
    np.testing.assert_array_equal(robot.motor_angle.Eval(angle_context), now)
    np.testing.assert_array_equal(robot.q_motor.Eval(truth_context), now)


def test_truth_values_of_logged_samples_equal_its_ports():
    """ElasticRobotTruth.values (the vectorized map simulation.collect_log applies to the
    logged samples) gives what the ports give for the same sampled state: the joint maps
    exactly, the TCP (product of exponentials) within 1e-12 of Drake's Jacobian/bias."""
    builder = DiagramBuilder()
    robot = AddElasticRobot(builder, config=RobotConfig(model="fanuc_m16ib20"))
    truth = robot.truth
    context = truth.CreateDefaultContext()
    nq = robot.plant.num_positions()
    samples = np.random.default_rng(4).uniform(-2.0, 2.0, (25, 3 * nq))
    batch = truth.values(samples)
    for k, x in enumerate(samples):
        truth.GetInputPort("sample").FixValue(context, x)
        for name in truth._NAMES:
            port = truth.GetOutputPort(name).Eval(context)
            if name.startswith("tcp"):
                np.testing.assert_allclose(batch[name][k], port, rtol=0, atol=1e-12 * max(
                    1.0, np.abs(port).max()), err_msg=name)
            else:
                np.testing.assert_array_equal(batch[name][k], port, err_msg=name)
