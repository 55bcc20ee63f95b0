"""The calibration-move study: calibrate on a log of the calibration move, estimate the path.

The square path holds the tool's orientation, so its own log leaves the accelerometer's lever
arm unidentified (README, self-calibration). :func:`calibration_move_study` simulates the same
robot twice (the scenario's path, and the path followed by the calibration move of
:class:`~drake_jointest.control.trajectory.CalibrationMoveConfig`), calibrates on each log
(from the nominal and from the -Unc config; the linear secant and, opt-in, the soft zone),
scores every calibration against the log's ``meta["truth"]`` (:func:`truth_errors`) and runs
KKF-Offline and KKF-Online on the path's log with each calibrated config.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

import numpy as np
from pydrake.math import RollPitchYaw, RotationMatrix

from drake_jointest.estimators.calibration import CalibrationConfig, CalibrationResult
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.calibration import calibrate_from_log
from drake_jointest.experiments.methods import estimate_methods
from drake_jointest.experiments.report import evaluate_study
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.scenario import Scenario, randomized
from drake_jointest.station.sim_cell import simulate

#: The calibrations of the study: (log, soft-zone fit).
CALIBRATIONS = {"path log": ("path", False), "calibration move": ("move", False),
                "calibration move, soft zone": ("move", True)}
#: The methods run with each calibrated config (as their -Cal variants).
CALIBRATED = ("KKF-Offline", "KKF-Online")


def _rotation(rpy) -> np.ndarray:
    return RotationMatrix(RollPitchYaw(np.asarray(rpy, float))).matrix()


def polar_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to M (the orthogonal factor of its polar decomposition)."""
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def truth_errors(result: CalibrationResult, truth: dict) -> dict:
    """A calibration against a simulated log's answer key: the mount's angle errors [deg] per
    roll/pitch/yaw, against the true mount and against the rotation that the true sensor's
    sensitivity K and mount make together (R_FS (K R_SF)'s nearest rotation: the antisymmetric
    part of K's cross-axis terms is a rotation no reading can tell from the mount's), the
    lever-arm error [mm], the delay error [ms] and K_J / truth per joint; with each value the
    calibration's identifiable flags."""
    rpy = np.asarray(result.mount.rpy, float)
    rpy_true = np.asarray(truth["accel_mount"]["rpy_rad"], float)
    R_FS_true = _rotation(rpy_true)
    K = np.asarray(truth.get("accel_sensitivity", np.eye(3)), float)
    R_FS_effective = polar_rotation(K @ R_FS_true.T).T
    rpy_effective = RollPitchYaw(RotationMatrix(R_FS_effective)).vector()
    return {
        "rpy_error_deg": np.degrees(rpy - rpy_true).tolist(),
        "rpy_error_vs_sensitivity_deg": np.degrees(rpy - rpy_effective).tolist(),
        "rpy_identifiable": [bool(v) for v in result.identifiable["rpy"]],
        "xyz_error_mm": (1e3 * (np.asarray(result.mount.xyz, float)
                                - np.asarray(truth["accel_mount"]["xyz_m"], float))).tolist(),
        "xyz_identifiable": [bool(v) for v in result.identifiable["xyz"]],
        "delay_error_ms": 1e3 * (result.delay_s - float(truth["accel_delay_s"])),
        "stiffness_ratio": (result.stiffness
                            / np.asarray(truth["stiffness_nm_rad"], float)).tolist(),
        "stiffness_identifiable": [bool(v) for v in result.identifiable["kappa"]],
    }


def calibration_move_study(scenario: Scenario, *, config: Optional[EstimatorConfig] = None,
                           calibrations: Optional[dict] = None,
                           starts: Sequence[str] = ("nominal", "-Unc"),
                           progress: Optional[Callable[[str], None]] = None) -> dict:
    """The study of the module doc on ``scenario`` (its path, then its path with the default
    calibration move): ``{"nominal": tcp_rms, "calibrations": {name: {start: {"truth":
    truth_errors, "tcp_rms": {method: {pos_mm, vel_mm_s, acc_mm_s2}}}}}}`` for the
    ``calibrations`` (name -> (log, soft zone); default :data:`CALIBRATIONS`) from each of
    ``starts`` ("nominal", "-Unc"), with the TCP RMS over Table I's stop window of the path's
    log."""
    say = progress or (lambda message: None)
    calibrations = CALIBRATIONS if calibrations is None else calibrations
    config = configure_for_scenario(config or EstimatorConfig(), scenario)
    say("simulating the path ...")
    logs = {"path": simulate(scenario)}
    say("simulating the path and the calibration move ...")
    with_move = scenario.with_calibration_move()
    logs["move"] = simulate(with_move)
    path = logs["path"]
    rigid = MakeRigidRobot(scenario.robot.model)
    truth = path.meta["truth"]
    base = estimate_methods(path, config,
                            methods=CALIBRATED + tuple(m + "-Unc" for m in CALIBRATED))
    table = evaluate_study(path, base.estimates, rigid=rigid, config=base.config)["tcp_rms"]
    out = {"nominal": table, "calibrations": {}}
    configs = {"nominal": config, "-Unc": config.uncertain()}
    for name, (which, soft) in calibrations.items():
        out["calibrations"][name] = {}
        for start_name in starts:
            say(f"calibrating on the {which} log ({name}, from {start_name}) ...")
            cal = calibrate_from_log(logs[which], configs[start_name],
                                     settings=CalibrationConfig(fit_soft_zone=soft))
            methods = tuple(m + "-Cal" for m in CALIBRATED)
            est = estimate_methods(path, config, methods=methods,
                                   calibrated_config={"": cal.config})
            rms = evaluate_study(path, est.estimates, rigid=rigid, config=est.config)
            out["calibrations"][name][start_name] = {
                "truth": truth_errors(cal.result, truth),
                "tcp_rms": {m: rms["tcp_rms"][m + "-Cal"] for m in CALIBRATED}}
    out["move_duration_s"] = with_move.trajectory.calibration_move.duration
    return out


def robots_study(scenario: Scenario, *, robot_seeds: Sequence[int],
                 config: Optional[EstimatorConfig] = None,
                 progress: Optional[Callable[[str], None]] = None) -> dict:
    """:func:`calibration_move_study` (the path's log and the move's, linear fit, from the
    nominal config) on robots drawn from ``scenario.distribution``
    (:func:`~drake_jointest.station.scenario.randomized`, one per seed):
    ``{"robots": {seed: study}, "summary": {calibration: {quantity: [mean, sd, max |.|]}}}``
    over the robots, for the largest lever-arm error [mm], the delay error [ms], the largest
    rotation error against the true mount and against K R_SF [deg], K_J / truth of J1-J3,
    and KKF-Offline's TCP position error [mm] with the calibrated config (and without)."""
    say = progress or (lambda message: None)
    chosen = {k: CALIBRATIONS[k] for k in ("path log", "calibration move")}
    robots = {}
    for i, seed in enumerate(robot_seeds):
        say(f"robot {i + 1}/{len(robot_seeds)} (seed {seed})")
        robots[int(seed)] = calibration_move_study(
            randomized(scenario, robot_seed=int(seed)), config=config,
            calibrations=chosen, starts=("nominal",))

    def quantities(study: dict, name: str) -> dict:
        r = study["calibrations"][name]["nominal"]
        e = r["truth"]
        return {"lever_arm_max_mm": np.abs(e["xyz_error_mm"]).max(),
                "lever_arm_identified": float(all(e["xyz_identifiable"])),
                "delay_ms": e["delay_error_ms"],
                "rotation_max_deg": np.abs(e["rpy_error_deg"]).max(),
                "rotation_vs_sensitivity_max_deg":
                    np.abs(e["rpy_error_vs_sensitivity_deg"]).max(),
                **{f"K_J{j + 1}_ratio": e["stiffness_ratio"][j] for j in range(3)},
                "kkf_offline_pos_mm": r["tcp_rms"]["KKF-Offline"]["pos_mm"],
                "kkf_offline_pos_mm_nominal": study["nominal"]["KKF-Offline"]["pos_mm"]}

    summary = {}
    for name in chosen:
        rows = [quantities(study, name) for study in robots.values()]
        summary[name] = {}
        for key in rows[0]:
            values = np.array([r[key] for r in rows])
            summary[name][key] = [float(values.mean()), float(values.std()),
                                  float(np.abs(values).max())]
    return {"robots": robots, "summary": summary}


def _joined(values, digits: int) -> str:
    return " / ".join(f"{x:.{digits}f}" for x in values)


def _tcp_cell(v: dict) -> str:
    return f"{v['pos_mm']:.3f}, {v['vel_mm_s']:.2f}, {v['acc_mm_s2']:.0f}"


def study_markdown(study: dict) -> str:
    """Two tables: each calibration against the truth, and Table I's TCP RMS with it."""
    rows = ["| calibration (start) | rpy error [deg] (vs K R_SF) | lever arm [mm] | delay "
            "[ms] | K_J / truth J1-J3 |", "|---|---|---|---|---|"]
    for name, by_start in study["calibrations"].items():
        for start, r in by_start.items():
            e = r["truth"]
            lever = _joined(e["xyz_error_mm"], 1) + ("" if all(e["xyz_identifiable"])
                                                 else " (flagged)")
            rows.append(f"| {name} ({start}) | {_joined(e['rpy_error_deg'], 2)} "
                        f"({_joined(e['rpy_error_vs_sensitivity_deg'], 2)}) | {lever} | "
                        f"{e['delay_error_ms']:+.2f} | {_joined(e['stiffness_ratio'][:3], 2)} |")
    rows += ["", "| TCP RMS on the path (pos mm, vel mm/s, acc mm/s²) | KKF-Offline | "
             "KKF-Online |", "|---|---|---|"]
    nominal = study["nominal"]
    rows.append(f"| nominal config | {_tcp_cell(nominal['KKF-Offline'])} | "
                f"{_tcp_cell(nominal['KKF-Online'])} |")
    rows.append(f"| -Unc (2x K_J, D_J) | {_tcp_cell(nominal['KKF-Offline-Unc'])} | "
                f"{_tcp_cell(nominal['KKF-Online-Unc'])} |")
    for name, by_start in study["calibrations"].items():
        for start, r in by_start.items():
            rows.append(f"| {name} ({start}) | {_tcp_cell(r['tcp_rms']['KKF-Offline'])} | "
                        f"{_tcp_cell(r['tcp_rms']['KKF-Online'])} |")
    return "\n".join(rows) + "\n"


def robots_markdown(summary: dict) -> str:
    """The robots study's summary: mean ± sd (max |.|) per calibration."""
    labels = {"lever_arm_max_mm": "largest lever-arm error [mm]",
              "lever_arm_identified": "lever arm identified (fraction of robots)",
              "delay_ms": "delay error [ms]",
              "rotation_max_deg": "largest rotation error, true mount [deg]",
              "rotation_vs_sensitivity_max_deg": "largest rotation error, K R_SF [deg]",
              "K_J1_ratio": "K_J / truth, J1", "K_J2_ratio": "K_J / truth, J2",
              "K_J3_ratio": "K_J / truth, J3",
              "kkf_offline_pos_mm": "KKF-Offline TCP position [mm], calibrated",
              "kkf_offline_pos_mm_nominal": "KKF-Offline TCP position [mm], nominal"}
    names = list(summary)
    rows = ["| mean ± sd (max abs) | " + " | ".join(names) + " |",
            "|---|" + "---|" * len(names)]
    for key, label in labels.items():
        cells = [f"{m:.3g} ± {sd:.2g} ({mx:.3g})" for m, sd, mx in
                 (summary[name][key] for name in names)]
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


__all__ = ["CALIBRATIONS", "calibration_move_study", "polar_rotation", "robots_markdown",
           "robots_study", "study_markdown", "truth_errors"]
