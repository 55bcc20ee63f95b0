"""The estimates file keyed by method name (old files still load), `export` to CSV, and
`evaluate` without ground truth (deflections, accelerometer residual, normalized
innovations) against independent computations."""

import csv
import json
import zipfile

import numpy as np
import pytest

from drake_jointest.cli import main
from drake_jointest.experiments.log_report import (
    evaluate_without_truth,
    normalized_innovations,
)
from drake_jointest.experiments.metrics import MethodEstimates
from drake_jointest.fileio import OutputExistsError
from drake_jointest.logs.estimates import (
    EstimatesWriter,
    load_estimates,
    read_estimates_file,
    save_estimates,
)
from drake_jointest.logs.format import Log, make_meta, save_log
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import DataError

T = 300
N = np.array([100.0, 100.0])  # planar_2link
L1, L2, G = 0.5, 0.4, 9.81    # planar_2link link lengths, Drake's default gravity


def trajectory():
    t = np.arange(T) * 1e-3
    w = np.array([7.0, 11.0])
    A = np.array([0.4, -0.3])
    q = A * np.sin(np.outer(t, w))
    v = A * w * np.cos(np.outer(t, w))
    a = -A * w**2 * np.sin(np.outer(t, w))
    return t, q, v, a


def make_estimates(t, q, v, a) -> MethodEstimates:
    estimates = MethodEstimates(t=t)
    estimates.add("Motor", q=q + 1e-3, v=v)
    estimates.add("KKF-Online", q=q, v=v, a=a)
    estimates.add("KKF-Offline", q=q - 2e-4, v=v, a=a + 0.5)
    return estimates


def test_new_layout_is_keyed_by_method_name(tmp_path):
    t, q, v, a = trajectory()
    path = save_estimates(tmp_path / "est.npz", make_estimates(t, q, v, a),
                          meta={"joints": ["joint_1", "joint_2"]},
                          diagnostics={"KKF-Online": {"kkf_innovation": q * 0.01}})
    names = {n[:-4] for n in zipfile.ZipFile(path).namelist()}
    assert {"t", "meta", "Motor/q", "Motor/v", "KKF-Online/a", "KKF-Offline/q",
            "KKF-Online/kkf_innovation"} <= names and "Motor/a" not in names
    f = read_estimates_file(path)
    assert f.estimates.names == ["Motor", "KKF-Online", "KKF-Offline"]
    np.testing.assert_array_equal(f.estimates["KKF-Offline"].a, a + 0.5)
    np.testing.assert_array_equal(f.diagnostics["KKF-Online"]["kkf_innovation"], q * 0.01)
    assert f.meta["layout"] == 2 and f.meta["units"]["v"] == "rad/s"


def test_writer_method_by_method_equals_one_save_and_keeps_float32_diagnostics(tmp_path):
    """Methods added one at a time read back as one ``save_estimates`` of them all; ``order``
    sets the listed order; float32 diagnostics stay float32 on disk and read as float64."""
    t, q, v, a = trajectory()
    whole = make_estimates(t, q, v, a)
    nu = (q * 0.01).astype(np.float32)
    with EstimatesWriter(tmp_path / "parts.npz", t=t) as writer:
        for name in reversed(whole.names):
            part = MethodEstimates(t=t)
            e = whole[name]
            part.add(name, q=e.q, v=e.v, a=e.a)
            writer.add(part, diagnostics={"KKF-Online": {"kkf_innovation": nu}}
                       if name == "KKF-Online" else None)
        writer.close(meta={"joints": ["joint_1", "joint_2"]}, order=whole.names)
    f = read_estimates_file(tmp_path / "parts.npz")
    assert f.estimates.names == whole.names
    for name in whole.names:
        for quantity in ("q", "v", "a"):
            expected = getattr(whole[name], quantity)
            got = getattr(f.estimates[name], quantity)
            assert (got is None) == (expected is None)
            if expected is not None:
                np.testing.assert_array_equal(got, expected)
    with np.load(tmp_path / "parts.npz") as npz:
        assert npz["KKF-Online/kkf_innovation"].dtype == np.float32
        assert npz["Motor/q"].dtype == np.float64
    got = f.diagnostics["KKF-Online"]["kkf_innovation"]
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, nu.astype(np.float64))


def test_writer_leaves_no_file_on_error_or_without_close_and_never_overwrites(tmp_path):
    t, q, v, a = trajectory()
    path = tmp_path / "est.npz"
    with pytest.raises(ValueError, match="stop"):
        with EstimatesWriter(path, t=t) as writer:
            writer.add(make_estimates(t, q, v, a))
            raise ValueError("stop")
    with pytest.raises(RuntimeError, match="close"):
        with EstimatesWriter(path, t=t) as writer:
            writer.add(make_estimates(t, q, v, a))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(DataError, match="written twice"):
        with EstimatesWriter(path, t=t) as writer:
            writer.add(make_estimates(t, q, v, a))
            writer.add(make_estimates(t, q, v, a))
    assert list(tmp_path.iterdir()) == []
    save_estimates(path, make_estimates(t, q, v, a))
    before = path.read_bytes()
    with pytest.raises(OutputExistsError):
        with EstimatesWriter(path, t=t) as writer:
            writer.close()
    assert path.read_bytes() == before


def test_files_written_the_old_way_still_load(tmp_path):
    """Layout 1: a sensor-log file with channels method<i>_q/_v/_a and names in meta."""
    t, q, v, a = trajectory()
    old = Log(t=t, channels={"method0_q": q + 1e-3, "method0_v": v, "method1_q": q,
                             "method1_v": v, "method1_a": a},
              meta=make_meta(kind="estimates", methods=["Motor", "KKF-Online"], config="x"))
    save_log(tmp_path / "old.npz", old)
    estimates, meta = load_estimates(tmp_path / "old.npz")
    assert estimates.names == ["Motor", "KKF-Online"] and meta["config"] == "x"
    np.testing.assert_array_equal(estimates["Motor"].q, q + 1e-3)
    assert estimates["Motor"].a is None
    np.testing.assert_array_equal(estimates["KKF-Online"].a, a)
    save_log(tmp_path / "sensor.npz", Log(t=t, channels={"motor_position": q}, meta={}))
    with pytest.raises(DataError, match="not an estimates file"):
        load_estimates(tmp_path / "sensor.npz")


def test_export_writes_one_column_per_method_joint_and_quantity(tmp_path):
    t, q, v, a = trajectory()
    estimates = make_estimates(t, q, v, a)
    save_estimates(tmp_path / "est.npz", estimates, meta={"joints": ["shoulder", "elbow"]})
    out = tmp_path / "est.csv"
    assert main(["export", "--estimates", str(tmp_path / "est.npz"), "--out", str(out),
                 "--quiet"]) == 0
    with out.open() as fp:
        rows = list(csv.reader(fp))
    header = rows[0]
    assert header[:3] == ["t [s]", "Motor/shoulder/q [rad]", "Motor/elbow/q [rad]"]
    assert "KKF-Online/elbow/a [rad/s^2]" in header and "Motor/elbow/a [rad/s^2]" not in header
    assert len(header) == 1 + 2 * (2 + 3 + 3)
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (T, len(header))
    np.testing.assert_array_equal(data[:, 0], t)  # 17 digits: exact
    np.testing.assert_array_equal(data[:, header.index("KKF-Offline/shoulder/a [rad/s^2]")],
                                  a[:, 0] + 0.5)
    assert main(["export", "--estimates", str(tmp_path / "est.npz"), "--out",
                 str(tmp_path / "b.csv"), "--methods", "InvKine"]) == 2


def planar_specific_force(q, v, a):
    """f_S at the flange of planar_2link (sensor frame = link_2 frame, 0.4 m out), by hand:
    R_WS = R_y(q1 + q2), f_S = R_WS^T (a_WS + g up)."""
    q1, q12 = q[:, 0], q[:, 0] + q[:, 1]
    v1, v12 = v[:, 0], v[:, 0] + v[:, 1]
    a1, a12 = a[:, 0], a[:, 0] + a[:, 1]
    ax = -L1 * (np.cos(q1) * v1**2 + np.sin(q1) * a1) - L2 * (np.cos(q12) * v12**2
                                                              + np.sin(q12) * a12)
    az = L1 * (np.sin(q1) * v1**2 - np.cos(q1) * a1) + L2 * (np.sin(q12) * v12**2
                                                             - np.cos(q12) * a12)
    fx, fz = ax, az + G
    c, s = np.cos(q12), np.sin(q12)
    return np.column_stack([c * fx - s * fz, np.zeros_like(fx), s * fx + c * fz])


def test_evaluate_without_truth_against_hand_computations(tmp_path):
    from drake_jointest.estimators.idk import SensorMount

    t, q, v, a = trajectory()
    deflection = np.column_stack([1e-3 * np.sin(40 * t), np.full(T, -5e-4)])
    q_m = N * (q + deflection)
    f = planar_specific_force(q, v, a)
    mount = SensorMount(body="link_2", xyz=[0.4, 0.0, 0.0], rpy=[0.0, 0.0, 0.0])
    log = Log(t=t, channels={"motor_position": q_m, "ee_accel": f},
              meta=make_meta(model="planar_2link", accel_mount=mount.as_meta()))
    report, _ = evaluate_without_truth(log, make_estimates(t, q, v, a),
                                       rigid=MakeRigidRobot("planar_2link"), gear_ratio=N,
                                       mount=mount)
    rms = np.sqrt(np.mean(deflection**2, axis=0))
    np.testing.assert_allclose(report["deflection_rms_rad"]["KKF-Online"], rms, rtol=1e-9)
    np.testing.assert_allclose(report["deflection_rms_rad"]["KKF-Offline"],
                               np.sqrt(np.mean((deflection + 2e-4)**2, axis=0)), rtol=1e-9)
    # The exact estimate predicts the accelerometer to rounding; the offset one leaves the
    # residual the hand formula gives for its q, a.
    assert max(report["accel_residual_rms_m_s2"]["KKF-Online"]) < 1e-9
    expected = f - planar_specific_force(q - 2e-4, v, a + 0.5)
    np.testing.assert_allclose(report["accel_residual_rms_m_s2"]["KKF-Offline"],
                               np.sqrt(np.mean(expected**2, axis=0)), rtol=1e-9, atol=1e-12)
    assert np.sqrt(np.mean(expected[:, 0]**2)) > 1e-3  # not vacuous
    assert "Motor" not in report["accel_residual_rms_m_s2"]  # no acceleration estimate


def scalar_kalman(seed=3, steps=4000, h=1e-3, q_var=1e-2, r=4e-4):
    """An independent position-measured constant-velocity KF: innovations, P⁺ as the KKF
    outputs them, and the exact S."""
    rng = np.random.default_rng(seed)
    F = np.array([[1.0, h], [0.0, 1.0]])
    Q = q_var * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
    x_true = np.zeros(2)
    x, P = np.zeros(2), np.eye(2) * 1e-2
    nu, P_post, S_true = [], [], []
    for _ in range(steps):
        x_true = F @ x_true + rng.multivariate_normal(np.zeros(2), Q)
        y = x_true[0] + rng.normal(scale=np.sqrt(r))
        x, P = F @ x, F @ P @ F.T + Q
        S = P[0, 0] + r
        K = P[:, 0] / S
        nu.append(y - x[0])
        S_true.append(S)
        x = x + K * nu[-1]
        P = P - np.outer(K, P[0, :])
        P_post.append([P[0, 0], P[0, 1], P[1, 1]])
    return np.array(nu), np.array(P_post), np.array(S_true), r


def test_normalized_innovations_match_an_independent_filter():
    nu, P_post, S, r = scalar_kalman()
    diagnostics = {"kkf_innovation": nu[:, None], "kkf_covariance": P_post,
                   "kkf_noise_covariance": np.tile([0.0, 0.0, 0.0, r], (nu.size, 1)),
                   "kkf_measurement_valid": np.ones((nu.size, 1))}
    z = normalized_innovations(diagnostics)[:, 0]
    np.testing.assert_allclose(z, nu / np.sqrt(S), rtol=1e-9)
    # A consistent filter: unit variance, ~4.6 % beyond ±2 (4000 samples: ±1 %).
    assert np.std(z) == pytest.approx(1.0, abs=0.05)
    assert np.mean(np.abs(z) > 2.0) == pytest.approx(0.0455, abs=0.01)


def test_evaluate_command_without_truth(tmp_path):
    t, q, v, a = trajectory()
    log = Log(t=t, channels={"motor_position": N * q, "motor_torque": np.zeros((T, 2)),
                             "ee_accel": planar_specific_force(q, v, a)},
              meta=make_meta(model="planar_2link",
                             accel_mount={"body": "link_2", "xyz_m": [0.4, 0, 0],
                                          "rpy_rad": [0, 0, 0]}))
    save_log(tmp_path / "robot.npz", log)
    save_estimates(tmp_path / "est.npz", make_estimates(t, q, v, a))
    assert main(["evaluate", "--log", str(tmp_path / "robot.npz"), "--estimates",
                 str(tmp_path / "est.npz"), "--out", str(tmp_path / "eval")]) == 0
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert report["kind"] == "log_report" and report["title"] == "robot.npz"
    markdown = (tmp_path / "eval" / "report.md").read_text()
    assert markdown.startswith("# drake_jointest: estimates on robot.npz (no ground truth)")
    for name in ("load_side_angles.png", "deflections.png", "tcp_path_yz.png",
                 "accel_residual.png"):
        assert (tmp_path / "eval" / name).read_bytes()[:4] == b"\x89PNG"


def test_writer_that_fails_while_opening_leaves_no_file(tmp_path, monkeypatch):
    """A failure writing the first member (a full disk, say) is a failure: the temporary
    file is removed, not renamed into place."""
    t, q, v, a = trajectory()

    def full_disk(self, member, value):
        raise OSError("No space left on device")

    monkeypatch.setattr(EstimatesWriter, "_write", full_disk)
    with pytest.raises(OSError, match="No space"):
        with EstimatesWriter(tmp_path / "est.npz", t=t):
            pass
    assert list(tmp_path.iterdir()) == []
