"""The study report of Chen & Tomizuka (2014) §V: Table I, Fig. 4-8, as JSON, Markdown, PNG.

:func:`evaluate_study` compares every method's estimates with a simulated log's ground truth;
:func:`write_report` writes ``report.json`` (keys of docs/ARCHITECTURE: ``tcp_rms`` and
``joint_rms`` per method), ``report.md`` and the figures. The report is titled by the scenario
or log actually run; the paper's Table I columns appear only for the paper's scenario (the
10 cm square at 1 m/s on the FANUC M-16iB/20, :func:`is_paper_scenario`), and the ``-Unc``
footnote only when an ``-Unc`` method ran, with the scales of the configuration used.
A log without ground truth gets the figures of :mod:`drake_jointest.experiments.log_report`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import numpy as np

from drake_jointest.experiments import plotting
from drake_jointest.experiments.methods import ALL_METHODS
from drake_jointest.experiments.metrics import (
    JointEstimate,
    MethodEstimates,
    TcpKinematics,
    euclidean_errors,
    evaluate_methods,
    stop_window,
    tcp_kinematics,
    tcp_truth_from_log,
)
from drake_jointest.fileio import write_text_atomic
from drake_jointest.logs.format import Log
from drake_jointest.plant.models import DEFAULT_MODEL
from drake_jointest.plant.rigid import MakeRigidRobot, RigidRobot
from drake_jointest.validation import ConfigError, DataError

#: Table I of the paper (experiment, TCP errors when coming to a stop): pos mm, vel mm/s,
#: acc mm/s².
PAPER_TABLE_I = {
    "Motor": (0.737, 56.348, 4034.607),
    "KKF-Offline": (0.306, 25.363, 1367.058),
    "KKF-Online": (0.409, 31.511, 2273.706),
    "InvKine": (0.410, 75.389, 2274.250),
    "KKF-Offline-Unc": (0.390, 26.848, 1352.084),
    "KKF-Online-Unc": (0.498, 32.310, 2239.252),
    "InvKine-Unc": (0.498, 76.860, 2239.619),
}
QUANTITIES = ("pos_mm", "vel_mm_s", "acc_mm_s2")
#: Our methods whose paper column is another row of PAPER_TABLE_I, or none (None): the
#: paper's KKF-Online setting (§V-B's 100 Hz prefilter on every raw signal) is our
#: KKF-Online-Paper; our KKF-Online filters only the deflection (docs/online_filter.md), a
#: setting the paper did not run.
#: The InvKine and -Unc online rows run the same deflection routing, so they have none either.
PAPER_ROW_OF = {"KKF-Online-Paper": "KKF-Online", "KKF-Online": None, "InvKine": None,
                "KKF-Online-Unc": None, "InvKine-Unc": None}


def truth_of(log: Log) -> JointEstimate:
    """The logged load-side ground truth."""
    return JointEstimate(q=log.channel("q_load"), v=log.channel("v_load"),
                         a=log.channels.get("a_load"))


def measured_tcp(log: Log, rigid: RigidRobot) -> TcpKinematics:
    """The TCP as an external tracker registered to the robot measures it (the paper's CG3D):
    the simulated robot's true TCP — which differs from the nominal FK of the true joint
    angles by the kinematic errors, the payload's and any mode the nominal model lacks —
    translated so that it equals the nominal FK at the first (static) sample, where the
    tracker's frame is registered. The constant offset of the kinematic errors at that pose
    drops out; their change along the path and the unmodelled motion remain. A log without
    the true TCP falls back to the nominal FK of the true joint angles."""
    truth = truth_of(log)
    if "tcp_pose" not in log.channels:
        return tcp_kinematics(rigid, truth.q, truth.v, truth.a)
    tcp = tcp_truth_from_log(log)
    p_registered = tcp_kinematics(rigid, truth.q[:1], truth.v[:1]).p[0]
    return TcpKinematics(p=tcp.p + (p_registered - tcp.p[0]), v=tcp.v, a=tcp.a)


def is_paper_scenario(log: Log) -> bool:
    """True when ``log`` is a simulation of the paper's experiment: the FANUC M-16iB/20 on the
    default square path (10 cm at 1 m/s, §V-A), whatever the drawn errors."""
    from drake_jointest.config import load_config
    from drake_jointest.control.trajectory import SquarePathConfig
    from drake_jointest.station.scenario import Scenario

    text = log.meta.get("config")
    if log.meta.get("model") != "fanuc_m16ib20" or not isinstance(text, str):
        return False
    try:
        scenario = load_config(Scenario, data=text)
    except (ConfigError, ValueError, RuntimeError):
        return False
    return scenario.robot.model == "fanuc_m16ib20" and scenario.trajectory == SquarePathConfig()


def uncertainty_scales(config) -> dict | None:
    """The -Unc scales of an estimator config (or its YAML text), None if unknown."""
    if isinstance(config, str):
        from drake_jointest.config import load_config
        from drake_jointest.estimators.load_side import EstimatorConfig

        try:
            config = load_config(EstimatorConfig, data=config)
        except (ConfigError, ValueError, RuntimeError):
            return None
    if config is None:
        return None
    return {"stiffness": float(config.uncertainty_stiffness_scale),
            "damping": float(config.uncertainty_damping_scale)}


def evaluate_study(log: Log, estimates: MethodEstimates, *,
                   rigid: RigidRobot | None = None, config=None,
                   title: str | None = None) -> dict:
    """report.json content: Table I (TCP RMS over the stop window), joint RMS over the whole
    run, the same TCP RMS over the whole run, and the ratios to Motor. ``config`` (the
    estimator configuration, or its YAML text) gives the -Unc footnote its scales; ``title``
    names the log (the title of a report without ``scenario``, which the demo sets)."""
    if not log.has_ground_truth:
        raise DataError("the log has no ground truth (q_load, v_load, a_load): only a "
                        "simulated log can be evaluated")
    rigid = rigid or MakeRigidRobot(log.meta.get("model", DEFAULT_MODEL))
    truth = truth_of(log)
    tcp_truth = measured_tcp(log, rigid)
    window = stop_window(log)
    stop = evaluate_methods(estimates, truth, rigid_robot=rigid, window=window,
                            tcp_truth=tcp_truth)
    full = evaluate_methods(estimates, truth, rigid_robot=rigid, tcp_truth=tcp_truth)
    report = {"tcp_rms": stop["tcp_rms"], "joint_rms": full["joint_rms"],
              "tcp_rms_full_run": full["tcp_rms"], "stop_window_s": list(window)}
    if "Motor" in report["tcp_rms"]:
        motor = report["tcp_rms"]["Motor"]
        report["tcp_rms_ratio_to_motor"] = {
            name: {q: _ratio(v[q], motor[q]) for q in QUANTITIES}
            for name, v in report["tcp_rms"].items()}
    report["model"] = log.meta.get("model", DEFAULT_MODEL)
    report["paper_scenario"] = is_paper_scenario(log)
    if report["paper_scenario"]:
        report["paper_table_I"] = {name: dict(zip(QUANTITIES, values))
                                   for name, values in PAPER_TABLE_I.items()}
    scales = uncertainty_scales(config)
    if scales is not None:
        report["uncertainty_scales"] = scales
    if title:
        report["title"] = title
    return report


def _ratio(a: Optional[float], b: Optional[float]) -> Optional[float]:
    if a is None or b is None or b == 0.0 or not math.isfinite(a):
        return None
    return a / b


def table_markdown(report: dict) -> str:
    """Table I laid out as in the paper; the paper's numbers beside ours only for the paper's
    scenario."""
    paper_columns = bool(report.get("paper_scenario", "paper_table_I" in report))
    lines = ["| RMS errors | Pos. (mm) | Vel. (mm/s) | Acc. (mm/s²) | ratio to Motor "
             "(pos / vel / acc) |" + (" paper: Pos. | Vel. | Acc. |" if paper_columns else ""),
             "|---|---:|---:|---:|---|" + ("---:|---:|---:|" if paper_columns else "")]
    ratios = report.get("tcp_rms_ratio_to_motor", {})
    ran = report["tcp_rms"]
    for name in [m for m in ALL_METHODS if m in ran] + [m for m in ran if m not in ALL_METHODS]:
        ours = report["tcp_rms"][name]
        r = ratios.get(name, {})
        row = PAPER_ROW_OF.get(name, name)
        paper = PAPER_TABLE_I.get(row, (None,) * 3) if row else (None,) * 3
        fmt = lambda x, d: "—" if x is None else f"{x:.{d}f}"  # noqa: E731
        lines.append(
            f"| *{name}* | {fmt(ours['pos_mm'], 3)} | {fmt(ours['vel_mm_s'], 2)} | "
            f"{fmt(ours['acc_mm_s2'], 1)} | "
            f"{' / '.join(fmt(r.get(q), 2) for q in QUANTITIES)} |"
            + (f" {fmt(paper[0], 3)} | {fmt(paper[1], 3)} | {fmt(paper[2], 3)} |"
               if paper_columns else ""))
    return "\n".join(lines)


def joint_table_markdown(report: dict) -> str:
    """Per-joint RMS position errors (whole run), in mrad."""
    names = list(report["joint_rms"])
    n = len(report["joint_rms"][names[0]]["pos_rad"])
    header = "| method | " + " | ".join(f"J{j + 1}" for j in range(n)) + " |"
    lines = [header, "|---|" + "---:|" * n]
    for name in names:
        pos = report["joint_rms"][name]["pos_rad"]
        lines.append(f"| {name} | " + " | ".join(f"{1e3 * x:.4f}" for x in pos) + " |")
    return "\n".join(lines)


def write_figures(out: Path, log: Log, estimates: MethodEstimates, report: dict, *,
                  rigid: RigidRobot, force: bool = False) -> list[str]:
    """Fig. 4-8 of the paper as PNG files in ``out``; returns their names."""
    t = log.t
    truth = truth_of(log)
    tcp_true = measured_tcp(log, rigid)
    compare = [m for m in ("Motor", "InvKine", "KKF-Online", "KKF-Offline") if m in estimates]
    tcp = {m: tcp_kinematics(rigid, estimates[m].q, estimates[m].v, estimates[m].a)
           for m in compare}
    files = []

    def save(fig, name):
        plotting.save_figure(fig, out / name, force=force)
        files.append(name)

    paths = {}
    if "q_desired" in log.channels:
        ref = tcp_kinematics(rigid, log.channels["q_desired"], log.channels["v_desired"])
        paths["Reference"] = ref.p
    paths["True"] = tcp_true.p
    for m in ("Motor", "KKF-Online", "KKF-Offline"):
        if m in tcp:
            paths[m] = tcp[m].p
    save(plotting.plot_tcp_path_yz(paths, title="Fig. 4: Y-Z plane TCP position"),
         "fig4_tcp_path_yz.png")
    errors = {m: estimates[m].q - truth.q for m in compare}
    save(plotting.plot_joint_errors(t, errors, ylabel="|error| [mrad]", scale=1e3,
                                    title="Fig. 5: load-side joint position error"),
         "fig5_joint_position_error.png")
    n = truth.q.shape[1]
    wide = [j for j in (2, 5) if j < n]  # J3 and J6: the largest ranges of motion
    vel = {m: estimates[m].v - truth.v for m in compare}
    save(plotting.plot_joint_errors(t, vel, joints=wide, ylabel="|error| [rad/s]",
                                    title="Fig. 6a: load-side joint velocity error"),
         "fig6a_joint_velocity_error.png")
    if truth.a is not None:
        acc = {m: estimates[m].a - truth.a for m in compare if estimates[m].a is not None}
        save(plotting.plot_joint_errors(t, acc, joints=wide, ylabel="|error| [rad/s²]",
                                        title="Fig. 6b: load-side joint acceleration error"),
             "fig6b_joint_acceleration_error.png")
    t0, t1 = report["stop_window_s"]
    w = (t >= t0) & (t <= t1)
    stop_paths = {"True": tcp_true.p[w]}
    for m in ("Motor", "KKF-Online", "KKF-Offline"):
        if m in tcp:
            stop_paths[m] = tcp[m].p[w]
    save(plotting.plot_tcp_axes(t[w], stop_paths,
                                title="Fig. 7: TCP on the Y and Z axes when coming to a stop"),
         "fig7_tcp_stop_yz.png")
    norms = {"pos_mm": {}, "vel_mm_s": {}}
    if tcp_true.a is not None:
        norms["acc_mm_s2"] = {}
    for m in compare:
        norms["pos_mm"][m] = 1e3 * euclidean_errors(tcp[m].p[w], tcp_true.p[w])
        norms["vel_mm_s"][m] = 1e3 * euclidean_errors(tcp[m].v[w], tcp_true.v[w])
        if "acc_mm_s2" in norms and tcp[m].a is not None:
            norms["acc_mm_s2"][m] = 1e3 * euclidean_errors(tcp[m].a[w], tcp_true.a[w])
    save(plotting.plot_error_norms(t[w], norms,
                                   title="Fig. 8: TCP estimation error when coming to a stop"),
         "fig8_tcp_stop_error.png")
    return files


def report_title(report: dict) -> str:
    """The report's first line: the scenario or log actually run."""
    scenario, model = report.get("scenario"), report.get("model", DEFAULT_MODEL)
    if scenario:
        title = f"# drake_jointest: scenario `{scenario}` on the simulated {model}"
    else:
        title = f"# drake_jointest evaluation: {report.get('title', 'a simulated log')}"
    if report.get("paper_scenario"):
        title += " — Chen & Tomizuka (2014) §V"
    return title


def uncertainty_footnote(report: dict) -> str:
    """The -Unc note, from the scales of the configuration used; '' when no -Unc method ran."""
    if not any(name.endswith("-Unc") for name in report.get("tcp_rms", {})):
        return ""
    scales = report.get("uncertainty_scales")
    if scales is None:
        return ("`-Unc`: the estimator uses scaled nominal joint stiffness and damping (§V-E); "
                "the scales were not recorded.")
    return (f"`-Unc`: the estimator uses {scales['stiffness']:g}× the nominal joint stiffness "
            f"and {scales['damping']:g}× the nominal joint damping (§V-E).")


def report_markdown(report: dict, *, figures: list[str], extra: str = "") -> str:
    """report.md: Table I (the paper's beside ours for the paper's scenario), joint errors,
    figure links."""
    t0, t1 = report["stop_window_s"]
    scenario = report.get("scenario")
    robot = (" (the estimator's twin: no errors)" if scenario == "ideal" else
             f" (scenario `{scenario}`: the nominal model plus drawn errors)" if scenario else "")
    source = ("The paper's numbers come from its experiment on the real robot (CompuGauge "
              "ground truth); ours from the simulated robot's true TCP, registered to the "
              "nominal forward kinematics at the static start as a tracker would be."
              if report.get("paper_scenario") else
              "Ground truth: the simulated robot's true TCP, registered to the nominal forward "
              "kinematics at the static start as a tracker would be.")
    parts = [
        report_title(report),
        "",
        f"Simulated robot{robot}; every estimator knows the nominal model only.",
        "",
        f"TCP estimation errors when coming to a stop (t = {t0:.3f} … {t1:.3f} s), RMS of the "
        f"Euclidean error (footnote 4). {source}",
        "",
        table_markdown(report),
        "",
    ]
    footnote = uncertainty_footnote(report)
    if footnote:
        parts += [footnote, ""]
    parts += [
        "## Load-side joint position RMS error over the whole run [mrad]",
        "",
        joint_table_markdown(report),
        "",
    ]
    if extra:
        parts += [extra, ""]
    parts += ["## Figures", ""] + [f"![{name}]({name})" for name in figures] + [""]
    return "\n".join(parts)


def write_report(out: Path, report: dict, *, figures: list[str], extra_markdown: str = "",
                 force: bool = False) -> None:
    """Writes report.json and report.md into ``out`` (atomically)."""
    write_text_atomic(out / "report.json", to_json(report), force=force)
    write_text_atomic(out / "report.md", report_markdown(report, figures=figures,
                                                          extra=extra_markdown), force=force)


def to_json(data) -> str:
    """Strict JSON: numpy scalars and arrays as numbers and lists, non-finite numbers (a
    diverged method) as null."""
    return json.dumps(_finite_or_none(data), indent=2, allow_nan=False,
                      default=_json_default) + "\n"


def _finite_or_none(x):
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_none(v) for v in x]
    if isinstance(x, np.ndarray):
        return _finite_or_none(x.tolist())
    if isinstance(x, (float, np.floating)) and not math.isfinite(float(x)):
        return None
    return x


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x)}")
