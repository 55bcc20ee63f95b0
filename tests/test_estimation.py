"""The estimators of Chen & Tomizuka (2014) §V on the simulated square path (Table I, Fig. 5-6).

The relations the paper reports, checked on our simulation of the robot (issue numbers in the
tracker: 3, 4, 7). Joint-space comparisons are made on the joints whose elastic deflection the
motor side misses by more than the rough estimate's own noise floor (J1-J4 here: the wrist
joints J5, J6 carry almost no load with the tool hanging down, so N⁻¹q_m is already within
~10 µrad there; see the closing note of issue 7).
"""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.estimators.load_side import (
    SENSOR_PORTS,
    AddLoadSideEstimator,
    EstimatorConfig,
)
from drake_jointest.experiments.metrics import commanded_motion, joint_rms, stop_window
from drake_jointest.logs.playback import AddLogPlayback
from drake_jointest.station.estimation_diagram import (
    configure_for_log,
    estimate_from_log,
)

LOADED_JOINTS = [0, 1, 2, 3]


def test_estimates_are_finite_and_on_the_log_time_grid(square_path_log, square_path_estimates):
    est = square_path_estimates.estimates
    assert np.array_equal(est.t, square_path_log.t)
    for name in est:
        e = est[name]
        for x in (e.q, e.v, e.a):
            assert x.shape == square_path_log.channel("q_load").shape
            assert np.isfinite(x).all(), name


def test_table_one_relations(square_path_report):
    """Issue 7: KKF-Offline <= 0.5x Motor and KKF-Online <= 0.7x Motor on TCP position,
    velocity and acceleration when coming to a stop; KKF-Offline better than InvKine in
    velocity and acceleration; every -Unc KKF better than Motor in position and velocity."""
    tcp = square_path_report["tcp_rms"]
    motor = tcp["Motor"]
    for q in ("pos_mm", "vel_mm_s", "acc_mm_s2"):
        assert tcp["KKF-Offline"][q] <= 0.5 * motor[q], q
        assert tcp["KKF-Online"][q] <= 0.7 * motor[q], q
    for q in ("vel_mm_s", "acc_mm_s2"):
        assert tcp["KKF-Offline"][q] < tcp["InvKine"][q], q
    for name in ("KKF-Offline-Unc", "KKF-Online-Unc"):
        for q in ("pos_mm", "vel_mm_s"):
            assert tcp[name][q] < motor[q], (name, q)


def test_invkine_removes_the_gravity_offset_of_motor(square_path_log, square_path_estimates):
    """Issue 3 / Fig. 5: on the gravity-loaded joints (J2, J3 here; J5 carries no gravity
    load with the tool hanging down) InvKine's position error is below Motor's offset. The
    offset is compared where it is all of Motor's error, while the robot rests: with the
    identified (stiff) J2/J3 drives the sag is a few 1e-4 rad, less than InvKine's error
    while moving, so an RMS over the whole run would compare that error instead."""
    est = square_path_estimates.estimates
    truth = square_path_log.channel("q_load")
    rest = ~commanded_motion(square_path_log)
    motor = joint_rms(est["Motor"].q, truth, rest)
    invkine = joint_rms(est["InvKine"].q, truth, rest)
    for j in (1, 2):
        assert invkine[j] < 0.5 * motor[j], j


def test_kkf_offline_beats_invkine_and_motor_in_joint_space(square_path_log, square_path_estimates,
                                                          square_path_report):
    """Issue 4 / Fig. 5-6: KKF-Offline's position, velocity and acceleration errors are below
    the paper's InvKine's (the stage outputs with §V-B's prefilter on every raw signal, the run
    of KKF-Online-Paper) and Motor's on the joints whose deflection matters. (The default
    InvKine no longer lags N⁻¹q_m; on this twin of the estimator its J3 error is below
    KKF-Offline's: docs/online_filter.md.)"""
    joint = square_path_report["joint_rms"]
    paper = square_path_estimates.online["-Paper"].outputs
    invkine = {key: joint_rms(paper[est], square_path_log.channel(truth))
               for key, est, truth in (("pos_rad", "q_rough", "q_load"),
                                       ("vel_rad_s", "v_rough", "v_load"),
                                       ("acc_rad_s2", "a_estimate", "a_load"))}
    for key in ("pos_rad", "vel_rad_s", "acc_rad_s2"):
        for j in LOADED_JOINTS:
            off = joint["KKF-Offline"][key][j]
            assert off < invkine[key][j], (key, j)
            assert off < joint["Motor"][key][j], (key, j)


def test_outputs_are_aligned_with_the_samples(square_path_log):
    """Each output is shifted back by its latency: the rough estimate fits the truth best
    with no further shift (a one-sample misalignment would show as a larger error)."""
    run = estimate_from_log(square_path_log, EstimatorConfig(), prefilter=False)
    truth = square_path_log.channel("q_load")
    est = run.outputs["q_rough"]
    moving = slice(600, None)

    def rms(shift):
        if shift >= 0:
            e = est[shift:] - truth[:truth.shape[0] - shift]
        else:
            e = est[:shift] - truth[-shift:]
        return np.sqrt(np.mean(e[moving] ** 2))

    assert rms(0) < rms(1) and rms(0) < rms(-1)


def test_the_named_port_estimator_equals_the_replay_core(square_path_log):
    """estimate_from_log replays into the fused core (the playback's stacked port, no
    named-port split); LoadSideEstimator wired port by port gives the same estimates to the
    bit, and each named port reads its slice of ``estimates``."""
    log = square_path_log.window(square_path_log.t[0], square_path_log.t[0] + 0.6)
    config, _ = configure_for_log(EstimatorConfig(), log)
    replay = estimate_from_log(log, config)
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=log, channels=list(SENSOR_PORTS), period=1e-3)
    estimator = AddLoadSideEstimator(
        builder, config=config, time_step=1e-3,
        sensor_ports={name: playback.GetOutputPort(name) for name in SENSOR_PORTS})
    sink = LogVectorOutput(estimator.GetOutputPort("estimates"), builder, publish_period=1e-3)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    estimator.warm_start(simulator.get_mutable_context())
    T = log.num_samples
    simulator.AdvanceTo(estimator.run_time(T))
    named = estimator.outputs_for_samples(sink.FindLog(simulator.get_context()),
                                          num_samples=T)
    for name, value in replay.outputs.items():
        np.testing.assert_array_equal(named[name], value, err_msg=name)
    context = estimator.GetMyContextFromRoot(simulator.get_context())
    estimates = estimator.GetOutputPort("estimates").Eval(context)
    assert set(estimator.ports) == set(estimator.output_slices)
    for name, port in estimator.ports.items():
        np.testing.assert_array_equal(port.Eval(context),
                                      estimates[estimator.output_slices[name]], err_msg=name)


def test_stop_window_starts_with_the_last_motion(square_path_log):
    t0, t1 = stop_window(square_path_log)
    assert t1 == pytest.approx(square_path_log.t[-1])
    v = np.linalg.norm(square_path_log.channel("v_desired"), axis=1)
    k0 = np.searchsorted(square_path_log.t, t0)
    assert v[k0 - 1] < 1e-6 and v[k0 + 5] > 1e-6
    assert not np.any(v[k0 + 5:][np.flatnonzero(v[k0 + 5:] < 1e-6)[0]:] > 1e-6)


# ------------------------------------------------------------------ the realistic robot
QUANTITIES = ("pos_mm", "vel_mm_s", "acc_mm_s2")


def test_table_one_on_the_realistic_robot(realistic_report):
    """The estimators built from the nominal model only, on a robot that differs from it: both
    KKFs below Motor in TCP position and velocity, KKF-Offline also in acceleration, and
    KKF-Offline below InvKine in velocity and acceleration (the paper's pattern)."""
    tcp = realistic_report[2]["tcp_rms"]
    motor = tcp["Motor"]
    for q in QUANTITIES:
        assert tcp["KKF-Offline"][q] < motor[q], q
    for q in ("pos_mm", "vel_mm_s"):
        assert tcp["KKF-Online"][q] < motor[q], q
    for q in ("vel_mm_s", "acc_mm_s2"):
        assert tcp["KKF-Offline"][q] < tcp["InvKine"][q], q


@pytest.mark.xfail(strict=True, reason="finding: KKF-Online's acceleration is the IDK's, which "
                   "the torque signal's noise (1-2 % of rated, differentiated in eq. 3) "
                   "dominates on the realistic robot: 1.14 ± 0.10 x Motor over 6 drawn robots")
def test_kkf_online_acceleration_below_motor_on_the_realistic_robot(realistic_report):
    tcp = realistic_report[2]["tcp_rms"]
    assert tcp["KKF-Online"]["acc_mm_s2"] < tcp["Motor"]["acc_mm_s2"]


def test_every_joint_kkf_offline_beats_motor_on_the_realistic_robot(realistic_report):
    """All six joints (the realistic robot's errors load the wrist too): KKF-Offline's whole-run
    position and velocity errors are below Motor's on every joint."""
    joint = realistic_report[2]["joint_rms"]
    for what in ("pos_rad", "vel_rad_s"):
        offline, motor = np.array(joint["KKF-Offline"][what]), np.array(joint["Motor"][what])
        assert offline.shape == (6,)
        assert (offline < motor).all(), (what, offline, motor)


#: Issue #15's targets for KKF-Online against Motor, whole run, every joint.
POSITION_MARGIN_RAD, VELOCITY_MARGIN_RAD_S = 5e-6, 1e-3


def _online_minus_motor(report, what, method="KKF-Online"):
    joint = report["joint_rms"]
    online, motor = np.array(joint[method][what]), np.array(joint["Motor"][what])
    assert online.shape == (6,)
    return online - motor


def test_every_joint_kkf_online_no_worse_than_motor_on_the_ideal_robot(square_path_report):
    """The online prefilter delays only the deflection estimate (online_prefilter.mode
    deflection): whole-run position within +5 µrad and velocity within +1 mrad/s of Motor's on
    every joint, where the paper's literal prefilter trails the motor side by ~2.2 ms."""
    d_pos = _online_minus_motor(square_path_report, "pos_rad")
    d_vel = _online_minus_motor(square_path_report, "vel_rad_s")
    assert (d_pos <= POSITION_MARGIN_RAD).all(), d_pos
    assert (d_vel <= VELOCITY_MARGIN_RAD_S).all(), d_vel
    # The lag the default removes: KKF-Online-Paper is far outside the margin on the wrist.
    paper = _online_minus_motor(square_path_report, "pos_rad", "KKF-Online-Paper")
    assert (paper[4:] > 20 * POSITION_MARGIN_RAD).all(), paper


def test_every_joint_kkf_online_position_within_motor_on_the_realistic_robot(realistic_report):
    d_pos = _online_minus_motor(realistic_report[2], "pos_rad")
    assert (d_pos <= POSITION_MARGIN_RAD).all(), d_pos


def test_every_joint_kkf_online_velocity_within_motor_on_the_realistic_robot(realistic_report):
    """The torque noise that δ̂ of eq. (3) carries reaches the wrist's KKF input through the
    IDK's null space; the wrist joints (low accelerometer leverage) take the motor-side
    prior instead (online_prefilter.motor_side_prior_leverage, docs/online_filter.md)."""
    d_vel = _online_minus_motor(realistic_report[2], "vel_rad_s")
    assert (d_vel <= VELOCITY_MARGIN_RAD_S).all(), d_vel


def test_the_realistic_motor_row_is_the_papers_within_a_factor_of_two(realistic_report):
    """The simulated robot sags and rings like the paper's real one: Motor's TCP errors when
    coming to a stop within a factor of 2 of Table I's Motor row."""
    motor = realistic_report[2]["tcp_rms"]["Motor"]
    for q, paper in zip(QUANTITIES, (0.737, 56.348, 4034.607)):
        assert 0.5 * paper <= motor[q] <= 2.0 * paper, (q, motor[q], paper)
