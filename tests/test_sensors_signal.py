"""Deterministic signal paths: encoder quantization, torque pass-through, anti-alias filter."""

import math

import numpy as np
import pytest
import scipy.signal
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LogVectorOutput,
    Sine,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from drake_jointest.plant.models import model_path
from drake_jointest.sensors import (
    AccelerometerConfig,
    AddDiscreteSensor,
    AddEeAccelerometer,
    AddEncoders,
    AddTorqueSensor,
    EncoderConfig,
    TorqueSensorConfig,
    sampled_values,
)


def _run(builder, port, rate_hz: float, duration: float):
    log = LogVectorOutput(port, builder, publish_period=1.0 / rate_hz)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration)
    return sampled_values(log.FindLog(simulator.get_context()))


def _ramp(builder, q0, q1, duration):
    traj = PiecewisePolynomial.FirstOrderHold([0.0, duration], np.column_stack([q0, q1]))
    return builder.AddSystem(TrajectorySource(traj)).get_output_port()


@pytest.mark.parametrize("counts", [4096, 1_000_000])
def test_encoder_steps_are_one_count_and_truncate(counts):
    delta = 2 * math.pi / counts
    q0 = np.array([-13.3, 20.6]) * delta  # one ramp up through zero, one down
    q1 = np.array([19.7, -11.2]) * delta
    builder = DiagramBuilder()
    enc = AddEncoders(builder, q_motor=_ramp(builder, q0, q1, 1.0),
                      config=EncoderConfig(counts_per_revolution=counts, rate_hz=1000.0))
    t, y = _run(builder, enc.get_output_port(), 1000.0, 1.0)
    u = q0[:, None] + (q1 - q0)[:, None] * t[None, :]
    counts_read = y / delta
    np.testing.assert_allclose(counts_read, np.round(counts_read), atol=1e-6)  # whole counts
    np.testing.assert_array_equal(np.round(counts_read), np.floor(u / delta))  # truncation
    steps = np.diff(y, axis=1)
    moved = steps[np.abs(steps) > 0.5 * delta]
    np.testing.assert_allclose(np.abs(moved), delta, rtol=1e-9)
    assert np.all(np.abs(steps[np.abs(steps) <= 0.5 * delta]) == 0.0)
    assert moved.size == 33 + 32  # every count between the ramp ends is passed once


def test_torque_sensor_passes_command_and_adds_configured_noise():
    tau = np.array([1.5, -2.0, 0.25])
    for noise_std in (0.0, 0.05):
        builder = DiagramBuilder()
        src = builder.AddSystem(ConstantVectorSource(tau)).get_output_port()
        sensor = AddTorqueSensor(builder, motor_torque=src, seed=7,
                                 config=TorqueSensorConfig(noise_std=noise_std, rate_hz=1000.0))
        _, y = _run(builder, sensor.get_output_port(), 1000.0, 4.0)
        if noise_std == 0.0:
            np.testing.assert_array_equal(y, np.repeat(tau[:, None], y.shape[1], axis=1))
        else:
            N = y.shape[1]
            assert np.all(np.abs(y.mean(axis=1) - tau) < 4 * noise_std / math.sqrt(N))
            std = y.std(axis=1, ddof=1)
            assert np.all(np.abs(std / noise_std - 1) < 4 / math.sqrt(2 * N)), std


def _analytic_butterworth(f, fc, fs, order):
    """Bilinear (pre-warped) Butterworth: H_d(exp(j w T)) = H_a(j 2 fs tan(w T / 2))."""
    s = 1j * np.tan(np.pi * f / fs) / np.tan(np.pi * fc / fs)  # s / omega_a
    return 1.0 / (1.0 + s) if order == 1 else 1.0 / (s * s + math.sqrt(2.0) * s + 1.0)


@pytest.mark.parametrize("order", [1, 2])
def test_anti_alias_filter_matches_analytic_discrete_response(order):
    fs, fc = 1000.0, 50.0
    freqs = [10.0, fc, 150.0]
    builder = DiagramBuilder()
    sine = builder.AddSystem(Sine(np.ones(3), 2 * np.pi * np.array(freqs), np.zeros(3)))
    sensor = AddDiscreteSensor(builder, name="lpf", num_inputs=3, rate_hz=fs,
                               low_pass_hz=fc, low_pass_order=order)
    builder.Connect(sine.get_output_port(0), sensor.get_input_port())
    t, y = _run(builder, sensor.get_output_port(), fs, 1.0)
    keep = t >= 0.5  # transient (time constant ~3 ms) long gone
    for i, f in enumerate(freqs):
        w = 2 * np.pi * f * t[keep]
        # y = Im(H exp(j w t)) = Re(H) sin + Im(H) cos
        coef, *_ = np.linalg.lstsq(np.column_stack([np.sin(w), np.cos(w)]), y[i, keep],
                                   rcond=None)
        H = complex(coef[0], coef[1])
        np.testing.assert_allclose(H, _analytic_butterworth(f, fc, fs, order), atol=1e-9)
        if f == fc:
            assert abs(abs(H) - 1 / math.sqrt(2)) < 1e-9  # -3 dB at the configured cut-off


def test_ee_accelerometer_anti_alias_equals_scipy_lfilter_of_raw_reading():
    """Config path: the filtered reading is scipy's Butterworth applied to the unfiltered
    reading of an identical sensor (filter started at rest on the first sample)."""
    fs, fc = 1000.0, 40.0
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    Parser(plant).AddModels(str(model_path("planar_2link")))
    plant.Finalize()
    common = dict(body="link_2", xyz=[0.3, 0.0, 0.0], noise_density=0.0, range=1e6,
                  rate_hz=fs)
    raw, _ = AddEeAccelerometer(builder, plant=plant, name="raw",
                                config=AccelerometerConfig(**common))
    lpf, _ = AddEeAccelerometer(builder, plant=plant, name="lpf",
                                config=AccelerometerConfig(**common, anti_alias_hz=fc,
                                                           anti_alias_order=2))
    logs = [LogVectorOutput(s.get_output_port(), builder, publish_period=1 / fs)
            for s in (raw, lpf)]
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.3)
    (_, y_raw), (_, y_lpf) = [sampled_values(g.FindLog(simulator.get_context())) for g in logs]
    assert np.ptp(y_raw) > 10.0  # the arm falls and swings
    b, a = scipy.signal.butter(2, fc, fs=fs)
    zi = scipy.signal.lfilter_zi(b, a)
    expected = np.array([scipy.signal.lfilter(b, a, r, zi=zi * r[0])[0] for r in y_raw])
    np.testing.assert_allclose(y_lpf, expected, atol=1e-9)



def _swinging_arm_sensors(add_sensors, duration=0.3):
    """Logs (every 1 ms) of the ports ``add_sensors(builder, plant, q_src)`` returns, on a
    2-link arm released with velocity (a deterministic run: two calls see the same arm)."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=1e-3), builder)
    Parser(plant).AddModels(str(model_path("planar_2link")))
    plant.Finalize()
    q_src = builder.AddSystem(Sine(np.array([1.0, 2.0]), np.array([3.0, 5.0]),
                                   np.array([0.1, 0.2]))).get_output_port(0)
    ports = add_sensors(builder, plant, q_src)
    logs = {k: LogVectorOutput(p, builder, publish_period=1e-3) for k, p in ports.items()}
    simulator = Simulator(builder.Build())
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(
        simulator.get_mutable_context()), [0.3, -0.6, 1.0, -2.0])
    simulator.AdvanceTo(duration)
    return {k: log.FindLog(simulator.get_context()).data() for k, log in logs.items()}


def test_bus_array_equals_the_single_sensor_helpers_bit_for_bit():
    """AddSensors puts every channel into one SensorArray (concatenated, one update per
    rate); each channel must equal the DiscreteSensor its Add... helper builds from the same
    config, bit for bit: noise, bias random walk, gyro selector, clip, both quantizers, the
    anti-alias filter, two rates (IMUs at 100 Hz, the rest at 1 kHz)."""
    from drake_jointest.sensors import (
        AddLinkImus,
        AddSensors,
        ImuConfig,
        LinkImusConfig,
        SensorsConfig,
    )

    config = SensorsConfig(
        encoder=EncoderConfig(counts_per_revolution=4096),
        torque=TorqueSensorConfig(noise_std=0.05),
        ee_accel=AccelerometerConfig(body="link_2", xyz=[0.3, 0.0, 0.0], bias=[0.1, 0.0, -0.2],
                                     anti_alias_hz=80.0, range=12.0),
        link_imus=LinkImusConfig(rate_hz=100.0, imus=[
            ImuConfig(body="link_1", rpy=[-math.pi / 2, 0.0, 0.0], gyro_range=2.0),
            ImuConfig(body="link_2", xyz=[0.2, 0.0, 0.0], rpy=[-math.pi / 2, 0.0, 0.0])]),
        seed=4)

    def fused(builder, plant, q_src):
        bus = AddSensors(builder, plant=plant, config=config, q_motor=q_src,
                         motor_torque=q_src)
        assert len({id(s) for s in bus.systems.values()}) == 1  # one system for the bus
        return bus.ports

    def singles(builder, plant, q_src):  # the names AddSensors gives the noise streams
        return {
            "motor_position": AddEncoders(builder, q_motor=q_src, config=config.encoder
                                          ).get_output_port(),
            "motor_torque": AddTorqueSensor(builder, motor_torque=q_src, config=config.torque,
                                            seed=config.seed).get_output_port(),
            "ee_accel": AddEeAccelerometer(builder, plant=plant, config=config.ee_accel,
                                           seed=config.seed)[0].get_output_port(),
            **AddLinkImus(builder, plant=plant, config=config.link_imus, seed=config.seed)}

    a, b = _swinging_arm_sensors(fused), _swinging_arm_sensors(singles)
    assert list(a) == ["motor_position", "motor_torque", "ee_accel", "link_gyro", "link_accel"]
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # The channels are not trivially equal: noise, quantization and clipping are active.
    assert np.any(np.abs(a["ee_accel"]) == 12.0)                          # clipped
    counts = a["motor_position"] / (2 * math.pi / 4096)
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)  # whole counts
    resolution = ImuConfig().gyro_resolution                              # gyro range, then
    assert abs(np.max(np.abs(a["link_gyro"][0])) - 2.0) <= resolution     # quantized
