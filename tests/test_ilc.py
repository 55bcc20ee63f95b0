"""ILC in joint space: the two-mass model against a state-space solve, the Q and L operators
against scipy, learning on an independent linear simulation, and short closed-loop studies on
the simulated elastic robot: on the nominal robot (``ideal``) the estimate learner converges
to within a factor of the oracle and the motor learner does not help; on the ``realistic``
robot the estimate learner still converges and beats the motor learner, but not to the
oracle (its estimate carries the robot's errors); a bad gain is stopped."""


import dataclasses as dc

import numpy as np
import pytest
from scipy import signal

from drake_jointest.control.controller import (
    ControllerConfig,
    MotorSideController,
    design_gains,
)
from drake_jointest.control.ilc import IlcConfig, JointIlc, two_mass_response
from drake_jointest.control.trajectory import MakeSquarePathTrajectory, SquarePathConfig
from drake_jointest.estimators.prefilter import zero_phase_lowpass
from drake_jointest.experiments.ilc import run_ilc
from drake_jointest.plant.drives import load_drive_parameters
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.station.scenario import (
    SCENARIOS_DIR,
    Scenario,
    load_scenario,
    randomized,
)
from drake_jointest.validation import ConfigError

H = 1e-3
Q_SQUARE = np.array([0.0, 0.3, -0.3, 0.0, -1.27, 0.0])


@pytest.fixture(scope="module")
def rigid():
    return MakeRigidRobot("fanuc_m16ib20")


@pytest.fixture(scope="module")
def drives():
    return load_drive_parameters("fanuc_m16ib20")


@pytest.fixture(scope="module")
def gains(rigid, drives):
    return design_gains(ControllerConfig(), robot=rigid, drives=drives, q_nominal=Q_SQUARE)


def link_inertia(rigid, q):
    context = rigid.plant.CreateDefaultContext()
    rigid.plant.SetPositions(context, q)
    return np.diag(rigid.plant.CalcMassMatrix(context))


def state_space(j, drives, gains, M):
    """Joint j's two-mass model under the PD in state space, x = [θ, θ̇, q_l, q̇_l], input
    Δq and Δq̇ (the controller gets both), outputs q_l and θ (link-side units)."""
    d = drives.arrays()
    N2 = d["gear_ratio"][j] ** 2
    Jr, Dm = N2 * d["motor_inertia"][j], N2 * d["motor_damping"][j]
    K, DJ, Dl = d["joint_stiffness"][j], d["joint_damping"][j], d["load_damping"][j]
    kp, kd = N2 * gains.kp[j], N2 * gains.kd[j]
    A = np.array([[0, 1, 0, 0],
                  [-(kp + K) / Jr, -(kd + Dm + DJ) / Jr, K / Jr, DJ / Jr],
                  [0, 0, 0, 1],
                  [K / M[j], DJ / M[j], -K / M[j], -(DJ + Dl) / M[j]]])
    B = np.array([[0, 0], [kp / Jr, kd / Jr], [0, 0], [0, 0]])
    C = np.array([[0, 0, 1, 0], [1, 0, 0, 0]])
    return A, B, C


def test_two_mass_response_matches_state_space(rigid, drives, gains):
    M = link_inertia(rigid, Q_SQUARE)
    f = np.array([0.0, 1.0, 7.0, 12.0, 20.0, 45.0])
    s = 2j * np.pi * f
    T_load = two_mass_response(s, drives=drives, gains=gains, link_inertia=M, channel="load")
    T_motor = two_mass_response(s, drives=drives, gains=gains, link_inertia=M,
                                channel="motor")
    for j in range(6):
        A, B, C = state_space(j, drives, gains, M)
        for k, sk in enumerate(s):
            G = C @ np.linalg.solve(sk * np.eye(4) - A, B)  # columns: Δq, Δq̇ inputs
            G = G[:, 0] + sk * G[:, 1]                     # Δq̇ = s Δq
            assert T_load[k, j] == pytest.approx(G[0], rel=1e-9)
            assert T_motor[k, j] == pytest.approx(G[1], rel=1e-9)
    assert np.allclose(T_load[0], 1.0) and np.allclose(T_motor[0], 1.0)


def make_ilc(rigid, drives, gains, **changes):
    return JointIlc(config=IlcConfig(**changes), robot=rigid, drives=drives, gains=gains,
                    q_nominal=Q_SQUARE, time_step=H)


def bump(T, center, width):
    t = np.arange(T) * H
    return np.exp(-0.5 * ((t - center) / width) ** 2)


def test_q_filter_equals_forward_backward_butterworth(rigid, drives, gains):
    ilc = make_ilc(rigid, drives, gains, learning_law="p_type", gain=1.0, lead_s=0.0,
                   q_cutoff_hz=15.0, q_order=2)
    T = 3000
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.standard_normal((T, 6)), axis=0) * 1e-4 * bump(T, 1.5, 0.5)[:, None]
    out = ilc.update(u, np.zeros_like(u))
    ref = zero_phase_lowpass(u, cutoff_hz=15.0, sample_rate_hz=1.0 / H, order=2)
    # Interior: the FFT's |B|² and scipy's filtfilt agree up to the bilinear warping.
    interior = slice(300, T - 300)
    assert np.max(np.abs(out[interior] - ref[interior])) < 2e-3 * np.max(np.abs(u))


def test_p_type_learner_is_a_time_shift(rigid, drives, gains):
    ilc = make_ilc(rigid, drives, gains, learning_law="p_type", gain=0.5, lead_s=0.02,
                   q_cutoff_hz=400.0, q_order=8)
    T = 2000
    e = np.repeat(bump(T, 1.0, 0.05)[:, None], 6, axis=1)
    u_next = ilc.update(np.zeros_like(e), e)
    expected = 0.5 * np.repeat(bump(T, 1.0 - 0.02, 0.05)[:, None], 6, axis=1)
    assert np.max(np.abs(u_next - expected)) < 1e-3


def test_model_inverse_learns_on_an_independent_linear_simulation(rigid, drives, gains):
    """The plant is scipy's lsim of the state-space model (not the FFT model), with the
    reference r the learner must make q_l follow; gain 0.7 contracts the error ~0.3x per
    trial inside the Q band."""
    M = link_inertia(rigid, Q_SQUARE)
    ilc = make_ilc(rigid, drives, gains, gain=0.7, q_cutoff_hz=15.0, loop_delay_s=0.0)
    T = 2500
    t = np.arange(T) * H
    r = 1e-3 * (np.clip((t - 0.5) / 0.6, 0, 1) ** 3 * (10 - 15 * np.clip((t - 0.5) / 0.6, 0, 1)
                + 6 * np.clip((t - 0.5) / 0.6, 0, 1) ** 2))
    systems = [signal.StateSpace(*state_space(j, drives, gains, M)[:2],
                                 state_space(j, drives, gains, M)[2][:1], np.zeros((1, 2)))
               for j in range(6)]

    def trial(u):
        y = np.empty((T, 6))
        for j in range(6):
            x = r + u[:, j]
            _, y[:, j], _ = signal.lsim(systems[j], np.column_stack([x, np.gradient(x, H)]), t)
        return np.tile(r[:, None], (1, 6)) - y

    u = np.zeros((T, 6))
    errors = []
    for _ in range(4):
        e = trial(u)
        errors.append(np.sqrt(np.mean(e**2, axis=0)))
        u = ilc.update(u, e)
    errors = np.array(errors)
    assert np.all(errors[1] < 0.45 * errors[0])
    assert np.all(errors[3] < 0.1 * errors[0])


def test_config_is_validated():
    with pytest.raises(ConfigError, match="ilc.learning_law"):
        IlcConfig(learning_law="d_type").validate()
    with pytest.raises(ConfigError, match="ilc.gain"):
        IlcConfig(gain=0.0).validate()
    with pytest.raises(ConfigError, match="ilc.q_cutoff_hz"):
        IlcConfig(q_cutoff_hz=600.0).validate(sample_rate_hz=1000.0)
    with pytest.raises(ConfigError, match="ilc.divergence_ratio"):
        IlcConfig(divergence_ratio=1.0).validate()


def test_reference_offset_shifts_the_motor_reference(rigid, drives):
    trajectory = MakeSquarePathTrajectory(
        SquarePathConfig(static_time=0.02, corner_dwell=0.02, final_hold=0.02), robot=rigid,
        time_step=H)
    t = trajectory.t
    dq = np.outer(1e-3 * t**2, np.arange(1, 7))       # Δq̇ = 2e-3 t j, Δq̈ = 2e-3 j
    plain = MotorSideController(robot=rigid, drives=drives, config=ControllerConfig(),
                                trajectory=trajectory).table
    shifted = MotorSideController(robot=rigid, drives=drives, config=ControllerConfig(),
                                  trajectory=trajectory, reference_offset=dq).table
    N = np.asarray(drives.gear_ratio)
    diff = shifted.motor_reference - plain.motor_reference
    assert np.allclose(diff[:, :6], N * dq, rtol=0, atol=1e-12)
    assert np.allclose(diff[1:-1, 6:12], N * np.outer(2e-3 * t, np.arange(1, 7))[1:-1],
                       atol=1e-9)
    assert np.allclose(diff[2:-2, 12:], N * 2e-3 * np.arange(1, 7), atol=1e-6)
    assert np.array_equal(shifted.feedforward, plain.feedforward)
    with pytest.raises(ConfigError, match="reference_offset must have shape"):
        MotorSideController(robot=rigid, drives=drives, config=ControllerConfig(),
                            trajectory=trajectory, reference_offset=dq[:-1])


SHORT_PATH = SquarePathConfig(static_time=0.5, corner_dwell=0.3, final_hold=0.6)
SHORT = dc.replace(load_scenario("ideal"), trajectory=SHORT_PATH)


def realistic_scenario() -> Scenario:
    """The shipped realistic robot; until its file exists, the draw the file will hold."""
    if (SCENARIOS_DIR / "realistic.yaml").exists():
        return load_scenario("realistic")
    return randomized(load_scenario("ideal"), robot_seed=2026)


def test_ilc_with_the_estimate_converges_and_the_motor_learner_does_not():
    """On the nominal robot, where the estimator's model is the robot."""
    result = run_ilc(SHORT, config=IlcConfig(trials=4))
    h = result.histories
    for name in h:
        assert h[name].status == "ok" and len(h[name].tcp_rms_mm) == 4
    est, oracle, motor = (h[x].tcp_rms_mm for x in ("estimate", "oracle", "motor"))
    assert est[0] == oracle[0] == motor[0]              # trial 0 is shared
    assert est[1] < est[0] and est[2] < est[1] and est[3] < est[2]
    assert est[3] < 0.5 * est[0]
    assert est[3] < 1.5 * oracle[3]
    # The motor learner drives its own (motor) error down but leaves the load-side error.
    assert h["motor"].own_rms_mm[3] < 0.6 * h["motor"].own_rms_mm[0]
    assert motor[3] > 0.8 * motor[0]


def test_on_the_realistic_robot_the_estimate_learner_still_converges():
    """The learner knows only the nominal model, the robot has drawn errors. What holds: the
    estimate learner's true error falls every trial, to under half of trial 0 and of what the
    motor learner leaves; the motor learner again fixes only its own channel. What does not
    hold (so it is not asserted): the estimate learner within 1.5x of the oracle (2.8x here,
    3.4x after 10 trials of the whole path): it learns the KKF-Offline estimate's error."""
    result = run_ilc(dc.replace(realistic_scenario(), trajectory=SHORT_PATH),
                     config=IlcConfig(trials=4), learners=("estimate", "motor"))
    h = result.histories
    for name in h:
        assert h[name].status == "ok" and len(h[name].tcp_rms_mm) == 4
    est, motor = h["estimate"].tcp_rms_mm, h["motor"].tcp_rms_mm
    assert est[1] < est[0] and est[2] < est[1] and est[3] < est[2]
    assert est[3] < 0.5 * est[0]
    assert est[3] < 0.5 * motor[3]
    assert h["motor"].own_rms_mm[3] < 0.6 * h["motor"].own_rms_mm[0]
    assert motor[3] > 0.8 * motor[0]


def test_a_diverging_learner_is_stopped_with_a_message():
    # |1 − γ| = 2 with the model inverse: the error doubles per trial.
    result = run_ilc(SHORT, config=IlcConfig(gain=3.0, trials=6), learners=("oracle",))
    h = result.histories["oracle"]
    assert h.status == "diverged"
    assert len(h.tcp_rms_mm) < 6
    assert np.all(np.isfinite(h.tcp_rms_mm))
    assert "diverged at trial" in h.message and "ilc.gain" in h.message
    assert result.as_json()["status"]["oracle"] == "diverged"
