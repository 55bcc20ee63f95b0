"""Motor-side rough estimate of the load-side joint state: Chen & Tomizuka (2014) eq. (1)-(3).

Derivation (the PDF text of eq. (3) lost the dots on the motor acceleration: it prints
``M_m q_m``; it must be ``M_m q̈_m``, from the motor equation (2)). Eq. (2) reads

    M_m q̈_m + D_m q̇_m + F_mc sgn(q̇_m) = τ_m − N⁻¹ [K_J (N⁻¹q_m − q_l) + D_J (N⁻¹q̇_m − q̇_l)],

so with r = τ_m − M̂_m q̈_m − D̂_m q̇_m − F̂_mc sgn(q̇_m) (the torque the motor passes to the gear)

    (D̂_J s + K̂_J) q̂_l° = K̂_J N⁻¹ q_m + D̂_J N⁻¹ q̇_m − N r                    # eq. (3)

Because (D̂_J s + K̂_J)⁻¹ (K̂_J + D̂_J s) N⁻¹ q_m = N⁻¹ q_m exactly, eq. (3) is implemented in the
equivalent deflection form

    q̂_l° = N⁻¹ q_m − δ,     (D̂_J s + K̂_J) δ = N r,                              # eq. (3)

which keeps the encoder angle out of the lag: no differentiated encoder noise enters the
position path through D̂_J N⁻¹ q̇_m, and no discretization lag is added to N⁻¹ q_m. The sign
convention was checked against eq. (1)-(2) at rest: the spring torque K_J (N⁻¹q_m − q_l) carries
the gravity load G(q_l) = −τ_g (Drake's CalcGravityGeneralizedForces returns τ_g), τ_m = N⁻¹(−τ_g),
hence N r = −τ_g = K_J (N⁻¹q_m − q_l) and q̂_l° = q_l (tests/test_rough.py).

Discretization of the first-order lag (per joint, a = Δt K̂_J / D̂_J):

* Euler forward (the paper): δ_k+1 = (1 − a) δ_k + a N r_k / K̂_J. Stable only for a < 2, and
  its discrete time constant −Δt/ln(1 − a) is off by 5 % at a = 0.1 and changes sign of the
  pole for a > 1 (a stiff, lightly damped wrist joint at 1 kHz has a ≈ 1).
* Exact zero-order-hold: δ_k+1 = e^(−a) δ_k + (1 − e^(−a)) N r_k / K̂_J, exact for an input held
  over the sample, stable for every a, and the algebraic limit δ = N r / K̂_J when D̂_J = 0.

Both have the steady state δ = N r / K̂_J. Rule (``discretization="auto"``, default): Euler
forward on joints with a ≤ ``euler_max_step_ratio`` (default 0.02: time-constant error ≤ 1 %),
ZOH elsewhere. ``"euler"`` forces the paper's scheme and refuses a joint with a ≥ 2;
``"zoh"`` uses ZOH everywhere. After the update at t_k the lag state holds δ(t_k+1), which is
exactly the value at the instant a downstream discrete stage reads it.

Motor velocity and acceleration from the encoder. Backward differences v_m = Δq_m/Δt carry the
quantization: a 1e6 counts/rev encoder has a quantum of 6.3e-6 rad, i.e. 6.3e-3 rad/s of velocity
noise per sample at 1 kHz at the motor (N⁻¹ of it at the link: 5e-5..1.3e-4 rad/s for N = 50..120),
and the second difference 6.3 rad/s² per count flip. v_m is therefore passed through a
first-order discrete low-pass y_k = y_k−1 + α (v_k − y_k−1), α = 1 − exp(−2π f_c Δt)
(``velocity_filter_cutoff_hz``, default 100 Hz, 0 = raw differences); q̈_m is the backward
difference of the filtered velocity. The filtered velocity feeds D̂_m q̇_m, the friction sign
and q̈_m; the published velocity q̂̇_l° is the paper's Euler difference of q̂_l° (it contains
N⁻¹ times the raw quantization noise; the IDK null-space term and the Kalman filter average it).
With ``use_desired_acceleration`` the input ``motor_acceleration_desired`` (q̈_md, the paper's
choice) replaces q̈_m altogether.

Friction sign: sgn(v) ≈ tanh(v / v_s), ``coulomb_velocity_scale`` v_s (default 0.05 rad/s at the
motor, eight velocity quanta: no chattering on quantization noise at standstill); v_s = 0 gives
the exact sign (sgn(0) = 0).

Reducer soft zone (optional, ``soft_zone_offset_rad`` / ``soft_zone_torque_nm``): a reducer is
softer near zero torque (lost motion, then a soft zone, then its stiff rate K_J;
docs/error_models_plant.md). The deflection of eq. (3) is then the compliance

    δ(τ) = τ / K_J + c tanh(τ / T_t)                                           (soft zone)

with c the zero-torque offset of the stiff branch (lost motion plus soft zone) and T_t the
transition torque (:func:`reducer_deflection`). A smooth saturation rather than the
catalogue's piecewise-linear curve: the dead band makes that curve's δ(τ) jump by 2b at τ = 0
(no function of the torque), its kinks would put steps into q̂̇_l° and into the calibration's
finite-difference Jacobian, and one offset c with one scale T_t is what a log of path
torques can separate (the dead band and the soft zone's two parameters are not). The lag of
eq. (3) acts on the torque: the lag state is δ_lin = N r / (K̂_J + D̂_J s) (the linear
deflection, spring torque τ_s = K̂_J δ_lin) and the published deflection is
δ_lin + c tanh(K̂_J δ_lin / T_t), exact at a static torque. c = 0 (the default) is the
linear model, bit for bit.

Run-time data: a non-finite sample (any entry of any input) leaves the estimate and the internal
state as they were and sets ``sample_valid`` to 0; the next finite sample differences over the
gap.
"""

import dataclasses as dc
import math
import typing

import numpy as np
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_jointest.jit import kernel
from drake_jointest.plant.drives import DriveParameters, resolve_drives
from drake_jointest.plant.models import DEFAULT_MODEL
from drake_jointest.plant.rigid import SharedRigidRobot
from drake_jointest.validation import (
    ConfigError,
    require_choice,
    require_nonnegative,
    require_positive,
)

DISCRETIZATIONS = ("auto", "euler", "zoh")


@dc.dataclass
class RoughEstimatorConfig:
    """Configuration of :class:`MotorSideRoughEstimator`."""

    #: The estimator's own nominal drive model (the hatted values of eq. 3), kept separate
    #: from the simulated robot's parameters. None: the robot model's shipped drives.yaml (or
    #: a log's declared one); a field left out keeps that one's value.
    drives: typing.Optional[DriveParameters] = None
    #: Use the input ``motor_acceleration_desired`` (q̈_md) in place of q̈_m (the paper's choice).
    use_desired_acceleration: bool = False
    #: First-order low-pass on the differenced motor velocity [Hz]; 0 = raw differences.
    velocity_filter_cutoff_hz: float = 100.0
    #: Velocity scale v_s of tanh(v/v_s) for sgn(q̇_m) [rad/s at the motor]; 0 = exact sign.
    coulomb_velocity_scale: float = 0.05
    #: When > 0: the friction law's v_s given at the link [rad/s], so the motor-side scale is
    #: N·v_s per joint — the form of the robot model's friction (RobotConfig
    #: .friction_velocity_scale); it replaces ``coulomb_velocity_scale``.
    coulomb_link_velocity_scale: float = 0.0
    #: "auto" (Euler forward where a = Δt K/D ≤ euler_max_step_ratio, else ZOH), "euler", "zoh".
    discretization: str = "auto"
    #: Largest a = Δt K̂_J / D̂_J for which "auto" keeps Euler forward.
    euler_max_step_ratio: float = 0.02
    #: Reducer soft zone per joint (module doc): c [rad], the zero-torque offset of the stiff
    #: branch, and T_t [N m], the transition torque. Empty (default): the linear drive
    #: K̂_J δ = τ. Given, both have one entry per joint; c = 0 turns that joint's off.
    soft_zone_offset_rad: list[float] = dc.field(default_factory=list)
    soft_zone_torque_nm: list[float] = dc.field(default_factory=list)

    def validate(self, prefix: str = "rough") -> None:
        if self.drives is not None:
            self.drives.validate_given(f"{prefix}.drives")
        require_nonnegative(f"{prefix}.velocity_filter_cutoff_hz", self.velocity_filter_cutoff_hz)
        require_nonnegative(f"{prefix}.coulomb_velocity_scale", self.coulomb_velocity_scale)
        require_nonnegative(f"{prefix}.coulomb_link_velocity_scale",
                            self.coulomb_link_velocity_scale)
        require_choice(f"{prefix}.discretization", self.discretization, DISCRETIZATIONS)
        require_positive(f"{prefix}.euler_max_step_ratio", self.euler_max_step_ratio)
        if self.euler_max_step_ratio >= 2.0:
            raise ConfigError(f"{prefix}.euler_max_step_ratio must be < 2 (Euler forward is "
                              f"unstable beyond), got {self.euler_max_step_ratio!r}")
        if len(self.soft_zone_offset_rad) != len(self.soft_zone_torque_nm):
            raise ConfigError(f"{prefix}.soft_zone_offset_rad and {prefix}.soft_zone_torque_nm "
                              "must be given together (one entry per joint), got "
                              f"{self.soft_zone_offset_rad!r} and {self.soft_zone_torque_nm!r}")
        for i, (c, t) in enumerate(zip(self.soft_zone_offset_rad, self.soft_zone_torque_nm)):
            require_nonnegative(f"{prefix}.soft_zone_offset_rad[{i}]", c)
            require_positive(f"{prefix}.soft_zone_torque_nm[{i}]", t)

    def soft_zone(self, num_joints: int) -> tuple[np.ndarray, np.ndarray]:
        """(c, T_t) per joint, c = 0 (and T_t = 1) where the soft zone is off; ConfigError
        when the lists do not have ``num_joints`` entries."""
        if not self.soft_zone_offset_rad:
            return np.zeros(num_joints), np.ones(num_joints)
        if len(self.soft_zone_offset_rad) != num_joints:
            raise ConfigError(f"rough.soft_zone_offset_rad needs {num_joints} entries (one per "
                              f"joint), got {len(self.soft_zone_offset_rad)}")
        return (np.asarray(self.soft_zone_offset_rad, float),
                np.asarray(self.soft_zone_torque_nm, float))

    def nominal_drives(self, model: str) -> DriveParameters:
        """``drives`` over (:meth:`DriveParameters.over`) the shipped drives.yaml of
        ``model``: the whole file when None, the fields ``drives`` leaves out otherwise."""
        drives = resolve_drives(self.drives, model)
        if self.drives is not None:
            drives.validate("rough.drives")
        return drives


def reducer_deflection(torque, *, stiffness, offset, transition_torque, derivative: int = 0):
    """δ(τ) = τ/K + c tanh(τ/T_t) (module doc) or its ``derivative``-th derivative in τ
    (0, 1 or 2); arrays broadcast (per joint along the last axis)."""
    u = np.asarray(torque, float) / transition_torque
    if derivative == 0:
        return np.asarray(torque, float) / stiffness + offset * np.tanh(u)
    e = np.exp(-2.0 * np.abs(u))
    sech2 = 4.0 * e / (1.0 + e) ** 2    # 1/cosh² without cosh's overflow far out
    if derivative == 1:
        return 1.0 / stiffness + offset / transition_torque * sech2
    if derivative == 2:
        return -2.0 * offset / transition_torque ** 2 * sech2 * np.tanh(u)
    raise ValueError(f"derivative must be 0, 1 or 2, got {derivative!r}")


def reducer_torque(deflection, *, stiffness, offset, transition_torque,
                   tolerance: float = 1e-13) -> np.ndarray:
    """τ with :func:`reducer_deflection` (τ) = ``deflection``: Newton's method from the stiff
    branch's τ = K (δ − c sgn δ) clipped towards zero (δ(τ) is increasing and convex for
    τ < 0, concave for τ > 0, so Newton from there converges monotonically)."""
    d = np.asarray(deflection, float)
    K, c, T = (np.broadcast_to(np.asarray(x, float), d.shape)
               for x in (stiffness, offset, transition_torque))
    tau = K * np.sign(d) * np.maximum(np.abs(d) - c, 0.0)
    for _ in range(100):
        step = (reducer_deflection(tau, stiffness=K, offset=c, transition_torque=T) - d) \
            / reducer_deflection(tau, stiffness=K, offset=c, transition_torque=T, derivative=1)
        tau = tau - step
        if np.all(np.abs(step) <= tolerance * (1.0 + np.abs(tau))):
            break
    return tau


def lag_discretization(*, time_step: float, stiffness: np.ndarray, damping: np.ndarray,
                       method: str = "auto", euler_max_step_ratio: float = 0.02,
                       prefix: str = "rough") -> tuple[np.ndarray, list[str]]:
    """Per-joint pole p of δ_k+1 = p δ_k + (1 − p) N r_k / K for the lag K/(D s + K).

    Returns ``(p, methods)`` with ``methods[i]`` in {"euler", "zoh"} (rule in the module doc).
    Raises ConfigError if ``method == "euler"`` and a joint has a = Δt K/D ≥ 2.
    """
    k = np.asarray(stiffness, dtype=float)
    d = np.asarray(damping, dtype=float)
    with np.errstate(divide="ignore"):
        a = np.where(d > 0.0, time_step * k / np.where(d > 0.0, d, 1.0), np.inf)
    if method == "euler":
        bad = np.flatnonzero(a >= 2.0)
        if bad.size:
            i = int(bad[0])
            raise ConfigError(
                f"{prefix}.discretization = 'euler' is unstable for joint {i}: "
                f"dt*K/D = {a[i]!r} >= 2 (K = {k[i]!r}, D = {d[i]!r}, dt = {time_step!r}); "
                "use 'zoh' or 'auto'")
        use_euler = np.ones(a.shape, dtype=bool)
    elif method == "zoh":
        use_euler = np.zeros(a.shape, dtype=bool)
    else:
        use_euler = a <= euler_max_step_ratio
    p = np.where(use_euler, 1.0 - np.where(use_euler, a, 0.0), np.exp(-a))
    return p, ["euler" if e else "zoh" for e in use_euler]


class RoughKernelArguments(typing.NamedTuple):
    """The constant trailing arguments of :func:`rough_stage_step`, in its order."""

    inv_N: np.ndarray       #: N̂⁻¹ (n)
    J_m: np.ndarray         #: Ĵ_m (n)
    D_m: np.ndarray         #: D̂_m (n)
    F_mc: np.ndarray        #: F̂_mc (n)
    N_over_K: np.ndarray    #: N̂ / K̂_J (n)
    pole: np.ndarray        #: the lag's discrete pole p (n)
    v_scale: np.ndarray     #: v_s of the smooth sign, at the motor (n)
    soft_offset: np.ndarray  #: soft zone c (n); 0: linear
    soft_gain: np.ndarray   #: K̂_J / T_t (n): tanh's argument per unit δ_lin
    alpha: float            #: the velocity filter's coefficient
    dt: float               #: the sample period [s]

    def per_joint(self) -> np.ndarray:
        """The per-joint arrays (every field but alpha and dt) stacked, one row each (rows,
        n), for a fused caller."""
        return np.ascontiguousarray(np.stack(self[:-2]))


def declare_state_output_groups(system: LeafSystem, groups: list[tuple[str, int]],
                                hidden: list[int]) -> tuple[list[int], list[int]]:
    """Declares one discrete-state group and one ``DeclareStateOutputPort`` per ``(name,
    size)`` in ``groups``, then the hidden (internal) groups of the given sizes.

    Returns the state group indices of the published groups and of the hidden ones.
    """
    published = []
    for name, size in groups:
        index = system.DeclareDiscreteState(size)
        system.DeclareStateOutputPort(name, index)
        published.append(index)
    return published, [system.DeclareDiscreteState(size) for size in hidden]


class MotorSideRoughEstimator(LeafSystem):
    """Rough load-side position and velocity from motor encoders and torques (eq. 3).

    .. pydrake_system::

        name: MotorSideRoughEstimator
        input_ports:
        - motor_position
        - motor_torque
        - motor_acceleration_desired (only with use_desired_acceleration)
        output_ports:
        - q_rough
        - v_rough
        - sample_valid

    Every port has n entries (one per joint, the model's joint order) except ``sample_valid``
    (1: 1.0 when the last sample was finite, 0.0 when it was held). Outputs are discrete state
    updated every ``time_step`` seconds (offset 0). Before the first update they are zero; the
    first sample initializes the lag at its steady state (q̂̇_l° = 0), so a robot at rest gives
    the exact static estimate from the first tick on. See the module docstring for the
    derivation, the discretization rule, quantization and the friction sign.
    """

    def __init__(self, *, config: RoughEstimatorConfig, time_step: float,
                 model: str = DEFAULT_MODEL):
        super().__init__()
        config.validate("rough")
        require_positive("rough.time_step", time_step)
        drives = config.nominal_drives(model)
        n = SharedRigidRobot(model).num_joints
        drives.validate("rough.drives", num_joints=n)
        p = drives.arrays()
        self._n = n
        self._dt = float(time_step)
        self._use_qdd_desired = bool(config.use_desired_acceleration)
        self._inv_N = 1.0 / p["gear_ratio"]
        self._N = p["gear_ratio"]
        self._J_m = p["motor_inertia"]
        self._D_m = p["motor_damping"]
        self._F_mc = p["motor_coulomb"]
        self._N_over_K = p["gear_ratio"] / p["joint_stiffness"]
        # Per-joint v_s of tanh(q̇_m / v_s) at the motor.
        self._v_scale = (p["gear_ratio"] * config.coulomb_link_velocity_scale
                         if config.coulomb_link_velocity_scale > 0.0
                         else np.full(n, float(config.coulomb_velocity_scale)))
        fc = config.velocity_filter_cutoff_hz
        self._alpha = 1.0 if fc == 0.0 else 1.0 - math.exp(-2.0 * math.pi * fc * self._dt)
        soft_c, soft_T = config.soft_zone(n)
        self._soft_offset = soft_c
        self._soft_gain = p["joint_stiffness"] / soft_T
        self._pole, self.lag_methods = lag_discretization(
            time_step=self._dt, stiffness=p["joint_stiffness"], damping=p["joint_damping"],
            method=config.discretization, euler_max_step_ratio=config.euler_max_step_ratio)

        self._q_m_port = self.DeclareVectorInputPort("motor_position", n)
        self._tau_port = self.DeclareVectorInputPort("motor_torque", n)
        self._qdd_port = (self.DeclareVectorInputPort("motor_acceleration_desired", n)
                          if self._use_qdd_desired else None)
        self._no_qdd = np.zeros(0)
        # Hidden state: see _rough_step.
        (self._iq, self._iv, self._ivalid), (self._ix,) = declare_state_output_groups(
            self, [("q_rough", n), ("v_rough", n), ("sample_valid", 1)], [5 * n + 2])
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    @property
    def num_joints(self) -> int:
        return self._n

    @property
    def lag_poles(self) -> np.ndarray:
        """Per-joint discrete pole of the eq. (3) lag (1 − a for Euler, e^(−a) for ZOH)."""
        return self._pole.copy()

    def kernel_arguments(self) -> "RoughKernelArguments":
        """The constant trailing arguments of :func:`rough_stage_step`."""
        return RoughKernelArguments(self._inv_N, self._J_m, self._D_m, self._F_mc,
                                    self._N_over_K, self._pole, self._v_scale,
                                    self._soft_offset, self._soft_gain, self._alpha, self._dt)

    def _update(self, context, discrete_state) -> None:
        qdd_d = self._qdd_port.Eval(context) if self._use_qdd_desired else self._no_qdd
        rough_stage_step(self._q_m_port.Eval(context), self._tau_port.Eval(context), qdd_d,
                         *(discrete_state.get_mutable_value(i)
                           for i in (self._ix, self._iq, self._iv, self._ivalid)),
                         *self.kernel_arguments())


@kernel
def rough_stage_step(q_m, tau_m, qdd_d, x, q_out, v_out, valid_out, inv_N, J_m, D_m, F_mc,
                     N_over_K, pole, v_scale, soft_offset, soft_gain, alpha, dt):
    """One tick of :class:`MotorSideRoughEstimator` in place on its state (hidden ``x``,
    ``q_out``, ``v_out`` (n), ``valid_out`` (1)); a non-finite sample holds the estimate."""
    x_new, valid = _rough_step(q_m, tau_m, qdd_d, x, inv_N, J_m, D_m, F_mc, N_over_K, pole,
                               v_scale, soft_offset, soft_gain, alpha, dt)
    n = q_out.shape[0]
    x[:] = x_new
    valid_out[0] = 1.0 if valid else 0.0
    if valid:
        q_out[:] = x_new[3 * n:4 * n]
        v_out[:] = x_new[4 * n:5 * n]


@kernel
def _rough_step(q_m, tau_m, qdd_d, x, inv_N, J_m, D_m, F_mc, N_over_K, pole, v_scale,
                soft_offset, soft_gain, alpha, dt):
    """One sample of eq. (3) in deflection form (module doc). ``x`` is the hidden state
    [q_m, filtered v_m, δ_lin(t_k+1) (the linear lag's deflection), q̂_l°, q̂̇_l°, samples
    since the last valid one, number of valid samples (capped at 2)]; the first sample
    starts the lag at its steady state, the second starts the velocity filter at the first
    difference (no q̈_m spike); returns (new x, sample finite). An empty ``qdd_d`` means q̈_m from the encoder."""
    n = q_m.shape[0]
    x_new = x.copy()
    finite = np.isfinite(q_m).all() and np.isfinite(tau_m).all() and np.isfinite(qdd_d).all()
    if not finite:
        x_new[5 * n] += 1.0  # the gap grows; estimate and internal state are held
        return x_new, False
    count = x[5 * n + 1]  # valid samples so far, capped at 2
    initialized = count > 0.0
    h = dt * x[5 * n]
    for i in range(n):
        v_m = 0.0
        qdd_m = 0.0
        if count > 1.0:
            v_prev = x[n + i]
            v_m = v_prev + alpha * ((q_m[i] - x[i]) / h - v_prev)
            qdd_m = (v_m - v_prev) / h
        elif initialized:  # first difference: start the filter there, no q̈_m yet
            v_m = (q_m[i] - x[i]) / h
        if qdd_d.shape[0] > 0:
            qdd_m = qdd_d[i]
        if v_scale[i] > 0.0:
            sgn = np.tanh(v_m / v_scale[i])
        else:
            sgn = np.sign(v_m)
        # r = τ_m − M̂_m q̈_m − D̂_m q̇_m − F̂_mc sgn(q̇_m)                             # eq. (3)
        r = tau_m[i] - J_m[i] * qdd_m - D_m[i] * v_m - F_mc[i] * sgn
        delta_ss = N_over_K[i] * r
        if initialized:
            delta = pole[i] * x[2 * n + i] + (1.0 - pole[i]) * delta_ss            # eq. (3)
        else:
            delta = delta_ss
        if soft_offset[i] != 0.0:  # the soft zone on the lagged spring torque (module doc)
            q_l = inv_N[i] * q_m[i] - (delta + soft_offset[i] * math.tanh(soft_gain[i] * delta))
        else:
            q_l = inv_N[i] * q_m[i] - delta                                      # eq. (3)
        x_new[4 * n + i] = (q_l - x[3 * n + i]) / h if initialized else 0.0
        x_new[i] = q_m[i]
        x_new[n + i] = v_m
        x_new[2 * n + i] = delta
        x_new[3 * n + i] = q_l
    x_new[5 * n] = 1.0
    x_new[5 * n + 1] = min(count + 1.0, 2.0)
    return x_new, True


def AddMotorSideRoughEstimator(builder: DiagramBuilder, *, config: RoughEstimatorConfig,
                               time_step: float, model: str = DEFAULT_MODEL,
                               name: str = "rough_estimator") -> MotorSideRoughEstimator:
    """Adds a :class:`MotorSideRoughEstimator` of ``model`` named ``name`` to ``builder`` and
    returns it."""
    system = builder.AddSystem(MotorSideRoughEstimator(config=config, time_step=time_step,
                                                       model=model))
    system.set_name(name)
    return system
