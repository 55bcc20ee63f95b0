"""The motor-side controller on a rigid plant with rotors (exact model) and on the elastic one."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Gain, LogVectorOutput, MatrixGain, ZeroOrderHold

from drake_jointest.config import load_config
from drake_jointest.control.controller import (
    AddMotorSideController,
    ControllerConfig,
    design_gains,
)
from drake_jointest.control.source import AddJointTrajectorySource
from drake_jointest.control.trajectory import MakeSquarePathTrajectory, SquarePathConfig
from drake_jointest.plant.drives import DriveParameters, load_drive_parameters
from drake_jointest.plant.elastic import AddElasticRobot, RobotConfig
from drake_jointest.plant.models import model_path
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.station.scenario import Scenario
from drake_jointest.validation import ConfigError

H = 1e-3
N = np.array([150.0, 160.0, 120.0, 80.0, 80.0, 50.0])
J_M = np.array([1.2e-3, 1.2e-3, 5.3e-4, 2.6e-4, 2.6e-4, 2.6e-4])
# Rigid drives: no deflection, no friction; the test plant below has exactly these rotors.
RIGID_DRIVES = DriveParameters(
    gear_ratio=list(N), motor_inertia=list(J_M), motor_damping=[0.0] * 6,
    motor_coulomb=[0.0] * 6, joint_stiffness=[1e12] * 6, joint_damping=[0.0] * 6,
    load_damping=[0.0] * 6, load_coulomb=[0.0] * 6)


@pytest.fixture(scope="module")
def rigid():
    return MakeRigidRobot("fanuc_m16ib20")


@pytest.fixture(scope="module")
def trajectory(rigid):
    config = SquarePathConfig(static_time=0.05, corner_dwell=0.05, final_hold=0.1)
    return MakeSquarePathTrajectory(config, robot=rigid, time_step=H)


def track_on_rigid_plant(rigid, trajectory, config):
    """Closes the loop on an independent rigid plant whose actuators carry the rotors
    (Drake adds N²J_m to the mass matrix); returns max |q − q_d| per joint."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(H))
    Parser(plant).AddModels(str(model_path("fanuc_m16ib20")))
    for i in range(6):
        actuator = plant.AddJointActuator(f"a{i}", plant.GetJointByName(f"joint_{i + 1}"))
        actuator.set_default_gear_ratio(N[i])
        actuator.set_default_rotor_inertia(J_M[i])
    plant.Finalize()
    source = AddJointTrajectorySource(builder, trajectory=trajectory)
    controller = AddMotorSideController(builder, robot=rigid, drives=RIGID_DRIVES,
                                        config=config, q_nominal=trajectory.q[0])
    # Encoder: q_m = N q, sampled (like the sensor bus); actuation: N τ_m at the joint.
    encoder = builder.AddSystem(MatrixGain(np.hstack([np.diag(N), np.zeros((6, 6))])))
    hold = builder.AddSystem(ZeroOrderHold(H, 6))
    gear = builder.AddSystem(Gain(N))
    builder.Connect(plant.get_state_output_port(), encoder.get_input_port())
    builder.Connect(encoder.get_output_port(), hold.get_input_port())
    builder.Connect(hold.get_output_port(), controller.GetInputPort("motor_position"))
    for name in ("q_desired", "v_desired", "a_desired"):
        builder.Connect(source.GetOutputPort(name), controller.GetInputPort(name))
    builder.Connect(controller.GetOutputPort("motor_torque"), gear.get_input_port())
    builder.Connect(gear.get_output_port(), plant.get_actuation_input_port())
    log = LogVectorOutput(plant.get_state_output_port(), builder, H)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), trajectory.q[0])
    hold.GetMyMutableContextFromRoot(context).SetDiscreteState(N * trajectory.q[0])
    simulator.AdvanceTo(trajectory.duration)
    q = log.FindLog(context).data()[:6].T
    return np.max(np.abs(q - trajectory.q[:len(q)]), axis=0)


def test_feedforward_makes_rigid_tracking_near_exact(rigid, trajectory):
    with_ff = track_on_rigid_plant(rigid, trajectory, ControllerConfig())
    without = track_on_rigid_plant(rigid, trajectory, ControllerConfig(feedforward=False))
    # Inverse dynamics + rotor inertia: sub-mrad on a 1.7 g path (one period of delay left).
    assert np.all(with_ff < 5e-4), with_ff
    # The PD alone lags by several mrad: the feed-forward removes > 90 % of the error.
    assert np.max(without) > 10 * np.max(with_ff)


def test_gains_follow_the_bandwidth_on_the_reflected_inertia(rigid):
    q0 = np.array([0.0, 0.3, -0.3, 0.0, -1.27, 0.0])
    config = ControllerConfig(bandwidth_hz=[5.0, 10.0, 10.0, 15.0, 15.0, 15.0],
                              damping_ratio=[0.7], integral_hz=1.0)
    gains = design_gains(config, robot=rigid, drives=RIGID_DRIVES, q_nominal=q0)
    # Each loop, closed on the inertia it was designed on, J s² + K_d s + K_p, has the
    # requested natural frequency and damping (roots of the characteristic polynomial).
    w = 2 * np.pi * np.array(config.bandwidth_hz)
    for i in range(6):
        roots = np.roots([gains.inertia[i], gains.kd[i], gains.kp[i]])
        np.testing.assert_allclose(np.abs(roots), w[i], rtol=1e-9)
        np.testing.assert_allclose(-roots.real / np.abs(roots), 0.7, rtol=1e-9)
    np.testing.assert_allclose(gains.ki, gains.kp * 2 * np.pi * 1.0)
    # The inertia is the rotor plus the link's diagonal inertia reflected through the gear.
    context = rigid.plant.CreateDefaultContext()
    rigid.plant.SetPositions(context, q0)
    M = rigid.plant.CalcMassMatrixViaInverseDynamics(context)
    np.testing.assert_allclose(gains.inertia, J_M + np.diag(M) / N**2, rtol=1e-12)


def test_deflection_compensation_puts_the_load_on_target_at_rest(rigid):
    """On the elastic plant at rest, the load settles at q_d only with K_J⁻¹G in θ_d."""
    q_d = np.array([0.0, 0.3, -0.3, 0.0, -1.27, 0.0])
    drives = load_drive_parameters("fanuc_m16ib20")
    config = SquarePathConfig(static_time=1.5, corner_dwell=0.0, final_hold=0.0)
    trajectory = MakeSquarePathTrajectory(config, robot=rigid, time_step=H)
    static = dc.replace(trajectory, q=np.repeat(q_d[None], len(trajectory.t), 0),
                        v=np.zeros_like(trajectory.v), a=np.zeros_like(trajectory.a))
    errors = {}
    for compensate in (True, False):
        builder = DiagramBuilder()
        robot = AddElasticRobot(builder, config=RobotConfig())
        source = AddJointTrajectorySource(builder, trajectory=static)
        controller = AddMotorSideController(
            builder, robot=rigid, drives=drives, q_nominal=q_d,
            config=ControllerConfig(deflection_compensation=compensate))
        for name in ("q_desired", "v_desired", "a_desired"):
            builder.Connect(source.GetOutputPort(name), controller.GetInputPort(name))
        builder.Connect(robot.q_motor, controller.GetInputPort("motor_position"))
        builder.Connect(controller.GetOutputPort("motor_torque"), robot.motor_torque_input)
        log = LogVectorOutput(robot.q_load, builder, H)
        diagram = builder.Build()
        simulator = Simulator(diagram)
        context = simulator.get_mutable_context()
        # Start with the motors at N q_d (no deflection): the arm sags, the loop reacts.
        robot.set_state(robot.plant.GetMyMutableContextFromRoot(context), q_load=q_d,
                        q_motor=N * q_d)
        simulator.AdvanceTo(1.5)
        q_l = log.FindLog(context).data()[:, -300:].mean(axis=1)   # the last 0.3 s
        errors[compensate] = q_l - q_d
    # Independent check of the sag: K_J δ = G at rest, from the rigid plant's gravity.
    context = rigid.plant.CreateDefaultContext()
    rigid.plant.SetPositions(context, q_d)
    sag = rigid.plant.CalcGravityGeneralizedForces(context) / drives.arrays()["joint_stiffness"]
    # Without compensation the motor holds θ = q_d, so the load sits at q_d + τ_g/K_J
    # (Drake's τ_g = −G): the gravity feed-forward leaves the PD no static error.
    np.testing.assert_allclose(errors[False][1:3], sag[1:3], rtol=0.05)
    assert np.max(np.abs(errors[True])) < 0.05 * np.max(np.abs(sag))


@pytest.mark.parametrize("yaml, field", [
    ("rate_hz: 0.0", r"controller\.rate_hz.*0\.0"),
    ("bandwidth_hz: [10.0, -1.0]", r"controller\.bandwidth_hz\[1\].*-1\.0"),
    ("damping_ratio: [0.0]", r"controller\.damping_ratio.*0\.0"),
    ("bandwidth_hz: [400.0]", r"controller\.bandwidth_hz = 400\.0"),
    ("velocity_filter_hz: -5.0", r"controller\.velocity_filter_hz.*-5\.0"),
    ("torque_limit: [0.0]", r"controller\.torque_limit.*0\.0"),
    ("bandwith_hz: [10.0]", r"bandwith_hz"),
])
def test_bad_controller_values_are_refused(yaml, field):
    # As part of a scenario, the field is named with its path.
    with pytest.raises(ConfigError, match=field):
        load_config(Scenario, data="controller:\n  " + yaml)


def test_per_joint_list_of_wrong_length_is_refused(rigid):
    config = ControllerConfig(bandwidth_hz=[10.0, 10.0])
    with pytest.raises(ConfigError, match=r"controller\.bandwidth_hz must have 1 or 6"):
        AddMotorSideController(DiagramBuilder(), robot=rigid, drives=RIGID_DRIVES,
                               config=config)


def test_bandwidth_too_high_for_the_rotor_is_refused(rigid):
    # 100 Hz on the wrist: K_d h / J_m > 1 at 1 kHz.
    with pytest.raises(ConfigError, match=r"controller\.bandwidth_hz: joint \d"):
        design_gains(ControllerConfig(bandwidth_hz=[100.0]), robot=rigid,
                     drives=RIGID_DRIVES, q_nominal=np.zeros(6))


def test_precomputed_reference_equals_the_input_driven_controller(rigid, trajectory):
    """With ``trajectory`` the controller looks its reference up by tick; on the elastic plant
    its torques and motor reference equal those of the controller fed by the trajectory
    source, bit for bit, and reference_table equals reference() row by row."""
    drives = load_drive_parameters("fanuc_m16ib20")
    short = dc.replace(trajectory, t=trajectory.t[:150], q=trajectory.q[:150],
                       v=trajectory.v[:150], a=trajectory.a[:150])
    logs = {}
    for precomputed in (False, True):
        builder = DiagramBuilder()
        robot = AddElasticRobot(builder, config=RobotConfig())
        controller = AddMotorSideController(
            builder, robot=rigid, drives=drives, config=ControllerConfig(),
            q_nominal=short.q[0], trajectory=short if precomputed else None)
        if not precomputed:
            source = AddJointTrajectorySource(builder, trajectory=short)
            for name in ("q_desired", "v_desired", "a_desired"):
                builder.Connect(source.GetOutputPort(name), controller.GetInputPort(name))
        builder.Connect(robot.motor_angle, controller.GetInputPort("motor_position"))
        builder.Connect(controller.GetOutputPort("motor_torque"), robot.motor_torque_input)
        sinks = [LogVectorOutput(controller.GetOutputPort(name), builder, H)
                 for name in ("motor_torque", "motor_reference")]
        simulator = Simulator(builder.Build())
        context = simulator.get_mutable_context()
        q_m, _ = robot.static_equilibrium(short.q[0])
        robot.set_state(robot.plant.GetMyMutableContextFromRoot(context), q_load=short.q[0],
                        q_motor=q_m)
        simulator.AdvanceTo(0.2)   # beyond the last sample: both hold it
        logs[precomputed] = [s.FindLog(context).data() for s in sinks]
        if precomputed:
            table = controller.table
    for a, b in zip(logs[False], logs[True]):
        np.testing.assert_array_equal(a, b)
    for k in (0, 77, 149):
        theta_d, tau_ff = controller.reference(short.q[k], short.v[k], short.a[k])
        np.testing.assert_array_equal(table.feedforward[k], tau_ff)
        np.testing.assert_array_equal(table.motor_reference[k], controller.last_reference())
    with pytest.raises(ConfigError, match="time_step"):
        AddMotorSideController(DiagramBuilder(), robot=rigid, drives=drives,
                               config=ControllerConfig(),
                               trajectory=dc.replace(short, time_step=2 * H))


def test_trajectory_source_holds_sample_k_on_each_step_and_the_last_after_the_end(trajectory):
    """Sample k = floor(t / h) on [t_k, t_(k+1)), exactly at the ticks k·h Drake's periodic
    events use (where k·h / h may round below k), and the last sample after the end."""
    from drake_jointest.control.source import JointTrajectorySource

    source = JointTrajectorySource(trajectory=trajectory)
    context = source.CreateDefaultContext()
    T = len(trajectory.t)
    ports = [source.GetOutputPort(name) for name in ("q_desired", "v_desired", "a_desired")]
    for k in [0, 1, 3, 29, 1000, T // 2, T - 1]:
        for t, expected in ((k * H, k), (k * H + 0.5 * H, k), ((k + 1) * H - 1e-3 * H, k)):
            context.SetTime(t)
            for port, values in zip(ports, (trajectory.q, trajectory.v, trajectory.a)):
                np.testing.assert_array_equal(port.Eval(context),
                                              values[min(expected, T - 1)])
    context.SetTime(T * H + 1.0)
    np.testing.assert_array_equal(ports[0].Eval(context), trajectory.q[-1])
    assert not source.HasAnyDirectFeedthrough()
