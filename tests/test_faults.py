"""Fault injection (drake_jointest.sensors.faults): the array kernel and the LeafSystem agree, the
pattern is seeded and matches its configuration, and the estimator-side defences (saturation
detection, chi-square constraint gate) behave as documented."""

import math

import numpy as np
import pytest
import scipy.stats
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.config import load_config
from drake_jointest.estimators.gating import (
    ConstraintGateConfig,
    gate_constraint,
    mask_saturated,
    saturated_samples,
)
from drake_jointest.logs.format import Log
from drake_jointest.logs.playback import AddLogPlayback
from drake_jointest.sensors.config import SensorsConfig
from drake_jointest.sensors.faults import (
    FLAG_NAMES,
    AddSensorFaultInjector,
    FaultConfig,
    FaultPattern,
    apply_faults,
    apply_rows,
)
from drake_jointest.sensors.noise import white_noise_std
from drake_jointest.validation import ConfigError

H = 1e-3
SENSORS = SensorsConfig()
SIGMA_A = float(white_noise_std(SENSORS.ee_accel.noise_density, SENSORS.ee_accel.rate_hz))
COUNT = 2.0 * math.pi / SENSORS.encoder.counts_per_revolution


def channels(T, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * H
    return t, {"ee_accel": np.column_stack([20.0 * np.sin(7.0 * t), 3.0 * np.cos(5.0 * t),
                                            9.81 + 0.1 * rng.normal(size=T)]),
               "motor_position": np.column_stack([np.sin(t), 2.0 * t]),
               "link_gyro": np.column_stack([np.cos(3.0 * t), 0.5 * np.ones(T)]),
               "motor_torque": rng.normal(size=(T, 2))}


ALL_FAULTS = FaultConfig(accel_dropout_fraction=0.05, accel_dropout_bursts=[[0.1005, 0.05]],
                         accel_spike_fraction=0.02, accel_spike_sigma=10.0,
                         accel_saturation_range=15.0,
                         encoder_glitches=[[0.2005, 0.01, 1, 40.0]],
                         gyro_bias_steps=[[0.15, 0, 0.01], [0.25, 0, -0.03]], seed=3)


def test_leaf_system_reproduces_the_array_kernel_sample_for_sample():
    T = 400
    t, data = channels(T)
    expected, record = apply_faults(data, t, ALL_FAULTS, sensor_config=SENSORS)
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=Log(t=t, channels=data))
    injector = AddSensorFaultInjector(
        builder, config=ALL_FAULTS, sensor_config=SENSORS, time_step=H,
        ports={name: playback.GetOutputPort(name) for name in data})
    sinks = {name: LogVectorOutput(injector.GetOutputPort(name), builder, publish_period=H)
             for name in list(data) + ["fault_flags"]}
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(T * H)  # ticks 0 .. T (the sink at t_T records tick T-1)
    context = simulator.get_context()
    # A sink at t_{k+1} records what the injector stored at tick k (fault index k).
    for name in data:
        got = sinks[name].FindLog(context).data().T[1:T + 1]
        np.testing.assert_array_equal(got, expected[name], err_msg=name)
    flags = sinks["fault_flags"].FindLog(context).data().T[1:T + 1]
    np.testing.assert_array_equal(flags, record.flags.astype(float))
    assert record.flags.any(axis=0).all()  # every fault kind occurred in the window


def test_same_seed_same_pattern_other_seed_other_pattern():
    t, data = channels(2000)
    a, ra = apply_faults(data, t, ALL_FAULTS, sensor_config=SENSORS)
    b, rb = apply_faults(data, t, ALL_FAULTS, sensor_config=SENSORS)
    c, rc = apply_faults(data, t, FaultConfig(**{**ALL_FAULTS.__dict__, "seed": 4}),
                         sensor_config=SENSORS)
    np.testing.assert_array_equal(a["ee_accel"], b["ee_accel"])
    np.testing.assert_array_equal(ra.flags, rb.flags)
    assert not np.array_equal(ra["accel_dropout"], rc["accel_dropout"])
    assert not np.array_equal(ra["accel_spike"], rc["accel_spike"])


def test_a_sample_fault_depends_on_its_index_only():
    """Faulting a window alone gives the rows of the whole run (counter-based draws)."""
    t, data = channels(10000)
    whole, rec = apply_faults(data, t, ALL_FAULTS, sensor_config=SENSORS)
    k = np.arange(4100, 4300)  # spans a block boundary (4096)
    pattern = FaultPattern(config=ALL_FAULTS, sensor_config=SENSORS,
                           widths={n: v.shape[1] for n, v in data.items()})
    part, flags = apply_rows({n: v[k] for n, v in data.items()}, pattern.rows(k, t[k]),
                             ALL_FAULTS)
    np.testing.assert_array_equal(part["ee_accel"], whole["ee_accel"][k])
    np.testing.assert_array_equal(flags, rec.flags[k])


def test_fractions_and_burst_durations_are_as_configured():
    T = 100_000
    t, data = channels(T)
    config = FaultConfig(accel_dropout_fraction=0.05, accel_spike_fraction=0.005,
                         accel_dropout_bursts=[[50.0005, 0.2]], seed=11)
    out, rec = apply_faults(data, t, config, sensor_config=SENSORS)
    burst = (t >= 50.0005) & (t < 50.2005)
    assert burst.sum() == 200
    assert rec["accel_dropout"][burst].all()
    for flag, p, n in (("accel_dropout", 0.05, T - 200), ("accel_spike", 0.005, T)):
        count = rec[flag][~burst].sum() if flag == "accel_dropout" else rec[flag].sum()
        assert abs(count - p * n) < 4.0 * math.sqrt(n * p * (1 - p)), (flag, count)
    # NaN exactly where dropped; non-finite nowhere else.
    np.testing.assert_array_equal(np.isnan(out["ee_accel"]).any(axis=1), rec["accel_dropout"])
    np.testing.assert_array_equal(np.isnan(out["ee_accel"]).all(axis=1), rec["accel_dropout"])


def test_record_and_values_of_each_fault():
    T = 400
    t, data = channels(T)
    config = FaultConfig(accel_spike_fraction=0.05, accel_spike_sigma=10.0,
                         encoder_glitches=[[0.2005, 0.01, 1, 40.0]],
                         gyro_bias_steps=[[0.15, 0, 0.01], [0.25, 0, -0.03]], seed=5)
    out, rec = apply_faults(data, t, config, sensor_config=SENSORS)
    # Spikes: exactly ±10 σ_a on every axis of the flagged samples, nothing elsewhere.
    d = out["ee_accel"] - data["ee_accel"]
    np.testing.assert_allclose(np.abs(d[rec["accel_spike"]]), 10.0 * SIGMA_A, rtol=1e-12)
    assert not d[~rec["accel_spike"]].any()
    # Encoder: 40 counts on joint 1 during [0.2005, 0.2105), 10 samples.
    e = out["motor_position"] - data["motor_position"]
    on = (t >= 0.2005) & (t < 0.2105)
    assert on.sum() == 10
    np.testing.assert_allclose(e[on, 1], 40.0 * COUNT, rtol=1e-12)
    assert not e[~on].any() and not e[:, 0].any()
    np.testing.assert_array_equal(rec["encoder_glitch"], on)
    # Gyro bias: +0.01 from 0.15 s, -0.02 in all from 0.25 s, joint 0 only.
    g = out["link_gyro"] - data["link_gyro"]
    want = np.where(t >= 0.25, -0.02, np.where(t >= 0.15, 0.01, 0.0))
    np.testing.assert_allclose(g[:, 0], want, atol=1e-15)
    assert not g[:, 1].any()
    np.testing.assert_array_equal(out["motor_torque"], data["motor_torque"])  # pass-through


def test_saturation_is_clipped_and_detected_as_missing():
    T = 2000
    t, data = channels(T)
    config = FaultConfig(accel_saturation_range=15.0)
    out, rec = apply_faults(data, t, config, sensor_config=SENSORS)
    over = (np.abs(data["ee_accel"]) >= 15.0).any(axis=1)
    assert over.sum() > 100
    np.testing.assert_array_equal(rec["accel_clipped"], over)
    assert np.abs(out["ee_accel"]).max() == 15.0
    # Detection at the estimator boundary finds exactly the clipped samples ...
    masked, mask = mask_saturated(out["ee_accel"], full_scale=15.0)
    np.testing.assert_array_equal(mask, over | (np.abs(data["ee_accel"]) >= 15.0 - 0.0327)
                                  .any(axis=1))
    assert np.isnan(masked[mask]).all() and np.isfinite(masked[~mask]).all()
    # ... and a reading one LSB below full scale is trusted.
    lsb = 0.01
    probe = np.array([[15.0 - 1.5 * lsb, 0.0, 0.0], [-15.0 + 0.5 * lsb, 0.0, 0.0],
                      [np.nan, 0.0, 0.0]])
    np.testing.assert_array_equal(saturated_samples(probe, full_scale=15.0, lsb=lsb),
                                  [False, True, False])


def test_gate_rejection_rate_of_consistent_samples_is_the_chi2_tail():
    """With r ~ N(0, σ² I₃), P(d² > 16.27) = chi2(3).sf(16.27) ≈ 0.1 % (scipy)."""
    config = ConstraintGateConfig(threshold=16.27, sigma=0.3, max_consecutive_rejections=5)
    rng = np.random.default_rng(0)
    r = 0.3 * rng.normal(size=(200_000, 3))
    rejected = sum(not gate_constraint(x, 0, config)[0] for x in r)
    p = scipy.stats.chi2(3).sf(16.27)
    assert abs(rejected - p * r.shape[0]) < 4.0 * math.sqrt(r.shape[0] * p)


def test_gate_rejects_a_spike_and_escapes_a_lockout_after_m_rejections():
    config = ConstraintGateConfig(threshold=16.27, sigma=0.3, max_consecutive_rejections=3)
    spike = np.full(3, 10.0 * 0.155)
    accept, d2, count = gate_constraint(spike, 0, config)
    assert not accept and count == 1
    assert d2 == pytest.approx(3 * (1.55 / 0.3) ** 2)
    # A sustained offset: rejected M times, then accepted, then the count starts again.
    decisions, count = [], 0
    for _ in range(8):
        accept, _, count = gate_constraint(spike, count, config)
        decisions.append(accept)
    assert decisions == [False, False, False, True, False, False, False, True]
    assert gate_constraint(spike, 0, ConstraintGateConfig(threshold=0.0))[0]  # off


@pytest.mark.parametrize("field, value, match", [
    ("accel_dropout_fraction", 1.0, "accel_dropout_fraction"),
    ("accel_dropout_bursts", [[1.0]], r"accel_dropout_bursts\[0\]"),
    ("accel_dropout_bursts", [[1.0, -0.1]], "duration"),
    ("encoder_glitches", [[1.0, 0.1, 0.5, 3.0]], "joint"),
    ("gyro_bias_steps", [[1.0, -1, 0.1]], "joint"),
    ("seed", -1, "seed"),
])
def test_bad_config_names_the_field(field, value, match):
    with pytest.raises(ConfigError, match=match):
        FaultConfig(**{field: value}).validate("faults")


def test_joint_out_of_range_and_spikes_without_noise_are_refused():
    t, data = channels(10)
    with pytest.raises(ConfigError, match=r"encoder_glitches\[0\].*joint 5"):
        apply_faults(data, t, FaultConfig(encoder_glitches=[[0, 1, 5, 1]]),
                     sensor_config=SENSORS)
    quiet = SensorsConfig()
    quiet.ee_accel.noise_density = 0.0
    with pytest.raises(ConfigError, match="noise_density"):
        apply_faults(data, t, FaultConfig(accel_spike_fraction=0.1), sensor_config=quiet)


def test_config_loads_from_yaml(tmp_path):
    path = tmp_path / "faults.yaml"
    path.write_text("accel_dropout_fraction: 0.05\naccel_dropout_bursts: [[2.0, 0.2]]\n"
                    "gyro_bias_steps: [[1.0, 0, 0.01]]\nseed: 7\n")
    config = load_config(FaultConfig, filename=path)
    assert config.accel_dropout_bursts == [[2.0, 0.2]] and config.seed == 7
    assert set(FLAG_NAMES) >= {"accel_dropout", "accel_spike"}
