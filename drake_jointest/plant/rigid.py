"""The rigid load-side plant: the robot description parsed as is (no rotors, no springs).

Estimators own one (with its own context) for kinematics: Jacobians, bias accelerations,
forward kinematics of the estimates. :func:`SharedRigidRobot` hands out one parsed plant per
model file for such read-only use (an estimator build parsed the model twice, ~0.5 ms each,
and derived the same chain and Jacobian rank again on every replay). Its joint order is the model's joint order, which is the
order of every per-joint vector in this project.
"""

from __future__ import annotations

import dataclasses as dc
import functools
from typing import TYPE_CHECKING

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint

from drake_jointest.plant.models import DEFAULT_MODEL, model_path

if TYPE_CHECKING:
    from drake_jointest.kinematics.chain import SerialChain


@dc.dataclass
class RigidRobot:
    """A finalized rigid plant with the handles estimators need."""

    plant: MultibodyPlant
    joints: list[RevoluteJoint]

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    @functools.cached_property
    def chain(self) -> "SerialChain":
        """The plant's serial chain (:meth:`SerialChain.FromPlant`), derived once. Raises
        ConfigError unless the joints form one serial chain."""
        # Imported here: kinematics.chain imports this module.
        from drake_jointest.kinematics.chain import SerialChain

        return SerialChain.FromPlant(self.plant)


def revolute_joints_in_order(plant: MultibodyPlant) -> list[RevoluteJoint]:
    """The plant's revolute joints ordered by position index (the per-joint vector order)."""
    joints = [plant.get_joint(j) for j in plant.GetJointIndices()]
    joints = [j for j in joints if j.num_positions() == 1 and j.type_name() == "revolute"]
    return sorted(joints, key=lambda j: j.position_start())


def MakeRigidRobot(model: str = "fanuc_m16ib20", *, time_step: float = 0.0) -> RigidRobot:
    """Parses ``model`` (short name or path) into a finalized rigid MultibodyPlant.

    The plant has no SceneGraph: it is for kinematics and dynamics queries only.
    """
    plant = MultibodyPlant(time_step)
    Parser(plant).AddModels(str(model_path(model)))
    plant.Finalize()
    return RigidRobot(plant=plant, joints=revolute_joints_in_order(plant))


def SharedRigidRobot(model: str = DEFAULT_MODEL) -> RigidRobot:
    """The rigid robot of ``model`` parsed once per process and model file version (path,
    modification time, size: an edited file is parsed again), shared by every caller. For
    read-only use: queries on a context of one's own; :func:`MakeRigidRobot` gives a plant
    of one's own."""
    path = model_path(model).resolve()
    stat = path.stat()
    return _parsed_rigid_robot(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=16)
def _parsed_rigid_robot(path: str, mtime_ns: int, size: int) -> RigidRobot:
    del mtime_ns, size  # part of the cache key only
    return MakeRigidRobot(path)
