"""Real-time factor of the full 6-DOF square-path simulation with all sensors.

    python -m drake_jointest.benchmarks.bench_simulation [--runs 3] [--profile]

Prints, as the median over ``--runs``: the one-off build time (inverse kinematics of the path,
the controller's reference table, diagram construction), Simulator.AdvanceTo alone (µs per
step and real-time factor), the log collection (the ground truth's TCP kinematics are
computed there, once per sample) and the whole ``simulate()`` call. ``--profile`` adds the
breakdown of AdvanceTo by own time (cProfile, top entries) and the cost per step of each
system's Python update beside the rest of AdvanceTo (:func:`system_breakdown`).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import time

from pydrake.systems.analysis import Simulator

from drake_jointest.station.scenario import default_scenario
from drake_jointest.station.sim_cell import (
    MakeSimulationDiagram,
    SetInitialState,
    collect_log,
)


def run_once(scenario, profiler: cProfile.Profile | None = None) -> dict[str, float]:
    times = {}
    start = time.perf_counter()
    diagram, handles = MakeSimulationDiagram(scenario)
    simulator = Simulator(diagram)
    SetInitialState(diagram, simulator.get_mutable_context(), handles)
    simulator.Initialize()
    times["build"] = time.perf_counter() - start
    start = time.perf_counter()
    if profiler is not None:
        profiler.enable()
    simulator.AdvanceTo(scenario.end_time)
    if profiler is not None:
        profiler.disable()
    times["advance"] = time.perf_counter() - start
    start = time.perf_counter()
    collect_log(handles, simulator.get_context())
    times["collect"] = time.perf_counter() - start
    times["total"] = times["build"] + times["advance"] + times["collect"]
    return times


#: The per-tick Python callbacks of the simulated cell, by system (file, function).
_CALLBACKS = {
    "controller (MotorSideController)": ("control/controller.py", "_update"),
    "sensors (SensorArray)": ("sensors/sensor_array.py", "sample"),
    "drive forces (DriveForces)": ("plant/elastic_systems.py", "_update"),
}


def system_breakdown(profiler: cProfile.Profile, steps: int) -> dict[str, float]:
    """µs per step of each Python callback (cumulative time, with the Drake evaluations it
    triggers) and of the rest of AdvanceTo (C++: the plant's step, Drake's sensors and
    event dispatch), from a profile of AdvanceTo. cProfile inflates the Python parts."""
    stats = pstats.Stats(profiler).stats
    total = sum(ct for (_, _, name), (_, _, _, ct, _) in stats.items()
                if "AdvanceTo" in name)
    out = {}
    for label, (file, function) in _CALLBACKS.items():
        rows = [ct for (path, _, name), (_, _, _, ct, _) in stats.items()
                if path.replace("\\", "/").endswith(file) and name == function]
        out[label] = 1e6 * sum(rows) / steps
    out["rest of AdvanceTo (C++)"] = 1e6 * total / steps - sum(out.values())
    return out


def run(quick: bool = False, runs: int | None = None) -> dict:
    """Median figures over ``runs`` simulations (3, or 2 with ``quick``) for the bench command.

    ``realtime_factor`` is simulated time over the wall time of stepping plus log
    collection (the per-run build — path IK, reference table — is reported apart)."""
    scenario = default_scenario()
    runs = runs or (2 if quick else 3)
    run_once(scenario)  # warm-up: kernel compilation and model parsing (bench_cold times those)
    results = [run_once(scenario) for _ in range(runs)]
    median = {key: statistics.median(r[key] for r in results) for key in results[0]}
    T = scenario.end_time
    steps = round(T * scenario.controller.rate_hz)
    return {
        "realtime_factor": T / (median["advance"] + median["collect"]),
        "realtime_factor_advance_only": T / median["advance"],
        "realtime_factor_including_build": T / median["total"],
        "us_per_step": 1e6 * median["advance"] / steps,
        "seconds": median,
        "simulated_seconds": T,
        "runs": runs,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    scenario = default_scenario()
    runs = [run_once(scenario) for _ in range(args.runs)]
    median = {key: statistics.median(r[key] for r in runs) for key in runs[0]}
    steps = round(scenario.end_time * scenario.controller.rate_hz)
    T = scenario.end_time
    sensors = ["encoders", "torque"] + (["ee_accel"] if scenario.sensors.ee_accel.enabled
                                        else [])
    sensors += [f"{len(scenario.sensors.link_imus.imus)} link IMUs"] * bool(
        scenario.sensors.link_imus.imus)
    print(f"square path, {T:.3f} s simulated, {steps} steps at "
          f"{scenario.controller.rate_hz:g} Hz, sensors: {', '.join(sensors)}; "
          f"median of {args.runs} runs")
    print(f"build (IK + reference table + diagram): {median['build']:.3f} s")
    best = min(r["advance"] for r in runs)
    print(f"AdvanceTo:   {median['advance']:.3f} s  ->  real-time factor "
          f"{T / median['advance']:.1f}x  ({1e6 * median['advance'] / steps:.0f} us per step; "
          f"best run {T / best:.1f}x, {1e6 * best / steps:.0f} us per step)")
    print(f"collect_log: {median['collect']:.3f} s  (ground-truth TCP kinematics per sample)")
    print(f"simulate() total: {median['total']:.3f} s  ->  real-time factor "
          f"{T / median['total']:.1f}x  (stepping + collection only: "
          f"{T / (median['advance'] + median['collect']):.1f}x)")
    if args.profile:
        profiler = cProfile.Profile()
        run_once(scenario, profiler)
        pstats.Stats(profiler).sort_stats("tottime").print_stats(14)
        print("per step by system (cProfile; it inflates the Python parts):")
        for label, us in system_breakdown(profiler, steps).items():
            print(f"  {label:34s} {us:6.1f} us")


if __name__ == "__main__":
    main()
