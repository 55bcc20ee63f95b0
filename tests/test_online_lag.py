"""Issue #15 part 2: where the online prefilter acts (``online_prefilter.mode``).

The deflection mode is checked against an independent computation: the estimator's unfiltered
path on a log whose channels were filtered beforehand by ``scipy.signal.sosfilt`` gives δ̂_f,
and the deflection mode must publish N⁻¹q_m − δ̂_f (the paper mode that run's q̂_l° itself).
"""

import dataclasses as dc

import numpy as np
import pytest
from scipy import signal

from drake_jointest.config import load_config
from drake_jointest.estimators.load_side import EstimatorConfig, PrefilterConfig
from drake_jointest.logs.format import Log
from drake_jointest.station.estimation_diagram import (
    configure_for_log,
    estimate_from_log,
)
from drake_jointest.validation import ConfigError

FILTERED = ("motor_position", "motor_torque", "ee_accel")
SAMPLES = 1500  # the 0.5 s static start and 1 s of motion


def _head(log: Log, k: int = SAMPLES) -> Log:
    return Log(t=log.t[:k].copy(), channels={c: v[:k].copy() for c, v in log.channels.items()},
               meta=log.meta)


def _prefiltered(log: Log, cutoff_hz: float = 100.0) -> Log:
    """The sensor channels through the causal Butterworth, started in steady state at the
    first sample (what the estimator's filter does), by scipy alone."""
    sos = signal.butter(2, cutoff_hz, fs=1.0 / log.sample_period, output="sos")
    channels = dict(log.channels)
    for name in FILTERED:
        x = log.channels[name]
        zi = signal.sosfilt_zi(sos)[:, :, None] * x[0][None, None, :]
        channels[name] = signal.sosfilt(sos, x, axis=0, zi=zi)[0]
    return Log(t=log.t, channels=channels, meta=log.meta)


def _config(mode: str) -> EstimatorConfig:
    return EstimatorConfig(online_prefilter=PrefilterConfig(mode=mode))


@pytest.fixture(scope="module")
def short_log(square_path_log):
    return _head(square_path_log)


@pytest.fixture(scope="module")
def reference(short_log):
    """The unfiltered path on the scipy-filtered log: q̂_l° = N⁻¹q_m,f − δ̂_f."""
    return estimate_from_log(_prefiltered(short_log), EstimatorConfig(), prefilter=False).outputs


def test_paper_mode_is_the_rough_estimate_of_the_filtered_signals(short_log, reference):
    out = estimate_from_log(short_log, _config("paper"), prefilter=True).outputs
    np.testing.assert_allclose(out["q_rough"], reference["q_rough"], rtol=0, atol=1e-12)


def test_deflection_mode_puts_the_unfiltered_encoder_back(short_log, reference):
    config, _ = configure_for_log(EstimatorConfig(), short_log)
    inv_N = 1.0 / np.asarray(config.nominal_drives().gear_ratio, float)
    q_m, q_mf = (log.channels["motor_position"] for log in (short_log,
                                                            _prefiltered(short_log)))
    delta_f = inv_N * q_mf - reference["q_rough"]
    expected = inv_N * q_m - delta_f
    out = estimate_from_log(short_log, _config("deflection"), prefilter=True).outputs
    np.testing.assert_allclose(out["q_rough"], expected, rtol=0, atol=1e-12)
    # q̂̇_l° is the Euler difference of the published q̂_l° (eq. 3), the first sample at rest.
    v = np.diff(out["q_rough"], axis=0) / short_log.sample_period
    np.testing.assert_allclose(out["v_rough"][1:], v, rtol=0, atol=1e-6)
    # The moving robot makes the two modes differ by the filter's lag of N⁻¹q_m.
    paper = estimate_from_log(short_log, _config("paper"), prefilter=True).outputs
    assert np.abs(out["q_rough"] - paper["q_rough"]).max() > 1e-5


@pytest.mark.parametrize("mode", ["deflection", "paper"])
def test_causal_and_one_sample_after_its_sensor_sample(short_log, mode):
    """A change of sensor sample k changes row k of every estimate (published at tick k+1,
    the estimator's latency of one sample) and no row before it."""
    k = 1000
    base = estimate_from_log(short_log, _config(mode), prefilter=True).outputs
    bumped = _head(short_log)
    bumped.channels["motor_position"][k:] += 1e-3
    bumped.channels["ee_accel"][k:] += 0.5
    out = estimate_from_log(bumped, _config(mode), prefilter=True).outputs
    for name in ("q_rough", "q_estimate", "v_estimate", "a_estimate"):
        np.testing.assert_array_equal(out[name][:k], base[name][:k], err_msg=name)
        assert np.abs(out[name][k] - base[name][k]).max() > 0.0, name


def test_yaml_keys_stay_backward_compatible():
    old = load_config(EstimatorConfig, data="online_prefilter:\n  cutoff_hz: 100.0\n"
                                            "  order: 2\n")
    assert old.online_prefilter.mode == "deflection"
    paper = load_config(EstimatorConfig, data="online_prefilter: {mode: paper}\n")
    assert paper.online_prefilter.mode == "paper" and paper.online_prefilter.cutoff_hz == 100.0
    with pytest.raises(ConfigError, match=r"online_prefilter\.mode.*'literal'"):
        dc.replace(EstimatorConfig(), online_prefilter=PrefilterConfig(mode="literal")
                   ).validate("estimator")


# ------------------------------------------------- the motor-side IDK prior (wrist joints)
def test_leverage_is_the_diagonal_of_the_row_space_projection():
    """L_jj against numpy's projection Aᵀ(AAᵀ)⁻¹A; the leverages of a rank-3 constraint sum
    to 3 (the trace of a projection is its rank)."""
    from drake_jointest.estimators.idk import constraint_leverage

    rng = np.random.default_rng(7)
    for _ in range(5):
        A = rng.normal(size=(3, 6)) * rng.uniform(0.05, 1.0, size=6)
        expected = np.diag(A.T @ np.linalg.solve(A @ A.T, A))
        out = np.empty(6)
        constraint_leverage(A, 1e-12, 1e-12, 0, out)   # no damping at this conditioning
        np.testing.assert_allclose(out, expected, rtol=0, atol=1e-12)
        assert out.sum() == pytest.approx(3.0, abs=1e-12)


def _align(on: bool, velocity: bool = True) -> EstimatorConfig:
    config = EstimatorConfig(online_prefilter=PrefilterConfig(align_accelerometer_joints=on))
    return dc.replace(config, kkf=dc.replace(config.kkf, use_motor_velocity=velocity))


def test_motor_side_prior_changes_only_the_kkf_input_of_low_leverage_joints(short_log):
    """The stage outputs (q̂_l°, q̂̇_l°, q̂̈_l) do not depend on the option; J1-J3 (leverage
    0.9+ on this arm) keep their KKF input when the accelerometer joints are not aligned, so
    their estimates are identical; the wrist's differ."""
    on = estimate_from_log(short_log, _align(False), prefilter=True).outputs
    off = estimate_from_log(short_log, EstimatorConfig(online_prefilter=PrefilterConfig(
        motor_side_prior_leverage=0.0)), prefilter=True).outputs
    for name in ("q_rough", "v_rough", "a_estimate"):
        np.testing.assert_array_equal(on[name], off[name], err_msg=name)
    for name in ("q_estimate", "v_estimate"):
        np.testing.assert_array_equal(on[name][:, :3], off[name][:, :3], err_msg=name)
        assert (np.abs(on[name][:, 3:] - off[name][:, 3:]).max(axis=0) > 0.0).all(), name


# ------------------------------------------- the joints the accelerometer constrains (J1-J3)
@pytest.fixture(scope="module")
def aligned(short_log):
    return (estimate_from_log(short_log, _align(True), prefilter=True).outputs,
            estimate_from_log(short_log, _align(False), prefilter=True).outputs)


@pytest.fixture(scope="module")
def aligned_y_only(short_log):
    """Aligned, the KKF without the encoder velocity: its posterior is the y update's."""
    return estimate_from_log(short_log, _align(True, velocity=False), prefilter=True).outputs


def _published_delays(short_log, d=3):
    """N⁻¹q_m, its Euler difference, both d samples late, and the joints the aligned KKF
    delays (J1-J3 on this arm)."""
    config, _ = configure_for_log(EstimatorConfig(), short_log)
    inv_N = 1.0 / np.asarray(config.nominal_drives().gear_ratio, float)
    h = short_log.sample_period
    q_m = short_log.channels["motor_position"] * inv_N
    v_m = np.diff(q_m, axis=0, prepend=q_m[:1]) / h
    late = np.vstack([np.repeat(q_m[:1], d, 0), q_m[:-d]])
    late_v = np.vstack([np.repeat(v_m[:1], d, 0), v_m[:-d]])
    return q_m, v_m, late, late_v, np.array([True, True, True, False, False, False])


def test_alignment_changes_only_the_kkf_of_the_accelerometer_joints(aligned):
    """align_accelerometer_joints leaves every stage output and the wrist's KKF as they are;
    J1-J3's estimates change."""
    on, off = aligned
    for name in ("q_rough", "v_rough", "a_estimate", "idk_residual"):
        np.testing.assert_array_equal(on[name], off[name], err_msg=name)
    for name in ("q_estimate", "v_estimate"):
        np.testing.assert_array_equal(on[name][:, 3:], off[name][:, 3:], err_msg=name)
        assert (np.abs(on[name][:, :3] - off[name][:, :3]).max(axis=0) > 0.0).all(), name


def test_aligned_kkf_reads_the_rough_estimate_three_samples_late(short_log, aligned_y_only):
    """The KKF of J1-J3 updates with y_{k−3} (⌈2.18⌉ samples: the 100 Hz prefilter's group
    delay at 1 kHz), the wrist's with y_k, and J1-J3 publish x̂ brought to sample k: q̂̇ =
    x̂_v + N⁻¹(q̇_m,k − q̇_m,k−3), q̂ = x̂_q + N⁻¹(q_m,k − q_m,k−3) − 3Δt (N⁻¹q̇_m,k−3 − x̂_v)
    (the deflection extrapolated with its rate). Checked on the published outputs alone: in
    the static period x̂ is the running mean of y with zero velocity; after it the update of
    eq. (19d) leaves y − q̂_{k|k} = e (1 − k1) with the gain k1 = P_{k|k,11}/R (R of the tick
    before: the published noise covariance is the one the next tick uses)."""
    on = aligned_y_only
    d, h = 3, short_log.sample_period
    q_m, v_m, late, late_v, delayed = _published_delays(short_log, d)
    dq = np.where(delayed, q_m - late, 0.0)
    dv = np.where(delayed, v_m - late_v, 0.0)
    y = on["q_rough"]
    y_seen = np.where(delayed, np.vstack([np.repeat(y[:1], d, 0), y[:-d]]), y)
    static = 500
    k = np.arange(1, static + 1)[:, None]
    mean = np.cumsum(y_seen[:static], axis=0) / k
    lead = np.where(delayed, d * h * late_v, 0.0)
    np.testing.assert_allclose(on["q_estimate"][:static - 1],
                               (mean + dq[:static] - lead[:static])[:static - 1], rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(on["v_estimate"][:static - 1], dv[:static - 1], rtol=0,
                               atol=1e-12)
    x_v = on["v_estimate"][static + 1:] - dv[static + 1:]
    x_q = (on["q_estimate"][static + 1:] - dq[static + 1:]
           + np.where(delayed, d * h, 0.0) * (late_v[static + 1:] - x_v))
    e = on["kkf_innovation"][static + 1:]
    k1 = on["kkf_covariance"][static + 1:, 0::3] / on["kkf_noise_covariance"][static:-1, 3::4]
    np.testing.assert_allclose(x_q, y_seen[static + 1:] - e * (1.0 - k1), rtol=0, atol=1e-12)
    # Read y_k instead (no delay) and the identity fails on J1-J3 by the motion over 3 samples.
    wrong = y[static + 1:] - e * (1.0 - k1)
    assert (np.abs(x_q - wrong)[:, :3].max(axis=0) > 1e-6).all()


def test_aligned_kkf_takes_the_encoder_velocity_three_samples_late(short_log):
    """With the encoder velocity (the default) the delayed filter of J1-J3 takes N⁻¹q̇_m,k−3,
    the velocity of the sample its y belongs to; the wrist's takes N⁻¹q̇_m,k. Read on the
    fused kernel's own scratch (the velocity it handed the bank this tick)."""
    from drake_jointest.estimators import load_side

    config, _ = configure_for_log(_align(True), short_log)
    core = load_side.LoadSideEstimatorCore(config=config, time_step=short_log.sample_period)
    context = core.CreateDefaultContext()
    Y = context.get_discrete_state(0).get_value().copy()
    X = context.get_discrete_state(1).get_value().copy()
    ints, F = core._kernel_args
    fo = ints[load_side._IF:]
    scratch = slice(int(fo[8]) + 1, int(fo[9]))
    q_m, v_m, late, late_v, delayed = _published_delays(short_log, core.kkf_delay_samples)
    taken = []
    for k in range(600):
        core.step(Y, X, {name: short_log.channels[name][k] for name in core.input_sizes})
        taken.append(F[scratch].copy())
    taken = np.array(taken)
    np.testing.assert_allclose(taken[10:], np.where(delayed, late_v, v_m)[10:600], rtol=0,
                               atol=1e-9)
    assert np.abs(late_v - v_m)[10:600, :3].max() > 1e-4  # the two differ on this path


def test_smoothed_prior_solve_against_numpy(short_log, aligned):
    """The KKF input of J1-J3 (idk._smoothed_prior_solve inside idk_motor_prior_step) is
    a + (I − P)(p_s − p): both solve eq. (15) on the same constraint, P = Aᵀ(AAᵀ)⁻¹A from the
    plant's Jacobian, p = (q̂̇_l° − q̂̇_l,k−1)/Δt the prior of a (eq. 13) and p_s the same with
    the wrist's entries through scipy's sosfilt of the prefilter (steady state at the first
    prior). The kernel is driven here on the estimator's own stage outputs."""
    from drake_jointest.estimators.idk import (
        InverseDifferentialKinematics,
        idk_motor_prior_step,
    )

    on, _ = aligned
    config, _ = configure_for_log(EstimatorConfig(), short_log)
    h = short_log.sample_period
    idk = InverseDifferentialKinematics(config=config.idk, time_step=h, model=config.model)
    args = idk.kernel_arguments()
    f = config.online_prefilter
    sos = signal.butter(f.order, f.cutoff_hz, fs=1.0 / h, output="sos")
    zi = signal.sosfilt_zi(sos)
    inv_N = 1.0 / np.asarray(config.nominal_drives().gear_ratio, float)
    q_m = short_log.channels["motor_position"] * inv_N
    v_m = np.diff(q_m, axis=0, prepend=q_m[:1]) / h
    f_S = np.ascontiguousarray(_prefiltered(short_log).channels["ee_accel"])
    kin = idk.kinematics
    n, k0, k1 = 6, 500, 900   # the first motion
    a_out, u_out, lev = np.zeros(n), np.zeros(n), np.zeros(n)
    v_int, v_int_m, hidden = np.zeros(n), np.zeros(n), np.zeros(2)
    z, y_f, started = np.zeros(2 * sos.shape[0] * n), np.zeros(n), np.zeros(1)
    scratch = [np.zeros(1) for _ in range(5)]
    a, u, p, P, L = [], [], [], [], []
    for k in range(k0, k1):
        q, v = on["q_rough"][k], on["v_rough"][k]
        p.append((v - v_int) / h if hidden[0] else np.zeros(n))  # eq. (12) starts at q̂̇_l°
        idk_motor_prior_step(q, v, v_m[k], f_S[k], True, True, f.motor_side_prior_leverage,
                             a_out, scratch[0], scratch[1], scratch[2], scratch[3], v_int,
                             hidden, scratch[4], u_out, v_int_m, lev, True,
                             np.ascontiguousarray(sos), np.ascontiguousarray(zi), z, y_f,
                             started, *args)
        kin.set_state(q)
        J = kin.Jv_v_WS()
        P.append(J.T @ np.linalg.solve(J @ J.T, J))
        a.append(a_out.copy())
        u.append(u_out.copy())
        L.append(lev.copy())
    p, L = np.array(p), np.array(L)
    high = L[0] >= f.motor_side_prior_leverage
    assert high[:3].all() and not high[3:].any()  # J1-J3 on this arm
    p_s = p.copy()
    p_s[:, ~high] = signal.sosfilt(sos, p[:, ~high], axis=0, zi=zi[:, :, None] * p[0, ~high])[0]
    expected = np.array([a_k + (np.eye(n) - P_k) @ (ps_k - p_k)
                         for a_k, P_k, ps_k, p_k in zip(a, P, p_s, p)])
    u = np.array(u)
    np.testing.assert_allclose(u[:, high], expected[:, high], rtol=1e-9, atol=1e-9)
    # The wrist's prior noise is what the second pass removes: J1-J3's input moves.
    assert (np.abs(u[:, high] - np.array(a)[:, high]).max(axis=0) > 1e-3).all()


def test_align_accelerometer_joints_is_validated():
    assert load_config(EstimatorConfig, data="online_prefilter: {cutoff_hz: 100.0}\n"
                       ).online_prefilter.align_accelerometer_joints is False
    assert load_config(EstimatorConfig, data="online_prefilter: {align_accelerometer_joints: "
                       "true}\n").online_prefilter.align_accelerometer_joints is True
    with pytest.raises(ConfigError, match=r"online_prefilter\.align_accelerometer_joints"):
        dc.replace(EstimatorConfig(), online_prefilter=PrefilterConfig(
            align_accelerometer_joints="yes")).validate("estimator")


def test_motor_side_prior_leverage_is_validated():
    old = load_config(EstimatorConfig, data="online_prefilter: {cutoff_hz: 100.0, order: 2}\n")
    assert old.online_prefilter.motor_side_prior_leverage == 0.5
    with pytest.raises(ConfigError, match=r"online_prefilter\.motor_side_prior_leverage.*1\.5"):
        dc.replace(EstimatorConfig(), online_prefilter=PrefilterConfig(
            motor_side_prior_leverage=1.5)).validate("estimator")


def test_motor_prior_solve_equals_the_general_solve_and_leverage():
    """The shared-factor kernel against :func:`_idk_solve` and the general leverage path (the
    one taken with structural directions dropped), with and without damping."""
    from drake_jointest.estimators.idk import (
        _damped_constrained_lsq,
        _gram_factor,
        _idk_solve,
        _motor_prior_solve,
    )

    rng = np.random.default_rng(3)
    for scale in (1.0, 0.02):  # 0.02: σ_min below ε = 0.05, the damped branch
        A = rng.normal(size=(3, 6)) * scale
        b, v, v_int = rng.normal(size=3), rng.normal(size=6), rng.normal(size=6)
        lev = np.empty(6)
        a = _motor_prior_solve(A, b, v, v_int, 1e3, _gram_factor(A, 0.0025, 0.0025)[1], lev)
        ref, _, s2 = _idk_solve(A, b, v, v_int, 1e3, 0.0025, 0.0025, 0)
        assert (s2 < 0.0025) == (scale < 1.0)
        np.testing.assert_allclose(a, ref, rtol=1e-10, atol=1e-9)
        for j in range(6):
            x, _, _ = _damped_constrained_lsq(A, A[:, j].copy(), np.zeros(6), 0.0025, 0.0025, 0)
            assert lev[j] == pytest.approx(x[j], rel=1e-10, abs=1e-14)
