"""Plant-side errors: the true robot is the nominal model plus drawn errors.

The estimators and the controller use the nominal model only (the model's URDF and its
``drives.yaml``, or ``RobotConfig.drives``). The *simulated* robot is that model with the
errors of a :class:`PlantErrors` applied by :func:`drake_jointest.plant.elastic.AddElasticRobot`:

- drives: scales on K_J, D_J, J_m and the motor torque constant;
- friction: a Stribeck law with a position ripple replaces the nominal smooth-Coulomb law, at
  the motor and at the load side (magnitudes as scales of the nominal F_c and D);
- reducer: lost motion (a dead band ±b), a soft zone at low torque (K_0 = r K_J), hysteresis
  (a Dahl friction element in the gear);
- kinematics: joint zero offsets and joint-origin (link length) errors, a payload at the flange;
- an extra vibration mode: the base rocking on a compliant foundation about world x and y.

:class:`PlantErrorDistribution` holds the spreads a "randomized robot" is drawn from (each with
its source; the numbers and their reasoning are in docs/error_models_plant.md) and
:func:`draw_plant_errors` draws one, seeded. :func:`truth_record` gives the drawn truth as
JSON-able values for a log's ``meta["truth"]``.

Every per-joint list has one entry per joint, or none (the ideal value: scale 1, zero error).
The default ``PlantErrors()`` is the estimator's twin: the plant is then bit-identical to the
plant without errors.

No ``from __future__ import annotations`` here: ``yaml_load_typed`` needs real annotations.
"""

import dataclasses as dc
import math
from typing import Optional

import numpy as np

from drake_jointest.jit import kernel
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.validation import (
    ConfigError,
    require_finite,
    require_nonnegative,
    require_positive,
)

#: One arc minute [rad]: reducer catalogues quote lost motion and hysteresis in arcmin.
ARCMIN = math.pi / (180.0 * 60.0)


def _per_joint(prefix: str, values: list, n: Optional[int]) -> None:
    """Refuses a per-joint list whose length is neither 0 (none) nor n."""
    if n is not None and len(values) not in (0, n):
        raise ConfigError(f"{prefix} must have {n} entries (one per joint) or none, got "
                          f"{len(values)}")


def _array(values: list, n: int, default: float) -> np.ndarray:
    """A per-joint list as an array of n values, ``default`` where the list is empty."""
    return np.full(n, float(default)) if len(values) == 0 else np.asarray(values, dtype=float)


@dc.dataclass
class FrictionErrors:
    """The true friction law at one side of a drive (the motor shaft or the link), relative to
    the nominal one. With v the velocity and q the angle of that side,

        τ_f = −(1 + a cos(q + φ)) [F_c + (F_s − F_c) exp(−(v/v_s)²)] tanh(v/v_ε) − D v

    with F_c = ``coulomb_scale`` × the nominal Coulomb friction (F_mc or F_lc), F_s =
    ``static_ratio`` × F_c (the Stribeck peak at breakaway), D = ``viscous_scale`` × the
    nominal viscous coefficient (D_m or D_l), a ripple of relative amplitude a once per
    revolution of that side's shaft, and v_ε the smoothing velocity of the sign. Every list
    empty gives exactly the nominal law F_c tanh(v/v_ε) + D v. Motor-side values are at the
    motor (v = q̇_m [rad/s], q = q_m), load-side values at the link (v = q̇_l, q = q_l).

    The sign's smoothing is numerical, not physical: the plant applies friction explicitly, so
    its slope at zero velocity, max m / v_ε, acts as an explicit damper bounded by the step's
    stability (see elastic_systems.DriveFriction). The true law therefore keeps the nominal
    law's slope: v_ε = v_ε,nominal max(1, (1 + a) F_s / F_c,nominal) per joint
    (:func:`smoothing_velocity`), with v_ε,nominal = ``RobotConfig.friction_velocity_scale``
    (link side; N v_ε at the motor). A larger true friction widens the smoothing instead of
    stiffening the damper.
    """

    #: F_c / nominal F_c (> 0); empty: 1.
    coulomb_scale: list[float] = dc.field(default_factory=list)
    #: F_s / F_c (>= 1); empty: 1 (no Stribeck peak).
    static_ratio: list[float] = dc.field(default_factory=list)
    #: v_s [rad/s] at this side (> 0); required where static_ratio != 1.
    stribeck_velocity: list[float] = dc.field(default_factory=list)
    #: D / nominal D (>= 0); empty: 1.
    viscous_scale: list[float] = dc.field(default_factory=list)
    #: a, ripple amplitude as a fraction of the friction magnitude (0 <= a < 1); empty: 0.
    ripple: list[float] = dc.field(default_factory=list)
    #: φ [rad], phase of the ripple; empty: 0.
    ripple_phase: list[float] = dc.field(default_factory=list)

    def validate(self, prefix: str = "friction", num_joints: Optional[int] = None) -> None:
        for f in dc.fields(self):
            _per_joint(f"{prefix}.{f.name}", getattr(self, f.name), num_joints)
        require_positive(f"{prefix}.coulomb_scale", self.coulomb_scale)
        require_nonnegative(f"{prefix}.viscous_scale", self.viscous_scale)
        require_positive(f"{prefix}.stribeck_velocity", self.stribeck_velocity)
        require_finite(f"{prefix}.ripple_phase", self.ripple_phase)
        for i, r in enumerate(self.static_ratio):
            if not (math.isfinite(r) and r >= 1.0):
                raise ConfigError(f"{prefix}.static_ratio[{i}] must be >= 1 (F_s >= F_c), got "
                                  f"{float(r)!r}")
        for i, a in enumerate(self.ripple):
            if not (math.isfinite(a) and 0.0 <= a < 1.0):
                raise ConfigError(f"{prefix}.ripple[{i}] must lie in [0, 1), got {float(a)!r}")
        if any(r != 1.0 for r in self.static_ratio) and not self.stribeck_velocity:
            raise ConfigError(f"{prefix}.stribeck_velocity must be given with "
                              f"{prefix}.static_ratio = {self.static_ratio!r}")

    def law(self, n: int, *, coulomb: np.ndarray, viscous: np.ndarray) -> dict[str, np.ndarray]:
        """The true law's coefficients (n each) for nominal Coulomb and viscous values:
        keys ``coulomb``, ``static``, ``stribeck_velocity`` (inf where there is no peak),
        ``viscous``, ``ripple``, ``ripple_phase``."""
        F_c = _array(self.coulomb_scale, n, 1.0) * coulomb
        return {"coulomb": F_c, "static": _array(self.static_ratio, n, 1.0) * F_c,
                "stribeck_velocity": _array(self.stribeck_velocity, n, math.inf),
                "viscous": _array(self.viscous_scale, n, 1.0) * viscous,
                "ripple": _array(self.ripple, n, 0.0),
                "ripple_phase": _array(self.ripple_phase, n, 0.0)}

    def smoothing_velocity(self, n: int, *, coulomb: np.ndarray,
                           velocity_scale: float) -> np.ndarray:
        """v_ε per joint (link-side units, like ``velocity_scale``) that keeps the slope at
        zero velocity of the nominal law F_c,nominal tanh(v/v_ε,nominal)."""
        law = self.law(n, coulomb=coulomb, viscous=np.zeros(n))
        peak = (1.0 + law["ripple"]) * law["static"]
        ratio = np.where(coulomb > 0.0, peak / np.where(coulomb > 0.0, coulomb, 1.0), 1.0)
        return velocity_scale * np.maximum(1.0, ratio)

    def is_nominal(self, n: int) -> bool:
        """Whether this is exactly the nominal law (every scale 1, no peak, no ripple)."""
        return bool(np.all(_array(self.coulomb_scale, n, 1.0) == 1.0)
                    and np.all(_array(self.viscous_scale, n, 1.0) == 1.0)
                    and not self.changes_the_law(n))

    def changes_the_law(self, n: int) -> bool:
        """Whether the Stribeck peak or the ripple is present (the magnitudes alone are
        representable by the nominal law with scaled coefficients)."""
        return bool(np.any(_array(self.static_ratio, n, 1.0) != 1.0)
                    or np.any(_array(self.ripple, n, 0.0) != 0.0))


@dc.dataclass
class PlantErrors:
    """The drawn errors of one true robot. The default (every list empty, zero payload, rigid
    base) is the ideal twin of the nominal model."""

    # -- drives (per joint): the true value is the nominal one times the scale ---------------
    #: K_J,true / K_J (> 0).
    stiffness_scale: list[float] = dc.field(default_factory=list)
    #: D_J,true / D_J (>= 0).
    damping_scale: list[float] = dc.field(default_factory=list)
    #: J_m,true / J_m (> 0).
    motor_inertia_scale: list[float] = dc.field(default_factory=list)
    #: The motor produces τ_cmd × this scale (> 0): the drive's current loop converts the
    #: torque command with the nominal torque constant.
    torque_constant_scale: list[float] = dc.field(default_factory=list)

    # -- friction: the true law (see FrictionErrors) ----------------------------------------
    motor_friction: FrictionErrors = dc.field(default_factory=FrictionErrors)
    load_friction: FrictionErrors = dc.field(default_factory=FrictionErrors)

    # -- reducer (per joint), a force element of the plant (see ReducerLaw) ----------------
    #: b [rad], half-width of the lost-motion dead band of the reducer (>= 0): the gear
    #: transmits no spring torque for |δ| <= b.
    backlash_rad: list[float] = dc.field(default_factory=list)
    #: r = K_0 / K_J,true in the soft zone at low torque (0 < r <= 1).
    softening_ratio: list[float] = dc.field(default_factory=list)
    #: δ_t [rad], width of the soft zone in elastic deflection (beyond the dead band); the
    #: transition torque is T_t = r K_J δ_t (>= 0; required with softening_ratio).
    softening_deflection_rad: list[float] = dc.field(default_factory=list)
    #: w [rad], hysteresis loss: the width in deflection of the torque-deflection loop on the
    #: stiff part of the curve, from a gear friction H = K_J,true w / 2 (>= 0).
    hysteresis_rad: list[float] = dc.field(default_factory=list)
    #: Stiffness of the hysteresis (Dahl) element right after a reversal, as a fraction of
    #: K_J,true (> 0): it sets how round the loop's corners are, and adds to K_J in the
    #: time-step stability check.
    hysteresis_reversal_stiffness: float = 1.0

    # -- kinematics ------------------------------------------------------------------------
    #: Δq_0 [rad] per joint: the true link sits at joint coordinate q where the nominal model
    #: puts it at q + Δq_0 (the joint frame is rotated by Δq_0 about the joint axis).
    joint_zero_offset_rad: list[float] = dc.field(default_factory=list)
    #: Δp [m] per joint, [x, y, z] added to the joint origin (the URDF ``origin xyz``, in the
    #: parent link's frame).
    link_length_error_m: list[list[float]] = dc.field(default_factory=list)
    #: Mass [kg] of a payload welded to the tool flange (frame ``tool0``; the TCP frame where a
    #: model has no tool0) that the nominal model lacks (>= 0).
    payload_mass_kg: float = 0.0
    #: p_FoPcm_F [m], the payload's centre of mass in the flange frame F.
    payload_com_m: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Central principal moments [kg m²] of the payload about axes parallel to F; empty: a
    #: point mass.
    payload_inertia_kgm2: list[float] = dc.field(default_factory=list)

    # -- an extra vibration mode: base rocking on its foundation -------------------------------
    #: [f_x, f_y] [Hz]: the base stands on two revolute spring-dampers about world x and y
    #: through the base frame's origin (the floor plate), stiff enough that the whole robot
    #: at home (q_l = 0), joints locked, rocks at these frequencies: k = (2π f)² I_axis.
    #: 0 keeps the base rigid about that axis; empty: the base is welded to the world (the
    #: nominal model).
    base_frequency_hz: list[float] = dc.field(default_factory=list)
    #: [ζ_x, ζ_y] damping ratios of the two rocking modes (c = 2 ζ √(k I_axis)); empty: 0.
    base_damping_ratio: list[float] = dc.field(default_factory=list)

    def validate(self, prefix: str = "errors", num_joints: Optional[int] = None) -> None:
        n = num_joints
        for name in ("stiffness_scale", "damping_scale", "motor_inertia_scale",
                     "torque_constant_scale", "backlash_rad", "softening_ratio",
                     "softening_deflection_rad", "hysteresis_rad", "joint_zero_offset_rad",
                     "link_length_error_m"):
            _per_joint(f"{prefix}.{name}", getattr(self, name), n)
        for name in ("stiffness_scale", "motor_inertia_scale", "torque_constant_scale"):
            require_positive(f"{prefix}.{name}", getattr(self, name))
        for name in ("damping_scale", "backlash_rad", "softening_deflection_rad",
                     "hysteresis_rad"):
            require_nonnegative(f"{prefix}.{name}", getattr(self, name))
        for i, r in enumerate(self.softening_ratio):
            if not (math.isfinite(r) and 0.0 < r <= 1.0):
                raise ConfigError(f"{prefix}.softening_ratio[{i}] must lie in (0, 1], got "
                                  f"{float(r)!r}")
        if bool(self.softening_ratio) != bool(self.softening_deflection_rad):
            raise ConfigError(f"{prefix}.softening_ratio and {prefix}.softening_deflection_rad "
                              f"must be given together, got {self.softening_ratio!r} and "
                              f"{self.softening_deflection_rad!r}")
        require_positive(f"{prefix}.hysteresis_reversal_stiffness",
                         self.hysteresis_reversal_stiffness)
        require_finite(f"{prefix}.joint_zero_offset_rad", self.joint_zero_offset_rad)
        for i, dp in enumerate(self.link_length_error_m):
            if len(dp) != 3:
                raise ConfigError(f"{prefix}.link_length_error_m[{i}] must be [x, y, z], got "
                                  f"{dp!r}")
            require_finite(f"{prefix}.link_length_error_m[{i}]", dp)
        require_nonnegative(f"{prefix}.payload_mass_kg", self.payload_mass_kg)
        if len(self.payload_com_m) != 3:
            raise ConfigError(f"{prefix}.payload_com_m must be [x, y, z], got "
                              f"{self.payload_com_m!r}")
        require_finite(f"{prefix}.payload_com_m", self.payload_com_m)
        if len(self.payload_inertia_kgm2) not in (0, 3):
            raise ConfigError(f"{prefix}.payload_inertia_kgm2 must be [Ixx, Iyy, Izz] or empty, "
                              f"got {self.payload_inertia_kgm2!r}")
        require_nonnegative(f"{prefix}.payload_inertia_kgm2", self.payload_inertia_kgm2)
        if len(self.payload_inertia_kgm2) == 3:
            a, b, c = self.payload_inertia_kgm2
            if a + b < c or b + c < a or a + c < b:
                raise ConfigError(f"{prefix}.payload_inertia_kgm2 = {self.payload_inertia_kgm2!r}"
                                  f" violates the triangle inequality of principal moments")
        if len(self.base_frequency_hz) not in (0, 2):
            raise ConfigError(f"{prefix}.base_frequency_hz must be [f_x, f_y] or empty, got "
                              f"{self.base_frequency_hz!r}")
        require_nonnegative(f"{prefix}.base_frequency_hz", self.base_frequency_hz)
        if len(self.base_damping_ratio) not in (0, len(self.base_frequency_hz)):
            raise ConfigError(f"{prefix}.base_damping_ratio must have one entry per "
                              f"base_frequency_hz entry or none, got {self.base_damping_ratio!r}")
        require_nonnegative(f"{prefix}.base_damping_ratio", self.base_damping_ratio)
        self.motor_friction.validate(f"{prefix}.motor_friction", n)
        self.load_friction.validate(f"{prefix}.load_friction", n)

    # -- effective values ------------------------------------------------------------------
    def true_drives(self, nominal: DriveParameters) -> DriveParameters:
        """``nominal`` with the drive errors applied: K_J, D_J, J_m scaled, and the true
        Coulomb and viscous magnitudes of both friction laws (the Stribeck peak, ripple and
        torque constant have no place in DriveParameters)."""
        n = nominal.num_joints
        p = nominal.arrays()
        motor = self.motor_friction.law(n, coulomb=p["motor_coulomb"],
                                        viscous=p["motor_damping"])
        load = self.load_friction.law(n, coulomb=p["load_coulomb"], viscous=p["load_damping"])

        def scaled(key, values, default=1.0):
            if not values:
                return list(getattr(nominal, key))
            return (p[key] * _array(values, n, default)).tolist()

        def law_value(key, nominal_key, law, scale_list):
            return list(getattr(nominal, nominal_key)) if not scale_list else law[key].tolist()

        return dc.replace(
            nominal,
            joint_stiffness=scaled("joint_stiffness", self.stiffness_scale),
            joint_damping=scaled("joint_damping", self.damping_scale),
            motor_inertia=scaled("motor_inertia", self.motor_inertia_scale),
            motor_coulomb=law_value("coulomb", "motor_coulomb", motor,
                                    self.motor_friction.coulomb_scale),
            motor_damping=law_value("viscous", "motor_damping", motor,
                                    self.motor_friction.viscous_scale),
            load_coulomb=law_value("coulomb", "load_coulomb", load,
                                   self.load_friction.coulomb_scale),
            load_damping=law_value("viscous", "load_damping", load,
                                   self.load_friction.viscous_scale))

    def torque_constant(self, n: int) -> np.ndarray:
        """k_τ,true / k_τ per joint."""
        return _array(self.torque_constant_scale, n, 1.0)

    def reducer(self, stiffness: np.ndarray) -> "ReducerLaw":
        """The reducer's torque-deflection law for the true stiffnesses K_J,true (n)."""
        n = len(stiffness)
        H = 0.5 * stiffness * _array(self.hysteresis_rad, n, 0.0)
        return ReducerLaw(stiffness=np.asarray(stiffness, dtype=float),
                          backlash=_array(self.backlash_rad, n, 0.0),
                          soft_stiffness=_array(self.softening_ratio, n, 1.0) * stiffness,
                          soft_deflection=_array(self.softening_deflection_rad, n, 0.0),
                          hysteresis_torque=H,
                          hysteresis_stiffness=0.5 * self.hysteresis_reversal_stiffness
                          * stiffness)

    def joint_offsets(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(Δq_0 (n), Δp (n, 3))."""
        dq = _array(self.joint_zero_offset_rad, n, 0.0)
        dp = (np.zeros((n, 3)) if not self.link_length_error_m
              else np.asarray(self.link_length_error_m, dtype=float).reshape(n, 3))
        return dq, dp

    def has_kinematic_errors(self) -> bool:
        return bool(np.any(np.asarray(self.joint_zero_offset_rad, dtype=float) != 0.0)
                    or np.any(np.asarray(self.link_length_error_m, dtype=float) != 0.0))

    def has_base_mode(self) -> bool:
        return any(f > 0.0 for f in self.base_frequency_hz)

    def is_ideal(self, num_joints: int) -> bool:
        """Whether these errors leave the nominal model unchanged (the twin)."""
        n = num_joints
        ones = ("stiffness_scale", "damping_scale", "motor_inertia_scale",
                "torque_constant_scale", "softening_ratio")
        zeros = ("backlash_rad", "hysteresis_rad")
        return (all(np.all(_array(getattr(self, k), n, 1.0) == 1.0) for k in ones)
                and all(np.all(_array(getattr(self, k), n, 0.0) == 0.0) for k in zeros)
                and not self.has_kinematic_errors() and self.payload_mass_kg == 0.0
                and not self.has_base_mode() and self.motor_friction.is_nominal(n)
                and self.load_friction.is_nominal(n))


@dc.dataclass(frozen=True)
class ReducerLaw:
    """The reducer's torque τ_s(δ) and gear friction z per joint (arrays of n), δ the
    deflection (link minus motor side, link units).

    Lost motion and soft zone, with e = δ − clip(δ, −b, b) the deflection beyond the dead band:

        τ_s(δ) = K_J e − (K_J − K_0) clip(e, −δ_t, δ_t)

    (K_0 = r K_J up to |e| = δ_t, i.e. up to the transition torque T_t = K_0 δ_t, then K_J: the
    piecewise-linear curve of reducer catalogues). Hysteresis: a Dahl friction element z in
    parallel, dz/dδ = σ (1 − (z/H) sgn δ̇) (Dahl 1976), which saturates at ±H and makes the
    loading and unloading branches of the curve differ by 2H in torque (2H/K in deflection).
    Rate-independent, so it stays a hysteresis at any speed, and over one step of deflection
    change Δ it has the exact solution z⁺ = sH + (z − sH) exp(−σ|Δ|/H), s = sgn Δ, which never
    overshoots ±H (no stability limit from the friction itself; its stiffness, at most 2σ,
    adds to K_J).
    """

    stiffness: np.ndarray
    backlash: np.ndarray
    soft_stiffness: np.ndarray
    soft_deflection: np.ndarray
    hysteresis_torque: np.ndarray
    #: Dahl's σ (the element's slope at z = 0; 2σ right after a reversal).
    hysteresis_stiffness: np.ndarray

    @property
    def is_linear(self) -> bool:
        return bool(np.all(self.backlash == 0.0)
                    and np.all((self.soft_stiffness == self.stiffness)
                               | (self.soft_deflection == 0.0)))

    @property
    def has_hysteresis(self) -> bool:
        return bool(np.any(self.hysteresis_torque > 0.0))

    def spring_torque(self, delta: np.ndarray) -> np.ndarray:
        """τ_s(δ) (without the hysteresis)."""
        e = delta - np.clip(delta, -self.backlash, self.backlash)
        return (self.stiffness * e - (self.stiffness - self.soft_stiffness)
                * np.clip(e, -self.soft_deflection, self.soft_deflection))

    def deflection(self, torque: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`spring_torque` on the loaded side: δ with τ_s(δ) = τ, the
        teeth in contact on the side of the load (δ = 0 at τ = 0, the middle of the dead
        band)."""
        tau = np.asarray(torque, dtype=float)
        T_t = self.soft_stiffness * self.soft_deflection
        a = np.abs(tau)
        e = np.where(a <= T_t, a / self.soft_stiffness,
                     self.soft_deflection + (a - T_t) / self.stiffness)
        return np.sign(tau) * (self.backlash + e)

    def _hysteresis_rate(self) -> np.ndarray:
        H = self.hysteresis_torque
        return np.where(H > 0.0, self.hysteresis_stiffness / np.where(H > 0.0, H, 1.0), 0.0)

    def hysteresis_step(self, z: np.ndarray, change: np.ndarray) -> np.ndarray:
        """z after the deflection changed by ``change`` (exact Dahl solution)."""
        H = self.hysteresis_torque
        s = np.sign(change)
        return s * H + (z - s * H) * np.exp(-self._hysteresis_rate() * np.abs(change))

    def torque_history(self, delta: np.ndarray) -> np.ndarray:
        """τ_s(δ) + z along a deflection history ``delta`` (T, n), the gear friction relaxed
        (z = 0) at the first sample as the plant starts it: the torque the reducer carries,
        for fits of this law to a log (compiled: the Dahl element is a recursion in time). A
        NaN in ``delta`` makes z NaN from there on: pass a finite history."""
        delta = np.ascontiguousarray(delta, dtype=float)
        if delta.ndim != 2:
            raise ValueError(f"delta must be (T, n), got shape {delta.shape}")
        z = np.empty_like(delta)
        H = np.broadcast_to(self.hysteresis_torque, delta.shape[1:]).astype(float)
        rate = np.broadcast_to(self._hysteresis_rate(), delta.shape[1:]).astype(float)
        _dahl_history(delta, H, rate, z)
        return self.spring_torque(delta) + z


@kernel
def _dahl_history(delta, H, rate, z):
    """z (T, n) of :meth:`ReducerLaw.hysteresis_step` applied along ``delta`` from z = 0."""
    T, n = delta.shape
    for i in range(n):
        zi = 0.0
        for k in range(T):
            change = delta[k, i] - delta[k - 1, i] if k > 0 else 0.0
            if H[i] > 0.0 and change != 0.0:
                s = 1.0 if change > 0.0 else -1.0
                zi = s * H[i] + (zi - s * H[i]) * math.exp(-rate[i] * abs(change))
            z[k, i] = zi


# --------------------------------------------------------------------------------------------
# The distribution of a randomized robot
# --------------------------------------------------------------------------------------------

@dc.dataclass
class PlantErrorDistribution:
    """The spreads a randomized true robot is drawn from (:func:`draw_plant_errors`). Scales
    are log-normal (scale = exp(σ ξ), ξ ~ N(0, 1): positive, median 1, σ ≈ the relative
    standard deviation); *_range fields are [low, high] of a uniform draw; a zero spread (or
    range [0, 0]) draws no error of that kind. Sources and reasoning per number:
    docs/error_models_plant.md.
    """

    #: σ of ln(K_J,true/K_J): 0.15. Reducer catalogues give typical (not guaranteed) torsional
    #: rigidity; the stiffness identified on robots varies with posture and load by 10-20 %.
    stiffness_log_std: float = 0.15
    #: σ of ln(D_J,true/D_J): 0.3. Structural damping is the least known drive parameter.
    damping_log_std: float = 0.3
    #: σ of ln(J_m,true/J_m): 0.05. Catalogue rotor inertia; brake and encoder add a few %.
    motor_inertia_log_std: float = 0.05
    #: σ of ln(k_τ,true/k_τ): 0.03. Servo-motor torque-constant tolerance and its drift with
    #: magnet temperature (about −0.1 %/K for NdFeB over a 30 K rise).
    torque_constant_log_std: float = 0.03
    #: σ of ln(F_c,true/F_c) at both sides: 0.2. Joint friction changes by tens of % with
    #: temperature and load (Bittencourt et al. 2010, IROS; Simoni et al. 2017, Robotica).
    coulomb_log_std: float = 0.2
    #: σ of ln(D_true/D) at both sides: 0.2 (same sources; viscous friction of the grease).
    viscous_log_std: float = 0.2
    #: F_s/F_c: uniform in [1.1, 1.5] (Armstrong-Hélouvry, Dupont & Canudas de Wit 1994).
    static_ratio_range: list[float] = dc.field(default_factory=lambda: [1.1, 1.5])
    #: v_s at the motor [rad/s]: uniform in [10, 30] (the motor speeds, one to a few
    #: hundred rpm, below which friction curves of robot joints rise towards breakaway;
    #: above the smoothing N v_ε of the sign so that the peak is not smoothed away).
    motor_stribeck_velocity_range: list[float] = dc.field(default_factory=lambda: [10.0, 30.0])
    #: v_s at the link [rad/s]: uniform in [0.1, 0.3] (the same order at the link, above the
    #: smoothing velocity of 0.02-0.05 rad/s).
    load_stribeck_velocity_range: list[float] = dc.field(default_factory=lambda: [0.1, 0.3])
    #: a, ripple of the friction once per motor revolution: uniform in [0, 0.1]
    #: (position-dependent friction of a few to 10 % in robot joints, Bittencourt et al.).
    motor_ripple_range: list[float] = dc.field(default_factory=lambda: [0.0, 0.1])
    #: a, ripple once per link revolution (reducer output bearing): uniform in [0, 0.05].
    load_ripple_range: list[float] = dc.field(default_factory=lambda: [0.0, 0.05])
    #: b [rad]: uniform in [0, 0.5] arcmin (RV reducers: lost motion ≤ 1 arcmin = 2b, Nabtesco
    #: RV-N catalogue, measured at ±3 % of the rated torque).
    backlash_range_rad: list[float] = dc.field(default_factory=lambda: [0.0, 0.5 * ARCMIN])
    #: K_0/K_J: uniform in [0.3, 0.7] (low-torque spring rate K1 against K3 in Harmonic Drive
    #: RSF/CSF catalogues; RV hysteresis curves are likewise softer near zero torque).
    softening_ratio_range: list[float] = dc.field(default_factory=lambda: [0.3, 0.7])
    #: δ_t [rad]: uniform in [0.5, 1.0] arcmin (the soft zone of the same curves: θ1 of a few
    #: 1e-4 rad; the RV lost-motion band is about 1 arcmin wide).
    softening_deflection_range_rad: list[float] = dc.field(
        default_factory=lambda: [0.5 * ARCMIN, 1.0 * ARCMIN])
    #: w [rad]: uniform in [0.3, 1.0] arcmin (hysteresis loss ≤ 1 arcmin, Nabtesco RV
    #: catalogues; Harmonic Drive quotes about 1 arcmin).
    hysteresis_range_rad: list[float] = dc.field(
        default_factory=lambda: [0.3 * ARCMIN, 1.0 * ARCMIN])
    #: σ of Δq_0 [rad]: 0.02° (a calibrated robot: residual joint offsets 0.01-0.05°).
    joint_zero_offset_std_rad: float = math.radians(0.02)
    #: σ of each Δp component [m]: 0.2 mm (a calibrated robot: 0.1-0.5 mm).
    link_length_std_m: float = 2e-4
    #: Payload mass [kg]: uniform in [0, 2] (cables, a gripper finger, a sensor bracket the
    #: nominal model lacks; the M-16iB/20 is rated for 20 kg).
    payload_mass_range_kg: list[float] = dc.field(default_factory=lambda: [0.0, 2.0])
    #: Payload centre of mass in the flange frame: mean [m] ...
    payload_com_mean_m: list[float] = dc.field(default_factory=lambda: [0.05, 0.0, 0.0])
    #: ... and σ per axis [m].
    payload_com_std_m: float = 0.03
    #: f_x, f_y of the base rocking mode [Hz]: uniform in [25, 50] (20-60 Hz is typical of a
    #: floor-mounted 200 kg arm anchored on a concrete foundation).
    base_frequency_range_hz: list[float] = dc.field(default_factory=lambda: [25.0, 50.0])
    #: ζ of the base modes: uniform in [0.02, 0.05] (bolted steel on concrete).
    base_damping_ratio_range: list[float] = dc.field(default_factory=lambda: [0.02, 0.05])
    #: The world axes ("x", "y") the base rocks about; the others stay rigid (a model whose
    #: massless base link is coaxial with a joint, like planar_2link about y, needs that).
    base_axes: list[str] = dc.field(default_factory=lambda: ["x", "y"])

    def validate(self, prefix: str = "distribution") -> None:
        for f in dc.fields(self):
            value = getattr(self, f.name)
            name = f"{prefix}.{f.name}"
            if f.name.endswith("_range") or "_range_" in f.name:
                if len(value) != 2 or not value[0] <= value[1]:
                    raise ConfigError(f"{name} must be [low, high] with low <= high, got "
                                      f"{value!r}")
                require_nonnegative(name, value)
            elif f.name == "base_axes":
                if len(set(value)) != len(value) or not set(value) <= {"x", "y"}:
                    raise ConfigError(f"{name} must list distinct axes out of ['x', 'y'], got "
                                      f"{value!r}")
            elif f.name == "payload_com_mean_m":
                if len(value) != 3:
                    raise ConfigError(f"{name} must be [x, y, z], got {value!r}")
                require_finite(name, value)
            else:
                require_nonnegative(name, value)
        for name in ("motor_ripple_range", "load_ripple_range"):
            if getattr(self, name)[1] >= 1.0:
                raise ConfigError(f"{prefix}.{name} must stay below 1, got "
                                  f"{getattr(self, name)!r}")
        if self.static_ratio_range[0] < 1.0:
            raise ConfigError(f"{prefix}.static_ratio_range must be >= 1, got "
                              f"{self.static_ratio_range!r}")
        if not (0.0 < self.softening_ratio_range[0] and self.softening_ratio_range[1] <= 1.0):
            raise ConfigError(f"{prefix}.softening_ratio_range must lie in (0, 1], got "
                              f"{self.softening_ratio_range!r}")
        if self.base_frequency_range_hz[1] > 0.0 and self.base_frequency_range_hz[0] <= 0.0:
            raise ConfigError(f"{prefix}.base_frequency_range_hz must be positive, got "
                              f"{self.base_frequency_range_hz!r}")

    @staticmethod
    def none() -> "PlantErrorDistribution":
        """The distribution of the ideal twin (every spread zero)."""
        zero = {}
        for f in dc.fields(PlantErrorDistribution):
            if f.name == "payload_com_mean_m":
                zero[f.name] = [0.0, 0.0, 0.0]
            elif f.name == "base_axes":
                zero[f.name] = []
            elif f.name == "static_ratio_range":
                zero[f.name] = [1.0, 1.0]
            elif f.name == "softening_ratio_range":
                zero[f.name] = [1.0, 1.0]
            elif "range" in f.name:
                zero[f.name] = [0.0, 0.0]
            else:
                zero[f.name] = 0.0
        return PlantErrorDistribution(**zero)


def draw_plant_errors(distribution: PlantErrorDistribution, *, num_joints: int,
                      seed: int) -> PlantErrors:
    """One randomized true robot from ``distribution`` for an n-joint model, drawn with
    ``np.random.default_rng(seed)`` (the same seed gives the same errors). Every quantity is
    drawn, in a fixed order, whatever its spread, so changing one spread does not change the
    others' draws; a kind of error whose spread is zero is left empty (ideal)."""
    distribution.validate("distribution")
    d, n = distribution, int(num_joints)
    if n < 1:
        raise ConfigError(f"num_joints must be at least 1, got {num_joints!r}")
    rng = np.random.default_rng(seed)

    def log_scale(sigma):
        x = np.exp(sigma * rng.standard_normal(n))
        return x.tolist() if sigma > 0 else []

    def uniform(bounds, size=n, empty_at=None):
        x = rng.uniform(bounds[0], bounds[1], size)
        return [] if (bounds[0] == bounds[1] == (0.0 if empty_at is None else empty_at)) \
            else x.tolist()

    stiffness = log_scale(d.stiffness_log_std)
    damping = log_scale(d.damping_log_std)
    inertia = log_scale(d.motor_inertia_log_std)
    torque_constant = log_scale(d.torque_constant_log_std)
    friction = []
    for v_range, ripple_range in ((d.motor_stribeck_velocity_range, d.motor_ripple_range),
                                  (d.load_stribeck_velocity_range, d.load_ripple_range)):
        coulomb = log_scale(d.coulomb_log_std)
        viscous = log_scale(d.viscous_log_std)
        static = uniform(d.static_ratio_range, empty_at=1.0)
        v_s = rng.uniform(v_range[0], v_range[1], n).tolist()
        ripple = uniform(ripple_range)
        phase = rng.uniform(0.0, 2.0 * math.pi, n).tolist()
        friction.append(FrictionErrors(
            coulomb_scale=coulomb, static_ratio=static,
            stribeck_velocity=v_s if static else [], viscous_scale=viscous,
            ripple=ripple, ripple_phase=phase if ripple else []))
    backlash = uniform(d.backlash_range_rad)
    soft_ratio = uniform(d.softening_ratio_range, empty_at=1.0)
    soft_deflection = uniform(d.softening_deflection_range_rad)
    if not soft_ratio or not soft_deflection:
        soft_ratio, soft_deflection = [], []
    hysteresis = uniform(d.hysteresis_range_rad)
    dq = d.joint_zero_offset_std_rad * rng.standard_normal(n)
    dp = d.link_length_std_m * rng.standard_normal((n, 3))
    mass = float(rng.uniform(*d.payload_mass_range_kg))
    com = np.asarray(d.payload_com_mean_m) + d.payload_com_std_m * rng.standard_normal(3)
    f_base = uniform(d.base_frequency_range_hz, size=2)
    zeta_base = rng.uniform(*d.base_damping_ratio_range, 2).tolist()
    rigid_axes = [i for i, axis in enumerate("xy") if axis not in d.base_axes]
    for i in rigid_axes if f_base else ():
        f_base[i], zeta_base[i] = 0.0, 0.0
    if not any(f > 0.0 for f in f_base):
        f_base = []
    return PlantErrors(
        stiffness_scale=stiffness, damping_scale=damping, motor_inertia_scale=inertia,
        torque_constant_scale=torque_constant,
        motor_friction=friction[0], load_friction=friction[1],
        backlash_rad=backlash, softening_ratio=soft_ratio,
        softening_deflection_rad=soft_deflection, hysteresis_rad=hysteresis,
        joint_zero_offset_rad=dq.tolist() if d.joint_zero_offset_std_rad > 0 else [],
        link_length_error_m=dp.tolist() if d.link_length_std_m > 0 else [],
        payload_mass_kg=mass, payload_com_m=com.tolist() if mass > 0 else [0.0, 0.0, 0.0],
        base_frequency_hz=f_base, base_damping_ratio=zeta_base if f_base else [])


def realistic_plant_errors(*, num_joints: int, seed: int) -> PlantErrors:
    """A randomized robot from the default :class:`PlantErrorDistribution`."""
    return draw_plant_errors(PlantErrorDistribution(), num_joints=num_joints, seed=seed)


def truth_record(nominal: DriveParameters, errors: PlantErrors) -> dict:
    """The true robot's drawn values as JSON-able floats and lists, for ``meta["truth"]``.

    Keys (per-joint lists of n unless noted): ``stiffness_nm_rad`` (K_J,true),
    ``damping_nms_rad`` (D_J,true), ``motor_inertia_kgm2`` (J_m,true),
    ``torque_constant_scale``; per side ``motor_``/``load_`` + ``coulomb_nm``, ``static_nm``,
    ``stribeck_velocity_rad_s`` (null where there is no peak), ``viscous_nms_rad``,
    ``friction_ripple``, ``friction_ripple_phase_rad`` (motor side at the motor);
    ``backlash_rad``, ``softening_ratio``, ``softening_torque_nm`` (T_t),
    ``hysteresis_rad``, ``hysteresis_torque_nm`` (H); ``joint_zero_offset_rad``,
    ``link_length_error_m`` (n × 3); ``payload_mass_kg``, ``payload_com_m`` (3),
    ``payload_inertia_kgm2`` (3 or []); ``base_frequency_hz``, ``base_damping_ratio`` (2 or
    [] for a rigid base).
    """
    n = nominal.num_joints
    errors.validate("errors", n)
    true = errors.true_drives(nominal)
    t = true.arrays()
    p = nominal.arrays()
    reducer = errors.reducer(t["joint_stiffness"])
    dq, dp = errors.joint_offsets(n)
    record = {
        "stiffness_nm_rad": t["joint_stiffness"].tolist(),
        "damping_nms_rad": t["joint_damping"].tolist(),
        "motor_inertia_kgm2": t["motor_inertia"].tolist(),
        "torque_constant_scale": errors.torque_constant(n).tolist(),
    }
    for side, friction, coulomb, viscous in (
            ("motor", errors.motor_friction, p["motor_coulomb"], p["motor_damping"]),
            ("load", errors.load_friction, p["load_coulomb"], p["load_damping"])):
        law = friction.law(n, coulomb=coulomb, viscous=viscous)
        record.update({
            f"{side}_coulomb_nm": law["coulomb"].tolist(),
            f"{side}_static_nm": law["static"].tolist(),
            f"{side}_stribeck_velocity_rad_s": [None if math.isinf(v) else float(v)
                                                for v in law["stribeck_velocity"]],
            f"{side}_viscous_nms_rad": law["viscous"].tolist(),
            f"{side}_friction_ripple": law["ripple"].tolist(),
            f"{side}_friction_ripple_phase_rad": law["ripple_phase"].tolist()})
    record.update({
        "backlash_rad": reducer.backlash.tolist(),
        "softening_ratio": (reducer.soft_stiffness / reducer.stiffness).tolist(),
        "softening_torque_nm": (reducer.soft_stiffness * reducer.soft_deflection).tolist(),
        "hysteresis_rad": _array(errors.hysteresis_rad, n, 0.0).tolist(),
        "hysteresis_torque_nm": reducer.hysteresis_torque.tolist(),
        "joint_zero_offset_rad": dq.tolist(),
        "link_length_error_m": dp.tolist(),
        "payload_mass_kg": float(errors.payload_mass_kg),
        "payload_com_m": [float(x) for x in errors.payload_com_m],
        "payload_inertia_kgm2": [float(x) for x in errors.payload_inertia_kgm2],
        "base_frequency_hz": [float(x) for x in errors.base_frequency_hz],
        "base_damping_ratio": _array(errors.base_damping_ratio,
                                     len(errors.base_frequency_hz), 0.0).tolist(),
    })
    return record
