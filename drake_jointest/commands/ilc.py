"""``drake-jointest ilc``: iterative learning control on the square path.

Repeats the square-path trial on the simulated elastic robot and learns a joint-space
reference offset between trials, u_{j+1} = Q(u_j + L e_j), from three error signals side by
side: the motor encoders alone, the KKF-Offline load-side estimate of each trial's sensor log,
and the true load-side error (an oracle). Writes DIR/ilc.json
({"tcp_rms_mm": {"motor": [...], "estimate": [...], "oracle": [...]}, ...}, one value per
trial, trial 0 first) and DIR/ilc_convergence.png. A learner whose error grows over the
trials is stopped; the command then says so and exits with status 1.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import functools
import sys
from pathlib import Path

from drake_jointest.commands.common import (
    add_scenario_arguments,
    load_config_or_default,
    make_say,
    scenario_from_arguments,
)
from drake_jointest.control.ilc import IlcConfig
from drake_jointest.experiments.ilc import LEARNERS, plot_ilc_convergence, run_ilc
from drake_jointest.experiments.plotting import save_figure
from drake_jointest.experiments.report import to_json
from drake_jointest.fileio import staged_output_dir, write_text_atomic
from drake_jointest.station.budget import ilc_budget
from drake_jointest.validation import ConfigError

DEFAULT_OUT = "jointest_out/ilc"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                        help=f"output folder (default: {DEFAULT_OUT})")
    parser.add_argument("--force", action="store_true", help="reuse a non-empty --out")
    parser.add_argument("--trials", type=int, default=None, metavar="N",
                        help="trials per learner (default: the config's, 10)")
    parser.add_argument("--learners", default="motor,estimate,oracle", metavar="LIST",
                        help="comma-separated subset of motor,estimate,oracle")
    add_scenario_arguments(parser)
    parser.add_argument("--config", default=None, metavar="ILC.yaml",
                        help="ILC configuration (IlcConfig fields)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    say = make_say("ilc", quiet=args.quiet)

    config = load_config_or_default(IlcConfig, filename=args.config)
    if args.trials is not None:
        config = dc.replace(config, trials=args.trials)
    learners = [x.strip() for x in args.learners.split(",") if x.strip()]
    unknown = [x for x in learners if x not in LEARNERS]
    if unknown or not learners:
        raise ConfigError(f"--learners: unknown {unknown or [args.learners]}; choose from "
                          f"{list(LEARNERS)}")
    # The budget counts every trial's simulation and estimate, not one simulation.
    args.budget = functools.partial(ilc_budget, trials=config.trials, learners=learners)
    scenario, scenario_label = scenario_from_arguments(args)
    config.validate("ilc", sample_rate_hz=scenario.controller.rate_hz)
    with staged_output_dir(args.out, force=args.force) as stage:
        result = run_ilc(scenario, config=config, learners=learners, progress=say)
        summary = {"scenario": scenario_label, "seed": scenario.seed, **result.as_json()}
        write_text_atomic(stage / "ilc.json", to_json(summary), force=args.force)
        save_figure(plot_ilc_convergence(result), stage / "ilc_convergence.png",
                    force=args.force)
    out = Path(args.out)
    for name, h in result.histories.items():
        say(f"{name:8s} TCP RMS [mm]: " + " ".join(f"{x:.3f}" for x in h.tcp_rms_mm))
    say(f"wrote {out / 'ilc.json'}")
    diverged = [h.message for h in result.histories.values() if h.status != "ok"]
    for message in diverged:
        print(f"drake-jointest ilc: {message}", file=sys.stderr)
    return 1 if diverged else 0
