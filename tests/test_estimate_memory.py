"""Issue 16: the causal estimator's replay holds its outputs and the played log, and no second
copy of the outputs that grows with the log (the sink runs in chunks). Counted by the C
allocator (glibc's mallinfo2 sees Drake's C++ sink storage too, which tracemalloc cannot),
never by wall time or RSS."""

import numpy as np
import pytest
from test_memory_growth import heap_in_use, needs_mallinfo2

from drake_jointest.estimators.load_side import EstimatorConfig, LoadSideEstimatorCore
from drake_jointest.experiments.methods import ONLINE_OUTPUTS
from drake_jointest.logs.format import Log
from drake_jointest.logs.playback import playback_bytes_per_sample
from drake_jointest.station import estimation_diagram
from drake_jointest.station.estimation_diagram import (
    LOGGED_OUTPUTS,
    configure_for_scenario,
    estimate_from_log,
)
from drake_jointest.station.scenario import load_scenario
from drake_jointest.validation import ConfigError

H = 1e-3
WIDTHS = {"motor_position": 6, "motor_torque": 6, "ee_accel": 3}


@pytest.fixture(scope="module")
def config() -> EstimatorConfig:
    return configure_for_scenario(EstimatorConfig(), load_scenario("ideal"))


def smooth_log(num_samples: int, *, seed: int = 0) -> Log:
    """Slow joint motion with seeded sensor noise: a valid input for every stage."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_samples) * H
    phase = np.linspace(0.0, 1.0, 6)
    q = 0.2 * np.sin(2.0 * np.pi * 0.5 * t[:, None] + phase) * (t[:, None] > 0.6)
    channels = {"motor_position": 50.0 * q + 1e-5 * rng.normal(size=q.shape),
                "motor_torque": 0.5 * np.cos(q) + 1e-3 * rng.normal(size=q.shape),
                "ee_accel": np.array([0.0, 0.0, 9.81]) + 1e-2 * rng.normal(size=(num_samples, 3))}
    return Log(t=t, channels=channels, meta={})


def width_of(config: EstimatorConfig, names) -> int:
    """Values per sample of the outputs ``names`` (from the core's own layout)."""
    slices = LoadSideEstimatorCore(config=config, time_step=H).output_slices
    return sum(slices[n].stop - slices[n].start for n in names)


def heap_during_run(config, num_samples: int, outputs) -> int:
    """The most heap in use (bytes above the start) at the end of any chunk of the replay of a
    ``num_samples`` log, sink storage included."""
    log = smooth_log(num_samples)
    seen = []
    before = heap_in_use()
    run = estimate_from_log(log, config, outputs=outputs,
                            progress=lambda t, t_end: seen.append(heap_in_use() - before))
    seen.append(heap_in_use() - before)  # and after, with the outputs still held
    del run
    return max(seen)


@needs_mallinfo2
@pytest.mark.parametrize("outputs", [LOGGED_OUTPUTS, ("q_rough", "rough_valid")])
def test_replay_heap_per_sample_is_its_outputs_and_the_playback(config, outputs, monkeypatch):
    """Growth per sample between two log lengths: at least the returned float64 outputs (so
    the count sees them) and at most those plus the playback's documented storage (which
    pydrake keeps for the process, drake #22515) and the sample grid (int64 tick + float64
    time); a sink holding every sample (the 90 values of ``estimates``, 720 B) would exceed
    it."""
    monkeypatch.setattr(estimation_diagram, "SINK_CHUNK_SAMPLES", 1000)
    heap_during_run(config, 500, outputs)  # one-off allocations (kernels, model parsing)
    short = heap_during_run(config, 2000, outputs)
    long = heap_during_run(config, 8000, outputs)
    per_sample = (long - short) / 6000
    returned = 8 * width_of(config, outputs)
    allowed = returned + 1.5 * playback_bytes_per_sample(sum(WIDTHS.values())) + 32
    assert returned <= per_sample <= allowed, (per_sample, returned, allowed)
    assert per_sample < 1024


@needs_mallinfo2
def test_nothing_of_a_replay_stays_behind_but_its_outputs(config):
    """After ``estimate_from_log`` returns and its outputs are dropped, the heap retained
    does not grow with the log: the diagram outlives the run (drake #22515), but the
    playback's samples (~160 B per sample) and the sink's storage are freed."""
    def retained(num_samples: int) -> int:
        log = smooth_log(num_samples)
        before = heap_in_use()
        run = estimate_from_log(log, config, outputs=("q_rough",))
        del run
        return heap_in_use() - before

    retained(500)  # one-off allocations (kernels, model parsing)
    short, long = retained(2000), retained(12000)
    per_sample = (long - short) / 10000
    assert per_sample < 0.1 * playback_bytes_per_sample(sum(WIDTHS.values())), per_sample


@pytest.mark.parametrize("chunk", [7, 1000, 10 ** 9])
def test_chunked_outputs_equal_the_fused_update_stepped_alone(config, chunk, monkeypatch):
    """Row k of every output is the core's state after stepping sensor sample k (after the
    three warm-start steps without the KKF), for chunks that do and do not divide the log and
    a single chunk; the KKF's static period ends inside the run."""
    from test_idk import run_core

    monkeypatch.setattr(estimation_diagram, "SINK_CHUNK_SAMPLES", chunk)
    log = smooth_log(1500, seed=3)
    run = estimate_from_log(log, config)
    expected = run_core(log.channels, config=config, prefilter=True)
    assert set(run.outputs) == set(LOGGED_OUTPUTS)
    for name in LOGGED_OUTPUTS:
        np.testing.assert_array_equal(run.outputs[name], expected[name], err_msg=name)
    np.testing.assert_array_equal(run.t, log.t)


def test_selected_outputs_are_the_full_runs_columns(config):
    log = smooth_log(1200, seed=5)
    full = estimate_from_log(log, config).outputs
    some = estimate_from_log(log, config, outputs=ONLINE_OUTPUTS).outputs
    assert list(some) == list(ONLINE_OUTPUTS)
    for name in ONLINE_OUTPUTS:
        np.testing.assert_array_equal(some[name], full[name], err_msg=name)
        assert some[name].dtype == np.float64 and some[name].flags.c_contiguous


def test_unknown_output_is_named(config):
    with pytest.raises(ConfigError, match="q_nonsense"):
        estimate_from_log(smooth_log(50), config, outputs=("q_rough", "q_nonsense"))


def test_float32_outputs_are_the_float64_run_rounded(config):
    """``float32_outputs`` (the diagnostics ``estimate`` keeps at half the memory) hold the
    float64 run's values rounded to float32; the other outputs are unchanged."""
    from drake_jointest.experiments.methods import DIAGNOSTIC_OUTPUTS

    log = smooth_log(1200, seed=5)
    full = estimate_from_log(log, config, outputs=ONLINE_OUTPUTS).outputs
    some = estimate_from_log(log, config, outputs=ONLINE_OUTPUTS,
                             float32_outputs=DIAGNOSTIC_OUTPUTS).outputs
    for name in ONLINE_OUTPUTS:
        if name in DIAGNOSTIC_OUTPUTS:
            assert some[name].dtype == np.float32, name
            np.testing.assert_array_equal(some[name], full[name].astype(np.float32),
                                          err_msg=name)
        else:
            assert some[name].dtype == np.float64, name
            np.testing.assert_array_equal(some[name], full[name], err_msg=name)


def test_method_groups_partition_the_methods_and_each_groups_run_equals_the_whole(
        square_path_log, square_path_estimates):
    """``estimate`` runs one group at a time (and writes it before the next): every method in
    exactly one group, EKF+Motor with the nominal online run whose rough estimate it fuses,
    and each group's estimates bit-identical to those of one call for every method."""
    from drake_jointest.experiments.methods import (
        METHODS,
        estimate_methods,
        method_groups,
    )

    groups = method_groups(list(METHODS))
    assert sorted(m for g in groups for m in g) == sorted(METHODS)
    assert ["InvKine", "KKF-Online"] in groups and ["KKF-Offline-Unc"] in groups
    assert ["InvKine", "KKF-Online", "GYRO", "EKF+Motor"] in method_groups(
        ["GYRO", "EKF+Motor", "KKF-Online", "Motor", "InvKine"])
    assert method_groups(["EKF", "KKF-Offline"]) == [["KKF-Offline"], ["EKF"]]
    whole = square_path_estimates.estimates
    for group in groups:
        part = estimate_methods(square_path_log, methods=group).estimates
        assert sorted(part.names) == sorted(group)
        for name in group:
            for quantity in ("q", "v", "a"):
                np.testing.assert_array_equal(getattr(part[name], quantity),
                                              getattr(whole[name], quantity),
                                              err_msg=f"{name}.{quantity}")
