"""The simulated gimbal experiment (§4, Table 2), the imu-demo command and the §5 UT study."""

import dataclasses as dc
import json
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_jointest.cli import main
from drake_jointest.experiments.imu_gimbal import (
    SCENARIOS,
    ImuErrorsConfig,
    ImuExperimentConfig,
    draw_imu_errors,
    estimate_gimbal,
    hand_motion,
    nominal_chain,
    perturbed_imu_config,
    run_imu_experiment,
    simulated_imus,
    static_start,
)
from drake_jointest.kinematics.unscented import (
    PAPER_CASES,
    unscented_transform,
    ut_study,
)
from drake_jointest.sensors import G0
from drake_jointest.validation import ConfigError

#: Seeds of the 60 s Table 2 runs (the seeds the report's mean +- sd is over).
SEEDS = range(5)


@pytest.fixture(scope="module")
def results():
    """The estimator's twin (derivation checks)."""
    return run_imu_experiment(ImuExperimentConfig(scenario="ideal"), seed=3, duration_s=20.0)


@pytest.fixture(scope="module")
def table2():
    """scenario -> Table 2 RMS arrays METHOD -> (seeds, joints), 60 s per seed."""
    out = {}
    for scenario in SCENARIOS:
        runs = [run_imu_experiment(ImuExperimentConfig(scenario=scenario), seed=s)
                for s in SEEDS]
        out[scenario] = {m: np.array([r.joint_rms_deg[m] for r in runs])
                         for m in ("EKF", "UKF", "GYRO", "ACC")}
    return out


def test_truth_and_sensors_are_consistent(results):
    # the plant follows the hand motion: speeds up to ~1.5 rad/s, tens of degrees
    assert 0.5 < np.max(np.abs(results.v)) < 2.0
    assert np.max(np.abs(np.degrees(results.q))) > 20.0
    assert np.all(np.isfinite(results.link_gyro)) and np.all(np.isfinite(results.link_accel))


def test_the_gimbal_rests_during_the_static_window(results):
    # the twin's gyros read their bias there: the window mean is within 4 standard errors
    # (sigma_w / sqrt(window)) of the configured 0.1 / 0.5 deg/s
    config = ImuExperimentConfig(scenario="ideal")
    assert results.static_gyro.shape == (150, 2)
    se = config.ekf.sigma_w[0] / math.sqrt(config.static_window_s)
    np.testing.assert_allclose(results.static_gyro.mean(axis=0), config.gyro_initial_bias,
                               atol=4 * se)
    t = np.arange(0.0, 3.0, 0.01)
    q, qd, qdd = hand_motion(config.motion, seed=3, t=t)
    assert np.all(qd == 0.0) and np.all(qdd == 0.0) and np.all(q == q[0])
    # the ease-in is C1: the speed matches a finite difference of the angle, within the bound
    t = np.linspace(3.0, 5.0, 2001)
    q, qd, _ = hand_motion(config.motion, seed=3, t=t)
    np.testing.assert_allclose(np.gradient(q, t, axis=0)[1:-1], qd[1:-1], atol=1e-5)
    assert np.max(np.abs(qd)) <= config.motion.max_speed


def test_table2_ordering(results):
    rms = results.joint_rms_deg
    for j in range(2):
        assert rms["EKF"][j] < rms["ACC"][j], (j, rms)
    # joint 2 has the larger gyro bias (0.5 vs 0.1 deg/s): GYRO drifts there, the EKF not
    assert rms["EKF"][1] < rms["GYRO"][1]
    assert rms["EKF"][1] < 2.0 and rms["EKF"][0] < 2.0      # the paper: about 1.5 deg
    np.testing.assert_allclose(np.degrees(results.ekf.gyro_bias[-1, 1]), 0.5, atol=0.25)


def test_filter_never_reads_a_true_value():
    """The filter's configuration and estimates are functions of the nominal config and the
    sensor samples only: other true IMU errors or another seed change the samples, not the
    filter's model, and re-running the estimators on the samples alone gives the estimates."""
    base = ImuExperimentConfig()
    worse = dc.replace(base, imu_errors=ImuErrorsConfig(
        misalignment_deg=[3.0, 4.0], lever_arm_std_mm=5.0, gyro_bias_std_deg_s=30.0,
        gyro_scale_std=0.05, accel_bias_mg=20.0, noise_factor=[1.5, 2.0]))
    runs = [run_imu_experiment(c, seed=s, duration_s=6.0)
            for c, s in ((base, 0), (worse, 0), (base, 1))]
    chain = nominal_chain()
    assert runs[0].imu_errors != runs[1].imu_errors != runs[2].imu_errors
    model = [dc.replace(r.filter_config, initial_theta=[0.0], initial_bias=[0.0])
             for r in runs]
    assert model[0] == model[1] == model[2]
    for f in ("sigma_w", "sigma_beta", "sigma_gamma", "sigma_a", "rate_hz"):
        assert getattr(model[0], f) == getattr(base.ekf, f)
    for r in runs:
        np.testing.assert_array_equal(r.filter_offsets, base.sensor_offsets)
        assert r.filter_config == static_start(chain, ekf=base.ekf, link_gyro=r.static_gyro,
                                               link_accel=r.static_accel)
        again, _ = estimate_gimbal(chain, sensor_offsets=base.sensor_offsets,
                                   ekf=r.filter_config, link_gyro=r.link_gyro,
                                   link_accel=r.link_accel)
        for method, est in r.estimates.items():
            np.testing.assert_array_equal(again[method], est)
    # the start is not the truth: the static-window angles miss the true ones
    assert not np.allclose(runs[0].filter_config.initial_theta, runs[0].q[0], atol=1e-3)


def test_drawn_errors_perturb_the_simulated_imus():
    config = ImuExperimentConfig()
    chain = nominal_chain()
    nominal, _ = simulated_imus(dc.replace(config, scenario="ideal"), chain=chain, seed=0)
    errors = draw_imu_errors(config.imu_errors, num_imus=2, seed=0)
    assert errors == draw_imu_errors(config.imu_errors, num_imus=2, seed=0)     # seeded
    assert errors != draw_imu_errors(config.imu_errors, num_imus=2, seed=1)
    for m, e in zip(nominal, errors):
        assert 1.0 <= math.degrees(np.linalg.norm(e.rotation_vector_rad)) <= 2.0
        assert np.all(np.abs(e.accel_bias) <= 7.8e-3 * G0)
        true = perturbed_imu_config(m, e)
        X_nom = RigidTransform(RollPitchYaw(m.rpy), m.xyz)
        X_true = RigidTransform(RollPitchYaw(true.rpy), true.xyz)
        # the lever arm is expressed in the nominal sensor frame; the rotation is R_SS'
        np.testing.assert_allclose(X_true.translation() - X_nom.translation(),
                                   X_nom.rotation().matrix() @ e.lever_arm_m, atol=1e-12)
        R_SS = X_nom.rotation().inverse() @ X_true.rotation()
        np.testing.assert_allclose(R_SS.matrix(), e.X_SS().rotation().matrix(), atol=1e-12)
        assert true.gyro_initial_bias == e.gyro_bias
        assert true.gyro_noise_density == pytest.approx(e.noise_factors[0]
                                                        * m.gyro_noise_density)


def test_static_window_must_lie_in_the_rest():
    with pytest.raises(ConfigError, match="static_window_s"):
        ImuExperimentConfig(static_window_s=4.0).validate()
    with pytest.raises(ConfigError, match="scenario"):
        ImuExperimentConfig(scenario="twin").validate()


def test_realistic_ekf_beats_acc_on_joint2(table2):
    """§4: near joint 2's singular pose (axis vertical) ACC fails; the EKF bridges it."""
    rms = table2["realistic"]
    assert np.all(rms["EKF"][:, 1] < rms["ACC"][:, 1]), (rms["EKF"], rms["ACC"])


def test_realistic_ekf_beats_gyro_on_joint2_over_the_seeds(table2):
    """GYRO keeps the error of its static start (large at a rest pose where joint 2 is poorly
    observable) and accumulates the misaligned gyros' cross-coupling; the EKF corrects both
    once joint 1 tilts. Seed by seed GYRO wins some runs (measured: 2 of 5)."""
    rms = table2["realistic"]
    assert rms["EKF"][:, 1].mean() < rms["GYRO"][:, 1].mean(), (rms["EKF"], rms["GYRO"])


@pytest.mark.xfail(strict=True, reason="measured: over 60 s the static-window gyro ties the EKF "
                   "on joint 1 (both carry the mount's rotation about the axis, GYRO through "
                   "its static start); the paper's Table 2 has GYRO ahead on joint 1 too")
def test_realistic_ekf_beats_gyro_on_joint1_in_every_seed(table2):
    rms = table2["realistic"]
    assert np.all(rms["EKF"][:, 0] < rms["GYRO"][:, 0]), (rms["EKF"], rms["GYRO"])


def test_realistic_is_worse_than_the_ideal_twin(table2):
    for method in ("EKF", "UKF"):
        assert np.all(table2["realistic"][method] > table2["ideal"][method]), method


def test_imu_demo_writes_report_and_refuses_non_empty_dir(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["imu-demo", "--out", str(out), "--duration", "3", "--seed", "1"]) == 0
    report = json.loads((out / "report.json").read_text())
    for key in ("joint_rms_deg", "joint_peak_deg"):
        assert set(report[key]) == {"EKF", "GYRO", "ACC", "UKF"}
        assert all(len(v) == 2 for v in report[key].values())
    assert report["scenario"] == "realistic"
    assert len(report["imu_errors"]) == 2
    text = (out / "report.md").read_text()
    assert "| EKF | 1 |" in text and "1.52" in text        # beside the paper's 1.52 deg
    assert (out / "joint2_errors.png").stat().st_size > 1000
    assert main(["imu-demo", "--out", str(out), "--duration", "3"]) == 2
    assert "not empty" in capsys.readouterr().err
    ideal = tmp_path / "ideal"
    assert main(["imu-demo", "--out", str(ideal), "--duration", "3", "--scenario",
                 "ideal"]) == 0
    report = json.loads((ideal / "report.json").read_text())
    assert report["scenario"] == "ideal" and report["imu_errors"] is None


def test_ut_mean_closer_to_sample_mean_than_fol():
    """§5.1 at the paper's point: the UT mean is closer to the 10,000-sample mean."""
    r = ut_study(seed=11)
    sample = r["sample"]["mean"]
    err_fol = np.linalg.norm(r["FOL"]["mean"] - sample)
    err_ut = np.linalg.norm(r["UT"]["mean"] - sample)
    assert err_ut < err_fol
    # the FOL misses the second-order term: E[Y] - h(x_hat) = 0.5 tr(Hess h * Lambda), which is
    # about 0.003 m/s^2 here; a finite-difference Hessian gives it independently
    from drake_jointest.kinematics import measurement
    pt = dict(w=[0.0, 1.2498, 0.0], a=[0.0, -0.2279, 0.0], p=[-6.6696, 0.0, -7.2059],
              d=[-0.029, 0.003, 0.051])
    f = lambda x: measurement(pt["w"], pt["a"], pt["p"], *x, pt["d"])
    eps, second = 1e-3, np.zeros(3)
    for k in range(3):
        e = np.zeros(3)
        e[k] = eps
        second += 0.5 * 1e-3 * (f(e) - 2 * f(np.zeros(3)) + f(-e)) / eps ** 2
    np.testing.assert_allclose(r["UT"]["mean"] - r["FOL"]["mean"], second, atol=2e-5)


def test_unscented_transform_exact_for_linear_map():
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(3, 3)), rng.normal(size=3)
    P = np.diag([0.3, 0.2, 0.5])
    y, Pyy, Pxy = unscented_transform(lambda X: X @ A.T + b, np.ones(3), P)
    np.testing.assert_allclose(y, A @ np.ones(3) + b, atol=1e-12)
    np.testing.assert_allclose(Pyy, A @ P @ A.T, atol=1e-12)
    np.testing.assert_allclose(Pxy, P @ A.T, atol=1e-12)


def test_conditional_mean_cases_run():
    for case in PAPER_CASES:
        r = ut_study(seed=2, num_samples=500, x_hat=case)
        for name in ("FOL", "UT"):
            assert r[name]["residuals"].shape == (500, 3)
            assert np.all(np.isfinite(r[name]["residuals"]))
