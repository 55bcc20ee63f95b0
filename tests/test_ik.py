"""The compiled tool kinematics (control/ik.py on kinematics/recursion.py) against
MultibodyPlant's own queries: pose, spatial-velocity Jacobian, bias acceleration, the Newton
solve and the joint rates; and the square path against the Drake-query IK it replaced."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from drake_jointest.control.ik import ToolKinematics
from drake_jointest.control.trajectory import (
    MakeSquarePathTrajectory,
    SquarePathConfig,
    square_path_cartesian,
)
from drake_jointest.kinematics import recursion
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError

H = 1e-3
SHORT = SquarePathConfig(static_time=0.05, corner_dwell=0.02, final_hold=0.05)


class DrakeTool:
    """The same quantities from the plant's queries (the reference)."""

    def __init__(self, robot, frame):
        self.plant = robot.plant
        self.frame = self.plant.GetFrameByName(frame)
        self.context = self.plant.CreateDefaultContext()

    def set(self, q, v=None):
        self.plant.SetPositions(self.context, q)
        self.plant.SetVelocities(self.context, np.zeros(6) if v is None else v)

    def pose(self, q):
        self.set(q)
        return self.plant.CalcRelativeTransform(self.context, self.plant.world_frame(),
                                                self.frame)

    def jacobian(self, q):
        self.set(q)
        W = self.plant.world_frame()
        return self.plant.CalcJacobianSpatialVelocity(
            self.context, JacobianWrtVariable.kV, self.frame, np.zeros(3), W, W)

    def bias(self, q, v):
        self.set(q, v)
        W = self.plant.world_frame()
        A = self.plant.CalcBiasSpatialAcceleration(
            self.context, JacobianWrtVariable.kV, self.frame, np.zeros(3), W, W)
        return np.concatenate([A.rotational(), A.translational()])


def rotation_vector(R: RotationMatrix) -> np.ndarray:
    """axis·angle of R from Drake's AngleAxis (independent of the kernel's log map)."""
    aa = R.ToAngleAxis()
    return aa.axis() * aa.angle()


@pytest.mark.parametrize("frame", ["tcp", "link_6", "link_3"])
def test_pose_jacobian_and_bias_equal_drakes(robot, frame):
    kin, drake = ToolKinematics(robot, frame=frame), DrakeTool(robot, frame)
    rng = np.random.default_rng(5)
    for _ in range(40):
        q, v = rng.uniform(-2.5, 2.5, 6), rng.uniform(-3.0, 3.0, 6)
        X, X_ref = kin.pose(q), drake.pose(q)
        np.testing.assert_allclose(X.translation(), X_ref.translation(), rtol=0, atol=1e-13)
        np.testing.assert_allclose(X.rotation().matrix(), X_ref.rotation().matrix(), rtol=0,
                                   atol=1e-13)
        np.testing.assert_allclose(kin.jacobian(q), drake.jacobian(q), rtol=0, atol=1e-13)
        np.testing.assert_allclose(kin.bias(q, v), drake.bias(q, v), rtol=0, atol=1e-12)


def test_rotation_error_is_the_rotation_vector_of_the_difference():
    rng = np.random.default_rng(2)
    out = np.empty(3)
    for angle in (0.0, 1e-10, 1e-6, 0.3, 2.0, 3.0):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        R_WT = RotationMatrix(RollPitchYaw(rng.uniform(-3, 3, 3)))
        R_err = RotationMatrix(AngleAxis(angle, axis))
        R_WD = R_err @ R_WT
        recursion.rotation_error_into(np.ascontiguousarray(R_WD.matrix()),
                                      np.ascontiguousarray(R_WT.matrix()), out)
        np.testing.assert_allclose(out, axis * angle, rtol=0, atol=1e-12)
        if angle > 1e-8:
            np.testing.assert_allclose(out, rotation_vector(R_err), rtol=0, atol=1e-12)


def test_solve_pose_reaches_drakes_pose_of_a_random_configuration(robot):
    kin, drake = ToolKinematics(robot), DrakeTool(robot, "tcp")
    rng = np.random.default_rng(9)
    for _ in range(20):
        q_true = np.array([0.0, 0.0, 0.0, 0.0, -np.pi / 2, 0.0]) + rng.uniform(-0.4, 0.4, 6)
        X_WD = drake.pose(q_true)
        q = kin.solve_pose(X_WD, q_true + rng.uniform(-0.05, 0.05, 6))
        X = drake.pose(q)
        assert np.max(np.abs(X.translation() - X_WD.translation())) < 1e-12
        assert np.max(np.abs(rotation_vector(X_WD.rotation() @ X.rotation().inverse()))) < 1e-11
        np.testing.assert_allclose(q, q_true, rtol=0, atol=1e-9)   # same branch


def test_joint_rates_solve_drakes_differential_kinematics(robot):
    kin, drake = ToolKinematics(robot), DrakeTool(robot, "tcp")
    rng = np.random.default_rng(4)
    for _ in range(20):
        q = np.array([0.1, 0.2, -0.3, 0.0, -1.2, 0.1]) + rng.uniform(-0.3, 0.3, 6)
        V, A = rng.normal(size=6), rng.normal(size=6) * 5
        v, a = kin.joint_rates(q, V, A)
        J = drake.jacobian(q)
        np.testing.assert_allclose(J @ v, V, rtol=0, atol=1e-11)
        np.testing.assert_allclose(J @ a + drake.bias(q, v), A, rtol=0, atol=1e-10)


def test_unreachable_pose_is_refused(robot):
    kin = ToolKinematics(robot)
    with pytest.raises(ConfigError, match=r"did not converge to p_WT = \[4\.0"):
        kin.solve_pose(RigidTransform([4.0, 0.0, 0.9]), [0.0, 0.0, 0.0, 0.0, -1.5, 0.0])


def test_frames_that_cannot_be_solved_are_refused(robot):
    with pytest.raises(ConfigError, match="'base_link' is fixed to the robot's base"):
        ToolKinematics(robot, frame="base_link")
    with pytest.raises(ConfigError, match="'nowhere' is not in the model"):
        ToolKinematics(robot, frame="nowhere")
    with pytest.raises(ConfigError, match="needs a 6-DOF arm"):
        ToolKinematics(MakeRigidRobot("planar_2link"), frame="tool0")
    dh = SerialChain.FromDH(a=[0.1, 0.2], alpha=[0.0, 0.0], d=[0.0, 0.0], g_F0=[0, 0, -9.81])
    with pytest.raises(ConfigError, match="FromPlant"):
        dh.frame_on_link(robot.plant, frame="tcp")


def drake_newton_trajectory(robot, config):
    """The square path solved as before the compiled IK: the same damped Newton (tol 1e-12,
    λ 1e-9) and rates on MultibodyPlant queries, knot by knot."""
    drake = DrakeTool(robot, config.tool_frame)
    t, p_WT, v_WT, a_WT = square_path_cartesian(config, H)
    R_WD = RollPitchYaw(np.deg2rad(config.tool_rpy_deg)).ToRotationMatrix()
    q, v, a = (np.zeros((len(t), 6)) for _ in range(3))
    moving = np.any(v_WT != 0.0, axis=1) | np.any(a_WT != 0.0, axis=1)
    for k in range(len(t)):
        if k > 0 and not moving[k] and np.array_equal(p_WT[k], p_WT[k - 1]):
            q[k] = q[k - 1]
            continue
        q_k = np.array(config.seed_q, float) if k == 0 else q[k - 1] + H * v[k - 1]
        for _ in range(50):
            X = drake.pose(q_k)
            e = np.concatenate([rotation_vector(R_WD @ X.rotation().inverse()),
                                p_WT[k] - X.translation()])
            if np.max(np.abs(e)) < 1e-12:
                break
            J = drake.jacobian(q_k)
            q_k = q_k + J.T @ np.linalg.solve(J @ J.T + 1e-9 * np.eye(6), e)
        else:
            raise AssertionError(f"reference Newton did not converge at k = {k}")
        q[k] = q_k
        if moving[k]:
            J = drake.jacobian(q_k)
            v[k] = np.linalg.solve(J, np.concatenate([np.zeros(3), v_WT[k]]))
            a[k] = np.linalg.solve(J, np.concatenate([np.zeros(3), a_WT[k]])
                                   - drake.bias(q_k, v[k]))
    return q, v, a


@pytest.mark.parametrize("config", [SHORT, dc.replace(SHORT, center=[0.9, 0.2, 1.1],
                                                      tool_rpy_deg=[10.0, 80.0, 5.0])])
def test_square_path_equals_the_drake_query_ik(robot, config):
    trajectory = MakeSquarePathTrajectory(config, robot=robot, time_step=H)
    q, v, a = drake_newton_trajectory(robot, config)
    np.testing.assert_allclose(trajectory.q, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trajectory.v, v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trajectory.a, a, rtol=0, atol=1e-11)
