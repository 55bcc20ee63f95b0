"""The IMU-arm study of issue #20: the realistic arm with one IMU per link, per joint RMS and
peak error of Motor, KKF-Online, KKF-Offline, EKF, EKF+Motor and EKF+Motor+EE over the
square path and a longer run (drift), with the fused filters' NEES and NIS. Writes
OUT/imu_arm.json, OUT/imu_arm.md and, for the square path, the per-joint error versus time
of Motor, KKF-Online and EKF+Motor (OUT/imu_arm_angle.png, OUT/imu_arm_velocity.png). With ``--robots N``: instead, the square path on N robots
drawn from the scenario's distribution (seeds 0..N-1), EKF+Motor / KKF-Online and
KKF-Online / Motor per joint over them (OUT/imu_arm_robots.json and .md).

    python scripts/imu_arm_study.py --out /tmp/imu_arm [--long 60] [--methods ...]
    python scripts/imu_arm_study.py --out /tmp/imu_arm --robots 12
"""

import argparse
import json
import sys
from pathlib import Path

from drake_jointest.cli import run_script
from drake_jointest.experiments.imu_arm import STUDY_METHODS, run_study, study_markdown
from drake_jointest.experiments.imu_arm_robots import robots_markdown, robots_study
from drake_jointest.experiments.plotting import save_figure
from drake_jointest.fileio import check_output_file, write_text_atomic
from drake_jointest.station.scenario import load_scenario


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--scenario", default="realistic")
    parser.add_argument("--long", type=float, default=60.0, help="duration of the long run [s]")
    parser.add_argument("--methods", default=",".join(STUDY_METHODS))
    parser.add_argument("--skip-square", action="store_true")
    parser.add_argument("--robots", type=int, default=0,
                        help="the square path on this many drawn robots instead")
    parser.add_argument("--force", action="store_true",
                        help="overwrite the study's files in --out")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    say = lambda line: print(line, file=sys.stderr)  # noqa: E731
    scenario = load_scenario(args.scenario)
    figures = {kind: out / f"imu_arm_{kind}.png" for kind in ("angle", "velocity")}
    names = ("imu_arm_robots.json", "imu_arm_robots.md") if args.robots > 0 else (
        "imu_arm.json", "imu_arm.md") + (() if args.skip_square else
                                         tuple(p.name for p in figures.values()))
    for name in names:
        check_output_file(out / name, force=args.force)  # refuse before minutes of work
    if args.robots > 0:
        study = robots_study(scenario, robot_seeds=range(args.robots), progress=say)
        text = robots_markdown(study)
        write_text_atomic(out / "imu_arm_robots.json", json.dumps(study, indent=1) + "\n",
                          force=args.force)
        write_text_atomic(out / "imu_arm_robots.md", text, force=args.force)
        print(text)
        return 0
    runs = {}
    if not args.skip_square:
        runs["square path"] = run_study(
            scenario, duration=None, methods=methods, say=say,
            figures=lambda kind, fig: save_figure(fig, figures[kind], force=args.force))
    if args.long > 0:
        runs[f"{args.long:g} s run"] = run_study(scenario, duration=args.long, methods=methods,
                                                 say=say)
    write_text_atomic(out / "imu_arm.json", json.dumps(runs, indent=1) + "\n", force=args.force)
    text = []
    for name, study in runs.items():
        text += [f"## {name} ({study['duration_s']:g} s)", "", study_markdown(study)]
        for name, f in study.get("fused", {}).items():
            line = (f"{name}: NEES inside the 95 % band " + ", ".join(
                f"{x:.3f}" for x in f["nees_inside_95"]) + "; mean NIS IMU (dim 4) "
                + ", ".join(f"{x:.2f}" for x in f["mean_nis_imu"]) + ", motor (dim 1) "
                + ", ".join(f"{x:.2f}" for x in f["mean_nis_motor"]))
            if f["mean_nis_ee"] is not None:
                line += f", end-effector accelerometer (dim 3) {f['mean_nis_ee']:.2f}"
            text.append(line + "\n")
    write_text_atomic(out / "imu_arm.md", "\n".join(text), force=args.force)
    print("\n".join(text))
    return 0


if __name__ == "__main__":
    sys.exit(run_script("imu_arm_study.py", main))
