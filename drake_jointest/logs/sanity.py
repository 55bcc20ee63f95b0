"""Unit sanity checks of a sensor log: refuse a log whose numbers cannot be what they claim.

The format's validation (:func:`~drake_jointest.logs.format.validate_log`) checks shapes,
timestamps and finiteness; these checks look at the *values* against physics and the nominal
model, so that a log in degrees instead of radians, in g instead of m/s², or scaled by 1e6 is
refused at load with the likely mistake, not after seconds of estimation with a meaningless
result (a 1e6-scaled log used to fail after 12 s with "Q[2] must be positive definite").

Each check returns one line naming the likely mistake, or nothing:

* ``accel_at_rest``: the median |f| of the end-effector accelerometer while the motors stand
  still is g (specific force at rest); a power of ten off means g or mg read as m/s² (or a
  scale applied twice), about 0.1 g or 9.81 g a unit declared the wrong way round, between
  0.3 g and 0.85 g an axis missing or duplicated.
* ``motor_limits``: q_m / N within the model's joint limits; degrees for radians (×57.3),
  joint-side angles declared motor-side twice (×N), counts per revolution wrong otherwise.
* ``motor_side``: joint-side angles declared motor-side (q_m too small by N, within every
  limit) are told by the accelerometer: the specific force the nominal rigid model predicts at
  the declared mount (``meta["accel_mount"]``) from the load-side angles q_m / N, against the
  one it predicts from q_m itself; both on a ~50 Hz block average (below the elastic modes,
  whose deflection the rigid model lacks). The log is refused when q_m explains the measured
  force with less than :data:`SIDE_RESIDUAL_RATIO` of the residual of q_m / N. Without an
  accelerometer, a declared mount or motion it cannot be told (a log at rest fits both).
* ``sample_rate``: the median rate against the declared ``meta["sample_rate_hz"]`` (a time
  column in ms declared as s is ×1000 off), and a rate below 10 Hz or above 1 MHz without one.
* ``clock``: a monotone clock is the format's rule; a counter that wraps is unwrapped by the
  importers (:func:`~drake_jointest.logs.units.unwrap_counter`), which name a jump back.
* ``motor_torque``: the peak |τ_m| against the drives' rated torques
  (``meta["rated_torque_nm"]``, else ``rated_torque`` of the declared nominal drives or of
  the model's drives.yaml, the values the sensor error model scales by): above 10× rated
  means mN·m read as N·m, a joint-side torque at the motor (×N) or a current without its
  torque constant.

:func:`check_log` raises one :class:`~drake_jointest.validation.DataError` listing every
failed check; ``--no-sanity-checks`` (commands) or ``sanity_checks=False`` skips them.
"""

from __future__ import annotations

import math
from typing import Callable, Optional, Sequence

import numpy as np

from drake_jointest.logs.format import Log
from drake_jointest.logs.units import STANDARD_GRAVITY
from drake_jointest.validation import DataError

#: A servo drive delivers about 3x its rated torque for a short time; 10x is no drive.
TORQUE_PEAK_FACTOR = 10.0
#: The peak of a sound log is below this multiple of rated (servo drives: about 3x).
TORQUE_SOUND_FACTOR = 3.0
#: |f| at rest within this fraction of g (bias and scale errors of an industrial MEMS sensor
#: are about 1 %; a few % of residual vibration).
ACCEL_REST_TOLERANCE = 0.15
#: A joint is at rest below this load-side speed [rad/s] (the estimators' noise floor).
REST_SPEED_RAD_S = 0.01
#: Margin outside the joint limits [rad] before a position is called impossible.
LIMIT_MARGIN_RAD = 0.1
#: Relative tolerance of the median rate against the declared one.
RATE_TOLERANCE = 0.02

#: ``motor_side``: q_m as load angles must explain the accelerometer this much better than
#: q_m / N (residual RMS ratio) before the log is called joint-side: a factor that neither
#: noise nor a mount error reaches when the declaration is right (the residual of the wrong
#: side is that of predicting no motion at all, or a motion N times too large).
SIDE_RESIDUAL_RATIO = 0.5
#: Block average of ``motor_side``: about this rate [Hz], at most this many blocks.
SIDE_BLOCK_RATE_HZ = 50.0
SIDE_MAX_BLOCKS = 3000

CHECKS = ("accel_at_rest", "motor_limits", "motor_side", "sample_rate", "motor_torque")


def _power_of_ten(ratio: float) -> Optional[int]:
    """k when ``ratio`` is within 20 % of 10**k (k != 0), else None."""
    if not (ratio > 0.0 and math.isfinite(ratio)):
        return None
    k = round(math.log10(ratio))
    return k if k != 0 and abs(ratio / 10.0**k - 1.0) < 0.2 else None


def _gear_ratio(log: Log) -> Optional[np.ndarray]:
    if "gear_ratio" in log.meta:
        return np.asarray(log.meta["gear_ratio"], dtype=float)
    drives = log.meta.get("nominal_drives")
    if isinstance(drives, dict) and "gear_ratio" in drives:
        return np.asarray(drives["gear_ratio"], dtype=float)
    model = log.meta.get("model")
    if not model:
        return None
    try:
        from drake_jointest.plant.drives import load_drive_parameters

        return np.asarray(load_drive_parameters(model).gear_ratio, dtype=float)
    except (FileNotFoundError, OSError, ValueError):
        return None


def _joint_limits(model: str) -> Optional[tuple[np.ndarray, np.ndarray]]:
    from drake_jointest.plant.rigid import MakeRigidRobot

    try:
        robot = MakeRigidRobot(model)
    except (FileNotFoundError, RuntimeError, ValueError):
        return None  # an unknown model is the estimator's refusal to make, not this check's
    lower = np.array([j.position_lower_limit() for j in robot.joints])
    upper = np.array([j.position_upper_limit() for j in robot.joints])
    return lower, upper


def rest_mask(log: Log) -> Optional[np.ndarray]:
    """Samples where every joint's load-side speed (from the motor encoders) is below
    :data:`REST_SPEED_RAD_S`; None without motor positions."""
    if "motor_position" not in log.channels:
        return None
    q_m = log.channels["motor_position"]
    N = _gear_ratio(log)
    scale = N if N is not None and N.size == q_m.shape[1] else np.ones(q_m.shape[1])
    with np.errstate(invalid="ignore"):
        speed = np.abs(np.gradient(q_m, log.t, axis=0)) / scale
        return np.all(speed < REST_SPEED_RAD_S, axis=1)


def check_accel_at_rest(log: Log) -> Optional[str]:
    if "ee_accel" not in log.channels:
        return None
    f = np.linalg.norm(log.channels["ee_accel"], axis=1)
    rest = rest_mask(log)
    at_rest = rest is not None and np.count_nonzero(rest & np.isfinite(f)) >= 10
    samples = f[rest & np.isfinite(f)] if at_rest else f[np.isfinite(f)]
    if samples.size == 0:
        return None
    ratio = float(np.median(samples)) / STANDARD_GRAVITY
    where = "at rest" if at_rest else "(no sample at rest: over the whole log)"
    tolerance = ACCEL_REST_TOLERANCE if at_rest else 0.5
    if abs(ratio - 1.0) <= tolerance:
        return None
    text = (f"ee_accel: median |f| {where} is {ratio * STANDARD_GRAVITY:.4g} m/s² = "
            f"{ratio:.3g} g, not 1 g")
    k = _power_of_ten(ratio)
    if abs(ratio * STANDARD_GRAVITY - 1.0) < 0.2:
        return text + ": the accelerometer logs g, declare unit: g"
    if abs(ratio * STANDARD_GRAVITY - 1e3) < 200.0:
        return text + ": the accelerometer logs mg, declare unit: mg"
    if abs(ratio - STANDARD_GRAVITY) < 2.0:
        return text + ": m/s² declared as g (×9.81 twice); declare unit: m/s^2"
    if k is not None:
        return text + f": scaled by ~1e{k} (a unit prefix or a scale applied twice)"
    if 0.3 < ratio < 1.0:
        return text + ": an axis missing or a column mapped twice (check the columns)"
    return text + ": wrong unit or scale"


def check_motor_limits(log: Log) -> Optional[str]:
    model = log.meta.get("model")
    if "motor_position" not in log.channels or not model:
        return None
    N = _gear_ratio(log)
    limits = _joint_limits(model)
    q_m = log.channels["motor_position"]
    if N is None or limits is None or N.size != q_m.shape[1] or limits[0].size != N.size:
        return None
    lower, upper = limits

    def outside(q_l: np.ndarray) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            lo = np.nanmin(q_l, axis=0)
            hi = np.nanmax(q_l, axis=0)
        return (lo < lower - LIMIT_MARGIN_RAD) | (hi > upper + LIMIT_MARGIN_RAD)

    q_l = q_m / N
    bad = outside(q_l)
    if not bad.any():
        return None
    j = int(np.flatnonzero(bad)[0])
    peak = float(np.nanmax(np.abs(q_l[:, j])))
    text = (f"motor_position: q_m / N reaches {peak:.4g} rad on joint {j + 1} (limits "
            f"[{lower[j]:.3f}, {upper[j]:.3f}] rad, N = {N[j]:g})")
    # Name every correction that brings all joints within their limits (small motions fit
    # both: 57.3 and a gear ratio of 50-160 are close).
    candidates = []
    if not outside(q_l * math.pi / 180.0).any():
        candidates.append("degrees read as radians (declare unit: deg)")
    if not outside(q_l / N).any():
        candidates.append("the gear ratio applied twice (motor-side angles declared side: "
                          "joint)")
    if candidates:
        return text + ": " + " or ".join(candidates)
    for k in range(1, 10):
        if not outside(q_l / 10.0**k).any():
            return text + f": scaled by ~1e{k} or more (a unit prefix or a scale applied twice)"
    return text + ": wrong counts_per_revolution, unit, or an encoder offset (homing) missing"


def check_sample_rate(log: Log) -> Optional[str]:
    rate = 1.0 / log.sample_period
    declared = log.meta.get("sample_rate_hz")
    if declared:
        declared = float(declared)
        if abs(rate / declared - 1.0) <= RATE_TOLERANCE:
            return None
        text = (f"t: median sample rate {rate:.6g} Hz, but the log declares "
                f"{declared:.6g} Hz")
        k = _power_of_ten(declared / rate)
        if k is not None:
            return text + f": the time column is off by 1e{k} (declare its unit: s, ms, us, ns)"
        return text + ": samples dropped or the wrong clock rate"
    if rate < 10.0:
        return (f"t: median sample rate {rate:.4g} Hz is below 10 Hz: a time column in ms or "
                f"us declared as s?")
    if rate > 1e6:
        return (f"t: median sample rate {rate:.4g} Hz is above 1 MHz: a time column in s "
                f"declared as ms/us/ns?")
    return None


def _accel_residual(rigid, mount: dict, t: np.ndarray, q_l: np.ndarray,
                    f: np.ndarray) -> float:
    """RMS of f − f̂ (mean removed: a bias or a small mount tilt is not the question) with
    f̂ = R_SW (a_WS − g) of the rigid model along q_l(t), by finite differences."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from drake_jointest.sensors.mounting import specific_force_S

    plant = rigid.plant
    context = plant.CreateDefaultContext()
    X_FS = RigidTransform(RollPitchYaw(np.asarray(mount["rpy_rad"], float)),
                          np.asarray(mount["xyz_m"], float))
    if plant.HasBodyNamed(mount["body"]):
        body, X_BS = plant.GetBodyByName(mount["body"]), X_FS
    else:  # a frame of the model (e.g. "tcp")
        frame = plant.GetFrameByName(mount["body"])
        body, X_BS = frame.body(), RigidTransform(frame.GetFixedPoseInBodyFrame()) @ X_FS
    v = np.gradient(q_l, t, axis=0)
    a = np.gradient(v, t, axis=0)
    f_hat = np.empty_like(f)
    for k in range(t.size):
        plant.SetPositions(context, q_l[k])
        plant.SetVelocities(context, v[k])
        f_hat[k] = specific_force_S(plant, context, body=body, X_BS=X_BS, vdot=a[k])
    r = f - f_hat
    return float(np.sqrt(np.mean(np.sum((r - r.mean(axis=0)) ** 2, axis=1))))


def check_motor_side(log: Log) -> Optional[str]:
    model = log.meta.get("model")
    mount = log.meta.get("accel_mount")
    if not model or not isinstance(mount, dict) or not all(
            c in log.channels for c in ("motor_position", "ee_accel")):
        return None
    q_m = log.channels["motor_position"]
    f = log.channels["ee_accel"]
    N = _gear_ratio(log)
    if N is None or N.size != q_m.shape[1] or np.allclose(N, 1.0) or f.shape[1] != 3 \
            or log.num_samples < 2:
        return None
    rate = 1.0 / log.sample_period
    block = max(1, round(rate / SIDE_BLOCK_RATE_HZ), math.ceil(log.num_samples / SIDE_MAX_BLOCKS))
    B = log.num_samples // block
    if B < 10:
        return None

    def blocks(x: np.ndarray) -> np.ndarray:
        return x[:B * block].reshape(B, block, -1).mean(axis=1)

    t = blocks(np.asarray(log.t, float)[:, None])[:, 0]
    q_b, f_b = blocks(q_m), blocks(f)
    if not (np.all(np.isfinite(q_b)) and np.all(np.isfinite(f_b))):
        return None
    try:
        from drake_jointest.plant.rigid import MakeRigidRobot

        rigid = MakeRigidRobot(model)
        if rigid.num_joints != N.size:
            return None
        as_declared = _accel_residual(rigid, mount, t, q_b / N, f_b)
        as_joint_side = _accel_residual(rigid, mount, t, q_b, f_b)
    except (FileNotFoundError, RuntimeError, ValueError, KeyError, TypeError):
        return None  # an unknown model or mount is another check's refusal
    if not as_joint_side < SIDE_RESIDUAL_RATIO * as_declared:
        return None
    return (f"motor_position: the accelerometer follows q_m as load-side angles (residual "
            f"{as_joint_side:.3g} m/s² RMS), not q_m / N ({as_declared:.3g} m/s²): joint-side "
            f"angles declared motor-side (declare side: joint, ×N)")


def rated_torque(log: Log) -> Optional[np.ndarray]:
    """Rated motor torques [N m]: meta["rated_torque_nm"], else the model's, else None."""
    drives = log.meta.get("nominal_drives")
    record = log.meta.get("rated_torque_nm") or (
        drives.get("rated_torque") if isinstance(drives, dict) else None)
    if not record and log.meta.get("model") and "motor_torque" in log.channels:
        try:
            from drake_jointest.plant.drives import load_drive_parameters

            record = load_drive_parameters(log.meta["model"]).rated_torque
        except (FileNotFoundError, OSError, ValueError):
            record = None
    if not record or "motor_torque" not in log.channels:
        return None
    width = log.channels["motor_torque"].shape[1]
    r = np.asarray(record, dtype=float)
    if r.size == 1:
        return np.full(width, r[0])
    return r if r.size == width else None


def check_motor_torque(log: Log) -> Optional[str]:
    rated = rated_torque(log)
    if rated is None:
        return None
    with np.errstate(invalid="ignore"):
        peak = np.nanmax(np.abs(log.channels["motor_torque"]), axis=0)
    ratio = peak / rated
    bad = np.flatnonzero(ratio > TORQUE_PEAK_FACTOR)
    if not bad.size:
        return None
    j = int(bad[0])
    text = (f"motor_torque: peak |τ_m| {peak[j]:.4g} N·m on joint {j + 1} is "
            f"{ratio[j]:.3g}× its rated {rated[j]:g} N·m")
    # A sound log peaks at a few percent to ~3x rated: name every correction that brings all
    # joints back below TORQUE_SOUND_FACTOR x rated.
    candidates = []
    if np.all(peak / 1e3 <= TORQUE_SOUND_FACTOR * rated):
        candidates.append("mN·m read as N·m (declare unit: mN*m)")
    N = _gear_ratio(log)
    if N is not None and N.size == peak.size and np.all(peak / N <= TORQUE_SOUND_FACTOR * rated):
        candidates.append("a joint-side torque at the motor (declare side: joint, ÷N)")
    if candidates:
        return text + ": " + " or ".join(candidates)
    k = round(math.log10(ratio[j]))
    if k >= 2:
        return text + f": scaled by ~1e{k} (a unit prefix or a scale applied twice)"
    return text + (": a current without its torque constant (unit: A with "
                   "torque_constant_nm_per_a) or a wrong scale")


_CHECKS: dict[str, Callable[[Log], Optional[str]]] = {
    "accel_at_rest": check_accel_at_rest,
    "motor_limits": check_motor_limits,
    "motor_side": check_motor_side,
    "sample_rate": check_sample_rate,
    "motor_torque": check_motor_torque,
}


def sanity_findings(log: Log, *, skip: Sequence[str] = ()) -> list[str]:
    """One line per failed check (:data:`CHECKS` minus ``skip``), in the order of CHECKS."""
    findings = []
    for name, check in _CHECKS.items():
        if name in skip:
            continue
        message = check(log)
        if message:
            findings.append(message)
    return findings


def check_log(log: Log, *, source: str = "log", skip: Sequence[str] = ()) -> None:
    """Raises DataError listing every failed check (one reason each); returns otherwise."""
    findings = sanity_findings(log, skip=skip)
    if findings:
        raise DataError(f"{source}: refused by the unit sanity checks: " + "; ".join(findings)
                        + " (--no-sanity-checks overrides)")
