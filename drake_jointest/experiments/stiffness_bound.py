"""How close to the catalogue K_J a calibration could come if it saw the deflection itself.

The calibration (:mod:`drake_jointest.estimators.calibration`) sees each joint's deflection only
through the end-effector accelerometer, summed over the joints and low-passed with the
reading. This study removes that limit to find the next one: on a simulated log it takes the
*true* deflection δ = θ − q_l (the rough estimate's sign, eq. 3) and fits the reducer's curve
to the torque that the motor side passes to the gear, N r = K̂_J δ̂ + D̂_J δ̂̇ (eq. 3 read
backwards from the rough estimate δ̂ of the nominal drives):

- ``secant``: one K through the origin, δ = N r / K (what a linear model fits);
- ``reducer``: the plant's own reducer law (:class:`~drake_jointest.plant.errors.ReducerLaw`:
  dead band b, soft zone r K_J up to δ_t, stiff rate K_J, Dahl hysteresis ±H with the plant's
  reversal stiffness) plus D_J δ̇;
- ``reducer_motor_terms``: the same with linear corrections of eq. (3)'s motor-side model
  profiled out (N q̈_m, N tanh(q̇_m / v_s), N q̇_m, a constant: the inertia, Coulomb and
  viscous friction the nominal drives get wrong).

It is an optimistic bound, not an estimator: the deflection is the simulator's and the curve's
form is the plant's. Where even it misses the catalogue K_J, the torque signal is the limit;
where it meets it and the accelerometer's fit does not, the accelerometer's view of the
deflection is (README, self-calibration).
"""

from typing import Callable, Optional, Sequence

import numpy as np
from scipy.optimize import least_squares
from scipy.special import expit

from drake_jointest.estimators.calibration import CalibrationConfig
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.estimators.rough import MotorSideRoughEstimator
from drake_jointest.logs.format import Log
from drake_jointest.plant.errors import PlantErrors, ReducerLaw
from drake_jointest.station.estimation_diagram import (
    configure_for_log,
    estimate_from_log,
)
from drake_jointest.station.scenario import Scenario, randomized
from drake_jointest.validation import ConfigError

#: The fits' starting points: (ln K/K̂_J, logit r, ln δ_t, ln b, ln H) — several, since the
#: dead band and the soft zone trade against each other.
_STARTS = ((0.0, 0.0, np.log(3e-4), np.log(5e-5), np.log(20.0)),
           (0.2, -0.5, np.log(2e-4), np.log(1e-5), np.log(50.0)),
           (-0.3, 0.5, np.log(5e-4), np.log(1e-4), np.log(10.0)))


def reducer_law(p: np.ndarray, *, nominal_stiffness: float) -> ReducerLaw:
    """The one-joint law of fit parameters ``p`` = (ln K/K̂_J, logit r, ln δ_t, ln b, ln H):
    the plant's own (:meth:`PlantErrors.reducer`, its default reversal stiffness), with the
    hysteresis torque H = K w / 2 given for the loop's width w."""
    K = float(nominal_stiffness * np.exp(p[0]))
    return PlantErrors(backlash_rad=[float(np.exp(p[3]))], softening_ratio=[float(expit(p[1]))],
                       softening_deflection_rad=[float(np.exp(p[2]))],
                       hysteresis_rad=[2.0 * float(np.exp(p[4])) / K]).reducer(np.array([K]))


def fit_reducer(*, deflection: np.ndarray, torque: np.ndarray, regressors: np.ndarray,
                nominal_stiffness: float) -> tuple[ReducerLaw, float]:
    """The reducer law whose torque along ``deflection`` (T,) best matches ``torque`` (T,)
    with the columns of ``regressors`` (T, m) profiled out by linear least squares; returns
    (law, residual RMS [N m])."""
    deflection = np.asarray(deflection, float)[:, None]

    def residual(p):
        r = torque - reducer_law(p, nominal_stiffness=nominal_stiffness).torque_history(
            deflection)[:, 0]
        c, *_ = np.linalg.lstsq(regressors, r, rcond=None)
        return r - regressors @ c

    best = min((least_squares(residual, np.array(p0), diff_step=1e-4) for p0 in _STARTS),
               key=lambda s: s.cost)
    return (reducer_law(best.x, nominal_stiffness=nominal_stiffness),
            float(np.sqrt(2.0 * best.cost / torque.size)))


def stiffness_bound(log: Log, config: Optional[EstimatorConfig] = None, *,
                    joints: int = 3) -> dict:
    """The three fits (module doc) on the first ``joints`` joints of a simulated ``log`` with
    ground truth: ``{"secant" | "reducer" | "reducer_motor_terms": K / truth per joint,
    "residual_nm": {fit: RMS per joint}, "reducer_fit": {K, r, delta_t, b, H per joint}}``."""
    if not log.has_ground_truth or "truth" not in log.meta:
        raise ConfigError("the stiffness bound needs a simulated log with ground truth "
                          "(q_motor, q_load) and meta['truth']")
    start, _ = configure_for_log(config or EstimatorConfig(), log, adopt_model=True)
    drives = start.nominal_drives()
    N = np.asarray(drives.gear_ratio, float)
    K0 = np.asarray(drives.joint_stiffness, float)
    D0 = np.asarray(drives.joint_damping, float)
    h = float(log.sample_period)
    q_rough = estimate_from_log(log, start, prefilter=False).outputs["q_rough"]
    d_rough = log.channel("motor_position") / N - q_rough
    torque = K0 * d_rough + D0 * np.gradient(d_rough, h, axis=0)           # N r, eq. (3)
    delta = log.channel("q_motor") / N - log.channel("q_load")
    v_m = np.gradient(log.channel("motor_position"), h, axis=0)
    a_m = np.gradient(v_m, h, axis=0)
    # eq. (3)'s own smooth sign: v_s at the motor as the rough stage has it (N times the
    # link-side scale when that is set, the default).
    v_s = MotorSideRoughEstimator(config=start.rough, time_step=h,
                                  model=start.model).kernel_arguments().v_scale
    truth = np.asarray(log.meta["truth"]["stiffness_nm_rad"], float)
    out = {"secant": [], "reducer": [], "reducer_motor_terms": [],
           "residual_nm": {"reducer": [], "reducer_motor_terms": []},
           "reducer_fit": {k: [] for k in ("K", "r", "delta_t", "b", "H")}}
    for j in range(joints):
        x, y = delta[:, j], torque[:, j]
        out["secant"].append(float((x @ y) / (x @ x) / truth[j]))
        rate = np.gradient(x, h)[:, None]
        motor = np.stack([N[j] * a_m[:, j], N[j] * np.tanh(v_m[:, j] / v_s[j]),
                          N[j] * v_m[:, j], np.ones_like(x)], axis=1)
        for name, columns in (("reducer", rate), ("reducer_motor_terms",
                                                  np.hstack([rate, motor]))):
            law, rms = fit_reducer(deflection=x, torque=y, regressors=columns,
                                   nominal_stiffness=K0[j])
            out[name].append(float(law.stiffness[0] / truth[j]))
            out["residual_nm"][name].append(rms)
            if name == "reducer_motor_terms":
                fit = out["reducer_fit"]
                fit["K"].append(float(law.stiffness[0]))
                fit["r"].append(float(law.soft_stiffness[0] / law.stiffness[0]))
                fit["delta_t"].append(float(law.soft_deflection[0]))
                fit["b"].append(float(law.backlash[0]))
                fit["H"].append(float(law.hysteresis_torque[0]))
    return out


#: The fits of one robot's K_J in the study, in its table's order: the bound's three, then the
#: accelerometer's (``calibrate`` on the same log, linear and ``--soft-zone``).
FITS = ("secant", "reducer", "reducer_motor_terms", "accelerometer", "accelerometer_soft_zone")


def robots_stiffness_study(scenario: Scenario, *, robot_seeds: Sequence[int],
                           config: Optional[EstimatorConfig] = None, joints: int = 3,
                           progress: Optional[Callable[[str], None]] = None) -> dict:
    """On each robot drawn from ``scenario`` (robot k = ``randomized(scenario,
    robot_seed=k)``): :func:`stiffness_bound` on its log, and the accelerometer's calibration
    of the same log, linear and with the soft zone (K / truth and its standard error / truth).
    ``{"robots": {seed: {fit: K / truth, "<fit>_std": ..., "bound": ...}}, "summary":
    {fit: {"mean", "sd", "within_15_percent"} per joint}}``."""
    from drake_jointest.experiments.calibration import calibrate_from_log
    from drake_jointest.station.sim_cell import simulate

    say = progress or (lambda message: None)
    config = config or EstimatorConfig()
    robots = {}
    for i, seed in enumerate(robot_seeds):
        say(f"robot {i + 1}/{len(robot_seeds)} (seed {seed}): simulating ...")
        log = simulate(randomized(scenario, robot_seed=int(seed)))
        truth = np.asarray(log.meta["truth"]["stiffness_nm_rad"], float)[:joints]
        say("  the bound (true deflection) ...")
        bound = stiffness_bound(log, config, joints=joints)
        row = {name: bound[name] for name in FITS[:3]}
        for name, soft in (("accelerometer", False), ("accelerometer_soft_zone", True)):
            say(f"  calibrating ({name}) ...")
            result = calibrate_from_log(log, config,
                                        settings=CalibrationConfig(fit_soft_zone=soft)).result
            row[name] = (np.asarray(result.stiffness[:joints]) / truth).tolist()
            row[name + "_std"] = (np.asarray(result.std["stiffness"][:joints]) / truth).tolist()
        row["bound"] = bound
        robots[int(seed)] = row
    return {"robots": robots, "summary": summarize(robots)}


def summarize(robots: dict) -> dict:
    """Per fit of :data:`FITS` and joint over the robots' rows: mean and sd of K / truth, on
    how many robots it is within 15 % of the truth, and the mean standard error where the fit
    has one (``"<fit>_std"``)."""
    summary = {}
    for name in FITS:
        values = np.array([r[name] for r in robots.values()])
        summary[name] = {"mean": values.mean(axis=0).tolist(), "sd": values.std(axis=0).tolist(),
                         "within_15_percent": np.sum(np.abs(values - 1.0) <= 0.15,
                                                     axis=0).tolist()}
        if all(name + "_std" in r for r in robots.values()):
            stds = np.array([r[name + "_std"] for r in robots.values()])
            summary[name]["mean_std"] = stds.mean(axis=0).tolist()
    return summary


def stiffness_markdown(study: dict) -> str:
    """The study's summary as a table: per fit and joint, mean ± sd of K / truth (the fit's
    mean standard error in brackets) and on how many robots it is within 15 %."""
    labels = {"secant": "true deflection, one K through the origin",
              "reducer": "true deflection, the plant's reducer law",
              "reducer_motor_terms": "the same + eq. (3)'s motor-side terms",
              "accelerometer": "the accelerometer (`calibrate`)",
              "accelerometer_soft_zone": "the accelerometer (`calibrate --soft-zone`)"}
    summary = study["summary"]
    count = len(study["robots"])
    joints = len(summary["secant"]["mean"])
    rows = ["| K_J / truth, mean ± sd (mean std. error) [within 15 %] | "
            + " | ".join(f"J{j + 1}" for j in range(joints)) + " |",
            "|---|" + "---|" * joints]
    for name, label in labels.items():
        s = summary[name]
        cells = []
        for j in range(joints):
            std = f" ({s['mean_std'][j]:.2f})" if "mean_std" in s else ""
            cells.append(f"{s['mean'][j]:.2f} ± {s['sd'][j]:.2f}{std} "
                         f"[{s['within_15_percent'][j]}/{count}]")
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n"


__all__ = ["FITS", "fit_reducer", "reducer_law", "robots_stiffness_study", "stiffness_bound",
           "stiffness_markdown", "summarize"]
