"""CSV import: a log written as CSV in other units and column order imports back unchanged."""

import math

import numpy as np
import pytest

from drake_jointest.logs.csv_import import (CsvChannel, CsvColumnMap, import_csv,
                                            load_column_map)
from drake_jointest.logs.format import Log
from drake_jointest.validation import ConfigError, DataError

CPR = 2.0**17  # encoder counts per motor revolution
G0 = 9.80665

COLUMN_MAP_YAML = f"""
time_column: time_ms
time_unit: ms
model: planar_2link
channels:
  motor_position:
    columns: [enc2, enc1]
    unit: counts
    counts_per_revolution: {CPR}
  motor_torque:
    columns: [cur1, cur2]
    unit: "1"
    scale: 0.25         # torque constant, N m per A
  ee_accel:
    columns: [ax, ay, az]
    unit: g
  q_load:
    columns: [q1_deg, q2_deg]
    unit: deg
  q_desired:
    columns: [qd1, qd2]
"""


def make_log(num_samples=300, seed=3) -> Log:
    rng = np.random.default_rng(seed)
    t = np.arange(num_samples) * 1e-3
    return Log(t=t, channels={
        "motor_position": rng.uniform(-50.0, 50.0, size=(num_samples, 2)),
        "motor_torque": rng.normal(size=(num_samples, 2)),
        "ee_accel": rng.normal(scale=9.81, size=(num_samples, 3)),
        "q_load": rng.uniform(-math.pi, math.pi, size=(num_samples, 2)),
        "q_desired": rng.normal(size=(num_samples, 2)),
    })


def write_csv(path, log: Log):
    """An independent writer: other units, shuffled column order, full precision."""
    columns = {
        "az": log.channels["ee_accel"][:, 2] / G0,
        "qd2": log.channels["q_desired"][:, 1],
        "enc1": log.channels["motor_position"][:, 0] * CPR / (2 * math.pi),
        "q2_deg": np.degrees(log.channels["q_load"][:, 1]),
        "time_ms": log.t * 1e3,
        "cur2": log.channels["motor_torque"][:, 1] / 0.25,
        "ax": log.channels["ee_accel"][:, 0] / G0,
        "enc2": log.channels["motor_position"][:, 1] * CPR / (2 * math.pi),
        "unused": np.zeros(log.t.size),
        "q1_deg": np.degrees(log.channels["q_load"][:, 0]),
        "ay": log.channels["ee_accel"][:, 1] / G0,
        "cur1": log.channels["motor_torque"][:, 0] / 0.25,
        "qd1": log.channels["q_desired"][:, 0],
    }
    lines = [",".join(columns)]
    for k in range(log.t.size):
        lines.append(",".join(repr(float(v[k])) for v in columns.values()))
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def column_map(tmp_path) -> CsvColumnMap:
    (tmp_path / "map.yaml").write_text(COLUMN_MAP_YAML)
    return load_column_map(tmp_path / "map.yaml")


def test_csv_round_trip(tmp_path, column_map):
    log = make_log()
    imported = import_csv(write_csv(tmp_path / "run.csv", log), column_map,
                          required=["motor_position"], expected_rate_hz=1000.0)
    np.testing.assert_allclose(imported.t, log.t, rtol=1e-12, atol=0)
    # enc2 is listed first: component order follows the map, not the file.
    expected = dict(log.channels)
    expected["motor_position"] = log.channels["motor_position"][:, ::-1]
    assert list(imported.channels) == ["motor_position", "motor_torque", "ee_accel", "q_load",
                                       "q_desired"]
    for name, y in expected.items():
        np.testing.assert_allclose(imported.channels[name], y, rtol=1e-12, atol=0, err_msg=name)
    assert imported.meta["model"] == "planar_2link"
    assert imported.meta["units"] == {"motor_position": "rad", "motor_torque": "N*m",
                                      "ee_accel": "m/s^2", "q_load": "rad", "q_desired": ""}
    assert "counts_per_revolution" in imported.meta["column_map"]


def test_integer_counts_convert_exactly(tmp_path):
    path = tmp_path / "enc.csv"
    path.write_text("t;c\n0.0;0\n0.001;1024\n0.002;-4096\n")
    column_map = CsvColumnMap(time_column="t", delimiter=";", channels={
        "motor_position": CsvChannel(columns=["c"], unit="counts", counts_per_revolution=4096)})
    log = import_csv(path, column_map)
    np.testing.assert_array_equal(log.channels["motor_position"][:, 0],
                                  [0.0, math.pi / 2, -2 * math.pi])


def test_missing_column_named_with_header(tmp_path, column_map):
    path = tmp_path / "run.csv"
    write_csv(path, make_log())
    text = path.read_text().replace("q2_deg", "q2_degrees", 1)
    path.write_text(text)
    with pytest.raises(DataError, match=r"missing columns \['q2_deg'\]; the header has "
                                        r"\['az', 'qd2', 'enc1', 'q2_degrees'"):
        import_csv(path, column_map)


def small_map():
    return CsvColumnMap(time_column="t", channels={"ee_accel": CsvChannel(columns=["a"])})


@pytest.mark.parametrize("text, message", [
    ("t,a\n0,1\n0.001,x1\n", r"line 3, column 'a': cannot parse 'x1'"),
    ("t,a\n0,1\n0.001,2,3\n", r"line 3 has 3 fields, the header has 2 \(ragged"),
    ("t,a\n0,1\n0.001\n", r"line 3 has 1 fields"),
    ("", r"empty file"),
    ("   \n\n", r"empty file"),
    ("t,a\n", r"no data rows"),
    ("t,a\n0,1\n", r"at least 2 samples"),
    ("t,a\n0,1\n0,2\n", r"strictly increasing; sample 1"),
    ("t,a\n0,1\nnan,2\n", r"'t' is not finite at sample 1"),
    ("t,a\n0,1\n0.001,inf\n", r"'ee_accel' is not finite at sample 1"),
    ("t,t\n0,1\n", r"duplicate header names \['t'\]"),
    ("t,a\n0,\"1\n", r"malformed CSV"),
    ("t,a\n0,1\x00\n", r"malformed CSV|cannot parse"),
])
def test_bad_csv_refused_with_line_and_column(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=message):
        import_csv(path, small_map())


def test_blank_lines_keep_line_numbers(tmp_path):
    path = tmp_path / "blank.csv"
    path.write_text("t,a\n0,1\n\n0.001,2\n0.002,oops\n")
    with pytest.raises(DataError, match=r"line 5, column 'a'"):
        import_csv(path, small_map())


def test_not_utf8_and_missing_file(tmp_path):
    path = tmp_path / "latin.csv"
    path.write_bytes(b"t,a\n0,\xff\n")
    with pytest.raises(DataError, match=r"not UTF-8"):
        import_csv(path, small_map())
    with pytest.raises(DataError, match=r"nothere\.csv does not exist"):
        import_csv(tmp_path / "nothere.csv", small_map())


@pytest.mark.parametrize("yaml, message", [
    ("time_unit: min\nchannels: {ee_accel: {columns: [a]}}", r"time_unit.*'min'"),
    ("channels: {motor_position: {columns: [a], unit: counts}}",
     r"channels\.motor_position\.counts_per_revolution.*0\.0"),
    ("channels: {ee_accel: {columns: [a], unit: deg}}", r"ee_accel\.unit 'deg' converts to rad"),
    ("channels: {ee_accel: {columns: [a], unit: furlong}}", r"ee_accel\.unit.*'furlong'"),
    ("channels: {ee_accel: {columns: [a], scale: 0}}", r"ee_accel\.scale.*0\.0"),
    ("channels: {ee_accel: {columns: []}}", r"ee_accel\.columns"),
    ("channels: {}", r"channels must map"),
    ("channels: {ee_accel: {colums: [a]}}", r"colums"),
])
def test_bad_column_map_is_a_config_error(tmp_path, yaml, message):
    (tmp_path / "map.yaml").write_text(yaml)
    with pytest.raises(ConfigError, match=message):
        load_column_map(tmp_path / "map.yaml")
