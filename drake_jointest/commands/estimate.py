"""``drake-jointest estimate``: run the estimators on a sensor log, write every estimate.

The causal stages run through the same Drake diagram as next to the simulated robot (a
LogPlayback exports the sensor-bus ports), then the offline smoother/EM runs on their outputs.
The log is validated first (channels, shapes, timestamps, rate); gaps and non-finite samples
are refused unless allowed, and then recorded in the output's metadata. A CSV export
(``--columns MAP.yaml``) or a ROS bag (``--topics MAP.yaml``) is read by the ``import`` path;
the unit sanity checks run at load unless ``--no-sanity-checks``.
"""

from __future__ import annotations

import argparse
import sys

from drake_jointest.commands.common import (
    add_limit_arguments,
    add_log_arguments,
    check_log_budget,
    check_out_file,
    load_config_or_default,
    make_say,
)
from drake_jointest.estimators.load_side import (
    SENSOR_PORTS,
    EstimatorConfig,
    estimator_input_ports,
)
from drake_jointest.experiments.imu_arm import IMU_METHODS
from drake_jointest.experiments.methods import (
    ALL_METHODS,
    KKF_DIAGNOSTICS,
    NOMINAL_METHODS,
    estimate_methods,
    method_groups,
    parse_methods,
)
from drake_jointest.logs.estimates import EstimatesWriter
from drake_jointest.logs.reader import read_sensor_log


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, log_help="sensor log, a CSV export (with --columns) or a ROS bag "
                                       "(with --topics)")
    parser.add_argument("--no-sanity-checks", action="store_true",
                        help="skip the unit sanity checks at load")
    parser.add_argument("--config", default=None, metavar="EST.yaml",
                        help="estimator configuration (default: the paper's §V-B settings)")
    parser.add_argument("--methods", default=",".join(NOMINAL_METHODS),
                        help="comma-separated methods (default: %(default)s; add "
                             "KKF-Online-Paper, the -Unc variants or the link-IMU methods by "
                             "name; for a calibrated estimator, --config DIR/estimator.yaml "
                             "from `calibrate`)")
    parser.add_argument("--out", required=True, metavar="EST.npz", help="estimates file")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="expected sampling rate; a log at another rate is refused")
    parser.add_argument("--allow-gaps", action="store_true",
                        help="accept gaps in the timestamps (held over by the playback)")
    parser.add_argument("--allow-nonfinite", action="store_true",
                        help="accept isolated non-finite samples (estimators skip them)")
    parser.add_argument("--quiet", action="store_true")
    add_limit_arguments(parser)


def run(args: argparse.Namespace) -> int:
    check_out_file(args.out, force=args.force, suffix=".npz",
                   inputs=(args.log, args.config, args.columns, args.topics))
    methods = parse_methods(args.methods)
    config_in = load_config_or_default(EstimatorConfig, filename=args.config)
    say = make_say("estimate", quiet=args.quiet)
    log = read_sensor_log(args.log, columns=args.columns, topics=args.topics,
                          required=estimator_input_ports(config_in),
                          expected_rate_hz=args.rate,
                          allow_gaps=args.allow_gaps, allow_nonfinite=args.allow_nonfinite,
                          sanity_checks=not args.no_sanity_checks,
                          channels=log_channels(methods, config_in), say=say)
    check_log_budget(args, num_samples=log.num_samples, methods=methods)
    say_once = _once(say)  # each group's configure_for_log says the same notes
    em: dict = {}
    written = []
    # One group of methods at a time, each written before the next runs: a long log holds
    # one group's estimates in memory, not every method's (the file is renamed into place at
    # the end, so an error leaves no partial file).
    with EstimatesWriter(args.out, t=log.t, force=args.force) as writer:
        for group in method_groups(methods):
            # An explicit config must name the log's model; without one the log's model is
            # used.
            result = estimate_methods(log, config_in, methods=group,
                                      adopt_model=not args.config, progress=say_once)
            writer.add(result.estimates, diagnostics=kkf_diagnostics(result))
            written += result.estimates.names
            em.update({k or "nominal": {"iterations": r.em.iterations, "status": r.em.status,
                                        "masked_samples": r.em.num_masked}
                       for k, r in result.offline.items()})
            config = result.config
            del result
        log.channels.clear()  # the samples are not needed past here
        report = log.report.summary() if log.report is not None else ""
        writer.close(order=ALL_METHODS,
                     meta={"joints": log.meta.get("joints"), "model": config.model,
                           "config": config, "log": str(args.log), "log_report": report,
                           "em": em})
    if not args.quiet:
        print(f"wrote {args.out}: {', '.join(sorted(written, key=ALL_METHODS.index))}",
              file=sys.stderr)
    return 0


def log_channels(methods, config: EstimatorConfig) -> tuple[str, ...] | None:
    """The log channels ``methods`` read (None: every channel, for the link-IMU methods).
    The rest of a simulated log (ground truth, link IMUs) is ~85 % of its bytes."""
    if any(m in IMU_METHODS for m in methods):
        return None
    return tuple(dict.fromkeys(SENSOR_PORTS + estimator_input_ports(config)))


def _once(say):
    """``say`` that drops a line it has already said."""
    said = set()

    def say_once(message: str) -> None:
        if message not in said:
            said.add(message)
            say(message)
    return say_once


def kkf_diagnostics(result) -> dict:
    """KKF-Online's innovation and covariances per sample (for evaluate's normalized
    innovations; float32, ``methods.KKF_DIAGNOSTICS``), keyed by method name."""
    out = {}
    for suffix, run in result.online.items():
        name = "KKF-Online" + suffix
        if name in result.estimates:
            out[name] = {k: run.outputs[k] for k in KKF_DIAGNOSTICS if k in run.outputs}
    return out
