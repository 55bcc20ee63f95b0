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
    """Per-joint drive parameters; every list has one entry per joint. As an override of a
    model's drives.yaml (``robot.drives``, ``rough.drives``) a field left out keeps the
    model's value (:meth:`over`)."""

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
        self._check_signs(prefix)

    def _check_signs(self, prefix: str) -> None:
        for name in ("gear_ratio", "motor_inertia", "joint_stiffness", "rated_torque"):
            require_positive(f"{prefix}.{name}", getattr(self, name))
        for name in ("motor_damping", "motor_coulomb", "joint_damping", "load_damping",
                     "load_coulomb"):
            require_nonnegative(f"{prefix}.{name}", getattr(self, name))

    def validate_given(self, prefix: str = "drives") -> None:
        """Checks the fields given (a partial override, :meth:`over`): each has the same
        number of entries, with the signs :meth:`validate` requires; ConfigError when none
        is given."""
        given = [f.name for f in dc.fields(self) if getattr(self, f.name)]
        if not given:
            raise ConfigError(f"{prefix} gives no parameter; leave it out (null) for the "
                              f"model's drives.yaml")
        n = len(getattr(self, given[0]))
        for name in given:
            require_length(f"{prefix}.{name}", getattr(self, name), n)
        self._check_signs(prefix)

    @property
    def is_complete(self) -> bool:
        """Every field but the optional ``rated_torque`` is given."""
        return all(getattr(self, f.name) for f in dc.fields(self) if f.name != "rated_torque")

    def over(self, base: "DriveParameters") -> "DriveParameters":
        """These parameters, each field left empty ([]) taken from ``base``: a config that
        changes the stiffness alone keeps the model's gear ratios, inertias and friction."""
        return dc.replace(base, **{f.name: list(getattr(self, f.name)) for f in dc.fields(self)
                                   if getattr(self, f.name)})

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


def resolve_drives(override: "DriveParameters | None", model: str) -> DriveParameters:
    """The drives of ``model`` with ``override``'s fields in place of the shipped
    drives.yaml's (:meth:`DriveParameters.over`; None: the file's, complete: ``override``
    without reading the file)."""
    if override is not None and override.is_complete:
        return override
    shipped = load_drive_parameters(model)
    return shipped if override is None else override.over(shipped)
