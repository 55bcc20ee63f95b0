"""Noise statistics against the configured densities, and seeding/reproducibility."""

import math

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_jointest.plant.models import model_path
from drake_jointest.sensors import (
    AddDiscreteSensor,
    AddLinkImus,
    GaussianStream,
    ImuConfig,
    LinkImusConfig,
    random_walk_step_std,
    sampled_values,
    white_noise_std,
)
from drake_jointest.sensors.noise import stream_id


def _constant_sensor(u, duration, rate_hz, *, extra_sensor: dict | None = None, **kwargs):
    """Samples of DiscreteSensor(**kwargs) reading the constant u, plus the simulator."""
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource(np.asarray(u, dtype=float)))
    sensors = [AddDiscreteSensor(builder, name="s", num_inputs=len(u), rate_hz=rate_hz,
                                 **kwargs)]
    if extra_sensor is not None:
        sensors.append(AddDiscreteSensor(builder, num_inputs=len(u), rate_hz=rate_hz,
                                         **extra_sensor))
    logs = []
    for s in sensors:
        builder.Connect(src.get_output_port(), s.get_input_port())
        logs.append(LogVectorOutput(s.get_output_port(), builder, publish_period=1 / rate_hz))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(duration)
    ys = [sampled_values(g.FindLog(simulator.get_context()))[1] for g in logs]
    return ys, simulator, sensors


def test_white_noise_std_mean_and_whiteness():
    u = [1.0, -3.0, 0.5]
    std = np.array([0.1, 2.0, 0.0])
    (y,), _, _ = _constant_sensor(u, 20.0, 1000.0, noise_std=std, seed=11)
    N = y.shape[1]
    np.testing.assert_array_equal(y[2], 0.5)  # zero std: no noise at all
    e = y[:2] - np.array(u[:2])[:, None]
    assert np.all(np.abs(e.mean(axis=1)) < 4 * std[:2] / math.sqrt(N))
    assert np.all(np.abs(e.std(axis=1, ddof=1) / std[:2] - 1) < 4 / math.sqrt(2 * N))
    for lag in (1, 2, 10):  # white: no correlation between samples
        rho = np.sum(e[:, lag:] * e[:, :-lag], axis=1) / np.sum(e * e, axis=1)
        assert np.all(np.abs(rho) < 4 / math.sqrt(N)), (lag, rho)
    rho_xy = np.corrcoef(e)[0, 1]  # independent channels
    assert abs(rho_xy) < 4 / math.sqrt(N)


def test_bias_random_walk_variance_grows_as_sigma_squared_t():
    m, rate, sigma_beta, b0 = 2000, 100.0, 0.02, 0.3
    (y,), _, _ = _constant_sensor(np.zeros(m), 4.0, rate, bias=b0, seed=5,
                                  bias_walk_std=random_walk_step_std(sigma_beta, rate))
    # y_n = b_n = b_0 + sum of n increments; sample n is taken at t_n = n / rate.
    assert np.all(y[:, 0] == b0)
    for n in (50, 100, 200, 399):
        t_n = n / rate
        var = np.var(y[:, n] - b0, ddof=1)
        assert abs(var / (sigma_beta**2 * t_n) - 1) < 4 * math.sqrt(2 / m), (n, var)
    inc = np.diff(y, axis=1)
    s = sigma_beta / math.sqrt(rate)
    assert abs(inc.std() / s - 1) < 4 / math.sqrt(2 * inc.size)
    assert abs(np.mean(inc[:, 1:] * inc[:, :-1]) / s**2) < 4 / math.sqrt(inc.size)


def test_same_seed_reproduces_exactly_and_other_seeds_differ():
    kw = dict(noise_std=[0.1, 0.2], bias_walk_std=0.01)
    (a,), _, _ = _constant_sensor([0.0, 1.0], 1.0, 500.0, seed=42, **kw)
    (b,), _, _ = _constant_sensor([0.0, 1.0], 1.0, 500.0, seed=42, **kw)
    (c,), _, _ = _constant_sensor([0.0, 1.0], 1.0, 500.0, seed=43, **kw)
    np.testing.assert_array_equal(a, b)  # a separately built diagram, same seed
    assert np.all(a != c)


def test_random_state_lives_in_the_context():
    (a, other), sim, (sensor, _) = _constant_sensor(
        [0.0], 2.0, 1000.0, noise_std=1.0, seed=9,
        extra_sensor=dict(name="other", noise_std=1.0, seed=9, stream="other"))
    context = sim.get_mutable_context()
    assert sensor.sample_index(sensor.GetMyContextFromRoot(context)) == 2000
    # Same seed, other stream name: an independent realization.
    assert abs(np.corrcoef(a[0], other[0])[0, 1]) < 4 / math.sqrt(a.shape[1])
    # Sample n uses row n of the counter-based stream (unit std, zero input).
    stream = GaussianStream(seed=9, stream=stream_id("sensor"), width=1)
    np.testing.assert_array_equal(a[0], stream.rows(0, a.shape[1])[:, 0])
    # Resetting the context replays exactly: the noise counter is context state.
    diagram = sim.get_system()
    diagram.SetDefaultContext(context)
    context.SetTime(0.0)
    sim.Initialize()
    sim.AdvanceTo(0.5)
    y = sensor.get_output_port().Eval(sensor.GetMyContextFromRoot(context))
    n = sensor.sample_index(sensor.GetMyContextFromRoot(context))
    assert n == 500 and y[0] == a[0, n - 1]  # ticks 0 .. 0.499 s were taken


def test_link_imu_noise_matches_configured_densities():
    """Locked 2-link arm (discrete plant): gyro = bias + white noise of std
    sigma_w sqrt(rate); accelerometer per-axis std = density_i sqrt(rate)."""
    rate = 75.0
    imu = ImuConfig(body="link_2", xyz=[0.1, 0.0, 0.0], rpy=[-math.pi / 2, 0, 0],
                    gyro_bias_random_walk=0.0, gyro_resolution=0.0, accel_resolution=0.0)
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.01), builder)
    Parser(plant).AddModels(str(model_path("planar_2link")))
    plant.Finalize()
    ports = AddLinkImus(builder, plant=plant, config=LinkImusConfig(imus=[imu], rate_hz=rate),
                        seed=1)
    logs = {k: LogVectorOutput(p, builder, publish_period=1 / rate) for k, p in ports.items()}
    simulator = Simulator(builder.Build())
    plant_context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    for name in ("joint_1", "joint_2"):
        plant.GetJointByName(name).Lock(plant_context)
    simulator.AdvanceTo(60.0)
    gyro = sampled_values(logs["link_gyro"].FindLog(simulator.get_context()))[1][0]
    acc = sampled_values(logs["link_accel"].FindLog(simulator.get_context()))[1]
    N = gyro.size
    sigma_w = white_noise_std(imu.gyro_noise_density, rate)
    assert abs(gyro.mean() - imu.gyro_initial_bias) < 4 * sigma_w / math.sqrt(N)
    assert abs(gyro.std(ddof=1) / sigma_w - 1) < 4 / math.sqrt(2 * N)
    sigma_a = white_noise_std(imu.accel_noise_density, rate)
    assert np.all(np.abs(acc.std(axis=1, ddof=1) / sigma_a - 1) < 4 / math.sqrt(2 * N))
    # At rest with q = 0 the link points along +x; S = Rx(-pi/2): g_up = +z_W maps to -y_S.
    np.testing.assert_allclose(acc.mean(axis=1), [0.0, -9.81, 0.0],
                               atol=4 * sigma_a.max() / math.sqrt(N) + 1e-12)


def test_stream_rows_equal_row_by_row_across_blocks():
    """The vectorized rows() (what a SensorArray caches) equals row(n) for every n,
    also across the block boundaries of the counter-based generator."""
    stream = GaussianStream(seed=3, stream=stream_id("x"), width=5000)  # 13 rows a block
    rows = stream.rows(7, 40)
    for k in range(40):
        np.testing.assert_array_equal(rows[k], stream.row(7 + k))
    assert not np.array_equal(rows[0], rows[13])
