"""The calibration-move study (drake_jointest.experiments.calibration_move), printed as the
README's tables and written as JSON.

    python scripts/calibration_move_study.py [--scenario realistic] [--out study.json]
    python scripts/calibration_move_study.py --robots 6 [--out robots.json]

With ``--robots N``: the path's and the move's calibration on N robots drawn from the
scenario's distribution (robot k = ``randomized(scenario, robot_seed=k)``), summarized.
"""

import argparse
import json
import sys

from drake_jointest.cli import run_script
from drake_jointest.commands.blas_threads import limit_scipy_blas_threads
from drake_jointest.experiments.calibration_move import (
    calibration_move_study,
    robots_markdown,
    robots_study,
    study_markdown,
)
from drake_jointest.fileio import check_output_file, write_text_atomic
from drake_jointest.station.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="realistic")
    parser.add_argument("--out", default=None, help="write the study as JSON here")
    parser.add_argument("--force", action="store_true", help="overwrite --out")
    parser.add_argument("--robots", type=int, default=0,
                        help="drawn robots (0: the scenario's own robot, every calibration)")
    args = parser.parse_args()
    if args.out:
        check_output_file(args.out, force=args.force)  # refuse before minutes of work
    limit_scipy_blas_threads()
    say = lambda m: print(m, file=sys.stderr)  # noqa: E731
    scenario = load_scenario(args.scenario)
    if args.robots > 0:
        study = robots_study(scenario, robot_seeds=range(args.robots), progress=say)
        print(robots_markdown(study["summary"]))
    else:
        study = calibration_move_study(scenario, progress=say)
        print(study_markdown(study))
    if args.out:
        write_text_atomic(args.out, json.dumps(study, indent=2) + "\n", force=args.force)


if __name__ == "__main__":
    sys.exit(run_script("calibration_move_study.py", main))
