"""Accelerometer and gyroscope readings against independently computed kinematics.

Free motion: a swinging 2-link arm (continuous plant, so the sensors and a state sampler at
the same tick see exactly the same state); the reference specific force uses forward dynamics
vdot = M^-1 (tau_g - C v) and the point Jacobian J_S vdot + Jdot_S v, not Drake's
Accelerometer. At rest: the discrete FANUC plant with locked joints reads R_SW g_up.
"""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.plant.models import model_path
from drake_jointest.sensors import (
    AccelerometerConfig,
    AddDiscreteSensor,
    AddSensors,
    ImuConfig,
    LinkImusConfig,
    SensorsConfig,
    angular_velocity_S,
    sampled_values,
    specific_force_S,
    white_noise_std,
)

EE_RATE = 1000.0
IMU_RATE = 200.0
EE = dict(body="link_2", xyz=[0.3, 0.02, -0.04], rpy=[0.3, -0.2, 0.9])
# Sensor z along the joint axis (base +y): Ry(p) Rx(-pi/2) e_z = e_y for any pitch p.
IMUS = [dict(body="link_1", xyz=[0.2, 0.0, 0.03], rpy=[-math.pi / 2, 0.0, 0.0]),
        dict(body="link_2", xyz=[0.1, 0.01, 0.0], rpy=[-math.pi / 2, 0.4, 0.0])]
GYRO_BIAS = [0.01, -0.02]


def _noise_free_imu(spec: dict, bias: float) -> ImuConfig:
    return ImuConfig(**spec, gyro_noise_density=0.0, gyro_bias_random_walk=0.0,
                     gyro_initial_bias=bias, gyro_range=1e6, gyro_resolution=0.0,
                     accel_noise_density=[0.0, 0.0, 0.0], accel_range=1e6,
                     accel_resolution=0.0)


def _plant(builder, model: str, time_step: float):
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=time_step), builder)
    Parser(plant).AddModels(str(model_path(model)))
    plant.Finalize()
    return plant


@pytest.fixture(scope="module")
def swinging():
    """0.4 s of a 2-link arm released with velocity; logs of every sensor and the state."""
    builder = DiagramBuilder()
    plant = _plant(builder, "planar_2link", 0.0)
    config = SensorsConfig(
        ee_accel=AccelerometerConfig(**EE, noise_density=0.0, range=1e6, rate_hz=EE_RATE),
        link_imus=LinkImusConfig(imus=[_noise_free_imu(s, b) for s, b in zip(IMUS, GYRO_BIAS)],
                                 rate_hz=IMU_RATE))
    bus = AddSensors(builder, plant=plant, config=config)
    state = AddDiscreteSensor(builder, name="state_sampler",
                              num_inputs=plant.num_multibody_states(), rate_hz=EE_RATE)
    builder.Connect(plant.get_state_output_port(), state.get_input_port())
    logs = {key: LogVectorOutput(port, builder, publish_period=1.0 / rate)
            for key, port, rate in [("ee_accel", bus.ports["ee_accel"], EE_RATE),
                                    ("link_gyro", bus.ports["link_gyro"], IMU_RATE),
                                    ("link_accel", bus.ports["link_accel"], IMU_RATE),
                                    ("x", state.get_output_port(), EE_RATE)]}
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(context),
                                    [0.3, -0.6, 1.0, -2.0])
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    simulator.AdvanceTo(0.4)
    data = {key: sampled_values(log.FindLog(context)) for key, log in logs.items()}
    return plant, data


def _reference(plant, x: np.ndarray, spec: dict):
    """(f_S, w_WS_S) from forward dynamics and the point Jacobian, independent of the
    sensors."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(ctx, x)
    v = x[plant.num_positions():]
    M = plant.CalcMassMatrix(ctx)
    vdot = np.linalg.solve(M, plant.CalcGravityGeneralizedForces(ctx) - plant.CalcBiasTerm(ctx))
    frame_B = plant.GetBodyByName(spec["body"]).body_frame()
    world = plant.world_frame()
    p_BS = np.array(spec["xyz"])
    J_S = plant.CalcJacobianTranslationalVelocity(ctx, JacobianWrtVariable.kV, frame_B, p_BS,
                                                  world, world)
    Jdot_v = plant.CalcBiasTranslationalAcceleration(ctx, JacobianWrtVariable.kV, frame_B,
                                                     p_BS, world, world)[:, 0]
    a_WS_W = J_S @ vdot + Jdot_v
    R_WS = (plant.CalcRelativeRotationMatrix(ctx, world, frame_B)
            @ RollPitchYaw(spec["rpy"]).ToRotationMatrix())
    g_W = np.array([0.0, 0.0, -9.81])
    Jw = plant.CalcJacobianAngularVelocity(ctx, JacobianWrtVariable.kV, frame_B, world, world)
    return R_WS.inverse() @ (a_WS_W - g_W), R_WS.inverse() @ (Jw @ v), (ctx, vdot)


def test_ee_accelerometer_matches_independent_kinematics(swinging):
    plant, data = swinging
    t, f = data["ee_accel"]
    _, x = data["x"]
    ref = np.array([_reference(plant, x[:, n], EE)[0] for n in range(t.size)]).T
    assert np.ptp(ref, axis=1).max() > 5.0  # the arm really swings: not a rest reading
    np.testing.assert_allclose(f, ref, rtol=0, atol=1e-9)


def test_pure_readings_match_independent_kinematics(swinging):
    plant, data = swinging
    _, x = data["x"]
    body = plant.GetBodyByName(EE["body"])
    X_BS = RigidTransform(RollPitchYaw(EE["rpy"]), EE["xyz"])
    for n in (0, 57, 311):
        f_ref, w_ref, (ctx, vdot) = _reference(plant, x[:, n], EE)
        np.testing.assert_allclose(
            specific_force_S(plant, ctx, body=body, X_BS=X_BS, vdot=vdot), f_ref, atol=1e-10)
        np.testing.assert_allclose(angular_velocity_S(plant, ctx, body=body, X_BS=X_BS), w_ref,
                                   atol=1e-12)


def test_link_gyros_read_absolute_link_rate_plus_bias(swinging):
    plant, data = swinging
    t, gyro = data["link_gyro"]
    _, x = data["x"]
    x_imu = x[:, ::round(EE_RATE / IMU_RATE)][:, :t.size]  # state at the IMU ticks
    v1, v2 = x_imu[2], x_imu[3]
    # Planar arm, both axes along +y = S_i z: link 1 turns at qdot_1, link 2 at qdot_1 + qdot_2
    # (Wang et al. 2013 eq. (8): (w_i^i)_z = theta_dot_i plus the parent's rate about z).
    np.testing.assert_allclose(gyro[0], v1 + GYRO_BIAS[0], atol=1e-12)
    np.testing.assert_allclose(gyro[1], v1 + v2 + GYRO_BIAS[1], atol=1e-12)
    assert np.ptp(v1) > 0.5


def test_link_accelerometers_match_independent_kinematics(swinging):
    plant, data = swinging
    t, acc = data["link_accel"]
    _, x = data["x"]
    x_imu = x[:, ::round(EE_RATE / IMU_RATE)][:, :t.size]
    for i, spec in enumerate(IMUS):
        ref = np.array([_reference(plant, x_imu[:, n], spec)[0] for n in range(t.size)]).T
        np.testing.assert_allclose(acc[3 * i:3 * i + 3], ref, rtol=0, atol=1e-9)


def _locked_fanuc(config: AccelerometerConfig, q: np.ndarray, duration: float, seed: int = 3):
    builder = DiagramBuilder()
    plant = _plant(builder, "fanuc_m16ib20", 1e-3)
    bus = AddSensors(builder, plant=plant, config=SensorsConfig(ee_accel=config, seed=seed))
    log = LogVectorOutput(bus.ports["ee_accel"], builder, publish_period=1.0 / config.rate_hz)
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, q)
    for j in plant.GetJointIndices():
        joint = plant.get_joint(j)
        if joint.num_velocities() == 1:
            joint.Lock(plant_context)
    simulator.AdvanceTo(duration)
    frame = plant.GetFrameByName(config.body)
    R_WS = (plant.CalcRelativeRotationMatrix(plant_context, plant.world_frame(), frame)
            @ RollPitchYaw(config.rpy).ToRotationMatrix())
    g_up_S = R_WS.inverse() @ -plant.gravity_field().gravity_vector()
    return sampled_values(log.FindLog(context))[1], g_up_S


Q_REST = np.array([0.3, -0.5, 0.7, 0.2, -0.4, 1.1])


def test_accelerometer_at_rest_reads_rotated_gravity_within_noise():
    config = AccelerometerConfig(rpy=[0.2, -0.3, 0.5])
    f, g_up_S = _locked_fanuc(config, Q_REST, 2.0)
    N = f.shape[1]
    sigma = white_noise_std(config.noise_density, config.rate_hz)
    assert abs(np.linalg.norm(g_up_S) - 9.81) < 1e-12
    assert np.max(np.abs(g_up_S - [0, 0, 9.81])) > 1.0  # the rotation is not trivial
    mean = f.mean(axis=1)
    assert np.all(np.abs(mean - g_up_S) < 4.0 * sigma / math.sqrt(N)), (mean, g_up_S)
    assert abs(np.linalg.norm(mean) - 9.81) < 4.0 * sigma / math.sqrt(N)
    std = f.std(axis=1, ddof=1)
    assert np.all(np.abs(std / sigma - 1.0) < 4.0 / math.sqrt(2 * N)), (std, sigma)


def test_accelerometer_saturates_at_range():
    g = 9.80665
    config = AccelerometerConfig(bias=[30 * g, -30 * g, 0.5], range=18 * g)
    f, g_up_S = _locked_fanuc(config, Q_REST, 0.2)
    assert np.all(f[0] == 18 * g) and np.all(f[1] == -18 * g)
    sigma = white_noise_std(config.noise_density, config.rate_hz)
    assert np.all(np.abs(f[2] - (g_up_S[2] + 0.5)) < 6 * sigma)
