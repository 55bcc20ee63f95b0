"""Table I over several drawn robots: mean ± sd of each method's TCP error ratio to Motor.

    python scripts/robot_study.py [--scenario realistic] [--robots 5] [--seed 0] [--out F.json]

Robot k is ``randomized(scenario, robot_seed=k)``: its plant and sensor errors drawn from the
scenario's distribution (``--robots`` robots, k = 0, 1, ...); ``--seed`` is the noise seed of
every run. For each robot: simulate the square path, run every method of Table I, and take the
TCP RMS ratios to Motor when coming to a stop. Prints one row per robot and the mean ± sd
table (Markdown); exits 1 when a run fails. With ``--same-robot`` the scenario's own robot is
run with ``--robots`` noise seeds instead (the spread of the noise alone).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys

import numpy as np

from drake_jointest.cli import run_script
from drake_jointest.experiments.methods import METHODS, estimate_methods
from drake_jointest.experiments.report import QUANTITIES, evaluate_study, to_json
from drake_jointest.fileio import check_output_file, write_text_atomic
from drake_jointest.station.scenario import load_scenario, randomized
from drake_jointest.station.sim_cell import simulate


def run_robot(scenario, *, methods=METHODS) -> dict:
    log = simulate(scenario)
    report = evaluate_study(log, estimate_methods(log, methods=methods).estimates)
    return {"tcp_rms": report["tcp_rms"], "ratios": report["tcp_rms_ratio_to_motor"]}


def summary_markdown(results: dict, methods=METHODS) -> str:
    lines = ["| method | position | velocity | acceleration |", "|---|---|---|---|"]
    for name in methods:
        cells = []
        for q in QUANTITIES:
            x = np.array([r["ratios"][name][q] for r in results.values()], dtype=float)
            cells.append(f"{x.mean():.2f} ± {x.std(ddof=1) if x.size > 1 else 0.0:.2f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="realistic", help="name or YAML file")
    parser.add_argument("--robots", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0, help="noise seed of every run")
    parser.add_argument("--same-robot", action="store_true",
                        help="the scenario's own robot with --robots noise seeds")
    parser.add_argument("--out", default=None, help="write the per-robot results as JSON")
    parser.add_argument("--force", action="store_true")
    args = parser.parse_args()
    if args.out:
        check_output_file(args.out, force=args.force)  # refuse before minutes of work
    base = load_scenario(args.scenario)
    results = {}
    for k in range(args.robots):
        scenario = (dc.replace(base, seed=k) if args.same_robot
                    else dc.replace(randomized(base, robot_seed=k), seed=args.seed))
        results[k] = run_robot(scenario)
        ratios = results[k]["ratios"]
        row = "  ".join(f"{name}: " + "/".join(f"{ratios[name][q]:.2f}" for q in QUANTITIES)
                        for name in ("KKF-Offline", "KKF-Online", "InvKine"))
        print(f"{'seed' if args.same_robot else 'robot'} {k}: {row}", flush=True)
    print(summary_markdown(results))
    if args.out:
        write_text_atomic(args.out, to_json(results), force=args.force)
    return 0


if __name__ == "__main__":
    sys.exit(run_script("robot_study.py", main))
