"""Speed of the causal estimator diagram on the logged square path (issue 6, 9).

Replays the 5.512 s square-path log through LogPlayback → 100 Hz prefilters → rough estimate
→ IDK → KKF bank (KKF-Online) and reports the real-time factor and µs per step (median of
repeated runs), plus the whole offline path (causal stages without prefilter + 30 Hz
zero-phase filter + IDK + EM with 50 iterations) for comparison.
Run: ``python benchmarks/bench_estimator.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def _median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run(quick: bool = False, log=None) -> dict:
    from drake_jointest.diagrams import estimate_from_log
    from drake_jointest.estimation import estimate_methods
    from drake_jointest.estimator import EstimatorConfig
    from drake_jointest.scenario import default_scenario
    from drake_jointest.simulation import simulate

    log = simulate(default_scenario()) if log is None else log
    config = EstimatorConfig()
    duration = float(log.t[-1] - log.t[0])
    steps = log.t.shape[0]
    estimate_from_log(log, config)  # warm-up: numba compilation, model parsing caches
    repeats = 2 if quick else 5
    online = _median_seconds(lambda: estimate_from_log(log, config), repeats)
    offline = _median_seconds(
        lambda: estimate_methods(log, config, methods=("KKF-Offline",)), repeats)
    return {
        "estimator_realtime_factor": duration / online,
        "estimator_us_per_step": 1e6 * online / steps,
        "estimator_seconds": online,
        "offline_path_seconds": offline,
        "log_duration_s": duration,
        "steps": steps,
        "repeats": repeats,
        "note": "LogPlayback + prefilters + rough + IDK + KKF bank + 12 log sinks, in a "
                "Drake Simulator; median wall time",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    result = run(args.quick)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
