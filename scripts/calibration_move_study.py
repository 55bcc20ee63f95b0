"""The calibration-move study (drake_jointest.experiments.calibration_move), printed as the
README's tables and written as JSON.

    python scripts/calibration_move_study.py [--scenario realistic] [--out study.json]
"""

import argparse
import json
import sys

from drake_jointest.commands.blas_threads import limit_scipy_blas_threads
from drake_jointest.experiments.calibration_move import (
    calibration_move_study,
    study_markdown,
)
from drake_jointest.fileio import write_text_atomic
from drake_jointest.station.scenario import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="realistic")
    parser.add_argument("--out", default=None, help="write the study as JSON here")
    parser.add_argument("--force", action="store_true", help="overwrite --out")
    args = parser.parse_args()
    limit_scipy_blas_threads()
    study = calibration_move_study(load_scenario(args.scenario),
                                   progress=lambda m: print(m, file=sys.stderr))
    print(study_markdown(study))
    if args.out:
        write_text_atomic(args.out, json.dumps(study, indent=2) + "\n", force=args.force)


if __name__ == "__main__":
    main()
