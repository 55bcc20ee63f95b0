"""Online kinematic Kalman filter bank (Chen & Tomizuka 2014, §III, eq. 19 and 24-25).

One 2-state filter x = [q_l, q̇_l] per joint (eq. 17), all joints updated together by one
compiled step kernel that reuses the scalar helpers of :mod:`.kkf_batch`; the batch
:func:`~drake_jointest.estimators.kkf_batch.kalman_filter` (with ``window_q``/``window_r`` for
the adaptive mode) is the reference path this system reproduces exactly.

Timing: at each tick t_k = k Δt the update reads y_k (``q_rough``), u_k (``a_estimate``) and,
when connected, z_k (``motor_velocity``), predicts with the u_{k-1} it stored at the previous
tick (eq. 18a: u_{k-1} drives k-1 → k), corrects with y_k, then with z_k (below), and stores
u_k. The first tick does no prediction: the prior x̂_1, P_1 is the
initial state. With ``initial: static`` the first ``static_duration_s`` of samples are a warm-up
(Remark 1): the outputs hold the running mean of y with zero velocity, and after the last
static sample the state is set to x̂ = [mean, 0], P = P_1, Q, R of
:func:`~drake_jointest.estimators.kkf_batch.initial_conditions_from_static`; filtering starts
at the next sample (the static period's last sample plays the role of a masked first sample).

Adaptive R (24b) averages the posterior residual (y − q̂_k|k)² + P_k|k,11, which shrinks with R:
without a floor R settles 5-23x below the static var(y) on the realistic square path, the
estimate follows y = q̂_l°, and in a hold R keeps falling and the velocity noise keeps growing
(docs/online_filter.md). So by default (``KkfConfig.r_floor``: initial) R never goes below its
initial value, Remark 1's var(y); ``r_floor: none`` is the paper's rule.

The encoders' velocity (``KkfConfig.use_motor_velocity``, the ``motor_velocity`` input
N⁻¹q̇_m): after the y update each tick takes it as a second measurement of q̇_l
(:func:`~drake_jointest.estimators.velocity_noise.kkf_velocity_step`), its noise the deflection
rate's variance tracked from its own innovation. Without it, at rest the filter's velocity is
the accelerometer's integrated noise held only by y: over a 120 s realistic run with the
robot at rest after the square path, J1-J3's velocity error in the hold was 8.4 / 3.8 / 5.1
mrad/s against Motor's 0.02; with it 0.4 / 1.0 / 1.1 (docs/online_filter.md). In motion it
follows the accelerometer as before: its innovation grows with the deflection rate.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.systems.framework import (
    BasicVector,
    DiagramBuilder,
    LeafSystem,
    OutputPort,
)

from drake_jointest.estimators.kkf_batch import (
    DEFAULT_COVARIANCE_FLOOR,
    DEFAULT_INPUT_MISSING_VARIANCE,
    adapt_q_allowed,
    adapt_step,
    as_covariances,
    as_states,
    cross_covariance,
    predict_step,
    static_initial_conditions,
    update_step,
)
from drake_jointest.estimators.velocity_noise import (
    kkf_velocity_step,
    validate_velocity_noise,
    velocity_noise_weights,
)
from drake_jointest.jit import kernel
from drake_jointest.validation import (
    ConfigError,
    DataError,
    require_choice,
    require_nonnegative,
    require_number,
    require_positive,
)


@dc.dataclass
class KkfConfig:
    """Kinematic Kalman filter bank settings (paper defaults: adaptive, N_Q = N_R = 500)."""

    #: "adaptive": Q, R follow eq. (24)-(25); "fixed": Q, R stay at their initial values
    #: (e.g. the offline EM result).
    mode: str = "adaptive"
    #: N_Q, N_R: windows of the exponential moving averages (25a,b), >= 1.
    window_q: int = 500
    window_r: int = 500
    #: "static": x̂_1, P_1, Q, R from the initial static period (Remark 1);
    #: "config": from x1, P1, Q, R below.
    initial: str = "static"
    #: Length of the initial static period [s] (initial: static).
    static_duration_s: float = 0.5
    #: Per joint [q, v] (initial: config); empty → [y_1, 0] from the first sample.
    x1: list[list[float]] = dc.field(default_factory=list)
    #: Per joint [P11, P12, P22] of P_1 (initial: config).
    P1: list[list[float]] = dc.field(default_factory=list)
    #: Per joint [Q11, Q12, Q22] (initial: config).
    Q: list[list[float]] = dc.field(default_factory=list)
    #: Per joint R [rad²] (initial: config).
    R: list[float] = dc.field(default_factory=list)
    #: Innovation gate: reject y_k when e²/s exceeds this chi-square(1) value; 0 = off.
    #: (e.g. 10.83 = 0.1 % false-rejection rate.)
    gate_chi2: float = 0.0
    #: "initial": the adapted R (24b) never goes below its initial value (Remark 1's var(y)
    #: of the static period, or the config's R); "none": eq. (24b) alone, the paper's rule.
    #: Why: (24b) averages the posterior residual, which shrinks with R, so R drifts to the
    #: "follow y" point far below y's noise (docs/online_filter.md), and it keeps drifting
    #: while the robot rests: over a 120 s run of the realistic robot (the square path, then
    #: a hold) J1's R fell from 3.8e-9 to 2.4e-11 and Q22 rose 7x, and KKF-Online's J1
    #: velocity error in the hold grew from 12 to 23 mrad/s (Motor's: 0). The noise of y at
    #: rest (eq. 3's torque noise through the stiffness) does not vanish in motion.
    r_floor: str = "initial"
    #: Take the encoders' velocity (the ``motor_velocity`` input, N⁻¹q̇_m) as a second
    #: measurement of q̇_l on every tick (module doc); false, or the input unconnected: y alone,
    #: the paper's filter.
    use_motor_velocity: bool = True
    #: Its noise std over the tracked std of the deflection rate (2: a rate that rings at the
    #: modes is not white; as the fusion's, :class:`~.imu_fusion.ImuFusionConfig`).
    velocity_noise_scale: float = 2.0
    #: Time [s] over which the tracked variance falls when the deflection rate calms.
    velocity_noise_window_s: float = 0.5
    #: Time [s] over which it rises (short: the first swing of a move is not fused with the
    #: calm before it).
    velocity_noise_attack_s: float = 0.13
    #: Least std of the velocity measurement's noise [rad/s] before the scale.
    velocity_noise_floor: float = 1e-3
    #: Reject an encoder velocity whose innovation e²/S exceeds this chi-square(1) value
    #: (an encoder glitch's spike; 0 = off): neither taken nor tracked.
    velocity_gate_chi2: float = 25.0
    #: Eigenvalue floor keeping adapted Q, R SPD.
    covariance_floor: float = DEFAULT_COVARIANCE_FLOOR
    #: σ_u² [(rad/s²)²] inflating the prediction along B when a_estimate is non-finite.
    input_missing_variance: float = DEFAULT_INPUT_MISSING_VARIANCE

    def validate(self, prefix: str = "kkf") -> None:
        require_choice(f"{prefix}.mode", self.mode, ["adaptive", "fixed"])
        require_choice(f"{prefix}.initial", self.initial, ["static", "config"])
        require_choice(f"{prefix}.r_floor", self.r_floor, ["initial", "none"])
        for name in ("window_q", "window_r"):
            w = getattr(self, name)
            if not (isinstance(w, int) and w >= 1):
                raise ConfigError(f"{prefix}.{name} must be an integer >= 1, got {w!r}")
        require_nonnegative(f"{prefix}.gate_chi2", self.gate_chi2)
        require_positive(f"{prefix}.covariance_floor", self.covariance_floor)
        require_nonnegative(f"{prefix}.input_missing_variance", self.input_missing_variance)
        validate_velocity_noise(self, f"{prefix}.")
        require_number(f"{prefix}.velocity_gate_chi2", self.velocity_gate_chi2)
        require_nonnegative(f"{prefix}.velocity_gate_chi2", self.velocity_gate_chi2)
        if self.initial == "static":
            require_positive(f"{prefix}.static_duration_s", self.static_duration_s)
            return
        n = len(self.R)
        if n == 0:
            raise ConfigError(f"{prefix}.R must list one value per joint when "
                              f"{prefix}.initial is 'config'")
        for name in ("P1", "Q") + (("x1",) if self.x1 else ()):
            rows = getattr(self, name)
            width = 2 if name == "x1" else 3
            if len(rows) != n or any(len(r) != width for r in rows):
                raise ConfigError(f"{prefix}.{name} must have {n} rows (one per joint, like "
                                  f"{prefix}.R) of {width} numbers, got {rows!r}")
        self.initial_arrays(n, prefix)

    def initial_arrays(self, n: int, prefix: str = "kkf"):
        """(x1 (n,2) or None, P1 (n,3), Q (n,3), R (n,)) from the 'config' fields, validated."""
        if len(self.R) != n:
            raise ConfigError(f"{prefix}.R must have {n} entries (one per joint), got "
                              f"{len(self.R)}")
        mats = {}
        for name in ("P1", "Q"):
            s = np.asarray(getattr(self, name), dtype=float).reshape(n, 3)
            m = np.stack([np.stack([s[:, 0], s[:, 1]], -1), np.stack([s[:, 1], s[:, 2]], -1)], -2)
            mats[name] = as_covariances(f"{prefix}.{name}", m, n, scalar=False)
        x1 = as_states(f"{prefix}.x1", self.x1, n) if self.x1 else None
        return x1, mats["P1"], mats["Q"], as_covariances(f"{prefix}.R", self.R, n, scalar=True)


# Internal state group layout: [step, u_prev (n), u_prev_ok (n), then the static-period
# accumulators sum_y, sum_y2, sum_u, sum_u2, y_ref, u_ref, count_y, count_u (n each), then
# clean (n): the previous tick was a measurement update after a valid input
# (kkf_batch.adapt_q_allowed), then the least R (n; KkfConfig.r_floor), then the tracked
# variance of the deflection rate (n; the encoder velocity's noise, velocity_noise)].
(_I_UPREV, _I_UOK, _I_SY, _I_SY2, _I_SU, _I_SU2, _I_YREF, _I_UREF, _I_NY, _I_NU,
 _I_CLEAN, _I_RMIN, _I_SV) = range(13)
_I_SLOTS = 13
#: Where the encoder velocity's settings sit in the bank's params (:func:`bank_step`).
_P_VELOCITY = 9


@kernel
def _accumulate(I, n, slot_sum, slot_sum2, slot_ref, slot_count, j, x):
    """Shifted sums for a mean/variance (numerically safe for large offsets)."""
    base = 1 + n * slot_sum
    if I[1 + n * slot_count + j] == 0.0:
        I[1 + n * slot_ref + j] = x
    d = x - I[1 + n * slot_ref + j]
    I[base + j] += d
    I[1 + n * slot_sum2 + j] += d * d
    I[1 + n * slot_count + j] += 1.0


@kernel
def bank_step(qs, vs, P, E, N, M, I, y, u, z_v, params):
    """One tick for all joints, in place on the state groups. Returns 1 when the static
    period has just ended (the caller then installs the initial conditions), else 0.
    ``z_v`` (n): the encoder velocity N⁻¹q̇_m, NaN where there is none.

    params = [dt, gate, u_var, 1/N_Q, 1/N_R, floor, static_samples, x1_from_first, r_floor
    on, encoder velocity on, then its weights of velocity_noise_weights (5)] (one array:
    every argument of a numba call costs dispatch time).
    """
    dt, gate, u_var, inv_nq, inv_nr, floor = (params[0], params[1], params[2], params[3],
                                              params[4], params[5])
    static_samples, x1_from_first = int(params[6]), params[7] != 0.0
    r_floor_on = params[8] != 0.0
    velocity_on = params[_P_VELOCITY] != 0.0
    vpar = params[_P_VELOCITY + 1:_P_VELOCITY + 6]
    n = qs.shape[0]
    step = int(I[0])
    q = np.empty(3)
    if step < static_samples:
        for j in range(n):
            if math.isfinite(y[j]):
                _accumulate(I, n, _I_SY, _I_SY2, _I_YREF, _I_NY, j, y[j])
            if math.isfinite(u[j]):
                _accumulate(I, n, _I_SU, _I_SU2, _I_UREF, _I_NU, j, u[j])
            cy = I[1 + n * _I_NY + j]
            if cy > 0:
                qs[j] = I[1 + n * _I_YREF + j] + I[1 + n * _I_SY + j] / cy
            vs[j] = 0.0
            E[j] = 0.0
            M[j] = 1.0 if math.isfinite(y[j]) else 0.0
            I[1 + n * _I_UPREV + j] = u[j] if math.isfinite(u[j]) else 0.0
            I[1 + n * _I_UOK + j] = 1.0 if math.isfinite(u[j]) else 0.0
            I[1 + n * _I_CLEAN + j] = 0.0  # the installed x̂_1, P_1 is a prior, no posterior
        I[0] = step + 1
        return 1 if step + 1 == static_samples else 0
    for j in range(n):
        aq, av = qs[j], vs[j]
        a11, a12, a22 = P[3 * j], P[3 * j + 1], P[3 * j + 2]
        q[0], q[1], q[2] = N[4 * j], N[4 * j + 1], N[4 * j + 2]
        r = N[4 * j + 3]
        yj = y[j]
        y_ok = math.isfinite(yj)
        if step == 0:
            if x1_from_first and y_ok:
                aq = yj
            pq, pv, p11, p12, p22 = aq, av, a11, a12, a22
            uk, uok = 0.0, True
        else:
            uk, uok = I[1 + n * _I_UPREV + j], I[1 + n * _I_UOK + j] != 0.0
            pq, pv, p11, p12, p22 = predict_step(aq, av, a11, a12, a22, uk, uok, dt,
                                             q[0], q[1], q[2], u_var)
        fq, fv, f11, f12, f22, e, s, ok, k1, k2 = update_step(pq, pv, p11, p12, p22,
                                                           yj if y_ok else 0.0, y_ok, r, gate)
        if step > 0 and ok and uok and (inv_nq > 0.0 or inv_nr > 0.0):
            c11, c12, c21, c22 = cross_covariance(a11, a12, a22, k1, k2, dt)
            r = adapt_step(q, r, fq, fv, f11, f12, f22, aq, av, a11, a12, a22,
                       c11, c12, c21, c22, uk, yj, dt,
                       adapt_q_allowed(I[1 + n * _I_CLEAN + j] != 0.0, inv_nq), inv_nr, floor,
                       I[1 + n * _I_RMIN + j] if r_floor_on else 0.0)
            N[4 * j], N[4 * j + 1], N[4 * j + 2], N[4 * j + 3] = q[0], q[1], q[2], r
        if step > 0 and velocity_on and math.isfinite(z_v[j]):
            base = 1 + n * _I_SV + j
            fq, fv, f11, f12, f22 = kkf_velocity_step(fq, fv, f11, f12, f22, z_v[j],
                                                      I[base:base + 1], vpar)
        qs[j], vs[j] = fq, fv
        P[3 * j], P[3 * j + 1], P[3 * j + 2] = f11, f12, f22
        E[j] = e
        M[j] = 1.0 if ok else 0.0
        uj = u[j]
        I[1 + n * _I_UPREV + j] = uj if math.isfinite(uj) else 0.0
        I[1 + n * _I_UOK + j] = 1.0 if math.isfinite(uj) else 0.0
        I[1 + n * _I_CLEAN + j] = 1.0 if ok and uok else 0.0
    I[0] = step + 1
    return 0


class KinematicKalmanFilterBank(LeafSystem):
    """n decoupled kinematic Kalman filters (eq. 17, 19), adaptive noise covariances
    (eq. 24-25) or fixed ones, periodic discrete update at the sensor period.

    .. pydrake_system::

        name: KinematicKalmanFilterBank
        input_ports:
        - q_rough
        - a_estimate
        - motor_velocity (optional)
        output_ports:
        - q_estimate
        - v_estimate
        - covariance
        - innovation
        - noise_covariance
        - measurement_valid

    ``q_rough`` (n) is y_k = q̂_l° (eq. 3), ``a_estimate`` (n) is u_k = q̂̈_l (eq. 13-16),
    ``motor_velocity`` (n) the encoders' N⁻¹q̇_m (rad/s at the link; taken with
    ``config.use_motor_velocity``, module doc; unconnected or NaN: y alone).
    Outputs (all state, so the bank can sit in a feedback loop; they hold the result of the
    latest tick): ``q_estimate``, ``v_estimate`` (n) = x̂_{k|k}; ``covariance`` (3n) =
    [P11, P12, P22] of P_{k|k} per joint (joint j at 3j..3j+2); ``innovation`` (n) = y_k -
    q̂_{k|k-1} (0 for a missing sample; the rejected value for a gated one);
    ``noise_covariance`` (4n) = [Q11, Q12, Q22, R] per joint (the values the next tick uses);
    ``measurement_valid`` (n) = 1.0 when y_k was used, 0.0 when it was missing (non-finite)
    or rejected by the gate (that tick was a prediction only).

    A non-finite ``a_estimate`` sample is replaced by 0 and the next prediction's covariance
    grows by B Bᵀ σ_u² (``input_missing_variance``). The adaptive mode skips eq. (24)-(25) on
    ticks without a used measurement or with a missing input (for a prediction-only step
    (24a) would return Q̂_k itself anyway), and skips Q (not R) on the tick right after such a
    tick and on the first tick after the static period: there (24a) has an excess
    proportional to Q itself that made Q grow without bound under dropouts
    (:func:`~drake_jointest.estimators.kkf_batch.adapt_q_allowed`). With ``config.r_floor``
    "initial" the adapted R never goes below its initial value (Remark 1's var(y) of the
    static period, or the config's R), kept per joint in the internal state.
    """

    def __init__(self, *, num_joints: int, time_step: float, config: KkfConfig):
        super().__init__()
        if not (isinstance(num_joints, (int, np.integer)) and num_joints >= 1):
            raise ConfigError(f"num_joints must be a positive integer, got {num_joints!r}")
        require_positive("time_step", time_step)
        config.validate("kkf")
        n = int(num_joints)
        self._n, self._dt, self._config = n, float(time_step), config
        adaptive = config.mode == "adaptive"
        if config.initial == "static":
            self._static_samples = max(2, int(round(config.static_duration_s / self._dt)))
            x1, P1 = np.zeros((n, 2)), np.tile([1.0, 0.0, 1.0], (n, 1))
            Q, R = np.tile([1.0, 0.0, 1.0], (n, 1)), np.ones(n)  # replaced after warm-up
            x1_from_first = False
        else:
            self._static_samples = 0
            x1, P1, Q, R = config.initial_arrays(n)
            x1_from_first = x1 is None
            x1 = np.zeros((n, 2)) if x1 is None else x1
        self._params = np.array([
            self._dt, config.gate_chi2, config.input_missing_variance,
            1.0 / config.window_q if adaptive else 0.0, 1.0 / config.window_r if adaptive else 0.0,
            config.covariance_floor, self._static_samples, float(x1_from_first),
            float(config.r_floor == "initial"), float(config.use_motor_velocity),
            *velocity_noise_weights(rate_hz=1.0 / self._dt,
                                    window_s=config.velocity_noise_window_s,
                                    attack_s=config.velocity_noise_attack_s,
                                    scale=config.velocity_noise_scale,
                                    floor=config.velocity_noise_floor,
                                    gate=config.velocity_gate_chi2)])
        self._no_velocity = np.full(n, np.nan)

        self._q_rough = self.DeclareVectorInputPort("q_rough", n)
        self._a_estimate = self.DeclareVectorInputPort("a_estimate", n)
        self._motor_velocity = self.DeclareVectorInputPort("motor_velocity", n)
        groups = [
            ("q_estimate", x1[:, 0]), ("v_estimate", x1[:, 1]), ("covariance", P1.ravel()),
            ("innovation", np.zeros(n)),
            ("noise_covariance", np.column_stack([Q, R]).ravel()),
            ("measurement_valid", np.zeros(n)),
        ]
        self._groups = []
        for name, value in groups:
            index = self.DeclareDiscreteState(BasicVector(np.asarray(value, dtype=float)))
            self.DeclareStateOutputPort(name, index)
            self._groups.append(index)
        internal = np.zeros(1 + _I_SLOTS * n)
        internal[1 + n * _I_RMIN:1 + n * (_I_RMIN + 1)] = R  # replaced after a static warm-up
        self._groups.append(self.DeclareDiscreteState(internal))
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=self._dt, offset_sec=0.0,
                                                update=self._update)

    @property
    def num_joints(self) -> int:
        return self._n

    @property
    def static_samples(self) -> int:
        """Samples of the initial static warm-up (0 when initial: config)."""
        return self._static_samples

    def kernel_arguments(self) -> tuple:
        """(params of :func:`bank_step`, covariance floor) for a fused caller."""
        return self._params, self._config.covariance_floor

    def _update(self, context, discrete_state):
        views = [discrete_state.get_mutable_value(i) for i in self._groups]
        z_v = (self._motor_velocity.Eval(context) if self._motor_velocity.HasValue(context)
               else self._no_velocity)
        if bank_step(*views, self._q_rough.Eval(context), self._a_estimate.Eval(context), z_v,
                      self._params):
            install_static_conditions(*views, dt=self._dt,
                                      floor=self._config.covariance_floor)


def install_static_conditions(qs, vs, P, E, N, M, I, *, dt: float, floor: float) -> None:
    """End of the static period (after :func:`bank_step` returned 1), in place on the bank's
    state slices: x̂ = [mean, 0], P = P_1, Q, R of Remark 1. ``E``, ``M`` are untouched.

    Raises DataError when a joint had fewer than 2 finite samples of y or u."""
    n = qs.shape[0]
    cnt_y, cnt_u = I[1 + n * _I_NY:][:n], I[1 + n * _I_NU:][:n]
    short = np.flatnonzero((cnt_y < 2) | (cnt_u < 2))
    if short.size:
        raise DataError(f"kkf: joint {short[0]} has fewer than 2 finite q_rough/a_estimate "
                        f"samples in the {int(I[0])}-sample static period")
    my, vy = I[1 + n * _I_SY:][:n] / cnt_y, I[1 + n * _I_SY2:][:n] / cnt_y
    mu, vu = I[1 + n * _I_SU:][:n] / cnt_u, I[1 + n * _I_SU2:][:n] / cnt_u
    x1, P1, Q, R = static_initial_conditions(
        I[1 + n * _I_YREF:][:n] + my, np.maximum(vy - my * my, 0.0),
        np.maximum(vu - mu * mu, 0.0), dt, floor=floor)
    qs[:] = x1[:, 0]
    vs[:] = 0.0
    P[:] = np.column_stack([P1[:, 0, 0], P1[:, 0, 1], P1[:, 1, 1]]).ravel()
    N[:] = np.column_stack([Q[:, 0, 0], Q[:, 0, 1], Q[:, 1, 1], R]).ravel()
    I[1 + n * _I_RMIN:1 + n * (_I_RMIN + 1)] = R


def AddKinematicKalmanFilterBank(builder: DiagramBuilder, *, num_joints: int, time_step: float,
                                 config: KkfConfig, name: str = "kkf",
                                 motor_velocity: OutputPort | None = None
                                 ) -> KinematicKalmanFilterBank:
    """Adds a :class:`KinematicKalmanFilterBank` named ``name`` to ``builder``; returns it.
    ``motor_velocity``: an output port of N⁻¹q̇_m to connect to its ``motor_velocity``
    input (None: left unconnected, y alone)."""
    system = builder.AddSystem(KinematicKalmanFilterBank(num_joints=num_joints,
                                                         time_step=time_step, config=config))
    system.set_name(name)
    if motor_velocity is not None:
        builder.Connect(motor_velocity, system.GetInputPort("motor_velocity"))
    return system
