"""Self-calibration (issue #15 part 1): each stage on data with a known answer, the whole fit
on a synthetic reading made by the model itself, and the realistic log against its
``meta["truth"]`` (which only these tests read)."""

import dataclasses as dc
import json

import numpy as np
import pytest
from pydrake.math import RollPitchYaw, RotationMatrix

from drake_jointest.estimators.calibration import CalibrationConfig, calibrate_log
from drake_jointest.estimators.calibration.correction import corrected_accel_log
from drake_jointest.estimators.calibration.motion import mount_frame_motion
from drake_jointest.estimators.calibration.stages import (
    fractional_delay,
    shift_signal,
    static_window,
    wahba_rotation,
)
from drake_jointest.estimators.idk import IdkConfig
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.estimators.prefilter import zero_phase_lowpass
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import MakeRigidRobot


def _rotation(rpy):
    return RotationMatrix(RollPitchYaw(np.asarray(rpy, float))).matrix()


def test_wahba_recovers_a_known_rotation_and_bias():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(200, 3)) * [3.0, 2.0, 0.5] + [0.0, 0.0, 9.81]
    R_SF = _rotation([0.02, -0.01, 0.3])
    b = np.array([0.05, -0.02, 0.01])
    R, bias, sv = wahba_rotation(predicted_F=p, measured_S=p @ R_SF.T + b)
    np.testing.assert_allclose(R, R_SF, atol=1e-12)
    np.testing.assert_allclose(bias, b, atol=1e-12)
    assert sv[2] > 0.0


def test_wahba_at_one_posture_sees_no_rotation_about_gravity():
    # A constant vector (one rest posture): the centred data are zero, nothing is determined.
    p = np.tile([0.0, 0.0, 9.81], (50, 1))
    _, _, sv = wahba_rotation(predicted_F=p, measured_S=p @ _rotation([0, 0, 0.5]).T)
    np.testing.assert_allclose(sv, 0.0, atol=1e-9)


def test_fractional_delay_of_a_known_shift():
    h = 1e-3
    t = np.arange(3000) * h
    delay = 2.37e-3

    def signal(tt):
        return np.column_stack([np.sin(2 * np.pi * 1.3 * tt) + 0.5 * np.sin(2 * np.pi * 7.0 * tt),
                                np.cos(2 * np.pi * 3.1 * tt)])

    est = fractional_delay(reference=signal(t), delayed=signal(t - delay), sample_period=h,
                           max_lag=20)
    # The integer peak alone would be 0.37 samples off.
    assert abs(est - delay) < 0.1 * h


def test_static_window_ends_where_the_motion_starts():
    N = np.array([100.0, 50.0])
    q_link = np.zeros((1000, 2))
    q_link[:, 0] = 1e-5 * np.sin(np.arange(1000))          # settling, well below a path's motion
    q_link[600:, 1] = 0.01 * np.arange(400)                # leaves its start after sample 600
    assert static_window(motor_position=q_link * N, gear_ratio=N) == 601


def test_shift_signal_reads_later():
    t = np.arange(1000) * 1e-3
    x = np.sin(2 * np.pi * 2.0 * t)
    shifted = shift_signal(t=t, x=x, delay=1.7e-3)
    np.testing.assert_allclose(shifted[:-5], np.sin(2 * np.pi * 2.0 * (t[:-5] + 1.7e-3)),
                               atol=1e-8)


def test_motion_perturbation_matches_recomputation():
    robot = MakeRigidRobot("fanuc_m16ib20")
    rng = np.random.default_rng(5)
    q = np.array([0.0, 0.3, -0.3, 0.0, -1.27, 0.0]) + 0.1 * rng.normal(size=(4, 6))
    v, a = 0.5 * rng.normal(size=(4, 6)), rng.normal(size=(4, 6))
    p = np.array([0.1, 0.0, 0.05])
    base = mount_frame_motion(robot=robot, frame="link_6", q=q, v=v, vdot=a)
    zero = np.zeros_like(q)
    # An acceleration change: the specific force is affine in v̇, so the update is exact.
    da = rng.normal(size=q.shape)
    exact = mount_frame_motion(robot=robot, frame="link_6", q=q, v=v, vdot=a + da)
    lin = base.perturbed(dq=zero, dv=zero, da=da)
    np.testing.assert_allclose(lin.specific_force(p), exact.specific_force(p), atol=1e-10)
    # A posture change at rest (the sag): the gravity direction turns, first order in Δq.
    rest = mount_frame_motion(robot=robot, frame="link_6", q=q, v=zero, vdot=zero)
    dq = 1e-4 * rng.normal(size=q.shape)
    exact = mount_frame_motion(robot=robot, frame="link_6", q=q + dq, v=zero, vdot=zero)
    lin = rest.perturbed(dq=dq, dv=zero, da=zero)
    change = np.abs(exact.specific_force(p) - rest.specific_force(p)).max()
    err = np.abs(exact.specific_force(p) - lin.specific_force(p)).max()
    assert change > 1e-4
    assert err < 1e-3 * change


def test_specific_force_at_rest_is_minus_gravity():
    robot = MakeRigidRobot("fanuc_m16ib20")
    q = np.array([[0.0, 0.3, -0.3, 0.0, -1.27, 0.0]])
    m = mount_frame_motion(robot=robot, frame="link_6", q=q, v=0 * q, vdot=0 * q)
    f = m.specific_force([0.1, 0.0, 0.05])
    np.testing.assert_allclose(np.linalg.norm(f), 9.81, rtol=1e-3)
    np.testing.assert_allclose(f, -m.g_F, atol=1e-12)


def test_correction_inverts_bias_scale_and_delay():
    t = np.arange(2000) * 1e-3
    f_true = np.column_stack([np.sin(2 * np.pi * 1.0 * t), np.cos(2 * np.pi * 0.7 * t),
                              9.81 + 0 * t])
    b, s, d = np.array([0.1, -0.2, 0.05]), np.array([1.01, 0.98, 1.02]), 2.5e-3
    raw = shift_signal(t=t, x=f_true, delay=-d) * s + b    # the reading lags by d
    log = Log(t=t, channels={"ee_accel": raw})
    idk = IdkConfig(accel_bias=b.tolist(), accel_scale=s.tolist(), accel_delay_s=d)
    fixed = corrected_accel_log(log, idk, delay=True).channel("ee_accel")
    np.testing.assert_allclose(fixed[10:-10], f_true[10:-10], atol=1e-6)
    online = corrected_accel_log(log, idk, delay=False).channel("ee_accel")
    np.testing.assert_allclose(online, (raw - b) / s)
    assert corrected_accel_log(log, IdkConfig(), delay=True) is log


# ----------------------------------------------------------------------------- the log
@pytest.fixture(scope="module")
def realistic():
    """The realistic default log, its completed nominal config and rough estimate."""
    from drake_jointest.station.estimation_diagram import (
        configure_for_log,
        estimate_from_log,
    )
    from drake_jointest.station.scenario import load_scenario
    from drake_jointest.station.sim_cell import simulate

    log = simulate(load_scenario("realistic"))
    config, _ = configure_for_log(EstimatorConfig(), log)
    q_rough = estimate_from_log(log, config, prefilter=False).outputs["q_rough"]
    return log, config, q_rough


def _synthetic_reading(log, config, q_true, *, R_SF, K, bias, delay):
    """The reading eq. (16) gives along q_true (T, n) for a sensor with sensitivity K (3x3),
    rotation R_SF, bias and delay, at the log's nominal lever arm."""
    h = float(log.sample_period)
    v = np.gradient(q_true, h, axis=0)
    motion = mount_frame_motion(robot=MakeRigidRobot(config.model), frame=config.idk.accel.body,
                                q=q_true, v=v, vdot=np.gradient(v, h, axis=0))
    f = motion.specific_force(config.idk.accel.xyz) @ (K @ R_SF).T + bias
    channels = dict(log.channels)
    channels["ee_accel"] = shift_signal(t=log.t, x=f, delay=-delay)
    return Log(t=log.t, channels=channels, meta=log.meta)


@pytest.fixture(scope="module")
def smooth_trajectory(realistic):
    """A load trajectory with content up to 30 Hz (the rough estimate, low-passed): the
    synthetic world's truth, and what the fit is given as the rough estimate."""
    log, _, q_rough = realistic
    return zero_phase_lowpass(q_rough, cutoff_hz=30.0, sample_rate_hz=1.0 / log.sample_period)


@pytest.mark.slow
def test_fit_recovers_a_synthetic_reading_made_by_the_model(realistic, smooth_trajectory):
    """A reading made by eq. (16) with known errors: the fit must return them (the model is
    exact here up to the low-pass and the linearisations)."""
    log, config, _ = realistic
    rpy = np.array([0.02, -0.01, 0.015])
    b, s, d = np.array([0.05, -0.03, 0.02]), np.array([1.01, 0.99, 1.0]), 2.6e-3
    synthetic = _synthetic_reading(log, config, smooth_trajectory, R_SF=_rotation(rpy).T,
                                   K=np.diag(s), bias=b, delay=d)
    res = calibrate_log(synthetic, config, q_rough=smooth_trajectory,
                        config=CalibrationConfig(fit_drives=False))
    np.testing.assert_allclose(res.mount.rpy, rpy, atol=np.radians(0.02))
    np.testing.assert_allclose(res.bias, b, atol=0.005)
    np.testing.assert_allclose(res.scale[:2], s[:2], atol=1e-3)
    assert abs(res.delay_s - d) < 0.05e-3
    assert res.identifiable["rpy"].all() and res.identifiable["delay"].all()
    assert res.residual_rms_after.max() < 0.05 * res.residual_rms_before.max()


@pytest.fixture(scope="module")
def realistic_calibration(realistic):
    log, config, q_rough = realistic
    return calibrate_log(log, config, q_rough=q_rough)


@pytest.mark.slow
def test_realistic_log_against_its_truth(realistic, realistic_calibration, smooth_trajectory):
    log, config, _ = realistic
    res = realistic_calibration
    truth = log.meta["truth"]
    # The answer key counts the plant's one-step acceleration lag
    # (test_accelerometer_reads_the_acceleration_of_the_last_plant_step).
    delay = truth["accel_delay_s"]
    assert truth["accel_plant_lag_s"] == log.meta["plant_time_step"]
    assert abs(res.delay_s - delay) < 0.5e-3
    assert res.identifiable["delay"].all()
    # The rotation: the reading determines K R_SF on the directions the path excites (the
    # sensor x-y plane), not K (with cross-axis terms) and R_SF apart. What a perfect-model
    # world with the true sensor would give: the same fit on a reading made by eq. (16) with
    # the true K, R_SF, bias and delay. The log's own answer must be within 0.2 deg of it.
    R_SF = _rotation(truth["accel_mount"]["rpy_rad"]).T
    ideal = calibrate_log(
        _synthetic_reading(log, config, smooth_trajectory, R_SF=R_SF,
                           K=np.asarray(truth["accel_sensitivity"]),
                           bias=np.asarray(truth["accel_bias_m_s2"]), delay=delay),
        config, q_rough=smooth_trajectory, config=CalibrationConfig(fit_drives=False))
    assert np.all(np.abs(np.asarray(res.mount.rpy) - ideal.mount.rpy) < np.radians(0.2))
    assert res.identifiable["rpy"].all()
    # That reference recovers the delay to 10 µs: the delay stage is unbiased on a reading
    # the model made.
    assert abs(ideal.delay_s - delay) < 1e-5
    # K_J of J1-J3 is identified (J4-J6 not: flagged). J3 meets the 15 %; J1 is
    # within its standard error of the truth. J2 is not: the fit scales the rough deflection
    # δ̂ (a line through zero torque), so it finds the secant stiffness of J2's drawn soft
    # zone, backlash and hysteresis around zero torque, not the catalogue K_J. That secant,
    # from the true deflection regressed on δ̂ through the origin, is what it must find.
    K_ratio = res.stiffness / np.asarray(truth["stiffness_nm_rad"])
    assert res.identifiable["kappa"][:3].all() and not res.identifiable["kappa"][3:].any()
    assert abs(K_ratio[2] - 1.0) < 0.15
    assert abs(np.log(K_ratio[0])) < 3.0 * res.std["kappa"][0]
    N = np.asarray(config.nominal_drives().gear_ratio, float)
    q_link_m = log.channel("motor_position") / N
    true_deflection = q_link_m[:, 1] - log.channel("q_load")[:, 1]
    rough_deflection = q_link_m[:, 1] - realistic[2][:, 1]
    slope = true_deflection @ rough_deflection / (rough_deflection @ rough_deflection)
    K_secant = np.asarray(config.nominal_drives().joint_stiffness)[1] / slope
    assert abs(np.log(res.stiffness[1] / K_secant)) < 3.0 * res.std["kappa"][1]
    assert K_secant < 0.85 * truth["stiffness_nm_rad"][1]   # the bias is the reducer's
    # The lever arm is not excited by this slow, orientation-locked path at 5 Hz: flagged.
    assert not res.identifiable["xyz"].any()
    assert res.residual_rms_after.max() < 0.5 * res.residual_rms_before.max()


@pytest.mark.slow
def test_calibration_ignores_the_truth_in_the_log(realistic, realistic_calibration):
    """Another robot's meta["truth"] and no truth channels at all: the same calibration."""
    from drake_jointest.station.scenario import load_scenario, randomized

    log, config, q_rough = realistic
    other = randomized(load_scenario("realistic"), robot_seed=3).truth_record()
    assert other != log.meta["truth"]
    truth_channels = {"q_load", "v_load", "a_load", "q_motor", "v_motor", "tcp_pose",
                      "tcp_velocity", "tcp_acceleration"}
    assert truth_channels & set(log.channels)
    sensors_only = Log(t=log.t, meta={**log.meta, "truth": other},
                       channels={k: v for k, v in log.channels.items()
                                 if k not in truth_channels})
    a = realistic_calibration.as_json()
    b = calibrate_log(sensors_only, config, q_rough=q_rough).as_json()
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_calibrate_command_writes_and_refuses(realistic, tmp_path, capsys):
    from drake_jointest.cli import main
    from drake_jointest.config import load_config
    from drake_jointest.logs.format import save_log

    log, _, _ = realistic
    save_log(tmp_path / "log.npz", log)
    out = tmp_path / "cal"
    assert main(["calibrate", "--log", str(tmp_path / "log.npz"), "--out", str(out)]) == 0
    # The path's log leaves the lever arm at its start, and the command says what would
    # identify it.
    err = capsys.readouterr().err
    assert "not identified by this log" in err and "the lever arm (x, y, z)" in err
    assert "calibration move" in err
    record = json.loads((out / "calibration.json").read_text())
    for key in ("accel_bias_m_s2", "accel_scale", "accel_delay_s", "stiffness_nm_rad",
                "damping_nms_rad"):
        assert {"value", "std", "identifiable", "differs_from_start"} <= set(record[key])
        assert isinstance(record[key]["identifiable"], bool)
    for key in ("xyz_m", "rpy_rad"):
        assert {"value", "std", "identifiable"} <= set(record["accel_mount"][key])
    config = load_config(EstimatorConfig, filename=out / "estimator.yaml")
    assert config.idk.accel_delay_s == pytest.approx(record["accel_delay_s"]["value"])
    assert (out / "residuals.png").stat().st_size > 0
    assert "reducer_soft_zone" not in record
    # An existing output is refused without --force.
    assert main(["calibrate", "--log", str(tmp_path / "log.npz"), "--out", str(out),
                 "--quiet"]) != 0
    assert main(["calibrate", "--log", str(tmp_path / "log.npz"), "--out", str(out),
                 "--quiet", "--force", "--soft-zone"]) == 0
    soft = json.loads((out / "calibration.json").read_text())["reducer_soft_zone"]
    assert {"value", "std", "identifiable"} <= set(soft["offset_rad"])
    assert len(soft["stiff_rate_excited"]) == len(record["stiffness_nm_rad"]["value"])
    load_config(EstimatorConfig, filename=out / "estimator.yaml").validate()
    # A refused run leaves no folder behind (the first write makes it).
    for bad in (tmp_path / "missing.npz", tmp_path / "cal" / "estimator.yaml"):
        assert main(["calibrate", "--log", str(bad), "--out", str(tmp_path / "new" / "cal"),
                     "--quiet"]) == 2
        assert not (tmp_path / "new").exists()


def test_calibrated_config_takes_only_identified_and_significant_values():
    from drake_jointest.estimators.calibration import (
        CalibrationResult,
        calibrated_config,
    )
    from drake_jointest.estimators.idk import SensorMount

    start = EstimatorConfig().with_accel_mount(SensorMount(body="link_6", xyz=[0.1, 0.0, 0.05]))
    drives = start.nominal_drives()
    n = drives.num_joints
    K = np.asarray(drives.joint_stiffness) * 0.5
    yes, no = np.ones(3, bool), np.zeros(3, bool)
    flags = {"rpy": yes, "xyz": no, "bias": np.array([True, True, False]),
             "scale": yes, "delay": np.ones(1, bool), "kappa": np.arange(n) == 0,
             "lambda": np.zeros(n, bool)}
    moved = dict(flags, bias=np.array([True, False, True]))
    result = CalibrationResult(
        mount=SensorMount(body="link_6", xyz=[0.2, 0.1, 0.0], rpy=[0.01, 0.02, 0.03]),
        bias=np.array([0.1, 0.2, 0.3]), scale=np.array([1.01, 1.02, 1.03]), delay_s=3e-3,
        stiffness=K, damping=np.asarray(drives.joint_damping) * 3.0, std={},
        identifiable=flags, differs_from_start=moved, residual_rms_before=np.zeros(3),
        residual_rms_after=np.zeros(3), residual_t=np.zeros(0),
        residuals_before=np.zeros((0, 3)), residuals_after=np.zeros((0, 3)), diagnostics={})
    cfg = calibrated_config(start, result)
    assert cfg.idk.accel.rpy == [0.01, 0.02, 0.03]
    assert cfg.idk.accel.xyz == [0.1, 0.0, 0.05]                  # not identified
    assert cfg.idk.accel_bias == [0.1, 0.0, 0.0]                  # y: not significant, z: not identified
    assert cfg.idk.accel_scale == [1.01, 1.02, 1.03]
    assert cfg.idk.accel_delay_s == 3e-3
    got = cfg.nominal_drives()
    assert got.joint_stiffness[0] == K[0]
    assert got.joint_stiffness[1:] == drives.joint_stiffness[1:]
    assert got.joint_damping == drives.joint_damping
    cfg.validate()
    assert cfg.rough.soft_zone_offset_rad == []              # no soft-zone fit: linear
    # With the soft-zone fit: c only where identified, significant, positive, and on a joint
    # whose stiff rate the log sees (its K_J identified).
    soft = dc.replace(
        result, soft_offset=np.array([2e-4, 3e-4, 1e-4, -1e-4, 0.0, 0.0]),
        soft_torque=np.full(n, 50.0), stiff_rate_excited=np.ones(n, bool),
        low_torque_stiffness=K,
        identifiable=dict(flags, soft_c=np.ones(n, bool), soft_logT=np.zeros(n, bool)),
        differs_from_start=dict(moved, soft_c=np.array([True, True, False, True, True, True]),
                                soft_logT=np.zeros(n, bool)))
    cfg = calibrated_config(start, soft)
    assert cfg.rough.soft_zone_offset_rad == [2e-4, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert cfg.rough.soft_zone_torque_nm == [50.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    cfg.validate()
    nothing = dc.replace(soft, soft_offset=-soft.soft_offset)
    assert calibrated_config(start, nothing).rough.soft_zone_offset_rad == []


def test_accelerometer_reads_the_acceleration_of_the_last_plant_step(realistic):
    """The discrete plant's acceleration output at sample k+1 is the acceleration of the step
    k -> k+1, the second difference of the positions centred at k: one plant step behind the
    positions the encoders read at k+1 (what meta["truth"]["accel_plant_lag_s"] counts)."""
    log = realistic[0]
    h = log.meta["plant_time_step"]
    assert log.sample_period == pytest.approx(h)
    q, a = log.channel("q_load"), log.channel("a_load")
    second_difference = (q[2:] - 2.0 * q[1:-1] + q[:-2]) / h ** 2       # centred at 1..T-2
    lagged = a[2:] - second_difference                                   # a[k+1] vs centred k
    aligned = a[1:-1] - second_difference
    scale = np.sqrt(np.mean(a ** 2))
    assert np.sqrt(np.mean(lagged ** 2)) < 1e-6 * scale
    assert np.sqrt(np.mean(aligned ** 2)) > 0.1 * scale


# ----------------------------------------------------------------------------- ringing
def test_damped_modes_recover_two_modes_within_their_bound():
    from drake_jointest.estimators.calibration.ringing import damped_modes

    h, L = 1e-3, 700
    t = np.arange(L) * h
    rng = np.random.default_rng(11)
    modes = [(8.7, 0.05, [1.0, 0.3, -0.5]), (21.0, 0.02, [0.2, -0.6, 0.4])]
    y = sum(np.exp(-z * 2 * np.pi * f * t)[:, None] * np.cos(2 * np.pi * f * t + 0.3)[:, None]
            * np.asarray(d)[None, :] for f, z, d in modes)
    sigma = 0.05
    y = y + sigma * rng.normal(size=y.shape) + 0.2 + 0.1 * t[:, None]   # offset and trend
    found = damped_modes(y, sample_period=h, order=8)
    std = found.frequency_std_rad_s() / (2 * np.pi)
    for f, z, d in modes:
        i = int(np.argmin(np.abs(found.frequency_hz - f)))
        assert abs(found.frequency_hz[i] - f) < 5.0 * std[i]
        assert std[i] < 0.02 * f
        assert found.damping_ratio[i] == pytest.approx(z, abs=0.2 * z)
        assert found.amplitude[i] == pytest.approx(np.linalg.norm(d), rel=0.1)
    assert found.noise_std == pytest.approx(sigma, rel=0.2)


def test_locked_mode_energy_fractions_are_the_log_stiffness_derivatives():
    from drake_jointest.estimators.calibration.ringing import locked_modes

    robot = MakeRigidRobot("fanuc_m16ib20")
    q = np.array([0.1, 0.3, -0.3, 0.2, -1.27, 0.1])
    K = np.array([1.6e5, 1.4e6, 3.6e5, 2.5e4, 2.5e4, 1.0e4])
    w2, Phi, E = locked_modes(robot, q=q, stiffness=K)
    np.testing.assert_allclose(E.sum(axis=1), 1.0, atol=1e-9)
    eps = 1e-6
    for j in range(K.size):
        Kp = K.copy()
        Kp[j] *= np.exp(eps)
        fd = (np.log(locked_modes(robot, q=q, stiffness=Kp)[0]) - np.log(w2)) / eps
        np.testing.assert_allclose(fd, E[:, j], atol=1e-4)


def test_rest_windows_follow_the_motions():
    from drake_jointest.estimators.calibration.ringing import rest_windows

    h = 1e-3
    q = np.zeros((3000, 2))
    ramp = 0.5 * (1 - np.cos(np.pi * np.arange(200) / 200))       # a 0.2 s move of 1 rad
    q[500:700, 0] = ramp
    q[700:, 0] = 1.0
    q[1500:1700, 1] = ramp
    q[1700:, 1] = 1.0
    windows = rest_windows(motor_position=q * 100.0, gear_ratio=np.array([100.0, 100.0]),
                           sample_period=h)
    assert len(windows) == 2          # the static start rings after no motion: no window
    (a0, b0), (a1, b1) = windows
    assert 695 <= a0 <= 705 and 1495 <= b0 <= 1505
    assert 1695 <= a1 <= 1705 and b1 == 3000


@pytest.mark.slow
def test_ringing_at_the_stops_on_the_realistic_log(realistic, realistic_calibration):
    """The second K_J estimate against the truth: J2, loaded by gravity, rings at the stiff
    rate (the truth within its standard error and 15 %); J1, a vertical axis carrying no static torque,
    rings inside the reducer's soft zone (K_0 = r K_J): closer to r K_J than to K_J, so the
    two estimates disagree and the fit's value is kept. The decay counts every loss: D_J from
    it lies above the truth."""
    log = realistic[0]
    truth = log.meta["truth"]
    ring = realistic_calibration.diagnostics["ringing"]
    K_true = np.asarray(truth["stiffness_nm_rad"])
    K = np.asarray(ring["stiffness_nm_rad"])
    rel_std = np.asarray(ring["stiffness_std"]) / K
    joints = {m["main_joint"] for m in ring["modes"]}
    assert {0, 1} <= joints
    assert abs(np.log(K[1] / K_true[1])) < 2.0 * rel_std[1]
    assert abs(K[1] / K_true[1] - 1.0) < 0.15          # the target, met by this one
    r = truth["softening_ratio"][0]
    assert abs(K[0] / K_true[0] - r) < abs(K[0] / K_true[0] - 1.0)
    # Both identify J1 and J2 and disagree (the fit's is the secant): the fit's is kept.
    assert ring["identifiable"][0] and ring["identifiable"][1]
    assert ring["stiffness_source"][:2] == ["fit (ringing disagrees)"] * 2
    fit = np.asarray(ring["stiffness_fit_nm_rad"])
    np.testing.assert_allclose(realistic_calibration.stiffness[0], fit[0])
    D = np.asarray(ring["damping_nms_rad"])
    assert np.all(D[:2] > np.asarray(truth["damping_nms_rad"])[:2])


# ----------------------------------------------------------------------------- soft zone
def _soft_zone_world(log, config, smooth_trajectory, *, stiffness, offset, transition_torque):
    """A log whose reducers follow δ(τ) = τ/K_J + c tanh(τ/T_t) exactly: the rough estimate
    is ``smooth_trajectory`` with a smooth nominal deflection δ̂ (the real log's, low-passed),
    the motor angle N (q̂ + δ̂), and the true link q̂ + δ̂ − δ(K̂_J δ̂); the reading is eq. (16)
    along it (mount turned, a bias, a delay)."""
    from drake_jointest.estimators.rough import reducer_deflection

    rate = 1.0 / log.sample_period
    drives = config.nominal_drives()
    N, K0 = (np.asarray(x, float) for x in (drives.gear_ratio, drives.joint_stiffness))
    rough_deflection = zero_phase_lowpass(log.channel("motor_position") / N - smooth_trajectory,
                                          cutoff_hz=30.0, sample_rate_hz=rate)
    q_true = smooth_trajectory + rough_deflection - reducer_deflection(
        K0 * rough_deflection, stiffness=stiffness, offset=offset,
        transition_torque=transition_torque)
    world = _synthetic_reading(log, config, q_true, R_SF=_rotation([0.01, -0.01, 0.02]).T,
                               K=np.eye(3), bias=np.array([0.02, 0.0, 0.01]), delay=2e-3)
    channels = dict(world.channels)
    channels["motor_position"] = N * (smooth_trajectory + rough_deflection)
    return Log(t=world.t, channels=channels, meta=world.meta)


@pytest.mark.slow
def test_soft_zone_fit_recovers_a_known_reducer(realistic, smooth_trajectory):
    """K_J (the stiff rate) and c of a reading made by the soft-zone model with T_t at the
    fit's prior median (held by default): recovered within 3 reported standard errors; J2,
    whose torques stay within 3 T_t, has its K_J flagged (its fraction beyond is reported)."""
    log, config, _ = realistic
    K0 = np.asarray(config.nominal_drives().joint_stiffness, float)
    settings = CalibrationConfig(fit_soft_zone=True)
    K = K0 * [1.0, 0.8, 1.1, 1.0, 1.0, 1.0]
    c = np.array([2e-4, 1.4e-4, 2.5e-4, 0.0, 0.0, 0.0])
    world = _soft_zone_world(log, config, smooth_trajectory, stiffness=K, offset=c,
                             transition_torque=K0 * settings.soft_transition_rad)
    res = calibrate_log(world, config, q_rough=smooth_trajectory, config=settings)
    err = np.log(res.stiffness / K)
    assert np.all(np.abs(err[:3]) < 3.0 * res.std["kappa"][:3])
    assert np.all(np.abs(res.soft_offset[:3] - c[:3]) < 3.0 * res.std["soft_c"][:3])
    assert res.identifiable["soft_c"][:3].all()
    assert res.identifiable["kappa"][[0, 2]].all() and res.stiff_rate_excited[[0, 2]].all()
    beyond = res.diagnostics["soft_zone_torque_fraction_beyond"]
    assert not res.stiff_rate_excited[1] and beyond[1] < settings.soft_min_fraction
    assert not res.identifiable["kappa"][1]
    # The linear fit on the same reading finds a secant, off the stiff rate by many of its
    # own standard errors on J3 (torques through the soft zone on 97 % of its samples).
    linear = calibrate_log(world, config, q_rough=smooth_trajectory,
                           config=CalibrationConfig(use_ringing=False))
    assert abs(np.log(linear.stiffness[2] / K[2])) > 3.0 * linear.std["kappa"][2]
    record = res.as_json()["reducer_soft_zone"]
    assert record["offset_rad"]["value"] == pytest.approx(res.soft_offset.tolist())
    assert record["stiff_rate_excited"] == res.stiff_rate_excited.tolist()
    assert "reducer_soft_zone" not in linear.as_json()


@pytest.mark.slow
def test_soft_zone_fit_on_the_realistic_log_brackets_the_truth(realistic):
    """On the realistic log the soft-zone fit's K_J of J1-J3 is within 2 of its standard
    errors of the truth (the linear fit's J2 secant is 4 away); its torques leave the soft
    zone too rarely on J2 for the stiff rate to be seen (flagged), and J3's K_J is not
    identified: this log does not separate J3's stiff rate from its soft zone."""
    log, config, q_rough = realistic
    res = calibrate_log(log, config, q_rough=q_rough, config=CalibrationConfig(fit_soft_zone=True))
    truth = np.asarray(log.meta["truth"]["stiffness_nm_rad"])
    err = np.log(res.stiffness / truth)
    assert np.all(np.abs(err[:3]) < 2.0 * res.std["kappa"][:3])
    assert res.identifiable["kappa"][0] and not res.identifiable["kappa"][1:3].any()
    assert not res.stiff_rate_excited[1]


@pytest.mark.slow
def test_calibration_move_identifies_the_lever_arm():
    """The path log cannot see the lever arm (flagged above); the same robot's log with the
    calibration move appended (the wrist turns at up to 5.9 rad/s) identifies it to the issue's
    3 mm, the delay to 0.5 ms and the rotation to 0.2 deg of what the true sensor's
    sensitivity and mount make together (truth_errors)."""
    from drake_jointest.experiments.calibration import calibrate_from_log
    from drake_jointest.experiments.calibration_move import truth_errors
    from drake_jointest.station.scenario import load_scenario
    from drake_jointest.station.sim_cell import simulate

    log = simulate(load_scenario("realistic").with_calibration_move())
    cal = calibrate_from_log(log, EstimatorConfig())
    e = truth_errors(cal.result, log.meta["truth"])
    assert all(e["xyz_identifiable"]) and np.abs(e["xyz_error_mm"]).max() < 3.0
    assert abs(e["delay_error_ms"]) < 0.5
    assert all(e["rpy_identifiable"])
    assert np.abs(e["rpy_error_vs_sensitivity_deg"]).max() < 0.2
    # The calibrated config takes the lever arm (identified and moved from the start).
    assert cal.config.idk.accel.xyz == pytest.approx(list(cal.result.mount.xyz))


def test_polar_rotation_is_the_mount_for_a_pure_scale_and_turns_with_skew_cross_axis():
    from drake_jointest.experiments.calibration_move import polar_rotation

    R = _rotation([0.3, -0.2, 0.1])
    np.testing.assert_allclose(polar_rotation(np.diag([1.01, 0.99, 1.0]) @ R), R, atol=1e-15)
    # An antisymmetric cross-axis part is a rotation: K R = (I + [e]x) R ~ exp([e]x) R.
    e = np.array([0.004, -0.002, 0.003])
    skew = np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])
    turned = polar_rotation((np.eye(3) + skew) @ R)
    angle = np.arccos((np.trace(turned @ R.T) - 1.0) / 2.0)
    assert angle == pytest.approx(np.linalg.norm(e), rel=1e-4)
    # ... about e: the rotation's axis.
    W = turned @ R.T - (turned @ R.T).T
    np.testing.assert_allclose(np.array([W[2, 1], W[0, 2], W[1, 0]]) / 2.0, e, rtol=1e-4)


def test_unidentified_names_each_block_and_element_the_log_left_at_its_start():
    from types import SimpleNamespace

    from drake_jointest.experiments.calibration import unidentified

    flags = {"rpy": [True] * 3, "xyz": [False, True, False], "bias": [True] * 3,
             "scale": [True, True, False], "delay": [False], "kappa": [True, True, False],
             "lambda": [True] * 3, "soft_c": [False] * 3, "soft_logT": [False] * 3}
    assert unidentified(SimpleNamespace(identifiable=flags)) == [
        "the lever arm (x, z)", "the scale (z)", "the delay", "K_J of J3"]
    everything = {k: [True] * len(v) for k, v in flags.items()}
    assert unidentified(SimpleNamespace(identifiable=everything)) == []
