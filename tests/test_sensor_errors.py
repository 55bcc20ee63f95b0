"""Sensor-side error models (sensors/errors.py) against analytic values and independent
computations: zero errors change nothing, the true accelerometer's mount, sensitivity, bias,
resolution, bandwidth, own clock and latency, the torque signal's noise and ripple, the
encoders' eccentricity, and the seeded draw."""

import dataclasses as dc
import json
import math

import numpy as np
import pytest
import scipy.signal
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import RevoluteJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LogVectorOutput,
    Sine,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from drake_jointest.config import dump_config, load_config
from drake_jointest.plant.models import model_path
from drake_jointest.sensors import (
    G0,
    AccelerometerConfig,
    AddEeAccelerometer,
    AddEncoders,
    AddSensors,
    AddTorqueSensor,
    EncoderConfig,
    SensorChannel,
    SensorsConfig,
    TorqueSensorConfig,
    sampled_values,
    white_noise_std,
)
from drake_jointest.sensors.errors import (
    ADIS16400_ACCEL_LSB_M_S2,
    AccelerometerErrors,
    EncoderErrors,
    SensorErrorDistribution,
    SensorErrors,
    TorqueSignalErrors,
    draw_sensor_errors,
    resampling_delay,
    truth_record,
)
from drake_jointest.sensors.sensor_array import SensorArray
from drake_jointest.validation import ConfigError

H = 1e-3          # the controller grid (1 kHz)
F_D = 819.2       # the ADIS16400's own clock
GRAVITY = 9.81    # Drake's default gravity magnitude


def _log_run(builder, ports: dict, duration: float, setup=None) -> dict:
    """(t_n, y_n) of each port logged on the 1 kHz grid (sample n taken at t_n)."""
    logs = {k: LogVectorOutput(p, builder, publish_period=H) for k, p in ports.items()}
    simulator = Simulator(builder.Build())
    if setup is not None:
        setup(simulator.get_mutable_context())
    simulator.AdvanceTo(duration)
    return {k: sampled_values(log.FindLog(simulator.get_context())) for k, log in logs.items()}


def _welded_box(builder, R_WB: RotationMatrix):
    """A discrete plant with one body welded to the world at rotation R_WB (at rest)."""
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=H), builder)
    box = plant.AddRigidBody("box", SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1))
    plant.WeldFrames(plant.world_frame(), box.body_frame(), RigidTransform(R_WB, [0, 0, 1]))
    plant.Finalize()
    return plant


def _quiet_accel(**kwargs) -> AccelerometerConfig:
    return AccelerometerConfig(**{**dict(noise_density=0.0, bias=[0.0, 0.0, 0.0], range=1e6),
                                  **kwargs})


def _ramp(builder, y0, y1, duration):
    """u(t) = y0 + (y1 - y0) t / duration, exact at every tick (first-order hold)."""
    traj = PiecewisePolynomial.FirstOrderHold(
        [0.0, duration], np.column_stack([np.atleast_1d(y0), np.atleast_1d(y1)]))
    return builder.AddSystem(TrajectorySource(traj)).get_output_port()


# ---------------------------------------------------------------------------------------
# Zero errors: the sensors are today's.

#: Every error field written out as zero / empty, loaded through YAML.
ZERO_ERRORS_YAML = """
ee_accel: {rpy_rad: [0, 0, 0], xyz_m: [0, 0, 0], scale: [0, 0, 0],
           cross_axis: [0, 0, 0, 0, 0, 0], bias_m_s2: [0, 0, 0],
           bias_random_walk: [0, 0, 0], quantum_m_s2: 0.0, bandwidth_hz: 0.0,
           sample_rate_hz: 0.0, clock_phase_s: 0.0, latency_s: 0.0}
torque: {noise_std_nm: [0, 0], offset_nm: [0, 0], ripple_orders: [4.0],
         ripple_amplitude_nm: [[0.0], [0.0]], quantum_nm: [0, 0]}
encoder: {eccentricity_rad: [0, 0], eccentricity_phase_rad: [1.0, 2.0]}
"""


def _swinging_arm(add_sensors, duration=0.3):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=H), builder)
    Parser(plant).AddModels(str(model_path("planar_2link")))
    plant.Finalize()
    q_src = builder.AddSystem(Sine(np.array([1.0, 2.0]), np.array([3.0, 5.0]),
                                   np.array([0.1, 0.2]))).get_output_port(0)
    ports = add_sensors(builder, plant, q_src)
    return _log_run(builder, ports, duration, lambda c: plant.SetPositionsAndVelocities(
        plant.GetMyMutableContextFromRoot(c), [0.3, -0.6, 1.0, -2.0]))


def test_zero_errors_give_the_nominal_sensors_bit_for_bit():
    """Default errors, every error field explicitly zero (YAML) and the single-sensor helpers
    (which know no errors: the sensors as they were) give identical signals, with noise, bias,
    the anti-alias filter, clipping and both quantizers active."""
    base = dict(encoder=EncoderConfig(counts_per_revolution=4096),
                torque=TorqueSensorConfig(noise_std=0.05),
                ee_accel=AccelerometerConfig(body="link_2", xyz=[0.3, 0.0, 0.0],
                                             bias=[0.1, 0.0, -0.2], anti_alias_hz=80.0,
                                             range=12.0), seed=4)
    zero = load_config(SensorErrors, data=ZERO_ERRORS_YAML)
    assert zero.torque.num_joints() == 2

    def bus(errors):
        def add(builder, plant, q_src):
            config = SensorsConfig(**base, errors=errors)
            return AddSensors(builder, plant=plant, config=config, q_motor=q_src,
                              motor_torque=q_src).ports
        return add

    def singles(builder, plant, q_src):
        config = SensorsConfig(**base)
        return {"motor_position": AddEncoders(builder, q_motor=q_src, config=config.encoder
                                              ).get_output_port(),
                "motor_torque": AddTorqueSensor(builder, motor_torque=q_src,
                                                config=config.torque, seed=config.seed
                                                ).get_output_port(),
                "ee_accel": AddEeAccelerometer(builder, plant=plant, config=config.ee_accel,
                                               seed=config.seed)[0].get_output_port()}

    runs = [_swinging_arm(bus(SensorErrors())), _swinging_arm(bus(zero)),
            _swinging_arm(singles)]
    for key in runs[0]:
        for other in runs[1:]:
            np.testing.assert_array_equal(runs[0][key][1], other[key][1], err_msg=key)
    assert np.any(np.abs(runs[0]["ee_accel"][1]) == 12.0)  # the clip is active
    # ... and an error that is not zero changes the reading (the comparison can fail).
    tiny = SensorErrors(ee_accel=AccelerometerErrors(scale=[1e-9, 0.0, 0.0]))
    changed = _swinging_arm(bus(tiny))
    assert not np.array_equal(changed["ee_accel"][1], runs[0]["ee_accel"][1])
    np.testing.assert_array_equal(changed["motor_position"][1], runs[0]["motor_position"][1])


def test_truth_record_of_zero_errors_is_the_nominal_sensor():
    config = SensorsConfig(ee_accel=AccelerometerConfig(xyz=[0.1, 0.02, 0.05],
                                                        rpy=[0.1, -0.2, 0.3],
                                                        bias=[0.02, -0.015, 0.03]))
    truth = truth_record(config, SensorErrors())
    json.dumps(truth)
    assert truth["accel_mount"] == {"xyz_m": [0.1, 0.02, 0.05], "rpy_rad": [0.1, -0.2, 0.3]}
    assert truth["accel_delay_s"] == 0.0 and truth["accel_scale"] == [1.0, 1.0, 1.0]
    assert truth["accel_bias_m_s2"] == [0.02, -0.015, 0.03]
    assert truth["accel_sample_rate_hz"] == 1000.0


# ---------------------------------------------------------------------------------------
# The true accelerometer at rest: R_StW (-g) through K, plus the bias.

def _at_rest_reading(errors: AccelerometerErrors, *, R_WB=RotationMatrix(), seed=0,
                     noise=False, duration=0.05, **accel):
    builder = DiagramBuilder()
    plant = _welded_box(builder, R_WB)
    cfg = _quiet_accel(body="box", **accel)
    if noise:
        cfg.noise_density = AccelerometerConfig().noise_density
    config = SensorsConfig(ee_accel=cfg, errors=SensorErrors(ee_accel=errors), seed=seed)
    bus = AddSensors(builder, plant=plant, config=config)
    return _log_run(builder, {"a": bus.ports["ee_accel"]}, duration)["a"], config


def test_one_degree_roll_error_moves_gravity_into_y():
    (t, y), _ = _at_rest_reading(AccelerometerErrors(rpy_rad=[math.radians(1.0), 0.0, 0.0]))
    # R_WSt = Rx(1 deg): f = Rx^T (0, 0, g) = (0, g sin 1 deg, g cos 1 deg).
    expected = [0.0, GRAVITY * math.sin(math.radians(1.0)), GRAVITY * math.cos(math.radians(1))]
    np.testing.assert_allclose(y, np.repeat(np.array(expected)[:, None], t.size, 1),
                               rtol=0, atol=1e-12)
    assert abs(expected[1]) > 0.17  # g sin 1 deg = 0.171 m/s^2: not the nominal 0


def test_at_rest_reading_is_K_R_StW_minus_g_plus_bias_with_the_recorded_mount():
    """Every accelerometer error at once (drawn), no noise: the reading is
    K R_StW (-g_W) + b, with R_WSt = R_WB R_BSn R_SnSt composed here (and the truth record's
    mount must be that pose), then rounded to 3.33 mg."""
    errors = draw_sensor_errors(SensorErrorDistribution(), num_joints=6, seed=11).ee_accel
    errors.bias_random_walk = [0.0, 0.0, 0.0]
    R_WB = RotationMatrix(RollPitchYaw([0.4, -0.3, 1.2]))
    nominal = dict(xyz=[0.05, -0.02, 0.1], rpy=[0.2, 0.5, -0.1], bias=[0.02, -0.015, 0.03])
    (t, y), config = _at_rest_reading(errors, R_WB=R_WB, **nominal)
    truth = truth_record(config, SensorErrors(ee_accel=errors))
    # R_BSt = R_BSn R_SnSt: the misalignment turns the sensor about its own nominal axes.
    R_BSt = (RotationMatrix(RollPitchYaw(nominal["rpy"]))
             @ RotationMatrix(RollPitchYaw(errors.rpy_rad)))
    np.testing.assert_allclose(RotationMatrix(RollPitchYaw(
        truth["accel_mount"]["rpy_rad"])).matrix(), R_BSt.matrix(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(truth["accel_mount"]["xyz_m"],
                               np.add(nominal["xyz"], errors.xyz_m), rtol=0, atol=1e-15)
    f = (R_WB @ R_BSt).inverse() @ np.array([0.0, 0.0, GRAVITY])
    K = np.array(truth["accel_sensitivity"])
    b = np.array(truth["accel_bias_m_s2"])
    q = truth["accel_quantum_m_s2"]
    expected = np.round((K @ f + b) / q) * q
    np.testing.assert_allclose(y, np.repeat(expected[:, None], t.size, 1), rtol=0, atol=1e-12)
    # The nominal mount would read something else (misalignment ~1 deg: > 2 quanta).
    R_BSn = RotationMatrix(RollPitchYaw(nominal["rpy"]))
    f_nominal = (R_WB @ R_BSn).inverse() @ np.array([0.0, 0.0, GRAVITY])
    assert np.max(np.abs(expected - (f_nominal + b))) > 2 * q


def test_scale_then_bias_order_and_no_quantization():
    e = AccelerometerErrors(scale=[0.0, 0.0, 0.01], bias_m_s2=[0.0, 0.0, 0.1])
    (_, y), _ = _at_rest_reading(e)
    assert y[2, 0] == pytest.approx(1.01 * GRAVITY + 0.1, abs=1e-12)   # K f + b
    assert abs(y[2, 0] - 1.01 * (GRAVITY + 0.1)) > 1e-4                 # not K (f + b)


def test_lever_arm_error_on_a_spinning_body_reads_the_true_radius():
    """A body spinning at w about the vertical axis (gravity along it, no torque): the
    accelerometer at p_BS reads R_SB (-w^2 [p_x, p_y, 0]) + (0, 0, g) rotated; the lever-arm
    error moves p."""
    w = 6.0
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=H), builder)
    disk = plant.AddRigidBody("disk", SpatialInertia.SolidCylinderWithMass(
        2.0, 0.2, 0.05, [0, 0, 1]))
    plant.AddJoint(RevoluteJoint("spin", plant.world_frame(), disk.body_frame(), [0, 0, 1]))
    plant.Finalize()
    p_nominal = np.array([0.15, 0.0, 0.02])
    delta = np.array([0.004, -0.003, 0.002])
    config = SensorsConfig(ee_accel=_quiet_accel(body="disk", xyz=p_nominal.tolist()),
                           errors=SensorErrors(ee_accel=AccelerometerErrors(
                               xyz_m=delta.tolist())))
    bus = AddSensors(builder, plant=plant, config=config)
    t, y = _log_run(builder, {"a": bus.ports["ee_accel"]}, 0.02, lambda c: (
        plant.SetVelocities(plant.GetMyMutableContextFromRoot(c), [w])))["a"]
    p = np.array(truth_record(config, config.errors)["accel_mount"]["xyz_m"])
    np.testing.assert_allclose(p, p_nominal + delta, rtol=0, atol=1e-15)
    # S is aligned with B (no rotation error): f_S = -w^2 (p_x, p_y, 0) + (0, 0, g) in B,
    # constant in B however the disk has turned.
    expected = np.array([-w * w * p[0], -w * w * p[1], GRAVITY])
    np.testing.assert_allclose(y, np.repeat(expected[:, None], t.size, 1), atol=1e-9)
    assert abs(w * w * delta[0]) > 0.1  # 0.144 m/s^2: the nominal radius reads otherwise


# ---------------------------------------------------------------------------------------
# Own clock, latency, bandwidth, resolution: the device model on a known input.

def _clocked_sensor(source, *, duration, num_inputs=1, compiled=None, **device):
    builder = DiagramBuilder()
    src = source(builder)
    sensor = builder.AddSystem(SensorArray(compiled=compiled, channels=[SensorChannel(
        name="y", input_name="u", num_inputs=num_inputs, rate_hz=1.0 / H, **device)]))
    builder.Connect(src, sensor.GetInputPort("u"))
    return _log_run(builder, {"y": sensor.GetOutputPort("y")}, duration)["y"]


def test_latency_on_the_grid_clock_shifts_by_whole_ticks():
    """Device clock = the grid: the latest readable sample is floor((t_k - d) / h), so d =
    2 ms shifts the signal by exactly 2 samples and d = 1.5 ms as well."""
    ramp = lambda b: _ramp(b, 0.0, 1.0, 1.0)  # noqa: E731
    for d in (2e-3, 1.5e-3):
        t, y = _clocked_sensor(ramp, duration=0.2, latency_s=d)
        np.testing.assert_allclose(y[0, 2:], t[:-2], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(y[0, :2], [0.0, 0.0])  # the device ran at rest before


def test_own_clock_changes_value_at_819_2_hz_and_the_age_follows_the_rule():
    """A ramp u = t read by a device with its own 819.2 Hz clock (phase phi) and latency d:
    linear interpolation is exact for a ramp, so the reading at t_k is the time tau_j* of the
    sample read, which must be the latest with tau_j + d <= t_k."""
    phi, d, T = 0.3e-3, 1.4e-3, 5.0
    t, y = _clocked_sensor(lambda b: _ramp(b, 0.0, 10.0, 10.0), duration=T,
                           device_rate_hz=F_D, device_phase_s=phi, latency_s=d)
    tau = y[0]
    j = (tau - phi) * F_D
    np.testing.assert_allclose(j[t > 0.01], np.round(j[t > 0.01]), rtol=0, atol=1e-6)
    # Distinct runs: one new value per device sample, 819.2 per second. The samples taken
    # up to t = 0 (j <= floor(-phi f_d)) all hold the initial reading.
    changes = np.count_nonzero(np.diff(tau) != 0.0)
    expected = (math.floor((t[-1] - d - phi) * F_D)
                - max(math.floor((t[0] - d - phi) * F_D), math.floor(-phi * F_D)))
    assert changes == expected
    steady = np.count_nonzero(np.diff(tau)[t[1:] > 0.01] != 0.0)
    assert abs(steady / (t[-1] - 0.01) - F_D) < 1.0 / (t[-1] - 0.01)
    # The age beyond the latency lies in [0, 1/f_d) and matches the rule's statistics.
    k = t > 0.01
    age = t[k] - d - tau[k]
    assert age.min() >= -1e-9 and age.max() < 1.0 / F_D
    rule = resampling_delay(grid_rate_hz=1.0 / H, device_rate_hz=F_D, phase_s=phi,
                            latency_s=d, num_ticks=t.size)[k]
    np.testing.assert_allclose(age, rule, rtol=0, atol=1e-9)
    # 1000 / 819.2 = 625 / 512: the age cycles through 625 values 1/512 ms apart.
    levels = np.unique(np.round(age * 512e3))
    assert levels.size == 625 and np.all(np.diff(levels) == 1.0)
    # Mean age: (624 / 2) / 512 ms plus the offset of the lattice, in [0, 1/512 ms).
    assert 312 / 512e3 - 1e-12 <= age.mean() < 313 / 512e3


def _sines(builder, amplitudes, freqs):
    return builder.AddSystem(Sine(np.array(amplitudes), 2 * np.pi * np.array(freqs),
                                  np.zeros(len(freqs)))).get_output_port(0)


def test_latency_and_clock_delay_by_cross_correlation():
    """A band-limited signal (3-17 Hz): the delay that best aligns the reading with the true
    signal is the truth record's accel_delay_s (latency + mean resampling age + the
    bandwidth filter's group delay)."""
    phi, d, T = 0.5e-3, 1.7e-3, 4.0
    freqs = np.array([3.0, 7.0, 11.0, 17.0])
    amps = np.array([1.0, 0.7, 0.5, 0.3])
    t, y = _clocked_sensor(lambda b: _sines(b, amps, freqs), duration=T, num_inputs=4,
                           device_rate_hz=F_D, device_phase_s=phi, latency_s=d,
                           front_end_hz=330.0, front_end_order=2)
    signal = y.sum(axis=0)
    lags = np.arange(0.0, 5e-3, 2e-6)
    keep = t > 0.1

    def u(s):
        return np.sum(amps[:, None] * np.sin(2 * np.pi * freqs[:, None] * s), axis=0)

    err = [np.mean((signal[keep] - u(t[keep] - lag)) ** 2) for lag in lags]
    measured = lags[int(np.argmin(err))]
    config = SensorsConfig(errors=SensorErrors(ee_accel=AccelerometerErrors(
        sample_rate_hz=F_D, clock_phase_s=phi, latency_s=d, bandwidth_hz=330.0)))
    truth = truth_record(config, config.errors)
    assert truth["accel_latency_s"] == d
    # 10 us: five steps of the lag grid; the age's sawtooth averages out over its 625-tick
    # cycle and the filter's group delay is flat to < 2 us below 20 Hz.
    assert abs(measured - truth["accel_delay_s"]) < 10e-6, (measured, truth["accel_delay_s"])
    # Both the resampling age (~0.61 ms) and the filter (0.27 ms) are part of the delay.
    assert measured - d > truth["accel_resampling_delay_s"] + 0.2e-3


def _analytic_butterworth(f, fc, fs, order):
    """Bilinear (pre-warped) Butterworth: H_d(exp(j w T)) = H_a(j 2 fs tan(w T / 2))."""
    s = 1j * np.tan(np.pi * f / fs) / np.tan(np.pi * fc / fs)
    return 1.0 / (1.0 + s) if order == 1 else 1.0 / (s * s + math.sqrt(2.0) * s + 1.0)


@pytest.mark.parametrize("order", [1, 2])
def test_bandwidth_attenuation_matches_the_analytic_response(order):
    """The 330 Hz sensor bandwidth (on the grid clock, so the input samples are exact) gives
    the analytic gain and phase at 100, 200 and 330 Hz (-3 dB there)."""
    freqs = [100.0, 200.0, 330.0]
    t, y = _clocked_sensor(lambda b: _sines(b, [1.0, 1.0, 1.0], freqs), duration=0.6,
                           num_inputs=3, front_end_hz=330.0, front_end_order=order)
    keep = t >= 0.3
    for i, f in enumerate(freqs):
        w = 2 * np.pi * f * t[keep]
        coef, *_ = np.linalg.lstsq(np.column_stack([np.sin(w), np.cos(w)]), y[i, keep],
                                   rcond=None)
        gain = complex(coef[0], coef[1])
        np.testing.assert_allclose(gain, _analytic_butterworth(f, 330.0, 1.0 / H, order),
                                   atol=1e-9)
        if f == 330.0:
            assert abs(abs(gain) - 1 / math.sqrt(2)) < 1e-9  # -3 dB at the bandwidth


def test_clocked_accelerometer_chain_equals_an_independent_resampling():
    """The whole true-accelerometer device (819.2 Hz clock, 330 Hz bandwidth, sensitivity,
    bias, latency) on a known input equals numpy/scipy: np.interp of the 1 kHz samples at
    tau_j, K u + b, scipy's Butterworth at 819.2 Hz (started at steady state), then the
    sample j*(k) = floor((t_k - d - phi) f_d) held on the grid."""
    e = draw_sensor_errors(SensorErrorDistribution(), num_joints=6, seed=5).ee_accel
    K = e.sensitivity_matrix()
    freqs = [40.0, 90.0, 150.0]
    t, y = _clocked_sensor(lambda b: _sines(b, [1.0, 2.0, 0.5], freqs), duration=0.5,
                           num_inputs=3, input_matrix=K, bias=e.bias_m_s2,
                           front_end_hz=e.bandwidth_hz, front_end_order=2,
                           device_rate_hz=F_D, device_phase_s=e.clock_phase_s,
                           latency_s=e.latency_s)
    u = np.array([a * np.sin(2 * np.pi * f * t) for a, f in zip([1.0, 2.0, 0.5], freqs)])
    j = np.arange(0, int(t[-1] * F_D) + 1)
    tau = e.clock_phase_s + j / F_D
    taken = tau <= t[-1]
    u_dev = np.array([np.interp(tau[taken], t, row) for row in u])
    a = K @ u_dev + np.asarray(e.bias_m_s2)[:, None]
    b_, a_ = scipy.signal.butter(2, e.bandwidth_hz, fs=F_D)
    zi = scipy.signal.lfilter_zi(b_, a_)
    a0 = K @ u[:, 0] + np.asarray(e.bias_m_s2)   # the device at rest on the t = 0 input
    z = np.array([scipy.signal.lfilter(b_, a_, row, zi=zi * r0)[0] for row, r0 in zip(a, a0)])
    read = np.floor((t - e.latency_s - e.clock_phase_s) * F_D + 1e-9).astype(int)
    expected = np.where(read >= 0, z[:, np.maximum(read, 0)], a0[:, None])
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-9)


def test_compiled_and_numpy_paths_agree():
    """The compiled kernel (error stages) and the numpy reference path give the same signals
    for every stage at once: clock, latency, matrix, bias walk, noise, both filters, clip,
    round; and harmonics with an angle of its own."""
    e = draw_sensor_errors(SensorErrorDistribution(), num_joints=6, seed=2).ee_accel
    device = dict(num_inputs=3, input_matrix=e.sensitivity_matrix(), bias=e.bias_m_s2,
                  bias_walk_std=0.01, noise_std=0.05, front_end_hz=330.0, low_pass_hz=120.0,
                  saturation=1.0, quantum=e.quantum_m_s2, device_rate_hz=F_D,
                  device_phase_s=e.clock_phase_s, latency_s=e.latency_s, seed=3)
    src = lambda b: _sines(b, [1.0, 2.0, 0.5], [40.0, 90.0, 150.0])  # noqa: E731
    a = _clocked_sensor(src, duration=0.3, compiled=True, **device)[1]
    b = _clocked_sensor(src, duration=0.3, compiled=False, **device)[1]
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    q = e.quantum_m_s2
    assert np.max(np.abs(a)) == np.round(1.0 / q) * q and np.ptp(a) > 1.0  # clipped, rounded
    harmonic = dict(num_inputs=2, harmonic_orders=[1.0, 3.0],
                    harmonic_amplitude=[[0.1, 0.02], [0.05, 0.0]],
                    harmonic_phase=[[0.3, 1.0], [2.0, 0.0]], quantum=1e-3,
                    quantization="floor", noise_std=0.01, seed=1)
    src = lambda b: _ramp(b, [0.0, 1.0], [20.0, -9.0], 1.0)  # noqa: E731
    a = _clocked_sensor(src, duration=0.3, compiled=True, **harmonic)[1]
    b = _clocked_sensor(src, duration=0.3, compiled=False, **harmonic)[1]
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def mixed_channels() -> list[SensorChannel]:
    """At 1 kHz: a harmonic torque channel reading an angle port, a noisy filtered plain
    channel and a clocked accelerometer channel with drawn errors."""
    e = draw_sensor_errors(SensorErrorDistribution(), num_joints=6, seed=4).ee_accel
    return [
        SensorChannel(name="torque", input_name="tau", num_inputs=2, rate_hz=1000.0,
                      noise_std=[0.02, 0.01], bias=[0.1, -0.1], quantum=[0.01, 0.005],
                      harmonic_orders=[4.0, 24.0], harmonic_amplitude=[[0.05, 0.01], [0.0, 0.02]],
                      harmonic_phase=[[0.1, 0.2], [0.3, 0.4]], angle_input_name="theta",
                      seed=1, stream="torque"),
        SensorChannel(name="plain", input_name="p", num_inputs=3, selector=[2, 0],
                      rate_hz=1000.0, noise_std=0.01, low_pass_hz=60.0, seed=1, stream="plain"),
        SensorChannel(name="accel", input_name="a", num_inputs=3, rate_hz=1000.0,
                      input_matrix=e.sensitivity_matrix(), noise_std=0.03, bias_walk_std=1e-3,
                      front_end_hz=330.0, quantum=e.quantum_m_s2, device_rate_hz=F_D,
                      device_phase_s=e.clock_phase_s, latency_s=e.latency_s, seed=1,
                      stream="accel"),
    ]


def test_compiled_and_numpy_paths_agree_for_a_mixed_array():
    """One array with, at 1 kHz, a harmonic channel reading an angle port, a noisy filtered
    plain channel and two clocked channels (one compiled call for the group and the first,
    one more for the second), and a plain channel at 100 Hz: both paths agree."""
    channels = [
        *mixed_channels(),
        SensorChannel(name="late", input_name="l", num_inputs=3, rate_hz=1000.0,
                      latency_s=2.5e-3, noise_std=0.02, seed=1, stream="late"),
        SensorChannel(name="slow", input_name="s", num_inputs=3, rate_hz=100.0, noise_std=0.1,
                      seed=1, stream="slow"),
    ]

    def run(compiled):
        builder = DiagramBuilder()
        sines = _sines(builder, [1.0, 2.0, 0.5], [4.0, 9.0, 15.0])
        theta = _ramp(builder, [0.0, 1.0], [20.0, -9.0], 1.0)
        array = builder.AddSystem(SensorArray(channels=channels, compiled=compiled))
        for port in ("p", "a", "l", "s"):
            builder.Connect(sines, array.GetInputPort(port))
        builder.Connect(theta, array.GetInputPort("tau"))
        builder.Connect(theta, array.GetInputPort("theta"))
        return _log_run(builder, {c.name: array.GetOutputPort(c.name) for c in channels}, 0.3)

    a, b = run(None), run(False)
    for key in a:
        np.testing.assert_allclose(a[key][1], b[key][1], rtol=0, atol=1e-12, err_msg=key)
        assert np.ptp(a[key][1]) > 0.1, key


def test_quantization_step_is_3_33_mg_at_rest_with_noise():
    errors = draw_sensor_errors(SensorErrorDistribution(), num_joints=6, seed=1).ee_accel
    (t, y), _ = _at_rest_reading(errors, noise=True, duration=1.0, seed=3)
    q = 3.33e-3 * G0
    assert errors.quantum_m_s2 == ADIS16400_ACCEL_LSB_M_S2 == q
    levels = y / q
    np.testing.assert_allclose(levels, np.round(levels), rtol=0, atol=1e-9)
    steps = np.diff(np.unique(np.round(levels[0])))
    assert steps.min() == 1.0 and np.unique(np.round(levels[0])).size >= 3


def test_white_noise_is_the_density_at_the_devices_own_rate():
    """The device samples (one per read index of the rule) of a resting accelerometer with
    its own 819.2 Hz clock are white with std density sqrt(819.2) (not sqrt(1000), 10 %
    more, of the nominal grid)."""
    e = AccelerometerErrors(sample_rate_hz=F_D, clock_phase_s=0.4e-3, latency_s=1.2e-3)
    (t, y), _ = _at_rest_reading(e, noise=True, duration=5.0, seed=8)
    read = np.floor((t - e.latency_s - e.clock_phase_s) * F_D + 1e-9)
    first = np.concatenate([[False], np.diff(read) > 0])   # one entry per device sample
    r = y[:, first] - np.array([0.0, 0.0, GRAVITY])[:, None]
    N = r.shape[1]
    assert N > 4000
    sigma = white_noise_std(AccelerometerConfig().noise_density, F_D)
    assert np.all(np.abs(r.std(axis=1) / sigma - 1) < 5 / math.sqrt(2 * N))
    rho = np.sum(r[:, 1:] * r[:, :-1], axis=1) / np.sum(r * r, axis=1)
    assert np.all(np.abs(rho) < 5 / math.sqrt(N))   # white: one value per device sample


# ---------------------------------------------------------------------------------------
# Torque signal and encoders.

def _motor_bus(errors: SensorErrors, *, tau, speed, duration, seed=0, noise_std=0.0):
    """The encoder and torque channels of AddSensors reading a motor angle ramp at ``speed``
    (rad/s) and a constant torque ``tau``."""
    builder = DiagramBuilder()
    plant = _welded_box(builder, RotationMatrix())
    n = len(tau)
    q = _ramp(builder, np.zeros(n), np.full(n, speed * 10.0), 10.0)
    torque = builder.AddSystem(ConstantVectorSource(np.asarray(tau, dtype=float)))
    config = SensorsConfig(ee_accel=AccelerometerConfig(enabled=False),
                           torque=TorqueSensorConfig(noise_std=noise_std),
                           errors=errors, seed=seed)
    bus = AddSensors(builder, plant=plant, config=config, q_motor=q,
                     motor_torque=torque.get_output_port())
    return _log_run(builder, bus.ports, duration)


def test_torque_noise_std_offset_and_ripple_frequency_and_amplitude():
    """2 rev/s at the motor for 4 s: the ripple of order 24 is a 48 Hz line of the drawn
    amplitude (FFT, an exact bin), the offset is the mean, the rest is white with the drawn
    std in quadrature with the nominal one."""
    speed, T = 2.0 * 2 * np.pi, 4.0
    torque = TorqueSignalErrors(noise_std_nm=[0.1, 0.02], offset_nm=[0.05, -0.03],
                                ripple_orders=[4.0, 24.0],
                                ripple_amplitude_nm=[[0.0, 0.08], [0.03, 0.0]],
                                ripple_phase_rad=[[0.0, 1.1], [2.0, 0.0]])
    tau = [1.5, -0.4]
    data = _motor_bus(SensorErrors(torque=torque), tau=tau, speed=speed, duration=T, seed=9,
                      noise_std=0.05)
    t, y = data["motor_torque"]
    y, t = y[:, :4000], t[:4000]
    N = t.size
    r = y - np.asarray(tau)[:, None]
    spectrum = np.abs(np.fft.rfft(r - r.mean(axis=1, keepdims=True), axis=1)) * 2 / N
    f = np.fft.rfftfreq(N, H)
    ripple_hz = [24 * 2.0, 4 * 2.0]   # order x motor revolutions per second
    for i, (fr, a) in enumerate(zip(ripple_hz, [0.08, 0.03])):
        peak = int(np.argmax(spectrum[i]))
        assert f[peak] == pytest.approx(fr)
        sigma = math.sqrt(0.05 ** 2 + torque.noise_std_nm[i] ** 2)
        assert abs(spectrum[i, peak] - a) < 5 * sigma * math.sqrt(2.0 / N)
        w = 2 * np.pi * fr * t
        X = np.column_stack([np.ones(N), np.sin(w), np.cos(w)])
        coef, *_ = np.linalg.lstsq(X, r[i], rcond=None)
        assert abs(coef[0] - torque.offset_nm[i]) < 5 * sigma / math.sqrt(N)
        residual = r[i] - X @ coef
        assert abs(residual.std() / sigma - 1.0) < 5 / math.sqrt(2 * N)


def test_torque_quantization_rounds_to_the_configured_step():
    q = [0.01, 0.004]
    data = _motor_bus(SensorErrors(torque=TorqueSignalErrors(noise_std_nm=[0.05, 0.01],
                                                             quantum_nm=q)),
                      tau=[1.5, -0.4], speed=1.0, duration=0.3, seed=2)
    y = data["motor_torque"][1]
    levels = y / np.asarray(q)[:, None]
    np.testing.assert_allclose(levels, np.round(levels), rtol=0, atol=1e-9)
    assert all(np.unique(np.round(row)).size > 3 for row in levels)


def test_encoder_eccentricity_has_the_period_of_one_motor_revolution():
    """The encoder reads floor((theta + A sin(theta + phi)) / Delta) Delta: the error minus the
    eccentricity lies in (-Delta, 0], and its spectrum over 3 revolutions per second is one
    line at 3 Hz of amplitude A."""
    A, phi = [2e-4, 5e-5], [0.7, -2.0]
    speed, T = 3.0 * 2 * np.pi, 2.0
    data = _motor_bus(SensorErrors(encoder=EncoderErrors(eccentricity_rad=A,
                                                         eccentricity_phase_rad=phi)),
                      tau=[0.0, 0.0], speed=speed, duration=T)
    t, y = data["motor_position"]
    theta = speed * t
    delta = 2 * np.pi / EncoderConfig().counts_per_revolution
    ecc = np.asarray(A)[:, None] * np.sin(theta[None, :] + np.asarray(phi)[:, None])
    rest = y - theta[None, :] - ecc
    assert rest.max() <= 1e-12 and rest.min() > -delta - 1e-12
    N = 2000
    spectrum = np.abs(np.fft.rfft(y[:, :N] - theta[:N], axis=1)) * 2 / N
    f = np.fft.rfftfreq(N, H)
    for i in range(2):
        peak = int(np.argmax(spectrum[i, 1:])) + 1
        assert f[peak] == pytest.approx(3.0)     # one cycle per motor revolution
        assert abs(spectrum[i, peak] - A[i]) < delta


def test_torque_ripple_needs_the_motor_angle():
    torque = TorqueSignalErrors(ripple_orders=[4.0], ripple_amplitude_nm=[[0.1]])
    builder = DiagramBuilder()
    plant = _welded_box(builder, RotationMatrix())
    src = builder.AddSystem(ConstantVectorSource([1.0])).get_output_port()
    config = SensorsConfig(ee_accel=AccelerometerConfig(enabled=False),
                           errors=SensorErrors(torque=torque))
    with pytest.raises(ConfigError, match="errors.torque.ripple_amplitude_nm"):
        AddSensors(builder, plant=plant, config=config, motor_torque=src)
    with pytest.raises(ConfigError, match="robot has 1 joints"):
        AddSensors(builder, plant=plant, config=dc.replace(config, errors=SensorErrors(
            encoder=EncoderErrors(eccentricity_rad=[1e-4, 1e-4]))), q_motor=src)


# ---------------------------------------------------------------------------------------
# The distribution, the draw, the config.

def test_draw_is_deterministic_per_seed():
    d = SensorErrorDistribution()
    a = draw_sensor_errors(d, num_joints=6, seed=7)
    assert a == draw_sensor_errors(d, num_joints=6, seed=7)
    assert a != draw_sensor_errors(d, num_joints=6, seed=8)
    config = SensorsConfig(errors=a)
    config.validate("sensors")
    json.dumps(truth_record(config, a))
    # Another robot: the FANUC rated torques do not fit two joints; give its own.
    with pytest.raises(ConfigError, match="rated_torque_nm"):
        draw_sensor_errors(d, num_joints=2, seed=7)
    two = draw_sensor_errors(d, num_joints=2, seed=7, rated_torque_nm=[3.0, 1.0])
    fraction = np.array(two.torque.noise_std_nm) / [3.0, 1.0]
    assert np.all((0.01 <= fraction) & (fraction <= 0.02))


def test_draw_statistics_match_the_distribution():
    d = SensorErrorDistribution()
    n, N = 6, 600
    draws = [draw_sensor_errors(d, num_joints=n, seed=s) for s in range(N)]

    def gaussian(values, std):
        v = np.asarray(values).ravel()
        assert abs(v.mean()) < 5 * std / math.sqrt(v.size)
        assert abs(v.std() / std - 1.0) < 5 / math.sqrt(2 * v.size)

    def uniform(values, lo, hi):
        v = np.asarray(values).ravel()
        assert lo <= v.min() and v.max() <= hi
        width = hi - lo
        assert abs(v.mean() - 0.5 * (lo + hi)) < 5 * width / math.sqrt(12 * v.size)
        # std of a sample std of a uniform: (1/2) sqrt((kurtosis - 1) / N), kurtosis 9/5
        assert abs(v.std() / (width / math.sqrt(12)) - 1.0) < 5 * 0.5 * math.sqrt(0.8 / v.size)

    a = [x.ee_accel for x in draws]
    gaussian([x.rpy_rad for x in a], d.accel_misalignment_std_rad)
    gaussian([x.xyz_m for x in a], d.accel_lever_arm_std_m)
    gaussian([x.scale for x in a], d.accel_scale_std)
    gaussian([x.cross_axis for x in a], d.accel_cross_axis_std)
    gaussian([x.bias_m_s2 for x in a], d.accel_bias_std_m_s2)
    uniform([x.latency_s for x in a], *d.accel_latency_range_s)
    uniform([x.clock_phase_s for x in a], 0.0, 1.0 / d.accel_sample_rate_hz)
    assert {x.quantum_m_s2 for x in a} == {d.accel_quantum_m_s2}
    assert {x.bandwidth_hz for x in a} == {330.0} and {x.sample_rate_hz for x in a} == {F_D}
    # [] in the distribution: the default model's drives (models/fanuc_m16ib20/drives.yaml).
    from drake_jointest.plant.drives import load_drive_parameters
    assert d.rated_torque_nm == []
    rated = np.asarray(load_drive_parameters("fanuc_m16ib20").rated_torque)
    tq = [x.torque for x in draws]
    uniform(np.array([x.noise_std_nm for x in tq]) / rated, *d.torque_noise_fraction_range)
    gaussian(np.array([x.offset_nm for x in tq]) / rated, d.torque_offset_std_fraction)
    uniform(np.array([x.ripple_amplitude_nm for x in tq]) / rated[None, :, None], 0.0,
            d.torque_ripple_max_fraction)
    uniform([x.ripple_phase_rad for x in tq], 0.0, 2 * np.pi)
    np.testing.assert_allclose([x.quantum_nm for x in tq], np.tile(
        rated * d.torque_quantum_fraction, (N, 1)))
    enc = [x.encoder for x in draws]
    uniform([x.eccentricity_rad for x in enc], 0.0, d.encoder_eccentricity_max_rad)
    uniform([x.eccentricity_phase_rad for x in enc], 0.0, 2 * np.pi)


def test_sensors_config_loads_errors_from_yaml_and_names_bad_fields():
    config = load_config(SensorsConfig, data="""
errors:
  ee_accel: {rpy_rad: [0.01, 0, 0], sample_rate_hz: 819.2, clock_phase_s: 0.001,
             latency_s: 0.0015, bandwidth_hz: 330.0, quantum_m_s2: 0.0327}
  torque: {noise_std_nm: [0.1, 0.2], ripple_orders: [4, 24],
           ripple_amplitude_nm: [[0.01, 0.02], [0.0, 0.01]]}
  encoder: {eccentricity_rad: [1.0e-4, 2.0e-4]}
""")
    assert config.errors.ee_accel.sample_rate_hz == F_D
    assert config.errors.torque.ripple_amplitude_nm[0] == [0.01, 0.02]
    assert config.errors.torque.num_joints() == 2
    drawn = SensorsConfig(errors=draw_sensor_errors(SensorErrorDistribution(), num_joints=6,
                                                    seed=4))
    assert load_config(SensorsConfig, data=dump_config(drawn)) == drawn  # as log metadata


@pytest.mark.parametrize("yaml, field", [
    ("ee_accel: {rpy_rad: [0.1, 0.0]}", "errors.ee_accel.rpy_rad"),
    ("ee_accel: {cross_axis: [0, 0, 0]}", "errors.ee_accel.cross_axis"),
    ("ee_accel: {scale: [-1.5, 0, 0]}", "errors.ee_accel.scale[0]"),
    ("ee_accel: {bias_random_walk: [-1, 0, 0]}", "errors.ee_accel.bias_random_walk"),
    ("ee_accel: {quantum_m_s2: -0.1}", "errors.ee_accel.quantum_m_s2"),
    ("ee_accel: {bandwidth_order: 3}", "errors.ee_accel.bandwidth_order"),
    ("ee_accel: {bandwidth_hz: 450.0, sample_rate_hz: 819.2}", "errors.ee_accel.bandwidth_hz"),
    ("ee_accel: {sample_rate_hz: 819.2, clock_phase_s: 0.002}",
     "errors.ee_accel.clock_phase_s"),
    ("ee_accel: {clock_phase_s: 0.0001}", "errors.ee_accel.clock_phase_s"),
    ("ee_accel: {latency_s: -0.001}", "errors.ee_accel.latency_s"),
    ("torque: {noise_std_nm: [0.1, 0.1], offset_nm: [0.0]}", "errors.torque.offset_nm"),
    ("torque: {noise_std_nm: [-0.1]}", "errors.torque.noise_std_nm"),
    ("torque: {ripple_orders: [4], ripple_amplitude_nm: [[0.1, 0.2]]}",
     "errors.torque.ripple_amplitude_nm[0]"),
    ("torque: {ripple_orders: [0], ripple_amplitude_nm: [[0.1]]}",
     "errors.torque.ripple_orders"),
    ("encoder: {eccentricity_rad: [-1e-4]}", "errors.encoder.eccentricity_rad"),
    ("encoder: {eccentricity_rad: [1e-4], eccentricity_phase_rad: [0, 1]}",
     "errors.encoder.eccentricity_phase_rad"),
])
def test_invalid_errors_name_the_field(yaml, field):
    indented = "\n".join("  " + line for line in yaml.splitlines())
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_config(SensorsConfig, data=f"errors:\n{indented}\n")


def test_anti_alias_must_fit_the_device_clock():
    with pytest.raises(ConfigError, match="ee_accel.anti_alias_hz"):
        SensorsConfig(ee_accel=AccelerometerConfig(anti_alias_hz=450.0),
                      errors=SensorErrors(ee_accel=AccelerometerErrors(
                          sample_rate_hz=F_D))).validate()


def test_fanuc_bus_keeps_port_names_and_sizes_with_every_error():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=H), builder)
    Parser(plant).AddModels(str(model_path("fanuc_m16ib20")))
    plant.Finalize()
    q = builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port()
    errors = draw_sensor_errors(SensorErrorDistribution(), num_joints=6, seed=0)
    sizes = {}
    for e in (SensorErrors(), errors):
        bus = AddSensors(builder, plant=plant, config=SensorsConfig(errors=e), q_motor=q,
                         motor_torque=q, name_prefix=f"e{len(sizes)}_")
        sizes[len(sizes)] = {k: p.size() for k, p in bus.ports.items()}
    assert sizes[0] == sizes[1] == {"motor_position": 6, "motor_torque": 6, "ee_accel": 3}
