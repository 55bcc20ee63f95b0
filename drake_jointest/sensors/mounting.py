"""Where a sensor sits (a body or frame plus a pose) and its noise-free kinematic readings.

The true signals come from Drake's own sensors, wired to the plant's body-kinematics ports:
``Accelerometer(body, X_BS, gravity)`` outputs the specific force ``a_WS_S - g_S`` and
``Gyroscope(body, X_BS)`` outputs ``w_WS_S``. :func:`specific_force_S` and
:func:`angular_velocity_S` compute the same readings from a plant context (for estimators and
tests that need h(q, v, vdot) without a diagram).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex, RigidBody
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import Accelerometer, Gyroscope

from drake_jointest.validation import ConfigError


def ResolveMounting(plant: MultibodyPlant, *, name: str, xyz: Sequence[float],
                    rpy: Sequence[float], field: str) -> tuple[RigidBody, RigidTransform]:
    """The body B and pose X_BS of a sensor frame S given at ``xyz``/``rpy`` in the body or
    frame called ``name``.

    A frame F that is not a body frame (e.g. a welded ``tcp`` frame) gives X_BS = X_BF X_FS.
    Raises ConfigError naming ``field``, the value and the available bodies.
    """
    X_FS = RigidTransform(RollPitchYaw(np.asarray(rpy, dtype=float)),
                          np.asarray(xyz, dtype=float))
    try:
        if plant.HasBodyNamed(name):
            return plant.GetBodyByName(name), X_FS
        if plant.HasFrameNamed(name):
            frame = plant.GetFrameByName(name)
            return frame.body(), frame.GetFixedPoseInBodyFrame() @ X_FS
    except RuntimeError as e:  # e.g. a name present in several model instances
        raise ConfigError(f"{field}: {name!r} is ambiguous: {e}") from None
    bodies = sorted({plant.get_body(BodyIndex(i)).name() for i in range(plant.num_bodies())})
    raise ConfigError(f"{field} = {name!r} is not a body or frame of the plant "
                      f"(bodies: {bodies})")


def gravity_W(plant: MultibodyPlant) -> np.ndarray:
    """The plant's gravity vector g_W (pass it to every accelerometer)."""
    return np.array(plant.gravity_field().gravity_vector(), dtype=float)


def AddTrueAccelerometer(builder: DiagramBuilder, *, plant: MultibodyPlant, body: RigidBody,
                         X_BS: RigidTransform, name: str) -> Accelerometer:
    """Adds Drake's ``Accelerometer`` (with the plant's gravity) wired to ``plant``."""
    accel = builder.AddNamedSystem(name, Accelerometer(body, X_BS, gravity_W(plant)))
    _connect_kinematics(builder, plant, accel, accelerations=True)
    return accel


def AddTrueGyroscope(builder: DiagramBuilder, *, plant: MultibodyPlant, body: RigidBody,
                     X_BS: RigidTransform, name: str) -> Gyroscope:
    """Adds Drake's ``Gyroscope`` (w_WS_S) wired to ``plant``."""
    gyro = builder.AddNamedSystem(name, Gyroscope(body, X_BS))
    _connect_kinematics(builder, plant, gyro, accelerations=False)
    return gyro


def _connect_kinematics(builder, plant, sensor, *, accelerations: bool) -> None:
    builder.Connect(plant.get_body_poses_output_port(), sensor.get_body_poses_input_port())
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    sensor.get_body_velocities_input_port())
    if accelerations:
        builder.Connect(plant.get_body_spatial_accelerations_output_port(),
                        sensor.get_body_accelerations_input_port())


def specific_force_S(plant: MultibodyPlant, context, *, body: RigidBody, X_BS: RigidTransform,
                     vdot: np.ndarray) -> np.ndarray:
    """Noise-free accelerometer reading f_S = R_SW (a_WS_W - g_W) at the plant state in
    ``context`` with generalized accelerations ``vdot`` (Wang et al. 2013 eq. (9) without
    noise; Chen & Tomizuka 2014 eq. (16) solved for f_a = R_a^T (p_e_ddot + g_s), g_s up)."""
    A_WB_W = plant.CalcSpatialAccelerationsFromVdot(context, vdot)[int(body.index())]
    X_WB = plant.EvalBodyPoseInWorld(context, body)
    w_WB_W = plant.EvalBodySpatialVelocityInWorld(context, body).rotational()
    p_BoSo_W = X_WB.rotation() @ X_BS.translation()
    a_WS_W = A_WB_W.Shift(p_BoSo_W, w_WB_W).translational()
    R_WS = X_WB.rotation() @ X_BS.rotation()
    return R_WS.inverse() @ (a_WS_W - gravity_W(plant))


def angular_velocity_S(plant: MultibodyPlant, context, *, body: RigidBody,
                       X_BS: RigidTransform) -> np.ndarray:
    """Noise-free gyroscope reading w_WS_S (the IMU's uniaxial gyro reads its z component)."""
    X_WB = plant.EvalBodyPoseInWorld(context, body)
    w_WB_W = plant.EvalBodySpatialVelocityInWorld(context, body).rotational()
    R_WS = X_WB.rotation() @ X_BS.rotation()
    return R_WS.inverse() @ w_WB_W
