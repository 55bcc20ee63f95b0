"""Motor-side decoupled joint controller, as industrial robot drives do it.

Per joint, a discrete PD (optionally PID) loop on the motor angle measured by the encoder
(velocity by backward differences, optionally low-pass filtered), plus a model-based
feed-forward computed from the desired load trajectory with the rigid model and the nominal
drive parameters. With τ_l the link torque the reducer must transmit (paper 1, eq. (1)
with f_ext = 0),

    τ_l  = M(q_d) q̈_d + C(q_d, q̇_d) q̇_d + G(q_d) + D_l q̇_d + F_lc sgn(q̇_d)       eq. (1)
    θ_d  = N (q_d + K_J⁻¹ G(q_d))     motor reference with the static deflection (eq. 1-2
                                      at rest: K_J (N⁻¹q_m − q_l) = G(q_l))
    τ_ff = N⁻¹ τ_l + J_m N q̈_d + D_m N q̇_d + F_mc sgn(q̇_d)                        eq. (2)
    τ_m  = τ_ff + K_p (θ_d − q_m) + K_d (N q̇_d − q̇_m) + K_i Σ(θ_d − q_m) h

The reference rates N q̇_d, N q̈_d leave out the time derivatives of the deflection term
(second order small: K_J⁻¹ ∂G/∂q q̇ is ~1e-3 of q̇ for the shipped drives).

Gains come from a position-loop bandwidth ω and damping ratio ζ per joint, on the inertia
the motor sees at low frequency, J = J_m + M_ii(q_nominal)/N²: K_p = J ω², K_d = 2ζωJ,
K_i = K_p ω_i. Collocated PD on the motor is passive, hence stable on the elastic plant for
positive gains; the discrete loop needs K_d h / J_m well below 2 (checked at construction).
"""

import dataclasses as dc
from typing import Optional

import numpy as np
from pydrake.multibody.tree import MultibodyForces
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem

from drake_jointest.control.trajectory import JointTrajectory
from drake_jointest.jit import kernel
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.plant.rigid import RigidRobot
from drake_jointest.validation import (
    ConfigError,
    require_finite,
    require_nonnegative,
    require_positive,
)


@dc.dataclass
class ControllerConfig:
    """Gains and options of :class:`MotorSideController`. Per-joint lists take one entry per
    joint, or a single entry for all joints."""

    #: Control rate [Hz] (the trajectory is sampled at this rate too).
    rate_hz: float = 1000.0
    #: Position-loop bandwidth ω/2π per joint [Hz] (industrial drives: ~5-15 Hz).
    bandwidth_hz: list[float] = dc.field(default_factory=lambda: [10.0])
    #: Damping ratio ζ of the position loop per joint.
    damping_ratio: list[float] = dc.field(default_factory=lambda: [1.0])
    #: Integral corner frequency ω_i/2π [Hz]; 0 gives a PD controller.
    integral_hz: float = 0.0
    #: First-order low-pass on the differenced motor velocity [Hz]; 0 = raw differences.
    velocity_filter_hz: float = 0.0
    #: Model-based feed-forward τ_ff (inverse dynamics + motor inertia/friction).
    feedforward: bool = True
    #: Add the static deflection K_J⁻¹ G(q_d) to the motor reference.
    deflection_compensation: bool = True
    #: Velocity scale of the smooth sign tanh(v / scale) in the friction feed-forward
    #: [rad/s at the link]; 0 disables the Coulomb feed-forward.
    friction_velocity_scale: float = 0.02
    #: Symmetric motor torque limit per joint [N m]; empty = no saturation.
    torque_limit: list[float] = dc.field(default_factory=list)

    def validate(self, prefix: str = "controller", num_joints: int | None = None) -> None:
        p = f"{prefix}." if prefix else ""
        require_positive(f"{p}rate_hz", self.rate_hz)
        require_positive(f"{p}bandwidth_hz", self.bandwidth_hz)
        require_positive(f"{p}damping_ratio", self.damping_ratio)
        require_nonnegative(f"{p}integral_hz", self.integral_hz)
        require_nonnegative(f"{p}velocity_filter_hz", self.velocity_filter_hz)
        require_nonnegative(f"{p}friction_velocity_scale",
                            self.friction_velocity_scale)
        if self.torque_limit:
            require_positive(f"{p}torque_limit", self.torque_limit)
        nyquist = 0.5 * self.rate_hz
        for name in ("bandwidth_hz", "velocity_filter_hz"):
            worst = float(np.max(getattr(self, name)))
            if worst >= 0.5 * nyquist:
                raise ConfigError(f"{p}{name} = {worst!r} Hz is too high for "
                                  f"{p}rate_hz = {self.rate_hz!r} (keep it below "
                                  f"{0.5 * nyquist:g} Hz)")
        if num_joints is not None:
            for name in ("bandwidth_hz", "damping_ratio", "torque_limit"):
                value = getattr(self, name)
                if value and len(value) not in (1, num_joints):
                    raise ConfigError(f"{p}{name} must have 1 or {num_joints} entries, "
                                      f"got {len(value)}")

    def per_joint(self, name: str, n: int) -> np.ndarray:
        """A per-joint list field broadcast to n entries."""
        return np.broadcast_to(np.asarray(getattr(self, name), dtype=float), (n,)).copy()


@dc.dataclass(frozen=True)
class JointGains:
    """The gains the controller uses, at the motor (N m/rad, N m s/rad, N m/(rad s))."""

    kp: np.ndarray
    kd: np.ndarray
    ki: np.ndarray
    inertia: np.ndarray   #: J = J_m + M_ii/N² the gains were designed on [kg m²]


def design_gains(config: ControllerConfig, *, robot: RigidRobot, drives: DriveParameters,
                 q_nominal: np.ndarray) -> JointGains:
    """K_p = Jω², K_d = 2ζωJ, K_i = K_p ω_i on J = J_m + M_ii(q_nominal)/N²."""
    n = robot.num_joints
    plant = robot.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q_nominal)
    d = drives.arrays()
    N, J_m = d["gear_ratio"], d["motor_inertia"]
    J = J_m + np.diag(plant.CalcMassMatrix(context)) / N**2
    w = 2.0 * np.pi * config.per_joint("bandwidth_hz", n)
    zeta = config.per_joint("damping_ratio", n)
    kp = J * w**2
    kd = 2.0 * zeta * w * J
    ki = kp * 2.0 * np.pi * config.integral_hz
    h = 1.0 / config.rate_hz
    # Worst case for the discrete derivative action: the rotor alone (spring fully soft).
    ratio = kd * h / J_m
    if np.any(ratio >= 1.0):
        j = int(np.argmax(ratio))
        raise ConfigError(
            f"controller.bandwidth_hz: joint {j} gives K_d h / J_m = {ratio[j]:.3g} >= 1 at "
            f"{config.rate_hz:g} Hz (discrete loop near instability); lower the bandwidth")
    return JointGains(kp=kp, kd=kd, ki=ki, inertia=J)


@dc.dataclass(frozen=True)
class ReferenceTable:
    """The controller's reference for T desired samples (row k: sample k)."""

    #: [θ_d, N q̇_d, N q̈_d] (T, 3n), what ``motor_reference`` holds after the tick.
    motor_reference: np.ndarray
    #: τ_ff (T, n), zero without feed-forward.
    feedforward: np.ndarray

    @property
    def num_samples(self) -> int:
        return self.feedforward.shape[0]


class MotorSideController(LeafSystem):
    """Decoupled PD/PID motor-position loops with rigid-model feed-forward (see module doc).

    .. pydrake_system::

        name: MotorSideController
        input_ports:
        - motor_position
        - q_desired (only without trajectory=)
        - v_desired (only without trajectory=)
        - a_desired (only without trajectory=)
        - torque_correction (optional)
        output_ports:
        - motor_torque
        - motor_reference

    ``motor_position`` is q_m at the motor (before the gear); ``q_desired``, ``v_desired``,
    ``a_desired`` the desired load-side trajectory. ``motor_torque`` is τ_m at the motor
    (n); ``motor_reference`` stacks θ_d, N q̇_d, N q̈_d (3n) (q̈_md of paper 1, eq. (3)).
    Both outputs are state, updated at ``rate_hz`` from the inputs at the same tick.

    With ``trajectory`` (a desired trajectory known in advance, sampled at ``rate_hz``) the
    reference and feed-forward of every sample are computed once at construction
    (:meth:`reference_table`) and the tick at t_k = k h uses row min(k, last), the sample a
    :class:`~drake_jointest.control.source.JointTrajectorySource` of that trajectory holds
    at t_k. The controller then has the ``motor_position`` input only, and its outputs equal
    those of the input-driven controller fed by that source, bit for bit.

    Two optional hooks for closed-loop experiments (both off by default):
    ``reference_offset`` (T, n), with ``trajectory`` only, is a load-side joint offset Δq
    added to the desired trajectory in the motor reference (an ILC input):
    θ_d += N Δq, N q̇_d += N Δq̇, N q̈_d += N Δq̈ (rates by central differences of Δq);
    ``torque_input`` True declares the input ``torque_correction`` (n, at the motor), added
    to τ_m before the saturation (e.g. an active-damping term from a load-side estimator).
    """

    def __init__(self, *, robot: RigidRobot, drives: DriveParameters,
                 config: ControllerConfig, q_nominal: np.ndarray | None = None,
                 trajectory: Optional[JointTrajectory] = None,
                 reference_offset: Optional[np.ndarray] = None,
                 torque_input: bool = False):
        super().__init__()
        n = robot.num_joints
        config.validate("controller", num_joints=n)
        drives.validate("drives", num_joints=n)
        q_nominal = np.zeros(n) if q_nominal is None else np.asarray(q_nominal, float)
        require_finite("q_nominal", q_nominal)
        self._robot = robot
        self._plant = robot.plant
        self._plant_context = self._plant.CreateDefaultContext()
        self._forces = MultibodyForces(self._plant)
        self.gains = design_gains(config, robot=robot, drives=drives, q_nominal=q_nominal)
        self._kp, self._kd, self._ki = self.gains.kp, self.gains.kd, self.gains.ki
        self.config = config
        d = drives.arrays()
        self._n = n
        self._h = 1.0 / config.rate_hz
        self._N = d["gear_ratio"]
        self._inv_N = 1.0 / self._N
        self._inv_K = 1.0 / d["joint_stiffness"] if config.deflection_compensation else \
            np.zeros(n)
        self._J_m, self._D_m, self._F_mc = (d["motor_inertia"], d["motor_damping"],
                                            d["motor_coulomb"])
        self._D_l, self._F_lc = d["load_damping"], d["load_coulomb"]
        self._v_scale = config.friction_velocity_scale
        self._alpha = (np.exp(-2.0 * np.pi * config.velocity_filter_hz * self._h)
                       if config.velocity_filter_hz > 0 else 0.0)
        self._limit = (config.per_joint("torque_limit", n) if config.torque_limit
                       else np.full(n, np.inf))
        self._qv = np.zeros(2 * n)
        self._zeros = np.zeros(n)
        self._reference_out = np.zeros(3 * n)   # θ_d, N q̇_d, N q̈_d of the last reference()
        self._inv_h = 1.0 / self._h
        self._integral = config.integral_hz > 0.0
        self._saturate = bool(config.torque_limit)

        self._motor_position = self.DeclareVectorInputPort("motor_position", n)
        self._table: Optional[ReferenceTable] = None
        if trajectory is None:
            self._q_d = self.DeclareVectorInputPort("q_desired", n)
            self._v_d = self.DeclareVectorInputPort("v_desired", n)
            self._a_d = self.DeclareVectorInputPort("a_desired", n)
        else:
            self._table = self._precompute(trajectory, reference_offset)
            # Per-tick lookups without attribute chains.
            self._reference_rows = self._table.motor_reference
            self._feedforward_rows = self._table.feedforward
            self._last_row = self._table.num_samples - 1
        if reference_offset is not None and trajectory is None:
            raise ConfigError("reference_offset needs the trajectory (a precomputed table)")
        self._torque_input = (self.DeclareVectorInputPort("torque_correction", n)
                              if torque_input else None)
        zeros = np.zeros(n)
        theta0, tau0 = self.reference(q_nominal, zeros, zeros)
        theta0, tau0 = theta0.copy(), tau0.copy()
        # State groups: output torque, motor reference (θ_d, N q̇_d, N q̈_d), loop memory
        # [q_m previous, filtered q̇_m, integral of the error, started flag].
        self._tau_index = self.DeclareDiscreteState(tau0)
        self._ref_index = self.DeclareDiscreteState(np.concatenate([theta0, zeros, zeros]))
        self._mem_index = self.DeclareDiscreteState(
            np.concatenate([theta0, zeros, zeros, [0.0]]))
        self.DeclareStateOutputPort("motor_torque", self._tau_index)
        self.DeclareStateOutputPort("motor_reference", self._ref_index)
        # The loop law's coefficients for the compiled update (_motor_loop).
        self._loop = np.ascontiguousarray(np.vstack([
            np.broadcast_to(self._kp, (n,)), np.broadcast_to(self._kd, (n,)),
            np.broadcast_to(self._ki, (n,)), np.broadcast_to(self._limit, (n,))]),
            dtype=float)
        self._loop_flags = np.array([self._inv_h, self._h, float(self._alpha),
                                     float(self._integral), float(torque_input),
                                     float(self._saturate)])
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)

    @property
    def time_step(self) -> float:
        return self._h

    @property
    def table(self) -> Optional[ReferenceTable]:
        """The precomputed reference of the ``trajectory`` given at construction, or None."""
        return self._table

    def _precompute(self, trajectory: JointTrajectory,
                    reference_offset: Optional[np.ndarray] = None) -> ReferenceTable:
        if trajectory.num_joints != self._n:
            raise ConfigError(f"trajectory has {trajectory.num_joints} joints, the controller "
                              f"{self._n}")
        if not np.isclose(trajectory.time_step, self._h, rtol=1e-12, atol=0.0):
            raise ConfigError(f"trajectory.time_step = {trajectory.time_step!r} must equal the "
                              f"control period 1/controller.rate_hz = {self._h!r}")
        table = self.reference_table(trajectory.q, trajectory.v, trajectory.a)
        if reference_offset is not None:
            table = ReferenceTable(
                motor_reference=table.motor_reference + self._offset_reference(
                    reference_offset, trajectory.q.shape[0]),
                feedforward=table.feedforward)
        table.motor_reference.flags.writeable = False
        table.feedforward.flags.writeable = False
        return table

    def _offset_reference(self, offset: np.ndarray, num_samples: int) -> np.ndarray:
        """[N Δq, N Δq̇, N Δq̈] (T, 3n) of a load-side offset Δq (T, n)."""
        dq = np.asarray(offset, dtype=float)
        if dq.shape != (num_samples, self._n):
            raise ConfigError(f"reference_offset must have shape ({num_samples}, {self._n}) "
                              f"(one row per trajectory sample), got {dq.shape}")
        require_finite("reference_offset", dq)
        if num_samples < 3:
            raise ConfigError(f"reference_offset needs >= 3 samples, got {num_samples}")
        dv = np.gradient(dq, self._h, axis=0)
        da = np.gradient(dv, self._h, axis=0)
        return np.hstack([self._N * dq, self._N * dv, self._N * da])

    def reference_table(self, q_d: np.ndarray, v_d: np.ndarray,
                        a_d: np.ndarray) -> ReferenceTable:
        """:meth:`reference` of each row of (T, n) arrays (the elementwise arithmetic is
        vectorized over the samples; gravity and inverse dynamics are one Drake call per
        distinct sample), identical to calling :meth:`reference` row by row."""
        q_d, v_d, a_d = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q_d, v_d, a_d))
        T, n = q_d.shape
        if n != self._n or v_d.shape != q_d.shape or a_d.shape != q_d.shape:
            raise ConfigError(f"q_d, v_d, a_d must be (T, {self._n}) arrays of one shape, got "
                              f"{q_d.shape}, {v_d.shape}, {a_d.shape}")
        plant, ctx = self._plant, self._plant_context
        G = np.empty((T, n))
        tau_id = np.zeros((T, n))
        # A row equal (bit for bit) to the one before it (a trajectory at rest, dwells) has
        # the same gravity and inverse dynamics: one Drake call per distinct row only.
        bits = np.hstack([q_d, v_d, a_d]).view(np.int64)
        repeats = np.zeros(T, dtype=bool)
        repeats[1:] = np.all(bits[1:] == bits[:-1], axis=1)
        for k in range(T):
            if repeats[k]:
                G[k], tau_id[k] = G[k - 1], tau_id[k - 1]
                continue
            self._qv[:n] = q_d[k]
            self._qv[n:] = v_d[k]
            plant.SetPositionsAndVelocities(ctx, self._qv)
            G[k] = -plant.CalcGravityGeneralizedForces(ctx)            # G(q_d) of eq. (1)
            if self.config.feedforward:
                tau_id[k] = plant.CalcInverseDynamics(ctx, a_d[k], self._forces)
        motor = np.hstack([self._N * (q_d + self._inv_K * G), self._N * v_d, self._N * a_d])
        if not self.config.feedforward:
            return ReferenceTable(motor_reference=motor, feedforward=np.zeros((T, n)))
        return ReferenceTable(motor_reference=motor,
                              feedforward=self._feedforward(tau_id, G, v_d, a_d))

    def _feedforward(self, tau_id, G, v_d, a_d) -> np.ndarray:
        """τ_ff from M q̈ + C q̇ (``tau_id``) and G at the desired sample(s), eq. (1)-(2)."""
        sign = self._sign(v_d)
        # M q̈ + C q̇ (Drake's inverse dynamics leaves out force elements, gravity among
        # them, with zero applied forces) + G, eq. (1), plus load friction.
        tau_l = tau_id + G + self._D_l * v_d + self._F_lc * sign
        v_md = self._N * v_d
        return (self._inv_N * tau_l + self._J_m * self._N * a_d + self._D_m * v_md
                + self._F_mc * sign)  # eq. (2)

    def last_reference(self) -> np.ndarray:
        """A copy of [θ_d, N q̇_d, N q̈_d] (3n) from the last :meth:`reference` call."""
        return self._reference_out.copy()

    def _sign(self, v: np.ndarray) -> np.ndarray:
        """Smooth sgn(v) = tanh(v / v_s) of the friction feed-forward (0 if v_s = 0)."""
        if self._v_scale <= 0.0:
            return np.zeros_like(v)
        return np.tanh(v / self._v_scale)

    def reference(self, q_d: np.ndarray, v_d: np.ndarray,
                  a_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """θ_d (motor reference with static deflection) and τ_ff (see module doc)."""
        plant, ctx = self._plant, self._plant_context
        self._qv[:self._n] = q_d
        self._qv[self._n:] = v_d
        plant.SetPositionsAndVelocities(ctx, self._qv)
        G = -plant.CalcGravityGeneralizedForces(ctx)              # G(q_d) of eq. (1)
        theta_d = self._N * (q_d + self._inv_K * G)               # K_J(N⁻¹q_m − q_l) = G
        out = self._reference_out
        n = self._n
        out[:n] = theta_d
        out[n:2 * n] = self._N * v_d
        out[2 * n:] = self._N * a_d
        if not self.config.feedforward:
            return theta_d, self._zeros
        tau_ff = self._feedforward(plant.CalcInverseDynamics(ctx, a_d, self._forces), G, v_d,
                                   a_d)
        return theta_d, tau_ff

    def _update(self, context: Context, discrete_state) -> None:
        q_m = self._motor_position.Eval(context)
        if self._table is None:
            theta_d, tau_ff = self.reference(self._q_d.Eval(context), self._v_d.Eval(context),
                                             self._a_d.Eval(context))
            reference, feedforward = self._reference_out, tau_ff
        else:
            k = min(int(round(context.get_time() * self._inv_h)), self._last_row)
            reference, feedforward = self._reference_rows[k], self._feedforward_rows[k]
        correction = (self._torque_input.Eval(context) if self._torque_input is not None
                      else self._zeros)
        # One compiled call for the loop law (numpy's per-call cost on six-element arrays
        # was most of this update); it writes the torque and the loop memory in place, into
        # views of the update's state (which starts as a copy of the current one).
        _motor_loop(q_m, reference, feedforward, correction,
                    discrete_state.get_mutable_value(self._mem_index), self._loop,
                    self._loop_flags, discrete_state.get_mutable_value(self._tau_index))
        discrete_state.set_value(self._ref_index, reference)


@kernel
def _motor_loop(q_m, reference, tau_ff, correction, mem, P, flags, tau):
    """The control law of MotorSideController at one tick (module docstring): τ_m into
    ``tau``, the loop memory ``mem`` = [q_m previous, filtered q̇_m, error integral, started
    flag] advanced in place. P rows: K_p, K_d, K_i, the torque limit; flags: [1/h, h, α,
    integral?, correction?, saturate?]. Element by element the same operations, in the same
    order, as the numpy law it replaced (the simulation's signals are unchanged bit for
    bit)."""
    n = q_m.size
    inv_h, h, alpha = flags[0], flags[1], flags[2]
    started = mem[3 * n] > 0.0
    for i in range(n):
        # q̇_m by backward differences (zero on the first tick), optionally low-passed.
        v_m = (q_m[i] - mem[i]) * (inv_h if started else 0.0)
        if alpha != 0.0:
            v_m = alpha * mem[n + i] + (1.0 - alpha) * v_m
        e = reference[i] - q_m[i]                                 # θ_d − q_m
        u = tau_ff[i] + P[0, i] * e + P[1, i] * (reference[n + i] - v_m)  # N q̇_d − q̇_m
        if flags[3] != 0.0:
            mem[2 * n + i] += e * h
            u += P[2, i] * mem[2 * n + i]
        if flags[4] != 0.0:
            u = u + correction[i]
        if flags[5] != 0.0:
            u = min(max(u, -P[3, i]), P[3, i])  # np.clip(u, -limit, limit)
        mem[i] = q_m[i]
        mem[n + i] = v_m
        tau[i] = u
    mem[3 * n] = 1.0


def AddMotorSideController(builder: DiagramBuilder, *, robot: RigidRobot,
                           drives: DriveParameters, config: ControllerConfig,
                           q_nominal: np.ndarray | None = None,
                           trajectory: Optional[JointTrajectory] = None,
                           reference_offset: Optional[np.ndarray] = None,
                           torque_input: bool = False,
                           name: str = "controller") -> MotorSideController:
    """Adds a :class:`MotorSideController` named ``name`` and returns it (``trajectory``,
    ``reference_offset``, ``torque_input``: see the class docstring)."""
    controller = builder.AddSystem(MotorSideController(
        robot=robot, drives=drives, config=config, q_nominal=q_nominal,
        trajectory=trajectory, reference_offset=reference_offset,
        torque_input=torque_input))
    controller.set_name(name)
    return controller
