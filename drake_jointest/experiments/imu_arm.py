"""Wang, Chen & Tomizuka's IMU cascade on the 6-DOF arm, alone and fused with the encoders.

:func:`imu_estimates` runs the IMU methods on any log with link IMU channels (``EKF``,
``UKF``: Wang's cascade, :mod:`drake_jointest.estimators.imu_ekf`; ``GYRO``, ``ACC``: the
baselines of §4; ``EKF+Motor``: the cascade fused with the motor-side angle of eq. (3),
:mod:`drake_jointest.estimators.imu_fusion`) at the IMU's own rate, on the rows
:func:`~drake_jointest.logs.imu_samples.imu_sample_ticks` names (recorded, else inferred from
the held values), and returns
them on the log's rows:
between two IMU samples the IMU-only methods are carried forward with their velocity (what the
filter predicts for that instant), EKF+Motor runs on every encoder tick.

Link IMUs on their own clocks (each on its own board: the log records sample rows per IMU,
:meth:`~drake_jointest.logs.format.Log.sensor_sample_rows`) feed EKF+Motor each IMU's
samples on its own rows (:func:`~drake_jointest.logs.imu_samples.imu_clock_samples`: joint
i's IMU update where IMU i has a
sample, the upstream joints' states from the same encoder tick), its per-sample noise, static
window and jerk rule at each IMU's own measured rate
(:func:`~drake_jointest.logs.imu_samples.imu_clock_rates`); Wang's
cascade (EKF, UKF), GYRO and ACC take every IMU's sample of one instant and are refused on
such a log. A log that records no rows for the link IMUs and whose held values no one
clock gives has them inferred per IMU (:mod:`drake_jointest.logs.imu_samples`) and taken as
recorded rows per IMU.

Everything the filters know comes from the log's nominal side: the IMU mounts of its
``meta["link_imus"]`` or its scenario's ``sensors.link_imus`` (never ``meta["truth"]``), the
data-sheet noise, the start from the static window (mean gyro = bias; the motor-side angle at
rest = the initial angle, for the IMU-only filters too: an axis along gravity leaves the
accelerometer nothing to start from), and the jerk noise from the logged desired acceleration
(:func:`~drake_jointest.estimators.imu_fusion.jerk_noise_from_trajectory`).

:func:`imu_arm_scenario` switches the link IMUs on for a scenario (one IMU per link, z on the
joint axis, a lever arm normal to it); :func:`run_study` simulates it and tabulates every
method per joint (docs/imu_arm.md).
"""

import dataclasses as dc
from typing import Callable, Optional

import numpy as np

from drake_jointest.config import load_config
from drake_jointest.estimators.imu_baselines import acc_angles, gyro_integration
from drake_jointest.estimators.imu_ekf import (
    ImuEkfConfig,
    imu_configs_for_chain,
    run_cascade_imu_ekf,
)
from drake_jointest.estimators.imu_fusion import (
    FUSED_GYRO_AXIS_TOL,
    EndEffectorAccel,
    ImuFusionConfig,
    ImuFusionResult,
    end_effector_accel,
    jerk_noise_from_trajectory,
    joint_frame_mounts,
    observability_warnings,
    run_imu_fusion,
    static_noise_variances,
)
from drake_jointest.estimators.velocity_noise import encoder_velocity
from drake_jointest.experiments.metrics import wrap_angle
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.logs.format import Log
from drake_jointest.logs.imu_samples import (
    LINK_IMU_CHANNELS,
    imu_clock_rates,
    imu_clock_samples,
    imu_rows_of_log,
    imu_sample_ticks,
)
from drake_jointest.plant.rigid import SharedRigidRobot
from drake_jointest.sensors.config import ImuConfig, LinkImusConfig
from drake_jointest.validation import ConfigError, DataError

#: The IMU methods, in report order. ``EKF+Motor+EE``: EKF+Motor with the end-effector
#: accelerometer (``ee_accel``) as a measurement of the last joint's stage: every sensor.
IMU_METHODS = ("EKF", "UKF", "GYRO", "ACC", "EKF+Motor", "EKF+Motor+EE")
#: The methods that need the motor-side angle as well.
MOTOR_FUSED_METHODS = ("EKF+Motor", "EKF+Motor+EE")
#: The methods that take every IMU's sample of one instant (Wang's cascade and the baselines:
#: joint i's step reads joints 1..i-1 at the same sample): refused for IMUs on own clocks.
ONE_INSTANT_METHODS = ("EKF", "UKF", "GYRO", "ACC")


def link_imus_of_log(log: Log) -> LinkImusConfig:
    """The nominal IMUs a log declares: ``meta["link_imus"]`` (a LinkImusConfig mapping) or
    the ``sensors.link_imus`` of its scenario (``meta["config"]``); ConfigError otherwise."""
    record = log.meta.get("link_imus")
    if isinstance(record, dict):
        imus = [ImuConfig(**m) for m in record.get("imus", [])]
        config = LinkImusConfig(imus=imus, rate_hz=float(record.get("rate_hz", 75.0)))
    else:
        text = log.meta.get("config")
        if not isinstance(text, str):
            raise ConfigError("the log declares no link IMU mounts (meta['link_imus'] or a "
                              "scenario in meta['config'])")
        from drake_jointest.station.scenario import (
            Scenario,  # station depends on this layer
        )
        config = load_config(Scenario, data=text).sensors.link_imus
    if not config.imus:
        raise ConfigError("the log's link IMU configuration lists no IMUs")
    config.validate("meta.link_imus")
    return config


def static_rows(log: Log) -> np.ndarray:
    """The rows of the static start: before the first commanded motion (``v_desired``), or
    before the motor encoders first move by more than a few counts."""
    if "v_desired" in log.channels:
        moving = np.linalg.norm(log.channels["v_desired"], axis=1) > 1e-9
    else:
        q_m = log.channel("motor_position")
        moving = np.any(np.abs(q_m - q_m[0]) > 1e-4, axis=1)
    first = int(np.argmax(moving)) if moving.any() else log.num_samples
    if first < 2:
        raise DataError("the log does not start at rest: no static window for the gyro bias")
    return np.arange(first)


@dc.dataclass
class ImuArmEstimates:
    """Estimates of each IMU method on the log's rows (q, v: (T, n)), the fusion result and
    what was said while building (one line per unobservable joint)."""

    q: dict[str, np.ndarray]
    v: dict[str, np.ndarray]
    #: EKF+Motor's run (None when not asked for); ``fusions`` holds every fused method's.
    fusion: Optional[ImuFusionResult] = None
    fusions: dict[str, ImuFusionResult] = dc.field(default_factory=dict)
    ekf_std: Optional[np.ndarray] = None
    notes: list[str] = dc.field(default_factory=list)


def _carry(t: np.ndarray, ticks: np.ndarray, q_s: np.ndarray, v_s: np.ndarray | None,
           T: int) -> tuple[np.ndarray, np.ndarray]:
    """Samples at ``ticks`` onto every row: the last sample carried forward with its velocity
    (rows before the first sample take the first)."""
    idx = np.searchsorted(ticks, np.arange(T), side="right") - 1
    idx = np.maximum(idx, 0)
    dt = (t - t[ticks[idx]])[:, None]
    v = np.zeros_like(q_s) if v_s is None else v_s
    return q_s[idx] + v[idx] * np.maximum(dt, 0.0), v[idx]


def imu_estimates(log: Log, *, methods, gear_ratio: np.ndarray, q_rough: np.ndarray | None,
                  fusion: ImuFusionConfig | None = None,
                  say: Optional[Callable[[str], None]] = None) -> ImuArmEstimates:
    """The IMU ``methods`` (of :data:`IMU_METHODS`) on ``log`` (module docstring).
    ``q_rough`` (T, n): q_l° of eq. (3) (needed for EKF+Motor); ``gear_ratio`` (n,): N."""
    say = say or (lambda line: None)
    for c in LINK_IMU_CHANNELS:
        log.channel(c)
    imus = link_imus_of_log(log)
    model = log.meta.get("model", "fanuc_m16ib20")
    chain = SharedRigidRobot(model).chain
    # the fused cascade takes a gyro off the joint axis; Wang's filter and the baselines take
    # the gyro as the joint rate, so they keep the narrow bound (ConfigError naming the joint)
    mounts = joint_frame_mounts(chain, imus.imus, axis_tol=FUSED_GYRO_AXIS_TOL)
    if any(m not in MOTOR_FUSED_METHODS for m in methods):
        joint_frame_mounts(chain, imus.imus)
    n = chain.num_joints
    t = np.asarray(log.t, dtype=float)
    T = t.size
    log, one_clock = imu_rows_of_log(log, num_imus=n, rate_hz=float(imus.rate_hz), say=say)
    separate = one_clock is None
    if separate:
        refused = [m for m in methods if m in ONE_INSTANT_METHODS]
        if refused:
            raise DataError(f"link_gyro: the link IMUs are on separate clocks (sample rows per "
                            f"IMU); {', '.join(refused)} need every IMU's sample of one "
                            f"instant: use EKF+Motor")
        ticks, gyro_s, accel_s = imu_clock_samples(log, num_imus=n)
    else:
        rows, ticks = one_clock
        gyro_s = log.channel("link_gyro")[rows]
        accel_s = log.channel("link_accel")[rows]
    if gyro_s.shape[1] != n or accel_s.shape[1] != 3 * n:
        raise DataError(f"link_gyro / link_accel must have {n} / {3 * n} columns (one IMU per "
                        f"joint), got {gyro_s.shape[1]} / {accel_s.shape[1]}")
    rate = float(imus.rate_hz)
    # the fused cascade's per-sample noise, its static window and its jerk rule are each
    # IMU's own clock's (the simulated IMU's noise is density * sqrt(its rate))
    rates = imu_clock_rates(log, num_imus=n, nominal_hz=rate) if separate else rate
    static = static_rows(log)
    q_m = log.channel("motor_position")
    theta0 = (q_m[static] / gear_ratio).mean(axis=0)
    if q_rough is not None:
        theta0 = np.asarray(q_rough, dtype=float)[static].mean(axis=0)
    in_static = ticks <= static[-1]
    # Each IMU's own samples at rest (on own clocks a NaN is another IMU's tick; on one clock
    # every IMU has every tick, and nanmean is the mean to the bit).
    per_imu = np.isfinite(gyro_s[in_static]).sum(axis=0)
    if per_imu.min() < 2:
        raise DataError(f"the static window holds fewer than 2 samples of IMU "
                        f"{int(np.argmin(per_imu))}")
    bias0 = np.nanmean(mounts.gyro_in_joint_frames(gyro_s[in_static]), axis=0)  # ω = β at rest
    window_s = per_imu / rates   # (n,): each IMU's samples at rest over its rate
    # the IMUs' noise as measured at rest (a floor on the data sheet's)
    static_gyro_var, static_accel_var = static_noise_variances(
        gyro_s[in_static], accel_s[in_static], own_clocks=separate)
    notes = observability_warnings(chain, mounts.offsets, theta0)
    for line in notes:
        say(line)
    if "a_desired" in log.channels:
        sigma_gamma = jerk_noise_from_trajectory(log.channels["a_desired"],
                                                 dt=log.sample_period, rate_hz=rates)
    else:
        sigma_gamma = None
    out = ImuArmEstimates(q={}, v={}, notes=list(notes))
    g_J = mounts.gyro_in_joint_frames(gyro_s)
    a_J = mounts.accel_in_joint_frames(accel_s)
    # Wang's cascade starts from the static window too (ImuEkfConfig's fields)
    first = int(np.searchsorted(ticks, static[-1], side="right")) - 1
    base = ImuEkfConfig(rate_hz=rate)
    sg = sigma_gamma.tolist() if sigma_gamma is not None else base.sigma_gamma
    std = np.tile(np.asarray(base.initial_std, dtype=float), (n, 1))
    std[:, 1] = np.asarray(base.sigma_w, dtype=float)[0] / np.sqrt(window_s)
    ekf_cfg = dc.replace(base, sigma_gamma=list(sg), initial_theta=theta0.tolist(),
                         initial_bias=bias0.tolist(), initial_theta_ddot=[0.0] * n,
                         initial_std=std.ravel().tolist())
    run_ticks = ticks[first:]
    for name, approx in (("EKF", "fol"), ("UKF", "ut")):
        if name not in methods:
            continue
        r = run_cascade_imu_ekf(chain=chain, sensor_offsets=mounts.offsets,
                                config=dc.replace(ekf_cfg, approximation=approx),
                                link_gyro=g_J[first:], link_accel=a_J[first:])
        q, v = _carry(t, run_ticks, r.theta, r.theta_dot, T)
        out.q[name], out.v[name] = q, v
        if name == "EKF":
            out.ekf_std = _carry(t, run_ticks, r.theta_std(), None, T)[0]
    if "GYRO" in methods:
        th, thd = gyro_integration(chain, link_gyro=g_J[first:] - bias0, rate_hz=rate,
                                   initial_theta=theta0)
        out.q["GYRO"], out.v["GYRO"] = _carry(t, run_ticks, th, thd, T)
    if "ACC" in methods:
        th = acc_angles(chain, link_accel=a_J)
        out.q["ACC"], out.v["ACC"] = _carry(t, ticks, th, np.zeros_like(th), T)
    fused = [name for name in MOTOR_FUSED_METHODS if name in methods]
    # the encoders' velocity, the same measurement for every fused method
    v_motor = (encoder_velocity(t=t, motor_position=q_m, gear_ratio=gear_ratio) if fused
               else None)
    for name in fused:
        if q_rough is None:
            raise ConfigError(f"{name} needs the motor-side angle of eq. (3) (q_rough)")
        ee = (end_effector_accel_of_log(log, chain=chain, initial_theta=theta0,
                                        last_static_row=int(static[-1]))
              if name == "EKF+Motor+EE" else None)
        cfg = fusion or ImuFusionConfig()
        res = run_imu_fusion(chain=chain, mounts=mounts, config=cfg, t=t, imu_rows=ticks,
                             imu_rate_hz=rates, link_gyro=gyro_s, link_accel=accel_s,
                             motor_angle=q_rough, initial_theta=theta0, initial_bias=bias0,
                             static_window_s=window_s,
                             sigma_gamma=None if cfg.sigma_gamma is not None else sigma_gamma,
                             static_gyro_var=static_gyro_var,
                             static_accel_var=static_accel_var, ee_accel=ee,
                             motor_velocity=v_motor)
        out.fusions[name] = res
        if name == "EKF+Motor":
            out.fusion = res
        out.q[name], out.v[name] = res.theta, res.theta_dot
    return out


def end_effector_accel_of_log(log: Log, *, chain: SerialChain, initial_theta: np.ndarray,
                              last_static_row: int) -> EndEffectorAccel:
    """The log's ``ee_accel`` for the fused cascade at its own rate (``Log.sample_rows``, each
    sample on the row nearest the instant it was taken) and its nominal mount
    (``meta["accel_mount"]``, else the scenario's ``sensors.ee_accel``), the noise density of
    the scenario's accelerometer (its data sheet) and the rule of
    :func:`~drake_jointest.estimators.imu_fusion.end_effector_accel` for noise and bias."""
    from drake_jointest.estimators.idk import SensorMount
    from drake_jointest.sensors.config import AccelerometerConfig
    log.channel("ee_accel")
    sensor = AccelerometerConfig()
    text = log.meta.get("config")
    if isinstance(text, str):
        from drake_jointest.station.scenario import Scenario
        sensor = load_config(Scenario, data=text).sensors.ee_accel
    record = log.meta.get("accel_mount")
    mount = (SensorMount.from_meta(record) if isinstance(record, dict)
             else SensorMount(body=sensor.body, xyz=list(sensor.xyz), rpy=list(sensor.rpy)))
    rows, ticks = imu_sample_ticks(log, "ee_accel")
    keep = np.concatenate([[True], np.diff(ticks) > 0])   # one sample per tick
    rows, ticks = rows[keep], ticks[keep]
    rate = float((log.meta.get("rates") or {}).get("ee_accel") or sensor.rate_hz)
    return end_effector_accel(chain=chain, body=mount.body, X_BS=mount.X_BS(), rows=ticks,
                              samples=log.channel("ee_accel")[rows], rate_hz=rate,
                              noise_density=float(sensor.noise_density),
                              static=ticks <= last_static_row, initial_theta=initial_theta)


# ------------------------------------------------------------------------------ the study
#: The seed of the link IMUs' drawn mount and bias errors in the study (fixed: one arm).
IMU_ERRORS_SEED = 2026


def imu_arm_scenario(scenario, *, lever_arm_m: float = 0.1, rate_hz: float = 75.0,
                     duration: float | None = None,
                     errors_seed: int | None = IMU_ERRORS_SEED):
    """``scenario`` with one IMU per link (z on the joint axis, the lever arm along J_i's x,
    normal to the axis) at ``rate_hz``, the data-sheet IMU (``ImuConfig``'s defaults) as the
    nominal one; the installed IMUs carry mount and bias errors drawn with ``errors_seed``
    (:func:`~drake_jointest.sensors.errors.draw_link_imu_errors`; None: none).
    ``duration`` None keeps the scenario's."""
    from drake_jointest.sensors.errors import draw_link_imu_errors
    chain = SharedRigidRobot(scenario.robot.model).chain
    imus = imu_configs_for_chain(chain, [[lever_arm_m, 0.0, 0.0]] * chain.num_joints)
    imus = [dc.replace(m, xyz=[float(v) for v in m.xyz], rpy=[float(v) for v in m.rpy])
            for m in imus]
    errors = scenario.sensors.errors
    if errors_seed is not None:
        errors = dc.replace(errors, link_imus=draw_link_imu_errors(num_imus=len(imus),
                                                                   seed=errors_seed))
    sensors = dc.replace(scenario.sensors, errors=errors,
                         link_imus=LinkImusConfig(imus=imus, rate_hz=rate_hz))
    return dc.replace(scenario, sensors=sensors,
                      duration=scenario.duration if duration is None else duration)


def joint_errors_deg(estimate: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None
                     ) -> tuple[list[float], list[float]]:
    """Per joint RMS and peak of the wrapped angle error (deg)."""
    e = wrap_angle(np.asarray(estimate) - np.asarray(truth))
    if mask is not None:
        e = e[mask]
    e = np.degrees(e)
    return np.sqrt(np.mean(e ** 2, axis=0)).tolist(), np.max(np.abs(e), axis=0).tolist()


#: The methods of the study table (docs/imu_arm.md).
STUDY_METHODS = ("Motor", "KKF-Online", "KKF-Offline", "EKF", "EKF+Motor", "EKF+Motor+EE")


#: The methods drawn in the study's error-versus-time figures.
FIGURE_METHODS = ("Motor", "KKF-Online", "EKF+Motor")


def run_study(scenario, *, duration: float | None, methods=STUDY_METHODS,
              say: Optional[Callable[[str], None]] = None,
              figures: Optional[Callable[[str, "object"], None]] = None) -> dict:
    """Simulates ``scenario`` with link IMUs (:func:`imu_arm_scenario`) for ``duration``
    (None: the trajectory) and scores ``methods`` on it (:func:`score_methods`).
    ``figures(kind, fig)``, when given, receives the angle and velocity error figures
    (:func:`error_figures`, kind "angle" / "velocity")."""
    from drake_jointest.station.sim_cell import simulate
    return score_methods(simulate(imu_arm_scenario(scenario, duration=duration)),
                         methods=methods, say=say, figures=figures)


def error_figures(log: Log, estimates, *, methods=FIGURE_METHODS) -> dict:
    """|error| versus time per joint of ``methods`` (those of them in ``estimates``, a
    MethodEstimates): {"angle": Figure [mdeg], "velocity": Figure [deg/s]}."""
    from drake_jointest.experiments.plotting import plot_joint_errors
    names = [m for m in methods if m in estimates.names]
    q, v = log.channel("q_load"), log.channel("v_load")
    return {
        "angle": plot_joint_errors(log.t, {m: wrap_angle(estimates[m].q - q) for m in names},
                                   ylabel="|angle error| [mdeg]", scale=1e3 * 180 / np.pi,
                                   title="Link IMUs on the arm: angle error"),
        "velocity": plot_joint_errors(log.t, {m: estimates[m].v - v for m in names},
                                      ylabel="|velocity error| [deg/s]", scale=180 / np.pi,
                                      title="Link IMUs on the arm: velocity error")}


def score_methods(log: Log, *, methods=STUDY_METHODS,
                  say: Optional[Callable[[str], None]] = None,
                  figures: Optional[Callable[[str, "object"], None]] = None) -> dict:
    """Runs ``methods`` on the simulated ``log`` and returns per method the RMS and peak angle
    error and the RMS velocity error per joint (deg, deg/s, over the whole run), plus the
    fused filters' NEES coverage (fraction of samples inside chi^2(1)'s 95 % band, per
    joint) and mean NIS."""
    from drake_jointest.experiments.methods import (
        estimate_methods,  # methods imports this
    )
    result = estimate_methods(log, methods=list(methods), progress=say)
    if figures is not None:
        for kind, fig in error_figures(log, result.estimates).items():
            figures(kind, fig)
    q = log.channel("q_load")
    v = log.channel("v_load")
    table = {}
    for name in methods:
        estimate = result.estimates[name]
        rms, peak = joint_errors_deg(estimate.q, q)
        rms_v = np.degrees(np.sqrt(np.mean((estimate.v - v) ** 2, axis=0)))
        table[name] = {"rms_deg": rms, "peak_deg": peak, "rms_v_deg_s": rms_v.tolist()}
    out = {"duration_s": float(log.t[-1]), "joints": table}
    imu = result.imu
    if imu is not None and imu.fusion is not None:
        nees = (imu.fusion.theta - q) ** 2 / imu.fusion.variance[:, :, 0]
        out["ekf_motor_nees_inside_95"] = np.mean(nees < 5.024, axis=0).tolist()
        out["notes"] = imu.notes
    if imu is not None:
        # per fused method: NEES of the angle inside chi^2(1)'s 95 % band, mean NIS of the
        # IMU (4 dof), motor-side (1 dof) and end-effector accelerometer (3 dof) updates
        out["fused"] = {}
        for name, res in imu.fusions.items():
            nees = (res.theta - q) ** 2 / res.variance[:, :, 0]
            out["fused"][name] = {
                "nees_inside_95": np.mean(nees < 5.024, axis=0).tolist(),
                "mean_nis_imu": np.nanmean(res.nis_imu, axis=0).tolist(),
                "mean_nis_motor": np.nanmean(res.nis_motor, axis=0).tolist(),
                "mean_nis_ee": (float(np.nanmean(res.nis_ee)) if res.nis_ee is not None
                                else None)}
    return out


def study_markdown(study: dict) -> str:
    """The study table: per joint RMS / peak (deg) per method."""
    joints = study["joints"]
    n = len(next(iter(joints.values()))["rms_deg"])
    lines = ["| method | " + " | ".join(f"J{j + 1} rms / peak" for j in range(n)) + " |",
             "|---|" + "---:|" * n]
    for name, row in joints.items():
        lines.append(f"| {name} | " + " | ".join(
            f"{r:.4f} / {p:.3f}" for r, p in zip(row["rms_deg"], row["peak_deg"])) + " |")
    return "\n".join(lines) + "\n"
