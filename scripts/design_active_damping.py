"""The default active-damping gains by the rule of drake_jointest.control.feedback.

    python scripts/design_active_damping.py [--scenario ideal] [--out F.json]

Runs :func:`drake_jointest.experiments.feedback.design_damping_gains` on the designer's model
(``ideal``: the nominal model, what the data sheet gives) and prints the per-group limits,
the common scale limit and the designed gains. Record the result in DESIGN_DIRECTION and
DESIGN_SCALE_LIMIT of drake_jointest.control.feedback: ActiveDampingConfig's default gains are
computed from them (rounded down to 0.01). About 75 runs of the whole path, 2-3 minutes on
one core.
"""

import argparse
import sys

import numpy as np

from drake_jointest.cli import run_script
from drake_jointest.experiments.feedback import design_damping_gains
from drake_jointest.experiments.report import to_json
from drake_jointest.fileio import check_output_file, write_text_atomic
from drake_jointest.station.scenario import load_scenario


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="ideal", help="NAME or FILE (default: ideal)")
    parser.add_argument("--out", default=None, metavar="F.json", help="write the design")
    parser.add_argument("--force", action="store_true", help="overwrite --out")
    args = parser.parse_args(argv)
    if args.out:
        check_output_file(args.out, force=args.force)  # refuse before minutes of work
    design = design_damping_gains(load_scenario(args.scenario),
                                  progress=lambda m: print(m, file=sys.stderr, flush=True))
    print("per-group g_max:", design.group_limits)
    print(f"common scale k_max = {design.scale_limit:g} of {design.direction}")
    print("designed gain:", [round(x, 4) for x in design.gain])
    print("rounded down: ", (np.floor(np.asarray(design.gain) * 100 + 1e-9) / 100).tolist())
    if args.out:
        write_text_atomic(args.out, to_json(design.as_json()), force=args.force)
    return 0


if __name__ == "__main__":
    sys.exit(run_script("design_active_damping.py", main))
