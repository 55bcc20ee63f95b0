"""What a log without ground truth (a real robot's) still shows: figures and consistency checks.

:func:`evaluate_without_truth` computes, from the estimates and the sensor log alone,

* the load-side angles q̂_l of every method against the motor side N⁻¹ q_m, and the deflections
  N⁻¹ q_m − q̂_l (eq. 1: the spring's twist, what the elastic-joint estimator adds);
* the TCP path by forward kinematics of the nominal model, p_WT(q̂_l), per method;
* the accelerometer residual f_meas − f̂_S: the specific force predicted at the mount from
  (q̂_l, q̂̇_l, q̂̈_l) of each method that estimates an acceleration, f̂_S = R_SW (a_WS − g_W)
  (Chen & Tomizuka eq. 16) — what the sensor would read if the estimate were the truth;
* the KKF's normalized innovations ν_k / √S_k when the estimates file holds its diagnostics:
  with a scalar position measurement the posterior P⁺₁₁ = P⁻₁₁ R / (P⁻₁₁ + R), so
  S = P⁻₁₁ + R = R² / (R − P⁺₁₁) with the R the tick used (the previous tick's output).
  A consistent filter gives zero-mean, unit-variance values, about 4.6 % beyond ±2.

:func:`write_log_report` writes the figures, ``report.json`` (``kind: "log_report"``) and
``report.md``, titled by the log's name.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Optional

import matplotlib.pyplot as plt
import numpy as np

from drake_jointest.experiments import plotting
from drake_jointest.experiments.metrics import MethodEstimates, tcp_kinematics
from drake_jointest.experiments.report import to_json
from drake_jointest.fileio import write_text_atomic
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import RigidRobot


def motor_side(log: Log, gear_ratio: np.ndarray) -> np.ndarray:
    """N⁻¹ q_m (T, n): the load-side angle a rigid joint would have."""
    return log.channel("motor_position") / np.asarray(gear_ratio, dtype=float)


def predicted_specific_force(rigid: RigidRobot, mount, q: np.ndarray, v: np.ndarray,
                             a: np.ndarray) -> np.ndarray:
    """f̂_S (T, 3) at the accelerometer ``mount`` (a SensorMount: body or frame, xyz, rpy) for
    the joint trajectory (q, v, a) of the nominal rigid model."""
    from pydrake.math import RigidTransform

    from drake_jointest.sensors.mounting import specific_force_S

    plant = rigid.plant
    context = plant.CreateDefaultContext()
    X_FS = mount.X_BS()
    if plant.HasBodyNamed(mount.body):
        body, X_BS = plant.GetBodyByName(mount.body), X_FS
    else:  # a frame of the model (e.g. "tcp"): S relative to that frame's body
        frame = plant.GetFrameByName(mount.body)
        body = frame.body()
        X_BS = RigidTransform(frame.GetFixedPoseInBodyFrame()) @ X_FS
    f = np.full((q.shape[0], 3), np.nan)
    for k in range(q.shape[0]):
        if not (np.all(np.isfinite(q[k])) and np.all(np.isfinite(v[k]))
                and np.all(np.isfinite(a[k]))):
            continue
        plant.SetPositions(context, q[k])
        plant.SetVelocities(context, v[k])
        f[k] = specific_force_S(plant, context, body=body, X_BS=X_BS, vdot=a[k])
    return f


def normalized_innovations(diagnostics: Mapping[str, np.ndarray]) -> Optional[np.ndarray]:
    """ν / √S (T, n) from a KKF's ``kkf_innovation``, ``kkf_covariance`` (P⁺ per joint),
    ``kkf_noise_covariance`` ([Q11, Q12, Q22, R] per joint, the values the next tick uses) and
    ``kkf_measurement_valid``; NaN where the measurement was not used (and during the
    static period). None when the diagnostics are missing."""
    keys = ("kkf_innovation", "kkf_covariance", "kkf_noise_covariance")
    if not all(k in diagnostics for k in keys):
        return None
    nu = np.asarray(diagnostics["kkf_innovation"], float)
    n = nu.shape[1]
    P11 = np.asarray(diagnostics["kkf_covariance"], float)[:, 0:3 * n:3]
    R_out = np.asarray(diagnostics["kkf_noise_covariance"], float)[:, 3:4 * n:4]
    R = np.vstack([R_out[:1], R_out[:-1]])  # the R tick k used is tick k-1's output
    with np.errstate(divide="ignore", invalid="ignore"):
        S = R**2 / (R - P11)  # S = P⁻₁₁ + R from P⁺₁₁ = P⁻₁₁ R / (P⁻₁₁ + R)
        z = nu / np.sqrt(S)
    # An innovation of exactly 0.0 is the static initialisation period (Remark 1), when
    # the filter averages instead of updating: no measurement of the filter's consistency.
    ok = np.isfinite(z) & (S > 0.0) & (nu != 0.0)
    if "kkf_measurement_valid" in diagnostics:
        ok &= np.asarray(diagnostics["kkf_measurement_valid"], float) > 0.5
    return np.where(ok, z, np.nan)


def _joint_figure(t: np.ndarray, series: Mapping[str, np.ndarray], *, ylabel: str,
                  title: str, scale: float = 1.0) -> plt.Figure:
    n = next(iter(series.values())).shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.6 * n + 0.8), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        for name, y in series.items():
            ax.plot(t, scale * y[:, j], label=name, **plotting.style(name))
        ax.set_ylabel(f"J{j + 1}")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{title} [{ylabel}]")
    fig.tight_layout()
    return fig


def _rms(x: np.ndarray) -> list:
    with np.errstate(invalid="ignore"):
        return [float(v) if math.isfinite(v) else None
                for v in np.sqrt(np.nanmean(np.asarray(x, float)**2, axis=0))]


def evaluate_without_truth(log: Log, estimates: MethodEstimates, *, rigid: RigidRobot,
                           gear_ratio: np.ndarray, mount=None,
                           diagnostics: Mapping[str, Mapping[str, np.ndarray]] | None = None
                           ) -> tuple[dict, dict]:
    """(report dict, arrays for the figures). ``mount`` (SensorMount) enables the
    accelerometer residual, ``diagnostics`` (per method) the normalized innovations."""
    q_motor = motor_side(log, gear_ratio)
    report: dict = {"kind": "log_report", "methods": estimates.names, "deflection_rms_rad": {},
                    "accel_residual_rms_m_s2": {}, "normalized_innovation": {}}
    arrays: dict = {"q_motor": q_motor, "deflection": {}, "tcp": {}, "residual": {},
                    "nis": {}}
    for name in estimates:
        e = estimates[name]
        arrays["deflection"][name] = q_motor - e.q  # eq. (1): N⁻¹q_m − q_l, the spring twist
        report["deflection_rms_rad"][name] = _rms(arrays["deflection"][name])
        arrays["tcp"][name] = tcp_kinematics(rigid, e.q, e.v).p
        if mount is not None and e.a is not None and "ee_accel" in log.channels:
            residual = log.channel("ee_accel") - predicted_specific_force(rigid, mount, e.q,
                                                                          e.v, e.a)
            arrays["residual"][name] = residual
            report["accel_residual_rms_m_s2"][name] = _rms(residual)
    arrays["tcp"]["Motor side"] = tcp_kinematics(rigid, q_motor, np.zeros_like(q_motor)).p
    for name, extra in (diagnostics or {}).items():
        z = normalized_innovations(extra)
        if z is None:
            continue
        arrays["nis"][name] = z
        with np.errstate(invalid="ignore"):
            report["normalized_innovation"][name] = {
                "mean": [float(v) for v in np.nanmean(z, axis=0)],
                "std": [float(v) for v in np.nanstd(z, axis=0)],
                "fraction_beyond_2": [float(v) for v in np.nanmean(np.abs(z) > 2.0, axis=0)]}
    return report, arrays


def write_log_figures(out: Path, log: Log, estimates: MethodEstimates, arrays: dict, *,
                      force: bool = False) -> list[str]:
    """The figures of a log without ground truth, as PNG files in ``out``; their names."""
    t = log.t
    files = []

    def save(fig, name):
        plotting.save_figure(fig, out / name, force=force)
        files.append(name)

    angles = {"N⁻¹ q_m (motor side)": arrays["q_motor"],
              **{name: estimates[name].q for name in estimates if name != "Motor"}}
    save(_joint_figure(t, angles, ylabel="rad", title="Load-side angles and the motor side"),
         "load_side_angles.png")
    deflection = {k: v for k, v in arrays["deflection"].items() if k != "Motor"}
    if deflection:
        save(_joint_figure(t, deflection, ylabel="mrad", scale=1e3,
                           title="Deflection N⁻¹ q_m − q̂_l"), "deflections.png")
    save(plotting.plot_tcp_path_yz(arrays["tcp"], title="TCP path by nominal forward kinematics"),
         "tcp_path_yz.png")
    if arrays["residual"]:
        norms = {name: np.linalg.norm(r, axis=1) for name, r in arrays["residual"].items()}
        save(plotting.plot_series(t, norms, ylabel="|f − f̂| [m/s²]",
                                  title="Accelerometer residual (measured − predicted)"),
             "accel_residual.png")
    for name, z in arrays["nis"].items():
        save(_joint_figure(t, {name: z}, ylabel="ν/√S",
                           title=f"{name} normalized innovations"),
             f"innovations_{name.replace('-', '_').lower()}.png")
    return files


def log_report_markdown(report: dict, *, figures: list[str]) -> str:
    title = report.get("title", "a sensor log")
    intro = ("Without ground truth the report shows what was estimated and how consistent it "
             "is with the sensors: deflections against the motor side, the TCP by nominal "
             "forward kinematics, the accelerometer residual and the KKF's normalized "
             "innovations.")
    lines = [f"# drake_jointest: estimates on {title} (no ground truth)", "", intro, ""]
    n = None
    for block, heading, scale, unit in (
            ("deflection_rms_rad", "RMS deflection N⁻¹q_m − q̂_l", 1e3, "mrad"),
            ("accel_residual_rms_m_s2", "RMS accelerometer residual (x, y, z)", 1.0, "m/s²")):
        rows = report.get(block, {})
        if not rows:
            continue
        n = len(next(iter(rows.values())))
        label = [f"J{j + 1}" for j in range(n)] if block.startswith("deflection") else \
            ["x", "y", "z"]
        lines += [f"## {heading} [{unit}]", "", "| method | " + " | ".join(label) + " |",
                  "|---|" + "---:|" * len(label)]
        for name, values in rows.items():
            lines.append(f"| {name} | " + " | ".join(
                "—" if v is None else f"{scale * v:.4g}" for v in values) + " |")
        lines.append("")
    for name, stats in report.get("normalized_innovation", {}).items():
        lines += [f"## {name} normalized innovations (expect mean 0, std 1, 4.6 % beyond ±2)",
                  "", "| | " + " | ".join(f"J{j + 1}" for j in range(len(stats["mean"])))
                  + " |", "|---|" + "---:|" * len(stats["mean"])]
        for key in ("mean", "std", "fraction_beyond_2"):
            lines.append(f"| {key} | " + " | ".join(f"{v:.3g}" for v in stats[key]) + " |")
        lines.append("")
    lines += ["## Figures", ""] + [f"![{name}]({name})" for name in figures] + [""]
    return "\n".join(lines)


def write_log_report(out: Path, report: dict, *, figures: list[str], force: bool = False
                     ) -> None:
    write_text_atomic(out / "report.json", to_json(report), force=force)
    write_text_atomic(out / "report.md", log_report_markdown(report, figures=figures),
                      force=force)
