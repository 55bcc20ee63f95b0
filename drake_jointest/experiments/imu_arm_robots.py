"""Issue #20's target over many robots: the IMU-arm study (:mod:`.imu_arm`) on robots drawn
from the scenario's error distribution, each with its own link-IMU mount and bias errors.

One robot's table can sit on either side of 1.000 by the luck of its draw (the default
realistic arm's J4 is 1.002x KKF-Online); what a user buying IMUs wants to know is how
often, and by how much, EKF+Motor is worse. Per robot the ratio of EKF+Motor's whole-run RMS
to KKF-Online's (angle and velocity, per joint), and over the robots the mean, sd, worst
and the fraction of robots where the ratio is at most 1, with the fused filter's NEES
coverage.

    python scripts/imu_arm_study.py --robots 12 --out DIR
"""

from typing import Callable, Optional, Sequence

import numpy as np

from drake_jointest.experiments.imu_arm import (
    IMU_ERRORS_SEED,
    imu_arm_scenario,
    score_methods,
)
from drake_jointest.station.scenario import Scenario, randomized

#: The methods of the robots study: the target's pair and the motor side alone.
ROBOTS_METHODS = ("Motor", "KKF-Online", "EKF+Motor")
#: The ratios reported: (numerator, denominator).
ROBOTS_RATIOS = (("EKF+Motor", "KKF-Online"), ("KKF-Online", "Motor"))


def robot_imu_scenario(scenario: Scenario, *, robot_seed: int) -> Scenario:
    """``scenario`` as robot ``robot_seed`` of its distribution
    (:func:`~drake_jointest.station.scenario.randomized`) with link IMUs whose mount and bias
    errors are drawn with ``IMU_ERRORS_SEED + robot_seed`` (:func:`.imu_arm.imu_arm_scenario`);
    the noise seed is the scenario's."""
    return imu_arm_scenario(randomized(scenario, robot_seed=robot_seed),
                            errors_seed=IMU_ERRORS_SEED + robot_seed)


def ratio_summary(ratios: np.ndarray) -> dict:
    """Over the robots (rows) of ``ratios`` (robots, joints): per joint the mean, sd (ddof
    1; 0 for one robot), worst (largest) and the fraction of robots at most 1."""
    r = np.asarray(ratios, dtype=float)
    sd = r.std(axis=0, ddof=1) if r.shape[0] > 1 else np.zeros(r.shape[1])
    return {"mean": r.mean(axis=0).tolist(), "sd": sd.tolist(), "max": r.max(axis=0).tolist(),
            "fraction_at_most_1": np.mean(r <= 1.0, axis=0).tolist()}


def robots_study(scenario: Scenario, *, robot_seeds: Sequence[int],
                 methods: Sequence[str] = ROBOTS_METHODS,
                 progress: Optional[Callable[[str], None]] = None) -> dict:
    """:func:`.imu_arm.score_methods` on one simulated log per robot
    (:func:`robot_imu_scenario`, ``scenario``'s trajectory and duration):
    ``{"robots": {seed: scores}, "ratios": {"A/B": {"angle": summary, "velocity":
    summary}}, "nees_inside_95_min": per joint}``, the summaries of :func:`ratio_summary`
    for the :data:`ROBOTS_RATIOS` whose methods ran; ``nees_inside_95_min`` is the lowest
    coverage of EKF+Motor's angle NEES over the robots (None without EKF+Motor)."""
    from drake_jointest.station.sim_cell import simulate
    say = progress or (lambda message: None)
    robots = {}
    for i, seed in enumerate(robot_seeds):
        say(f"robot {i + 1}/{len(robot_seeds)} (seed {seed})")
        log = simulate(robot_imu_scenario(scenario, robot_seed=int(seed)))
        robots[int(seed)] = score_methods(log, methods=methods)
    ratios = {}
    for a, b in ROBOTS_RATIOS:
        if a not in methods or b not in methods:
            continue
        per = {key: np.array([np.divide(s["joints"][a][key], s["joints"][b][key])
                              for s in robots.values()])
               for key in ("rms_deg", "rms_v_deg_s")}
        ratios[f"{a}/{b}"] = {"angle": ratio_summary(per["rms_deg"]),
                              "velocity": ratio_summary(per["rms_v_deg_s"])}
    nees = [s["ekf_motor_nees_inside_95"] for s in robots.values()
            if "ekf_motor_nees_inside_95" in s]
    return {"robots": robots, "ratios": ratios,
            "nees_inside_95_min": np.min(nees, axis=0).tolist() if nees else None}


def robots_markdown(study: dict) -> str:
    """One table per ratio: per joint mean ± sd (worst) and the robots at most 1."""
    count = len(study["robots"])
    lines = []
    for name, by_kind in study["ratios"].items():
        n = len(by_kind["angle"]["mean"])
        lines += [f"{name} over {count} robots, whole-run RMS: mean ± sd (worst); robots "
                  f"at most 1", "",
                  "| | " + " | ".join(f"J{j + 1}" for j in range(n)) + " |",
                  "|---|" + "---:|" * n]
        for kind, s in by_kind.items():
            cells = [f"{m:.3f} ± {sd:.3f} ({mx:.3f}); {round(f * count)}/{count}"
                     for m, sd, mx, f in zip(s["mean"], s["sd"], s["max"],
                                             s["fraction_at_most_1"])]
            lines.append(f"| {kind} | " + " | ".join(cells) + " |")
        lines.append("")
    if study["nees_inside_95_min"] is not None:
        lines.append("EKF+Motor angle NEES inside its 95 % band, lowest over the robots: "
                     + ", ".join(f"{x:.3f}" for x in study["nees_inside_95_min"]) + "\n")
    return "\n".join(lines)


__all__ = ["ROBOTS_METHODS", "ROBOTS_RATIOS", "ratio_summary", "robot_imu_scenario",
           "robots_markdown", "robots_study"]
