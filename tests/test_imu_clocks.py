"""Link IMUs on their own clocks (each on its own board, rows per IMU): EKF+Motor updates
joint i where IMU i has a sample, the batch run and the system agree, the methods that need
every IMU at one instant are refused, and on the square path with IMU clocks of 73-77 Hz
EKF+Motor stays level with the shared-clock run, where the shared rows would not."""

import dataclasses as dc

import numpy as np
import pytest

from drake_jointest.estimators.imu_fusion import (
    ImuFusionConfig,
    joint_frame_mounts,
    run_imu_fusion,
)
from drake_jointest.experiments.imu_arm import (
    imu_clock_samples,
    imu_estimates,
    joint_errors_deg,
    link_imus_of_log,
)
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import DataError

#: The IMUs' own clocks in the study (J1..J6): 73-77 Hz, the nominal 75 Hz within a MEMS
#: oscillator's few %.
CLOCKS_HZ = [73.0, 77.0, 74.0, 76.0, 75.5, 74.5]


@pytest.fixture(scope="module")
def scenario():
    from drake_jointest.station.scenario import SCENARIOS_DIR, load_scenario
    return load_scenario(SCENARIOS_DIR / "realistic_imu.yaml")


@pytest.fixture(scope="module")
def sim_log(scenario):
    from drake_jointest.station.sim_cell import simulate
    return simulate(dc.replace(scenario, duration=1.5))


def with_rows(log: Log, rows) -> Log:
    """``log`` recording ``rows`` for both IMU channels (one set, or one per IMU)."""
    return Log(t=log.t, channels=log.channels,
               meta={**log.meta, "sample_rows": {"link_gyro": rows, "link_accel": rows}})


def motor_side(log: Log):
    N = np.asarray(log.meta["nominal_drives"]["gear_ratio"], dtype=float)
    return N, log.channel("motor_position") / N


def test_per_imu_rows_of_one_clock_give_the_shared_run(sim_log):
    # every IMU's own rows equal to the shared ones: the per-IMU path gives the shared
    # path's estimates (the static start's means over NaN-free columns: to rounding)
    rows = sim_log.sample_rows("link_gyro")
    N, q_rough = motor_side(sim_log)
    shared, own = (imu_estimates(log, methods=["EKF+Motor"], q_rough=q_rough,
                                 gear_ratio=N).fusion
                   for log in (with_rows(sim_log, rows), with_rows(sim_log, [rows] * 6)))
    np.testing.assert_allclose(own.theta, shared.theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(own.variance, shared.variance, rtol=1e-9, atol=0)


def test_own_clocks_feed_each_joint_its_own_samples(sim_log):
    rows = [sim_log.sample_rows("link_gyro")[j::2] for j in range(2)] * 3
    log = with_rows(sim_log, rows)
    ticks, gyro, accel = imu_clock_samples(log, num_imus=6)
    np.testing.assert_array_equal(ticks, sim_log.sample_rows("link_gyro"))
    # IMU 0 on the even samples, IMU 1 on the odd ones: NaN on the other's ticks
    assert np.isfinite(gyro[0::2, 0]).all() and np.isnan(gyro[1::2, 0]).all()
    assert np.isnan(accel[0::2, 3:6]).all() and np.isfinite(accel[1::2, 3:6]).all()
    np.testing.assert_array_equal(gyro[1::2, 1], sim_log.channel("link_gyro")[rows[1], 1])
    N, q_rough = motor_side(log)
    fused = imu_estimates(log, methods=["EKF+Motor"], q_rough=q_rough, gear_ratio=N).fusion
    # joint i's IMU update (its NIS) only on its own IMU's samples
    assert np.isnan(fused.nis_imu[1::2, 0]).all() and np.isfinite(fused.nis_imu[0::2, 0]).all()
    assert np.isnan(fused.nis_imu[0::2, 1]).all()
    # the gyro and the accelerometer of one IMU share its rows
    bad = {"link_gyro": rows, "link_accel": [rows[1]] + rows[1:]}
    with pytest.raises(DataError, match=r"IMU 0's sample rows differ between the channels"):
        imu_clock_samples(Log(t=log.t, channels=log.channels,
                              meta={**log.meta, "sample_rows": bad}), num_imus=6)


@pytest.mark.parametrize("method", ["EKF", "UKF", "GYRO", "ACC"])
def test_one_instant_methods_are_refused_on_own_clocks(sim_log, method):
    rows = sim_log.sample_rows("link_gyro")
    log = with_rows(sim_log, [rows[1:], *[rows] * 5])
    N, q_rough = motor_side(log)
    with pytest.raises(DataError, match=rf"^link_gyro: the link IMUs are on separate clocks "
                                        rf"\(sample rows per IMU\); {method} need every IMU's "
                                        rf"sample of one instant: use EKF\+Motor$"):
        imu_estimates(log, methods=[method, "EKF+Motor"], q_rough=q_rough, gear_ratio=N)


def test_the_system_with_own_clocks_equals_the_batch_run(sim_log):
    # the LeafSystem with a clock per IMU (the held channels read on each IMU's own rule's
    # rows) against the batch run fed the same rows per IMU: the same numbers
    from tests.test_imu_arm import _fusion_system_theta

    chain = SerialChain.FromPlant(MakeRigidRobot("fanuc_m16ib20").plant)
    log = sim_log.window(0.0, 0.3)
    clocks = [75.0, 60.0, 75.0, 50.0, 70.0, 75.0]
    rows = [Log(t=log.t, channels={"c": log.channel("link_gyro")},
                meta={"rates": {"c": r}}).sample_rows("c") for r in clocks]
    ticks, gyro, accel = imu_clock_samples(with_rows(log, rows), num_imus=6)
    mounts = joint_frame_mounts(chain, link_imus_of_log(log).imus)
    N, z = motor_side(log)
    kw = dict(chain=chain, mounts=mounts, config=ImuFusionConfig(sigma_gamma=[50.0]),
              imu_rate_hz=75.0, initial_theta=z[0], initial_bias=np.zeros(6),
              static_window_s=0.3)
    batch = run_imu_fusion(t=log.t, imu_rows=ticks, link_gyro=gyro, link_accel=accel,
                           motor_angle=z, **kw)
    data = _fusion_system_theta(log, {"motor_angle": z, "link_gyro": log.channel("link_gyro"),
                                      "link_accel": log.channel("link_accel")},
                                imu_clocks_hz=clocks, **kw)
    T = log.num_samples
    np.testing.assert_allclose(data[1:T], batch.theta[:T - 1], rtol=0, atol=1e-12)
    # and the clocks matter: the shared 75 Hz rule differs
    shared = _fusion_system_theta(log, {"motor_angle": z, "link_gyro": log.channel("link_gyro"),
                                        "link_accel": log.channel("link_accel")}, **kw)
    assert np.abs(shared[1:T] - batch.theta[:T - 1]).max() > 1e-9


def own_clocks_log(scenario):
    """The square path simulated once per IMU clock (the plant, encoders and accelerometer
    do not depend on the IMUs' rate), IMU j's columns and rows from the run at CLOCKS_HZ[j]:
    each IMU holds its own samples taken at its own instants. Returns the 75 Hz run, the
    own-clocks log, and the same IMU values recorded with the 75 Hz run's shared rows (what
    a log that assumes one clock would say)."""
    from drake_jointest.station.sim_cell import simulate
    base = simulate(scenario)
    gyro, accel = base.channel("link_gyro").copy(), base.channel("link_accel").copy()
    rows = []
    for j, rate in enumerate(CLOCKS_HZ):
        imus = dc.replace(scenario.sensors.link_imus, rate_hz=rate)
        run = simulate(dc.replace(scenario, sensors=dc.replace(scenario.sensors,
                                                               link_imus=imus)))
        for name in ("q_load", "motor_position", "ee_accel"):
            np.testing.assert_array_equal(run.channel(name), base.channel(name))
        gyro[:, j] = run.channel("link_gyro")[:, j]
        accel[:, 3 * j:3 * j + 3] = run.channel("link_accel")[:, 3 * j:3 * j + 3]
        rows.append(run.sample_rows("link_gyro"))
    held = Log(t=base.t, channels={**base.channels, "link_gyro": gyro, "link_accel": accel},
               meta=base.meta)
    return base, with_rows(held, rows), with_rows(held, base.sample_rows("link_gyro"))


def test_ekf_motor_on_own_clocks_stays_level_with_the_shared_clock(scenario):
    from drake_jointest.experiments.methods import estimate_methods

    base, own, wrong = own_clocks_log(scenario)
    q = base.channel("q_load")
    runs = [estimate_methods(base, methods=["KKF-Online", "EKF+Motor"]),
            estimate_methods(own, methods=["EKF+Motor"]),
            estimate_methods(wrong, methods=["EKF+Motor"])]
    kkf = np.array(joint_errors_deg(runs[0].estimates["KKF-Online"].q, q)[0])
    shared, own_rms, wrong_rms = (np.array(joint_errors_deg(r.estimates["EKF+Motor"].q, q)[0])
                                  for r in runs)
    # measured (deg RMS, J1-J6): shared 0.0101 0.0097 0.0126 0.0088 0.0091 0.0069; own
    # clocks 1.000-1.024x that (J6 the most), 0.94-1.024x KKF-Online; the shared rows on the
    # same values 1.20x on J6, 1.03x on J3
    assert np.all(own_rms <= 1.04 * shared), own_rms / shared
    assert np.all(own_rms <= 1.04 * kkf), own_rms / kkf
    assert wrong_rms[5] > 1.1 * shared[5] and wrong_rms[5] > 1.1 * own_rms[5], wrong_rms / shared
