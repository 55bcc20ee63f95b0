"""Writes ``drake_jointest/station/scenarios/realistic.yaml``: the ``ideal`` scenario with one
robot drawn from its error distribution (``randomized(ideal, robot_seed=SEED)``), frozen.

    python scripts/draw_realistic_scenario.py [--robot-seed 2026] [--force]

The magnitudes are not chosen here: they are the distribution's (docs/error_models_plant.md,
docs/error_models_sensors.md give the sources). The file records the seed it was drawn with.
"""

from __future__ import annotations

import argparse
import sys

from drake_jointest.cli import run_script
from drake_jointest.config import dump_config
from drake_jointest.fileio import write_text_atomic
from drake_jointest.station.scenario import SCENARIOS_DIR, load_scenario, randomized

HEADER = """\
# The realistic robot: Chen & Tomizuka 2014 §V-B (the FANUC M-16iB/20 on the 10 cm square at
# 1 m/s, tool down), where the simulated truth is the nominal model plus errors drawn once from
# `distribution` (scripts/draw_realistic_scenario.py --robot-seed {seed}) and frozen here.
# `robot` / `sensors` hold the nominal (data-sheet, CAD) values the controller and every
# estimator use; `robot.errors` / `sensors.errors` how this robot differs from them (sources
# of every magnitude: docs/error_models_plant.md, docs/error_models_sensors.md). A simulated
# log records these errors in meta["truth"]; no estimator reads them.
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot-seed", type=int, default=2026)
    parser.add_argument("--force", action="store_true", help="replace the existing file")
    args = parser.parse_args()
    scenario = randomized(load_scenario("ideal"), robot_seed=args.robot_seed)
    scenario.validate()
    path = SCENARIOS_DIR / "realistic.yaml"
    write_text_atomic(path, HEADER.format(seed=args.robot_seed) + dump_config(scenario),
                      force=args.force)
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(run_script("draw_realistic_scenario.py", main))
