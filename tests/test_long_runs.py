"""Long runs (issue 10): one hour of data through the KKF bank math at 1 kHz (3.6 M steps) and
through the cascade IMU EKF at 75 Hz (270 k steps), in chunks that carry the filter state.

Checked at every step (from the returned arrays): covariances symmetric positive definite;
over the run: the error statistics of the last 10 minutes match the first 10 minutes (no
drift), and the traced Python memory after each chunk stays flat (no leak per chunk).
The bank math is :func:`kalman_filter` with adaptive windows, which tests/test_kkf_bank.py
proves equal to the KinematicKalmanFilterBank LeafSystem; a shorter run goes through the
LeafSystem itself.
"""

import tracemalloc

import numpy as np
import pytest
from numba import njit
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.estimators.imu_ekf import (
    ImuEkfConfig,
    _FilterData,  # the kernel's precomputed data
    cascade_step,
)
from drake_jointest.estimators.kkf import AddKinematicKalmanFilterBank, KkfConfig
from drake_jointest.estimators.kkf_batch import (
    initial_conditions_from_static,
    kalman_filter,
)
from drake_jointest.experiments.imu_gimbal import HandMotionConfig, hand_motion
from drake_jointest.kinematics import SerialChain
from drake_jointest.logs.format import Log
from drake_jointest.logs.playback import AddLogPlayback
from drake_jointest.plant.rigid import MakeRigidRobot

H = 1e-3
HOUR = 3600.0
CHUNK = 60.0                   # seconds per chunk
N_JOINTS = 6
SIGMA_Y, SIGMA_U = 2e-5, 0.2   # rough-estimate and acceleration-input noise (rad, rad/s²)


def joint_motion(t):
    """q, q̈ of a smooth, bounded, non-periodic motion (incommensurate sines)."""
    f = np.array([0.11, 0.17, 0.23, 0.31, 0.37, 0.43])[None, :]
    w = 2.0 * np.pi * f
    phase = np.arange(N_JOINTS)[None, :]
    q = 0.5 * np.sin(w * t[:, None] + phase) + 0.2 * np.sin(np.sqrt(7.0) * w * t[:, None])
    qdd = -0.5 * w ** 2 * np.sin(w * t[:, None] + phase) \
        - 0.2 * 7.0 * w ** 2 * np.sin(np.sqrt(7.0) * w * t[:, None])
    return q, qdd


def joint_velocity(t):
    """q̇ of :func:`joint_motion` (analytic derivative)."""
    f = np.array([0.11, 0.17, 0.23, 0.31, 0.37, 0.43])[None, :]
    w = 2.0 * np.pi * f
    phase = np.arange(N_JOINTS)[None, :]
    return 0.5 * w * np.cos(w * t[:, None] + phase) \
        + 0.2 * np.sqrt(7.0) * w * np.cos(np.sqrt(7.0) * w * t[:, None])


def chunk_data(c, rng, dropout):
    t = (c * CHUNK / H + np.arange(int(CHUNK / H))) * H
    q, qdd = joint_motion(t)
    y = q + SIGMA_Y * rng.normal(size=q.shape)
    u = qdd + SIGMA_U * rng.normal(size=q.shape)
    y[rng.random(size=y.shape[0]) < dropout] = np.nan   # dropouts of the rough estimate
    return t, q, y, u


def assert_spd_sym3(P11, P12, P22, what):
    assert np.all(P11 > 0) and np.all(P22 > 0), what
    assert np.all(P11 * P22 - P12 * P12 > 0), what


@pytest.mark.parametrize("dropout", [0.0, 0.05])
def test_one_hour_of_the_kkf_bank_math_at_1khz(dropout):
    """With 5 % dropouts this diverged (Q22 1e-4 → 1e8 in 300 s, NaN after ~56 min) until
    Q skipped the step after a prediction-only step (kkf_batch.adapt_q_allowed)."""
    rng = np.random.default_rng(0)
    n_chunks = int(HOUR / CHUNK)
    x1, P1 = np.zeros((N_JOINTS, 2)), np.tile(np.diag([1e-6, 1e-4]), (N_JOINTS, 1, 1))
    B = np.array([0.5 * H * H, H])
    Q = np.tile(np.outer(B, B) * SIGMA_U ** 2 + 1e-18 * np.eye(2), (N_JOINTS, 1, 1))
    R = np.full(N_JOINTS, SIGMA_Y ** 2)
    q0, _ = joint_motion(np.zeros(1))
    # The prior is the true initial state (within P1): the motion starts at up to 1.8 rad/s,
    # 180 σ of P1 away from v = 0, and the first 10 minutes' RMS would measure the recovery
    # from that start instead of drift.
    x1[:, 0], x1[:, 1] = q0[0], joint_velocity(np.zeros(1))[0]
    A = np.array([[1.0, H], [0.0, 1.0]])
    stats, memory = [], []
    tracemalloc.start()
    try:
        for c in range(n_chunks):
            t, q, y, u = chunk_data(c, rng, dropout)
            f = kalman_filter(y, u, H, x1, P1, Q, R, window_q=500, window_r=500)
            P = f.P_filt
            assert np.all(np.isfinite(f.x_filt)) and np.all(np.isfinite(P))
            np.testing.assert_array_equal(P[..., 0, 1], P[..., 1, 0])
            assert_spd_sym3(P[..., 0, 0], P[..., 0, 1], P[..., 1, 1], f"P_filt chunk {c}")
            QR = f.noise_covariance
            assert_spd_sym3(QR[..., 0], QR[..., 1], QR[..., 2], f"Q chunk {c}")
            assert np.all(QR[..., 3] > 0)
            e = f.x_filt[:, :, 0] - q
            stats.append((np.sqrt(np.mean(e ** 2)), np.mean(e)))
            # Continue with the prior of the next sample: x_{k+1|k}, P_{k+1|k}, last Q, R.
            xl, Pl = f.x_filt[-1], P[-1]
            x1 = xl @ A.T + np.outer(u[-1], B)
            Q = QR[-1][:, [0, 1, 1, 2]].reshape(-1, 2, 2)
            P1 = A @ Pl @ A.T + Q                                   # eq. (19b)
            R = QR[-1, :, 3]
            del f, P, QR, t, q, y, u, e
            memory.append(tracemalloc.get_traced_memory()[0])
    finally:
        tracemalloc.stop()
    rms = np.array([s[0] for s in stats])
    first, last = rms[:10].mean(), rms[-10:].mean()
    assert last <= 1.2 * first and first <= 1.2 * last, (first, last)
    assert rms.max() < 5.0 * SIGMA_Y
    bias = np.array([s[1] for s in stats])
    assert np.abs(bias[-10:]).max() < 0.2 * last
    # Memory after each chunk: no growth beyond 1 MB between the 2nd and the last chunk.
    assert memory[-1] - memory[1] < 1 << 20, (memory[1], memory[-1])


def test_two_minutes_through_the_leaf_system_bank_match_the_batch_math():
    """The actual LeafSystem over 2 minutes (120 k ticks) fed by a LogPlayback: covariance
    output SPD at every sample and equal to the batch pass."""
    rng = np.random.default_rng(1)
    T = int(120.0 / H)
    t = np.arange(T) * H
    q, qdd = joint_motion(t)
    n = 2
    y = q[:, :n] + SIGMA_Y * rng.normal(size=(T, n))
    u = qdd[:, :n] + SIGMA_U * rng.normal(size=(T, n))
    B = np.array([0.5 * H * H, H])
    Qm = np.outer(B, B) * SIGMA_U ** 2 + 1e-18 * np.eye(2)
    config = KkfConfig(initial="config", x1=[[q[0, j], 0.0] for j in range(n)],
                       P1=[[1e-6, 0.0, 1e-4]] * n, Q=[[Qm[0, 0], Qm[0, 1], Qm[1, 1]]] * n,
                       R=[SIGMA_Y ** 2] * n)
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=Log(t=t, channels={"y": y, "u": u}), period=H)
    bank = AddKinematicKalmanFilterBank(builder, num_joints=n, time_step=H, config=config)
    builder.Connect(playback.GetOutputPort("y"), bank.GetInputPort("q_rough"))
    builder.Connect(playback.GetOutputPort("u"), bank.GetInputPort("a_estimate"))
    sink = LogVectorOutput(bank.GetOutputPort("covariance"), builder, publish_period=H)
    qsink = LogVectorOutput(bank.GetOutputPort("q_estimate"), builder, publish_period=H)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(T * H)
    ctx = simulator.get_context()
    cov = sink.FindLog(ctx).data().T[1:T + 1]
    qe = qsink.FindLog(ctx).data().T[1:T + 1]
    for j in range(n):
        assert_spd_sym3(cov[:, 3 * j], cov[:, 3 * j + 1], cov[:, 3 * j + 2], f"joint {j}")
    f = kalman_filter(y, u, H, np.array(config.x1), np.tile(np.diag([1e-6, 1e-4]), (n, 1, 1)),
                      np.tile(Qm, (n, 1, 1)), np.full(n, SIGMA_Y ** 2), window_q=500,
                      window_r=500, r_floor=SIGMA_Y ** 2)   # the bank's r_floor: initial
    np.testing.assert_allclose(qe, f.x_filt[:, :, 0], rtol=0, atol=1e-12)
    e = qe - q[:, :n]
    m = int(30.0 / H)
    first, last = np.sqrt(np.mean(e[:m] ** 2)), np.sqrt(np.mean(e[-m:] ** 2))
    assert last <= 1.2 * first and first <= 1.2 * last


@njit(cache=True)
def _ekf_chunk(R_JF, p_JF_J, g0, D, dt, Qd, Rd, Rw, gyro, accel, started, trapezoid, use_ut,
               Wm, Wc, gamma, theta, theta_dot, theta_ddot, beta, cov, skipped, nis, theta_out,
               cov_out):
    """cascade_step over a chunk, carrying the state arrays; records θ and P per step."""
    for k in range(gyro.shape[0]):
        cascade_step(R_JF, p_JF_J, g0, D, dt, Qd, Rd, Rw, gyro[k], accel[k], started or k > 0,
                     trapezoid, use_ut, Wm, Wc, gamma, theta, theta_dot, theta_ddot, beta, cov,
                     skipped, nis)
        theta_out[k] = theta
        cov_out[k] = cov


def test_one_hour_of_the_cascade_imu_ekf_at_75hz():
    chain = SerialChain.FromPlant(MakeRigidRobot("gimbal_2dof").plant)
    offsets = np.array([[0.10, 0.02, 0.05], [-0.029, 0.003, 0.051]])
    rate = 75.0
    rng = np.random.default_rng(2)
    t_all = np.arange(0.0, HOUR, 1.0 / rate)
    q, qd, qdd = hand_motion(HandMotionConfig(), seed=3, t=t_all)
    config = ImuEkfConfig(rate_hz=rate, initial_theta=list(q[0]),
                          initial_theta_ddot=list(qdd[0]))
    data = _FilterData.Make(chain, offsets, config)
    args = data.kernel_args()
    ut = (data.trapezoid, data.use_ut, data.Wm, data.Wc, data.gamma)
    state = [data.x0[0].copy(), data.x0[1].copy(), data.x0[2].copy(), data.x0[3].copy(),
             data.cov0.copy(), np.zeros(2), np.zeros(2)]
    per_chunk = int(CHUNK * 10 * rate)   # 10-minute chunks
    errors, memory = [], []
    tracemalloc.start()
    try:
        for start in range(0, t_all.size, per_chunk):
            sl = slice(start, min(start + per_chunk, t_all.size))
            gyro, accel = chain.imu_signals(q[sl], qd[sl], qdd[sl], offsets)
            gyro = gyro + rng.normal(size=gyro.shape) * config.sigma_w[0] * np.sqrt(rate)
            accel = accel + rng.normal(size=accel.shape) * np.tile(config.sigma_a, 2) \
                * np.sqrt(rate)
            theta = np.empty(gyro.shape)
            cov = np.empty((gyro.shape[0], 12))
            _ekf_chunk(*args, gyro, accel, start > 0, *ut, *state, theta, cov)
            assert np.all(np.isfinite(theta)) and np.all(np.isfinite(cov))
            for j in range(2):
                P = np.empty((cov.shape[0], 3, 3))
                c = cov[:, 6 * j:6 * j + 6]
                P[:, 0, 0], P[:, 0, 1], P[:, 0, 2] = c[:, 0], c[:, 1], c[:, 2]
                P[:, 1, 0], P[:, 1, 1], P[:, 1, 2] = c[:, 1], c[:, 3], c[:, 4]
                P[:, 2, 0], P[:, 2, 1], P[:, 2, 2] = c[:, 2], c[:, 4], c[:, 5]
                assert np.all(np.linalg.eigvalsh(P)[:, 0] > 0), f"joint {j}"
            skip = int(60.0 * rate) if start == 0 else 0   # the first minute converges
            errors.append(np.sqrt(np.mean((theta - q[sl])[skip:] ** 2, axis=0)))
            del gyro, accel, theta, cov, P
            memory.append(tracemalloc.get_traced_memory()[0])
    finally:
        tracemalloc.stop()
    errors = np.array(errors)
    assert np.all(errors[-1] <= 1.3 * errors[0]) and np.all(errors[0] <= 1.3 * errors[-1]), \
        np.degrees(errors)
    assert memory[-1] - memory[1] < 1 << 20, memory


def test_the_r_floor_stops_the_adaptive_filter_drifting_in_a_two_minute_hold():
    """A robot at rest for two minutes (y = a constant + white noise, u = white noise, the
    sizes of the realistic robot's J1): eq. (24b) alone keeps lowering R and (24a) raising Q,
    so the velocity noise grows (measured 11.1 -> 17.7 mrad/s RMS, 1-10 s against 100-119 s);
    with R floored at Remark 1's (kkf.r_floor: initial) it stays put (10.3 -> 10.1)."""
    rng = np.random.default_rng(5)
    T, S = int(120.0 / H), 500
    y = 0.3 + 60e-6 * rng.normal(size=(T, 1))
    u = 4.0 * rng.normal(size=(T, 1))
    x1, P1, Q, R = initial_conditions_from_static(y, u, H, static_samples=S)
    growth = {}
    for name, floor in (("none", None), ("initial", R)):
        f = kalman_filter(y[S:], u[S:], H, x1, P1, Q, R, window_q=500, window_r=500,
                          r_floor=floor)
        v = f.x_filt[:, 0, 1]   # the truth is 0
        early = np.sqrt(np.mean(v[int(1.0 / H):int(10.0 / H)] ** 2))
        late = np.sqrt(np.mean(v[int(100.0 / H):int(119.0 / H)] ** 2))
        growth[name] = late / early
        if name == "initial":
            assert f.noise_covariance[:, 0, 3].min() >= R[0]
    assert growth["none"] > 1.4, growth
    assert growth["initial"] < 1.1, growth
