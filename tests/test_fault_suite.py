"""Fault-injection suite on the simulated square path of the realistic robot (5.5 s).

Each fault goes into the clean log through :func:`drake_jointest.sensors.faults.apply_faults`, the
estimators run through :func:`drake_jointest.experiments.methods.estimate_methods`, and the issue's
criteria are checked against the clean run: no non-finite output anywhere, RMS errors close
to the clean run's, recovery after bursts. Gyro bias steps are checked on the cascade IMU EKF
(synthetic gimbal IMU data, the square-path scenarios have no link IMUs).

``pytest -s`` prints the table of docs/robustness.md; set ``DRAKE_JOINTEST_WRITE_ROBUSTNESS=1``
to rewrite that file from this run.
"""

import dataclasses as dc
import os
from pathlib import Path

import numpy as np
import pytest

from drake_jointest.estimators.gating import ConstraintGateConfig, mask_saturated
from drake_jointest.estimators.imu_ekf import ImuEkfConfig, run_cascade_imu_ekf
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.imu_gimbal import HandMotionConfig, hand_motion
from drake_jointest.experiments.methods import estimate_methods
from drake_jointest.fileio import write_text_atomic
from drake_jointest.kinematics import SerialChain
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.sensors.config import G0, SensorsConfig
from drake_jointest.sensors.faults import FaultConfig, apply_faults
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.scenario import load_scenario
from drake_jointest.station.sim_cell import simulate
from drake_jointest.validation import DataError

ONLINE, OFFLINE = "KKF-Online", "KKF-Offline"
#: Evaluation starts after the KKF's static warm-up (0.5 s) plus 0.1 s.
T_EVAL = 0.6
BURST = (2.0, 0.2)          # the 200 ms accelerometer burst [start, duration]
SATURATION = 2.0 * G0       # a 2 g accelerometer on the 1 m/s square (peaks ~3 g)
GLITCH = (2.0, 0.005, 1, 5000.0)  # 5000 wrong counts on J2 for 5 ms


@dc.dataclass
class Run:
    """Errors of one method on one log: (T, n) position and velocity error, or the error
    the method raised."""

    t: np.ndarray
    eq: np.ndarray | None = None
    ev: np.ndarray | None = None
    nonfinite: int = 0
    error: Exception | None = None

    def rms(self, t0=T_EVAL, t1=np.inf):
        m = (self.t >= t0) & (self.t < t1)
        return (float(np.sqrt(np.mean(self.eq[m] ** 2))),
                float(np.sqrt(np.mean(self.ev[m] ** 2))))


def run_methods(log: Log, truth: Log, config: EstimatorConfig | None = None
                ) -> dict[str, Run]:
    """Runs KKF-Online and KKF-Offline separately (one may fail without hiding the other)."""
    out = {}
    for method in (ONLINE, OFFLINE):
        try:
            est = estimate_methods(log, config, methods=(method,)).estimates[method]
        except DataError as e:
            out[method] = Run(t=log.t, error=e)
            continue
        idx = np.searchsorted(truth.t, log.t - 0.5 * 1e-3)  # nominal sample of each stamp
        eq = est.q - truth.channels["q_load"][idx]
        ev = est.v - truth.channels["v_load"][idx]
        out[method] = Run(t=truth.t[idx], eq=eq, ev=ev,
                          nonfinite=int((~np.isfinite(est.q)).sum() + (~np.isfinite(est.v))
                                        .sum() + (0 if est.a is None else
                                                  (~np.isfinite(est.a)).sum())))
    return out


@pytest.fixture(scope="module")
def clean():
    scenario = load_scenario("realistic")
    log = simulate(scenario)
    return log, scenario.sensors_seeded, run_methods(log, log)


def faulted(log: Log, sensors: SensorsConfig, config: FaultConfig):
    channels, record = apply_faults(
        {name: log.channels[name] for name in ("ee_accel", "motor_position")}, log.t, config,
        sensor_config=sensors)
    return Log(t=log.t, channels={**log.channels, **channels}, meta=dict(log.meta)), record


CASES = {
    "accel dropouts 5 %": FaultConfig(accel_dropout_fraction=0.05, seed=1),
    "accel burst 200 ms": FaultConfig(accel_dropout_bursts=[list(BURST)]),
    "accel spikes 10 σ, 0.5 %": FaultConfig(accel_spike_fraction=0.005, accel_spike_sigma=10.0,
                                            seed=2),
    "accel saturation 2 g (masked)": FaultConfig(accel_saturation_range=SATURATION),
    "encoder glitch 5000 counts, 5 ms": FaultConfig(encoder_glitches=[list(GLITCH)]),
}
_RESULTS: dict[str, dict[str, Run]] = {}
_TABLE: dict[str, dict] = {}


@pytest.fixture(scope="module")
def results(clean):
    log, sensors, _ = clean
    if not _RESULTS:
        for name, config in CASES.items():
            faulty, record = faulted(log, sensors, config)
            if "saturation" in name:
                accel, mask = mask_saturated(faulty.channels["ee_accel"],
                                             full_scale=SATURATION)
                np.testing.assert_array_equal(mask, record["accel_clipped"])
                faulty.channels["ee_accel"] = accel
            _RESULTS[name] = run_methods(faulty, log)
        # For the table: the spikes with the IDK's innovation gate off (it is on by default).
        gate_off = configure_for_scenario(EstimatorConfig(), load_scenario("realistic"))
        gate_off = dc.replace(gate_off, idk=dc.replace(
            gate_off.idk, gate=ConstraintGateConfig(threshold=0.0)))
        faulty, _ = faulted(log, sensors, CASES["accel spikes 10 σ, 0.5 %"])
        _RESULTS["accel spikes 10 σ, 0.5 % (gate off)"] = run_methods(faulty, log, gate_off)
        # For the table: the same clipped readings fed to the estimators as if valid.
        faulty, _ = faulted(log, sensors, CASES["accel saturation 2 g (masked)"])
        _RESULTS["accel saturation 2 g (not masked)"] = run_methods(faulty, log)
        rng = np.random.default_rng(5)
        h = log.sample_period
        jitter = Log(t=log.t + rng.uniform(-0.2 * h, 0.2 * h, log.t.size),
                     channels=dict(log.channels), meta=dict(log.meta))
        _RESULTS["timestamp jitter ±0.2 h"] = run_methods(jitter, log)
        keep = np.ones(log.t.size, bool)
        keep[int(2.5 / h)] = False
        _RESULTS["skipped sample at 2.5 s"] = run_methods(log.select(keep), log)
    return _RESULTS


def assert_finite(runs: dict[str, Run], method: str):
    run = runs[method]
    if run.error is not None:
        raise run.error
    assert run.nonfinite == 0


def near_clean(runs, clean_runs, method, rel=0.10):
    """RMS position and velocity within ``rel`` of the clean run's."""
    got, ref = runs[method].rms(), clean_runs[method].rms()
    for g, r, what in zip(got, ref, ("position", "velocity")):
        assert g <= (1.0 + rel) * r, (method, what, g, r)


@pytest.mark.parametrize("case, rel", [
    ("accel dropouts 5 %", 0.10),
    # The encoders' velocity (kkf.use_motor_velocity) took the clean run's KKF-Online velocity
    # from 9.89 to 9.30 mrad/s; the burst run's moved less (10.65 to 10.39), so its ratio
    # rose from 1.08 to 1.12: without the accelerometer the filter coasts on the held
    # acceleration, and the encoder velocity (the deflection rate in it) helps least there.
    ("accel burst 200 ms", 0.15),
    ("accel spikes 10 σ, 0.5 %", 0.10),
    ("timestamp jitter ±0.2 h", 0.10),
    ("skipped sample at 2.5 s", 0.10)])
def test_online_estimates_stay_finite_and_near_the_clean_run(case, rel, clean, results):
    assert_finite(results[case], ONLINE)
    near_clean(results[case], clean[2], ONLINE, rel=rel)


def test_online_estimate_under_saturation_stays_finite_and_bounded(clean, results):
    """A 2 g range clips the path's accelerometer peaks (about 3 g at the stops: 4 % of the
    samples), so the online estimate loses information exactly where the robot rings: it
    stays finite and within 1.5x of the clean run's RMS (measured: 1.19x in velocity; the
    pinned axes used as bounds do slightly worse than the raw clipped readings, 1.07x — see
    docs/robustness.md)."""
    masked = results["accel saturation 2 g (masked)"]
    assert_finite(masked, ONLINE)
    near_clean(masked, clean[2], ONLINE, rel=0.5)


@pytest.mark.parametrize("case", [
    "accel dropouts 5 %",
    "accel burst 200 ms",
    "accel spikes 10 σ, 0.5 %",
    "accel saturation 2 g (masked)",
    "timestamp jitter ±0.2 h",
    "skipped sample at 2.5 s"])
def test_offline_estimates_stay_finite_and_near_the_clean_run(case, clean, results):
    assert_finite(results[case], OFFLINE)
    near_clean(results[case], clean[2], OFFLINE)


def test_burst_error_is_bounded_and_recovers_within_100_ms(clean, results):
    run, ref = results["accel burst 200 ms"][ONLINE], clean[2][ONLINE]
    start, end = BURST[0], BURST[0] + BURST[1]
    during = (run.t >= start) & (run.t < end + 0.1)
    bound = np.abs(ref.ev[run.t >= T_EVAL]).max(axis=0)
    assert np.all(np.abs(run.ev[during]).max(axis=0) <= 2.0 * bound)
    after = (end + 0.1, end + 0.5)
    got, want = run.rms(*after), ref.rms(*after)
    assert got[0] <= 1.1 * want[0] and got[1] <= 1.1 * want[1], (got, want)


def test_encoder_glitch_recovers(clean, results):
    """A glitch is a real transient (the whole-run RMS grows); the criterion is recovery:
    0.1-0.6 s after it the error is the clean run's again."""
    assert_finite(results["encoder glitch 5000 counts, 5 ms"], ONLINE)
    assert_finite(results["encoder glitch 5000 counts, 5 ms"], OFFLINE)
    run, ref = results["encoder glitch 5000 counts, 5 ms"], clean[2]
    end = GLITCH[0] + GLITCH[1]
    for method in (ONLINE, OFFLINE):
        got, want = run[method].rms(end + 0.1, end + 0.6), ref[method].rms(end + 0.1, end + 0.6)
        assert got[0] <= 1.1 * want[0] and got[1] <= 1.1 * want[1], (method, got, want)


# ---------------------------------------------------------------- IMU EKF: gyro bias steps
IMU_RATE = 75.0
IMU_OFFSETS = np.array([[0.10, 0.02, 0.05], [-0.029, 0.003, 0.051]])
BIAS_STEP_DEG = 2.0


@pytest.fixture(scope="module")
def gyro_runs():
    chain = SerialChain.FromPlant(MakeRigidRobot("gimbal_2dof").plant)
    t = np.arange(0.0, 120.0, 1.0 / IMU_RATE)
    q, qd, qdd = hand_motion(HandMotionConfig(), seed=1, t=t)
    gyro, accel = chain.imu_signals(q, qd, qdd, IMU_OFFSETS)
    config = ImuEkfConfig(rate_hz=IMU_RATE, initial_theta=list(q[0]),
                          initial_theta_ddot=list(qdd[0]))
    rng = np.random.default_rng(0)
    gyro = gyro + rng.normal(size=gyro.shape) * config.sigma_w[0] * np.sqrt(IMU_RATE)
    accel = accel + rng.normal(size=accel.shape) * np.tile(config.sigma_a, 2) * np.sqrt(IMU_RATE)
    step = np.radians(BIAS_STEP_DEG)
    faults = FaultConfig(gyro_bias_steps=[[40.0, 0, step], [40.0, 1, -step]])
    stepped, record = apply_faults({"link_gyro": gyro}, t, faults, sensor_config=SensorsConfig())
    assert record["gyro_bias_stepped"].sum() == np.sum(t >= 40.0)
    runs = {}
    for name, g in (("clean", gyro), ("step", stepped["link_gyro"])):
        runs[name] = run_cascade_imu_ekf(chain=chain, sensor_offsets=IMU_OFFSETS, config=config,
                                         link_gyro=g, link_accel=accel)
    return t, q, runs, step


def test_gyro_bias_step_is_learned_and_the_angles_recover(gyro_runs):
    t, q, runs, step = gyro_runs
    for r in runs.values():
        assert np.all(np.isfinite(r.theta)) and np.all(np.isfinite(r.covariance))
    clean, stepped = runs["clean"], runs["step"]
    late = t >= 110.0
    # The bias estimate moved by the step (±5 %) ...
    moved = stepped.gyro_bias[late].mean(axis=0) - clean.gyro_bias[late].mean(axis=0)
    np.testing.assert_allclose(moved, [step, -step], rtol=0.05)
    # ... and the angle error of the last 10 s is back to the clean run's (+25 %).
    e_clean = np.sqrt(np.mean((clean.theta - q)[late] ** 2, axis=0))
    e_step = np.sqrt(np.mean((stepped.theta - q)[late] ** 2, axis=0))
    assert np.all(e_step <= 1.25 * e_clean), (np.degrees(e_step), np.degrees(e_clean))
    peak = np.sqrt(np.mean((stepped.theta - q)[(t >= 40.0) & (t < 60.0)] ** 2, axis=0))
    _TABLE["gyro bias step 2 deg/s (IMU EKF)"] = {
        "imu": (np.degrees(e_clean), np.degrees(peak), np.degrees(e_step))}


# ---------------------------------------------------------------- the table
def _fmt(run: Run, ref: Run) -> str:
    if run.error is not None:
        return "refused (DataError) |"
    (p, v), (p0, v0) = run.rms(), ref.rms()
    return f"{1e3 * p:.4f} ({p / p0:.2f}×) | {1e3 * v:.3f} ({v / v0:.2f}×) |"


def test_zz_print_the_robustness_table(clean, results):
    """Runs last (name): prints the table of docs/robustness.md from the measured runs."""
    ref = clean[2]
    lines = ["| fault | KKF-Online pos RMS [mrad] | KKF-Online vel RMS [mrad/s] | "
             "KKF-Offline pos RMS [mrad] | KKF-Offline vel RMS [mrad/s] | non-finite outputs |",
             "|---|---|---|---|---|---|"]
    for name, runs in [("none (clean run)", ref)] + list(results.items()):
        nf = sum(r.nonfinite for r in runs.values())
        lines.append(f"| {name} | {_fmt(runs[ONLINE], ref[ONLINE])} "
                     f"{_fmt(runs[OFFLINE], ref[OFFLINE])} {nf} |")
    if "gyro bias step 2 deg/s (IMU EKF)" in _TABLE:
        c, p, s = _TABLE["gyro bias step 2 deg/s (IMU EKF)"]["imu"]
        lines.append(f"| gyro bias step 2 deg/s at 40 s (IMU EKF, 2-DOF gimbal) | θ RMS [deg] "
                     f"clean {np.round(c, 3).tolist()}, 40-60 s {np.round(p, 2).tolist()}, "
                     f"110-120 s {np.round(s, 3).tolist()} | | | | 0 |")
    table = "\n".join(lines)
    print("\n" + table)
    if os.environ.get("DRAKE_JOINTEST_WRITE_ROBUSTNESS"):
        path = Path(__file__).resolve().parents[1] / "docs" / "robustness.md"
        text = path.read_text() if path.exists() else ""
        begin, end = "<!-- table:begin -->", "<!-- table:end -->"
        if begin in text and end in text:
            text = text[:text.index(begin) + len(begin)] + "\n" + table + "\n" + \
                text[text.index(end):]
        else:
            text = text + f"\n{begin}\n{table}\n{end}\n"
        write_text_atomic(path, text, force=True)
    assert len(lines) >= 2 + len(results)
