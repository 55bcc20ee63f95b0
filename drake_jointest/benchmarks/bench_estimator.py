"""Speed of the causal estimator diagram on the logged square path.

Replays the 5.512 s square-path log through LogPlayback's stacked port → the fused estimator
core (100 Hz prefilter → rough estimate → IDK → KKF bank in one update, KKF-Online) → one
log sink, as ``estimate_from_log`` does, and reports the real-time factor and µs per step (median wall and process CPU time of repeated
runs), a split of the per-step cost (playback + sink alone, the fused update's compiled
kernel called directly from Python and, without any call overhead, from one compiled loop
over the rows, the same diagram with an update that does no work — the floor of a Python
LeafSystem: event dispatch, one input evaluation, two state views),
plus the whole offline path (causal stages without prefilter + 30 Hz zero-phase filter + IDK +
EM with 50 iterations) for comparison.
Run: ``python -m drake_jointest.benchmarks.bench_estimator [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.estimators.load_side import (
    SENSOR_PORTS,
    EstimatorConfig,
    LoadSideEstimatorCore,
    _estimator_step,
)
from drake_jointest.experiments.methods import estimate_methods
from drake_jointest.jit import kernel
from drake_jointest.logs.playback import STACKED_PORT, AddLogPlayback
from drake_jointest.station.estimation_diagram import (
    configure_for_log,
    estimate_from_log,
)
from drake_jointest.station.scenario import default_scenario
from drake_jointest.station.sim_cell import simulate


def _median_seconds(fn, repeats: int, clock=time.perf_counter) -> float:
    times = []
    for _ in range(repeats):
        start = clock()
        fn()
        times.append(clock() - start)
    return statistics.median(times)


def _playback_only(log, h: float) -> None:
    """LogPlayback of the three sensor channels and one sink, as in the estimator run."""
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=log, channels=list(SENSOR_PORTS))
    LogVectorOutput(playback.GetOutputPort(STACKED_PORT), builder, publish_period=h)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(log.t[-1] - log.t[0] + 1e-9)


class _EmptyUpdate(LeafSystem):
    """The fused estimator's shape without its work: the same stacked input, two state groups
    (one published) and a periodic Python update that only takes the input and the state views.

    .. pydrake_system::

        name: _EmptyUpdate
        input_ports:
        - sensors
        output_ports:
        - estimates
    """

    def __init__(self, core: LoadSideEstimatorCore):
        super().__init__()
        self._u = self.DeclareVectorInputPort("sensors", core.get_input_port().size())
        context = core.CreateDefaultContext()
        self._iy = self.DeclareDiscreteState(context.get_discrete_state(0).get_value())
        self._ix = self.DeclareDiscreteState(context.get_discrete_state(1).get_value())
        self.DeclareStateOutputPort("estimates", self._iy)
        self.DeclarePeriodicDiscreteUpdateEvent(core.time_step, 0.0, self._update)

    def _update(self, context, discrete_state) -> None:
        discrete_state.get_mutable_value(self._iy)
        discrete_state.get_mutable_value(self._ix)
        self._u.Eval(context)


def _empty_update(log, core: LoadSideEstimatorCore, h: float) -> None:
    """The estimator diagram (playback's stacked port → update → sink) with
    :class:`_EmptyUpdate` in place of the core: what a Python update costs before any work."""
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=log, channels=list(core.input_sizes), period=h)
    empty = builder.AddSystem(_EmptyUpdate(core))
    builder.Connect(playback.GetOutputPort(STACKED_PORT), empty.get_input_port())
    LogVectorOutput(empty.get_output_port(), builder, publish_period=h)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(log.t[-1] - log.t[0] + 1e-9)


def _initial_arrays(log, core: LoadSideEstimatorCore):
    """The core's initial state arrays (Y, X) and the stacked ``sensors`` rows U the
    diagram's Multiplexer would deliver."""
    context = core.CreateDefaultContext()
    Y = context.get_discrete_state(0).get_value().copy()
    X = context.get_discrete_state(1).get_value().copy()
    U = np.ascontiguousarray(np.hstack([log.channel(c) for c in core.input_sizes]))
    return Y, X, U


def _kernel_only(log, core: LoadSideEstimatorCore) -> None:
    """The fused update's kernel on the log's rows, without a Simulator (the core is built
    outside the timing: its model parsing is no per-step cost)."""
    Y, X, U = _initial_arrays(log, core)
    for k in range(log.t.shape[0]):
        core._step(Y, X, U[k], True)


@kernel
def _rows_until_static_end(Y, X, U, start, I, F):
    """The fused kernel on rows ``start``.. of ``U``; returns (the next row, whether the
    KKF's static period ended on the last row stepped)."""
    for k in range(start, U.shape[0]):
        if _estimator_step(Y, X, U[k], I, F, True):
            return k + 1, True
    return U.shape[0], False


def _kernel_compiled_loop(log, core: LoadSideEstimatorCore) -> None:
    """:func:`_kernel_only` with the loop over the rows compiled: the kernel's own work,
    without the per-call dispatch (the end of the static period is installed from Python,
    as the core does)."""
    Y, X, U = _initial_arrays(log, core)
    k = 0
    while k < U.shape[0]:
        k, ended = _rows_until_static_end(Y, X, U, k, *core._kernel_args)
        if ended:
            core._end_static_period(Y, X)


def run(quick: bool = False, log=None) -> dict:
    log = simulate(default_scenario()) if log is None else log
    # The accelerometer mount (and model) the log declares, as the estimate command takes them.
    config, _ = configure_for_log(EstimatorConfig(), log)
    duration = float(log.t[-1] - log.t[0])
    steps = log.t.shape[0]
    # Warm-up: numba compilation (several kernels compile per process, see estimators/idk.py),
    # model parsing caches.
    estimate_from_log(log, config)
    estimate_methods(log, config, methods=("KKF-Offline",))
    repeats = 2 if quick else 5
    online = _median_seconds(lambda: estimate_from_log(log, config), repeats)
    online_cpu = _median_seconds(lambda: estimate_from_log(log, config), repeats,
                                 time.process_time)
    core = LoadSideEstimatorCore(config=config, time_step=1e-3)
    _kernel_only(log, core)  # compile
    _kernel_compiled_loop(log, core)
    playback_cpu = _median_seconds(lambda: _playback_only(log, 1e-3), repeats,
                                   time.process_time)
    kernel_cpu = _median_seconds(lambda: _kernel_only(log, core), repeats,
                                 time.process_time)
    loop_cpu = _median_seconds(lambda: _kernel_compiled_loop(log, core), 3 * repeats,
                               time.process_time)
    empty_cpu = _median_seconds(lambda: _empty_update(log, core, 1e-3), repeats,
                                time.process_time)
    offline = _median_seconds(
        lambda: estimate_methods(log, config, methods=("KKF-Offline",)), repeats)
    return {
        "estimator_realtime_factor": duration / online,
        "estimator_us_per_step": 1e6 * online / steps,
        "estimator_seconds": online,
        "estimator_cpu_us_per_step": 1e6 * online_cpu / steps,
        "playback_and_sink_cpu_us_per_step": 1e6 * playback_cpu / steps,
        "fused_kernel_cpu_us_per_step": 1e6 * kernel_cpu / steps,
        "fused_kernel_compiled_loop_cpu_us_per_step": 1e6 * loop_cpu / steps,
        "empty_python_update_cpu_us_per_step": 1e6 * empty_cpu / steps,
        "offline_path_seconds": offline,
        "log_duration_s": duration,
        "steps": steps,
        "repeats": repeats,
        "note": "LogPlayback + fused LoadSideEstimator (prefilter, rough, IDK, KKF bank) + "
                "one log sink, in a Drake Simulator; medians (wall, and process CPU); "
                "fused_kernel includes its Python call and per-step array passing, "
                "fused_kernel_compiled_loop is the same work called from a compiled loop; "
                "empty_python_update is the same diagram whose update does no work (the "
                "floor of a Python LeafSystem: estimator ~ empty update + fused kernel)",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    result = run(args.quick)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
