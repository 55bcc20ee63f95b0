"""Self-calibration of the accelerometer and the joint stiffness from an ordinary log.

What is estimated (issue #15 part 1), from the static start and the motion of one log: the
log's ``motor_position`` and ``ee_accel`` channels and the nominal rigid model are all it
reads (tests/test_calibration.py and tests/test_truth_isolation.py check that nothing else
reaches it):

    θ = [rpy_FS (3), p_FS (3), b (3), s − 1 (3), d (1), κ (n), λ (n)]

the accelerometer mount (rotation R_FS and lever arm p_FS in the mount frame F), its bias b and
per-axis scale s, its delay d behind the encoders, and per joint K_J = K̂_J e^κ, D_J = D̂_J e^λ.
The measurement model is eq. (16) in the mount frame (:mod:`.motion`),

    f_S(t − d) = diag(s) R_SF f_F(q_l(t); p_FS) + b,

along the load-side trajectory of eq. (3), q_l = N⁻¹q_m − δ: the rough estimator of the
nominal model gives δ̂ (the drive's torque through (D̂_J s + K̂_J)⁻¹); the model's deflection
with the fitted K_J, D_J is δ = e^−κ (δ_s / (1 + τ s)) with δ_s = δ̂ + τ̂ δ̂̇ and τ = D_J / K_J, linearised in Δτ = τ − τ̂:
δ ≈ e^−κ (δ̂ − Δτ δ̂̇). K_J scales the sag under the gravity and inertial torques (it turns
the link, and the gravity direction the sensor sees, and it moves the point); D_J the phase
of the deflection (where the log excites it).

Stages (each one's output is the next one's start):

1. rest: the static start (:func:`.stages.static_window`); the measured gravity direction
   against the predicted one. At one rest posture the bias and two rotation angles are not
   separable (3 equations, 5 unknowns); reported, not fitted.
2. delay: cross-correlation of the measured and predicted dynamic specific force, sub-sample
   (:func:`.stages.fractional_delay`).
3. rotation and bias: Wahba/Kabsch on the whole run, bias from the means
   (:func:`.stages.wahba_rotation`).
4. joint refine: nonlinear least squares (``scipy.optimize.least_squares``, finite-difference
   Jacobian) of every parameter, with a weak Gaussian prior per parameter (the data-sheet and
   integration tolerances, :class:`CalibrationConfig`): a parameter the log does not excite
   stays at its nominal value instead of taking an arbitrary one.
5. ringing: K_J (and a bound on D_J) from the frequencies and decay of the vibration at the
   stops (:mod:`.ringing`), combined with stage 4's K_J where both identify it and agree
   (:func:`_combine_with_ringing`).

What stage 4's K_J is: the secant of the reducer's curve under the path's torques (the fit
scales the rough deflection δ̂, which passes through zero at zero torque). A reducer that is
softer at low torque (soft zone, lost motion, hysteresis) gives a secant below its stiff
rate when the joint's torque crosses zero, and the estimators' linear drive model is best
served by that secant (measured on the realistic simulated log in README.md's calibration
section).

Soft zone (``CalibrationConfig.fit_soft_zone``, off by default): the deflection is instead
the reducer compliance δ(τ) = τ/K_J + c tanh(τ/T_t) of :func:`..rough.reducer_deflection`
applied to the rough spring torque K̂_J (δ̂ − Δτ δ̂̇) at every sample, then low-passed (θ gains
c per joint, and log T_t with ``fit_soft_torque``; else T_t stays at its prior median
``soft_transition_rad`` K̂_J). K_J is then the stiff rate, flagged unless the torques exceed
``soft_excitation`` T_t on ``soft_min_fraction`` of the samples (a joint that stays in its soft
zone shows only its low-torque stiffness, reported). The ringing is not combined then (it is
the local slope at the stops' static torque). Measured on the realistic default log:
K_J / truth J1 1.13 ± 0.14, J2 0.81 ± 0.20 (flagged: 2 % of the samples beyond 3 T_t), J3
1.55 ± 0.24 (not identified): within 2 errors of the truth, where the secant of J2 is 4
away, but J2 and J3 miss 15 %, and the calibrated estimators lose accuracy with it (Table I:
KKF-Offline-Cal 0.427 against 0.358 mm), hence opt-in. The true deflection shows why: its
loops (Dahl hysteresis ±H and lag) are as wide as the soft zone's offset, and a regression of
it on the rough torque with the tanh model alone also misses K_J (J2 1.22×, J3 1.38×).

Both sides are low-passed by the same zero-phase filter (the model is linear in the filtered
per-sample terms, so the filter commutes with it: :meth:`.motion.MountFrameMotion.filtered`)
at 5 Hz by default: above it the rough estimate's acceleration is dominated by the torque
noise of eq. (3) (measured: the residual grows from 0.02-0.04 to 0.1-0.4 m/s² at 10-40 Hz
and the stiffness fit is biased by the errors in its regressors), so the ringing at the stops
enters through stage 5 only; what identifies K_J in stage 4 is the deflection under the
path's torques in the short motion segments. They are compared on ``oversampling`` samples per interval of the filter's
Nyquist rate, each weighted as 1/oversampling of an independent residual (samples one
Nyquist interval apart are nearly uncorrelated); σ is the RMS residual per axis (model errors
included). Standard errors: the diagonal of (JᵀJ)⁻¹ (J of the weighted residuals and priors,
i.e. σ² (J_dᵀJ_d)⁻¹ with the prior's information added). A parameter is
flagged identifiable when the log shrinks its prior standard deviation by at least
``CalibrationConfig.identifiable_ratio``; the condition number and singular values of the
column-normalised data Jacobian are reported beside.

Known aliases (no log of this kind separates them): the reading determines K R_SF (K the
sensitivity matrix) only on the directions the path excites. On the square path the sensor's
specific force varies in its x-y plane only, so the cross-axis terms of K that map x, y into
z are indistinguishable from roll and pitch (they are absorbed by R_FS: the rotation that
maps the excited plane right, which is what the estimator needs), the antisymmetric x-y
cross-axis part is a yaw, and the z scale and the lever arm are not identified (flags). At
one rest posture the bias and two rotation angles are not separable. The reading's raw
values are fitted: a correction in the starting config (``idk.accel_bias`` ...) is not used.
"""

import dataclasses as dc
from typing import Callable, Optional

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares

from drake_jointest.estimators.calibration.motion import (
    MountFrameMotion,
    mount_frame_motion,
)
from drake_jointest.estimators.calibration.ringing import ringing_estimate
from drake_jointest.estimators.calibration.stages import (
    fractional_delay,
    static_window,
    wahba_rotation,
)
from drake_jointest.estimators.idk import SensorMount
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.estimators.prefilter import zero_phase_lowpass
from drake_jointest.estimators.rough import reducer_deflection
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import (
    ConfigError,
    DataError,
    require_nonnegative,
    require_positive,
)


@dc.dataclass
class CalibrationConfig:
    """Settings of :func:`calibrate_log`. The prior standard deviations are about twice the
    tolerances of docs/error_models_sensors.md and docs/error_models_plant.md (what is known
    before any data: a weak prior)."""

    #: Zero-phase low-pass applied to both sides of the fit [Hz]. Above a few Hz the rough
    #: estimate's acceleration (the double derivative of eq. 3 with the noisy torque) is no
    #: longer a prediction of the link's (measured on the realistic log: at 10-40 Hz the fit's
    #: residual grows 3-50x and the stiffness fit is biased by the errors in the regressors).
    filter_cutoff_hz: float = 5.0
    filter_order: int = 2
    #: Band of the trajectory whose angular rates enter eq. (16)'s products before the
    #: low-pass [Hz] (the rough estimate's own noise is cut above it).
    trajectory_cutoff_hz: float = 50.0
    #: Samples dropped at each end [s] (filter edges).
    edge_s: float = 0.1
    #: Fit samples per interval of the filter's Nyquist rate; each counts 1/oversampling of
    #: an independent residual. At 1 (one sample per 0.1 s at 5 Hz) the 0.2 s motion segments
    #: of the square path, where all the information is, got two samples each (measured:
    #: K_J of J2, J3 were then not identified; at 4 and 10 the same values, 4 is 4x faster).
    oversampling: int = 4
    #: Range of the delay search [s].
    max_delay_s: float = 0.02
    prior_rotation_rad: float = 0.035
    prior_lever_arm_m: float = 0.005
    prior_bias_m_s2: float = 0.06
    prior_scale: float = 0.02
    prior_delay_s: float = 0.005
    #: K_J and D_J: a start off by 2x (the -Unc config of §V-E) must lie within the prior.
    prior_log_stiffness: float = 0.7
    prior_log_damping: float = 1.0
    #: Identifiable: posterior std below this fraction of the prior std.
    identifiable_ratio: float = 0.3
    #: A calibrated value replaces the starting one in the estimator config only where it
    #: differs from it by more than this many standard errors (the log contradicts the start;
    #: otherwise the start is at least as good a guess and is kept).
    significance: float = 2.0
    #: Fit K_J and D_J (else only the accelerometer).
    fit_drives: bool = True
    #: Also estimate K_J and D_J from the ringing at the stops (:mod:`.ringing`) and combine
    #: K_J with the fit's where both identify it and agree within ``significance`` combined
    #: standard errors.
    use_ringing: bool = True
    #: A ringing pole counts when its amplitude is this many times the window's noise.
    ringing_snr: float = 3.0
    #: Fit the reducer's soft zone per joint (:func:`..rough.reducer_deflection`: δ(τ) =
    #: τ/K_J + c tanh(τ/T_t)) with K_J its stiff rate, instead of a secant through zero.
    fit_soft_zone: bool = False
    #: Prior std of c [rad] (mean 0): about twice the catalogue's lost motion plus soft zone
    #: (b + δ_t (1 − r) ≤ 0.5' + 0.7·1' ≈ 3.5e-4 rad, docs/error_models_plant.md).
    prior_soft_offset_rad: float = 7e-4
    #: Prior median of T_t as a deflection T_t / K̂_J [rad] (r δ_t: 0.3-0.7 × 0.5-1 arcmin) and
    #: the prior std of log T_t.
    soft_transition_rad: float = 1.2e-4
    prior_log_soft_torque: float = 1.0
    #: Also fit T_t (else it stays at its prior median). Measured on the realistic log: the
    #: path's torques do not separate T_t from c and K_J (J2's K_J std 0.25 with it free,
    #: unidentified; 0.12 with it held).
    fit_soft_torque: bool = False
    #: The log sees a joint's stiff rate when its rough torque exceeds ``soft_excitation``
    #: T_t on at least ``soft_min_fraction`` of the fit samples; otherwise it sees only its
    #: low-torque stiffness (reported; K_J flagged not identifiable).
    soft_excitation: float = 3.0
    soft_min_fraction: float = 0.05

    def validate(self, prefix: str = "calibration") -> None:
        p = f"{prefix}." if prefix else ""
        for f in dc.fields(self):
            value = getattr(self, f.name)
            if f.name in ("fit_drives", "use_ringing", "fit_soft_zone", "fit_soft_torque"):
                continue
            if f.name == "oversampling":
                if not (isinstance(value, int) and value >= 1):
                    raise ConfigError(f"{p}oversampling must be an integer >= 1, got {value!r}")
            elif f.name == "filter_order":
                if not (isinstance(value, int) and 1 <= value <= 8):
                    raise ConfigError(f"{p}filter_order must be an integer in 1..8, got "
                                      f"{value!r}")
            elif f.name == "edge_s":
                require_nonnegative(f"{p}{f.name}", value)
            else:
                require_positive(f"{p}{f.name}", value)
        if self.identifiable_ratio >= 1.0:
            raise ConfigError(f"{p}identifiable_ratio must be < 1, got "
                              f"{self.identifiable_ratio!r}")
        if self.soft_min_fraction >= 1.0:
            raise ConfigError(f"{p}soft_min_fraction must be < 1, got "
                              f"{self.soft_min_fraction!r}")


#: Parameter blocks of θ in order: (name, size or "n" for one per joint).
_BLOCKS = (("rpy", 3), ("xyz", 3), ("bias", 3), ("scale", 3), ("delay", 1), ("kappa", "n"),
           ("lambda", "n"), ("soft_c", "n"), ("soft_logT", "n"))


def _slices(n: int) -> dict[str, slice]:
    out, i = {}, 0
    for name, size in _BLOCKS:
        size = n if size == "n" else size
        out[name] = slice(i, i + size)
        i += size
    return out


@dc.dataclass
class CalibrationData:
    """What the fit compares, on the fit samples ``rows`` (after filtering)."""

    t: np.ndarray                  # (T,) log time
    measured: np.ndarray           # (T, 3) filtered ee_accel
    motion: MountFrameMotion       # at the rows, nominal trajectory
    motion_all: MountFrameMotion   # at every sample
    deflection: np.ndarray         # (4, R, n) δ̂ and its first three derivatives at the rows
    deflection_all: np.ndarray     # (4, T, n) at every sample
    rows: np.ndarray               # fit sample indices
    static_samples: int
    spline: Optional[CubicSpline] = None   # through ``measured`` (made by measured_at)
    #: The deflection is the soft-zone model's (``CalibrationConfig.fit_soft_zone``); else
    #: the scaled rough deflection (module doc).
    soft_zone: bool = False
    #: For the soft-zone model (:func:`predict`): δ̂ and δ̂̇ at every sample before the fit's
    #: low-pass (at ``trajectory_cutoff_hz``) (2, T, n), the nominal K̂_J (n), the median T_t
    #: of the prior (n), the fit's low-pass (a function of a (T, n) array) and the period.
    wide_deflection: Optional[np.ndarray] = None
    stiffness0: Optional[np.ndarray] = None
    soft_torque0: Optional[np.ndarray] = None
    lowpass: Optional[Callable[[np.ndarray], np.ndarray]] = None
    sample_period: float = 0.0


@dc.dataclass
class CalibrationResult:
    """The calibrated values, their standard errors and identifiability."""

    mount: SensorMount
    bias: np.ndarray
    scale: np.ndarray
    delay_s: float
    stiffness: np.ndarray
    damping: np.ndarray
    #: Per parameter block: standard errors and identifiable flags (arrays, like the values).
    std: dict[str, np.ndarray]
    identifiable: dict[str, np.ndarray]
    #: Per parameter block: the value differs from the starting one by more than
    #: ``CalibrationConfig.significance`` standard errors.
    differs_from_start: dict[str, np.ndarray]
    #: Residual RMS per axis [m/s²] before (nominal values, zero delay) and after.
    residual_rms_before: np.ndarray
    residual_rms_after: np.ndarray
    #: (T, 3) residual time series before and after at ``residual_t`` (every sample between
    #: the dropped edges; the RMS above are on the fit samples).
    residual_t: np.ndarray
    residuals_before: np.ndarray
    residuals_after: np.ndarray
    diagnostics: dict
    #: With ``CalibrationConfig.fit_soft_zone``, per joint: the soft zone's c [rad] and T_t
    #: [N m] (``std``/``identifiable`` blocks ``soft_c``, ``soft_torque``), whether the log's
    #: torques leave the soft zone (``soft_excitation``: else ``stiffness`` is the prior's and
    #: flagged) and the low-torque stiffness dτ/dδ at τ = 0, 1 / (1/K_J + c/T_t). None without.
    soft_offset: Optional[np.ndarray] = None
    soft_torque: Optional[np.ndarray] = None
    stiff_rate_excited: Optional[np.ndarray] = None
    low_torque_stiffness: Optional[np.ndarray] = None

    def as_json(self) -> dict:
        """``calibration.json``: one key per calibrated parameter (``accel_mount``,
        ``accel_bias_m_s2``, ``accel_scale``, ``accel_delay_s``, ``stiffness_nm_rad``,
        ``damping_nms_rad``), each with ``value``, ``std`` and ``identifiable`` (all entries;
        per axis beside); with the soft-zone fit, ``stiffness_nm_rad`` is the stiff rate and
        ``reducer_soft_zone`` holds c, T_t (value, std, identifiable), whether the log's
        torques leave the soft zone per joint, and the low-torque stiffness."""
        def entry(value, block, std=None, scalar=False):
            ident, moved = self.identifiable[block], self.differs_from_start[block]
            std = self.std[block] if std is None else std
            value, std = (np.atleast_1d(np.asarray(x, float)) for x in (value, std))
            conv = (lambda x: float(x[0])) if scalar else (lambda x: [float(v) for v in x])
            return {"value": conv(value), "std": conv(std),
                    "identifiable": bool(np.all(ident)),
                    "identifiable_per_axis": [bool(v) for v in ident],
                    "differs_from_start": [bool(v) for v in moved]}

        record = {
            "accel_mount": {"body": self.mount.body,
                            "xyz_m": entry(self.mount.xyz, "xyz"),
                            "rpy_rad": entry(self.mount.rpy, "rpy")},
            "accel_bias_m_s2": entry(self.bias, "bias"),
            "accel_scale": entry(self.scale, "scale"),
            "accel_delay_s": entry(self.delay_s, "delay", scalar=True),
            "stiffness_nm_rad": entry(self.stiffness, "kappa", std=self.std["stiffness"]),
            "damping_nms_rad": entry(self.damping, "lambda", std=self.std["damping"]),
            "residual_rms_m_s2": {"before": self.residual_rms_before.tolist(),
                                  "after": self.residual_rms_after.tolist()},
            "diagnostics": self.diagnostics,
        }
        if self.soft_offset is not None:
            record["reducer_soft_zone"] = {
                "offset_rad": entry(self.soft_offset, "soft_c"),
                "transition_torque_nm": entry(self.soft_torque, "soft_logT",
                                              std=self.std["soft_torque"]),
                "stiff_rate_excited": [bool(v) for v in self.stiff_rate_excited],
                "low_torque_stiffness_nm_rad": [float(v) for v in self.low_torque_stiffness]}
        return record


def _zero_phase(x: np.ndarray, config: CalibrationConfig, rate: float) -> np.ndarray:
    return zero_phase_lowpass(x, cutoff_hz=config.filter_cutoff_hz, sample_rate_hz=rate,
                              order=config.filter_order)


def calibration_data(log: Log, estimator: EstimatorConfig, *, q_rough: np.ndarray,
                     config: CalibrationConfig) -> CalibrationData:
    """The filtered measured specific force and the nominal trajectory's mount-frame motion
    and deflection (``q_rough``: the rough estimate of eq. 3 with the nominal drives)."""
    h = float(log.sample_period)
    rate = 1.0 / h
    T = log.t.shape[0]
    N = np.asarray(estimator.nominal_drives().gear_ratio, float)
    q_motor_link = log.channel("motor_position") / N
    if not (np.isfinite(q_rough).all() and np.isfinite(q_motor_link).all()
            and np.isfinite(log.channel("ee_accel")).all()):
        raise DataError("calibration needs a log without missing samples in motor_position, "
                        "motor_torque and ee_accel")
    # The trajectory's terms of eq. (16) at a wide band (its angular-rate products), then each
    # term low-passed like the reading (MountFrameMotion.filtered).
    q_wide = zero_phase_lowpass(q_rough, cutoff_hz=config.trajectory_cutoff_hz,
                                sample_rate_hz=rate, order=config.filter_order)
    v_wide = np.gradient(q_wide, h, axis=0)
    q0 = _zero_phase(q_rough, config, rate)
    d = [_zero_phase(q_motor_link, config, rate) - q0]
    soft_zone = config.fit_drives and config.fit_soft_zone
    wide_deflection = None
    if soft_zone:  # δ̂ at the wide band, for the soft zone's nonlinear map before the filter
        d_wide = zero_phase_lowpass(q_motor_link, cutoff_hz=config.trajectory_cutoff_hz,
                                    sample_rate_hz=rate, order=config.filter_order) - q_wide
        wide_deflection = np.stack([d_wide, np.gradient(d_wide, h, axis=0)])
    K0 = np.asarray(estimator.nominal_drives().joint_stiffness, float)
    for _ in range(3):
        d.append(np.gradient(d[-1], h, axis=0))
    edge = round(config.edge_s / h)
    nyquist = max(1, int(np.floor(rate / (2.0 * config.filter_cutoff_hz))))
    stride = max(1, nyquist // config.oversampling)
    rows = np.arange(edge, T - edge, stride)
    if rows.size < 50:
        raise DataError(f"the log is too short to calibrate: {T} samples")
    robot = MakeRigidRobot(estimator.model)
    motion = mount_frame_motion(robot=robot, frame=estimator.idk.accel.body, q=q_wide,
                                v=v_wide, vdot=np.gradient(v_wide, h, axis=0))
    motion_all = motion.filtered(lambda x: _zero_phase(x, config, rate))
    measured = _zero_phase(log.channel("ee_accel"), config, rate)
    static = static_window(motor_position=log.channel("motor_position"), gear_ratio=N)
    return CalibrationData(t=log.t - log.t[0], measured=measured, motion=motion_all.select(rows),
                           motion_all=motion_all, deflection=np.stack([x[rows] for x in d]),
                           deflection_all=np.stack(d), rows=rows, static_samples=static,
                           soft_zone=soft_zone, wide_deflection=wide_deflection,
                           stiffness0=K0, soft_torque0=K0 * config.soft_transition_rad,
                           lowpass=lambda x: _zero_phase(x, config, rate), sample_period=h)


def every_sample(data: CalibrationData) -> CalibrationData:
    """``data`` on every sample between the dropped edges (for figures: the fit itself uses
    the spaced rows)."""
    rows = np.arange(data.rows[0], data.rows[-1] + 1)
    return dc.replace(data, rows=rows, motion=data.motion_all.select(rows),
                      deflection=data.deflection_all[:, rows])


def predict(x: np.ndarray, data: CalibrationData, *, tau_nominal: np.ndarray) -> np.ndarray:
    """The model's reading f_S at the fit rows (R, 3) for parameters θ = ``x``."""
    n = data.deflection.shape[2]
    sl = _slices(n)
    motion = data.motion
    kappa, dtau_log = x[sl["kappa"]], x[sl["lambda"]] - x[sl["kappa"]]
    if data.soft_zone:
        motion = motion.perturbed(**_soft_zone_perturbation(x, data, tau_nominal=tau_nominal))
    elif np.any(kappa != 0.0) or np.any(dtau_log != 0.0):
        c = np.exp(-kappa)
        dtau = tau_nominal * np.expm1(dtau_log)           # τ − τ̂, τ = D_J / K_J
        D = data.deflection
        # δ(k) ≈ e^−κ (δ̂ − Δτ δ̂̇) and its rates; Δq = −(δ − δ̂) (module doc).
        dq, dv, da = (-(c * (D[k] - dtau * D[k + 1]) - D[k]) for k in range(3))
        motion = motion.perturbed(dq=dq, dv=dv, da=da)
    R_SF = RotationMatrix(RollPitchYaw(x[sl["rpy"]])).matrix().T
    f_F = motion.specific_force(x[sl["xyz"]])
    return (f_F @ R_SF.T) * (1.0 + x[sl["scale"]]) + x[sl["bias"]]


def soft_zone_torque(x: np.ndarray, data: CalibrationData, *, tau_nominal: np.ndarray
                     ) -> np.ndarray:
    """The spring torque (T, n) that the soft-zone model maps: K̂_J (δ̂ − Δτ δ̂̇) (the rough
    deflection of the nominal drive, with the lag of the fitted τ = D_J / K_J)."""
    sl = _slices(data.deflection.shape[2])
    dtau = tau_nominal * np.expm1(x[sl["lambda"]] - x[sl["kappa"]])
    W = data.wide_deflection
    return data.stiffness0 * (W[0] - dtau * W[1])


def soft_zone_parameters(x: np.ndarray, data: CalibrationData
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K_J, c, T_t) per joint for θ = ``x``."""
    sl = _slices(data.deflection.shape[2])
    return (data.stiffness0 * np.exp(x[sl["kappa"]]), x[sl["soft_c"]],
            data.soft_torque0 * np.exp(x[sl["soft_logT"]]))


def _soft_zone_perturbation(x: np.ndarray, data: CalibrationData, *,
                            tau_nominal: np.ndarray) -> dict:
    """Δq, Δq̇, Δq̈ at the rows for the soft-zone model: δ = δ(τ) of
    :func:`..rough.reducer_deflection` at every sample, then the fit's low-pass (a nonlinear
    map does not commute with the filter: it acts before it, like the reducer), less the
    filtered δ̂; Δq = −(δ − δ̂) (module doc)."""
    K, c, T = soft_zone_parameters(x, data)
    delta = reducer_deflection(soft_zone_torque(x, data, tau_nominal=tau_nominal),
                               stiffness=K, offset=c, transition_torque=T)
    m = [data.lowpass(delta)]
    for _ in range(2):
        m.append(np.gradient(m[-1], data.sample_period, axis=0))
    D = data.deflection
    dq, dv, da = (-(m[k][data.rows] - D[k]) for k in range(3))
    return {"dq": dq, "dv": dv, "da": da}


def measured_at(x: np.ndarray, data: CalibrationData) -> np.ndarray:
    """The filtered reading d later than each fit row (the reading lags by d)."""
    n = data.deflection.shape[2]
    d = float(x[_slices(n)["delay"]][0])
    if data.spline is None:  # one spline through the reading, evaluated at every delay tried
        data.spline = CubicSpline(data.t, data.measured, axis=0)
    t = data.t[data.rows]
    return data.spline(np.clip(t + d, data.t[0], data.t[-1]))


def calibrate_log(log: Log, estimator: EstimatorConfig, *, q_rough: np.ndarray,
                  config: Optional[CalibrationConfig] = None,
                  progress: Optional[Callable[[str], None]] = None) -> CalibrationResult:
    """Calibrates the accelerometer and the drives from ``log`` (module doc).

    ``estimator``: the nominal estimator configuration, completed for the log
    (``configure_for_log``: mount, drives, model). ``q_rough``: its rough estimate (eq. 3) on
    the log's samples (the causal stages run without the online prefilter)."""
    config = CalibrationConfig() if config is None else config
    config.validate()
    say = progress or (lambda message: None)
    mount0 = estimator.idk.accel
    drives0 = estimator.nominal_drives()
    K0 = np.asarray(drives0.joint_stiffness, float)
    D0 = np.asarray(drives0.joint_damping, float)
    tau0 = D0 / K0
    h = float(log.sample_period)
    data = calibration_data(log, estimator, q_rough=q_rough, config=config)
    n = K0.size
    sl = _slices(n)
    dim = sl["soft_logT"].stop
    x0 = np.zeros(dim)
    x0[sl["rpy"]] = mount0.rpy
    x0[sl["xyz"]] = mount0.xyz
    prior_std = np.empty(dim)
    for name, value in (("rpy", config.prior_rotation_rad), ("xyz", config.prior_lever_arm_m),
                        ("bias", config.prior_bias_m_s2), ("scale", config.prior_scale),
                        ("delay", config.prior_delay_s), ("kappa", config.prior_log_stiffness),
                        ("lambda", config.prior_log_damping),
                        ("soft_c", config.prior_soft_offset_rad),
                        ("soft_logT", config.prior_log_soft_torque)):
        prior_std[sl[name]] = value
    free = np.ones(dim, bool)
    if not config.fit_drives:
        free[sl["kappa"]] = free[sl["lambda"]] = False
    if not (config.fit_drives and config.fit_soft_zone):
        free[sl["soft_c"]] = False
    if not (config.fit_drives and config.fit_soft_zone and config.fit_soft_torque):
        free[sl["soft_logT"]] = False

    # Stage 1: rest. The gravity direction the reading shows against the predicted one.
    f_nominal = predict(x0, data, tau_nominal=tau0)
    rest_rows = data.rows < data.static_samples
    diagnostics = {"static_samples": int(data.static_samples),
                   "fit_samples": int(data.rows.size),
                   "filter_cutoff_hz": config.filter_cutoff_hz}
    if rest_rows.sum() >= 2:
        m_rest = data.measured[data.rows[rest_rows]].mean(axis=0)
        p_rest = f_nominal[rest_rows].mean(axis=0)
        cosang = m_rest @ p_rest / (np.linalg.norm(m_rest) * np.linalg.norm(p_rest))
        diagnostics["rest_gravity_angle_rad"] = float(np.arccos(np.clip(cosang, -1.0, 1.0)))
    say(f"rest: {data.static_samples} static samples; gravity direction off the nominal by "
        f"{np.degrees(diagnostics.get('rest_gravity_angle_rad', np.nan)):.2f} deg (with the "
        "bias: not separable at one posture)")

    # Stage 2: delay, from the dynamic part (means removed: bias and gravity drop out).
    max_lag = int(np.ceil(config.max_delay_s / h))
    measured_rows = data.measured[data.rows[0]:data.rows[-1] + 1]
    R_SF0 = RotationMatrix(RollPitchYaw(mount0.rpy)).matrix().T
    predicted_full = (data.motion_all.specific_force(mount0.xyz) @ R_SF0.T)[
        data.rows[0]:data.rows[-1] + 1]
    # Their time derivatives: a sharper correlation peak than the smooth low-passed signals;
    # a rotation error of a degree barely moves it.
    x0[sl["delay"]] = fractional_delay(reference=np.gradient(predicted_full, axis=0),
                                       delayed=np.gradient(measured_rows, axis=0),
                                       sample_period=h, max_lag=max_lag)
    say(f"delay (cross-correlation): {x0[sl['delay']][0] * 1e3:.3f} ms")

    # Stage 3: rotation and bias from the whole run (Wahba), at the delay of stage 2.
    f_F = data.motion.specific_force(mount0.xyz)
    R_SF, bias, sv = wahba_rotation(predicted_F=f_F, measured_S=measured_at(x0, data))
    x0[sl["rpy"]] = RollPitchYaw(RotationMatrix(R_SF.T)).vector()
    x0[sl["bias"]] = bias
    diagnostics["wahba_singular_values"] = sv.tolist()
    say(f"rotation (Wahba): rpy {np.degrees(x0[sl['rpy']]).round(3).tolist()} deg")

    # Stage 4: joint refine with the prior; σ per axis from a first pass.
    prior_mean = np.zeros(dim)
    prior_mean[sl["rpy"]] = mount0.rpy
    prior_mean[sl["xyz"]] = mount0.xyz

    def residuals(z, sigma):
        x = x0.copy()
        x[free] = z
        r = (measured_at(x, data) - predict(x, data, tau_nominal=tau0)) / (sigma * weight)
        return np.concatenate((r.ravel(), ((x - prior_mean) / prior_std)[free]))

    x_nominal = np.where(np.arange(dim) == sl["delay"].start, 0.0, prior_mean)
    before = measured_at(x_nominal, data) - predict(x_nominal, data, tau_nominal=tau0)
    sigma = np.full(3, 0.05)
    # Residuals of oversampled rows are correlated: each weighs as 1/oversampling of one.
    weight = np.sqrt(config.oversampling)
    z = x0[free]
    for _ in range(1):  # σ from a first pass, then the weighted fit
        fit = least_squares(residuals, z, args=(sigma,), x_scale=prior_std[free],
                            method="trf", jac="2-point")
        z = fit.x
        x = x0.copy()
        x[free] = z
        after = measured_at(x, data) - predict(x, data, tau_nominal=tau0)
        sigma = np.sqrt(np.mean(after ** 2, axis=0))
    fit = least_squares(residuals, z, args=(sigma,), x_scale=prior_std[free], method="trf",
                        jac="2-point")
    x = x0.copy()
    x[free] = fit.x
    after = measured_at(x, data) - predict(x, data, tau_nominal=tau0)
    J = fit.jac
    cov = np.linalg.inv(J.T @ J)
    std = np.zeros(dim)
    std[free] = np.sqrt(np.diag(cov))
    std[~free] = prior_std[~free]
    ident = std < config.identifiable_ratio * prior_std
    ident[~free] = False
    moved = np.abs(x - prior_mean) > config.significance * std
    moved[~free] = False
    # The data part of the Jacobian, columns in prior-std units: its conditioning.
    Jd = J[:-int(free.sum())] * prior_std[free]
    svd = np.linalg.svd(Jd / np.linalg.norm(Jd, axis=0), compute_uv=False)
    diagnostics.update({"sigma_m_s2": sigma.tolist(), "cost": float(fit.cost),
                        "nfev": int(fit.nfev), "status": int(fit.status),
                        "data_jacobian_singular_values": svd.tolist(),
                        "data_jacobian_condition": float(svd[0] / svd[-1])})
    say(f"joint refine: residual RMS {np.sqrt(np.mean(before ** 2, 0)).round(4).tolist()} -> "
        f"{sigma.round(4).tolist()} m/s^2 ({fit.nfev} evaluations)")

    dense = every_sample(data)
    dense_before = (measured_at(x_nominal, dense)
                    - predict(x_nominal, dense, tau_nominal=tau0))
    dense_after = measured_at(x, dense) - predict(x, dense, tau_nominal=tau0)
    if data.soft_zone:
        # The stiff rate is seen only where the torques leave the soft zone. The ringing is
        # not combined: it measures the local slope at the stops' static torque.
        _, c, T = soft_zone_parameters(x, data)
        tau = soft_zone_torque(x, data, tau_nominal=tau0)[data.rows]
        beyond = np.mean(np.abs(tau) > config.soft_excitation * T, axis=0)
        excited = beyond >= config.soft_min_fraction
        ident[sl["kappa"]] &= excited
        moved[sl["kappa"]] &= excited
        diagnostics["soft_zone_torque_fraction_beyond"] = beyond.tolist()
    elif config.fit_drives and config.use_ringing:
        _combine_with_ringing(log, estimator, x=x, std=std, ident=ident, moved=moved,
                              prior_mean=prior_mean, prior_std=prior_std, sl=sl, config=config,
                              diagnostics=diagnostics, say=say)
    K = K0 * np.exp(x[sl["kappa"]])
    D = D0 * np.exp(x[sl["lambda"]])
    mount = SensorMount(body=mount0.body, xyz=x[sl["xyz"]].tolist(),
                        rpy=x[sl["rpy"]].tolist())
    blocks = {name: std[s] for name, s in sl.items()}
    blocks["stiffness"] = K * std[sl["kappa"]]          # d K = K dκ
    blocks["damping"] = D * std[sl["lambda"]]
    soft = {}
    if data.soft_zone:
        blocks["soft_torque"] = T * std[sl["soft_logT"]]    # d T = T d log T
        soft = {"soft_offset": c.copy(), "soft_torque": T, "stiff_rate_excited": excited,
                "low_torque_stiffness": 1.0 / reducer_deflection(0.0, stiffness=K, offset=c,
                                                                 transition_torque=T,
                                                                 derivative=1)}
    return CalibrationResult(**soft,
        mount=mount, bias=x[sl["bias"]].copy(), scale=1.0 + x[sl["scale"]],
        delay_s=float(x[sl["delay"]][0]), stiffness=K, damping=D, std=blocks,
        identifiable={name: ident[s] for name, s in sl.items()},
        differs_from_start={name: moved[s] for name, s in sl.items()},
        residual_rms_before=np.sqrt(np.mean(before ** 2, axis=0)),
        residual_rms_after=np.sqrt(np.mean(after ** 2, axis=0)),
        residual_t=dense.t[dense.rows], residuals_before=dense_before,
        residuals_after=dense_after, diagnostics=diagnostics)


def _combine_with_ringing(log: Log, estimator: EstimatorConfig, *, x, std, ident, moved,
                          prior_mean, prior_std, sl, config: CalibrationConfig,
                          diagnostics: dict, say) -> None:
    """K_J from the ringing at the stops (:mod:`.ringing`), combined in place into the fit's
    κ (``x``, ``std``, ``ident``, ``moved``) joint by joint: inverse-variance where both
    identify it and agree within ``config.significance`` combined errors; the ringing's alone
    where only it identifies it; the fit's where they disagree (they then measure different
    stiffnesses of a nonlinear reducer: the ringing the rate at the ringing's small amplitude
    and static load, the fit the secant under the path's torques; reported). D_J is reported,
    never combined: the decay counts every loss (friction, gear hysteresis), of which D_J is
    one, so it bounds D_J from above."""
    drives = estimator.nominal_drives()
    K0 = np.asarray(drives.joint_stiffness, float)
    D0 = np.asarray(drives.joint_damping, float)
    ring = ringing_estimate(robot=MakeRigidRobot(estimator.model), t=log.t,
                            accel=log.channel("ee_accel"),
                            motor_position=log.channel("motor_position"),
                            gear_ratio=np.asarray(drives.gear_ratio, float), stiffness0=K0,
                            damping0=D0, prior_log_stiffness=config.prior_log_stiffness,
                            prior_log_damping=config.prior_log_damping,
                            min_amplitude_snr=config.ringing_snr,
                            # the fit's K_J where it identifies it (an unidentified one
                            # can be far off and turn a mode's shape: measured, J4 at 0.18x
                            # took J2's 20.5 Hz mode)
                            kappa_linearize=np.where(ident[sl["kappa"]], x[sl["kappa"]], 0.0))
    k = sl["kappa"]
    ka, sa, ia = x[k].copy(), std[k].copy(), ident[k].copy()
    kr, sr = ring.kappa, ring.kappa_std
    ir = sr < config.identifiable_ratio * config.prior_log_stiffness
    agree = np.abs(ka - kr) <= config.significance * np.hypot(sa, sr)
    both = ia & ir & agree
    w = np.where(both, sr ** 2 / (sa ** 2 + sr ** 2), 1.0)
    only_ring = ir & ~ia
    x[k] = np.where(only_ring, kr, w * ka + (1.0 - w) * kr)
    std[k] = np.where(both, sa * sr / np.hypot(sa, sr), np.where(only_ring, sr, sa))
    ident[k] = ia | ir
    moved[k] = ident[k] & (np.abs(x[k] - prior_mean[k]) > config.significance * std[k])
    source = np.where(both, "combined", np.where(only_ring, "ringing",
                      np.where(ia & ir, "fit (ringing disagrees)", "fit")))
    record = ring.as_json(stiffness0=K0, damping0=D0)
    record.update({"identifiable": ir.tolist(), "stiffness_fit_nm_rad": (K0 * np.exp(ka)).tolist(),
                   "stiffness_fit_std": (K0 * np.exp(ka) * sa).tolist(),
                   "stiffness_source": source.tolist()})
    diagnostics["ringing"] = record
    say("ringing at the stops: " + ", ".join(
        f"J{m['main_joint'] + 1} {m['observed_hz']:.1f} Hz "
        f"(nominal {m['nominal_hz']:.1f})" for m in ring.modes)
        + "; K_J sources " + ", ".join(source.tolist()))


def calibrated_config(config: EstimatorConfig, result: CalibrationResult) -> EstimatorConfig:
    """``config`` (the one the calibration started from) with every value the log identified
    and that differs significantly from the start (``CalibrationConfig.significance``): the
    mount, the reading's bias, scale and delay (``IdkConfig.accel_*``) and K_J, D_J per joint.
    Any other keeps the starting value: a value the log does not identify is only the prior,
    and one within its error of the start is no better a guess than the start."""
    ident = {k: result.identifiable[k] & result.differs_from_start[k]
             for k in result.identifiable}
    mount0 = config.idk.accel

    def pick(name, value, start):
        value, start = np.asarray(value, float), np.asarray(start, float)
        return np.where(ident[name], value, start).tolist()

    # A mount rotation is taken whole: mixing calibrated and nominal angles is no rotation
    # the data support.
    rpy = (list(result.mount.rpy) if result.identifiable["rpy"].all() and ident["rpy"].any()
           else list(mount0.rpy))
    mount = SensorMount(body=mount0.body, xyz=pick("xyz", result.mount.xyz, mount0.xyz), rpy=rpy)
    idk = dc.replace(config.idk, accel=mount,
                     accel_bias=pick("bias", result.bias, config.idk.accel_bias),
                     accel_scale=pick("scale", result.scale, config.idk.accel_scale),
                     accel_delay_s=float(result.delay_s if ident["delay"][0]
                                         else config.idk.accel_delay_s))
    drives = config.nominal_drives()
    drives = dc.replace(drives,
                        joint_stiffness=pick("kappa", result.stiffness, drives.joint_stiffness),
                        joint_damping=pick("lambda", result.damping, drives.joint_damping))
    out = dc.replace(config.with_drives(drives), idk=idk)
    # CalibrationConfig.fit_soft_zone: the soft zone where the log shows one (c > 0,
    # identified, significant) on a joint whose stiff rate it sees (c belongs to the K_J
    # fitted with it; K_J itself follows the rule above).
    use = (np.zeros(0, bool) if result.soft_offset is None else
           ident["soft_c"] & (result.soft_offset > 0.0) & result.identifiable["kappa"])
    if use.any():
        c0, T0 = config.rough.soft_zone(len(drives.joint_stiffness))
        out = dc.replace(out, rough=dc.replace(
            out.rough, soft_zone_offset_rad=np.where(use, result.soft_offset, c0).tolist(),
            soft_zone_torque_nm=np.where(use, result.soft_torque, T0).tolist()))
    return out
