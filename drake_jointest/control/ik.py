"""Inverse kinematics and inverse differential kinematics of a tool frame on the rigid plant.

A damped Newton iteration on the 6-D pose error (square 6x6 Jacobian of a 6-DOF arm), warm
started along a path, and the exact joint rates q̇ = J⁻¹V and accelerations
q̈ = J⁻¹(A − J̇q̇) of a spatial velocity V and acceleration A (paper 1, eq. (4)-(5) read
backwards with the full 6-row Jacobian).
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable

from drake_jointest.plant.rigid import RigidRobot
from drake_jointest.validation import ConfigError


def rotation_error(R_WD: RotationMatrix, R_WT: RotationMatrix) -> np.ndarray:
    """The rotation vector (axis·angle, world frame) that takes R_WT onto R_WD."""
    R_err = (R_WD @ R_WT.inverse()).matrix()
    # log map of SO(3); accurate near identity, where Newton works.
    cos_angle = np.clip(0.5 * (np.trace(R_err) - 1.0), -1.0, 1.0)
    angle = np.arccos(cos_angle)
    w = 0.5 * np.array([R_err[2, 1] - R_err[1, 2], R_err[0, 2] - R_err[2, 0],
                        R_err[1, 0] - R_err[0, 1]])
    if angle < 1e-8:
        return w
    return w * (angle / np.sin(angle))


class ToolKinematics:
    """Pose, Jacobian and bias acceleration of one frame of a rigid 6-DOF robot.

    Owns a context of ``robot.plant``; not thread safe.
    """

    def __init__(self, robot: RigidRobot, *, frame: str = "tcp"):
        self.robot = robot
        self.plant = robot.plant
        if not self.plant.HasFrameNamed(frame):
            raise ConfigError(f"tool frame {frame!r} is not in the model")
        if robot.num_joints != 6 or self.plant.num_velocities() != 6:
            raise ConfigError(
                f"the tool-pose inverse kinematics needs a 6-DOF arm, the model has "
                f"{robot.num_joints} joints")
        self.frame = self.plant.GetFrameByName(frame)
        self.context = self.plant.CreateDefaultContext()
        self.lower = np.array([j.position_lower_limits()[0] for j in robot.joints])
        self.upper = np.array([j.position_upper_limits()[0] for j in robot.joints])

    def set(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        self.plant.SetPositions(self.context, q)
        self.plant.SetVelocities(self.context, np.zeros(6) if v is None else v)

    def pose(self) -> RigidTransform:
        """X_WT at the current state."""
        return self.plant.CalcRelativeTransform(self.context, self.plant.world_frame(),
                                                self.frame)

    def jacobian(self) -> np.ndarray:
        """J_WT (6 x 6): rows [ω_WT_W; v_WTo_W]."""
        W = self.plant.world_frame()
        return self.plant.CalcJacobianSpatialVelocity(
            self.context, JacobianWrtVariable.kV, self.frame, np.zeros(3), W, W)

    def bias(self) -> np.ndarray:
        """J̇q̇ (6): the spatial acceleration of the tool at q̈ = 0, rows [α; a]."""
        W = self.plant.world_frame()
        A = self.plant.CalcBiasSpatialAcceleration(
            self.context, JacobianWrtVariable.kV, self.frame, np.zeros(3), W, W)
        return np.concatenate([A.rotational(), A.translational()])

    def solve_pose(self, X_WD: RigidTransform, q_seed: np.ndarray, *, tol: float = 1e-12,
                   max_iterations: int = 50, damping: float = 1e-9) -> np.ndarray:
        """Damped Newton: q with X_WT(q) = X_WD, from ``q_seed`` (stays on its branch).

        Raises ConfigError if it does not converge (pose out of reach or singular).
        """
        q = np.array(q_seed, dtype=float)
        R_WD = X_WD.rotation()
        p_WD = X_WD.translation()
        for _ in range(max_iterations):
            self.set(q)
            X_WT = self.pose()
            e = np.concatenate([rotation_error(R_WD, X_WT.rotation()),
                                p_WD - X_WT.translation()])
            if np.max(np.abs(e)) < tol:
                return q
            J = self.jacobian()
            # Levenberg-Marquardt step dq = Jᵀ(JJᵀ + λ²I)⁻¹e; λ tiny: Newton away from
            # singularities, bounded near them.
            q = q + J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), e)
        raise ConfigError(
            f"inverse kinematics did not converge to p_WT = {p_WD.tolist()} (pose error "
            f"{np.max(np.abs(e)):.3g}); the pose is out of reach or singular")

    def joint_rates(self, q: np.ndarray, V_WT: np.ndarray,
                    A_WT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q̇ = J⁻¹V (eq. 4) and q̈ = J⁻¹(A − J̇q̇) (eq. 5) for V, A = [ω; v], [α; a]."""
        self.set(q)
        J = self.jacobian()
        v = np.linalg.solve(J, V_WT)                    # eq. (4)
        self.set(q, v)
        a = np.linalg.solve(J, A_WT - self.bias())      # eq. (5)
        return v, a
