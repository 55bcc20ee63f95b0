"""``drake-jointest imu-demo``: the gimbal experiment of Wang, Chen & Tomizuka (2013), §4.

Writes ``DIR/report.json`` (Table 2: ``joint_rms_deg`` and ``joint_peak_deg`` per method EKF,
GYRO, ACC, UKF, and the ``scenario``), ``DIR/report.md`` (Table 2 beside the paper's) and
figures like Fig. 3-6 (estimate vs truth, errors vs time).
"""

from __future__ import annotations

import argparse
import json

from drake_jointest.commands.common import add_limit_arguments
from drake_jointest.experiments.imu_gimbal import (
    SCENARIOS,
    ImuExperimentConfig,
    imu_errors_report,
    report_markdown,
    run_imu_experiment,
    write_gimbal_figures,
)
from drake_jointest.fileio import staged_output_dir, write_text_atomic
from drake_jointest.station.budget import check_budget, imu_run_budget, resource_limits
from drake_jointest.validation import ConfigError, require_positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder (must be empty or absent)")
    parser.add_argument("--force", action="store_true", help="reuse a non-empty --out")
    parser.add_argument("--seed", type=int, default=0, metavar="N",
                        help="motion and sensor-noise seed")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds")
    parser.add_argument("--scenario", choices=SCENARIOS, default="realistic",
                        help="realistic: drawn IMU errors, filter from the data sheet and the "
                             "static start (default); ideal: the estimator's twin")
    add_limit_arguments(parser)


def run(args: argparse.Namespace) -> int:
    require_positive("--duration", args.duration)
    # numpy's SeedSequence refuses a negative seed deep in the run; say it here, as demo does.
    if args.seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {args.seed!r}")
    check_budget(imu_run_budget(args.duration),
                 resource_limits(max_memory_gb=getattr(args, "max_memory_gb", None),
                                 max_hours=getattr(args, "max_hours", None)),
                 shorten="--duration")
    with staged_output_dir(args.out, force=args.force) as out:
        results = run_imu_experiment(ImuExperimentConfig(scenario=args.scenario),
                                     seed=args.seed, duration_s=args.duration)
        figures = write_gimbal_figures(results, out, force=args.force)
        report = {"joint_rms_deg": results.joint_rms_deg,
                  "joint_peak_deg": results.joint_peak_deg, "scenario": results.scenario,
                  "seed": args.seed, "duration_s": args.duration,
                  "evaluated_from_s": results.t_start_s, "figures": figures,
                  "truth": "exact plant joint angles",
                  "imu_errors": imu_errors_report(results.imu_errors)}
        write_text_atomic(out / "report.json", json.dumps(report, indent=2) + "\n",
                          force=args.force)
        write_text_atomic(out / "report.md", report_markdown(
            results, seed=args.seed, duration_s=args.duration), force=args.force)
    for method, rms in results.joint_rms_deg.items():
        print(f"{method:5s} rms [deg] " + " ".join(f"{x:6.2f}" for x in rms)
              + "   peak " + " ".join(f"{x:6.2f}" for x in results.joint_peak_deg[method]))
    return 0
