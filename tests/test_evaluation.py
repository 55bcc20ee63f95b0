"""Evaluation metrics against analytic kinematics, Drake directly and finite differences."""

import numpy as np
import pytest

from drake_jointest.experiments.methods import METHODS
from drake_jointest.experiments.metrics import (
    JointEstimate,
    MethodEstimates,
    TcpKinematics,
    evaluate_methods,
    joint_rms,
    tcp_errors,
    tcp_kinematics,
    tcp_truth_from_log,
    window_mask,
)
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import DataError

L1, L2 = 0.5, 0.4  # planar_2link link lengths (tcp at the flange)


def smooth_trajectory(n, t):
    """q_i(t) = A_i sin(w_i t + phi_i) with exact derivatives."""
    rng = np.random.default_rng(11)
    amplitude = rng.uniform(0.3, 1.0, n)
    omega = rng.uniform(1.0, 4.0, n)
    phase = rng.uniform(0.0, np.pi, n)
    arg = np.outer(t, omega) + phase
    return (amplitude * np.sin(arg), amplitude * omega * np.cos(arg),
            -amplitude * omega**2 * np.sin(arg))


def planar_tcp(q, v, a):
    """Analytic p, v, a of the planar arm: a rotation q about +y maps +x to (cos q, 0, -sin q)."""
    q1, q12 = q[:, 0], q[:, 0] + q[:, 1]
    v1, v12 = v[:, 0], v[:, 0] + v[:, 1]
    a1, a12 = a[:, 0], a[:, 0] + a[:, 1]
    x = L1 * np.cos(q1) + L2 * np.cos(q12)
    z = -(L1 * np.sin(q1) + L2 * np.sin(q12))
    vx = -L1 * np.sin(q1) * v1 - L2 * np.sin(q12) * v12
    vz = -(L1 * np.cos(q1) * v1 + L2 * np.cos(q12) * v12)
    ax = -L1 * (np.cos(q1) * v1**2 + np.sin(q1) * a1) - L2 * (np.cos(q12) * v12**2
                                                              + np.sin(q12) * a12)
    az = L1 * (np.sin(q1) * v1**2 - np.cos(q1) * a1) + L2 * (np.sin(q12) * v12**2
                                                             - np.cos(q12) * a12)
    zero = np.zeros_like(x)
    return (np.column_stack([x, zero, z]), np.column_stack([vx, zero, vz]),
            np.column_stack([ax, zero, az]))


def test_planar_tcp_kinematics_match_analytic():
    robot = MakeRigidRobot("planar_2link")
    t = np.linspace(0.0, 2.0, 101)
    q, v, a = smooth_trajectory(2, t)
    tcp = tcp_kinematics(robot, q, v, a)
    p_ref, v_ref, a_ref = planar_tcp(q, v, a)
    np.testing.assert_allclose(tcp.p, p_ref, atol=1e-12)
    np.testing.assert_allclose(tcp.v, v_ref, atol=1e-12)
    np.testing.assert_allclose(tcp.a, a_ref, atol=1e-11)


def test_fanuc_fk_matches_drake_and_finite_differences():
    robot = MakeRigidRobot("fanuc_m16ib20")
    plant = robot.plant
    h = 1e-4
    t = np.arange(0.0, 0.05, h)
    q, v, a = smooth_trajectory(6, t)
    tcp = tcp_kinematics(robot, q, v, a, frame="tcp")
    # Position against Drake's pose query, sample by sample.
    context = plant.CreateDefaultContext()
    tcp_frame = plant.GetFrameByName("tcp")
    for k in (0, 123, len(t) - 1):
        plant.SetPositions(context, q[k])
        X_WT = plant.CalcRelativeTransform(context, plant.world_frame(), tcp_frame)
        np.testing.assert_allclose(tcp.p[k], X_WT.translation(), atol=1e-14)
    # Velocity and acceleration against central differences (O(h^2) ~ 1e-8 relative).
    v_fd = (tcp.p[2:] - tcp.p[:-2]) / (2 * h)
    a_fd = (tcp.v[2:] - tcp.v[:-2]) / (2 * h)
    v_scale = np.abs(tcp.v).max()
    a_scale = np.abs(tcp.a).max()
    assert v_scale > 0.5 and a_scale > 1.0  # the check is not vacuous
    np.testing.assert_allclose(tcp.v[1:-1], v_fd, atol=1e-6 * v_scale)
    np.testing.assert_allclose(tcp.a[1:-1], a_fd, atol=1e-6 * a_scale)
    # Offset point P on the tool: p_WP = p_WT + R_WT p_TP.
    p_TP = np.array([0.0, 0.05, 0.1])
    shifted = tcp_kinematics(robot, q[:3], v[:3], frame="tcp", p_FoP_F=p_TP)
    plant.SetPositions(context, q[2])
    X_WT = plant.CalcRelativeTransform(context, plant.world_frame(), tcp_frame)
    np.testing.assert_allclose(shifted.p[2], X_WT @ p_TP, atol=1e-14)
    assert shifted.a is None


def test_joint_rms_analytic():
    t = np.linspace(0.0, 1.0, 1000, endpoint=False)
    truth = np.zeros((t.size, 2))
    estimate = np.column_stack([0.3 * np.sin(2 * np.pi * 5 * t), np.full(t.size, -0.2)])
    np.testing.assert_allclose(joint_rms(estimate, truth), [0.3 / np.sqrt(2), 0.2], rtol=1e-12)
    mask = window_mask(t, (0.5, 1.0))
    assert mask.sum() == 500
    np.testing.assert_allclose(joint_rms(estimate, truth, mask), [0.3 / np.sqrt(2), 0.2],
                               rtol=1e-12)
    with pytest.raises(DataError, match=r"estimate must have shape \(1000, 2\), got \(999, 2\)"):
        joint_rms(estimate[1:], truth)
    with pytest.raises(DataError, match=r"window \[5\.0, 6\.0\] s holds no samples"):
        window_mask(t, (5.0, 6.0))


def test_tcp_errors_are_rms_of_euclidean_distances_in_mm():
    num_samples = 400
    zeros = np.zeros((num_samples, 3))
    truth = TcpKinematics(p=zeros, v=zeros, a=zeros)
    # Position off by (3, 4, 0) mm everywhere: distance 5 mm. Velocity error alternates between
    # 1 and 7 mm/s in norm: RMS sqrt((1 + 49) / 2) = 5 mm/s.
    p = np.tile([3e-3, 4e-3, 0.0], (num_samples, 1))
    v = np.zeros((num_samples, 3))
    v[0::2, 2] = 1e-3
    v[1::2, 0] = -7e-3
    errors = tcp_errors(TcpKinematics(p=p, v=v, a=zeros), truth)
    assert errors.pos_mm == pytest.approx(5.0, rel=1e-12)
    assert errors.vel_mm_s == pytest.approx(5.0, rel=1e-12)
    assert errors.acc_mm_s2 == 0.0
    assert tcp_errors(TcpKinematics(p=p, v=v), truth).acc_mm_s2 is None
    only_odd = np.arange(num_samples) % 2 == 1
    assert tcp_errors(TcpKinematics(p=p, v=v), truth, only_odd).vel_mm_s == pytest.approx(7.0)


def test_evaluate_methods_report_blocks():
    robot = MakeRigidRobot("planar_2link")
    t = np.linspace(0.0, 1.0, 201)
    q, v, a = smooth_trajectory(2, t)
    estimates = MethodEstimates(t=t)
    estimates.add("KKF-Offline", q=q, v=v, a=a)
    offset = np.array([1e-3, 0.0])
    estimates.add("Motor", q=q + offset, v=v)
    report = evaluate_methods(estimates, JointEstimate(q=q, v=v, a=a), rigid_robot=robot,
                              window=(0.5, 1.0))
    assert set(report) == {"tcp_rms", "joint_rms"}
    exact = report["tcp_rms"]["KKF-Offline"]
    assert exact == {"pos_mm": 0.0, "vel_mm_s": 0.0, "acc_mm_s2": 0.0}
    motor = report["joint_rms"]["Motor"]
    np.testing.assert_allclose(motor["pos_rad"], offset, rtol=1e-9, atol=1e-15)
    assert motor["acc_rad_s2"] is None and report["tcp_rms"]["Motor"]["acc_mm_s2"] is None
    # A 1 mrad error at joint 1 moves the tcp by about |p| x 1 mrad (distance from the axis).
    p_ref, _, _ = planar_tcp(q, v, a)
    reach = np.linalg.norm(p_ref, axis=1)[t >= 0.5]
    assert report["tcp_rms"]["Motor"]["pos_mm"] == pytest.approx(
        np.sqrt(np.mean(reach**2)), rel=1e-6)


def test_method_estimates_container():
    t = np.arange(10) * 0.1
    estimates = MethodEstimates(t=t)
    estimates.add("InvKine", q=np.zeros((10, 6)), v=np.zeros((10, 6)))
    assert estimates.names == ["InvKine"] and "InvKine" in estimates
    with pytest.raises(DataError, match=r"Motor\.q must have shape \(10, 6\), got \(10, 5\)"):
        estimates.add("Motor", q=np.zeros((10, 5)), v=np.zeros((10, 5)))
    with pytest.raises(DataError, match=r"no estimates for method 'KKF-Online'.*InvKine"):
        estimates["KKF-Online"]
    # Every name is a method something produces: no "Motor-Unc".
    assert "KKF-Online-Unc" in METHODS and "Motor-Unc" not in METHODS and len(METHODS) == 8


def test_tcp_truth_from_log_takes_translation_columns():
    rng = np.random.default_rng(2)
    pose, twist, accel = rng.normal(size=(5, 7)), rng.normal(size=(5, 6)), rng.normal(size=(5, 6))
    log = Log(t=np.arange(5.0), channels={"tcp_pose": pose, "tcp_velocity": twist,
                                          "tcp_acceleration": accel})
    truth = tcp_truth_from_log(log)
    np.testing.assert_array_equal(truth.p, pose[:, :3])
    np.testing.assert_array_equal(truth.v, twist[:, :3])
    np.testing.assert_array_equal(truth.a, accel[:, :3])
    del log.channels["tcp_acceleration"]
    assert tcp_truth_from_log(log).a is None
    with pytest.raises(DataError, match="no channel 'tcp_pose'"):
        tcp_truth_from_log(Log(t=log.t, channels={}))


# --------------------------------------------------------------------------------------------
# Reports titled by what ran; the paper's columns only for the paper's scenario; footnotes from
# the configuration used.

def _report(methods, **extra):
    row = {"pos_mm": 1.0, "vel_mm_s": 2.0, "acc_mm_s2": 3.0}
    return {"tcp_rms": {m: dict(row) for m in methods},
            "joint_rms": {m: {"pos_rad": [1e-3, 2e-3]} for m in methods},
            "stop_window_s": [1.0, 2.0], **extra}


def test_report_footnote_and_columns_follow_what_ran():
    from drake_jointest.experiments.report import report_markdown

    paper = report_markdown(_report(["Motor", "KKF-Online", "KKF-Online-Unc"],
                                    scenario="realistic", paper_scenario=True,
                                    model="fanuc_m16ib20",
                                    uncertainty_scales={"stiffness": 2.0, "damping": 1.0}),
                            figures=[])
    assert paper.splitlines()[0] == ("# drake_jointest: scenario `realistic` on the simulated "
                                     "fanuc_m16ib20 — Chen & Tomizuka (2014) §V")
    assert "paper: Pos." in paper and "0.737" in paper
    assert "2× the nominal joint stiffness and 1× the nominal joint damping" in paper
    other = report_markdown(_report(["Motor", "KKF-Online"], title="cell_b.npz",
                                    paper_scenario=False), figures=[])
    assert other.splitlines()[0] == "# drake_jointest evaluation: cell_b.npz"
    assert "paper" not in other.split("## Load-side")[0].lower().replace("(2014)", "")
    assert "-Unc" not in other and "0.737" not in other


def test_paper_scenario_is_recognised_from_the_log():
    import dataclasses as dc

    from drake_jointest.config import dump_config
    from drake_jointest.experiments.report import is_paper_scenario
    from drake_jointest.station.scenario import load_scenario

    scenario = load_scenario("realistic")
    t = np.arange(3) * 1e-3

    def log_of(s):
        return Log(t=t, channels={}, meta={"model": s.robot.model, "config": dump_config(s)})

    assert is_paper_scenario(log_of(scenario))
    bigger = dc.replace(scenario, trajectory=dc.replace(scenario.trajectory, side=0.2))
    assert not is_paper_scenario(log_of(bigger))
    assert not is_paper_scenario(Log(t=t, channels={}, meta={"model": "fanuc_m16ib20"}))


def _drake_point_kinematics(rigid, q, v, a, frame, p_FoP_F):
    """p, J̄ q̇, J̄ q̈ + J̄̇ q̇ of a point from Drake's own queries, sample by sample."""
    from pydrake.multibody.tree import JacobianWrtVariable

    plant = rigid.plant
    F, W = plant.GetFrameByName(frame), plant.world_frame()
    context = plant.CreateDefaultContext()
    p_FoP = np.asarray(p_FoP_F, float).reshape(3, 1)
    out = np.empty((3, q.shape[0], 3))
    for k in range(q.shape[0]):
        plant.SetPositions(context, q[k])
        plant.SetVelocities(context, v[k])
        out[0, k] = plant.CalcPointsPositions(context, F, p_FoP, W)[:, 0]
        J = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, F, p_FoP,
                                                    W, W)
        out[1, k] = J @ v[k]
        out[2, k] = J @ a[k] + plant.CalcBiasTranslationalAcceleration(
            context, JacobianWrtVariable.kV, F, p_FoP, W, W)[:, 0]
    return out


@pytest.mark.parametrize("model, frame", [("fanuc_m16ib20", "tcp"), ("fanuc_m16ib20", "link_3"),
                                          ("fanuc_m16ib20", "base_link"),
                                          ("planar_2link", "tool0"),
                                          ("gimbal_2dof", "blue_gimbal")])
def test_tcp_kinematics_equals_drakes_jacobian_and_bias_acceleration(model, frame):
    """The compiled chain recursion against MultibodyPlant's point position, translational
    Jacobian and bias acceleration at random states, for a point offset from the frame."""
    rigid = MakeRigidRobot(model)
    rng = np.random.default_rng(11)
    n = rigid.num_joints
    q, v, a = (rng.uniform(-s, s, size=(60, n)) for s in (2.0, 3.0, 10.0))
    offset = rng.normal(size=3) * 0.1
    got = tcp_kinematics(rigid, q, v, a, frame=frame, p_FoP_F=offset)
    expected = _drake_point_kinematics(rigid, q, v, a, frame, offset)
    for name, x, y in zip(("p", "v", "a"), got, expected):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, err_msg=name)
    assert tcp_kinematics(rigid, q, v, frame=frame).a is None
