"""``drake-jointest feedback``: active damping with KKF-Online in the loop.

Runs the square path under the motor-side PD alone and under the PD plus a torque on the
estimated deflection rate N⁻¹q̇_m − q̂̇_l from the online estimator inside the same Drake
diagram (nominal and "-Unc" estimator), and writes DIR/feedback.json
({"residual_vibration_mm": {"motor_pd": x, "estimate_feedback": y,
"estimate_feedback_unc": z}, "settling_time_s": {...}, "tracking_rms_mm": {...}}) and
DIR/feedback_stop.png (the paper's Fig. 7 with both controllers); the JSON also carries
"scenario", "seed", "stable" {controller: bool} and "unstable_reason". An unstable loop is a
result of the study, not an error: it is written there (a diverged one with null metrics) and
said on stderr, and the command still exits 0.
"""

from __future__ import annotations

import argparse

from drake_jointest.commands.common import (
    add_scenario_arguments,
    load_config_or_default,
    make_say,
    scenario_from_arguments,
)
from drake_jointest.experiments.feedback import (
    FeedbackConfig,
    plot_feedback,
    run_feedback,
)
from drake_jointest.experiments.plotting import save_figure
from drake_jointest.experiments.report import to_json
from drake_jointest.fileio import check_output_dir, write_text_atomic
from drake_jointest.plant.rigid import MakeRigidRobot

DEFAULT_OUT = "jointest_out/feedback"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                        help=f"output folder (default: {DEFAULT_OUT})")
    parser.add_argument("--force", action="store_true", help="reuse a non-empty --out")
    add_scenario_arguments(parser)
    parser.add_argument("--config", default=None, metavar="FEEDBACK.yaml",
                        help="feedback configuration (FeedbackConfig fields)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    say = make_say("feedback", quiet=args.quiet)

    scenario, scenario_label = scenario_from_arguments(args)
    config = load_config_or_default(FeedbackConfig, filename=args.config)
    rigid = MakeRigidRobot(scenario.robot.model)
    config.validate("feedback", num_joints=rigid.num_joints)
    out = check_output_dir(args.out, force=args.force)
    result = run_feedback(scenario, config=config, progress=say)
    summary = {"scenario": scenario_label, "seed": scenario.seed, **result.as_json()}
    write_text_atomic(out / "feedback.json", to_json(summary), force=args.force)
    if result.logs:
        save_figure(plot_feedback(result, rigid), out / "feedback_stop.png", force=args.force)
    for name, why in result.unstable.items():
        m = result.metrics.get(name)
        if m is not None:
            say(f"{name:22s} residual {m.residual_vibration_mm:.3f} mm, settling "
                f"{m.settling_time_s:.3f} s, tracking RMS {m.tracking_rms_mm:.3f} mm")
        if why:
            say(f"{name:22s} UNSTABLE: {why}; lower feedback.damping.gain")
    say(f"wrote {out / 'feedback.json'}")
    return 0
