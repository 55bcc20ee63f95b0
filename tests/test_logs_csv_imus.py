"""Link IMUs from a CSV export: a simulated IMU arm's log written as CSV (other units, signs,
column order) imports to the channels and meta of the simulated log, and `estimate
--methods EKF+Motor` on it gives the simulated log's estimates; the map's and the file's
refusals name the key, the line and the column."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from drake_jointest.cli import main
from drake_jointest.config import load_config
from drake_jointest.logs.csv_import import CsvColumnMap, import_csv, load_column_map
from drake_jointest.logs.format import load_log, save_log
from drake_jointest.validation import ConfigError, DataError

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"
G0 = 9.80665
RATE = 75.0
#: The channels besides the IMUs that EKF+Motor reads (the rough estimate of eq. 3, the static
#: window from v_desired, the jerk noise from a_desired), written in SI.
SI_CHANNELS = ("motor_position", "motor_torque", "ee_accel", "v_desired", "a_desired")
#: IMUs whose columns are written in deg/s and g (the others in rad/s and m/s^2).
DEGREE_IMUS = (1, 3, 5)
#: Per-axis signs of the written columns (IMU 3's accelerometer y and IMU 4's gyro z flipped).
ACCEL_SIGN = {3: [1, -1, 1]}
GYRO_SIGN = {4: [1, 1, -1]}


@pytest.fixture(scope="module")
def sim_log():
    from drake_jointest.experiments.imu_arm import imu_arm_scenario
    from drake_jointest.station.scenario import load_scenario
    from drake_jointest.station.sim_cell import simulate
    return simulate(imu_arm_scenario(load_scenario("realistic"), duration=1.5))


@pytest.fixture(scope="module")
def nominal_imus(sim_log):
    from drake_jointest.experiments.imu_arm import link_imus_of_log
    return link_imus_of_log(sim_log)


def imu_columns(i):
    return [f"imu{i}_g{a}" for a in "xyz"], [f"imu{i}_a{a}" for a in "xyz"]


def write_csv(path, log, *, marks=None, degrees=DEGREE_IMUS):
    """An independent writer: time in s, the IMUs in their units and signs (those of
    ``degrees`` in deg/s and g; the x, y gyro axes, which the simulated uniaxial gyro lacks,
    held as the z axis is: a constant and another IMU's z), ``marks`` (name, values) an extra
    column, full precision."""
    T = log.num_samples
    columns = {"time_s": log.t}
    for name in SI_CHANNELS:
        for j, col in enumerate(log.channel(name).T):
            columns[f"{name}_{j}"] = col
    gyro, accel = log.channel("link_gyro"), log.channel("link_accel")
    for i in reversed(range(gyro.shape[1])):      # another order than the IMUs'
        w = np.column_stack([np.full(T, 0.01 * i), gyro[:, (i + 1) % 6], gyro[:, i]])
        f = accel[:, 3 * i:3 * i + 3]
        if i in degrees:
            w, f = np.degrees(w), f / G0
        w = w * GYRO_SIGN.get(i, [1, 1, 1])
        f = f * ACCEL_SIGN.get(i, [1, 1, 1])
        for names, values in zip(imu_columns(i), (w, f)):
            columns.update(dict(zip(names, values.T)))
    if marks is not None:
        columns[marks[0]] = marks[1]
    return write_columns(path, columns)


def write_columns(path, columns):
    """A CSV file of the named columns (T,) each, every value in full precision."""
    lines = [",".join(columns)]
    for k in range(len(next(iter(columns.values())))):
        lines.append(",".join(repr(float(v[k])) for v in columns.values()))
    path.write_text("\n".join(lines) + "\n")
    return path


def column_map(log, imus, *, rate_hz=RATE, sample_column="", sample_marker="counter",
               degrees=DEGREE_IMUS):
    """The map of write_csv's file (as plain data, for YAML)."""
    channels = {name: {"columns": [f"{name}_{j}" for j in range(log.channel(name).shape[1])]}
                for name in SI_CHANNELS}
    entries = []
    for i, imu in enumerate(imus.imus):
        g, a = imu_columns(i)
        in_degrees = i in degrees
        entries.append({
            "gyro": {"columns": g, "unit": "deg/s" if in_degrees else "rad/s",
                     "sign": GYRO_SIGN.get(i, [])},
            "accel": {"columns": a, "unit": "g" if in_degrees else "m/s^2",
                      "sign": ACCEL_SIGN.get(i, [])},
            "mount": {"body": imu.body, "xyz_m": list(imu.xyz), "rpy_rad": list(imu.rpy)}})
    link_imus = {"imus": entries, "rate_hz": rate_hz}
    if sample_column:
        link_imus.update(sample_column=sample_column, sample_marker=sample_marker)
    return {"time_column": "time_s", "model": log.meta["model"], "sample_rate_hz": 1000.0,
            "accel_mount": log.meta["accel_mount"], "channels": channels,
            "link_imus": link_imus}


def write_map(path, data):
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def load_map(data) -> CsvColumnMap:
    return load_config(CsvColumnMap, data=yaml.safe_dump(data, sort_keys=False))


def test_six_link_imus_import_to_the_simulated_channels_and_meta(tmp_path, sim_log,
                                                                 nominal_imus):
    from drake_jointest.experiments.imu_arm import link_imus_of_log
    from drake_jointest.logs.imu_samples import imu_sample_ticks

    path = write_csv(tmp_path / "arm.csv", sim_log)
    log = import_csv(path, load_map(column_map(sim_log, nominal_imus)), sanity_checks=True)
    # the IMUs in SI are bit-identical, the ones in deg/s and g within the conversion's
    # round-off (x pi/180 of a printed x 180/pi: an ulp or two)
    for name, width in (("link_gyro", 1), ("link_accel", 3)):
        got, want = log.channel(name), sim_log.channel(name)
        assert got.shape == want.shape == (sim_log.num_samples, 6 * width)
        for i in range(6):
            cols = slice(width * i, width * (i + 1))
            if i in DEGREE_IMUS:
                np.testing.assert_allclose(got[:, cols], want[:, cols], rtol=4e-16, atol=1e-300)
            else:
                np.testing.assert_array_equal(got[:, cols], want[:, cols])
    # the meta the estimators read: the nominal IMUs, the rates, no recorded rows (none in
    # the file), and so the rows and ticks of the simulated log's clock
    assert link_imus_of_log(log) == link_imus_of_log(sim_log) == nominal_imus
    assert log.meta["link_imus"]["rate_hz"] == RATE
    for name in ("link_gyro", "link_accel"):
        assert log.meta["rates"][name] == sim_log.meta["rates"][name] == RATE
        assert log.unit(name) == sim_log.unit(name)
    assert "sample_rows" not in log.meta
    for a, b in zip(imu_sample_ticks(log, "link_gyro", rate_hz=RATE, also=("link_accel",)),
                    imu_sample_ticks(sim_log, "link_gyro", rate_hz=RATE,
                                     also=("link_accel",))):
        np.testing.assert_array_equal(a, b)


def ekf_motor(tmp_path, name, source):
    """EKF+Motor's estimates (q, v, a) by `estimate --methods EKF+Motor` on ``source``."""
    from drake_jointest.logs.estimates import load_estimates

    out = tmp_path / f"est_{name}.npz"
    assert main(["estimate", *source, "--methods", "EKF+Motor", "--out", str(out),
                 "--quiet"]) == 0
    run = load_estimates(out)[0]["EKF+Motor"]
    return run.q, run.v, run.a


@pytest.fixture(scope="module")
def simulated_estimates(sim_log, tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim_estimates")
    return ekf_motor(folder, "npz", ["--log", str(save_log(folder / "sim.npz", sim_log))])


@pytest.mark.parametrize("degrees", [(), DEGREE_IMUS], ids=["si", "deg_and_g"])
def test_estimate_ekf_motor_on_the_csv_equals_the_simulated_log(
        tmp_path, sim_log, nominal_imus, simulated_estimates, degrees):
    csv = write_csv(tmp_path / "arm.csv", sim_log, degrees=degrees)
    columns = write_map(tmp_path / "arm.yaml", column_map(sim_log, nominal_imus,
                                                          degrees=degrees))
    estimates = ekf_motor(tmp_path, "csv", ["--log", str(csv), "--columns", str(columns)])
    for got, want in zip(estimates, simulated_estimates):
        assert got.shape == want.shape and np.all(np.isfinite(got))
        if not degrees:   # SI columns printed in full: the same numbers, the same estimates
            np.testing.assert_array_equal(got, want)
        else:             # the deg/s and g columns' round-off (measured: q 4e-15 rad,
            # v 1.7e-12 rad/s, a 3.2e-10 rad/s^2 of 42)
            np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-10 * np.abs(want).max())


@pytest.mark.parametrize("marker", ["counter", "flag"])
def test_a_sample_column_records_the_rows_and_survives_the_npz(tmp_path, sim_log,
                                                               nominal_imus, marker):
    truth = sim_log.sample_rows("link_gyro")           # the simulated IMUs' clock
    new = np.zeros(sim_log.num_samples, dtype=bool)
    new[truth] = True
    # a sequence number that starts anywhere, or 1 on the rows with a new sample
    marks = (np.cumsum(new) + 40 if marker == "counter" else new.astype(float))
    path = write_csv(tmp_path / "arm.csv", sim_log, marks=("imu_seq", marks))
    data = column_map(sim_log, nominal_imus, rate_hz=0.0, sample_column="imu_seq",
                      sample_marker=marker)
    log = import_csv(path, load_map(data))
    for name in ("link_gyro", "link_accel"):
        np.testing.assert_array_equal(log.sample_rows(name), truth)
    # no declared rate: measured over the marked rows (one row of 1 ms in 1.5 s)
    assert log.meta["rates"]["link_gyro"] == pytest.approx(RATE, rel=2e-3)
    assert log.meta["link_imus"]["rate_hz"] == log.meta["rates"]["link_accel"]
    # written and read back as the same rows
    saved = save_log(tmp_path / "arm.npz", log)
    back = load_log(saved)
    np.testing.assert_array_equal(back.sample_rows("link_accel"), truth)
    # a declared rate the marks contradict is refused
    data["link_imus"]["rate_hz"] = 100.0
    with pytest.raises(DataError, match=r"column 'imu_seq' marks \d+ new link IMU samples in "
                                        r".* but link_imus.rate_hz is 100 Hz: off by more "
                                        r"than 5 %"):
        import_csv(path, load_map(data))


def test_the_example_map_reads_a_simulated_arms_export(tmp_path, sim_log, nominal_imus):
    from drake_jointest.experiments.imu_arm import link_imus_of_log

    example = load_column_map(EXAMPLES / "link_imus.yaml")
    T = sim_log.num_samples
    truth = sim_log.sample_rows("link_gyro")
    new = np.zeros(T, dtype=bool)
    new[truth] = True
    # the export the example describes: SI sensor bus, the IMUs in deg/s and g, a counter
    columns = {"t_s": sim_log.t, "imu_seq": np.cumsum(new)}
    for name, channel in example.channels.items():
        columns.update(zip(channel.columns, sim_log.channel(name).T))
    gyro, accel = sim_log.channel("link_gyro"), sim_log.channel("link_accel")
    for i, imu in enumerate(example.link_imus.imus):
        w = np.column_stack([np.zeros(T), np.zeros(T), gyro[:, i]])
        columns.update(zip(imu.gyro.columns, np.degrees(w).T))
        columns.update(zip(imu.accel.columns, (accel[:, 3 * i:3 * i + 3] / G0).T))
    log = import_csv(write_columns(tmp_path / "arm.csv", columns), example, sanity_checks=True)
    np.testing.assert_allclose(log.channel("link_gyro"), gyro, rtol=4e-16, atol=0.0)
    np.testing.assert_allclose(log.channel("link_accel"), accel, rtol=4e-16, atol=0.0)
    np.testing.assert_array_equal(log.sample_rows("link_accel"), truth)
    imported = link_imus_of_log(log)
    assert imported.rate_hz == RATE and len(imported.imus) == len(nominal_imus.imus) == 6
    for got, want in zip(imported.imus, nominal_imus.imus):   # the nominal mounts (to 1e-17)
        assert got.body == want.body
        np.testing.assert_allclose(got.xyz, want.xyz, rtol=0.0, atol=1e-15)
        np.testing.assert_allclose(got.rpy, want.rpy, rtol=0.0, atol=1e-15)


# ------------------------------------------------------------------ refusals, on a small file
SMALL_MAP = """
time_column: t
channels:
  motor_position: {columns: [q1]}
link_imus:
  rate_hz: 200
  sample_column: seq
  imus:
    - gyro: {columns: [gx, gy, gz], unit: deg/s}
      accel: {columns: [ax, ay, az], unit: g}
      mount: {body: link_1, xyz_m: [0.1, 0.0, 0.0], rpy_rad: [0.0, 0.0, 0.0]}
    - gyro: {columns: [hx, hy, hz]}
      accel: {columns: [bx, by, bz]}
      mount: {body: link_2, xyz_m: [0.1, 0.0, 0.0], rpy_rad: [0.0, 0.0, 0.0]}
"""
SMALL_T = 40


def small_csv(path, seq=None, *, samples=None):
    """40 rows at 1 kHz, IMUs at 200 Hz (a new value every 5th row), ``seq`` its counter;
    ``samples`` (T,) the sample each row holds, if not those."""
    rng = np.random.default_rng(4)
    k = np.arange(SMALL_T) // 5 if samples is None else np.asarray(samples)
    T = k.size
    held = rng.normal(size=(k.max() + 1, 12))[k]
    seq = k if seq is None else seq
    header = ["t", "q1", "gx", "gy", "gz", "ax", "ay", "az", "hx", "hy", "hz", "bx", "by", "bz",
              "seq"]
    lines = [",".join(header)]
    for r in range(T):
        lines.append(",".join(repr(float(v)) for v in (1e-3 * r, 0.0, *held[r], seq[r])))
    path.write_text("\n".join(lines) + "\n")
    return path, held


def test_the_small_map_imports(tmp_path):
    path, held = small_csv(tmp_path / "imu.csv")
    log = import_csv(path, load_config(CsvColumnMap, data=SMALL_MAP))
    np.testing.assert_allclose(log.channel("link_gyro"),
                               np.column_stack([np.radians(held[:, 2]), held[:, 8]]),
                               rtol=1e-15)
    np.testing.assert_allclose(log.channel("link_accel"),
                               np.hstack([G0 * held[:, 3:6], held[:, 9:12]]), rtol=1e-15)
    np.testing.assert_array_equal(log.sample_rows("link_gyro"), np.arange(0, SMALL_T, 5))
    assert log.meta["link_imus"] == {"imus": [
        {"body": "link_1", "xyz": [0.1, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]},
        {"body": "link_2", "xyz": [0.1, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]}], "rate_hz": 200.0}


@pytest.mark.parametrize("old, new, message", [
    ("columns: [gx, gy, gz]", "columns: [gx, gz]",
     r"link_imus\.imus\[0\]\.gyro\.columns must list 3 columns \(the x, y, z axes of the IMU "
     r"frame\), got 2: \['gx', 'gz'\]"),
    ("columns: [bx, by, bz]", "columns: [bx, by, bz, q1]",
     r"link_imus\.imus\[1\]\.accel\.columns must list 3 columns .* got 4"),
    ("      mount: {body: link_2, xyz_m: [0.1, 0.0, 0.0], rpy_rad: [0.0, 0.0, 0.0]}\n", "",
     r"link_imus\.imus: give a mount for every IMU or for none \(missing for \[1\]\)"),
    ("unit: deg/s", "unit: g", r"link_imus\.imus\[0\]\.gyro\.unit 'g' converts to m/s\^2, "
                               r"not rad/s"),
    ("unit: g}", "unit: deg}", r"link_imus\.imus\[0\]\.accel\.unit 'deg' converts to rad, "
                               r"not m/s\^2"),
    ("  sample_column: seq", "  sample_column: seq\n  sample_marker: toggle",
     r"link_imus\.sample_marker"),
    ("  rate_hz: 200", "  rate_hz: -1", r"link_imus\.rate_hz must be >= 0"),
    ("  rate_hz: 200", "  rate_hz: 200\n  sample_wrap: -65536",
     r": link_imus\.sample_wrap must be >= 0 \(the sample counter's modulus, 0 = never "
     r"wraps\), got -65536\.0$"),
    ("  rate_hz: 200", "  rate_hz: 200\n  sample_wrap: .nan",
     r": link_imus\.sample_wrap must be >= 0 .*got nan$"),
    ("  rate_hz: 200", "  rate_hz: 200\n  sample_wrap: .inf",
     r": link_imus\.sample_wrap must be >= 0 .*got inf$"),
    ("  sample_column: seq", "  sample_column: seq\n  sample_marker: flag\n  sample_wrap: 256",
     r": link_imus\.sample_wrap 256\.0 is a counter's modulus; sample_marker is 'flag'$"),
    ("  motor_position: {columns: [q1]}", "  link_gyro: {columns: [q1]}",
     r"channels\.link_gyro: link_gyro is made by link_imus; map it in one place"),
    ("gyro: {columns: [hx, hy, hz]}", "gyro: {columns: [hx, hy, hz], side: joint}",
     r"link_imus\.imus\[1\]\.gyro\.side 'joint' applies to motor_position"),
])
def test_bad_link_imu_maps_name_the_key(old, new, message):
    assert old in SMALL_MAP
    with pytest.raises(ConfigError, match=message):
        load_config(CsvColumnMap, data=SMALL_MAP.replace(old, new))


def test_bad_sample_columns_name_the_line(tmp_path):
    k = np.arange(SMALL_T) // 5
    column_map = load_config(CsvColumnMap, data=SMALL_MAP)
    back = k.astype(float)
    back[21] = 2.0                                           # row 21 is on line 23
    with pytest.raises(DataError, match=r"imu\.csv: column 'seq': line 23: the sample counter "
                                        r"goes back \(4\.0 -> 2\.0\)"):
        import_csv(small_csv(tmp_path / "imu.csv", seq=back)[0], column_map)
    late = k.astype(float)
    late[10] = 1.0                  # the IMU's third sample shows on row 10, marked on row 11
    with pytest.raises(DataError, match=r"column 'seq': line 12: the link IMU values change, "
                                        r"but the counter marks no new sample there \(1 such"):
        import_csv(small_csv(tmp_path / "imu.csv", seq=late)[0], column_map)
    flagged = load_config(CsvColumnMap, data=SMALL_MAP.replace(
        "  sample_column: seq", "  sample_column: seq\n  sample_marker: flag"))
    flags = (np.arange(SMALL_T) % 5 == 0).astype(float)
    flags[12] = 2.0
    with pytest.raises(DataError, match=r"column 'seq': line 14: a sample flag must be 0 or 1, "
                                        r"got 2\.0"):
        import_csv(small_csv(tmp_path / "imu.csv", seq=flags)[0], flagged)
    nan = k.astype(float)
    nan[3] = math.nan
    with pytest.raises(DataError, match=r"column 'seq': line 5: the sample counter is not "
                                        r"finite"):
        import_csv(small_csv(tmp_path / "imu.csv", seq=nan)[0], column_map)
    missing = load_config(CsvColumnMap, data=SMALL_MAP.replace("sample_column: seq",
                                                               "sample_column: imu_seq"))
    with pytest.raises(DataError, match=r"missing columns \['imu_seq'\]"):
        import_csv(small_csv(tmp_path / "imu.csv")[0], missing)


#: 150 rows at 1 kHz with the IMUs' 16-bit microsecond stamp as their counter: 5000 us a
#: sample, so it wraps (65535 -> 0) twice, at 65.5 ms and 131 ms.
WRAP_T = 150


def wrap_samples(*, drop=()):
    """The sample each of WRAP_T rows holds: sample k from row 5k on; the samples in
    ``drop`` are lost (their rows hold the one before)."""
    k = np.arange(WRAP_T) // 5
    for m in drop:
        k = np.where(k == m, m - 1, k)
    return k


def stamp_counter(samples):
    """The IMUs' stamp [us] of each row's sample, unwrapped (it never decreases): sample k
    is taken at 5000 k us (a lost sample's stamp is skipped)."""
    return 5000.0 * samples


def test_a_16_bit_counter_that_wraps_twice_gives_the_unwrapped_rows(tmp_path):
    samples = wrap_samples(drop=(13,))      # the sample after the first wrap is lost
    unwrapped = stamp_counter(samples)
    wrapped = np.mod(unwrapped, 65536.0)
    assert np.count_nonzero(np.diff(wrapped) < 0) == 2 and wrapped.max() < 65536
    plain = load_config(CsvColumnMap, data=SMALL_MAP)
    wrapping = load_config(CsvColumnMap, data=SMALL_MAP.replace(
        "  sample_column: seq", "  sample_column: seq\n  sample_wrap: 65536"))
    truth = import_csv(small_csv(tmp_path / "a.csv", seq=unwrapped, samples=samples)[0], plain)
    log = import_csv(small_csv(tmp_path / "b.csv", seq=wrapped, samples=samples)[0], wrapping)
    rows = truth.sample_rows("link_gyro")
    # the rows where the held values change, less the lost sample's (rows 60-69 hold sample 12)
    np.testing.assert_array_equal(rows, np.setdiff1d(np.arange(0, WRAP_T, 5), [65]))
    for name in ("link_gyro", "link_accel"):
        np.testing.assert_array_equal(log.sample_rows(name), rows)
    assert log.meta["rates"] == truth.meta["rates"]
    # an unwrapped counter read with the modulus: the same rows (its steps are < half a wrap)
    np.testing.assert_array_equal(import_csv(tmp_path / "a.csv", wrapping).sample_rows(
        "link_gyro"), rows)
    # without the modulus the wrap is a decrease: refused naming the line and the key
    first = int(np.flatnonzero(np.diff(wrapped) < 0)[0]) + 1      # row 70, line 72
    with pytest.raises(DataError, match=rf"b\.csv: column 'seq': line {first + 2}: the sample "
                                        rf"counter goes back \(60000\.0 -> 4464\.0\).*declare "
                                        rf"its modulus, link_imus\.sample_wrap"):
        import_csv(tmp_path / "b.csv", plain)


def test_a_decrease_that_is_no_wrap_is_refused_naming_the_line(tmp_path):
    wrapping = load_config(CsvColumnMap, data=SMALL_MAP.replace(
        "  sample_column: seq", "  sample_column: seq\n  sample_wrap: 65536"))
    samples = wrap_samples()
    back = np.mod(stamp_counter(samples), 65536.0)
    back[101:] = back[100]                  # the stamp goes back by 2 us on row 101 (line 103)
    back[101] -= 2.0
    with pytest.raises(DataError, match=r"b\.csv: column 'seq': line 103: the sample counter "
                                        r"jumps \(34464\.0 -> 34462\.0\), which a wrap at "
                                        r"65536 does not explain"):
        import_csv(small_csv(tmp_path / "b.csv", seq=back, samples=samples)[0], wrapping)
    # a step forward of half a wrap or more is as much a step back: refused too
    jump = np.mod(stamp_counter(samples), 65536.0)
    jump[40:] = np.mod(jump[40:] + 40000.0, 65536.0)
    with pytest.raises(DataError, match=r"column 'seq': line 42: the sample counter jumps "
                                        r"\(35000\.0 -> 14464\.0\)"):
        import_csv(small_csv(tmp_path / "b.csv", seq=jump, samples=samples)[0], wrapping)


def test_without_a_sample_column_the_rows_are_left_to_the_held_values(tmp_path):
    from drake_jointest.logs.imu_samples import imu_sample_ticks

    column_map = load_config(CsvColumnMap, data=SMALL_MAP.replace("  sample_column: seq\n",
                                                                  ""))
    log = import_csv(small_csv(tmp_path / "imu.csv")[0], column_map)
    assert "sample_rows" not in log.meta and log.meta["rates"]["link_gyro"] == 200.0
    rows, ticks = imu_sample_ticks(log, "link_gyro", also=("link_accel",))
    np.testing.assert_array_equal(rows, np.arange(0, SMALL_T, 5))
    np.testing.assert_array_equal(ticks, rows)


# ------------------------------------------------------------------ IMUs on their own clocks
OWN_CLOCKS_MAP = SMALL_MAP.replace("  sample_column: seq\n", "").replace(
    "      mount: {body: link_1,", "      sample_column: seq1\n      mount: {body: link_1,"
).replace("      mount: {body: link_2,", "      sample_column: seq2\n      mount: {body: link_2,")


def own_clocks_csv(path):
    """60 rows at 1 kHz: IMU 1 every 5th row from row 0, IMU 2 every 6th from row 2 (its own
    clock, 167 Hz), each with its own sequence counter."""
    T = 60
    rng = np.random.default_rng(7)
    k1 = np.arange(T) // 5
    k2 = np.maximum(np.arange(T) - 2, -1) // 6 + 1
    held = np.hstack([rng.normal(size=(T, 6))[k1], rng.normal(size=(T, 6))[k2]])
    header = ["t", "q1", "gx", "gy", "gz", "ax", "ay", "az", "hx", "hy", "hz", "bx", "by", "bz",
              "seq1", "seq2"]
    lines = [",".join(header)]
    for r in range(T):
        lines.append(",".join(repr(float(v)) for v in (1e-3 * r, 0.0, *held[r], k1[r],
                                                        100 + k2[r])))
    path.write_text("\n".join(lines) + "\n")
    return path, held, (np.flatnonzero(np.diff(k1, prepend=-1)),
                        np.flatnonzero(np.diff(k2, prepend=-1)))


def test_a_sample_column_per_imu_records_rows_per_imu(tmp_path):
    path, held, (rows1, rows2) = own_clocks_csv(tmp_path / "imu.csv")
    column_map = load_config(CsvColumnMap, data=OWN_CLOCKS_MAP.replace("rate_hz: 200",
                                                                       "rate_hz: 0"))
    log = import_csv(path, column_map)
    for name in ("link_gyro", "link_accel"):
        assert log.has_separate_clocks(name)
        got = log.sensor_sample_rows(name, sensors=2)
        np.testing.assert_array_equal(got[0], rows1)
        np.testing.assert_array_equal(got[1], rows2)
    # the slowest IMU's measured rate (IMU 2: a sample every 6 ms)
    assert log.meta["rates"]["link_gyro"] == pytest.approx(1000.0 / 6.0, rel=1e-9)
    back = load_log(save_log(tmp_path / "imu.npz", log))
    np.testing.assert_array_equal(back.sensor_sample_rows("link_accel", sensors=2)[1], rows2)
    with pytest.raises(DataError, match=r"channel 'link_gyro': its 2 sensors are on separate "
                                        r"clocks"):
        back.sample_rows("link_gyro")
    # IMU 2's column does not mark IMU 1's samples: the column is named
    swapped = load_config(CsvColumnMap, data=OWN_CLOCKS_MAP.replace("seq1", "tmp").replace(
        "seq2", "seq1").replace("tmp", "seq2").replace("rate_hz: 200", "rate_hz: 0"))
    with pytest.raises(DataError, match=r"column 'seq2': line \d+: the link IMU values change, "
                                        r"but the counter marks no new sample there"):
        import_csv(path, swapped)


def test_sample_columns_are_shared_or_per_imu_not_both():
    with pytest.raises(ConfigError, match=r"link_imus: give either one sample_column for all "
                                          r"IMUs or one per IMU .* missing for \[1\]"):
        load_config(CsvColumnMap, data=OWN_CLOCKS_MAP.replace("      sample_column: seq2\n",
                                                              ""))
    with pytest.raises(ConfigError, match=r"and the shared one is 'seq'"):
        load_config(CsvColumnMap, data=OWN_CLOCKS_MAP.replace(
            "  rate_hz: 200\n", "  rate_hz: 200\n  sample_column: seq\n"))
