"""CSV import: a log written as CSV in other units and column order imports back unchanged."""

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
import pytest

from drake_jointest.cli import main
from drake_jointest.logs.csv_import import (
    CsvChannel,
    CsvColumnMap,
    import_csv,
    load_column_map,
)
from drake_jointest.logs.format import Log, load_log
from drake_jointest.logs.units import unwrap_counter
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
    ("t,a\n0,\"1\n", r"line 2: a quoted field opened on this line is never closed"),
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


# --------------------------------------------------------------------------------------------
# Per-axis conversion, units by name, joint side, clocks, delimiter and decimal detection, and
# the shipped example of a controller export.


EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"
FANUC_N = np.array([150.0, 160.0, 120.0, 80.0, 80.0, 50.0])  # models/fanuc_m16ib20/drives.yaml


def read_example_by_hand():
    """An independent reading of docs/examples/controller_export.csv: split on ';', decimal
    commas by hand, the conversions written out from the map's comments."""
    lines = (EXAMPLES / "controller_export.csv").read_text().splitlines()
    header = lines[0].split(";")
    raw = np.array([[float(c.replace(",", ".")) for c in line.split(";")] for line in lines[1:]])
    col = {name: raw[:, i] for i, name in enumerate(header)}
    offset = np.array([0.0, 90.0, 0.0, 0.0, 0.0, 0.0])
    sign = np.array([1, 1, -1, 1, 1, 1])
    kt = np.array([0.9, 0.9, 0.6, 0.35, 0.35, 0.3])
    q_deg = np.column_stack([col[f"J{j}_pos_deg"] for j in range(1, 7)])
    q_m = FANUC_N * sign * np.radians(q_deg - offset)
    tau = kt * np.column_stack([col[f"J{j}_cur_A"] for j in range(1, 7)])
    f = G0 * np.column_stack([col["acc_x_g"], -col["acc_y_g"], col["acc_z_g"]])
    return col["timestamp_us"] * 1e-6, q_m, tau, f


def test_shipped_controller_export_imports_as_read_by_hand():
    column_map = load_column_map(EXAMPLES / "controller_export.yaml")
    log = import_csv(EXAMPLES / "controller_export.csv", column_map, sanity_checks=True)
    t, q_m, tau, f = read_example_by_hand()
    assert log.meta["csv"] == {"delimiter": ";", "decimal": ","}
    np.testing.assert_allclose(log.t, t, rtol=1e-15, atol=0)
    np.testing.assert_allclose(log.channels["motor_position"], q_m, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(log.channels["motor_torque"], tau, rtol=1e-14, atol=0)
    np.testing.assert_allclose(log.channels["ee_accel"], f, rtol=1e-14, atol=0)
    assert log.meta["accel_mount"]["body"] == "link_6"
    assert log.meta["sample_rate_hz"] == 1000.0
    # Detection instead of the declared delimiter and decimal mark gives the same log.
    auto = dc.replace(column_map, delimiter="auto", decimal="auto")
    again = import_csv(EXAMPLES / "controller_export.csv", auto)
    for name, y in log.channels.items():
        np.testing.assert_array_equal(again.channels[name], y)


def test_import_command_writes_the_same_log(tmp_path):
    out = tmp_path / "robot.npz"
    assert main(["import", "--csv", str(EXAMPLES / "controller_export.csv"), "--columns",
                 str(EXAMPLES / "controller_export.yaml"), "--out", str(out), "--quiet"]) == 0
    written = load_log(out, sanity_checks=True)
    direct = import_csv(EXAMPLES / "controller_export.csv",
                        load_column_map(EXAMPLES / "controller_export.yaml"))
    for name, y in direct.channels.items():
        np.testing.assert_array_equal(written.channels[name], y)
    assert main(["import", "--csv", str(EXAMPLES / "controller_export.csv"), "--out",
                 str(tmp_path / "x.npz")]) == 2  # no --columns


def test_per_axis_offset_sign_scale_and_units(tmp_path):
    path = tmp_path / "axes.csv"
    path.write_text("t_ns\tp1\tp2\ti1\ti2\tax\tay\taz\n"
                    "0\t100\t-3\t2\t-4\t0\t0\t1000\n"
                    "1000000\t612\t5\t1\t0.5\t10\t-20\t990\n")
    column_map = load_config_map("""
time_column: t_ns
time_unit: ns
channels:
  motor_position: {columns: [p1, p2], unit: mrad, offset: [100, 0], sign: [1, -1],
                   axis_scale: [1, 2]}
  motor_torque: {columns: [i1, i2], unit: mA, torque_constant_nm_per_a: [0.5, 2.0]}
  ee_accel: {columns: [ax, ay, az], unit: mg}
""", tmp_path)
    log = import_csv(path, column_map)
    assert log.meta["csv"]["delimiter"] == "\t"
    np.testing.assert_allclose(log.t, [0.0, 1e-3], rtol=1e-15)
    np.testing.assert_allclose(log.channels["motor_position"],
                               [[0.0, 6e-3], [0.512, -10e-3]], rtol=1e-14)
    np.testing.assert_allclose(log.channels["motor_torque"],
                               [[1e-3, -8e-3], [0.5e-3, 1e-3]], rtol=1e-14)
    np.testing.assert_allclose(log.channels["ee_accel"],
                               1e-3 * G0 * np.array([[0, 0, 1000], [10, -20, 990]]), rtol=1e-14)


def load_config_map(text, tmp_path):
    (tmp_path / "map.yaml").write_text(text)
    return load_column_map(tmp_path / "map.yaml")


def test_joint_side_positions_and_torques_use_the_gear_ratios(tmp_path):
    path = tmp_path / "joint.csv"
    q = np.array([[0.1, -0.2, 0.3, 0.0, 0.5, -1.0], [0.11, -0.21, 0.31, 0.01, 0.51, -1.01]])
    tau_l = np.array([[300.0, -160.0, 12.0, 8.0, 4.0, 1.0], [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]])
    lines = ["t," + ",".join(f"q{j}" for j in range(6)) + "," + ",".join(f"u{j}" for j in range(6))]
    for k in range(2):
        lines.append(",".join(repr(float(x)) for x in (k * 1e-3, *q[k], *tau_l[k])))
    path.write_text("\n".join(lines) + "\n")
    column_map = load_config_map(f"""
model: fanuc_m16ib20
time_column: t
channels:
  motor_position: {{columns: [{", ".join(f"q{j}" for j in range(6))}], unit: rad, side: joint}}
  motor_torque: {{columns: [{", ".join(f"u{j}" for j in range(6))}], unit: N*m, side: joint}}
""", tmp_path)
    log = import_csv(path, column_map)
    np.testing.assert_allclose(log.channels["motor_position"], q * FANUC_N, rtol=1e-15)
    np.testing.assert_allclose(log.channels["motor_torque"], tau_l / FANUC_N, rtol=1e-15)
    with pytest.raises(ConfigError, match=r"side 'joint' needs the map's model"):
        load_config_map("channels: {motor_position: {columns: [q0], side: joint}}", tmp_path)
    with pytest.raises(ConfigError, match=r"torque_constant_nm_per_a must be positive"):
        load_config_map("channels: {motor_torque: {columns: [u0], unit: A}}", tmp_path)
    with pytest.raises(ConfigError, match=r"sign must hold \+1 or -1"):
        load_config_map("channels: {ee_accel: {columns: [a], sign: [2]}}", tmp_path)
    with pytest.raises(ConfigError, match=r"offset has 3 entries for 2 columns"):
        load_config_map("channels: {ee_accel: {columns: [a, b], offset: [1, 2, 3]}}", tmp_path)


def test_clock_counter_with_wraps(tmp_path):
    # A 16-bit counter at 10 kHz sampled every 1 ms (10 ticks) wraps every 6.5536 s; start
    # near the top so it wraps twice within the file.
    ticks = (65500 + 10 * np.arange(20000)) % 65536
    t = unwrap_counter(ticks, rate_hz=1e4, wrap=65536)
    np.testing.assert_allclose(t, 1e-3 * np.arange(20000), atol=1e-9)
    with pytest.raises(DataError, match=r"goes back at sample 4.*declare clock_wrap"):
        unwrap_counter(ticks, rate_hz=1e4)
    jumped = ticks.copy()
    jumped[100:] = (jumped[100:] + 40000) % 65536
    with pytest.raises(DataError, match=r"jumps at sample 100"):
        unwrap_counter(jumped, rate_hz=1e4, wrap=65536)
    path = tmp_path / "counter.csv"
    path.write_text("cnt;a\n" + "".join(f"{c};{k},5\n" for k, c in enumerate(ticks[:50])))
    column_map = load_config_map("time_column: cnt\ntime_unit: counter\nclock_rate_hz: 10000\n"
                                 "clock_wrap: 65536\nchannels: {ee_accel: {columns: [a]}}",
                                 tmp_path)
    log = import_csv(path, column_map)
    np.testing.assert_allclose(log.t, 1e-3 * np.arange(50), atol=1e-12)
    np.testing.assert_allclose(log.channels["ee_accel"][:, 0], np.arange(50) + 0.5)


def test_estimate_reads_a_csv_through_the_same_import(tmp_path):
    out = tmp_path / "est.npz"
    args = ["estimate", "--log", str(EXAMPLES / "controller_export.csv"), "--out", str(out),
            "--methods", "Motor", "--quiet"]
    assert main(args) == 2  # a CSV without its column map is refused
    assert main(args + ["--columns", str(EXAMPLES / "controller_export.yaml")]) == 0
    from drake_jointest.logs.estimates import load_estimates

    estimates, _ = load_estimates(out)
    _, q_m, _, _ = read_example_by_hand()
    np.testing.assert_allclose(estimates["Motor"].q, q_m / FANUC_N, rtol=1e-12, atol=1e-12)


def test_unterminated_quote_is_reported_where_it_opened(tmp_path):
    # The reader only fails at the end of the file; the line to fix is where the quote opened,
    # after blank lines and a legitimately quoted field that spans two lines.
    path = tmp_path / "quote.csv"
    path.write_text('t,a\n0,1\n\n0.001,"2"\n0.002,"3\n0.003,4\n0.004,5\n0.005,6\n')
    with pytest.raises(DataError, match=r"line 5: a quoted field opened on this line is never "
                                        r"closed \(the file ends inside it, line 8\)"):
        import_csv(path, small_map())


def test_wrong_delimiter_names_the_delimiter_and_decimal_settings(tmp_path):
    path = tmp_path / "semicolon.csv"
    path.write_text("t;a;b\n0,0;1,5;2,5\n0,001;1,5;2,5\n")
    two = CsvColumnMap(time_column="t", channels={"ee_accel": CsvChannel(columns=["a"])})
    # Detected, nothing to say.
    np.testing.assert_array_equal(import_csv(path, two).t, [0.0, 0.001])
    # Declared ',' against a ';' file: the header splits into one field; the hint names both
    # settings to change.
    with pytest.raises(DataError, match=r"line 2 has 4 fields, the header has 1 \(ragged rows; "
                                        r"read with delimiter ',', but the header line holds "
                                        r"';' 2 times: set delimiter: ';' in the column map "
                                        r"\(and decimal: ','"):
        import_csv(path, dc.replace(two, delimiter=","))
    # The right delimiter with '.' declared: the cell is named as a decimal comma.
    with pytest.raises(DataError, match=r"line 2, column 't': cannot parse '0,0' .* it looks "
                                        r"like a decimal comma: set decimal: ','"):
        import_csv(path, dc.replace(two, delimiter=";", decimal="."))
    # Decimal commas in a ','-separated file: every number splits in two.
    path.write_text("t,a\n0,0,1,5\n")
    with pytest.raises(DataError, match=r"decimal commas need another delimiter"):
        import_csv(path, dc.replace(two, delimiter=","))


def test_the_shipped_example_runs_through_estimate_and_evaluate(tmp_path):
    """docs/column_map.md's flow on the shipped export: its 0.5 s at rest gives the KKF its
    static start, so the default methods run on it as its column map's header says."""
    csv, columns = EXAMPLES / "controller_export.csv", EXAMPLES / "controller_export.yaml"
    est = tmp_path / "est.npz"
    assert main(["estimate", "--log", str(csv), "--columns", str(columns), "--out", str(est),
                 "--quiet"]) == 0
    assert main(["evaluate", "--log", str(csv), "--columns", str(columns), "--estimates",
                 str(est), "--out", str(tmp_path / "rep")]) == 0
    assert (tmp_path / "rep" / "deflections.png").stat().st_size > 10_000
