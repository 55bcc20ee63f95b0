"""A serial chain of revolute joints in the frames of Wang, Chen & Tomizuka (2013), §2.

:class:`SerialChain` holds the constant part of each link transform (see
:mod:`drake_jointest.kinematics.recursion` for the frame convention). It is built either from a
MultibodyPlant's own joint frames (:meth:`SerialChain.FromPlant`) or from standard DH
parameters (:meth:`SerialChain.FromDH`); the tests check both against each other and against
Drake's spatial accelerations.
"""

from __future__ import annotations

import dataclasses as dc
from typing import Sequence

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant

from drake_jointest.kinematics import recursion
from drake_jointest.plant.rigid import revolute_joints_in_order
from drake_jointest.validation import ConfigError

#: Tolerance for "the sensor frame has the joint frame's orientation" (rad, as a rotation angle).
ORIENTATION_TOL = 1e-6


def _Rx(angle: float) -> np.ndarray:
    return RotationMatrix.MakeXRotation(angle).matrix()


def _rotation_z_onto(axis) -> RotationMatrix:
    """The smallest rotation taking +z onto ``axis`` (identity for +z, so a joint about z
    keeps its frame; about +x gives the sensor frame Ry(pi/2))."""
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.cross([0.0, 0.0, 1.0], a)
    s, c = np.linalg.norm(k), a[2]
    if s < 1e-12:
        return RotationMatrix() if c > 0 else RotationMatrix.MakeXRotation(np.pi)
    return RotationMatrix(AngleAxis(np.arctan2(s, c), k / s))


@dc.dataclass(frozen=True)
class SerialChain:
    """Constant kinematics of an n-joint revolute serial chain (fixed base).

    Attributes:
      R_JF: (n, 3, 3) rotation of F_i in J_i.
      p_JF_J: (n, 3) position of F_i's origin from J_i's origin (on joint i's axis), in J_i.
      g_F0: (3,) gravity expressed in the base frame F_0.
      X_WF0: pose of F_0 in the world.
      body_names: name of link i's body (the child of joint i), or "" for a DH chain.
      X_BJ: pose of J_i in link i's body frame (identity for a DH chain).
    """

    R_JF: np.ndarray
    p_JF_J: np.ndarray
    g_F0: np.ndarray
    X_WF0: RigidTransform = dc.field(default_factory=RigidTransform)
    body_names: tuple[str, ...] = ()
    X_BJ: tuple[RigidTransform, ...] = ()

    @property
    def num_joints(self) -> int:
        return self.R_JF.shape[0]

    # ---------------------------------------------------------------- construction
    @staticmethod
    def FromPlant(plant: MultibodyPlant) -> "SerialChain":
        """The chain of ``plant``'s revolute joints (in position order), from its joint frames.

        Joint i's ``F_{i-1}`` is its frame on the parent rotated so that z is the joint axis;
        ``J_i`` is the child-side frame rotated the same way. Raises ConfigError unless the
        joints form one serial chain from a body welded to the world.
        """
        joints = revolute_joints_in_order(plant)
        if not joints or len(joints) != plant.num_positions():
            raise ConfigError(f"the plant must have only revolute joints (got {len(joints)} "
                              f"revolute joints for {plant.num_positions()} positions)")
        context = plant.CreateDefaultContext()
        welded = {b.index() for b in plant.GetBodiesWeldedTo(plant.world_body())}
        welded.add(plant.world_body().index())
        if joints[0].parent_body().index() not in welded:
            raise ConfigError(f"joint {joints[0].name()!r}: its parent must be welded to the world")
        R_JpZ = [_rotation_z_onto(j.revolute_axis()) for j in joints]
        X_WF0 = plant.CalcRelativeTransform(context, plant.world_frame(),
                                            joints[0].frame_on_parent()) @ RigidTransform(R_JpZ[0])
        R_JF, p_JF, X_BJ = [], [], []
        for i, joint in enumerate(joints):
            body = joint.child_body()
            X_BJ.append(joint.frame_on_child().GetFixedPoseInBodyFrame() @ RigidTransform(R_JpZ[i]))
            if i + 1 < len(joints):
                nxt = joints[i + 1]
                if nxt.parent_body().index() != body.index():
                    raise ConfigError(f"joint {nxt.name()!r} is not a child of link "
                                      f"{body.name()!r}: only serial chains are supported")
                X_BF = nxt.frame_on_parent().GetFixedPoseInBodyFrame() @ RigidTransform(R_JpZ[i + 1])
                X_JF = X_BJ[i].inverse() @ X_BF
            else:
                X_JF = RigidTransform()
            R_JF.append(X_JF.rotation().matrix())
            p_JF.append(X_JF.translation())
        g_W = plant.gravity_field().gravity_vector()
        return SerialChain(R_JF=np.array(R_JF), p_JF_J=np.array(p_JF),
                           g_F0=X_WF0.rotation().inverse() @ g_W, X_WF0=X_WF0,
                           body_names=tuple(j.child_body().name() for j in joints),
                           X_BJ=tuple(X_BJ))

    @staticmethod
    def FromDH(*, a: Sequence[float], alpha: Sequence[float], d: Sequence[float],
               g_F0: Sequence[float], X_WF0: RigidTransform | None = None) -> "SerialChain":
        """A chain from standard DH parameters: ``A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``
        (Siciliano et al. 2009), so ``R_JF = Rx(alpha_i)`` and ``p_JF_J = (a_i, 0, d_i)``."""
        a, alpha, d = (np.asarray(v, dtype=float) for v in (a, alpha, d))
        if not (a.shape == alpha.shape == d.shape) or a.ndim != 1:
            raise ConfigError(f"DH parameters a, alpha, d must have one entry per joint, got "
                              f"{a.shape}, {alpha.shape}, {d.shape}")
        return SerialChain(R_JF=np.array([_Rx(x) for x in alpha]),
                           p_JF_J=np.stack([a, np.zeros_like(a), d], axis=1),
                           g_F0=np.asarray(g_F0, dtype=float).reshape(3),
                           X_WF0=X_WF0 if X_WF0 is not None else RigidTransform(),
                           body_names=("",) * a.size,
                           X_BJ=tuple(RigidTransform() for _ in range(a.size)))

    # ---------------------------------------------------------------- queries
    def frame_on_link(self, plant: MultibodyPlant, *,
                      frame: str) -> tuple[int, RigidTransform] | None:
        """Where ``plant``'s frame ``frame`` sits on this chain (built by :meth:`FromPlant`):
        (link, X_JF), the 0-based link it is rigidly on (its body's, or a link welded to it, as
        a tool welded to the last link) and its pose in that link's J; None for a frame fixed
        to the base. ConfigError names a frame that is not in the model."""
        if not plant.HasFrameNamed(frame):
            raise ConfigError(f"frame {frame!r} is not in the model")
        if len(self.body_names) != self.num_joints or "" in self.body_names:
            raise ConfigError("frame_on_link needs a chain built from the plant (FromPlant)")
        frame_F = plant.GetFrameByName(frame)
        welded = ({b.name() for b in plant.GetBodiesWeldedTo(frame_F.body())}
                  | {frame_F.body().name()})
        links = [i for i, name in enumerate(self.body_names) if name in welded]
        if not links:
            return None
        link = links[0]
        X_BF = plant.CalcRelativeTransform(
            plant.CreateDefaultContext(), plant.GetBodyByName(self.body_names[link]).body_frame(),
            frame_F)
        return link, self.X_BJ[link].inverse() @ X_BF

    def forward_recursion(self, theta, theta_dot, theta_ddot) -> tuple[np.ndarray, ...]:
        """(w, a, p) of F_0..F_n, each (n+1, 3), eq. (4)-(6); p includes -g (§2.1)."""
        n = self.num_joints
        W, A, P = np.empty((n + 1, 3)), np.empty((n + 1, 3)), np.empty((n + 1, 3))
        recursion.forward_recursion_into(self.R_JF, self.p_JF_J, self.g_F0, *(
            np.ascontiguousarray(v, dtype=float).reshape(n)
            for v in (theta, theta_dot, theta_ddot)), W, A, P)
        return W, A, P

    def link_poses(self, theta) -> list[RigidTransform]:
        """X_F0Fi for i = 0..n (forward kinematics of the chain frames)."""
        X = [RigidTransform()]
        for i, th in enumerate(np.asarray(theta, dtype=float).reshape(self.num_joints)):
            X_JF = RigidTransform(RotationMatrix(self.R_JF[i]), self.p_JF_J[i])
            X.append(X[-1] @ RigidTransform(RotationMatrix.MakeZRotation(th)) @ X_JF)
        return X

    def measurements(self, theta, theta_dot, theta_ddot, offsets) -> np.ndarray:
        """Noise-free accelerometer readings of all joints (n, 3), eq. (10), for sensor offsets
        ``offsets`` (n, 3) = d_i (from F_{i-1}'s origin to S_i, in S_i)."""
        th, thd, thdd = (np.asarray(v, dtype=float).reshape(self.num_joints)
                         for v in (theta, theta_dot, theta_ddot))
        W, A, P = self.forward_recursion(th, thd, thdd)
        D = self.check_offsets(offsets)
        out = np.empty((self.num_joints, 3))
        for i in range(self.num_joints):
            recursion.measurement_into(W[i], A[i], P[i], th[i], thd[i], thdd[i], D[i], out[i])
        return out

    def gyro_rates(self, theta, theta_dot, theta_ddot) -> np.ndarray:
        """Noise-free z-gyro readings (n,): w_{i-1,z} + theta_dot_i, eq. (8)."""
        W, _, _ = self.forward_recursion(theta, theta_dot, theta_ddot)
        return W[:-1, 2] + np.asarray(theta_dot, dtype=float).reshape(self.num_joints)

    def imu_signals(self, theta, theta_dot, theta_ddot, offsets) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free ``link_gyro`` (N, n) and ``link_accel`` (N, 3n) along a trajectory given
        as (N, n) arrays of joint angles, velocities and accelerations."""
        th, thd, thdd = (np.ascontiguousarray(np.atleast_2d(v), dtype=float)
                         for v in (theta, theta_dot, theta_ddot))
        return recursion.imu_signals_batch(self.R_JF, self.p_JF_J, self.g_F0,
                                           self.check_offsets(offsets), th, thd, thdd)

    def point_kinematics(self, q, v, a, *, link: int, p_JP_J
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p_WP, v_WP, a_WP (each (T, 3); a without gravity) of a point P fixed on link
        ``link`` (0-based, the child of joint ``link``) at ``p_JP_J`` from J's origin, for
        joint trajectories q, v, a (T, n) (:func:`recursion.point_kinematics_batch`)."""
        if not 0 <= link < self.num_joints:
            raise ConfigError(f"link must be in [0, {self.num_joints}), got {link!r}")
        q, v, a = (np.ascontiguousarray(np.atleast_2d(x), dtype=float) for x in (q, v, a))
        return recursion.point_kinematics_batch(
            np.ascontiguousarray(self.X_WF0.rotation().matrix()),
            np.ascontiguousarray(self.X_WF0.translation()), np.ascontiguousarray(self.R_JF),
            np.ascontiguousarray(self.p_JF_J), int(link),
            np.ascontiguousarray(p_JP_J, dtype=float).reshape(3), q, v, a)

    # ---------------------------------------------------------------- sensor placement
    def check_offsets(self, offsets) -> np.ndarray:
        """``offsets`` as a contiguous (n, 3) float array; ConfigError names a wrong shape or a
        non-finite entry."""
        D = np.asarray(offsets, dtype=float)
        if D.shape != (self.num_joints, 3):
            raise ConfigError(f"sensor_offsets must have shape ({self.num_joints}, 3) (one d_i "
                              f"per joint), got {D.shape}")
        bad = np.argwhere(~np.isfinite(D))
        if bad.size:
            i, k = bad[0]
            raise ConfigError(f"sensor_offsets[{i}][{k}] must be finite, got {D[i, k]!r}")
        return np.ascontiguousarray(D)

    def sensor_pose_in_body(self, joint: int, d) -> RigidTransform:
        """X_BS of the IMU of ``joint`` (0-based) for offset d (paper's S_i on link i's body)."""
        return self.X_BJ[joint] @ RigidTransform(np.asarray(d, dtype=float).reshape(3))

    def offsets_from_sensor_poses(self, bodies: Sequence[str],
                                  X_BS: Sequence[RigidTransform]) -> np.ndarray:
        """d_i (n, 3) from IMU poses; ConfigError unless IMU i sits on link i's body with the
        orientation of J_i (assumptions (1)-(4) of §2: z along joint i's axis)."""
        n = self.num_joints
        if len(bodies) != n or len(X_BS) != n:
            raise ConfigError(f"imus must have {n} entries (one per joint, in joint order), "
                              f"got {len(bodies)}")
        D = np.empty((n, 3))
        for i in range(n):
            if self.body_names and bodies[i] != self.body_names[i]:
                raise ConfigError(f"imus[{i}].body must be {self.body_names[i]!r} (the child "
                                  f"of joint {i + 1}), got {bodies[i]!r}")
            X_JS = self.X_BJ[i].inverse() @ X_BS[i]
            angle = X_JS.rotation().ToAngleAxis().angle()
            if abs(angle) > ORIENTATION_TOL:
                rpy = self.X_BJ[i].rotation().ToRollPitchYaw().vector()
                raise ConfigError(
                    f"imus[{i}] orientation must equal joint {i + 1}'s frame J_{i + 1} "
                    f"(rpy {np.round(rpy, 6).tolist()} on {bodies[i]!r}, z along the joint "
                    f"axis); it differs by {angle:.3g} rad")
            D[i] = X_JS.translation()
        return D
