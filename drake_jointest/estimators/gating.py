"""Input defences of the IDK: a chi-square innovation gate on the accelerometer
constraint and saturation detection. The compiled kernels run inside the IDK step
(:func:`drake_jointest.estimators.idk.idk_stage_step`) and the fused estimator; the Python
wrappers are for arrays and tests.

Innovation. The gate tests what a sample adds to the estimate before it:

    ν_k = b_k − A_k q̂̈_{k−1}                      (constraint of eq. 14 at the last estimate)

and not the constraint residual r = b − A Δq̂ of the prior of eq. (13). Measured on the clean
square path (default scenario, 5.5 s, no prefilter), r has a *mean* of (75, −40, −73) m/s²
and a standard deviation of 24-34 m/s² per axis: Δq̂ = (q̂̇°_l,k − q̂̇_l,k−1)/Δt carries the
drift between the rough velocity and the integral of eq. (12) in the directions the
constraint overwrites (Δq̂ itself is 62 rad/s² RMS off the true q̈_l, q̂̈_l 3.1 rad/s²). A 10 σ
spike (1.55 m/s² per axis) moves d² of r by less than its sample-to-sample scatter. ν instead
is the change of the constraint over one sample: for a consistent sample ν ≈ n_k − n_{k−1} +
(motion in one sample), n the sensor noise, so per axis σ_ν² = 2 σ_a² + σ_m².

Defaults (:class:`ConstraintGateConfig`), from the ADIS16400-class sensor of
``SensorsConfig`` (0.5 mg/√Hz at 1 kHz: σ_a = noise_density·√rate = 0.155 m/s²) and the
clean square path without prefilter (the ``ideal`` scenario, from t = 0.6 s): ν has per-axis
standard deviations (0.221, 0.320, 0.248) m/s² against the noise floor √2 σ_a = 0.219 m/s², so
the model mismatch (vibration and motion within one sample) is σ_m = √(0.320² − 0.219²) =
0.233 m/s² on the worst axis and σ = √(2 σ_a² + σ_m²) = 0.32 m/s². ν is heavier-tailed than
Gaussian (its large values come with the motion), so the threshold is the chi-square(3)
99.99 % point, 21.11, not the 99.9 % one. Measured on that run: the gate rejects 0.44 % of the clean unfiltered samples and every 10 σ_a
spike (d² ≥ 53); behind the 100 Hz prefilter of the online estimator it rejects nothing, clean
or spiky (the filter spreads a spike below the clean scatter of ν; it is the online path's
defence, the spikes then move a_estimate by 0.04 rad/s² RMS).

Rejected sample: its reading is replaced by its prediction, b := A q̂̈_{k−1}, and eq. (15) is
solved as usual: the constrained directions keep the last estimate, the free ones follow the
prior Δq̂ as on every sample; eq. (12) integrates the result. Measured alternatives on the
unfiltered path (q̈_l error of the clean IDK 3.11 rad/s² RMS): holding q̂̈ (all directions)
raised the clean-run error to 3.19 rad/s² through the 0.44 % false rejections; the prior Δq̂
of eq. (13) is 62 rad/s² off. With the prediction the clean run is unchanged (3.1131 against
3.1126 rad/s²) and the spikes' effect on q̂̈ at the spiked samples drops from 1.39 to
0.20 rad/s² RMS. Escape from lock-out: after ``max_consecutive_rejections`` (M) rejections in a
row the next sample is accepted whatever its d², and the count starts again; a real, sustained
change then gets through after M samples, an isolated spike does not. The first sample, and
the first after a missing one (the last estimate is stale), are accepted unconditionally.

Saturation: an axis within one LSB of ±full scale is pinned (the true value is at or beyond
the rail) and flagged. Treating the sample as missing was measured to be worse than using it
(2 g range on the square path, 176 clipped samples): holding the IDK gave q̈_l errors of
9.1 rad/s² RMS against 0.52 with the clipped readings (prefiltered path), replacing the
reading by its prediction 0.58, the prefilter holding the pinned channels 0.58. So the pinned
axis is used as what it is, a bound: the IDK (on raw readings) takes the prediction for that
axis when it lies beyond the rail, else the rail reading; a prefiltered path passes the
clipped reading on, flagged. A non-finite reading is missing (the stage holds).
"""

import dataclasses as dc
import math

import numpy as np

from drake_jointest.jit import kernel
from drake_jointest.sensors.config import G0
from drake_jointest.validation import ConfigError, require_nonnegative, require_positive

#: ADIS16400 accelerometer resolution (3.33 mg/LSB): the default saturation tolerance.
ADIS16400_ACCEL_LSB = 3.33e-3 * G0
#: ADIS16400-class full scale (±18 g, ``AccelerometerConfig.range``).
ADIS16400_ACCEL_FULL_SCALE = 18.0 * G0
#: chi-square(3) upper 0.01 % point (scipy.stats.chi2(3).isf(1e-4)).
CHI2_3_9999 = 21.1075


@dc.dataclass
class ConstraintGateConfig:
    """Chi-square gate on the accelerometer constraint innovation ν = b − A q̂̈_{k−1}
    (module doc): d² = ‖ν‖²/σ² ~ chi-square(3) for a consistent sample; d² > ``threshold``
    rejects it (q̂̈ held, flag ``gated``)."""

    #: chi-square(3) threshold; 0 = gate off. 21.11 = 0.01 % false rejections of a Gaussian ν
    #: (16.27 = 0.1 %).
    threshold: float = CHI2_3_9999
    #: σ per axis [m/s²]: √(2 σ_a² + σ_m²), sensor noise and one-sample model mismatch.
    sigma: float = 0.32
    #: M: consecutive rejections after which a sample is accepted.
    max_consecutive_rejections: int = 3

    def validate(self, prefix: str = "gate") -> None:
        p = f"{prefix}." if prefix else ""
        require_nonnegative(f"{p}threshold", self.threshold)
        require_positive(f"{p}sigma", self.sigma)
        m = self.max_consecutive_rejections
        if not (isinstance(m, int) and m >= 1):
            raise ConfigError(f"{p}max_consecutive_rejections must be an integer >= 1, "
                              f"got {m!r}")

    def kernel_parameters(self) -> tuple[float, float, float]:
        """(threshold, 1/σ², M) for :func:`gate_step`."""
        return (float(self.threshold), 1.0 / (self.sigma * self.sigma),
                float(self.max_consecutive_rejections))


@kernel
def gate_step(nu, count, threshold, inv_sigma2, max_rejections):
    """One gate decision on the innovation ``nu`` (3,) in place on ``count`` (1): the
    consecutive rejections before this sample, then after it. Returns (accept, d²)."""
    d2 = (nu[0] * nu[0] + nu[1] * nu[1] + nu[2] * nu[2]) * inv_sigma2
    if threshold <= 0.0 or d2 <= threshold or count[0] >= max_rejections:
        count[0] = 0.0
        return True, d2
    count[0] += 1.0
    return False, d2


@kernel
def at_rail(f, limit):
    """True when an axis of the reading ``f`` (3,) is at or beyond ``limit`` = full scale −
    one LSB in magnitude; ``limit`` <= 0 turns the test off. NaN entries are not at the rail."""
    if limit <= 0.0:
        return False
    for i in range(f.shape[0]):
        if abs(f[i]) >= limit:
            return True
    return False


@kernel
def finite(x):
    """True when every entry of ``x`` is finite (a loop, where ``np.isfinite(x).all()`` would
    allocate a temporary array on every tick of the stages that test their inputs)."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


def rail_limit(full_scale: float, lsb: float) -> float:
    """The |reading| from which a sample counts as saturated (0 = detection off)."""
    return float(full_scale - lsb) if full_scale > 0.0 else 0.0


def gate_constraint(r: np.ndarray, rejections: int, config: ConstraintGateConfig
                    ) -> tuple[bool, float, int]:
    """One gate decision: (accept, d², consecutive rejections after this sample), for the
    innovation ``r`` (3,) and ``rejections`` the count before it (the kernel of the IDK)."""
    count = np.array([float(rejections)])
    accept, d2 = gate_step(np.asarray(r, dtype=float), count, *config.kernel_parameters())
    return bool(accept), float(d2), int(count[0])


def saturated_samples(accel: np.ndarray, *, full_scale: float,
                      lsb: float = ADIS16400_ACCEL_LSB) -> np.ndarray:
    """(T,) bool: samples with any axis at ±``full_scale`` within one ``lsb`` (pinned at the
    range, so the true value is unknown). ``accel`` (T, 3) or (3,); NaN rows are not flagged."""
    require_positive("full_scale", full_scale)
    require_nonnegative("lsb", lsb)
    a = np.atleast_2d(np.asarray(accel, dtype=float))
    with np.errstate(invalid="ignore"):
        return (np.abs(a) >= full_scale - lsb).any(axis=1)


def mask_saturated(accel: np.ndarray, *, full_scale: float, lsb: float = ADIS16400_ACCEL_LSB
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(copy of ``accel`` with saturated samples set to NaN = missing, the (T,) mask)."""
    mask = saturated_samples(accel, full_scale=full_scale, lsb=lsb)
    out = np.array(accel, dtype=float, ndmin=2)
    out[mask] = np.nan
    return out, mask
