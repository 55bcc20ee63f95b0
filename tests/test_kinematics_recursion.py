"""Forward recursion (eq. 4-6), accelerometer model h (eq. 10) and Jacobian H (A.2), checked
against Drake's own kinematics, Drake's Accelerometer/Gyroscope and finite differences."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, TrajectorySource
from pydrake.systems.sensors import Accelerometer, Gyroscope
from pydrake.trajectories import PiecewisePolynomial

from drake_jointest.kinematics import SerialChain, measurement, measurement_jacobian
from drake_jointest.plant.models import model_path
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError


@pytest.mark.parametrize("model", ["fanuc_m16ib20", "gimbal_2dof", "planar_2link"])
def test_recursion_matches_drake_spatial_accelerations(model):
    robot = MakeRigidRobot(model)
    plant, joints = robot.plant, robot.joints
    chain = SerialChain.FromPlant(plant)
    context = plant.CreateDefaultContext()
    rng = np.random.default_rng(1)
    n = chain.num_joints
    g_W = plant.gravity_field().gravity_vector()
    for _ in range(5):
        q, v, vd = rng.uniform(-1.5, 1.5, (3, n))
        plant.SetPositions(context, q)
        plant.SetVelocities(context, v)
        A_WB = plant.CalcSpatialAccelerationsFromVdot(context, vd)
        W, A, P = chain.forward_recursion(q, v, vd)
        X_F0F = chain.link_poses(q)
        for i, joint in enumerate(joints[:-1]):  # F_i lives on link i (the last F_n is unused)
            body = joint.child_body()
            X_WB = plant.EvalBodyPoseInWorld(context, body)
            V_WB = plant.EvalBodySpatialVelocityInWorld(context, body)
            X_WF = chain.X_WF0 @ X_F0F[i + 1]
            R_WF = X_WF.rotation().matrix()
            p_BoFo_W = X_WF.translation() - X_WB.translation()
            A_WFo = A_WB[int(body.index())].Shift(p_BoFo_W, V_WB.rotational())
            np.testing.assert_allclose(R_WF @ W[i + 1], V_WB.rotational(), atol=1e-12)
            np.testing.assert_allclose(R_WF @ A[i + 1], A_WFo.rotational(), atol=1e-11)
            np.testing.assert_allclose(R_WF @ P[i + 1], A_WFo.translational() - g_W, atol=1e-10)


def test_dh_chain_equals_plant_chain_planar():
    plant_chain = SerialChain.FromPlant(MakeRigidRobot("planar_2link").plant)
    # DH of the planar arm: z_0 = base +y, x_0 = base +x, a = link lengths.
    R_WF0 = RotationMatrix(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]))  # columns x0, y0, z0
    dh = SerialChain.FromDH(a=[0.5, 0.4], alpha=[0, 0], d=[0, 0],
                            g_F0=R_WF0.inverse() @ np.array([0, 0, -9.81]),
                            X_WF0=RigidTransform(R_WF0, [0, 0, 0]))
    rng = np.random.default_rng(2)
    for _ in range(5):
        x = rng.uniform(-2, 2, (3, 2))
        Xp, Xd = plant_chain.link_poses(x[0]), dh.link_poses(x[0])
        Wp, Ap, Pp = plant_chain.forward_recursion(*x)
        Wd, Ad, Pd = dh.forward_recursion(*x)
        for i in (1,):  # F_1: the frame both chains define at joint 2
            Rp = (plant_chain.X_WF0 @ Xp[i]).rotation().matrix()
            Rd = (dh.X_WF0 @ Xd[i]).rotation().matrix()
            np.testing.assert_allclose((plant_chain.X_WF0 @ Xp[i]).translation(),
                                       (dh.X_WF0 @ Xd[i]).translation(), atol=1e-12)
            for vp, vd in ((Wp, Wd), (Ap, Ad), (Pp, Pd)):
                np.testing.assert_allclose(Rp @ vp[i], Rd @ vd[i], atol=1e-11)


def _gimbal_trajectory(duration):
    t = np.linspace(0.0, duration, 11)
    q = np.vstack([0.6 * np.sin(2.0 * t) + 0.3, 0.9 * np.sin(1.3 * t + 0.4)])
    return PiecewisePolynomial.CubicShapePreserving(t, q, zero_end_point_derivatives=False)


def test_h_matches_drake_accelerometer_on_moving_gimbal():
    """Gimbal driven along a trajectory (continuous plant, inverse dynamics); Drake's
    Accelerometer and Gyroscope at the paper's sensor frames agree with h and eq. (8)."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.0))
    Parser(plant).AddModels(str(model_path("gimbal_2dof")))
    plant.Finalize()
    chain = SerialChain.FromPlant(plant)
    offsets = np.array([[0.12, -0.04, 0.02], [-0.029, 0.003, 0.051]])
    accels, gyros = [], []
    for i, name in enumerate(chain.body_names):
        body = plant.GetBodyByName(name)
        X_BS = chain.sensor_pose_in_body(i, offsets[i])
        acc = builder.AddSystem(Accelerometer(body, X_BS, plant.gravity_field().gravity_vector()))
        gyro = builder.AddSystem(Gyroscope(body, X_BS))
        for sensor in (acc, gyro):
            builder.Connect(plant.get_body_poses_output_port(), sensor.get_body_poses_input_port())
            builder.Connect(plant.get_body_spatial_velocities_output_port(),
                            sensor.get_body_velocities_input_port())
        builder.Connect(plant.get_body_spatial_accelerations_output_port(),
                        acc.get_body_accelerations_input_port())
        accels.append(acc)
        gyros.append(gyro)
    traj = _gimbal_trajectory(2.0)
    ctrl = builder.AddSystem(InverseDynamicsController(plant, [100.0] * 2, [0.0] * 2, [20.0] * 2,
                                                       True))
    src = builder.AddSystem(TrajectorySource(traj, output_derivative_order=2))
    # src outputs [q, qdot, qddot]: split into desired state and desired acceleration.
    demux = builder.AddSystem(Demultiplexer([4, 2]))
    builder.Connect(src.get_output_port(), demux.get_input_port())
    builder.Connect(demux.get_output_port(0), ctrl.get_input_port_desired_state())
    builder.Connect(demux.get_output_port(1), ctrl.get_input_port_desired_acceleration())
    builder.Connect(plant.get_state_output_port(), ctrl.get_input_port_estimated_state())
    builder.Connect(ctrl.get_output_port_control(), plant.get_actuation_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    plant.SetPositions(pctx, traj.value(0.0).ravel())
    plant.SetVelocities(pctx, traj.derivative(1).value(0.0).ravel())
    checked, speed = 0, 0.0
    for t in (0.3, 0.8, 1.4, 1.9):
        sim.AdvanceTo(t)
        q, v = plant.GetPositions(pctx), plant.GetVelocities(pctx)
        speed = max(speed, np.max(np.abs(v)))
        vd = plant.get_generalized_acceleration_output_port().Eval(pctx)
        y = chain.measurements(q, v, vd, offsets)
        w = chain.gyro_rates(q, v, vd)
        for i in range(2):
            a_drake = accels[i].get_measurement_output_port().Eval(
                accels[i].GetMyContextFromRoot(ctx))
            w_drake = gyros[i].get_measurement_output_port().Eval(
                gyros[i].GetMyContextFromRoot(ctx))
            np.testing.assert_allclose(y[i], a_drake, atol=1e-9)
            assert w[i] == pytest.approx(w_drake[2], abs=1e-10)
            checked += 1
    assert checked == 8 and speed > 0.5  # really moving


def test_H_matches_central_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(50):
        w, a, p, d = rng.normal(size=(4, 3))
        p *= 9.0
        d *= 0.1
        x = rng.normal(size=3) * [2.0, 1.5, 2.0]
        H = measurement_jacobian(w, a, p, *x, d)
        H_fd = np.empty((3, 3))
        eps = 1e-5
        for k in range(3):
            dx = np.zeros(3)
            dx[k] = eps
            H_fd[:, k] = (measurement(w, a, p, *(x + dx), d)
                          - measurement(w, a, p, *(x - dx), d)) / (2 * eps)
        scale = max(1.0, np.max(np.abs(H)))
        np.testing.assert_allclose(H, H_fd, rtol=0, atol=1e-7 * scale)


def test_h_gravity_only_is_rotated_gravity():
    """At rest with d = 0, h is Rz(theta)^T (-g) (the relation of eq. 18)."""
    g = np.array([3.0, -4.0, 2.0])
    th = 0.7
    y = measurement(np.zeros(3), np.zeros(3), -g, th, 0.0, 0.0, np.zeros(3))
    np.testing.assert_allclose(y, RotationMatrix.MakeZRotation(th).inverse() @ (-g), atol=1e-14)


def test_sensor_pose_round_trip_and_misaligned_imu_refused():
    chain = SerialChain.FromPlant(MakeRigidRobot("gimbal_2dof").plant)
    d = np.array([[0.1, 0.0, 0.02], [-0.029, 0.003, 0.051]])
    poses = [chain.sensor_pose_in_body(i, d[i]) for i in range(2)]
    np.testing.assert_allclose(chain.offsets_from_sensor_poses(chain.body_names, poses), d,
                               atol=1e-15)
    tilted = [poses[0], poses[1] @ RigidTransform(RotationMatrix.MakeXRotation(0.1))]
    with pytest.raises(ConfigError, match=r"imus\[1\] orientation"):
        chain.offsets_from_sensor_poses(chain.body_names, tilted)
    with pytest.raises(ConfigError, match=r"imus\[0\].body"):
        chain.offsets_from_sensor_poses(["blue_gimbal", "blue_gimbal"], poses)
    with pytest.raises(ConfigError, match=r"sensor_offsets must have shape \(2, 3\)"):
        chain.check_offsets(np.zeros((3, 3)))
