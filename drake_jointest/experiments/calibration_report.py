"""The calibration's figure: the accelerometer residuals before and after."""

from pathlib import Path

import numpy as np

from drake_jointest.estimators.calibration import CalibrationResult
from drake_jointest.fileio import atomic_output

AXES = ("x", "y", "z")


def write_residual_figure(path: str | Path, result: CalibrationResult, *,
                          force: bool = False) -> Path:
    """``path`` (PNG): per axis, the low-passed reading minus the model's prediction with the
    nominal values (zero delay) and with the calibrated ones, on the fit samples."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for j, ax in enumerate(axes):
        before = result.residuals_before[:, j]
        after = result.residuals_after[:, j]
        ax.plot(result.residual_t, before, lw=0.8, color="tab:red",
                label=f"nominal (RMS {np.sqrt(np.mean(before ** 2)):.3f})")
        ax.plot(result.residual_t, after, lw=0.8, color="tab:blue",
                label=f"calibrated (RMS {np.sqrt(np.mean(after ** 2)):.3f})")
        ax.set_ylabel(f"f_{AXES[j]} residual [m/s²]")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("accelerometer residual, low-passed reading − model (before / after)")
    fig.tight_layout()
    with atomic_output(path, force=force) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return Path(path)


def calibration_markdown(report: dict) -> str:
    """The report's calibration section: the ``-Cal`` rows of Table I beside the rows they
    improve on, and per calibrated quantity its value, standard error and whether the log
    identified it (``report["calibration"]``, from :meth:`CalibrationResult.as_json`)."""
    from drake_jointest.experiments.methods import CALIBRATED_METHODS

    tcp = report.get("tcp_rms", {})
    lines = ["## Self-calibration (drake-jointest calibrate on this log)", "",
             "| method | Pos. (mm) | Vel. (mm/s) | Acc. (mm/s²) |", "|---|---:|---:|---:|"]
    for name in CALIBRATED_METHODS:
        for row in (name.replace("-Cal", ""), name):
            if row in tcp:
                r = tcp[row]
                lines.append(f"| {row} | {r['pos_mm']:.3f} | {r['vel_mm_s']:.2f} | "
                             f"{r['acc_mm_s2']:.1f} |")
    for start, record in report.get("calibration", {}).items():
        lines += ["", (f"Calibrated from the {start} config (value ± std; † = not identified by "
                       "this log, * = within 2 std of the start: the starting value is kept "
                       "in the estimator config):"), ""]

        def fmt(entry, scale=1.0, digits=4):
            values = np.atleast_1d(entry["value"]) * scale
            stds = np.atleast_1d(entry["std"]) * scale
            marks = ["" if ok and moved else ("*" if ok else "†") for ok, moved in
                     zip(entry["identifiable_per_axis"], entry["differs_from_start"])]
            return ", ".join(f"{v:.{digits}g} ± {s:.2g}{mark}"
                             for v, s, mark in zip(values, stds, marks))

        m = record["accel_mount"]
        lines += [f"- mount rpy [deg]: {fmt(m['rpy_rad'], np.degrees(1.0))}",
                  f"- mount xyz [mm]: {fmt(m['xyz_m'], 1e3)}",
                  f"- bias [m/s²]: {fmt(record['accel_bias_m_s2'])}",
                  f"- scale: {fmt(record['accel_scale'], digits=5)}",
                  f"- delay [ms]: {fmt(record['accel_delay_s'], 1e3)}",
                  f"- K_J [N m/rad]: {fmt(record['stiffness_nm_rad'], digits=3)}",
                  f"- D_J [N m s/rad]: {fmt(record['damping_nms_rad'], digits=3)}"]
        ring = record.get("diagnostics", {}).get("ringing")
        if ring:  # the second K_J estimate, and which one each joint's value came from
            pairs = zip(ring["stiffness_nm_rad"], ring["stiffness_std"], ring["identifiable"],
                        ring["stiffness_source"])
            lines.append("- K_J from the ringing at the stops [N m/rad] (source of the value "
                         "above): " + ", ".join(f"{k:.3g} ± {s:.2g}{'' if ok else '†'} ({src})"
                                                for k, s, ok, src in pairs))
    return "\n".join(lines) + "\n"
