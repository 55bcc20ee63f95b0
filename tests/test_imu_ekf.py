"""CascadeImuEkf (Wang, Chen & Tomizuka 2013, Table 1) on synthetic IMU data generated from
the kinematics (tests/test_kinematics_recursion.py checks those against Drake's sensors)."""

import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_jointest.estimators.imu_baselines import acc_angles, gyro_integration
from drake_jointest.estimators.imu_ekf import (
    AddCascadeImuEkf,
    CascadeImuEkf,
    ImuEkfConfig,
    discrete_process_noise,
    imu_configs_for_chain,
    run_cascade_imu_ekf,
    sensor_offsets_from_imus,
)
from drake_jointest.experiments.imu_gimbal import HandMotionConfig, hand_motion
from drake_jointest.kinematics import SerialChain
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError

RATE = 75.0
OFFSETS = np.array([[0.10, 0.02, 0.05], [-0.029, 0.003, 0.051]])


@pytest.fixture(scope="module")
def chain():
    return SerialChain.FromPlant(MakeRigidRobot("gimbal_2dof").plant)


def _motion(duration, seed=1, **kw):
    t = np.arange(0.0, duration, 1.0 / RATE)
    return (t, *hand_motion(HandMotionConfig(**kw), seed=seed, t=t))


def _noisy(chain, q, qd, qdd, *, bias, seed, config):
    """Synthetic IMU samples: eq. (7) gyro (bias + white noise) and eq. (9) accelerometer
    (white noise), per-sample std = density * sqrt(rate)."""
    gyro, accel = chain.imu_signals(q, qd, qdd, OFFSETS)
    rng = np.random.default_rng(seed)
    gyro = gyro + bias + rng.normal(size=gyro.shape) * config.sigma_w[0] * np.sqrt(RATE)
    accel = accel + rng.normal(size=accel.shape) * np.tile(config.sigma_a, 2) * np.sqrt(RATE)
    return gyro, accel


def _config(q, qdd, **kw):
    return ImuEkfConfig(rate_hz=RATE, initial_theta=list(q[0]), initial_theta_ddot=list(qdd[0]),
                        **kw)


def test_noise_free_tracking_within_0p1_deg(chain):
    t, q, qd, qdd = _motion(40.0)
    gyro, accel = chain.imu_signals(q, qd, qdd, OFFSETS)
    r = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS, config=_config(q, qdd),
                            link_gyro=gyro, link_accel=accel)
    # joint 2's accelerometer noise holds joint 1's uncertainty (honest covariances), so it
    # leans on its gyro more than with the data sheet's noise alone: 0.09 deg peak, 0.012 RMS
    assert np.max(np.abs(np.degrees(r.theta - q))) < 0.1
    assert np.sqrt(np.mean(np.degrees(r.theta - q) ** 2)) < 0.02
    assert np.max(np.abs(r.theta_dot - qd)) < 0.01
    assert not r.correction_skipped.any()


def test_table1_rectangle_rule_lags_half_a_sample(chain):
    """Table 1 as printed (theta+ + theta_dot+ dt) lags by about theta_dot dt / 2: the
    reason for the trapezoid default. The error correlates with -theta_dot dt / 2."""
    t, q, qd, qdd = _motion(40.0)
    gyro, accel = chain.imu_signals(q, qd, qdd, OFFSETS)
    r = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS,
                            config=_config(q, qdd, integration="rectangle"),
                            link_gyro=gyro, link_accel=accel)
    err = r.theta[:, 0] - q[:, 0]
    assert np.corrcoef(err, -qd[:, 0])[0, 1] > 0.5
    assert np.sqrt(np.mean(np.degrees(err) ** 2)) > 0.03


def test_ukf_variant_tracks_noise_free(chain):
    t, q, qd, qdd = _motion(20.0)
    gyro, accel = chain.imu_signals(q, qd, qdd, OFFSETS)
    r = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS,
                            config=_config(q, qdd, approximation="ut"),
                            link_gyro=gyro, link_accel=accel)
    assert np.max(np.abs(np.degrees(r.theta - q))) < 1.0


def test_leaf_system_equals_batch_function(chain):
    """The Drake system in a Simulator, fed the samples through a zero-order hold, gives the
    batch numbers exactly; its first update is the sample at t = 0."""
    t, q, qd, qdd = _motion(3.0)
    config = _config(q, qdd)
    gyro, accel = _noisy(chain, q, qd, qdd, bias=[0.01, -0.02], seed=4, config=config)
    batch = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS, config=config,
                                link_gyro=gyro, link_accel=accel)
    builder = DiagramBuilder()
    ekf = AddCascadeImuEkf(builder, chain=chain, sensor_offsets=OFFSETS, config=config)
    for port, y in (("link_gyro", gyro), ("link_accel", accel)):
        src = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
            np.append(t, t[-1] + 1 / RATE), np.vstack([y, y[-1]]).T)))
        builder.Connect(src.get_output_port(), ekf.GetInputPort(port))
    diagram = builder.Build()
    sim = Simulator(diagram)
    k = 100
    sim.AdvanceTo(t[k] + 0.5 / RATE)
    ctx = ekf.GetMyContextFromRoot(sim.get_context())
    for name, ref in (("theta", batch.theta), ("theta_dot", batch.theta_dot),
                      ("gyro_bias", batch.gyro_bias), ("covariance", batch.covariance)):
        np.testing.assert_allclose(ekf.GetOutputPort(name).Eval(ctx), ref[k], rtol=0,
                                   atol=1e-12, err_msg=name)


def test_long_run_with_gyro_bias_ekf_does_not_drift(chain):
    """10 simulated minutes at 75 Hz (45k steps): GYRO drifts, the EKF does not, and the bias
    estimate converges to the true bias."""
    t, q, qd, qdd = _motion(600.0, seed=2)
    config = _config(q, qdd)
    bias = np.array([0.004, -0.009])      # rad/s (0.23 and 0.5 deg/s)
    gyro, accel = _noisy(chain, q, qd, qdd, bias=bias, seed=5, config=config)
    r = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS, config=config,
                            link_gyro=gyro, link_accel=accel)
    g_theta, _ = gyro_integration(chain, link_gyro=gyro, rate_hz=RATE, initial_theta=q[0])
    minute = int(60 * RATE)
    err = np.degrees(r.theta - q)
    rms_first = np.sqrt(np.mean(err[:minute] ** 2, axis=0))
    rms_last = np.sqrt(np.mean(err[-minute:] ** 2, axis=0))
    assert np.all(rms_last <= rms_first)
    assert np.all(rms_last < 1.0)
    gyro_err_end = np.abs(np.degrees(g_theta[-1] - q[-1]))
    assert np.all(gyro_err_end > 60.0)   # |bias| * 600 s >= 0.004 rad/s * 600 = 137 deg
    bias_last = r.gyro_bias[-minute:].mean(axis=0)
    np.testing.assert_allclose(bias_last, bias, atol=5e-4)
    bias_std = np.sqrt(r.covariance[-1, 3::6])
    assert np.all(np.abs(bias_last - bias) < 4 * bias_std + 1e-4)


def test_axis_parallel_to_gravity_falls_back_on_gyro():
    """A joint whose axis stays vertical for 60 s: h does not depend on theta (H's first
    column is 0), so the filter integrates the gyro, stays finite, and the variance of theta
    grows every step by at least sigma_w^2 dt (the estimate drifts within its own 5 sigma)."""
    chain = SerialChain.FromDH(a=[0.3], alpha=[0.0], d=[0.0], g_F0=[0.0, 0.0, -9.81])
    t = np.arange(0.0, 60.0, 1.0 / RATE)
    q = np.full((t.size, 1), 0.4)
    zero = np.zeros_like(q)
    config = ImuEkfConfig(rate_hz=RATE, initial_theta=[0.4])
    gyro, accel = chain.imu_signals(q, zero, zero, OFFSETS[:1])
    rng = np.random.default_rng(9)
    gyro = gyro + rng.normal(size=gyro.shape) * config.sigma_w[0] * np.sqrt(RATE)
    accel = accel + rng.normal(size=accel.shape) * np.asarray(config.sigma_a) * np.sqrt(RATE)
    r = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS[:1], config=config,
                            link_gyro=gyro, link_accel=accel)
    assert np.all(np.isfinite(r.theta)) and np.all(np.isfinite(r.covariance))
    var = r.covariance[:, 0]
    assert np.all(np.diff(var) >= config.sigma_w[0] ** 2 / RATE * (1 - 1e-9))
    # the velocity is the bias-corrected gyro (eq. 8) at every sample
    np.testing.assert_allclose(r.theta_dot[:, 0], gyro[:, 0] - r.gyro_bias[:, 0], atol=1e-12)
    assert np.all(np.abs(r.theta[:, 0] - 0.4) < 5 * np.sqrt(var))


def test_non_finite_samples_skip_the_correction(chain):
    t, q, qd, qdd = _motion(10.0)
    config = _config(q, qdd)
    gyro, accel = _noisy(chain, q, qd, qdd, bias=[0.0, 0.0], seed=7, config=config)
    clean = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS, config=config,
                                link_gyro=gyro, link_accel=accel)
    accel[100, 4] = np.nan           # joint 2's accelerometer y
    gyro[200, 0] = np.inf            # joint 1's gyro
    accel[300:310, 0:3] = np.nan     # joint 1's accelerometer for 10 samples
    r = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS, config=config,
                            link_gyro=gyro, link_accel=accel)
    expected = np.zeros_like(r.correction_skipped)
    expected[100, 1] = expected[200, 0] = 1
    expected[300:310, 0] = 1
    np.testing.assert_array_equal(r.correction_skipped, expected)
    assert np.all(np.isfinite(r.theta)) and np.all(np.isfinite(r.covariance))
    np.testing.assert_array_equal(r.theta[:100], clean.theta[:100])
    # joint 1 does not see joint 2's bad sample
    np.testing.assert_array_equal(r.theta[100:200, 0], clean.theta[100:200, 0])
    rms = lambda x: np.sqrt(np.mean(np.degrees(x.theta - q) ** 2, axis=0))
    assert np.all(rms(r) < 1.1 * rms(clean) + 0.05)
    assert np.all(np.diff(r.covariance[300:310, 0]) > 0)   # propagated only: variance grew


def test_covariance_stays_symmetric_positive_definite(chain):
    t, q, qd, qdd = _motion(20.0)
    for approximation in ("fol", "ut"):
        config = _config(q, qdd, approximation=approximation)
        gyro, accel = _noisy(chain, q, qd, qdd, bias=[0.01, 0.0], seed=8, config=config)
        r = run_cascade_imu_ekf(chain=chain, sensor_offsets=OFFSETS, config=config,
                                link_gyro=gyro, link_accel=accel)
        c = r.covariance.reshape(-1, 6)
        P = np.stack([c[:, [0, 1, 2]], c[:, [1, 3, 4]], c[:, [2, 4, 5]]], axis=1)
        assert np.min(np.linalg.eigvalsh(P)) > 0.0


def test_discrete_process_noise_is_van_loan():
    """Q_d of eq. (14) equals the exact discretisation of eq. (13) (Van Loan's method)."""
    dt, sw, sb, sg = 1 / 75, 0.003, 0.02, 4.0
    F = np.array([[0, 1.0, 0], [0, 0, 0], [0, 0, 0]])
    Qc = np.diag([sw ** 2, sb ** 2, sg ** 2])
    M = scipy.linalg.expm(np.block([[-F, Qc], [np.zeros((3, 3)), F.T]]) * dt)
    Fd = M[3:, 3:].T
    np.testing.assert_allclose(Fd, [[1, dt, 0], [0, 1, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(discrete_process_noise(dt, [sw], [sb], [sg])[0],
                               Fd @ M[:3, 3:], rtol=1e-12, atol=1e-18)


def test_baselines_on_noise_free_data(chain):
    t, q, qd, qdd = _motion(10.0)
    gyro, accel = chain.imu_signals(q, qd, qdd, OFFSETS)
    g_theta, g_rate = gyro_integration(chain, link_gyro=gyro, rate_hz=RATE, initial_theta=q[0])
    np.testing.assert_allclose(g_rate, qd, atol=1e-12)
    assert np.max(np.abs(g_theta - q)) < 1e-3          # trapezoid, 75 Hz
    # ACC is exact at rest (no motion acceleration) and with d = 0
    q_rest = q[::50]
    zero = np.zeros_like(q_rest)
    _, acc_rest = chain.imu_signals(q_rest, zero, zero, np.zeros((2, 3)))
    est = acc_angles(chain, link_accel=acc_rest)
    far = np.abs(np.cos(q_rest[:, 0])) < 0.98           # joint 2 needs a tilted joint 1
    np.testing.assert_allclose(est[:, 0], q_rest[:, 0], atol=1e-12)
    np.testing.assert_allclose(est[far, 1], q_rest[far, 1], atol=1e-9)


def test_bad_construction_arguments_are_refused(chain):
    config = ImuEkfConfig()
    with pytest.raises(ConfigError, match=r"sensor_offsets must have shape \(2, 3\)"):
        CascadeImuEkf(chain=chain, sensor_offsets=np.zeros((3, 3)), config=config)
    with pytest.raises(ConfigError, match=r"config.sigma_w must have 1 or 2 entries"):
        CascadeImuEkf(chain=chain, sensor_offsets=OFFSETS,
                      config=ImuEkfConfig(sigma_w=[1e-3, 1e-3, 1e-3]))
    with pytest.raises(ConfigError, match=r"config.approximation"):
        CascadeImuEkf(chain=chain, sensor_offsets=OFFSETS, config=ImuEkfConfig(approximation="x"))
    with pytest.raises(ConfigError, match=r"config.sigma_a\[1\]"):
        CascadeImuEkf(chain=chain, sensor_offsets=OFFSETS, config=ImuEkfConfig(sigma_a=[1, 0, 1]))
    builder = DiagramBuilder()
    wrong = builder.AddSystem(ConstantVectorSource(np.zeros(3)))
    with pytest.raises(ConfigError, match=r"link_gyro needs 2 values"):
        AddCascadeImuEkf(builder, chain=chain, sensor_offsets=OFFSETS, config=config,
                         link_gyro=wrong.get_output_port())
    with pytest.raises(ConfigError, match="exactly one of chain= or model="):
        AddCascadeImuEkf(builder, sensor_offsets=OFFSETS, config=config)


def test_imu_configs_round_trip_and_mismatch(chain):
    imus = imu_configs_for_chain(chain, OFFSETS)
    np.testing.assert_allclose(sensor_offsets_from_imus(chain, imus), OFFSETS, atol=1e-12)
    imus[1].rpy = [0.0, 0.2, 0.0]
    with pytest.raises(ConfigError, match=r"imus\[1\] orientation"):
        sensor_offsets_from_imus(chain, imus)


def test_config_loads_from_yaml_and_names_bad_fields():
    from drake_jointest.config import load_config
    from drake_jointest.experiments.imu_gimbal import ImuExperimentConfig
    c = load_config(ImuExperimentConfig, data="ekf: {rate_hz: 100.0, approximation: ut}\n")
    assert c.ekf.rate_hz == 100.0 and c.ekf.approximation == "ut"
    with pytest.raises(ConfigError, match=r"ekf.integration"):
        load_config(ImuExperimentConfig, data="ekf: {integration: euler}\n")
