"""Drive (motor + gear + joint elasticity) parameters per joint: eq. (1)-(2) of Chen & Tomizuka.

The same dataclass serves the simulated robot (the "true" drive) and an estimator's nominal
model (the hatted values of eq. 3), so a model-uncertainty study is one config change.
Units: SI, radians. Motor-side quantities (J_m, D_m, F_mc) are at the motor, before the gear;
load-side quantities (K_J, D_J, D_l, F_lc) at the link.
"""


import dataclasses as dc

import numpy as np

from drake_jointest.validation import (
    ConfigError,
    require_length,
    require_nonnegative,
    require_positive,
)


@dc.dataclass
class DriveParameters:
    """Per-joint drive parameters; every list has one entry per joint."""

    #: N, gear ratio (motor angle / link angle), > 0.
    gear_ratio: list[float] = dc.field(default_factory=list)
    #: J_m, rotor inertia at the motor [kg m^2], > 0.
    motor_inertia: list[float] = dc.field(default_factory=list)
    #: D_m, viscous damping at the motor [N m s/rad], >= 0.
    motor_damping: list[float] = dc.field(default_factory=list)
    #: F_mc, Coulomb friction at the motor [N m], >= 0.
    motor_coulomb: list[float] = dc.field(default_factory=list)
    #: K_J, joint (reducer) stiffness at the link [N m/rad], > 0.
    joint_stiffness: list[float] = dc.field(default_factory=list)
    #: D_J, joint (reducer) damping at the link [N m s/rad], >= 0.
    joint_damping: list[float] = dc.field(default_factory=list)
    #: D_l, load-side viscous damping [N m s/rad], >= 0.
    load_damping: list[float] = dc.field(default_factory=list)
    #: F_lc, load-side Coulomb friction [N m], >= 0.
    load_coulomb: list[float] = dc.field(default_factory=list)
    #: Rated (continuous) motor torque at the motor [N m], > 0; [] = not known. Not a
    #: dynamics parameter: the scale of the torque sensor's errors and of the logs' checks.
    rated_torque: list[float] = dc.field(default_factory=list)

    @property
    def num_joints(self) -> int:
        return len(self.gear_ratio)

    def validate(self, prefix: str = "drives", num_joints: int | None = None) -> None:
        n = self.num_joints if num_joints is None else num_joints
        if n == 0:
            raise ConfigError(f"{prefix}.gear_ratio must list one value per joint, got none")
        for f in dc.fields(self):
            if f.name == "rated_torque" and not self.rated_torque:
                continue  # optional
            require_length(f"{prefix}.{f.name}", getattr(self, f.name), n)
        for name in ("gear_ratio", "motor_inertia", "joint_stiffness", "rated_torque"):
            require_positive(f"{prefix}.{name}", getattr(self, name))
        for name in ("motor_damping", "motor_coulomb", "joint_damping", "load_damping",
                     "load_coulomb"):
            require_nonnegative(f"{prefix}.{name}", getattr(self, name))

    def arrays(self) -> dict[str, np.ndarray]:
        """The parameters as float arrays (one entry per joint), keyed by field name."""
        return {f.name: np.asarray(getattr(self, f.name), dtype=float) for f in dc.fields(self)}

    def scaled(self, *, stiffness: float = 1.0, damping: float = 1.0) -> "DriveParameters":
        """A copy with K_J and D_J scaled, e.g. the paper's "-Unc" study (2x both, §V-E)."""
        return dc.replace(self,
                          joint_stiffness=[k * stiffness for k in self.joint_stiffness],
                          joint_damping=[d * damping for d in self.joint_damping])


def load_drive_parameters(model: str) -> DriveParameters:
    """Loads the ``drives.yaml`` shipped beside a model (see drake_jointest.plant.models)."""
    from drake_jointest.config import load_config
    from drake_jointest.plant.models import drive_parameters_path

    return load_config(DriveParameters, filename=drive_parameters_path(model))
