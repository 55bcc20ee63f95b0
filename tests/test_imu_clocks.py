"""Link IMUs on their own clocks (each on its own board, rows per IMU): EKF+Motor updates
joint i where IMU i has a sample, the batch run and the system agree, the methods that need
every IMU at one instant are refused, and on the square path with IMU clocks of 73-77 Hz
EKF+Motor stays level with the shared-clock run, where the shared rows would not."""

import dataclasses as dc

import numpy as np
import pytest
import yaml

from drake_jointest.estimators.imu_fusion import (
    ImuFusionConfig,
    joint_frame_mounts,
    run_imu_fusion,
)
from drake_jointest.experiments.imu_arm import (
    imu_estimates,
    joint_errors_deg,
    link_imus_of_log,
)
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.logs.format import Log, load_log, save_log
from drake_jointest.logs.held_samples import changed_rows
from drake_jointest.logs.imu_samples import (
    LINK_IMU_CHANNELS,
    imu_clock_rates,
    imu_clock_samples,
    imu_rows_of_log,
    inferred_imu_clocks,
    with_imu_rows,
)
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


def test_the_system_with_own_clocks_equals_the_batch_run(sim_log, fusion_system_theta):
    # the LeafSystem with a clock per IMU (the held channels read on each IMU's own rule's
    # rows) against the batch run fed the same rows per IMU: the same numbers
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
    # each IMU's clock is its rate in the noise too (as imu_estimates gives the batch run)
    batch = run_imu_fusion(t=log.t, imu_rows=ticks, link_gyro=gyro, link_accel=accel,
                           motor_angle=z, **{**kw, "imu_rate_hz": np.array(clocks)})
    data = fusion_system_theta(log, {"motor_angle": z, "link_gyro": log.channel("link_gyro"),
                                      "link_accel": log.channel("link_accel")},
                                imu_clocks_hz=clocks, **kw)
    T = log.num_samples
    np.testing.assert_allclose(data[1:T], batch.theta[:T - 1], rtol=0, atol=1e-12)
    # and the clocks matter: the shared 75 Hz rule differs
    shared = fusion_system_theta(log, {"motor_angle": z, "link_gyro": log.channel("link_gyro"),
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


@pytest.fixture(scope="module")
def own_clocks(scenario):
    return own_clocks_log(scenario)


def test_ekf_motor_on_own_clocks_stays_level_with_the_shared_clock(own_clocks):
    from drake_jointest.experiments.methods import estimate_methods

    base, own, wrong = own_clocks
    q = base.channel("q_load")
    runs = [estimate_methods(base, methods=["KKF-Online", "EKF+Motor"]),
            estimate_methods(own, methods=["EKF+Motor"]),
            estimate_methods(wrong, methods=["EKF+Motor"])]
    kkf = np.array(joint_errors_deg(runs[0].estimates["KKF-Online"].q, q)[0])
    shared, own_rms, wrong_rms = (np.array(joint_errors_deg(r.estimates["EKF+Motor"].q, q)[0])
                                  for r in runs)
    # measured (deg RMS, J1-J6): shared 0.0100 0.0097 0.0125 0.0087 0.0089 0.0064; own
    # clocks 0.992-1.044x that (J4 the most: where J4's samples fall moves it by as much,
    # docs/imu_arm.md), 0.92-1.042x KKF-Online (J4; 1.031x before kkf.r_floor made
    # KKF-Online's J4 about 1 % better); the shared rows on the same values 1.25x on J6, 1.04x on
    # J3. "Level": within 5 % either way on every joint.
    assert np.all(own_rms <= 1.05 * shared), own_rms / shared
    assert np.all(own_rms <= 1.05 * kkf), own_rms / kkf
    assert wrong_rms[5] > 1.1 * shared[5] and wrong_rms[5] > 1.1 * own_rms[5], wrong_rms / shared


def without_imu_rows(log: Log, path) -> Log:
    """``log`` as a CSV export without a sample column, or an older npz, holds it: no rows
    and no rates for the link IMU channels (saved and read back)."""
    meta = dict(log.meta)
    meta["sample_rows"] = {k: v for k, v in log.meta["sample_rows"].items()
                           if k not in LINK_IMU_CHANNELS}
    meta["rates"] = {k: v for k, v in log.meta["rates"].items() if k not in LINK_IMU_CHANNELS}
    save_log(path, Log(t=log.t, channels=log.channels, meta=meta))
    return load_log(path)


def test_a_log_without_rows_on_own_clocks_gets_each_imus_rows(own_clocks, tmp_path):
    # the own-clocks log without its rows: each IMU's rows inferred from its own columns
    # equal the recorded ones, but where a sample repeats the one before (no change shows
    # it): such a sample's row on a clock off the nominal one is known to within a row
    # (tests/test_log_held_samples.py; here one of J6's 74.5 Hz samples, 0.02 ms before a row)
    _, own, _ = own_clocks
    stripped = without_imu_rows(own, tmp_path / "no_rows.npz")
    assert not stripped.meta.get("sample_rows", {}).get("link_gyro")
    inferred = inferred_imu_clocks(stripped, num_imus=6, rate_hz=75.0)
    recorded = own.sensor_sample_rows("link_gyro", sensors=6)
    exact = []
    for j, (rows, truth) in enumerate(zip(inferred, recorded)):
        assert rows.size == truth.size, j
        assert np.abs(rows - truth).max() <= 1, j
        y = np.column_stack([stripped.channel("link_gyro")[:, j],
                             stripped.channel("link_accel")[:, 3 * j:3 * j + 3]])
        for r in truth[rows != truth]:   # only a sample equal to the one before may move
            np.testing.assert_array_equal(y[r], y[r - 1], err_msg=f"IMU {j}, row {r}")
        exact.append(np.array_equal(rows, truth))
    # each IMU's own rate, measured on its rows (the rows quantize it to ~0.01 Hz)
    np.testing.assert_allclose(imu_clock_rates(own, num_imus=6, nominal_hz=75.0), CLOCKS_HZ,
                               atol=0.01)
    N, q_rough = motor_side(own)
    said = []
    runs = [imu_estimates(log, methods=["EKF+Motor"], q_rough=q_rough, gear_ratio=N,
                          say=said.append if log is stripped else None).fusion
            for log in (stripped, with_imu_rows(stripped, inferred), own)]
    assert said[0].startswith("link_gyro / link_accel: no one clock gives the IMUs' held "
                              "values; each IMU's own do")
    # the inferred rows take the recorded rows' path: the same numbers as the log that
    # records them, to the bit
    np.testing.assert_array_equal(runs[0].theta, runs[1].theta)
    np.testing.assert_array_equal(runs[0].variance, runs[1].variance)
    # against the recorded rows: a repeated sample a row late moves its joint by under
    # 0.001 deg, and the joints before the first such IMU not at all (the cascade runs
    # downstream)
    diff = np.degrees(np.abs(runs[0].theta - runs[2].theta)).max(axis=0)
    first = exact.index(False) if False in exact else len(exact)
    assert np.all(diff[:first] == 0.0) and np.all(diff < 1e-3), diff
    # the one-instant methods are refused as on recorded own clocks
    with pytest.raises(DataError, match=r"^link_gyro: the link IMUs are on separate clocks"):
        imu_estimates(stripped, methods=["EKF"], q_rough=q_rough, gear_ratio=N)


def test_one_irregular_imu_is_refused_naming_it(own_clocks, tmp_path):
    # IMU 3's samples show 5 rows late now and then (beyond a row and a quarter period); the
    # others are regular: the refusal names the channels and IMU 3
    _, own, _ = own_clocks
    stripped = without_imu_rows(own, tmp_path / "no_rows.npz")
    gyro, accel = stripped.channel("link_gyro").copy(), stripped.channel("link_accel").copy()
    shows = changed_rows(np.hstack([gyro[:, 3:4], accel[:, 9:12]]))
    for r in shows[5:40:7]:
        gyro[r:r + 5, 3] = gyro[r - 1, 3]
        accel[r:r + 5, 9:12] = accel[r - 1, 9:12]
    late = Log(t=stripped.t, channels={**stripped.channels, "link_gyro": gyro,
                                       "link_accel": accel}, meta=stripped.meta)
    N, q_rough = motor_side(late)
    with pytest.raises(DataError, match=r"^link_gyro / link_accel: IMU 3: a new value on row "
                                        r"\d+, [\d.]+ ms after the one on row \d+: not a whole "
                                        r"number of nominal periods .*irregular sampling"):
        imu_estimates(late, methods=["EKF+Motor"], q_rough=q_rough, gear_ratio=N)


# ------------------------------------------------- a CSV export with IMUs on their own clocks
#: The CSV writer's sample counters: the sample index from 0, or a 16-bit sequence number
#: from 65500 that wraps (65535 -> 0) within the log (link_imus.sample_wrap: 65536).
COUNTERS = {"seq": (0, 0), "seq16": (65500, 65536)}


def own_clocks_csv(path, log: Log, *, counter: str | None):
    """The own-clocks ``log``'s link IMUs as a board's CSV export holds them: time in s, per
    IMU j its 3 gyro axes (z the joint axis; x, y held on its own rows as z is: a constant
    and 0.5 z) in deg/s for odd j, else rad/s, its 3 accelerometer axes in g for odd j, and,
    with a ``counter`` (of COUNTERS), its own sample counter ``seq<j>`` (the index of the
    sample the row holds). Every value in full precision."""
    T = log.num_samples
    gyro, accel = log.channel("link_gyro"), log.channel("link_accel")
    columns = {"time_s": log.t}
    for j, rows in enumerate(log.sensor_sample_rows("link_gyro", sensors=6)):
        w = np.column_stack([np.full(T, 0.01 * j), 0.5 * gyro[:, j], gyro[:, j]])
        f = accel[:, 3 * j:3 * j + 3]
        if j % 2:
            w, f = np.degrees(w), f / 9.80665
        columns.update(zip([f"g{j}{a}" for a in "xyz"], w.T))
        columns.update(zip([f"a{j}{a}" for a in "xyz"], f.T))
        if counter is not None:
            start, wrap = COUNTERS[counter]
            index = np.searchsorted(rows, np.arange(T), side="right") - 1
            seq = start + index
            columns[f"seq{j}"] = np.mod(seq, wrap) if wrap else seq
    lines = [",".join(columns)]
    for k in range(T):
        lines.append(",".join(repr(float(v[k])) for v in columns.values()))
    path.write_text("\n".join(lines) + "\n")
    return path


def own_clocks_map(log: Log, *, counter: str | None):
    """The column map of :func:`own_clocks_csv`'s file, with the log's IMU mounts."""
    from drake_jointest.config import load_config
    from drake_jointest.logs.csv_import import CsvColumnMap

    imus = []
    for j, imu in enumerate(link_imus_of_log(log).imus):
        entry = {"gyro": {"columns": [f"g{j}{a}" for a in "xyz"],
                          "unit": "deg/s" if j % 2 else "rad/s"},
                 "accel": {"columns": [f"a{j}{a}" for a in "xyz"],
                           "unit": "g" if j % 2 else "m/s^2"},
                 "mount": {"body": imu.body, "xyz_m": list(imu.xyz),
                           "rpy_rad": list(imu.rpy)}}
        if counter is not None:
            entry["sample_column"] = f"seq{j}"
        imus.append(entry)
    link_imus = {"rate_hz": 75.0, "imus": imus}
    if counter is not None:
        link_imus["sample_wrap"] = COUNTERS[counter][1]
    return load_config(CsvColumnMap, data=yaml.safe_dump(
        {"time_column": "time_s", "sample_rate_hz": 1000.0, "link_imus": link_imus}))


@pytest.mark.parametrize("counter", [*COUNTERS, None], ids=[*COUNTERS, "no_sample_column"])
def test_a_csv_export_on_own_clocks_gets_each_imus_true_rows(own_clocks, tmp_path, counter):
    # the own-clocks log written as a board's CSV export (IMUs at 73-77 Hz held on 1 kHz
    # rows) and imported with a column map: with a sample column per IMU the log records
    # each IMU's true rows; without one, the IMU methods infer them per IMU (what
    # imu_estimates reads), as from the npz that records none
    from drake_jointest.logs.csv_import import import_csv

    _, own, _ = own_clocks
    truth = own.sensor_sample_rows("link_gyro", sensors=6)
    if counter == "seq16":   # the 16-bit counters wrap inside the log
        assert all(65500 + rows.size > 65536 for rows in truth)
    path = own_clocks_csv(tmp_path / "own.csv", own, counter=counter)
    log = import_csv(path, own_clocks_map(own, counter=counter), sanity_checks=False)
    np.testing.assert_allclose(log.channel("link_gyro"), own.channel("link_gyro"),
                               rtol=4e-16, atol=0.0)
    np.testing.assert_allclose(log.channel("link_accel"), own.channel("link_accel"),
                               rtol=4e-16, atol=0.0)
    said = []
    used, one_clock = imu_rows_of_log(log, num_imus=6, rate_hz=75.0, say=said.append)
    assert one_clock is None and has_own_clocks(used)
    if counter is not None:
        assert used is log and said == []
        for name in LINK_IMU_CHANNELS:
            for j, (rows, want) in enumerate(zip(log.sensor_sample_rows(name, sensors=6),
                                                 truth)):
                np.testing.assert_array_equal(rows, want, err_msg=f"{name}, IMU {j}")
        # each IMU's own rate, measured on its rows
        np.testing.assert_allclose(imu_clock_rates(log, num_imus=6, nominal_hz=75.0),
                                   CLOCKS_HZ, atol=0.01)
        return
    assert "sample_rows" not in log.meta
    assert said and said[0].startswith("link_gyro / link_accel: no one clock gives the IMUs' "
                                       "held values; each IMU's own do")
    inferred = used.sensor_sample_rows("link_gyro", sensors=6)
    # the npz without rows infers the same rows (one inference for both sources) ...
    npz = without_imu_rows(own, tmp_path / "no_rows.npz")
    for j, (rows, want) in enumerate(zip(inferred, inferred_imu_clocks(npz, num_imus=6,
                                                                       rate_hz=75.0))):
        np.testing.assert_array_equal(rows, want, err_msg=f"IMU {j}")
    # ... and they are the true rows but where a sample repeats the one before (no change
    # shows it; its row known to within one: test_a_log_without_rows_on_own_clocks_...)
    y = np.hstack([log.channel("link_gyro"), log.channel("link_accel")])
    for j, (rows, want) in enumerate(zip(inferred, truth)):
        assert rows.size == want.size, j
        moved = want[rows != want]
        assert np.abs(rows - want).max() <= 1, j
        cols = [j, 6 + 3 * j, 7 + 3 * j, 8 + 3 * j]
        for r in moved:
            np.testing.assert_array_equal(y[r, cols], y[r - 1, cols], err_msg=f"IMU {j}, {r}")
    # (here one: a sample of J6's 74.5 Hz clock, as from the npz)
    assert [np.array_equal(r, w) for r, w in zip(inferred, truth)] == [True] * 5 + [False]


def has_own_clocks(log: Log) -> bool:
    return all(log.has_separate_clocks(name) for name in LINK_IMU_CHANNELS)
