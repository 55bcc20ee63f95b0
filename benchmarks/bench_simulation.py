"""Real-time factor of the full 6-DOF square-path simulation with all sensors.

    python benchmarks/bench_simulation.py [--runs 3] [--profile]

Prints the median over ``--runs`` of (simulated time / wall time) for Simulator.AdvanceTo
alone, plus the one-off build time (inverse kinematics of the path, diagram construction).
``--profile`` adds the per-system breakdown (cProfile, top entries by own time).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time

from pydrake.systems.analysis import Simulator

from drake_jointest.scenario import default_scenario
from drake_jointest.simulation import MakeSimulationDiagram, SetInitialState


def run_once(scenario) -> tuple[float, float, Simulator]:
    start = time.perf_counter()
    diagram, handles = MakeSimulationDiagram(scenario)
    simulator = Simulator(diagram)
    SetInitialState(diagram, simulator.get_mutable_context(), handles)
    simulator.Initialize()
    build = time.perf_counter() - start
    start = time.perf_counter()
    simulator.AdvanceTo(scenario.end_time)
    return build, time.perf_counter() - start, simulator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    scenario = default_scenario()
    builds, walls = [], []
    for _ in range(args.runs):
        build, wall, _ = run_once(scenario)
        builds.append(build)
        walls.append(wall)
    wall = statistics.median(walls)
    steps = round(scenario.end_time * scenario.controller.rate_hz)
    print(f"square path, {scenario.end_time:.3f} s simulated, {steps} steps at "
          f"{scenario.controller.rate_hz:g} Hz, sensors: encoders, torque, ee_accel")
    print(f"build (IK + diagram): {statistics.median(builds):.3f} s")
    print(f"AdvanceTo: {wall:.3f} s median of {args.runs}  ->  real-time factor "
          f"{scenario.end_time / wall:.1f}x  ({1e6 * wall / steps:.0f} us per step)")
    if args.profile:
        profiler = cProfile.Profile()
        profiler.enable()
        run_once(scenario)
        profiler.disable()
        pstats.Stats(profiler).sort_stats("tottime").print_stats(12)


if __name__ == "__main__":
    main()
