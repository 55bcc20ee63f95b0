"""The IMU cascade on the 6-DOF arm (issue #20): sample rows, mounts, warnings, the fused
filter against independent references."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_jointest.estimators.imu_ekf import imu_configs_for_chain
from drake_jointest.estimators.imu_fusion import (
    ImuFusionConfig,
    jerk_process_noise,
    joint_frame_mounts,
    observability_warnings,
    run_imu_fusion,
)
from drake_jointest.estimators.velocity_noise import encoder_velocity
from drake_jointest.experiments.methods import check_methods
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.logs.format import Log, make_meta
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.sensors.config import ImuConfig
from drake_jointest.validation import ConfigError

RATE = 75.0


@pytest.fixture(scope="module")
def chain():
    return SerialChain.FromPlant(MakeRigidRobot("fanuc_m16ib20").plant)


@pytest.fixture(scope="module")
def sim_log():
    from drake_jointest.experiments.imu_arm import imu_arm_scenario
    from drake_jointest.station.scenario import load_scenario
    from drake_jointest.station.sim_cell import simulate
    return simulate(imu_arm_scenario(load_scenario("realistic"), duration=1.5))


def test_sample_rows_rule_matches_the_simulated_imus(sim_log):
    # the simulated 75 Hz IMUs held on the 1 kHz log: every row where a new value shows is
    # one of the rule's rows, and each of the rule's rows holds a new sample
    rows = sim_log.sample_rows("link_gyro")
    for name in ("link_gyro", "link_accel"):
        y = sim_log.channel(name)
        changes = np.flatnonzero(np.any(np.diff(y, axis=0) != 0, axis=1)) + 1
        assert set(changes) <= set(rows)
        assert np.all(np.any(np.diff(y[rows], axis=0) != 0, axis=1))
    # samples j / rate < t_end (one taken at the last instant shows after the log ends)
    assert rows.size == int(math.ceil(sim_log.t[-1] * RATE - 1e-9))
    assert sim_log.sample_rows("motor_position").size == sim_log.num_samples
    # recorded rows win and are renumbered by select
    log = Log(t=sim_log.t[:10], channels={"link_gyro": sim_log.channel("link_gyro")[:10]},
              meta=make_meta(rates={"link_gyro": RATE}, sample_rows={"link_gyro": [0, 5, 9]}))
    assert log.sample_rows("link_gyro").tolist() == [0, 5, 9]
    assert log.select(log.t >= 0.004).sample_rows("link_gyro").tolist() == [1, 5]


def test_a_log_without_its_imu_clock_gives_the_recorded_rows_and_estimates(sim_log):
    # the simulated log without its IMUs' rates (a CSV import, an older npz): the rows are
    # inferred from the held values, equal the recorded ones, and EKF+Motor on them equals
    # EKF+Motor on the log that records them, to the bit
    from drake_jointest.experiments.imu_arm import imu_estimates
    from drake_jointest.logs.imu_samples import imu_sample_ticks
    rows = sim_log.sample_rows("link_gyro")
    recorded = Log(t=sim_log.t, channels=sim_log.channels, meta={
        **sim_log.meta, "sample_rows": {"link_gyro": rows.tolist(),
                                        "link_accel": rows.tolist()}})
    rates = {k: v for k, v in sim_log.meta["rates"].items() if k not in ("link_gyro",
                                                                           "link_accel")}
    stripped = Log(t=sim_log.t, channels=sim_log.channels, meta={**sim_log.meta,
                                                                  "rates": rates})
    assert stripped.sample_rows("link_gyro").size == stripped.num_samples  # no clock
    inferred, ticks = imu_sample_ticks(stripped, "link_gyro", rate_hz=RATE,
                                       also=("link_accel",))
    np.testing.assert_array_equal(inferred, rows)
    np.testing.assert_array_equal(ticks, rows)
    N = np.asarray(sim_log.meta["nominal_drives"]["gear_ratio"], dtype=float)
    q_rough = sim_log.channel("motor_position") / N
    runs = [imu_estimates(log, methods=["EKF+Motor"], q_rough=q_rough, gear_ratio=N).fusion
            for log in (recorded, stripped)]
    np.testing.assert_array_equal(runs[0].theta, runs[1].theta)
    np.testing.assert_array_equal(runs[0].variance, runs[1].variance)


def test_any_rotation_about_the_axis_is_rotated_into_the_joint_frame(chain):
    nominal = imu_configs_for_chain(chain, [[0.1, 0.0, 0.0]] * 6)
    # IMU 3 turned 40 deg about its z axis (= the joint axis): accepted, and the rotated
    # accelerometer reads what the nominal mount reads
    X_BS = RigidTransform(RollPitchYaw(nominal[2].rpy), nominal[2].xyz)
    X_BS2 = X_BS @ RigidTransform(RotationMatrix.MakeZRotation(math.radians(40.0)))
    turned = list(nominal)
    turned[2] = dc.replace(nominal[2], rpy=RollPitchYaw(X_BS2.rotation()).vector().tolist())
    m0, m1 = joint_frame_mounts(chain, nominal), joint_frame_mounts(chain, turned)
    np.testing.assert_allclose(m1.offsets, m0.offsets, atol=1e-12)
    f_J = np.array([1.0, -2.0, 9.0])
    f_S = m1.R_JS[2].T @ f_J
    accel = np.zeros((1, 18))
    accel[0, 6:9] = f_S
    np.testing.assert_allclose(m1.accel_in_joint_frames(accel)[0, 6:9], f_J, atol=1e-12)
    # a gyro tilted off the axis is refused, naming the joint
    X_bad = X_BS @ RigidTransform(RotationMatrix.MakeXRotation(math.radians(30.0)))
    bad = list(nominal)
    bad[2] = dc.replace(nominal[2], rpy=RollPitchYaw(X_bad.rotation()).vector().tolist())
    with pytest.raises(ConfigError, match="joint 3"):
        joint_frame_mounts(chain, bad)


def test_warnings_name_the_gravity_aligned_joints(chain):
    # the square path's start: tool down, J1 and J6 axes vertical
    theta = np.array([0.0, 0.0, 0.0, 0.0, -math.pi / 2, 0.0])
    D = joint_frame_mounts(chain, imu_configs_for_chain(chain, [[0.1, 0.0, 0.0]] * 6)).offsets
    lines = observability_warnings(chain, D, theta)
    axes = [line.split(":")[0] for line in lines if "axis" in line.split(":")[1]]
    # independent check: each joint's axis in the world from the chain's own poses
    X = chain.link_poses(theta)
    vertical = [f"joint {i + 1}" for i in range(6)
                if abs(X[i].rotation().matrix()[:, 2][2]) > math.cos(math.radians(10))]
    assert axes == vertical and "joint 1" in vertical
    assert all(len(line.splitlines()) == 1 for line in lines)


def test_jerk_noise_is_the_van_loan_integral():
    from scipy.linalg import expm
    dt, q = 1e-3, 7.0
    A = np.zeros((3, 3))
    A[0, 1] = A[1, 2] = 1.0
    G = np.array([[0.0], [0.0], [1.0]])
    M = np.block([[-A, G @ G.T * q ** 2], [np.zeros((3, 3)), A.T]]) * dt
    E = expm(M)
    Q_ref = E[3:, 3:].T @ E[:3, 3:]
    np.testing.assert_allclose(jerk_process_noise(dt, np.array([q]))[0], Q_ref, rtol=1e-9,
                               atol=1e-20)


def _synthetic(chain, *, seed, T=3000, dt=1e-3, sigma_motor=1e-4):
    """A smooth joint motion, its exact IMU signals (chain kinematics) plus white noise, and a
    motor-side angle with white noise and a constant offset."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    f = rng.uniform(0.3, 0.8, 6)
    A = rng.uniform(0.05, 0.2, 6)
    q0 = np.array([0.0, 0.2, -0.1, 0.3, -1.2, 0.4])
    q = q0 + A * np.sin(2 * np.pi * f * t[:, None])
    v = A * 2 * np.pi * f * np.cos(2 * np.pi * f * t[:, None])
    a = -A * (2 * np.pi * f) ** 2 * np.sin(2 * np.pi * f * t[:, None])
    ticks = np.unique(np.rint(np.arange(0, t[-1], 1 / RATE) / dt).astype(int))
    D = np.tile([0.1, 0.05, 0.0], (6, 1))
    gyro, accel = chain.imu_signals(q[ticks], v[ticks], a[ticks], D)
    cfg = ImuFusionConfig(sigma_gamma=[30.0], motor_offset_walk=[1e-5],
                          motor_offset_std=[3e-4], sigma_motor=[sigma_motor],
                          accel_model_std=0.0, gyro_model_std=0.0)
    sw, sa = cfg.sigma_w[0] * math.sqrt(RATE), np.array(cfg.sigma_a) * math.sqrt(RATE)
    bias = rng.normal(0, 0.002, 6)
    gyro = gyro + bias + rng.normal(0, sw, gyro.shape)
    accel = accel + (rng.normal(size=accel.shape).reshape(-1, 6, 3) * sa).reshape(-1, 18)
    offset = rng.normal(0, 3e-4, 6)
    z = q + offset + rng.normal(0, sigma_motor, q.shape)
    return t, ticks, D, gyro, accel, z, q, bias, cfg


def _run(chain, t, ticks, D, gyro, accel, z, q, bias, cfg, *, use_motor=True):
    imus = imu_configs_for_chain(chain, D)
    mounts = joint_frame_mounts(chain, imus)
    return run_imu_fusion(chain=chain, mounts=mounts, config=dc.replace(cfg, use_motor=use_motor),
                          t=t, imu_rows=ticks, imu_rate_hz=RATE, link_gyro=gyro,
                          link_accel=accel, motor_angle=z if use_motor else None,
                          initial_theta=z[0], initial_bias=np.zeros(6) + bias * 0.0,
                          static_window_s=1.0)


def test_fusion_beats_the_motor_side_angle_and_its_covariance_covers_the_error(chain):
    # NEES of the angle over 20 seeds: the reported variance must cover the error (the
    # 95 % band of chi^2(1) at least 90 % of the time), and the fused angle is no worse
    # than the motor-side measurement it was given. Independent of the filter: the truth of the synthetic motion.
    inside, nis_inside, fused_rms, motor_rms = [], [], [], []
    for seed in range(20):
        t, ticks, D, gyro, accel, z, q, bias, cfg = _synthetic(chain, seed=seed, T=1500)
        r = _run(chain, t, ticks, D, gyro, accel, z, q, bias, cfg)
        e = r.theta - q
        nees = e ** 2 / r.variance[:, :, 0]
        inside.append(np.mean(nees[300:] < 5.024))       # chi^2(1) 97.5 % point
        nis_inside.append(np.nanmean(r.nis_imu[30:] < 11.143))   # chi^2(4) 97.5 % point
        fused_rms.append(np.sqrt(np.mean(e[300:] ** 2, axis=0)))
        motor_rms.append(np.sqrt(np.mean((z - q)[300:] ** 2, axis=0)))
    assert np.mean(inside) >= 0.90
    assert np.mean(nis_inside) >= 0.90
    fused, motor = np.mean(fused_rms, axis=0), np.mean(motor_rms, axis=0)
    # never worse than the motor-side measurement it was given, on every joint
    assert np.all(fused <= motor)
    assert np.all(np.isfinite(fused))


def test_imu_methods_are_accepted_names():
    assert check_methods(["EKF", "UKF", "GYRO", "ACC", "EKF+Motor", "EKF+Motor+EE", "Motor"])
    with pytest.raises(ConfigError, match="unknown"):
        check_methods(["EKF+Gps"])


def test_link_imu_errors_move_the_true_mount_and_bias():
    from drake_jointest.sensors.config import LinkImusConfig
    from drake_jointest.sensors.errors import (
        LinkImuErrors,
        draw_link_imu_errors,
        true_link_imus,
    )
    nominal = LinkImusConfig(imus=[ImuConfig(body="link_2", xyz=[0.1, 0.0, 0.0],
                                             rpy=[-math.pi / 2, 0.0, 0.0])])
    assert true_link_imus(nominal, LinkImuErrors()) is nominal
    e = draw_link_imu_errors(num_imus=1, seed=3)
    assert e == draw_link_imu_errors(num_imus=1, seed=3) != draw_link_imu_errors(num_imus=1,
                                                                                 seed=4)
    true = true_link_imus(nominal, e).imus[0]
    # independent composition: X_BSt = (p_BSn + xyz_m, R_BSn R_SnSt)
    R = RotationMatrix(RollPitchYaw(nominal.imus[0].rpy)) @ RotationMatrix(RollPitchYaw(e.rpy_rad[0]))
    np.testing.assert_allclose(RotationMatrix(RollPitchYaw(true.rpy)).matrix(), R.matrix(),
                               atol=1e-12)
    np.testing.assert_allclose(true.xyz, np.add(nominal.imus[0].xyz, e.xyz_m[0]), atol=1e-15)
    assert true.gyro_initial_bias == pytest.approx(nominal.imus[0].gyro_initial_bias
                                                   + e.gyro_bias[0])


def test_imu_methods_run_on_an_arm_log(sim_log):
    from drake_jointest.experiments.methods import NOMINAL_METHODS, estimate_methods
    assert not set(NOMINAL_METHODS) & {"EKF", "UKF", "GYRO", "ACC", "EKF+Motor", "EKF+Motor+EE"}
    said = []
    r = estimate_methods(sim_log, methods=["Motor", "EKF", "GYRO", "ACC", "EKF+Motor",
                                           "EKF+Motor+EE"], progress=said.append)
    q = sim_log.channel("q_load")
    for name in ("EKF", "GYRO", "ACC", "EKF+Motor", "EKF+Motor+EE"):
        assert r.estimates[name].q.shape == q.shape
        assert np.all(np.isfinite(r.estimates[name].q))
    # the joints with a vertical axis at the start (tool down: J1 and J6) are named
    assert any(line.startswith("joint 1:") for line in said)
    assert any(line.startswith("joint 6:") for line in said)
    # the fused angle stays within a few times the motor-side angle's error (1.5 s, mostly
    # at rest, where the motor-side angle is within its deflection model of the truth)
    motor = np.abs(r.estimates["Motor"].q - q).max(axis=0)
    for name in ("EKF+Motor", "EKF+Motor+EE"):
        err = np.abs(r.estimates[name].q - q).max(axis=0)
        assert np.all(err < 3.0 * motor + 2e-4), name
    # the end-effector accelerometer's updates are on its own sample rows, each with a NIS
    ee = r.imu.fusions["EKF+Motor+EE"].nis_ee
    assert ee.size == sim_log.sample_rows("ee_accel").size and np.isfinite(ee).mean() > 0.99
    assert r.imu.fusions["EKF+Motor"].nis_ee is None


def test_estimate_and_evaluate_score_imu_methods(tmp_path, sim_log):
    import json

    from drake_jointest.cli import main
    from drake_jointest.logs.format import save_log

    save_log(tmp_path / "log.npz", sim_log)
    assert main(["estimate", "--log", str(tmp_path / "log.npz"), "--out",
                 str(tmp_path / "est.npz"), "--methods", "Motor,EKF,GYRO", "--quiet"]) == 0
    assert main(["evaluate", "--log", str(tmp_path / "log.npz"), "--estimates",
                 str(tmp_path / "est.npz"), "--out", str(tmp_path / "eval")]) == 0
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    # scored against the log's truth, independently of the filter
    q = sim_log.channel("q_load")
    from drake_jointest.logs.estimates import load_estimates
    est, _ = load_estimates(tmp_path / "est.npz")
    for name in ("EKF", "GYRO"):
        rms = np.sqrt(np.mean((est[name].q - q) ** 2, axis=0))
        np.testing.assert_allclose(report["joint_rms"][name]["pos_rad"], rms, rtol=1e-9)


def _fusion_setup(sim_log, chain, duration: float = 0.3):
    """The first ``duration`` of the arm log, its motor-side angle z, the fusion's constructor
    arguments ``kw`` and the batch run's IMU samples ``imu`` (Log.sample_rows)."""
    from drake_jointest.experiments.imu_arm import link_imus_of_log

    log = sim_log.window(0.0, duration)
    mounts = joint_frame_mounts(chain, link_imus_of_log(log).imus)
    N = np.asarray(log.meta["nominal_drives"]["gear_ratio"], dtype=float)
    z = log.channel("motor_position") / N
    kw = dict(chain=chain, mounts=mounts, config=ImuFusionConfig(sigma_gamma=[50.0]),
              imu_rate_hz=RATE, initial_theta=z[0], initial_bias=np.zeros(z.shape[1]),
              static_window_s=0.3)
    rows = log.sample_rows("link_gyro")
    imu = dict(t=log.t, imu_rows=rows, link_gyro=log.channel("link_gyro")[rows],
               link_accel=log.channel("link_accel")[rows], motor_angle=z)
    return log, z, kw, imu


@pytest.mark.parametrize("correlated", [False, True])
def test_the_system_equals_the_batch_run(sim_log, chain, correlated, fusion_system_theta):
    # the LeafSystem in a diagram fed the log rows by zero-order holds, against the batch
    # function fed the rows Log.sample_rows names: the same numbers (with the correlated
    # accelerometer error on too: its cross-covariance and anchor are system state)

    log, z, kw, imu = _fusion_setup(sim_log, chain)
    if correlated:
        kw["config"] = dc.replace(kw["config"], accel_model_std=0.0, accel_correlated_std=0.1)
    T = log.num_samples
    batch = run_imu_fusion(**imu, **kw)
    data = fusion_system_theta(log, {"motor_angle": z, "link_gyro": log.channel("link_gyro"),
                                      "link_accel": log.channel("link_accel")}, **kw)
    # the sink publishes the state before each tick's update: row k+1 holds tick k's result
    np.testing.assert_allclose(data[1:T], batch.theta[:T - 1], rtol=0, atol=1e-12)


def test_the_system_equals_the_batch_run_with_the_encoder_velocity(sim_log, chain,
                                                                   fusion_system_theta):
    # the velocity measurement and its tracked noise are system state too: the whole 1.5 s
    # (the move included, where the tracked variance moves), against the batch run
    log, z, kw, imu = _fusion_setup(sim_log, chain, duration=1.5)
    N = np.asarray(log.meta["nominal_drives"]["gear_ratio"], dtype=float)
    zv = encoder_velocity(t=log.t, motor_position=log.channel("motor_position"), gear_ratio=N)
    T = log.num_samples
    batch = run_imu_fusion(**imu, **kw, motor_velocity=zv)
    without = run_imu_fusion(**imu, **kw)
    assert np.max(np.abs(batch.theta_dot - without.theta_dot)) > 1e-3   # it is used
    data = fusion_system_theta(log, {"motor_angle": z, "motor_velocity": zv,
                                      "link_gyro": log.channel("link_gyro"),
                                      "link_accel": log.channel("link_accel")}, **kw)
    np.testing.assert_allclose(data[1:T], batch.theta[:T - 1], rtol=0, atol=1e-12)


def test_encoder_velocity_is_the_causal_backward_difference():
    # a quadratic's backward difference is its slope at the midpoint, exactly; the first
    # tick and the ticks next to a missing sample have none
    t = np.arange(6) * 1e-3
    q_m = np.column_stack([3.0 * t ** 2, -t]) * [[100.0, 50.0]]
    q_m[3, 1] = np.nan
    v = encoder_velocity(t=t, motor_position=q_m, gear_ratio=np.array([100.0, 50.0]))
    assert np.isnan(v[0]).all()
    np.testing.assert_allclose(v[1:, 0], 6.0 * (t[1:] + t[:-1]) / 2, rtol=1e-12)
    assert np.isnan(v[3, 1]) and np.isnan(v[4, 1])
    np.testing.assert_allclose(v[[1, 2, 5], 1], -1.0, rtol=1e-12)


def test_the_velocity_noise_tracks_the_deflection_rate_variance():
    # residuals of known variance s + g (g the gyro's): the running estimate settles at s
    # (within its window's sampling error), rises within the attack time and falls over the
    # window
    from drake_jointest.estimators.velocity_noise import track_velocity_noise
    rng = np.random.default_rng(3)
    rate, fall, rise, g = 75.0, 0.5, 0.13, 1e-6
    vpar = np.array([1 / (rate * fall), 1 / (rate * rise), 4.0, 1e-6])
    sv = np.zeros(1)
    track = []
    for s in (1e-4, 1e-6):
        for r in rng.normal(0.0, math.sqrt(s + g), int(3 * rate)):
            track_velocity_noise(sv, r, g, vpar)
            track.append(sv[0])
    track = np.array(track)
    n = int(3 * rate)
    # the quick rise and slow fall hold it above the mean square: 1.7-1.9x s over seeds 0-4
    # of a Gaussian residual (the scale of 2 is on top of it, docs/imu_arm.md)
    assert 1.2e-4 < np.mean(track[n // 2:n]) < 2.5e-4
    assert track[int(0.3 * rate)] > 0.3e-4              # risen within 0.3 s of the start
    assert track[n + int(0.2 * rate)] > 1e-5            # not yet fallen 0.2 s after the drop
    assert np.mean(track[n + int(2.0 * rate):]) < 1e-5  # fallen after 4 windows


def test_the_encoder_velocity_fixes_the_wrist_velocity_without_losing_angle(sim_log):
    # on the realistic arm's first 1.5 s: between two IMU samples the filter without it
    # coasts on its acceleration; measured J6 velocity RMS 18.2 -> 1.6 mrad/s, angle RMS
    # 0.995-1.006x on every joint
    from drake_jointest.experiments.imu_arm import imu_estimates
    from drake_jointest.experiments.methods import estimate_methods
    N = np.asarray(sim_log.meta["nominal_drives"]["gear_ratio"], dtype=float)
    q_rough = estimate_methods(sim_log, methods=["InvKine"]).estimates["InvKine"].q
    q, v = sim_log.channel("q_load"), sim_log.channel("v_load")
    rms = {}
    for on in (True, False):
        f = imu_estimates(sim_log, methods=["EKF+Motor"], q_rough=q_rough, gear_ratio=N,
                          fusion=ImuFusionConfig(use_motor_velocity=on)).fusion
        rms[on] = (np.sqrt(np.mean((f.theta - q) ** 2, axis=0)),
                   np.sqrt(np.mean((f.theta_dot - v) ** 2, axis=0)))
        if on:
            # the velocity's reported variance still covers its error: inside chi^2(1)'s 95 %
            # band at least 95 % of the time (measured 0.965-1.0 per joint here)
            nees_v = (f.theta_dot - v) ** 2 / f.variance[:, :, 1]
            assert np.all(np.mean(nees_v < 5.024, axis=0) >= 0.95), np.mean(nees_v < 5.024, 0)
    assert rms[True][1][5] < 0.25 * rms[False][1][5], rms
    assert np.all(rms[True][0] <= 1.02 * rms[False][0]), rms[True][0] / rms[False][0]


def test_the_shipped_imu_scenario_is_the_realistic_one_with_link_imus():
    from drake_jointest.experiments.imu_arm import imu_arm_scenario
    from drake_jointest.station.scenario import SCENARIOS_DIR, load_scenario

    shipped = load_scenario(SCENARIOS_DIR / "realistic_imu.yaml")
    assert shipped == imu_arm_scenario(load_scenario("realistic"))
    assert len(shipped.sensors.link_imus.imus) == 6
    assert len(shipped.sensors.errors.link_imus.rpy_rad) == 6


def test_wang_cascade_covariance_covers_the_error_with_the_upstream_part(chain):
    # Wang's cascade (EKF and UKF) on the same synthetic arm as the fused filter's test, IMU
    # samples only: the NEES of every joint's angle inside chi^2(1)'s 95 % band at least 90 %
    # of the time over 20 seeds, and the innovations covered: NIS (3 dof) at or below
    # chi^2(3)'s 95 % point at least 95 % of the time (an overconfident S fails it). The
    # truth is the synthetic motion, not the filter; sampled at exactly the IMU rate (the
    # filter's own clock).
    from drake_jointest.estimators.imu_ekf import ImuEkfConfig, run_cascade_imu_ekf
    inside = {"fol": [], "ut": []}
    covered = {"fol": [], "ut": []}
    for seed in range(20):
        _, ticks, D, gyro, accel, _, q, _, _ = _synthetic(chain, seed=seed, T=300,
                                                          dt=1.0 / RATE)
        qs = q[ticks]
        for approx in inside:
            ekf = ImuEkfConfig(rate_hz=RATE, sigma_gamma=[30.0], initial_theta=qs[0].tolist(),
                               initial_std=[1e-3, 0.01, 1.0], approximation=approx)
            r = run_cascade_imu_ekf(chain=chain, sensor_offsets=D, config=ekf,
                                    link_gyro=gyro, link_accel=accel)
            nees = (r.theta - qs) ** 2 / r.theta_std() ** 2
            inside[approx].append(np.mean(nees[15:] < 5.024, axis=0))
            covered[approx].append(np.mean(r.nis[15:] <= 7.815, axis=0))
    for approx, values in inside.items():
        per_joint = np.mean(values, axis=0)
        assert np.all(per_joint >= 0.90), (approx, per_joint)
        nis_covered = np.mean(covered[approx], axis=0)
        assert np.all(nis_covered >= 0.95), (approx, nis_covered)


def _link_rates_from_drake(q, v, body_names):
    """omega of each link in its body frame (N, n, 3), from Drake's plant: independent of the
    chain's recursion."""
    plant = MakeRigidRobot("fanuc_m16ib20").plant
    ctx = plant.CreateDefaultContext()
    out = np.empty((q.shape[0], len(body_names), 3))
    bodies = [plant.GetBodyByName(b) for b in body_names]
    for k in range(q.shape[0]):
        plant.SetPositions(ctx, q[k])
        plant.SetVelocities(ctx, v[k])
        for i, body in enumerate(bodies):
            R_WB = body.EvalPoseInWorld(ctx).rotation().matrix()
            out[k, i] = R_WB.T @ body.EvalSpatialVelocityInWorld(ctx).rotational()
    return out


def test_fused_cascade_takes_a_gyro_off_the_joint_axis(chain):
    # IMU 3 turned 30 deg about its x axis: its gyro reads s . omega_3 (Drake's link rate), its
    # accelerometer the same specific force in the turned frame. The fused cascade, told the
    # turned mount, must stay as good as with the nominal one and its NEES inside the band;
    # Wang's filter refuses it, and so does the fused cascade at 85 deg, naming the joint.
    t, ticks, D, gyro, accel, z, q, _, cfg = _synthetic(chain, seed=3, T=1500)
    dt = t[1] - t[0]
    v = np.gradient(q, dt, axis=0)
    nominal = imu_configs_for_chain(chain, D)
    i = 2
    w_B = _link_rates_from_drake(q[ticks], v[ticks], chain.body_names)
    R_BS = RotationMatrix(RollPitchYaw(nominal[i].rpy)).matrix()
    clean = chain.imu_signals(q[ticks], v[ticks], np.gradient(v, dt, axis=0)[ticks], D)[0]
    # Drake's rate along the nominal gyro axis is the chain's joint-frame z reading
    np.testing.assert_allclose(w_B[:, i] @ R_BS[:, 2], clean[:, i], atol=1e-3)
    R_SS2 = RotationMatrix.MakeXRotation(math.radians(30.0)).matrix()
    turned = list(nominal)
    turned[i] = dc.replace(nominal[i], rpy=RollPitchYaw(RotationMatrix(R_BS @ R_SS2)).vector()
                           .tolist())
    g2, a2 = gyro.copy(), accel.copy()
    g2[:, i] = w_B[:, i] @ (R_BS @ R_SS2)[:, 2] + (gyro[:, i] - clean[:, i])
    a2[:, 3 * i:3 * i + 3] = accel[:, 3 * i:3 * i + 3] @ R_SS2
    kw = dict(chain=chain, config=cfg, t=t, imu_rows=ticks, imu_rate_hz=RATE, motor_angle=z,
              initial_theta=z[0], initial_bias=np.zeros(6), static_window_s=1.0)
    ref = run_imu_fusion(mounts=joint_frame_mounts(chain, nominal), link_gyro=gyro,
                         link_accel=accel, **kw)
    from drake_jointest.estimators.imu_fusion import FUSED_GYRO_AXIS_TOL
    mounts = joint_frame_mounts(chain, turned, axis_tol=FUSED_GYRO_AXIS_TOL)
    r = run_imu_fusion(mounts=mounts, link_gyro=g2, link_accel=a2, **kw)
    def rms(x):
        return np.sqrt(np.mean((x.theta - q)[300:] ** 2, axis=0))

    assert np.all(rms(r) <= 1.2 * rms(ref) + 1e-6)
    nees = (r.theta - q) ** 2 / r.variance[:, :, 0]
    assert np.mean(nees[300:, i] < 5.024) >= 0.9
    with pytest.raises(ConfigError, match="joint 3"):
        joint_frame_mounts(chain, turned)
    R_far = RotationMatrix.MakeXRotation(math.radians(85.0)).matrix()
    far = list(nominal)
    far[i] = dc.replace(nominal[i], rpy=RollPitchYaw(RotationMatrix(R_BS @ R_far)).vector()
                        .tolist())
    with pytest.raises(ConfigError, match=r"joint 3\): the gyro axis z of the IMU is 85.0 deg"):
        joint_frame_mounts(chain, far, axis_tol=FUSED_GYRO_AXIS_TOL)


def test_the_system_with_the_end_effector_accelerometer_equals_the_batch_run(
        sim_log, chain, fusion_system_theta):
    # EKF+Motor+EE in a diagram: the end-effector accelerometer's held bus value taken on the
    # first tick strictly after each sample instant j / rate (computed here independently),
    # against the batch run fed those rows: the same numbers, and not those without it
    from pydrake.systems.framework import DiagramBuilder

    from drake_jointest.estimators.imu_fusion import AddImuEncoderFusion
    from drake_jointest.experiments.imu_arm import (
        end_effector_accel_of_log,
    )

    log, z, kw, imu = _fusion_setup(sim_log, chain)
    T, dt = log.num_samples, 1e-3
    ee_rate = 819.2
    k = np.arange(T)
    visible = np.where(k > 0, 1 + np.maximum(0, np.ceil(k * dt * ee_rate - 1e-9) - 1), 1)
    ee_rows = np.flatnonzero(np.diff(np.concatenate([[0], visible])) > 0)
    assert 0 < ee_rows.size < T
    f = log.channel("ee_accel")
    ee = dc.replace(end_effector_accel_of_log(log, chain=chain, initial_theta=z[0],
                                              last_static_row=200),
                    rows=ee_rows, samples=f[ee_rows])
    batch = run_imu_fusion(**imu, **kw, ee_accel=ee)
    without = run_imu_fusion(**imu, **kw)
    data = fusion_system_theta(log, {"motor_angle": z, "link_gyro": log.channel("link_gyro"),
                                      "link_accel": log.channel("link_accel"),
                                      "ee_accel_port": f},
                                ee_accel=ee, ee_rate_hz=ee_rate, **kw)
    np.testing.assert_allclose(data[1:T], batch.theta[:T - 1], rtol=0, atol=1e-12)
    assert np.max(np.abs(batch.theta[:, -1] - without.theta[:, -1])) > 1e-9
    with pytest.raises(ConfigError, match="together"):
        AddImuEncoderFusion(DiagramBuilder(), time_step=dt, ee_accel=ee, **kw)


def test_the_tilt_is_the_exact_turn():
    # R(eps)^T of the mount tilt is Drake's rotation by the vector eps (not its first order,
    # which leaves eps^2 |g| / 2 out: 0.003 m/s^2 at 1.4 deg, a hold's constant error)
    from pydrake.common.eigen_geometry import AngleAxis

    from drake_jointest.estimators.imu_fusion import _tilt_transpose

    Rt = np.empty((3, 3))
    for ex, ey in ((-0.025, 0.006), (0.3, -0.2), (1e-14, 0.0), (0.0, 0.0)):
        a = math.hypot(ex, ey)
        R = (RotationMatrix(AngleAxis(a, np.array([ex, ey, 0.0]) / a)).matrix() if a > 0
             else np.eye(3))
        _tilt_transpose(ex, ey, Rt)
        np.testing.assert_allclose(Rt, R.T, rtol=0, atol=1e-15)
    f = np.array([9.3, 1.0, 3.06])
    _tilt_transpose(-0.025, 0.006, Rt)
    first_order = f - np.cross([-0.025, 0.006, 0.0], f)
    assert 1e-3 < np.linalg.norm(Rt @ f - first_order) < 1e-2


def test_a_considered_error_is_not_averaged_away():
    # Schmidt's consider update on N samples sharing one error c (std sc) per accelerometer
    # row: its covariance is the true error covariance of its estimate (Monte Carlo over
    # seeded trials) and stays above the bound P0 sc^2 / (P0 + sc^2) of a shared error; the
    # white-noise update on the same samples is overconfident by far
    from drake_jointest.estimators.imu_fusion import NX, _update, _update_consider

    rng = np.random.default_rng(20)
    P0, sc, sv, N, trials = 1e-2, 1e-1, 2e-1, 200, 300
    H = np.zeros((4, NX))
    H[1, 0] = 1.0                     # the accelerometer's first row reads theta
    R = np.diag([1.0, sv ** 2, sv ** 2, sv ** 2])
    Pcc = np.diag([0.0, sc ** 2, sc ** 2, sc ** 2])
    nis = np.empty(1)
    ratios = {True: [], False: []}
    for _ in range(trials):
        theta = rng.normal(0.0, math.sqrt(P0))
        c = rng.normal(0.0, sc)
        z = theta + c + rng.normal(0.0, sv, N)
        for consider in (True, False):
            x = np.zeros(NX)
            P = np.eye(NX)
            P[0, 0] = P0
            Pxc = np.zeros((NX, 4))
            for k in range(N):
                innov = np.array([0.0, z[k] - x[0], 0.0, 0.0])
                if consider:
                    _update_consider(P, Pxc, Pcc, x, H, innov, R, nis)
                else:
                    _update(P, Pxc, x, H, innov, R + Pcc, nis)
            ratios[consider].append((x[0] - theta) ** 2 / P[0, 0])
            if consider:
                assert P[0, 0] >= P0 * sc ** 2 / (P0 + sc ** 2)
    assert 0.8 < np.mean(ratios[True]) < 1.25
    assert np.mean(ratios[False]) > 10.0


def test_bad_encoder_velocity_settings_are_refused_naming_the_field():
    for field, bad in (("velocity_noise_attack_s", [0.1, 0.2]), ("velocity_noise_scale", 0.0),
                       ("velocity_noise_floor", -1e-3), ("use_motor_velocity", "no")):
        with pytest.raises(ConfigError, match=field):
            ImuFusionConfig(**{field: bad}).validate("fusion")


def test_the_study_figures_draw_each_methods_error_per_joint(sim_log, tmp_path):
    from drake_jointest.experiments.imu_arm import FIGURE_METHODS, error_figures
    from drake_jointest.experiments.methods import estimate_methods
    from drake_jointest.experiments.plotting import save_figure
    est = estimate_methods(sim_log, methods=list(FIGURE_METHODS)).estimates
    figs = error_figures(sim_log, est)
    v = sim_log.channel("v_load")
    ax = figs["velocity"].axes[5]                       # joint 6
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert list(lines) == list(FIGURE_METHODS)
    np.testing.assert_allclose(lines["EKF+Motor"].get_ydata(),
                               np.degrees(np.abs(est["EKF+Motor"].v[:, 5] - v[:, 5])))
    for kind, fig in figs.items():
        assert save_figure(fig, tmp_path / f"{kind}.png").stat().st_size > 10_000
