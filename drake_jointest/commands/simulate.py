"""``drake-jointest simulate``: simulate a scenario and write its sensor log (.npz).

Everything is checked before the simulation starts: the scenario (every field), the output
path (refused if it exists, unless --force) and the trajectory (inverse kinematics, joint
limits). The log is written atomically: an interrupted run leaves no partial file.
"""

from __future__ import annotations

import argparse
import sys
import time

from drake_jointest.commands.common import (
    add_scenario_arguments,
    check_out_file,
    scenario_from_arguments,
)
from drake_jointest.logs.format import save_log
from drake_jointest.station.sim_cell import print_progress, simulate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument("--out", required=True, metavar="LOG.npz", help="output log file")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="simulated time (default: the whole trajectory)")
    parser.add_argument("--calibration-move", action="store_true",
                        help="append the default calibration move to the path (joint-space "
                             "moves that turn the tool: a log for `calibrate` that identifies "
                             "the accelerometer's lever arm; kept if the scenario defines one)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar on stderr")


def run(args: argparse.Namespace) -> int:
    check_out_file(args.out, force=args.force, suffix=".npz", inputs=(args.scenario,))
    scenario, _ = scenario_from_arguments(args)
    if args.calibration_move and not scenario.trajectory.calibration_move.offsets_deg:
        scenario = scenario.with_calibration_move()
    start = time.perf_counter()
    log = simulate(scenario, progress=None if args.quiet else print_progress)
    wall = time.perf_counter() - start
    save_log(args.out, log, force=args.force)
    if not args.quiet:
        print(f"wrote {args.out}: {log.num_samples} samples, {log.duration:.3f} s simulated in "
              f"{wall:.2f} s ({log.duration / wall:.1f}x real time)", file=sys.stderr)
    return 0
