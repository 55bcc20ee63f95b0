"""Online KinematicKalmanFilterBank in a Drake Simulator against the batch forward pass and a
plain-numpy transcription of eq. (19), (24), (25)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_jointest.config import load_config
from drake_jointest.estimators.kkf import AddKinematicKalmanFilterBank, KkfConfig
from drake_jointest.estimators.kkf_batch import (
    initial_conditions_from_static,
    kalman_filter,
)
from drake_jointest.validation import ConfigError

DT = 1e-3
N = 3
AMPLITUDE = np.array([0.3, -0.5, 0.8])
X1 = np.column_stack([AMPLITUDE, np.zeros(N)])  # the data start at rest at q = AMPLITUDE
OUTPUTS = ("q_estimate", "v_estimate", "covariance", "innovation", "noise_covariance",
           "measurement_valid")


def _data(T, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    q = np.cos(2 * np.pi * 0.7 * t)[:, None] * AMPLITUDE
    a = -(2 * np.pi * 0.7) ** 2 * q
    y = q + rng.normal(scale=1e-3, size=q.shape)
    u = a + rng.normal(scale=0.5, size=q.shape)
    return y, u


def _run_bank(config, y, u, z_v=None):
    """Feeds (y, u) (and the encoder velocity ``z_v``, when given) through a ZOH
    TrajectorySource; returns every output after each tick."""
    T = y.shape[0]
    builder = DiagramBuilder()
    t = np.arange(T + 1) * DT
    signals = [y, u] + ([] if z_v is None else [z_v])
    Y = np.vstack([np.hstack(signals), np.hstack([x[-1:] for x in signals])]).T
    src = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, Y)))
    demux = builder.AddSystem(Demultiplexer([N] * len(signals)))
    builder.Connect(src.get_output_port(), demux.get_input_port())
    kkf = AddKinematicKalmanFilterBank(
        builder, num_joints=N, time_step=DT, config=config,
        motor_velocity=None if z_v is None else demux.get_output_port(2))
    builder.Connect(demux.get_output_port(0), kkf.GetInputPort("q_rough"))
    builder.Connect(demux.get_output_port(1), kkf.GetInputPort("a_estimate"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = kkf.GetMyContextFromRoot(simulator.get_mutable_context())
    out = {name: [] for name in OUTPUTS}
    for k in range(T):
        simulator.AdvanceTo((k + 0.5) * DT)  # the tick at k·Δt has run, the next has not
        for name in OUTPUTS:
            out[name].append(kkf.GetOutputPort(name).Eval(context).copy())
    return kkf, {name: np.array(v) for name, v in out.items()}


def _config(mode, **kw):
    return KkfConfig(mode=mode, initial="config", x1=X1.tolist(),
                     P1=[[1e-4, 0.0, 1e-2]] * N, Q=[[1e-12, 0.0, 1e-6]] * N, R=[1e-6] * N,
                     window_q=50, window_r=80, **kw)


def _check_against(out, f, skip=0):
    np.testing.assert_allclose(out["q_estimate"], f.x_filt[skip:, :, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out["v_estimate"], f.x_filt[skip:, :, 1], rtol=0, atol=1e-12)
    P = f.P_filt[skip:]
    cov = np.stack([P[..., 0, 0], P[..., 0, 1], P[..., 1, 1]], -1).reshape(len(P), -1)
    np.testing.assert_allclose(out["covariance"], cov, rtol=1e-12, atol=0)
    np.testing.assert_allclose(out["innovation"], f.innovation[skip:], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out["measurement_valid"], f.measurement_used[skip:])


@pytest.mark.parametrize("mode", ["fixed", "adaptive"])
def test_bank_equals_batch_forward_pass(mode):
    y, u = _data(400)
    y[[50, 51, 200], [0, 0, 2]] = np.nan
    u[120, 1] = np.nan
    y[300, 1] += 1.0  # outlier for the gate
    config = _config(mode, gate_chi2=25.0)
    _, out = _run_bank(config, y, u)
    w = (config.window_q, config.window_r) if mode == "adaptive" else (0, 0)
    f = kalman_filter(y, u, DT, X1, np.diag([1e-4, 1e-2]), np.diag([1e-12, 1e-6]),
                      1e-6, gate_chi2=25.0, window_q=w[0], window_r=w[1],
                      r_floor=1e-6)   # r_floor: initial, the config's R
    _check_against(out, f)
    assert out["measurement_valid"][300, 1] == 0.0 and out["measurement_valid"].sum() == 1196
    if mode == "adaptive":
        # noise_covariance after tick k = the values used at tick k + 1.
        np.testing.assert_allclose(out["noise_covariance"][:-1].reshape(-1, N, 4),
                                   f.noise_covariance[1:], rtol=1e-12, atol=0)
    else:
        np.testing.assert_array_equal(out["noise_covariance"][-1],
                                      np.tile([1e-12, 0.0, 1e-6, 1e-6], N))


def _encoder_velocity(T, seed):
    """q̇_l plus a 'deflection rate' that rings after t = 0.15 s and calms, with NaN gaps."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    v = -2 * np.pi * 0.7 * np.sin(2 * np.pi * 0.7 * t)[:, None] * AMPLITUDE
    ring = 0.02 * np.exp(-(t - 0.15) / 0.05) * np.sin(2 * np.pi * 20 * t) * (t > 0.15)
    z = v + ring[:, None] + rng.normal(scale=1e-4, size=v.shape)
    z[[0, 90, 91, 250], [0, 1, 1, 2]] = np.nan
    return z


VELOCITY_NOISE = (2.0, 0.5, 0.13, 1e-3, 25.0)   # KkfConfig's defaults


@pytest.mark.parametrize("mode", ["fixed", "adaptive"])
def test_bank_with_the_encoder_velocity_equals_the_batch_pass(mode):
    y, u = _data(400, seed=4)
    y[[50, 200], [0, 2]] = np.nan
    z_v = _encoder_velocity(400, seed=5)
    z_v[300, 0] += 5.0   # an encoder glitch's spike: gated
    config = _config(mode)
    assert config.use_motor_velocity  # the default
    _, out = _run_bank(config, y, u, z_v)
    w = (config.window_q, config.window_r) if mode == "adaptive" else (0, 0)
    f = kalman_filter(y, u, DT, X1, np.diag([1e-4, 1e-2]), np.diag([1e-12, 1e-6]), 1e-6,
                      window_q=w[0], window_r=w[1], r_floor=1e-6, motor_velocity=z_v,
                      velocity_noise=VELOCITY_NOISE)
    _check_against(out, f)
    # ... and it changes the estimate; with use_motor_velocity off the input is ignored.
    plain = kalman_filter(y, u, DT, X1, np.diag([1e-4, 1e-2]), np.diag([1e-12, 1e-6]), 1e-6,
                          window_q=w[0], window_r=w[1], r_floor=1e-6)
    assert np.abs(plain.x_filt[:, :, 1] - f.x_filt[:, :, 1]).max() > 1e-3
    _, off = _run_bank(_config(mode, use_motor_velocity=False), y, u, z_v)
    _check_against(off, plain)
    # The spike was rejected: the same as a missing sample (neither taken nor tracked); with
    # the gate off it is tracked, and the raised noise keeps the filter off the encoder after.
    def run(z, noise):
        return kalman_filter(y, u, DT, X1, np.diag([1e-4, 1e-2]), np.diag([1e-12, 1e-6]),
                             1e-6, window_q=w[0], window_r=w[1], r_floor=1e-6,
                             motor_velocity=z, velocity_noise=noise).x_filt
    missing = z_v.copy()
    missing[300, 0] = np.nan
    np.testing.assert_array_equal(f.x_filt, run(missing, VELOCITY_NOISE))
    ungated = run(z_v, VELOCITY_NOISE[:4] + (0.0,))
    assert np.abs(ungated[301:, 0] - f.x_filt[301:, 0]).max() > 1e-4


def test_static_start_with_the_encoder_velocity_matches_the_batch_pass():
    y, u = _data(500, seed=6)
    y[:200] = 0.1 + np.random.default_rng(11).normal(scale=1e-3, size=(200, N))
    u[:200] = np.random.default_rng(12).normal(scale=0.3, size=(200, N))
    z_v = _encoder_velocity(500, seed=7)
    config = KkfConfig(initial="static", static_duration_s=0.2)
    kkf, out = _run_bank(config, y, u, z_v)
    ns = kkf.static_samples
    x1, P1, Q, R = initial_conditions_from_static(y, u, DT, static_samples=ns)
    mask = np.zeros((len(y) - ns + 1, N), bool)
    mask[0] = True
    f = kalman_filter(y[ns - 1:], u[ns - 1:], DT, x1, P1, Q, R, mask=mask,
                      window_q=config.window_q, window_r=config.window_r, r_floor=R,
                      motor_velocity=z_v[ns - 1:], velocity_noise=VELOCITY_NOISE)
    _check_against({k: v[ns:] for k, v in out.items()}, f, skip=1)


def test_the_encoder_velocity_holds_the_velocity_at_rest_and_lets_go_in_motion():
    """At rest the filter's velocity is the integrated input noise held only by y; with the
    encoder's velocity (a deflection rate of zero) it follows that. When the deflection
    starts to ring, the tracked noise rises and the filter leaves the encoder velocity for
    the model again; until it has risen (the attack time, 0.13 s) it follows the ringing:
    over the first 0.3 s 12.6 against 5.3 mrad/s without it (the cost at a move's start,
    docs/online_filter.md)."""
    T = 3000
    rng = np.random.default_rng(8)
    t = np.arange(T) * DT
    q_l = np.zeros((T, 1))
    v_l = np.zeros((T, 1))
    y = q_l + rng.normal(scale=3e-5, size=(T, 1))
    u = rng.normal(scale=2.0, size=(T, 1))
    # From 2 s the encoder (motor side) rings against the resting link: a deflection rate.
    ring = np.where(t >= 2.0, 0.05 * np.sin(2 * np.pi * 15 * t), 0.0)[:, None]
    z_v = v_l + ring
    kw = dict(window_q=500, window_r=500, r_floor=9e-10)
    x1, P1, Q = np.zeros(2), np.diag([9e-10, 4e-6]), np.diag([1e-12, 4e-6])
    plain = kalman_filter(y, u, DT, x1, P1, Q, 9e-10, **kw)
    fused = kalman_filter(y, u, DT, x1, P1, Q, 9e-10, **kw, motor_velocity=z_v,
                          velocity_noise=VELOCITY_NOISE)
    rest = (t > 0.5) & (t < 2.0)
    ringing = t > 2.3
    rms = lambda f, sel: np.sqrt(np.mean((f.x_filt[sel, 0, 1] - v_l[sel, 0]) ** 2))  # noqa
    # Measured 1.0 against 4.8 mrad/s: the floor (2 x 1 mrad/s) is what is left.
    assert rms(fused, rest) < 0.25 * rms(plain, rest)
    # The ringing (35 mrad/s RMS) is the encoder's, not the link's: it is let go, and the
    # filter is as good as without it (measured 5.4 against 5.1 mrad/s).
    assert rms(fused, ringing) < 1.1 * rms(plain, ringing)
    P = fused.P_filt
    assert np.allclose(P, P.transpose(0, 1, 3, 2))
    assert (np.linalg.eigvalsh(P) > 0).all()


def test_bad_velocity_noise_settings_are_refused_naming_them():
    for name, bad in (("use_motor_velocity", 1), ("velocity_noise_scale", 0.0),
                      ("velocity_noise_window_s", [0.5]), ("velocity_noise_attack_s", -1.0),
                      ("velocity_noise_floor", True), ("velocity_gate_chi2", True),
                      ("velocity_gate_chi2", [25.0]), ("velocity_gate_chi2", -1.0),
                      ("velocity_gate_chi2", float("nan"))):
        with pytest.raises(ConfigError, match=name):
            KkfConfig(**{name: bad}).validate("kkf")
    y, u = _data(50)
    for noise, match in ((None, "velocity_noise must be"), ((2.0, 0.5, 0.13), "must be"),
                         (2.0, "must be"), ((2.0, 0.5, 0.0, 1e-3, 25.0), r"\[attack_s\]"),
                         ((2.0, 0.5, 0.13, 1e-3, -1.0), r"\[gate\]"),
                         ((2.0, 0.5, 0.13, float("nan"), 25.0), r"\[floor\]")):
        with pytest.raises(ConfigError, match=match):
            kalman_filter(y, u, DT, X1, np.eye(2), np.eye(2), 1.0, motor_velocity=y,
                          velocity_noise=noise)
    with pytest.raises(ConfigError, match="without motor_velocity"):
        kalman_filter(y, u, DT, X1, np.eye(2), np.eye(2), 1.0, velocity_noise=VELOCITY_NOISE)


def test_adaptive_bank_equals_plain_numpy_transcription_of_the_paper():
    y, u = _data(300, seed=1)
    config = _config("adaptive", r_floor="none")
    _, out = _run_bank(config, y, u)
    A = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([0.5 * DT * DT, DT])
    C = np.array([[1.0, 0.0]])
    for j in range(N):
        x, P = X1[j].copy(), np.diag([1e-4, 1e-2])
        Q, R = np.diag([1e-12, 1e-6]), 1e-6
        for k in range(len(y)):
            if k > 0:
                x_prev, P_prev = x, P
                xp = A @ x + B * u[k - 1, j]                                   # (19a)
                Pp = A @ P @ A.T + Q                                        # (19b)
            else:
                xp, Pp = x, P
            K = Pp @ C.T / (C @ Pp @ C.T + R)                               # (19c)
            x = xp + (K * (y[k, j] - xp[0])).ravel()                        # (19d)
            P = Pp - K @ C @ Pp                                             # (19e)
            if k > 0:
                Pc = (np.eye(2) - K @ C) @ A @ P_prev                       # (19f)
                r = x - A @ x_prev - B * u[k - 1, j]
                Qo = np.outer(r, r) + P - A @ Pc.T - Pc @ A.T + A @ P_prev @ A.T  # (24a)
                Ro = (y[k, j] - x[0]) ** 2 + P[0, 0]                        # (24b)
                Q = (1 - 1 / 50) * Q + Qo / 50                              # (25a)
                R = (1 - 1 / 80) * R + Ro / 80                              # (25b)
            np.testing.assert_allclose(out["q_estimate"][k, j], x[0], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(out["v_estimate"][k, j], x[1], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(out["noise_covariance"][-1, 4 * j:4 * j + 4],
                                   [Q[0, 0], Q[0, 1], Q[1, 1], R], rtol=1e-7)


@pytest.mark.parametrize("r_floor", ["initial", "none"])
def test_the_r_floor_holds_r_at_its_initial_value(r_floor):
    # y far less noisy than the config's R says: (24b) drives R down towards y's noise; the
    # floor stops it at the initial R, and the bank equals the batch pass either way
    y, u = _data(600, seed=4)
    config = _config("adaptive", r_floor=r_floor)
    _, out = _run_bank(config, y, u)
    R = out["noise_covariance"].reshape(-1, N, 4)[:, :, 3]
    f = kalman_filter(y, u, DT, X1, np.diag([1e-4, 1e-2]), np.diag([1e-12, 1e-6]), 1e-6,
                      window_q=50, window_r=80, r_floor=1e-6 if r_floor == "initial" else None)
    _check_against(out, f)
    if r_floor == "initial":
        assert R.min() == 1e-6 and np.mean(R == 1e-6) > 0.5   # it binds
    else:
        # the paper's rule: R drifts below y's own noise (1e-6); measured 0.46-0.51e-6
        assert R[-1].max() < 0.6e-6


@pytest.mark.parametrize("mode", ["fixed", "adaptive"])
def test_static_start_matches_remark_1_and_batch(mode):
    y, u = _data(500, seed=2)
    y[:200] = 0.1 + np.random.default_rng(9).normal(scale=1e-3, size=(200, N))
    u[:200] = np.random.default_rng(10).normal(scale=0.3, size=(200, N))
    y[[260, 300, 301], [0, 1, 1]] = np.nan  # gaps after the warm-up (adaptive: Q skips)
    config = KkfConfig(mode=mode, initial="static", static_duration_s=0.2)
    kkf, out = _run_bank(config, y, u)
    ns = kkf.static_samples
    assert ns == 200
    x1, P1, Q, R = initial_conditions_from_static(y, u, DT, static_samples=ns)
    # The last static sample plays the masked first sample of the batch pass.
    mask = np.zeros((len(y) - ns + 1, N), bool)
    mask[0] = True
    w = (config.window_q, config.window_r) if mode == "adaptive" else (0, 0)
    f = kalman_filter(y[ns - 1:], u[ns - 1:], DT, x1, P1, Q, R, mask=mask, window_q=w[0],
                      window_r=w[1], r_floor=R)   # r_floor: initial, Remark 1's R
    # During the warm-up the bank outputs the running mean with zero velocity.
    np.testing.assert_allclose(out["q_estimate"][:ns], np.cumsum(y[:ns], 0) /
                               np.arange(1, ns + 1)[:, None], rtol=1e-12)
    np.testing.assert_array_equal(out["v_estimate"][:ns], 0.0)
    _check_against({k: v[ns:] for k, v in out.items()}, f, skip=1)
    if mode == "fixed":
        np.testing.assert_allclose(out["noise_covariance"][-1].reshape(N, 4)[:, 3], R,
                                   rtol=1e-12)
    else:  # noise_covariance after tick k = the values used at tick k + 1
        np.testing.assert_allclose(out["noise_covariance"][ns:-1].reshape(-1, N, 4),
                                   f.noise_covariance[2:], rtol=1e-12, atol=0)


def test_bank_outputs_are_state_so_it_closes_a_loop():
    """q_estimate fed back into q_rough: no algebraic loop because outputs are state."""
    builder = DiagramBuilder()
    kkf = AddKinematicKalmanFilterBank(builder, num_joints=2, time_step=DT,
                                       config=KkfConfig(mode="fixed", initial="config",
                                                        P1=[[1, 0, 1]] * 2,
                                                        Q=[[1e-6, 0, 1e-4]] * 2, R=[1e-4] * 2))
    builder.Connect(kkf.GetOutputPort("q_estimate"), kkf.GetInputPort("q_rough"))
    builder.Connect(kkf.GetOutputPort("v_estimate"), kkf.GetInputPort("a_estimate"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.01)
    for i in range(kkf.num_input_ports()):
        for o in range(kkf.num_output_ports()):
            assert not kkf.HasDirectFeedthrough(i, o)
    assert kkf.get_name() == "kkf"


def test_config_validation_and_yaml():
    config = load_config(KkfConfig, data="mode: fixed\ninitial: config\nR: [1e-6]\n"
                                         "P1: [[1, 0, 1]]\nQ: [[1e-9, 0, 1e-6]]\n")
    assert config.mode == "fixed"
    with pytest.raises(ConfigError, match="kkf.mode"):
        KkfConfig(mode="sometimes").validate("kkf")
    with pytest.raises(ConfigError, match="kkf.window_q"):
        KkfConfig(window_q=0).validate("kkf")
    with pytest.raises(ConfigError, match=r"kkf.Q\[0\] must be positive definite"):
        KkfConfig(initial="config", R=[1.0], P1=[[1, 0, 1]], Q=[[1, 2, 1]]).validate("kkf")
    with pytest.raises(ConfigError, match="kkf.P1 must have 1 rows"):
        KkfConfig(initial="config", R=[1.0], P1=[], Q=[[1, 0, 1]]).validate("kkf")
    with pytest.raises(ConfigError, match="kkf.R must have 2 entries"):
        AddKinematicKalmanFilterBank(DiagramBuilder(), num_joints=2, time_step=DT,
                                     config=KkfConfig(initial="config", R=[1.0],
                                                      P1=[[1, 0, 1]], Q=[[1, 0, 1]]))


def test_a_bad_r_floor_is_refused_naming_it():
    y, u = _data(20)
    with pytest.raises(ConfigError, match="r_floor"):
        KkfConfig(r_floor="static").validate("kkf")
    for bad in ([1e-6, 1e-6], [-1.0], [np.nan]):
        with pytest.raises(ConfigError, match="r_floor"):
            kalman_filter(y, u, DT, X1, np.diag([1e-4, 1e-2]), np.diag([1e-12, 1e-6]), 1e-6,
                          window_r=5, r_floor=bad)
