"""The square-path trajectory: checked by independent forward kinematics and differences."""

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.control.source import AddJointTrajectorySource
from drake_jointest.control.trajectory import (
    CALIBRATION_POSTURES_DEG,
    MIN_JERK_PEAK_SPEED,
    CalibrationMoveConfig,
    MakeSquarePathTrajectory,
    SquarePathConfig,
    min_jerk,
)
from drake_jointest.validation import ConfigError

H = 1e-3
# Short dwell and hold: the geometry and the rates are those of the default run.
CONFIG = SquarePathConfig(static_time=0.1, corner_dwell=0.05, final_hold=0.1)


@pytest.fixture(scope="module")
def trajectory(robot):
    return MakeSquarePathTrajectory(CONFIG, robot=robot, time_step=H)


def forward_kinematics(robot, q):
    """X_WT of the tcp frame for each row of q, from a fresh plant context."""
    plant = robot.plant
    context = plant.CreateDefaultContext()
    frame = plant.GetFrameByName("tcp")
    poses = []
    for q_k in q:
        plant.SetPositions(context, q_k)
        poses.append(plant.CalcRelativeTransform(context, plant.world_frame(), frame))
    return poses


def test_min_jerk_derivatives_match_differences():
    tau = np.linspace(0.0, 1.0, 20001)
    s, ds, dds = min_jerk(tau)
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(np.gradient(s, tau)[1:-1], ds[1:-1], atol=1e-6)
    np.testing.assert_allclose(np.gradient(ds, tau)[1:-1], dds[1:-1], atol=1e-5)
    assert ds.max() == pytest.approx(MIN_JERK_PEAK_SPEED, rel=1e-8)


def test_fk_of_ik_traces_the_square_with_fixed_orientation(robot, trajectory):
    poses = forward_kinematics(robot, trajectory.q)
    p = np.array([X.translation() for X in poses])
    c = np.asarray(CONFIG.center)
    half = 0.5 * CONFIG.side
    # Every sample lies in the plane x = x_c, on the perimeter of the 10 cm square.
    assert np.max(np.abs(p[:, 0] - c[0])) < 1e-6
    dy, dz = p[:, 1] - c[1], p[:, 2] - c[2]
    assert np.max(np.maximum(np.abs(dy), np.abs(dz))) < half + 1e-6
    on_edge = np.minimum(np.abs(np.abs(dy) - half), np.abs(np.abs(dz) - half))
    assert np.max(on_edge) < 1e-6
    # All four corners are visited and the path ends where it started.
    for sy in (-1, 1):
        for sz in (-1, 1):
            d = np.hypot(dy - sy * half, dz - sz * half)
            assert d.min() < 1e-6
    np.testing.assert_allclose(p[-1], p[0], atol=1e-6)
    # FK agrees with the planned TCP path sample by sample.
    assert np.max(np.abs(p - trajectory.p_WT)) < 1e-6
    R_WD = RollPitchYaw(np.deg2rad(CONFIG.tool_rpy_deg)).ToRotationMatrix()
    angles = [R_WD.InvertAndCompose(X.rotation()).ToAngleAxis().angle() for X in poses]
    assert max(angles) < 1e-6
    # The tool points down: link_6 +x along -z of the world.
    np.testing.assert_allclose(poses[0].rotation().matrix()[:, 0], [0, 0, -1], atol=1e-9)


def test_tcp_speed_reaches_but_does_not_exceed_the_limit(robot, trajectory):
    p = np.array([X.translation() for X in forward_kinematics(robot, trajectory.q)])
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / H   # independent of v and J
    assert speed.max() <= CONFIG.max_speed * 1.001
    assert speed.max() >= CONFIG.max_speed * 0.99
    # At rest at both ends (static period and final hold).
    assert speed[: int(CONFIG.static_time / H) - 1].max() == 0.0
    assert speed[-int(CONFIG.final_hold / H) + 1:].max() < 1e-9


def test_joint_rates_match_finite_differences(trajectory):
    q, v, a = trajectory.q, trajectory.v, trajectory.a
    v_fd = np.gradient(q, H, axis=0)
    a_fd = np.gradient(v, H, axis=0)
    # The quintic's jerk jumps where a side starts and ends; leave those samples out.
    smooth = np.ones(len(q), bool)
    t = trajectory.t
    T = CONFIG.side_duration
    for i in range(4):
        t0 = CONFIG.static_time + i * (T + CONFIG.corner_dwell)
        for edge in (t0, t0 + T):
            smooth &= np.abs(t - edge) > 2.5 * H
    # Central differences are O(h²): ~1e-4 of the peak rates here.
    assert np.max(np.abs(v_fd - v)[smooth]) < 1e-3 * np.abs(v).max()
    assert np.max(np.abs(a_fd - a)[smooth]) < 1e-3 * np.abs(a).max()
    # Integrating q̈ (trapezoid) reproduces q̇ over the whole run, edges included.
    v_int = np.concatenate([[v[0]], v[0] + np.cumsum(0.5 * (a[1:] + a[:-1]) * H, axis=0)])
    assert np.max(np.abs(v_int - v)) < 1e-3 * np.abs(v).max()


def test_joint_limits_and_which_joints_move(robot, trajectory):
    lower = np.array([j.position_lower_limits()[0] for j in robot.joints])
    upper = np.array([j.position_upper_limits()[0] for j in robot.joints])
    assert np.all(trajectory.q >= lower) and np.all(trajectory.q <= upper)
    motion = trajectory.q.max(axis=0) - trajectory.q.min(axis=0)
    # As in the paper: every joint but J4 moves; J1's rotation is undone by J6.
    assert motion[3] < 1e-9 and np.max(np.abs(trajectory.q[:, 3])) < 1e-9
    assert np.all(np.delete(motion, 3) > 1e-2)
    np.testing.assert_allclose(trajectory.q[:, 0] + trajectory.q[:, 5], 0.0, atol=1e-9)


def test_path_outside_joint_limits_names_the_joint(robot):
    # The IK keeps J6 on the seed's turn: 11 rad lands on q6 = 4π − q1 ≈ 12.6 rad, beyond
    # its 7.854 rad limit.
    config = dc.replace(CONFIG, seed_q=[0.0, 0.0, 0.0, 0.0, -1.57, 11.0])
    with pytest.raises(ConfigError, match=r"trajectory\.center.*joint_6 reaches 12\.\d+ rad"):
        MakeSquarePathTrajectory(config, robot=robot, time_step=H)


def test_unreachable_square_is_refused(robot):
    config = dc.replace(CONFIG, center=[3.0, 0.0, 0.9])
    with pytest.raises(ConfigError, match=r"trajectory\.center = \[3\.0, 0\.0, 0\.9\]"):
        MakeSquarePathTrajectory(config, robot=robot, time_step=H)


@pytest.mark.parametrize("field, value", [("side", 0.0), ("max_speed", -1.0),
                                          ("static_time", -0.1), ("center", [1.0, 0.0])])
def test_bad_path_values_are_refused(robot, field, value):
    config = dc.replace(CONFIG, **{field: value})
    with pytest.raises(ConfigError, match=rf"trajectory\.{field}"):
        MakeSquarePathTrajectory(config, robot=robot, time_step=H)


def test_source_plays_sample_k_at_tick_k(trajectory):
    builder = DiagramBuilder()
    source = AddJointTrajectorySource(builder, trajectory=trajectory)
    logs = {name: LogVectorOutput(source.GetOutputPort(name), builder, H)
            for name in ("q_desired", "v_desired", "a_desired")}
    diagram = builder.Build()
    simulator = Simulator(diagram)
    end = trajectory.duration + 0.05   # past the end it holds the last sample
    simulator.AdvanceTo(end)
    context = simulator.get_context()
    for name, table in (("q_desired", trajectory.q), ("v_desired", trajectory.v),
                        ("a_desired", trajectory.a)):
        log = logs[name].FindLog(context)
        k = np.rint(log.sample_times() / H).astype(int)
        np.testing.assert_array_equal(log.data().T, table[np.minimum(k, len(table) - 1)])


# A short calibration move: two postures (out and back), the default wrist turns, as fast
# as J6's 9.08 rad/s allows (90° in 0.35 s peaks at 8.4 rad/s).
MOVE = CalibrationMoveConfig(offsets_deg=[[10.0, 10.0, -10.0, 60.0, 30.0, 90.0], [0.0] * 6],
                             move_time=0.35, hold_time=0.05)


@pytest.fixture(scope="module")
def moved(robot):
    return MakeSquarePathTrajectory(dc.replace(CONFIG, calibration_move=MOVE), robot=robot,
                                    time_step=H)


def test_calibration_move_follows_the_path_and_returns_to_rest(trajectory, moved):
    T = len(trajectory.t)
    np.testing.assert_array_equal(moved.q[:T], trajectory.q)   # the path is unchanged
    assert moved.duration == pytest.approx(CONFIG.duration + MOVE.duration)
    assert dc.replace(CONFIG, calibration_move=MOVE).duration == pytest.approx(
        CONFIG.path_duration + 2 * (0.35 + 0.05))
    np.testing.assert_allclose(np.diff(moved.t), H, rtol=1e-9)
    # The first posture is reached and held, the last is the path's own, at rest.
    first = trajectory.q[-1] + np.radians(MOVE.offsets_deg[0])
    k = T + round(MOVE.move_time / H) - 1
    np.testing.assert_allclose(moved.q[k:k + round(MOVE.hold_time / H)], np.tile(first, (
        round(MOVE.hold_time / H), 1)), atol=1e-12)
    np.testing.assert_allclose(moved.q[-1], trajectory.q[-1], atol=1e-12)
    np.testing.assert_array_equal(moved.v[-1], 0.0)


def test_calibration_move_rates_and_tool_path_match_differences(robot, trajectory, moved):
    """q̇, q̈ by differences of q, and the tool's p, v, a by independent forward kinematics
    (Drake) and differences: the move's tool path is what its joints do."""
    T = len(trajectory.t)
    q, v, a = moved.q[T - 1:], moved.v[T - 1:], moved.a[T - 1:]
    # Away from where each quintic starts and ends (the jerk jumps there).
    tau = (np.arange(len(q)) * H) % (MOVE.move_time + MOVE.hold_time)
    smooth = (np.abs(tau) > 2.5 * H) & (np.abs(tau - MOVE.move_time) > 2.5 * H)
    smooth[[0, -1]] = False
    for x, dx in ((q, v), (v, a)):
        fd = np.gradient(x, H, axis=0)
        assert np.max(np.abs(fd - dx)[smooth]) < 1e-3 * np.abs(dx).max()
    p = np.array([X.translation() for X in forward_kinematics(robot, q)])
    np.testing.assert_allclose(moved.p_WT[T - 1:], p, atol=1e-12)
    for x, dx in ((moved.p_WT[T - 1:], moved.v_WT[T - 1:]),
                  (moved.v_WT[T - 1:], moved.a_WT[T - 1:])):
        fd = np.gradient(x, H, axis=0)
        assert np.max(np.abs(fd - dx)[smooth]) < 2e-3 * np.abs(dx).max()
    # The move turns the tool (the path does not): its orientation changes by tens of degrees.
    R0 = forward_kinematics(robot, q[:1])[0].rotation()
    R1 = forward_kinematics(robot, q[round(MOVE.move_time / H):][:1])[0].rotation()
    assert np.degrees(np.arccos((np.trace(R0.inverse().multiply(R1).matrix()) - 1) / 2)) > 30


def test_calibration_move_is_checked(robot):
    short = CalibrationMoveConfig(offsets_deg=[[0.0] * 5])
    with pytest.raises(ConfigError, match=r"trajectory\.calibration_move\.offsets_deg\[0\]"):
        MakeSquarePathTrajectory(dc.replace(CONFIG, calibration_move=short), robot=robot,
                                 time_step=H)
    with pytest.raises(ConfigError, match=r"trajectory\.calibration_move\.move_time"):
        dc.replace(CONFIG, calibration_move=dc.replace(MOVE, move_time=0.0)).validate()
    # J6 beyond its limit (7.854 rad) at the posture: the move's field and the joint named.
    far = CalibrationMoveConfig(offsets_deg=[[0.0] * 5 + [500.0]], move_time=0.2)
    with pytest.raises(ConfigError, match=r"trajectory\.calibration_move: joint_6 reaches"):
        MakeSquarePathTrajectory(dc.replace(CONFIG, calibration_move=far), robot=robot,
                                 time_step=H)


def test_default_calibration_move_is_within_the_arms_limits(robot):
    config = dc.replace(SquarePathConfig(), calibration_move=CalibrationMoveConfig.default())
    traj = MakeSquarePathTrajectory(config, robot=robot, time_step=H)   # limits checked
    assert traj.duration == pytest.approx(SquarePathConfig().duration
                                          + len(CALIBRATION_POSTURES_DEG) * 1.6)
    # Within the model's velocity limits too (checked by the maker; here against Drake's).
    limits = np.array([j.velocity_upper_limits()[0] for j in robot.joints])
    assert np.all(np.abs(traj.v) <= limits)


def test_a_move_too_fast_for_a_joint_is_refused_naming_it(robot):
    # J6 through 180° in 0.3 s peaks at 1.875 π / 0.3 = 19.6 rad/s, over its 9.08 rad/s.
    fast = CalibrationMoveConfig(offsets_deg=[[0.0] * 5 + [180.0]], move_time=0.3)
    with pytest.raises(ConfigError, match=r"trajectory\.calibration_move: joint_6 reaches "
                                          r"\d+\.\d+ rad/s .* beyond its limit"):
        MakeSquarePathTrajectory(dc.replace(CONFIG, calibration_move=fast), robot=robot,
                                 time_step=H)


def test_calibration_move_needs_a_path_at_rest_and_may_skip_the_holds(robot, trajectory):
    from drake_jointest.control.ik import ToolKinematics
    from drake_jointest.control.trajectory import append_joint_moves

    kin = ToolKinematics(robot)
    moving = dc.replace(trajectory, v=trajectory.v.copy())
    moving.v[-1, 2] = 1e-3
    with pytest.raises(ConfigError, match="must end at rest"):
        append_joint_moves(moving, MOVE, kin=kin)
    no_hold = append_joint_moves(trajectory, dc.replace(MOVE, hold_time=0.0), kin=kin)
    T = len(trajectory.t)
    assert len(no_hold.t) - T == round(2 * MOVE.move_time / H)
    # Straight from the first posture into the second: the first is passed at rest.
    k = T + round(MOVE.move_time / H) - 1
    np.testing.assert_allclose(no_hold.q[k], trajectory.q[-1] + np.radians(
        MOVE.offsets_deg[0]), atol=1e-12)
    np.testing.assert_allclose(no_hold.v[k], 0.0, atol=1e-12)
    np.testing.assert_allclose(no_hold.q[-1], trajectory.q[-1], atol=1e-12)
