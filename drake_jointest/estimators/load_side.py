"""The causal load-side estimator of Chen & Tomizuka (2014) as one block in a user's diagram.

:class:`LoadSideEstimator` reads the sensor-bus ports of any source (the simulated robot, a
:class:`~drake_jointest.logs.playback.LogPlayback`, or a user's hardware interface) and runs,
in ONE periodic discrete update at the sensor period,

    motor_position, motor_torque, ee_accel ─▶ 100 Hz causal low-pass (§V-B)
        ─▶ MotorSideRoughEstimator (eq. 3)              q̂_l° = N⁻¹q_m − δ̂, q̂̇_l°
        ─▶ InverseDifferentialKinematics (eq. 12-16)     q̂̈_l
        ─▶ KinematicKalmanFilterBank (eq. 19, 24-25)     q̂_l, q̂̇_l
           (with N⁻¹q̇_m, the raw encoder's difference, as a second measurement of q̂̇_l:
            ``kkf.use_motor_velocity``)

Design. Each stage exists as its own LeafSystem (``DiscreteLowPassFilter``,
``MotorSideRoughEstimator``, ``InverseDifferentialKinematics``,
``KinematicKalmanFilterBank``) for users who want one stage; each of those updates is a
compiled in-place step kernel (``lowpass_step``, ``rough_stage_step``, ``idk_stage_step``,
``bank_step``). The fused update calls the same kernels in sequence (no copy of their logic,
and their constant arguments come from the stage systems built with the same configs), so:

* the per-system cost of Drake (event dispatch, input evaluation, state access: ~1 µs per
  state group and per port from Python) is paid once instead of per stage; the whole update
  keeps two state groups (the published vector ``estimates`` and the hidden stage states);
* there is no inter-stage latency: a chain of discrete stages would add one sample per stage
  (and need alignment delays so that f_a meets q̂_l° of the same sample). Every output
  appears one sample period after its sensor sample (:attr:`LoadSideEstimator.latency_ticks`
  all 1), which is what a feedback controller on q̂_l, q̂̇_l wants.

The named output ports are slices of the state output ``estimates`` (a ``Demultiplexer``
inside this diagram: they depend on state only, so the block can sit in a feedback loop).
Log the one ``estimates`` port and split it with :attr:`LoadSideEstimator.output_slices`
rather than logging twelve ports; a diagram that needs ``estimates`` alone can take the
core itself (:func:`AddLoadSideEstimatorCore`), as the replays do.

§V-B applies the low-pass "to the raw signals"; filtering the raw encoder, torque and
accelerometer signals (rather than q̂_l°) also means the filter starts from a valid sample.
Where the filter acts (``online_prefilter.mode``, measured in docs/online_filter.md):

* ``"paper"``: q̂_l° from the filtered encoder. A 2nd-order 100 Hz Butterworth delays by
  √2/(2π·100 Hz) ≈ 2.25 ms at low frequency, so q̂_l° (and the KKF, which follows it) trails
  the motor side by peak velocity × 2.2 ms: 36-57x Motor's position error on J5/J6.
* ``"deflection"`` (default): the rough stage still runs on the filtered signals (r of
  eq. 3 needs τ_m and q̈_m on one time base), but the unfiltered encoder angle is put back,
  q̂_l° = N⁻¹q_m − δ̂_f. Only the deflection estimate δ̂ (a few 1e-4 rad) carries the delay,
  and q̂̇_l° is the Euler difference of this q̂_l°. The IDK reads this q̂_l°, q̂̇_l° and the
  filtered f_a. On the joints whose q̈ the accelerometer hardly constrains (leverage
  L_jj < ``online_prefilter.motor_side_prior_leverage``: the FANUC wrist) the KKF's input is
  mostly a second eq. (15) solution with the prior from the motor side N⁻¹q̇_m, which keeps
  the twice-differentiated torque noise of δ̂ out of the wrist's velocity
  (:func:`~drake_jointest.estimators.idk.idk_motor_prior_step`); the published q̂̈_l is
  unchanged. ``online_prefilter.align_accelerometer_joints`` (off by default) also treats
  the other joints (J1-J3): their KKF input is eq. (15) with the wrist's prior filtered once
  more, and their KKF runs the filter's group delay behind, where their input (the filtered
  accelerometer) is; it meets the velocity target on J2/J3 of drawn robots but makes their
  deflection estimate older (docs/online_filter.md).

Missing samples: with the prefilter, a non-finite entry holds that filter channel (the
stages downstream read the held value, as with the separate DiscreteLowPassFilter). Without
it, a non-finite motor_position / motor_torque (or desired acceleration) holds the rough
estimate and everything after it and clears ``rough_valid``; a non-finite ee_accel holds the
IDK (``idk_valid`` 0). While the rough estimate is held the KKF bank gets y as missing
(``kkf_measurement_valid`` 0) instead of taking the held value as a new measurement; a held
q̂̈_l remains its input, and a finite encoder sample still gives it N⁻¹q̇_m.

Accelerometer outliers and saturation (:mod:`drake_jointest.estimators.gating`):
the IDK's chi-square innovation gate (``idk.gate``) replaces an inconsistent reading by its
prediction (``idk_gated`` 1); a raw reading with an axis within ``idk.accel_lsb`` of
±``idk.accel_full_scale`` raises ``accel_saturated`` (the pinned axes are used as bounds).

The estimator assumes the robot is at rest before its first sample (Remark 1: the data start
with a static period): :meth:`LoadSideEstimator.warm_start` settles the filter, rough and IDK
states on the first sample, so nothing rings up from zero initial state; the KKF initialises
itself from the static period.
"""

import dataclasses as dc
import math
import typing
from collections.abc import Mapping, Sequence
from typing import Optional

import numpy as np
from numba.extending import intrinsic
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.primitives import Demultiplexer, Multiplexer, VectorLog

from drake_jointest.estimators.gating import at_rail, finite
from drake_jointest.estimators.idk import (
    IdkConfig,
    InverseDifferentialKinematics,
    SensorMount,
    idk_motor_prior_step,
    idk_stage_step,
)
from drake_jointest.estimators.kkf import (
    _P_VELOCITY,
    KinematicKalmanFilterBank,
    KkfConfig,
    bank_step,
    install_static_conditions,
)
from drake_jointest.estimators.prefilter import DiscreteLowPassFilter, lowpass_step
from drake_jointest.estimators.rough import (
    MotorSideRoughEstimator,
    RoughEstimatorConfig,
    rough_stage_step,
)
from drake_jointest.jit import kernel
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.plant.models import DEFAULT_MODEL, model_path
from drake_jointest.sensors.butterworth import dc_group_delay
from drake_jointest.validation import (
    ConfigError,
    require_choice,
    require_nonnegative,
    require_positive,
)

#: Where the online low-pass acts (``PrefilterConfig.mode``; module doc, docs/online_filter.md).
PREFILTER_MODES = ("deflection", "paper")


@dc.dataclass
class PrefilterConfig:
    """A Butterworth low-pass on the raw signals (§V-B); ``cutoff_hz`` 0 turns it off."""

    cutoff_hz: float = 100.0
    order: int = 2
    #: Online only (the offline path filters f_a and q̂_l° zero-phase): "deflection" filters
    #: every raw signal but lets N⁻¹q_m reach q̂_l° unfiltered, so only the deflection estimate
    #: δ of eq. (3) carries the filter's delay; "paper" is §V-B literally (q̂_l° from the
    #: filtered encoder too: ~2.2 ms behind the motor side at 100 Hz).
    mode: str = "deflection"
    #: Online, deflection mode only: a joint whose accelerometer leverage L_jj =
    #: [Aᵀ(AAᵀ)⁻¹A]_jj (eq. 15; 0..1, the share of its q̈ the accelerometer determines) is
    #: below this takes its IDK acceleration mostly from a second solve whose eq. (13) prior
    #: is the motor side N⁻¹q̇_m instead of q̂̇_l° (idk.idk_motor_prior_step). Rule: 1/2,
    #: "the prior decides more of q̈_j than the accelerometer"; on the FANUC arm L is
    #: 0.91-0.97 on J1-J3 and 0.002-0.14 on J4-J6 over the square path, so any value between
    #: selects the wrist. 0 turns it off (every joint's prior from q̂̇_l°).
    motor_side_prior_leverage: float = 0.5
    #: Online, with the motor-side prior on: the joints whose q̈ the accelerometer sets
    #: (L_jj ≥ ``motor_side_prior_leverage`` at their first IDK sample) take as KKF input a
    #: third eq. (15) solution, with the other joints' eq. (13) prior through this prefilter
    #: once more (idk._smoothed_prior_solve), and their KKF runs the prefilter's group delay
    #: behind (d = ⌈τ_DC/Δt⌉ samples: y_{k−d} with u_k), published at sample k as N⁻¹q_m,k
    #: minus its deflection estimate extrapolated with its own rate (_publish_kkf); an
    #: accelerometer missing for more than d samples gives them no input. Measured in
    #: docs/online_filter.md ("J2/J3 velocity on other drawn robots"): it meets issue #15's
    #: velocity target on J2/J3 of five drawn robots, but the deflection rate N⁻¹q̇_m − q̂̇_l
    #: of J1-J3 is then d samples older, which costs the active-damping loop
    #: (drake_jointest.control.feedback, designed with it off); so off by default (the input
    #: is then a, no delay).
    align_accelerometer_joints: bool = False

    def validate(self, prefix: str = "prefilter") -> None:
        require_nonnegative(f"{prefix}.cutoff_hz", self.cutoff_hz)
        if not (isinstance(self.order, int) and 1 <= self.order <= 8):
            raise ConfigError(f"{prefix}.order must be an integer in 1..8, got {self.order!r}")
        require_choice(f"{prefix}.mode", self.mode, PREFILTER_MODES)
        if not isinstance(self.align_accelerometer_joints, bool):
            raise ConfigError(f"{prefix}.align_accelerometer_joints must be true or false, got "
                              f"{self.align_accelerometer_joints!r}")
        if not (0.0 <= self.motor_side_prior_leverage <= 1.0):
            raise ConfigError(f"{prefix}.motor_side_prior_leverage must be in [0, 1], got "
                              f"{self.motor_side_prior_leverage!r}")


@dc.dataclass
class EmConfig:
    """Offline EM settings (§III-B-1, eq. 23)."""

    max_iterations: int = 50
    #: Stop when the log-likelihood increment is below this (absolute, nats).
    tolerance: float = 1e-3
    #: Diagonal Q: the full-Q EM of the paper is not identifiable from y alone (see em_fit).
    diagonal_q: bool = False

    def validate(self, prefix: str = "em") -> None:
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 0):
            raise ConfigError(f"{prefix}.max_iterations must be an integer >= 0, got "
                              f"{self.max_iterations!r}")
        require_nonnegative(f"{prefix}.tolerance", self.tolerance)


@dc.dataclass
class EstimatorConfig:
    """Every setting of the load-side estimator (paper 1, §V-B defaults)."""

    #: What a file of this schema is called in messages (config.config_kind).
    CONFIG_KIND: typing.ClassVar[str] = "estimator config"

    #: The robot model (short name or path) of every stage, named here only.
    model: str = DEFAULT_MODEL
    #: The nominal friction law has the robot model's form (tanh with v_s = 0.02 rad/s at
    #: the link, RobotConfig.friction_velocity_scale).
    rough: RoughEstimatorConfig = dc.field(
        default_factory=lambda: RoughEstimatorConfig(coulomb_link_velocity_scale=0.02))
    idk: IdkConfig = dc.field(default_factory=IdkConfig)
    #: The online filter bank: adaptive Q, R with N_Q = N_R = 500 (KKF-Online).
    kkf: KkfConfig = dc.field(default_factory=KkfConfig)
    #: Causal low-pass on the raw signals for the online estimator (100 Hz in the paper).
    online_prefilter: PrefilterConfig = dc.field(default_factory=PrefilterConfig)
    #: Zero-phase low-pass on f_a and q̂_l° for KKF-Offline (30 Hz in the paper).
    offline_prefilter: PrefilterConfig = dc.field(
        default_factory=lambda: PrefilterConfig(cutoff_hz=30.0))
    em: EmConfig = dc.field(default_factory=EmConfig)
    #: The "-Unc" variants use K̂_J and D̂_J scaled by these (2x in §V-E).
    uncertainty_stiffness_scale: float = 2.0
    uncertainty_damping_scale: float = 2.0

    def validate(self, prefix: str = "estimator") -> None:
        p = f"{prefix}." if prefix else ""
        try:
            model_path(self.model)
        except FileNotFoundError as e:
            raise ConfigError(f"{p}model: {e}") from None
        self.rough.validate(f"{p}rough")
        self.idk.validate(f"{p}idk")
        self.kkf.validate(f"{p}kkf")
        if self.kkf.initial == "config":  # its per-joint rows against the model's joints
            self.kkf.initial_arrays(len(self.nominal_drives().gear_ratio), f"{p}kkf")
        self.online_prefilter.validate(f"{p}online_prefilter")
        self.offline_prefilter.validate(f"{p}offline_prefilter")
        self.em.validate(f"{p}em")
        require_positive(f"{p}uncertainty_stiffness_scale", self.uncertainty_stiffness_scale)
        require_positive(f"{p}uncertainty_damping_scale", self.uncertainty_damping_scale)

    def with_model(self, model: str) -> "EstimatorConfig":
        """A copy for robot ``model``."""
        return dc.replace(self, model=model)

    def with_accel_mount(self, mount: SensorMount) -> "EstimatorConfig":
        """A copy whose IDK assumes the accelerometer at ``mount``."""
        return dc.replace(self, idk=dc.replace(self.idk, accel=mount))

    def nominal_drives(self) -> DriveParameters:
        """The drive model of eq. (3): the model's drives.yaml with ``rough.drives``' fields
        in its place."""
        return self.rough.nominal_drives(self.model)

    def with_drives(self, drives: DriveParameters) -> "EstimatorConfig":
        """A copy whose rough estimator uses ``drives`` as its nominal model."""
        return dc.replace(self, rough=dc.replace(self.rough, drives=drives))

    def uncertain(self) -> "EstimatorConfig":
        """The "-Unc" estimator of §V-E: K̂_J, D̂_J scaled (2x by default)."""
        drives = self.nominal_drives().scaled(
            stiffness=self.uncertainty_stiffness_scale, damping=self.uncertainty_damping_scale)
        return self.with_drives(drives)


#: The sensor-bus ports the estimator reads, in its input port order.
SENSOR_PORTS = ("motor_position", "motor_torque", "ee_accel")
#: q̈_md = N q̈_d, read in place of q̈_m with ``rough.use_desired_acceleration`` (eq. 3); the
#: same name as a log channel and as a port.
DESIRED_ACCELERATION_PORT = "motor_acceleration_desired"


def estimator_input_ports(config: EstimatorConfig) -> tuple[str, ...]:
    """The sensor-bus ports an estimator with ``config`` reads."""
    if config.rough.use_desired_acceleration:
        return SENSOR_PORTS + (DESIRED_ACCELERATION_PORT,)
    return SENSOR_PORTS

#: The published outputs in the order of the ``estimates`` vector; sizes in joints (n) or
#: absolute (a negative entry -k means k entries).
OUTPUTS = (("q_rough", 1), ("v_rough", 1), ("a_estimate", 1), ("q_estimate", 1),
           ("v_estimate", 1), ("kkf_covariance", 3), ("kkf_innovation", 1),
           ("kkf_noise_covariance", 4), ("kkf_measurement_valid", 1), ("idk_residual", -1),
           ("idk_singular", -1), ("idk_valid", -1), ("rough_valid", -1), ("idk_gated", -1),
           ("accel_saturated", -1))
(_Q, _V, _A, _QE, _VE, _P, _E, _N, _M, _RES, _SING, _IV, _RV, _GATED,
 _SAT) = range(len(OUTPUTS))
# Hidden state segments: low-pass sections z, low-pass output, low-pass started flag, rough
# hidden state, IDK q̂̇_l,k (eq. 12), IDK [started, gate rejections], the encoder's unfiltered
# part N⁻¹(q_m − q_m,filtered) of the last tick (deflection mode), the motor-side IDK prior
# [q_m of the last finite sample, N⁻¹q̇_m, its eq. (12) integral, the KKF's input u,
# leverage L_jj (n each), samples since that q_m (0 = none yet)], the prefilter's state on the
# eq. (13) priors [sections z, output, started] (align_accelerometer_joints), the KKF delay
# [delayed joint flags, motor-side position and velocity increments, N⁻¹q̇_m,k−d (n each),
# flags set, ring filled, ring slot, samples the accelerometer has been missing, then the
# rings of y, N⁻¹q_m, N⁻¹q̇_m (d rows of n each)], the KKF's
# own x̂ [q (n), v (n)] (the published q_estimate, v_estimate add the increments), KKF
# internal accumulators (last: install_static_conditions reads X[xo[_XI]:]).
(_XZ, _XY, _XS, _XR, _XVI, _XIDK, _XC, _XM, _XP, _XD, _XK, _XI) = range(12)
# Float parameters: rough Coulomb scale, time step, IDK ε², λ_max², gate threshold, 1/σ², M,
# the saturation limit |f| >= full scale − LSB (0 = off), the motor-side prior's leverage
# limit (0 = off).
_F_GATE, _F_RAIL, _F_LEVERAGE = 4, 7, 8
# Integer parameters after the offsets: prefilter width (0 = off), desired acceleration used,
# the IDK's sensor link and structural directions dropped, prefilter mode deflection (1) or
# paper (0), align_accelerometer_joints (1) and its KKF delay d [samples].
_I_WIDTH, _I_QDD, _I_LINK, _I_DROP, _I_DEFLECTION, _I_ALIGN, _I_DELAY = range(7)
# The kernel's constant arguments travel in two arrays (every argument of a numba call costs
# dispatch time: 16 arguments took ~1.1 µs a tick, measured): the int64 one holds the output
# offsets (len(OUTPUTS) + 1), the hidden-state offsets (12 segments + 1), the integer
# parameters, then the offsets of the float array's segments; the float64 one holds the
# segments _F_SEGMENTS in that order (the prefilter's sos (sections, 6) and zi (sections, 2),
# the rough stage's rows RoughKernelArguments.per_joint (rows, n), the chain's R_JF (n, 3, 3)
# and p_JF_J (n, 3), [g_F0, d_J, R_JS] (5, 3), the KKF's parameters, scratch: one value for
# the IDK's saturation flag, then n for the encoder velocity the KKF takes this tick).
_F_SEGMENTS = ("float", "sos", "zi", "rough", "R_JF", "p_JF_J", "sensor", "kkf", "scratch")
_NY, _NX, _NI = len(OUTPUTS) + 1, _XI + 2, _I_DELAY + 1
_IF = _NY + _NX + _NI


def group_delay_samples(sos: np.ndarray) -> int:
    """⌈τ_DC⌉: the low-frequency group delay of the low-pass ``sos`` in whole samples, rounded
    up (2.25 → 3 for the 2nd-order 100 Hz Butterworth at 1 kHz: √2/(2π·100 Hz) in the
    analogue limit). Rounded up because the accelerometer's own delay adds to it."""
    return int(math.ceil(dc_group_delay(sos) - 1e-6))


def _offsets(sizes) -> np.ndarray:
    return np.concatenate(([0], np.cumsum(sizes))).astype(np.int64)


def _pack_arguments(yo: np.ndarray, xo: np.ndarray, ints: Sequence[int],
                    floats: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The two arguments of :func:`_estimator_step` (layout beside _F_SEGMENTS): constant but
    for F's scratch segment, written and read within one call (the kernel holds the GIL, so
    two systems that share them never interleave)."""
    assert yo.size == _NY and xo.size == _NX and len(ints) == _NI
    assert len(floats) == len(_F_SEGMENTS)
    F = np.concatenate([np.ascontiguousarray(f, dtype=float).ravel() for f in floats])
    fo = _offsets([np.size(f) for f in floats])
    return np.concatenate([yo, xo, np.asarray(ints, np.int64), fo]).astype(np.int64), F


@intrinsic
def _borrowed(typingctx, array):
    """``array`` as a view without numba's reference count (no meminfo): every view taken of
    it, and every sub-kernel it is passed to, then skips the atomic increment and decrement
    that numba pays per view and per array argument (counted: ~400 of them a tick, and the
    compiled step took 4.3 µs with them, 2.3 without). Safe only for a view that does not
    outlive the call that borrowed it (the caller's array keeps the memory alive meanwhile):
    the step keeps none and returns none."""
    def codegen(context, builder, signature, args):
        source = context.make_array(signature.args[0])(context, builder, value=args[0])
        view = context.make_array(signature.return_type)(context, builder)
        context.populate_array(view, data=source.data, shape=source.shape,
                               strides=source.strides, itemsize=source.itemsize,
                               meminfo=None, parent=None)
        return view._getvalue()

    return array(array), codegen


@kernel
def _estimator_step(Y, X, u, I, F, run_kkf):
    """One tick of the whole estimator in place on ``Y`` (the ``estimates`` vector, layout
    OUTPUTS) and ``X`` (hidden) for the stacked sensor sample ``u`` = [q_m, τ_m, f_S, q̈_md
    (with rough.use_desired_acceleration)]; ``I``, ``F`` the arguments of
    :func:`_pack_arguments` (constant but for F's scratch segment). Returns 1 when the KKF's
    static period has just ended (the caller installs its initial conditions). Saturation is
    flagged on the raw reading here;
    the IDK treats the pinned axes as bounds only when it reads the raw signal (no
    prefilter); the scratch value takes its copy of the flag."""
    Y, X, u, I, F = _borrowed(Y), _borrowed(X), _borrowed(u), _borrowed(I), _borrowed(F)
    yo, xo, ints, fo = I[:_NY], I[_NY:_NY + _NX], I[_NY + _NX:_IF], I[_IF:]
    n = yo[_Q + 1] - yo[_Q]
    fl = F[fo[0]:fo[1]]
    sos = F[fo[1]:fo[2]].reshape(((fo[2] - fo[1]) // 6, 6))
    zi = F[fo[2]:fo[3]].reshape(((fo[3] - fo[2]) // 2, 2))
    rough_p = F[fo[3]:fo[4]].reshape(((fo[4] - fo[3]) // n, n))  # RoughKernelArguments.per_joint
    R_JF = F[fo[4]:fo[5]].reshape((n, 3, 3))
    p_JF_J = F[fo[5]:fo[6]].reshape((n, 3))
    S = F[fo[6]:fo[7]].reshape((5, 3))
    kkf_params = F[fo[7]:fo[8]]
    sat_scratch = F[fo[8]:fo[8] + 1]
    z_v = F[fo[8] + 1:fo[9]]  # scratch: the KKF's encoder velocity of this tick
    q_m, tau_m, f_S, qdd_d = u[:n], u[n:2 * n], u[2 * n:2 * n + 3], u[2 * n + 3:]
    width = ints[_I_WIDTH]
    use_qdd = ints[_I_QDD] != 0
    # Saturation at the input boundary (gating module doc): the clipped reading is the best
    # value there is (a bound), so it passes on; the flag says it was pinned.
    saturated = at_rail(f_S, fl[_F_RAIL])
    Y[yo[_SAT]] = 1.0 if saturated else 0.0
    if width > 0:  # §V-B causal low-pass on the raw signals (u is the filter's input row)
        yf = X[xo[_XY]:xo[_XY + 1]]
        lowpass_step(sos, zi, X[xo[_XZ]:xo[_XZ + 1]], yf, X[xo[_XS]:xo[_XS + 1]], u)
        qf, tf, ff = yf[:n], yf[n:2 * n], yf[2 * n:2 * n + 3]
        df = yf[2 * n + 3:] if use_qdd else qdd_d
    else:
        qf, tf, ff, df = q_m, tau_m, f_S, qdd_d
    Yq, Yv, Yrv = Y[yo[_Q]:yo[_Q + 1]], Y[yo[_V]:yo[_V + 1]], Y[yo[_RV]:yo[_RV + 1]]
    rough_stage_step(qf, tf, df, X[xo[_XR]:xo[_XR + 1]], Yq, Yv, Yrv,                # eq. (3)
                     rough_p[0], rough_p[1], rough_p[2], rough_p[3], rough_p[4], rough_p[5],
                     rough_p[6], rough_p[7], rough_p[8], fl[0], fl[1])
    if width > 0 and ints[_I_DEFLECTION] != 0 and Yrv[0] > 0.5:
        # q̂_l° = N⁻¹q_m,f − δ_f + N⁻¹(q_m − q_m,f) = N⁻¹q_m − δ_f: the rough stage ran on the
        # filtered signals, so that r's torque and q̈_m stay on one time base, and only δ (a
        # few 1e-4 rad) keeps the filter's delay. A non-finite encoder sample keeps the last
        # correction (the filter holds that channel too).
        c = X[xo[_XC]:xo[_XC + 1]]
        inv_dt = 1.0 / fl[1]
        for i in range(n):
            ci = rough_p[0, i] * (q_m[i] - qf[i]) if math.isfinite(q_m[i]) else c[i]
            Yq[i] += ci
            Yv[i] += (ci - c[i]) * inv_dt                   # Euler difference of q̂_l°, eq. (3)
            c[i] = ci
    Ya, Yiv = Y[yo[_A]:yo[_A + 1]], Y[yo[_IV]:yo[_IV + 1]]
    motor_prior = width > 0 and ints[_I_DEFLECTION] != 0 and fl[_F_LEVERAGE] > 0.0
    velocity_on = kkf_params[_P_VELOCITY] != 0.0
    m = X[xo[_XM]:xo[_XM + 1]]
    q_prev, v_m = m[:n], m[n:2 * n]
    encoder_rate = False  # a difference of two finite encoder samples on this tick
    if motor_prior or velocity_on:
        # N⁻¹q̇_m (the motor-side prior, the KKF's encoder velocity): Euler difference of the
        # raw encoder over the samples since the last finite one (it holds over a gap).
        if finite(q_m):
            h = m[5 * n]
            encoder_rate = h > 0
            for i in range(n):
                v_m[i] = rough_p[0, i] * (q_m[i] - q_prev[i]) / (h * fl[1]) if h > 0 else 0.0
                q_prev[i] = q_m[i]
            m[5 * n] = 1.0
        elif m[5 * n] > 0:
            m[5 * n] += 1.0
    if motor_prior:
        zp = X[xo[_XP]:xo[_XP + 1]]
        nz = zp.shape[0] - n - 1
        idk_motor_prior_step(Yq, Yv, v_m, ff, Yrv[0] > 0.5, finite(f_S),
                             fl[_F_LEVERAGE], Ya,
                             Y[yo[_RES]:yo[_RES + 1]], Y[yo[_SING]:yo[_SING + 1]],
                             Y[yo[_GATED]:yo[_GATED + 1]], sat_scratch,
                             X[xo[_XVI]:xo[_XVI + 1]], X[xo[_XIDK]:xo[_XIDK + 1]], Yiv,
                             m[3 * n:4 * n], m[2 * n:3 * n], m[4 * n:5 * n],
                             ints[_I_ALIGN] != 0, sos, zi, zp[:nz], zp[nz:nz + n],
                             zp[nz + n:], R_JF, p_JF_J,
                             S[0], ints[_I_LINK], S[1], S[2:5], fl[1], fl[2], fl[3],
                             ints[_I_DROP], fl[_F_GATE], fl[_F_GATE + 1], fl[_F_GATE + 2],
                             0.0)
    else:
        idk_stage_step(Yq, Yv, ff, Yrv[0] > 0.5, Ya, Y[yo[_RES]:yo[_RES + 1]],  # eq. (12)-(16)
                       Y[yo[_SING]:yo[_SING + 1]], Y[yo[_GATED]:yo[_GATED + 1]],
                       sat_scratch, X[xo[_XVI]:xo[_XVI + 1]], X[xo[_XIDK]:xo[_XIDK + 1]], Yiv,
                       R_JF, p_JF_J, S[0], ints[_I_LINK], S[1], S[2:5], fl[1], fl[2], fl[3],
                       ints[_I_DROP], fl[_F_GATE], fl[_F_GATE + 1], fl[_F_GATE + 2],
                       0.0 if width > 0 else fl[_F_RAIL])
    if not run_kkf:
        return 0
    # A held rough estimate is no new measurement: the bank predicts only. A held q̂̈_l stays
    # the input (the last acceleration is a better guess over a gap than u = 0 with inflated
    # covariance: measured on the fault suite's saturated-accelerometer case).
    y = Yq.copy() if Yrv[0] > 0.5 else np.full(n, np.nan)
    # The KKF's input: the motor-side blend on the joints the accelerometer hardly
    # constrains (idk_motor_prior_step), else q̂̈_l.
    u_kkf = X[xo[_XM] + 3 * n:xo[_XM] + 4 * n] if motor_prior else Ya
    D = X[xo[_XD]:xo[_XD + 1]]
    d = ints[_I_DELAY] if motor_prior else 0
    if d > 0:
        _delay_accelerometer_joints(D, y, X[xo[_XM]:xo[_XM + 1]], rough_p[0],
                                    Y[yo[_IV]] > 0.5, fl[_F_LEVERAGE], n, d)
        # A reading held longer than the delay (the prefilter holds a missing channel) is no
        # input for the delayed joints any more: the bank predicts with B Bᵀσ_u² instead.
        # Measured (fault suite, realistic robot, whole-run velocity against the clean
        # run's): the held reading as input 1.079 (5 % dropouts) / 1.102 (200 ms burst),
        # no input at once 1.112 / 1.045, this rule 1.079 / 1.044 (option off: 1.068 / 1.062).
        D[4 * n + 3] = 0.0 if finite(f_S) else D[4 * n + 3] + 1.0
        if D[4 * n + 3] > d:
            u_kkf = u_kkf.copy()
            for j in range(n):
                if D[j] != 0.0:
                    u_kkf[j] = np.nan
    if velocity_on:
        # This tick's N⁻¹q̇_m (N⁻¹q̇_m,k−d on a delayed joint: its filter runs d behind);
        # none without a new difference of encoder samples (the first sample, a missing
        # one). After a gap it is the mean rate over the gap. A delayed joint takes the value
        # the ring holds for k−d when tick k has an encoder sample (a missing sample at k−d
        # left the held rate there: the opt-in aligned mode is not checked on encoder gaps).
        for j in range(n):
            z_v[j] = ((D[3 * n + j] if d > 0 and D[j] != 0.0 else v_m[j]) if encoder_rate
                      else np.nan)
    xq, xv = X[xo[_XK]:xo[_XK] + n], X[xo[_XK] + n:xo[_XK + 1]]
    ended = bank_step(xq, xv, Y[yo[_P]:yo[_P + 1]], Y[yo[_E]:yo[_E + 1]],   # eq. (19), (24-25)
                      Y[yo[_N]:yo[_N + 1]], Y[yo[_M]:yo[_M + 1]], X[xo[_XI]:xo[_XI + 1]], y,
                      u_kkf, z_v, kkf_params)
    _publish_kkf(Y[yo[_QE]:yo[_QE + 1]], Y[yo[_VE]:yo[_VE + 1]], xq, xv, D, n, d * fl[1])
    return ended


@kernel
def _delay_accelerometer_joints(D, y, m, inv_N, idk_valid, leverage_max, n, d):
    """The KKF delay of ``align_accelerometer_joints``, in place on its state ``D`` (layout
    beside _XD) and on the bank's measurement ``y``: a joint whose leverage at the first valid
    IDK sample is ≥ ``leverage_max`` gets y_{k−d} (its input u_k is the filtered
    accelerometer's, ~d samples late against the unfiltered encoder angle in y_k), and the
    motor-side increments over those d samples for the published estimate. ``m`` is the
    motor-prior state (last finite q_m, N⁻¹q̇_m, ..., L_jj), ``inv_N`` N⁻¹."""
    flags, dq, dv, v_late = D[:n], D[n:2 * n], D[2 * n:3 * n], D[3 * n:4 * n]
    if D[4 * n] == 0.0 and idk_valid:
        # Fixed per joint from then on: switching a filter's delay mid-run would feed it a
        # jump of d samples of motion.
        for j in range(n):
            flags[j] = 1.0 if m[4 * n + j] >= leverage_max else 0.0
        D[4 * n] = 1.0
    ring = D[4 * n + 4:]
    ry, rq, rv = ring[:d * n], ring[d * n:2 * d * n], ring[2 * d * n:]
    if D[4 * n + 1] == 0.0:  # at rest before the first sample (Remark 1)
        for r in range(d):
            for j in range(n):
                ry[r * n + j] = y[j]
                rq[r * n + j] = inv_N[j] * m[j]
                rv[r * n + j] = m[n + j]
        D[4 * n + 1] = 1.0
    slot = int(D[4 * n + 2]) * n
    for j in range(n):
        y_old, q_old, v_old = ry[slot + j], rq[slot + j], rv[slot + j]
        q_now, v_now = inv_N[j] * m[j], m[n + j]
        ry[slot + j], rq[slot + j], rv[slot + j] = y[j], q_now, v_now
        if flags[j] != 0.0:
            y[j] = y_old
            dq[j] = q_now - q_old
            dv[j] = v_now - v_old
            v_late[j] = v_old
        else:
            dq[j] = 0.0
            dv[j] = 0.0
            v_late[j] = 0.0
    D[4 * n + 2] = float((int(D[4 * n + 2]) + 1) % d)


@kernel
def _publish_kkf(q_out, v_out, xq, xv, D, n, lead):
    """q_estimate, v_estimate: the KKF's x̂ (= x̂_{k−d}) of a delayed joint brought to sample
    k, the others' x̂ as it is. With the deflection δ̂ = N⁻¹q_m − q̂_l of the filter at k−d
    and its rate δ̂̇_{k−d} = N⁻¹q̇_m,k−d − q̂̇_l,k−d: q̂_l,k = N⁻¹q_m,k − (δ̂_{k−d} +
    ``lead`` δ̂̇_{k−d}) and q̂̇_l,k = N⁻¹q̇_m,k − δ̂̇_{k−d} (``lead`` = d Δt). The rate
    extrapolation of the deflection, not of q̂̇_l: no input noise enters (u would bring its
    noise times d Δt); measured, it takes back most of the position a d-sample-old
    deflection loses at the stops (J1 on ideal 151 → 94 µrad, 83 undelayed)."""
    for j in range(n):
        if D[j] != 0.0:
            q_out[j] = xq[j] + D[n + j] - lead * (D[3 * n + j] - xv[j])
            v_out[j] = xv[j] + D[2 * n + j]
        else:
            q_out[j] = xq[j]
            v_out[j] = xv[j]


class LoadSideEstimatorCore(LeafSystem):
    """The fused update of :class:`LoadSideEstimator` (prefilter → rough → IDK → KKF).

    .. pydrake_system::

        name: LoadSideEstimatorCore
        input_ports:
        - sensors
        output_ports:
        - estimates

    ``sensors`` is the stacked sample [motor_position (n), motor_torque (n), ee_accel (3),
    motor_acceleration_desired (n, only with rough.use_desired_acceleration)]
    (:attr:`input_sizes`): one port evaluation per tick instead of one per signal (each
    evaluation from Python costs about a microsecond; :class:`LoadSideEstimator` stacks the
    named ports with a C++ ``Multiplexer``, a log replay feeds it a playback's ``stacked``
    port, :func:`AddLoadSideEstimatorCore`).
    ``estimates`` (state) concatenates the outputs of :data:`OUTPUTS` (see
    :attr:`output_slices`) for the latest sensor sample. The stage systems ``rough``, ``idk``,
    ``kkf`` and ``prefilter`` are built from the same configs only to provide the kernels'
    constant arguments and initial states; they are not part of any diagram.
    """

    def __init__(self, *, config: EstimatorConfig, time_step: float, prefilter: bool = True):
        super().__init__()
        config.validate("estimator")
        require_positive("estimator.time_step", time_step)
        self.config, self.time_step = config, float(time_step)
        self.rough = MotorSideRoughEstimator(config=config.rough, time_step=time_step,
                                             model=config.model)
        n = self.rough.num_joints
        self.idk = InverseDifferentialKinematics(config=config.idk, time_step=time_step,
                                                 model=config.model)
        self.kkf = KinematicKalmanFilterBank(num_joints=n, time_step=time_step,
                                             config=config.kkf)
        use_qdd = bool(config.rough.use_desired_acceleration)
        width = 2 * n + 3 + (n if use_qdd else 0)
        cutoff = config.online_prefilter.cutoff_hz if prefilter else 0.0
        self.prefilter = (DiscreteLowPassFilter(
            width=width, cutoff_hz=cutoff, sample_rate_hz=1.0 / time_step,
            order=config.online_prefilter.order) if cutoff > 0.0 else None)
        sos = self.prefilter.sos if self.prefilter else np.zeros((0, 6))
        zi = self.prefilter.zi if self.prefilter else np.zeros((0, 2))

        sizes = [k * n if k > 0 else -k for _, k in OUTPUTS]
        self._yo = _offsets(sizes)
        #: Output name → slice of the ``estimates`` vector.
        self.output_slices = {name: slice(int(self._yo[i]), int(self._yo[i + 1]))
                              for i, (name, _) in enumerate(OUTPUTS)}
        kkf_init = self.kkf.CreateDefaultContext().get_discrete_state()
        f = config.online_prefilter
        align = bool(self.prefilter and f.mode == "deflection"
                     and f.motor_side_prior_leverage > 0.0 and f.align_accelerometer_joints)
        delay = group_delay_samples(self.prefilter.sos) if align else 0
        hidden_sizes = [2 * sos.shape[0] * width if self.prefilter else 0,
                        width if self.prefilter else 0, 1, 5 * n + 2, n, 2, n, 5 * n + 1,
                        2 * sos.shape[0] * n + n + 1, 4 * n + 4 + 3 * delay * n, 2 * n,
                        kkf_init.get_vector(6).size()]
        self._xo = _offsets(hidden_sizes)
        y0 = np.zeros(self._yo[-1])
        for i, name in enumerate(("q_estimate", "v_estimate", "kkf_covariance",
                                  "kkf_innovation", "kkf_noise_covariance",
                                  "kkf_measurement_valid")):
            y0[self.output_slices[name]] = kkf_init.get_vector(i).get_value()
        x0 = np.zeros(self._xo[-1])
        x0[self._xo[_XK]:self._xo[_XK + 1]] = np.concatenate(
            [kkf_init.get_vector(0).get_value(), kkf_init.get_vector(1).get_value()])
        x0[self._xo[_XI]:] = kkf_init.get_vector(6).get_value()
        #: KKF delay [samples] of the joints the accelerometer constrains
        #: (``online_prefilter.align_accelerometer_joints``; 0 = none).
        self.kkf_delay_samples = delay

        rough = self.rough.kernel_arguments()
        idk = self.idk.kernel_arguments()
        kkf_params, self._floor = self.kkf.kernel_arguments()
        self._kernel_args = _pack_arguments(
            self._yo, self._xo,
            [width if self.prefilter else 0, int(use_qdd), idk.link, idk.drop,
             int(config.online_prefilter.mode == "deflection"), int(align), delay],
            [np.array([rough.alpha, self.time_step, idk.eps2, idk.lam2_max, idk.gate_threshold,
                       idk.gate_inv_sigma2, idk.gate_max_rejections, idk.rail,
                       config.online_prefilter.motor_side_prior_leverage]),
             sos, zi, rough.per_joint(), idk.R_JF, idk.p_JF_J,
             np.vstack([idk.g_F0, idk.d_J, idk.R_JS]), kkf_params, np.zeros(1 + n)])

        #: Sensor-bus port name → its size, in the order of the stacked ``sensors`` input
        #: (:func:`estimator_input_ports`).
        sizes = {"motor_position": n, "motor_torque": n, "ee_accel": 3,
                 DESIRED_ACCELERATION_PORT: n}
        self.input_sizes = {name: sizes[name] for name in estimator_input_ports(config)}
        #: Per output: sample periods from a sensor sample to its estimate (1 for all).
        self.latency_ticks = {name: 1 for name in self.output_slices}
        self._sensors = self.DeclareVectorInputPort("sensors", sum(self.input_sizes.values()))
        self._iy = self.DeclareDiscreteState(y0)
        self._ix = self.DeclareDiscreteState(x0)
        self.DeclareStateOutputPort("estimates", self._iy)
        self.DeclarePeriodicDiscreteUpdateEvent(self.time_step, 0.0, self._update)

    @property
    def num_joints(self) -> int:
        return self.rough.num_joints

    def stack(self, sample: Mapping[str, np.ndarray]) -> np.ndarray:
        """The ``sensors`` input vector of a ``sample`` (port name → value); ConfigError
        naming a missing port or one of the wrong size."""
        missing = [name for name in self.input_sizes if name not in sample]
        if missing:
            raise ConfigError(f"the sensor sample has no {missing} (it needs "
                              f"{list(self.input_sizes)})")
        parts = []
        for name, size in self.input_sizes.items():
            value = np.asarray(sample[name], float)
            if value.size != size:
                raise ConfigError(f"the sensor sample's {name!r} has {value.size} entries, "
                                  f"expected {size}")
            parts.append(value.reshape(size))
        return np.concatenate(parts)

    def step(self, Y: np.ndarray, X: np.ndarray, sample: Mapping[str, np.ndarray], *,
             run_kkf: bool = True) -> None:
        """One tick on the state arrays ``Y`` (estimates), ``X`` (hidden), in place, for a
        sensor ``sample`` (port name → value); ``run_kkf`` False stops after the IDK."""
        self._step(Y, X, self.stack(sample), run_kkf)

    def _step(self, Y: np.ndarray, X: np.ndarray, u: np.ndarray, run_kkf: bool) -> None:
        """:meth:`step` on the stacked sample ``u`` (float64, contiguous)."""
        if _estimator_step(Y, X, u, *self._kernel_args, run_kkf):
            self._end_static_period(Y, X)

    def _end_static_period(self, Y: np.ndarray, X: np.ndarray) -> None:
        sl, xo, n = self.output_slices, self._xo, self.num_joints
        xq, xv = X[xo[_XK]:xo[_XK] + n], X[xo[_XK] + n:xo[_XK + 1]]
        install_static_conditions(
            xq, xv, Y[sl["kkf_covariance"]], Y[sl["kkf_innovation"]],
            Y[sl["kkf_noise_covariance"]], Y[sl["kkf_measurement_valid"]], X[xo[_XI]:],
            dt=self.time_step, floor=self._floor)
        _publish_kkf(Y[sl["q_estimate"]], Y[sl["v_estimate"]], xq, xv,
                     X[xo[_XD]:xo[_XD + 1]], n, self.kkf_delay_samples * self.time_step)

    def _update(self, context, discrete_state) -> None:
        # The per-tick Python work is the diagram's overhead beside the kernel (~1 µs per
        # call into pydrake): one port evaluation, two state views, one kernel call, inline
        # rather than through step(); the rare end of the static period is a method call.
        Y = discrete_state.get_mutable_value(self._iy)
        X = discrete_state.get_mutable_value(self._ix)
        if _estimator_step(Y, X, self._sensors.Eval(context), *self._kernel_args, True):
            self._end_static_period(Y, X)

    def warm_start(self, context: Context,
                   sample: Optional[Mapping[str, np.ndarray]] = None, *,
                   iterations: int = 3) -> None:
        """Settles the filter, rough and IDK states in ``context`` (this system's) on the
        constant sensor ``sample`` (port name → value; default: what the ``sensors`` input
        reads in ``context``, after ``Simulator.Initialize``) as if the robot had rested
        there before t = 0. The KKF is left as is: it initialises itself from the static
        period (Remark 1) and must not count settling ticks as data."""
        u = (np.array(self._sensors.Eval(context), dtype=float) if sample is None
             else self.stack(sample))
        n = self.num_joints
        if sample is None and not np.any(u[2 * n:2 * n + 3]):
            # Before Initialize the sources have not sampled yet: the stages would settle
            # on zeros, and the KKF's static start would take them as data.
            raise ConfigError("warm_start: the accelerometer input reads exactly 0 (one at "
                              "rest reads gravity); call it after Simulator.Initialize(), or "
                              "pass the resting sample=")
        Y = context.get_discrete_state(self._iy).get_value().copy()
        X = context.get_discrete_state(self._ix).get_value().copy()
        for _ in range(iterations):
            self._step(Y, X, u, False)
        context.SetDiscreteState(self._iy, Y)
        context.SetDiscreteState(self._ix, X)

    def run_time(self, num_samples: int) -> float:
        """The time to advance a simulator to so that the estimate of sensor sample
        ``num_samples`` − 1 (sampled at t = 0, h, 2h, ...) has been published."""
        extra = max(self.latency_ticks.values())
        return (num_samples - 1 + extra + 1e-9) * self.time_step

    def outputs_for_samples(self, log: VectorLog, *, num_samples: int,
                            names: Optional[Sequence[str]] = None) -> dict[str, np.ndarray]:
        """Splits ``log`` (a sink on ``estimates`` publishing every period from t = 0) into
        the named outputs (default all), row k the estimate for sensor sample k (each output
        shifted back by its latency)."""
        data = log.data()
        outputs = {}
        for name in (self.output_slices if names is None else names):
            lag = self.latency_ticks[name]
            if data.shape[1] < num_samples + lag:
                raise RuntimeError(f"estimator output {name!r} has {data.shape[1]} samples, "
                                   f"expected {num_samples + lag}: advance to run_time()")
            width = self.output_slices[name].stop - self.output_slices[name].start
            outputs[name] = np.empty((num_samples, width))
        self.copy_published(data, first_tick=0, into=outputs)
        return outputs

    def copy_published(self, data: np.ndarray, *, first_tick: int,
                       into: Mapping[str, np.ndarray]) -> None:
        """Copies the published ``estimates`` columns ``data`` (a sink's data, ticks
        ``first_tick``, ``first_tick`` + 1, ...) into the rows of ``into`` (output name →
        (num_samples, width)) whose estimates they hold: tick j holds sample j − latency."""
        m = data.shape[1]
        for name, out in into.items():
            lag = self.latency_ticks[name]
            first, last = max(first_tick - lag, 0), min(first_tick + m - lag, out.shape[0])
            if last > first:
                j0 = first + lag - first_tick
                out[first:last] = data[self.output_slices[name], j0:j0 + last - first].T


class LoadSideEstimator(Diagram):
    """The causal load-side estimator (module doc): :class:`LoadSideEstimatorCore` and the
    split of its ``estimates`` vector into named ports.

    .. pydrake_system::

        name: LoadSideEstimator
        input_ports:
        - motor_position
        - motor_torque
        - ee_accel
        - motor_acceleration_desired (only with rough.use_desired_acceleration)
        output_ports:
        - estimates
        - q_rough
        - v_rough
        - a_estimate
        - q_estimate
        - v_estimate
        - kkf_covariance
        - kkf_innovation
        - kkf_noise_covariance
        - kkf_measurement_valid
        - idk_residual
        - idk_singular
        - idk_valid
        - rough_valid
        - idk_gated
        - accel_saturated

    Sizes (n joints): q_rough, v_rough (q̂_l°, q̂̇_l°, eq. 3), a_estimate (q̂̈_l, eq. 15),
    q_estimate, v_estimate (KKF x̂_k|k), kkf_innovation, kkf_measurement_valid: n;
    kkf_covariance 3n ([P11, P12, P22] per joint); kkf_noise_covariance 4n ([Q11, Q12, Q22,
    R] per joint); idk_residual (‖Aq̂̈ − b‖), idk_singular, idk_valid, rough_valid, idk_gated
    (the innovation gate replaced the reading), accel_saturated (the raw ee_accel was pinned
    at its range): 1.
    ``estimates`` is all of them concatenated (:attr:`output_slices`). Every output holds the
    estimate for the sensor sample read at the latest tick (:attr:`latency_ticks`). Inside,
    a ``Multiplexer`` ("stack") stacks the sensor inputs into the core's one ``sensors`` port
    and a ``Demultiplexer`` ("split") gives the named outputs. A diagram that reads
    ``estimates`` alone and can stack its sensors is faster with the core itself
    (:func:`AddLoadSideEstimatorCore`, as the replays of
    :mod:`drake_jointest.station.estimation_diagram`): the split's port caches are
    invalidated at every tick even when nothing reads them, and the nesting and the stacking
    cost too, 1.0 µs a tick together (measured, 10.35 → 9.36 µs a tick in a replay).
    """

    def __init__(self, *, config: EstimatorConfig, time_step: float, prefilter: bool = True):
        super().__init__()
        builder = DiagramBuilder()
        core = builder.AddNamedSystem("core", LoadSideEstimatorCore(
            config=config, time_step=time_step, prefilter=prefilter))
        sizes = [s.stop - s.start for s in core.output_slices.values()]
        split = builder.AddNamedSystem("split", Demultiplexer(sizes))
        builder.Connect(core.get_output_port(), split.get_input_port())
        stack = builder.AddNamedSystem("stack", Multiplexer(list(core.input_sizes.values())))
        builder.Connect(stack.get_output_port(), core.get_input_port())
        for i, name in enumerate(core.input_sizes):
            builder.ExportInput(stack.get_input_port(i), name)
        builder.ExportOutput(core.get_output_port(), "estimates")
        for i, name in enumerate(core.output_slices):
            builder.ExportOutput(split.get_output_port(i), name)
        builder.BuildInto(self)
        self.core = core
        self.config = config
        self.time_step = float(time_step)
        #: Output name → its port (every output of :data:`OUTPUTS`).
        self.ports: dict[str, OutputPort] = {name: self.GetOutputPort(name)
                                             for name in core.output_slices}
        #: Output name → slice of the ``estimates`` vector.
        self.output_slices = dict(core.output_slices)
        #: Per output: sample periods from a sensor sample to its estimate (1 for all).
        self.latency_ticks = dict(core.latency_ticks)

    @property
    def num_joints(self) -> int:
        return self.core.num_joints

    def required_ports(self) -> list[str]:
        """The sensor-bus input port names."""
        return [self.get_input_port(i).get_name() for i in range(self.num_input_ports())]

    def warm_start(self, root_context: Context,
                   sample: Optional[Mapping[str, np.ndarray]] = None) -> None:
        """:meth:`LoadSideEstimatorCore.warm_start` in ``root_context`` (default ``sample``:
        what the connected input ports read there, after ``Simulator.Initialize``)."""
        self.core.warm_start(self.core.GetMyMutableContextFromRoot(root_context), sample)

    def run_time(self, num_samples: int) -> float:
        """:meth:`LoadSideEstimatorCore.run_time`."""
        return self.core.run_time(num_samples)

    def outputs_for_samples(self, log: VectorLog, *, num_samples: int,
                            names: Optional[Sequence[str]] = None) -> dict[str, np.ndarray]:
        """:meth:`LoadSideEstimatorCore.outputs_for_samples` of a sink on ``estimates``."""
        return self.core.outputs_for_samples(log, num_samples=num_samples, names=names)


def required_sensor_ports(config: EstimatorConfig, ports: Mapping[str, OutputPort]
                          ) -> list[str]:
    """The sensor-bus names the estimator of ``config`` reads (:func:`estimator_input_ports`),
    ConfigError naming those that ``ports`` (a source's sensor ports by name) lacks."""
    required = estimator_input_ports(config)
    missing = [p for p in required if p not in ports]
    if missing:
        raise ConfigError(f"the estimator needs sensor ports {missing}; the source has "
                          f"{sorted(ports)}")
    return required


def AddLoadSideEstimator(builder: DiagramBuilder, *, config: EstimatorConfig, time_step: float,
                         sensor_ports: Mapping[str, OutputPort], prefilter: bool = True,
                         name: str = "estimator") -> LoadSideEstimator:
    """Adds the causal load-side estimator named ``name``, reading ``sensor_ports``
    (sensor-bus names), and returns it.

    ``prefilter`` False skips the online low-pass (used for the offline path, which filters
    with a zero-phase filter instead). Raises ConfigError naming a missing sensor port.
    """
    _require_config(config)
    config.validate("estimator")
    require_positive("estimator.time_step", time_step)
    required = required_sensor_ports(config, sensor_ports)
    # Built and checked before it is added: a refusal leaves the builder as it was.
    estimator = LoadSideEstimator(config=config, time_step=time_step, prefilter=prefilter)
    for port_name in required:
        size, want = sensor_ports[port_name].size(), estimator.GetInputPort(port_name).size()
        if size != want:
            raise ConfigError(f"sensor port {port_name!r} has {size} values; the estimator "
                              f"reads {want}")
    builder.AddNamedSystem(name, estimator)
    for port_name in required:
        builder.Connect(sensor_ports[port_name], estimator.GetInputPort(port_name))
    return estimator


def _require_config(config) -> None:
    """TypeError unless ``config`` is an EstimatorConfig (``configure_for_log`` returns
    (config, notes))."""
    if not isinstance(config, EstimatorConfig):
        raise TypeError(f"config must be an EstimatorConfig, got {type(config).__name__}"
                        + (" (configure_for_log returns (config, notes))"
                           if isinstance(config, tuple) else ""))


def AddLoadSideEstimatorCore(builder: DiagramBuilder, *, config: EstimatorConfig,
                             time_step: float, sensors: OutputPort, prefilter: bool = True,
                             name: str = "estimator") -> LoadSideEstimatorCore:
    """Adds the fused estimator :class:`LoadSideEstimatorCore` named ``name``, reading the
    stacked sensor vector ``sensors`` ([motor_position, motor_torque, ee_accel(,
    motor_acceleration_desired)], :func:`estimator_input_ports`' order, e.g. a LogPlayback's
    ``stacked`` port), and returns it. Raises ConfigError when the port's size is not the
    stacked sample's."""
    _require_config(config)
    core = LoadSideEstimatorCore(config=config, time_step=time_step, prefilter=prefilter)
    width = core.get_input_port().size()
    if sensors.size() != width:
        raise ConfigError(f"the estimator's stacked sensors input {dict(core.input_sizes)} has "
                          f"{width} values; the port {sensors.get_name()!r} has {sensors.size()}")
    builder.AddNamedSystem(name, core)
    builder.Connect(sensors, core.get_input_port())
    return core
