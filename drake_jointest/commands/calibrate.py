"""``drake-jointest calibrate``: the accelerometer mount, bias, scale and delay and K_J, D_J
per joint from an ordinary log (issue #15; method in drake_jointest.estimators.calibration).

Writes DIR/calibration.json (the keys of a simulated log's ``meta["truth"]``, each with its
value, standard error and whether this log identifies it), DIR/estimator.yaml (the starting
estimator config with the identified values, for ``estimate --config``) and DIR/residuals.png
(the accelerometer residuals before and after). ``--soft-zone`` fits each reducer's soft
zone with its stiff rate (``CalibrationConfig.fit_soft_zone``: opt-in, module doc of
drake_jointest.estimators.calibration.batch).
"""

import argparse
import json
import sys
from pathlib import Path

from drake_jointest.commands.blas_threads import limit_scipy_blas_threads
from drake_jointest.commands.common import (
    check_out_file,
    load_config_or_default,
    make_say,
)
from drake_jointest.config import dump_config
from drake_jointest.estimators.calibration import CalibrationConfig
from drake_jointest.estimators.load_side import EstimatorConfig, estimator_input_ports
from drake_jointest.experiments.calibration import calibrate_from_log
from drake_jointest.experiments.calibration_report import write_residual_figure
from drake_jointest.fileio import write_text_atomic
from drake_jointest.logs.format import load_log
from drake_jointest.validation import ConfigError

OUTPUTS = ("calibration.json", "estimator.yaml", "residuals.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--log", required=True, metavar="LOG.npz", help="sensor log")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help=f"output folder (created if missing): {', '.join(OUTPUTS)}")
    parser.add_argument("--config", default=None, metavar="EST.yaml",
                        help="starting estimator configuration (default: the paper's §V-B "
                             "settings with the log's mount and nominal drives)")
    parser.add_argument("--soft-zone", action="store_true",
                        help="fit each reducer's soft zone (δ = τ/K_J + c tanh(τ/T_t)): K_J is "
                             "then the stiff rate, and estimator.yaml takes c, T_t where the "
                             "log identifies them (default: the linear secant)")
    parser.add_argument("--force", action="store_true", help="overwrite existing outputs")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} exists and is not a folder")
    # The folder is made by the first write (atomic_output), so a refusal leaves none.
    for name in OUTPUTS:  # every refusal before the long computation
        check_out_file(out / name, force=args.force, inputs=(args.log, args.config))
    config = load_config_or_default(EstimatorConfig, filename=args.config)
    log = load_log(args.log, required=estimator_input_ports(config))
    say = make_say("calibrate", quiet=args.quiet)
    limit_scipy_blas_threads()  # the fit's SVDs: one thread of SciPy's BLAS, same bits (demo)
    settings = CalibrationConfig(fit_soft_zone=args.soft_zone)
    cal = calibrate_from_log(log, config, adopt_model=not args.config, settings=settings,
                             progress=say)
    record = cal.result.as_json()
    record["log"] = str(args.log)
    write_text_atomic(out / "calibration.json", json.dumps(record, indent=2) + "\n",
                      force=args.force)
    write_text_atomic(out / "estimator.yaml", dump_config(cal.config), force=args.force)
    write_residual_figure(out / "residuals.png", cal.result, force=args.force)
    if not args.quiet:
        print(f"wrote {', '.join(str(out / name) for name in OUTPUTS)}", file=sys.stderr)
    return 0
