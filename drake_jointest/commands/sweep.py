"""``drake-jointest sweep``: a Monte-Carlo study over randomized robots and settings on Dask.

Draws ``robots`` robots from the scenario's error distributions, crosses them with the
spec's ``grid``, runs simulate → estimate → evaluate per task on a local Dask cluster (one
single-threaded worker process per core) or on ``--scheduler``, and writes DIR/results.csv,
DIR/summary.json, box plots, and each task's record under DIR/tasks/. Run again on the same
--out to resume. Exit status 1 when any task failed. Details: docs/sweep.md.
"""

from __future__ import annotations

import argparse
import sys

from drake_jointest.commands.common import make_say
from drake_jointest.experiments.sweep import run_sweep
from drake_jointest.experiments.sweep_results import summary_markdown
from drake_jointest.experiments.sweep_spec import load_spec

#: What an interrupted sweep leaves (quoted by the CLI's interrupt line): the finished tasks'
#: records, on purpose, so that the same command resumes.
ON_INTERRUPT = ("the finished tasks' records under {out}/tasks were kept: run the same "
                "command again to resume")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--spec", required=True, metavar="NAME|SPEC.yaml",
                        help="the sweep: scenario, robots, seed, methods, grid (docs/sweep.md); "
                             "a shipped spec by name (realistic_20) or a YAML file")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder; an existing sweep there is resumed")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="local worker processes (default: one per core)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="submit to a running Dask scheduler (tcp://host:8786) instead "
                             "of starting a local cluster")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args: argparse.Namespace) -> int:
    say = make_say("sweep", quiet=args.quiet)
    spec, base_dir = load_spec(args.spec)
    outcome = run_sweep(spec, base_dir=base_dir, out=args.out, workers=args.workers,
                        scheduler=args.scheduler, say=say)
    if not args.quiet:
        print(summary_markdown(outcome.summary), file=sys.stderr)
    if outcome.failed:
        print(f"drake-jointest sweep: {outcome.failed} of {outcome.total} tasks failed "
              f"(see {outcome.out / 'summary.json'})", file=sys.stderr)
        return 1
    return 0
