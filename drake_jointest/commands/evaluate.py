"""``drake-jointest evaluate``: what the estimates of a log say, with or without ground truth.

With ground truth (a simulated log): joint-space RMS errors per method and joint, and the TCP
errors of the forward kinematics of the estimates (Euclidean distance, footnote 4 of the
paper) when coming to a stop (Table I) and over the whole run, as DIR/report.json,
DIR/report.md and Fig. 4-8.

Without (a real robot's log): the figures and consistency checks of
:mod:`drake_jointest.experiments.log_report` — load-side angles and deflections against the
motor side, the TCP path by nominal forward kinematics, the accelerometer residual, the KKF's
normalized innovations — in the same files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from drake_jointest.commands.common import add_log_arguments
from drake_jointest.config import load_config
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.report import (
    evaluate_study,
    write_figures,
    write_report,
)
from drake_jointest.fileio import staged_output_dir
from drake_jointest.logs.estimates import read_estimates_file
from drake_jointest.logs.reader import read_sensor_log
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError, DataError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, log_help="the sensor log the estimates were made from (ground "
                                       "truth optional)")
    parser.add_argument("--estimates", required=True, metavar="EST.npz",
                        help="estimates (from `estimate`)")
    parser.add_argument("--out", required=True, metavar="DIR", help="report folder")
    parser.add_argument("--force", action="store_true",
                        help="reuse a non-empty --out: the report there is replaced (the "
                             "report.* and *.png this run does not write are removed)")


def estimator_config(meta: dict) -> EstimatorConfig | None:
    """The estimator configuration an estimates file records, or None."""
    text = meta.get("config")
    if not isinstance(text, str):
        return None
    try:
        return load_config(EstimatorConfig, data=text)
    except ConfigError:
        return None


#: What a report folder holds: an earlier report's files this run does not rewrite are
#: removed with --force (a figure of the other kind of log).
REPORT_FILES = ("report.*", "*.png")


def run(args: argparse.Namespace) -> int:
    log = read_sensor_log(args.log, columns=args.columns, topics=args.topics, allow_gaps=True,
                          allow_nonfinite=True, sanity_checks=False)
    file = read_estimates_file(args.estimates)
    estimates = file.estimates
    if estimates.t.shape != log.t.shape or not np.allclose(estimates.t, log.t, atol=1e-9):
        raise DataError(f"{args.estimates} is not on the time grid of {args.log} "
                        f"({estimates.t.shape[0]} vs {log.t.shape[0]} samples)")
    config = estimator_config(file.meta)
    model = config.model if config is not None else log.meta.get("model", "fanuc_m16ib20")
    rigid = MakeRigidRobot(model)
    title = Path(args.log).name
    with staged_output_dir(args.out, force=args.force, stale=REPORT_FILES) as stage:
        if log.has_ground_truth:
            report = evaluate_study(log, estimates, rigid=rigid, config=config, title=title)
            figures = write_figures(stage, log, estimates, report, rigid=rigid,
                                    force=args.force)
            write_report(stage, report, figures=figures, force=args.force)
        else:
            _write_log_report(stage, log, file, config, rigid, title, force=args.force)
    print(f"wrote {args.out}/report.json", file=sys.stderr)
    return 0


def _write_log_report(out: Path, log, file, config, rigid, title: str, *, force: bool) -> None:
    from drake_jointest.experiments.log_report import (
        evaluate_without_truth,
        write_log_figures,
        write_log_report,
    )
    from drake_jointest.plant.drives import load_drive_parameters
    from drake_jointest.station.estimation_diagram import log_accel_mount

    if "motor_position" not in log.channels:
        raise DataError(f"{title}: no motor_position channel: nothing to compare the "
                        f"estimates with")
    if config is not None:
        gear_ratio = config.nominal_drives().gear_ratio
        mount = config.idk.accel or log_accel_mount(log)
    else:
        gear_ratio = load_drive_parameters(log.meta.get("model", "fanuc_m16ib20")).gear_ratio
        mount = log_accel_mount(log)
    report, arrays = evaluate_without_truth(log, file.estimates, rigid=rigid,
                                            gear_ratio=np.asarray(gear_ratio, float),
                                            mount=mount, diagnostics=file.diagnostics)
    report["title"] = title
    report["model"] = rigid_model_name(config, log)
    figures = write_log_figures(out, log, file.estimates, arrays, force=force)
    write_log_report(out, report, figures=figures, force=force)


def rigid_model_name(config, log) -> str:
    return config.model if config is not None else log.meta.get("model", "fanuc_m16ib20")
