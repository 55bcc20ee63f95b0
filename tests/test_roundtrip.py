"""Issue 6: the estimator live next to the simulated robot, and the same estimator replayed
from the run's log (npz round trip and a CSV in other units), give the same estimates; and
the fused estimator update equals the chain of the separate stage systems."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput
from scipy import signal
from test_idk import run_core

from drake_jointest.estimators.idk import (
    AddInverseDifferentialKinematics,
    InverseDifferentialKinematics,
)
from drake_jointest.estimators.kkf import AddKinematicKalmanFilterBank
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.estimators.prefilter import butterworth_sos
from drake_jointest.estimators.rough import AddMotorSideRoughEstimator
from drake_jointest.logs.csv_import import CsvChannel, CsvColumnMap, import_csv
from drake_jointest.logs.format import Log, load_log, save_log
from drake_jointest.logs.playback import AddLogPlayback
from drake_jointest.sensors.faults import FaultConfig, apply_faults
from drake_jointest.station.estimation_diagram import (
    LOGGED_OUTPUTS,
    configure_for_scenario,
    estimate_from_log,
    log_sample_grid,
    simulate_with_estimator,
)
from drake_jointest.station.scenario import load_scenario
from drake_jointest.validation import DataError

SENSORS = ("motor_position", "motor_torque", "ee_accel")


@pytest.fixture(scope="module")
def live_run():
    """One second of the square path with the estimator running next to the robot."""
    return simulate_with_estimator(dc.replace(load_scenario("ideal"), duration=1.0),
                                   EstimatorConfig())


def test_live_and_replay_from_the_saved_log_are_equal(live_run, tmp_path):
    loaded = load_log(save_log(tmp_path / "run.npz", live_run.log), required=list(SENSORS))
    for name in SENSORS:
        np.testing.assert_array_equal(loaded.channel(name), live_run.log.channel(name))
    replay = estimate_from_log(loaded, EstimatorConfig())
    np.testing.assert_array_equal(replay.t, live_run.t)
    assert set(replay.outputs) == set(LOGGED_OUTPUTS)
    for name in LOGGED_OUTPUTS:
        live, played = live_run.outputs[name], replay.outputs[name]
        assert played.shape == live.shape == (live_run.t.size, played.shape[1]), name
        np.testing.assert_allclose(played, live, rtol=0, atol=1e-12, err_msg=name)
    # The live estimate is a real estimate (not, e.g., all zeros or held).
    truth = live_run.log.channel("q_load")
    assert np.sqrt(np.mean((live_run.outputs["q_estimate"] - truth) ** 2)) < 1e-3
    assert np.all(live_run.outputs["rough_valid"] == 1.0)


def test_csv_in_other_units_and_column_order_gives_the_same_estimates(live_run, tmp_path):
    """The sensor channels written as CSV in ms, deg, mN*m and g, columns shuffled."""
    log = live_run.log
    n = log.channel("motor_position").shape[1]
    columns = {"acc_z_g": log.channel("ee_accel")[:, 2] / 9.80665}
    for j in reversed(range(n)):
        columns[f"tau{j}_mNm"] = log.channel("motor_torque")[:, j] * 1e3
        columns[f"enc{j}_deg"] = np.degrees(log.channel("motor_position")[:, j])
    columns["acc_x_g"] = log.channel("ee_accel")[:, 0] / 9.80665
    columns["time_ms"] = log.t * 1e3
    columns["acc_y_g"] = log.channel("ee_accel")[:, 1] / 9.80665
    lines = [",".join(columns)] + [",".join(repr(float(c[k])) for c in columns.values())
                                   for k in range(log.t.size)]
    path = tmp_path / "run.csv"
    path.write_text("\n".join(lines) + "\n")
    column_map = CsvColumnMap(time_column="time_ms", time_unit="ms", channels={
        "motor_position": CsvChannel(columns=[f"enc{j}_deg" for j in range(n)], unit="deg"),
        "motor_torque": CsvChannel(columns=[f"tau{j}_mNm" for j in range(n)], unit="mN*m"),
        "ee_accel": CsvChannel(columns=["acc_x_g", "acc_y_g", "acc_z_g"], unit="g")})
    imported = import_csv(path, column_map, required=list(SENSORS), expected_rate_hz=1000.0)
    np.testing.assert_allclose(imported.t, log.t, rtol=1e-14, atol=1e-15)
    for name in SENSORS:
        np.testing.assert_allclose(imported.channel(name), log.channel(name), rtol=1e-14,
                                   atol=1e-14, err_msg=name)
    replay = estimate_from_log(imported, configure_for_scenario(EstimatorConfig(), load_scenario("ideal")))
    # Unit conversions perturb the inputs by ~1e-16 relative; the estimates move by orders of
    # magnitude less than their errors (~1e-4 rad, ~1e-2 rad/s, ~1 rad/s²).
    for name, atol in (("q_rough", 1e-12), ("q_estimate", 1e-12), ("v_estimate", 1e-8),
                       ("a_estimate", 1e-5)):
        np.testing.assert_allclose(replay.outputs[name], live_run.outputs[name], rtol=0,
                                   atol=atol, err_msg=name)


def _stage(builder_fn, channels: dict, h: float, outputs: list[str]) -> dict:
    """Runs one stage LeafSystem on sample-aligned arrays; row k is its output for row k."""
    T = next(iter(channels.values())).shape[0]
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=Log(t=np.arange(T) * h, channels=channels, meta={}),
                              period=h)
    stage = builder_fn(builder)
    for name in channels:
        builder.Connect(playback.GetOutputPort(name), stage.GetInputPort(name))
    sinks = {name: LogVectorOutput(stage.GetOutputPort(name), builder, h) for name in outputs}
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(T * h + 1e-9 * h)
    return {name: s.FindLog(simulator.get_context()).data().T[1:T + 1] for name, s in
            sinks.items()}


def test_fused_update_equals_the_chain_of_stage_systems(live_run):
    """The fused update against the separate systems, each run on the previous one's output
    (the prefilter by scipy's sosfilt), with the warm start written out: three settling
    samples equal to the first sample for the filter, rough and IDK stages, none for the KKF."""
    config = configure_for_scenario(EstimatorConfig(), load_scenario("ideal"))
    h = 1e-3
    log = live_run.log
    settle = 3
    raw = {name: np.vstack([np.repeat(log.channel(name)[:1], settle, 0), log.channel(name)])
           for name in SENSORS}
    f = config.online_prefilter
    sos = butterworth_sos(cutoff_hz=f.cutoff_hz, sample_rate_hz=1.0 / h, order=f.order)
    zi = signal.sosfilt_zi(sos)
    filtered = {name: signal.sosfilt(sos, x, axis=0, zi=zi[:, :, None] * x[0])[0]
                for name, x in raw.items()}
    rough = _stage(lambda b: AddMotorSideRoughEstimator(b, config=config.rough, time_step=h),
                   {k: filtered[k] for k in ("motor_position", "motor_torque")}, h,
                   ["q_rough", "v_rough", "sample_valid"])
    # online_prefilter.mode "deflection" puts the unfiltered encoder angle back (load_side doc).
    assert f.mode == "deflection"
    c = (raw["motor_position"] - filtered["motor_position"]) / np.asarray(
        config.nominal_drives().gear_ratio, float)
    rough["q_rough"] = rough["q_rough"] + c
    rough["v_rough"] = rough["v_rough"] + np.diff(c, axis=0, prepend=0.0 * c[:1]) / h
    idk = _stage(lambda b: AddInverseDifferentialKinematics(b, config=config.idk, time_step=h),
                 {"q_rough": rough["q_rough"], "v_rough": rough["v_rough"],
                  "ee_accel": filtered["ee_accel"], "rough_valid": rough["sample_valid"]}, h,
                 ["a_estimate", "residual", "sample_valid"])
    n = rough["q_rough"].shape[1]
    # The KKF's input on the joints of low accelerometer leverage (online_prefilter
    # .motor_side_prior_leverage): eq. (15) on the same constraint with the prior from the raw
    # encoder's N⁻¹q̇_m and its own eq. (12) integral; both solutions satisfy A q̈ = b, so
    # a_m = a + (I − P)(p_m − p) with P = Aᵀ(AAᵀ)⁻¹A from the plant's Jacobian (the rotation
    # to frame J leaves P as is), blended with a by L_jj² = P_jj².
    inv_N = 1.0 / np.asarray(config.nominal_drives().gear_ratio, float)
    q_m = raw["motor_position"]
    v_m = np.diff(q_m, axis=0, prepend=q_m[:1]) * inv_N / h
    kin = InverseDifferentialKinematics(config=config.idk, time_step=h,
                                        model=config.model).kinematics
    a, v = idk["a_estimate"], rough["v_rough"]
    a_m, L = np.empty_like(a), np.empty_like(a)
    v_int, v_int_m = v[0].copy(), v_m[0].copy()
    for k, q in enumerate(rough["q_rough"]):
        kin.set_state(q)
        J = kin.Jv_v_WS()
        P = J.T @ np.linalg.solve(J @ J.T, J)
        L[k] = np.diag(P)
        a_m[k] = a[k] + (np.eye(n) - P) @ ((v_m[k] - v_int_m) - (v[k] - v_int)) / h
        v_int += a[k] * h
        v_int_m += a_m[k] * h
    low = L < f.motor_side_prior_leverage
    assert low[:, 3:].all() and not low[:, :3].any()  # the wrist, on this arm
    u = np.where(low, a_m + L ** 2 * (a - a_m), a)
    kkf = _stage(lambda b: AddKinematicKalmanFilterBank(b, num_joints=n, time_step=h,
                                                        config=config.kkf),
                 {"q_rough": rough["q_rough"][settle:], "a_estimate": u[settle:],
                  # kkf.use_motor_velocity: the raw encoder's N⁻¹q̇_m, as the fused core's
                  "motor_velocity": v_m[settle:]},
                 h, ["q_estimate", "v_estimate", "covariance", "innovation",
                     "measurement_valid"])
    expected = {"q_rough": rough["q_rough"][settle:], "v_rough": rough["v_rough"][settle:],
                "rough_valid": rough["sample_valid"][settle:],
                "a_estimate": idk["a_estimate"][settle:],
                "idk_residual": idk["residual"][settle:],
                "idk_valid": idk["sample_valid"][settle:],
                "q_estimate": kkf["q_estimate"], "v_estimate": kkf["v_estimate"],
                "kkf_covariance": kkf["covariance"], "kkf_innovation": kkf["innovation"],
                "kkf_measurement_valid": kkf["measurement_valid"]}
    for name, x in expected.items():
        np.testing.assert_allclose(live_run.outputs[name], x, rtol=1e-9, atol=1e-12,
                                   err_msg=name)


@pytest.mark.parametrize("prefilter", [True, False])
def test_missing_samples_hold_the_stages_and_the_kkf_predicts(live_run, prefilter):
    """Without the prefilter a NaN accelerometer row holds the IDK and a NaN encoder row the
    rough estimate, and the KKF only predicts at the encoder gap; with it the filter holds
    the channels and the stages run on the held values."""
    log = live_run.log
    bad_accel, bad_encoder = 700, 800
    channels = {name: log.channel(name).copy() for name in SENSORS}
    channels["ee_accel"][bad_accel] = np.nan
    channels["motor_position"][bad_encoder, 2] = np.nan
    run = estimate_from_log(Log(t=log.t, channels=channels, meta={}),
                            configure_for_scenario(EstimatorConfig(), load_scenario("ideal")),
                            prefilter=prefilter)
    o = run.outputs
    for name in LOGGED_OUTPUTS:
        assert np.isfinite(o[name]).all(), name
    if prefilter:
        for name in ("rough_valid", "idk_valid", "kkf_measurement_valid"):
            assert np.all(o[name] == 1.0), name
        return
    assert o["idk_valid"][bad_accel, 0] == 0.0 and o["rough_valid"][bad_accel, 0] == 1.0
    np.testing.assert_array_equal(o["a_estimate"][bad_accel], o["a_estimate"][bad_accel - 1])
    assert o["rough_valid"][bad_encoder, 0] == 0.0 and o["idk_valid"][bad_encoder, 0] == 0.0
    np.testing.assert_array_equal(o["q_rough"][bad_encoder], o["q_rough"][bad_encoder - 1])
    np.testing.assert_array_equal(o["kkf_measurement_valid"][bad_accel], 1.0)  # y is fine
    np.testing.assert_array_equal(o["kkf_measurement_valid"][bad_encoder], 0.0)
    # Prediction only at the encoder gap: q̂_k = q̂_k-1 + Δt v̂_k-1 + ½Δt² u_k-1 (eq. 19a).
    k, dt = bad_encoder, 1e-3
    q_pred = (o["q_estimate"][k - 1] + dt * o["v_estimate"][k - 1]
              + 0.5 * dt ** 2 * o["a_estimate"][k - 1])
    np.testing.assert_allclose(o["q_estimate"][k], q_pred, rtol=0, atol=1e-12)
    assert math.isfinite(float(o["v_estimate"][-1, 0]))


def test_jittered_time_stamps_replay_on_their_nominal_ticks(live_run):
    """±0.3 h uniform jitter on the stamps (the samples themselves are the clean ones): at the
    declared control rate the estimator sees exactly the clean log (difference 0.0); with no
    declared rate the fitted period differs from 1 ms by ε, and the estimates by about ε
    times the signal (velocity scales with 1/h), far below the estimator's own error."""
    log = live_run.log
    h = 1e-3
    rng = np.random.default_rng(4)
    t = log.t + rng.uniform(-0.3 * h, 0.3 * h, log.t.size)
    declared = estimate_from_log(Log(t=t, channels=dict(log.channels), meta=dict(log.meta)),
                                 EstimatorConfig())
    assert declared.grid.period == h and declared.grid.skipped == 0
    np.testing.assert_array_equal(declared.t, t)
    for name in LOGGED_OUTPUTS:
        np.testing.assert_array_equal(declared.outputs[name], live_run.outputs[name], name)
    fitted = estimate_from_log(Log(t=t, channels=dict(log.channels), meta={}),
                               configure_for_scenario(EstimatorConfig(), load_scenario("ideal")))
    np.testing.assert_array_equal(fitted.grid.ticks, np.arange(t.size))
    eps = abs(fitted.grid.period / h - 1.0)
    assert eps < 1e-4  # the median interval of these stamps is further off
    for name, truth in (("q_estimate", "q_load"), ("v_estimate", "v_load")):
        live = live_run.outputs[name]
        diff = np.abs(fitted.outputs[name] - live).max()
        assert diff <= 3.0 * eps * np.abs(live).max(), (name, diff, eps)
        error = np.sqrt(np.mean((live - log.channel(truth)) ** 2))
        # An order of magnitude below: without the prefilter's lag on N⁻¹q_m (online_prefilter
        # mode deflection) q_estimate's own error on this twin is ~1e-5 rad.
        assert diff < 0.1 * error, (name, diff, error)


def test_a_skipped_sample_is_held_one_tick_and_later_rows_keep_their_samples(live_run):
    """Sample m missing: tick m re-reads sample m-1 (the playback's hold) and every later row
    is the estimate of its own sample. Reading rows as ticks instead (the former mapping)
    puts every later row one sample late: an error of the one-sample change of the estimate."""
    log = live_run.log
    m = 500
    keep = np.arange(log.t.size) != m
    run = estimate_from_log(log.select(keep), EstimatorConfig())
    np.testing.assert_array_equal(run.grid.ticks, np.flatnonzero(keep))
    assert run.grid.skipped == 1 and run.grid.period == 1e-3
    np.testing.assert_array_equal(run.t, log.t[keep])
    for name, truth in (("q_estimate", "q_load"), ("v_estimate", "v_load")):
        got, live = run.outputs[name], live_run.outputs[name][keep]
        np.testing.assert_array_equal(got[:m], live[:m])  # before the gap: the clean run
        one_sample = np.sqrt(np.mean(np.diff(live_run.outputs[name], axis=0) ** 2))
        # The held sample is a transient that is gone 0.1 s later ...
        assert np.abs(got[m + 100:] - live[m + 100:]).max() < 0.01 * one_sample, name
        # ... and the whole run is as good as the clean one.
        err_got = np.sqrt(np.mean((got - log.channel(truth)[keep]) ** 2))
        err_live = np.sqrt(np.mean((live - log.channel(truth)[keep]) ** 2))
        assert err_got <= 1.01 * err_live, (name, err_got, err_live)


def test_replay_rate_rules_given_declared_or_fitted():
    """rate_hz wins (and must fit the stamps); a declared rate is used only when the rows are
    at that rate and the stamps fit it (a decimated log or a wrong declaration falls back to
    the fit, which on jittered stamps is close to, but not exactly, the nominal period)."""
    rng = np.random.default_rng(6)
    t = 2.0 + (np.arange(400) + rng.uniform(-0.1, 0.1, 400)) * 1e-3
    channels = {"motor_position": np.zeros((400, 1))}
    fitted = log_sample_grid(Log(t=t, channels=channels, meta={})).period
    assert fitted != 1e-3 and fitted == pytest.approx(1e-3, rel=1e-4)
    log = Log(t=t, channels=channels, meta={"control_rate_hz": 1000.0})
    assert log_sample_grid(log).period == 1e-3
    with pytest.raises(DataError, match="same tick"):
        log_sample_grid(log, rate_hz=250.0)  # 4 samples per tick: refused
    decimated = log.select(np.arange(400) % 2 == 0)  # meta still says 1 kHz
    grid = log_sample_grid(decimated)
    assert grid.period == pytest.approx(2e-3, rel=1e-4) and grid.skipped == 0
    wrong = Log(t=t, channels=channels, meta={"control_rate_hz": 1010.0})
    assert log_sample_grid(wrong).period == fitted  # 1 % off drifts 4 periods
    rates = Log(t=t, channels=channels, meta={"rates": {"motor_position": 1000.0,
                                                        "link_gyro": 500.0}})
    assert log_sample_grid(rates, channels=["motor_position"]).period == 1e-3
    assert log_sample_grid(rates).period == fitted  # no played channel declares a rate


def test_fused_gate_and_saturation_flags_equal_the_stage_chain(live_run):
    """Unfiltered, with 10 σ spikes on 2 % of the samples and a range the path exceeds: the
    fused update's gate decisions (the rejection counter lives in its hidden state) and
    saturation flags equal those of the separate rough and IDK stage systems."""
    config = configure_for_scenario(EstimatorConfig(), load_scenario("ideal"))
    config = dc.replace(config, idk=dc.replace(config.idk, accel_full_scale=2.0 * 9.80665))
    h, settle = 1e-3, 3
    log = live_run.log
    sensors = load_scenario("ideal").sensors_seeded
    faulty, record = apply_faults({"ee_accel": log.channel("ee_accel")}, log.t,
                                  FaultConfig(accel_spike_fraction=0.02,
                                              accel_saturation_range=2.0 * 9.80665, seed=3),
                                  sensor_config=sensors)
    channels = {"motor_position": log.channel("motor_position"),
                "motor_torque": log.channel("motor_torque"), "ee_accel": faulty["ee_accel"]}
    fused = run_core(channels, config=config, prefilter=False)
    raw = {name: np.vstack([np.repeat(x[:1], settle, 0), x]) for name, x in channels.items()}
    rough = _stage(lambda b: AddMotorSideRoughEstimator(b, config=config.rough, time_step=h),
                   {k: raw[k] for k in ("motor_position", "motor_torque")}, h,
                   ["q_rough", "v_rough", "sample_valid"])
    idk = _stage(lambda b: AddInverseDifferentialKinematics(b, config=config.idk, time_step=h),
                 {"q_rough": rough["q_rough"], "v_rough": rough["v_rough"],
                  "ee_accel": raw["ee_accel"], "rough_valid": rough["sample_valid"]}, h,
                 ["a_estimate", "residual", "gated", "saturated"])
    assert record["accel_clipped"].any() and record["accel_spike"].sum() > 5
    gated = fused["idk_gated"][:, 0] > 0.5
    assert gated[record["accel_spike"] & ~record["accel_clipped"]].all()
    np.testing.assert_array_equal(fused["accel_saturated"][:, 0] > 0.5,
                                  record["accel_clipped"])
    for name, stage_name in (("idk_gated", "gated"), ("accel_saturated", "saturated"),
                             ("a_estimate", "a_estimate"), ("idk_residual", "residual")):
        np.testing.assert_allclose(fused[name], idk[stage_name][settle:], rtol=1e-9,
                                   atol=1e-12, err_msg=name)
