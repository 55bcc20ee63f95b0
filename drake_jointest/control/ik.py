"""Inverse kinematics and inverse differential kinematics of a tool frame on the rigid plant.

A damped Newton iteration on the 6-D pose error (square 6x6 Jacobian of a 6-DOF arm), warm
started along a path, and the exact joint rates q̇ = J⁻¹V and accelerations
q̈ = J⁻¹(A − J̇q̇) of a spatial velocity V and acceleration A (paper 1, eq. (4)-(5) read
backwards with the full 6-row Jacobian).

Pose, Jacobian and bias acceleration come from the compiled velocity and acceleration
recursion of the plant's serial chain
(:func:`~drake_jointest.kinematics.recursion.frame_kinematics_into`), and the iteration runs
compiled too: the square path's 753 pose and 748 rate solves take 0.018 s instead of the
0.104 s of MultibodyPlant queries per iteration (tests/test_ik.py checks every quantity against
the plant's own queries).
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from drake_jointest.kinematics import recursion
from drake_jointest.plant.rigid import RigidRobot
from drake_jointest.validation import ConfigError


class ToolKinematics:
    """Pose, Jacobian, bias acceleration, inverse kinematics and joint rates of one frame of a
    rigid 6-DOF robot (a serial chain of revolute joints). Stateless: every query takes q."""

    def __init__(self, robot: RigidRobot, *, frame: str = "tcp"):
        self.robot = robot
        plant = robot.plant
        if not plant.HasFrameNamed(frame):
            raise ConfigError(f"tool frame {frame!r} is not in the model")
        if robot.num_joints != 6 or plant.num_velocities() != 6:
            raise ConfigError(
                f"the tool-pose inverse kinematics needs a 6-DOF arm, the model has "
                f"{robot.num_joints} joints")
        chain = robot.chain  # ConfigError unless a serial chain
        found = chain.frame_on_link(plant, frame=frame)
        if found is None:
            raise ConfigError(f"tool frame {frame!r} is fixed to the robot's base: no joint "
                              f"moves it")
        link, X_JT = found
        self.lower = np.array([j.position_lower_limits()[0] for j in robot.joints])
        self.upper = np.array([j.position_upper_limits()[0] for j in robot.joints])
        self.speed_limit = np.array([j.velocity_upper_limits()[0] for j in robot.joints])
        c = np.ascontiguousarray
        # The chain and the frame, in the argument order of the recursion's frame kernels.
        self._frame = (c(chain.X_WF0.rotation().matrix()), c(chain.X_WF0.translation()),
                       c(chain.R_JF), c(chain.p_JF_J), int(link),
                       c(X_JT.rotation().matrix()), c(X_JT.translation()))

    def _kinematics(self, q, v=None) -> tuple[np.ndarray, ...]:
        R_WT, p_WT, J, bias = np.empty((3, 3)), np.empty(3), np.empty((6, 6)), np.empty(6)
        recursion.frame_kinematics_into(*self._frame, _joints(q),
                                        np.zeros(6) if v is None else _joints(v),
                                        R_WT, p_WT, J, bias)
        return R_WT, p_WT, J, bias

    def tool_path(self, q: np.ndarray, v: np.ndarray, a: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p_WT, v_WT, a_WT (T, 3 each) of the frame's origin along joint trajectories q, v,
        a (T, 6), in one compiled pass (:meth:`SerialChain.point_kinematics`)."""
        return self.robot.chain.point_kinematics(q, v, a, link=self._frame[4],
                                                 p_JP_J=self._frame[6])

    def pose(self, q: np.ndarray) -> RigidTransform:
        """X_WT at joint angles q."""
        R_WT, p_WT, _, _ = self._kinematics(q)
        return RigidTransform(RotationMatrix(R_WT), p_WT)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J_WT (6 x 6) at q: rows [ω_WT_W; v_WTo_W]."""
        return self._kinematics(q)[2]

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """J̇q̇ (6) at q, v: the spatial acceleration of the tool at q̈ = 0, rows [α; a]."""
        return self._kinematics(q, v)[3]

    def solve_pose(self, X_WD: RigidTransform, q_seed: np.ndarray, *, tol: float = 1e-12,
                   max_iterations: int = 50, damping: float = 1e-9) -> np.ndarray:
        """Damped Newton: q with X_WT(q) = X_WD, from ``q_seed`` (stays on its branch).

        Raises ConfigError if it does not converge (pose out of reach or singular).
        """
        q = _joints(q_seed).copy()
        p_WD = np.ascontiguousarray(X_WD.translation())
        # Levenberg-Marquardt step dq = Jᵀ(JJᵀ + λI)⁻¹e (recursion.solve_frame_pose).
        converged, error = recursion.solve_frame_pose(
            *self._frame, np.ascontiguousarray(X_WD.rotation().matrix()), p_WD, q,
            float(tol), int(max_iterations), float(damping))
        if not converged:
            raise ConfigError(
                f"inverse kinematics did not converge to p_WT = {p_WD.tolist()} (pose error "
                f"{error:.3g}); the pose is out of reach or singular")
        return q

    def joint_rates(self, q: np.ndarray, V_WT: np.ndarray,
                    A_WT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q̇ = J⁻¹V (eq. 4) and q̈ = J⁻¹(A − J̇q̇) (eq. 5) for V, A = [ω; v], [α; a]."""
        v, a = np.empty(6), np.empty(6)
        recursion.frame_joint_rates(*self._frame, _joints(q), _joints(V_WT), _joints(A_WT),
                                    v, a)
        return v, a


def _joints(x) -> np.ndarray:
    """``x`` as a contiguous float vector of 6 (joints, or a spatial vector [ω; v])."""
    return np.ascontiguousarray(x, dtype=float).reshape(6)
