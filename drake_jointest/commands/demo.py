"""``drake-jointest demo``: Chen & Tomizuka (2014) §V end to end, in one command.

Simulates the square-path experiment on the elastic FANUC M-16iB/20, runs Motor, InvKine,
KKF-Online and KKF-Offline and their -Unc variants (2x nominal K_J, D_J), and writes
DIR/report.json, DIR/report.md (Table I), Fig. 4-8 as PNG, the log, the estimates, and a
standalone HTML animation of the true robot with the estimates as ghosts.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from drake_jointest.commands.blas_threads import limit_scipy_blas_threads
from drake_jointest.commands.common import (
    add_scenario_arguments,
    load_config_or_default,
    make_say,
    scenario_from_arguments,
)
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.animation import write_animation_html
from drake_jointest.experiments.calibration import calibrate_from_log
from drake_jointest.experiments.calibration_report import (
    calibration_markdown,
    write_residual_figure,
)
from drake_jointest.experiments.methods import (
    CALIBRATED_METHODS,
    METHODS,
    estimate_methods,
)
from drake_jointest.experiments.report import (
    evaluate_study,
    write_figures,
    write_report,
)
from drake_jointest.fileio import staged_output_dir
from drake_jointest.logs.estimates import save_estimates
from drake_jointest.logs.format import save_log
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.sim_cell import print_progress, simulate

DEFAULT_OUT = "jointest_out/demo"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                        help=f"output folder (default: {DEFAULT_OUT}); refused if it exists "
                             "and is not empty, unless --force")
    parser.add_argument("--force", action="store_true", help="reuse a non-empty --out")
    add_scenario_arguments(parser)
    parser.add_argument("--config", default=None, metavar="EST.yaml",
                        help="estimator configuration (default: the paper's §V-B settings)")
    parser.add_argument("--no-animation", action="store_true",
                        help="skip the HTML animation")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    say = make_say("demo", quiet=args.quiet)

    # Everything that can be refused is checked before the simulation starts.
    scenario, name = scenario_from_arguments(args)
    config = configure_for_scenario(
        load_config_or_default(EstimatorConfig, filename=args.config), scenario)
    # The two calibrations' SVDs: one thread of SciPy's BLAS is ~4x less CPU here, same bits.
    limit_scipy_blas_threads()
    with staged_output_dir(args.out, force=args.force) as stage:
        report = _run_study(args, scenario, name, config, stage, say)
    _summary(args, report, say)
    return 0


def _run_study(args, scenario, name: str, config, out: Path, say) -> dict:
    """Simulates, estimates, evaluates and writes everything into ``out`` (a staging folder:
    the caller moves the files into --out once all of them are written)."""
    start = time.perf_counter()

    say(f"simulating the square path on the {name} robot (seed {scenario.seed}) ...")
    log = simulate(scenario, progress=None if args.quiet else print_progress)
    save_log(out / "log.npz", log, force=args.force)
    # Self-calibration on this log (issue #15), from the nominal and from the -Unc config.
    say("calibrating on the log (from the nominal and the -Unc config) ...")
    calibrations = {"": calibrate_from_log(log, config),
                    "-Unc": calibrate_from_log(log, config.uncertain())}
    say(f"estimating: {', '.join(METHODS + CALIBRATED_METHODS)}")
    result = estimate_methods(log, config, methods=METHODS + CALIBRATED_METHODS,
                              calibrated_config={k: c.config for k, c in calibrations.items()},
                              progress=lambda m: say(f"  {m}"))
    save_estimates(out / "estimates.npz", result.estimates, meta={"config": config},
                   force=args.force)
    say("evaluating and drawing Fig. 4-8 ...")
    rigid = MakeRigidRobot(scenario.robot.model)
    report = evaluate_study(log, result.estimates, rigid=rigid, config=result.config)
    report["scenario"] = name
    report["seed"] = scenario.seed
    report["em"] = {suffix or "nominal": {"iterations": r.em.iterations, "status": r.em.status,
                                          "loglik": r.em.loglik.tolist()}
                    for suffix, r in result.offline.items()}
    figures = write_figures(out, log, result.estimates, report, rigid=rigid, force=args.force)
    if not args.no_animation:
        say("writing the HTML animation ...")
        write_animation_html(
            out / "animation.html", model=scenario.robot.model, t=log.t,
            q_true=log.channel("q_load"),
            ghosts={"KKF_Offline": result.estimates["KKF-Offline"].q,
                    "Motor": result.estimates["Motor"].q},
            exaggeration=30.0, force=args.force)
    report["wall_time_s"] = time.perf_counter() - start
    report["calibration"] = {k or "nominal": c.result.as_json() for k, c in calibrations.items()}
    figures.append(write_residual_figure(out / "calibration_residuals.png",
                                         calibrations[""].result, force=args.force).name)
    write_report(out, report, figures=figures, force=args.force,
                 extra_markdown=calibration_markdown(report))
    return report


def _summary(args, report: dict, say) -> None:
    say(f"done in {report['wall_time_s']:.1f} s: {Path(args.out) / 'report.md'}")
    if not args.quiet:
        ratios = report.get("tcp_rms_ratio_to_motor", {})
        for name in ("KKF-Offline", "KKF-Online", "InvKine"):
            r = ratios.get(name)
            if r:
                print(f"{name:12s} TCP RMS / Motor: pos {r['pos_mm']:.2f}, vel "
                      f"{r['vel_mm_s']:.2f}, acc {r['acc_mm_s2']:.2f}", file=sys.stderr)
