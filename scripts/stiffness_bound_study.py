"""The stiffness bound (drake_jointest.experiments.stiffness_bound): how close to the catalogue
K_J a calibration could come with the true deflection, beside what the accelerometer's
calibration of the same log gives, on robots drawn from a scenario, printed as the README's
table and written as JSON.

    python scripts/stiffness_bound_study.py [--scenario realistic] [--robots 8] [--out f.json]

Robot k = ``randomized(scenario, robot_seed=k)``, k = 0 .. N-1 (the calibration-move study's
robots).
"""

import argparse
import json
import sys

from drake_jointest.cli import run_script
from drake_jointest.commands.blas_threads import limit_scipy_blas_threads
from drake_jointest.experiments.stiffness_bound import (
    robots_stiffness_study,
    stiffness_markdown,
)
from drake_jointest.fileio import check_output_file, write_text_atomic
from drake_jointest.station.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="realistic")
    parser.add_argument("--robots", type=int, default=8, help="drawn robots (default 8)")
    parser.add_argument("--out", default=None, help="write the study as JSON here")
    parser.add_argument("--force", action="store_true", help="overwrite --out")
    args = parser.parse_args()
    if args.robots < 1:
        parser.error(f"--robots must be at least 1, got {args.robots}")
    if args.out:
        check_output_file(args.out, force=args.force)  # refuse before minutes of work
    limit_scipy_blas_threads()
    study = robots_stiffness_study(load_scenario(args.scenario),
                                   robot_seeds=range(args.robots),
                                   progress=lambda m: print(m, file=sys.stderr))
    print(stiffness_markdown(study))
    if args.out:
        write_text_atomic(args.out, json.dumps(study, indent=2) + "\n", force=args.force)


if __name__ == "__main__":
    sys.exit(run_script("stiffness_bound_study.py", main))
