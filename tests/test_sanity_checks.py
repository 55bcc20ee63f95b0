"""Unit sanity checks at load: the shipped controller export passes; each typical mistake in
its column map is refused with a reason that names it; a 1e6-scaled log is refused by
`estimate` before any estimation; --no-sanity-checks overrides."""

import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from drake_jointest.cli import main
from drake_jointest.config import load_config
from drake_jointest.logs.csv_import import CsvColumnMap, import_csv
from drake_jointest.logs.format import Log, load_log, save_log
from drake_jointest.logs.sanity import check_log, sanity_findings
from drake_jointest.validation import DataError

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"
CSV = EXAMPLES / "controller_export.csv"


def example_map(**changes) -> dict:
    data = yaml.safe_load((EXAMPLES / "controller_export.yaml").read_text())
    for path, value in changes.items():
        node = data
        keys = path.split("__")
        for key in keys[:-1]:
            node = node[key]
        node[keys[-1]] = value
    return data


def import_with(**changes) -> Log:
    column_map = load_config(CsvColumnMap, data=yaml.safe_dump(example_map(**changes)))
    return import_csv(CSV, column_map)


def test_the_shipped_export_passes():
    assert sanity_findings(import_with()) == []


@pytest.mark.parametrize("changes, reason", [
    ({"channels__motor_position__unit": "rad"}, r"degrees read as radians \(declare unit: deg\)"),
    ({"channels__ee_accel__unit": "m/s^2"}, r"the accelerometer logs g, declare unit: g"),
    ({"channels__ee_accel__unit": "m/s^2", "channels__ee_accel__scale": 1000.0},
     r"the accelerometer logs mg"),
    ({"channels__ee_accel__scale": 1e6}, r"ee_accel.*scaled by ~1e6"),
    ({"channels__motor_torque__scale": 1000.0}, r"mN·m read as N·m"),
    ({"channels__motor_torque__axis_scale": [150.0, 160.0, 120.0, 80.0, 80.0, 50.0]},
     r"a joint-side torque at the motor \(declare side: joint"),
    ({"channels__motor_torque__scale": 1e6}, r"motor_torque.*scaled by ~1e\d"),
    ({"time_unit": "ms"}, (r"median sample rate 1 Hz, but the log declares 1000 Hz: the time "
                           r"column is off by 1e3")),
])
def test_each_mistake_is_named(changes, reason):
    findings = sanity_findings(import_with(**changes))
    assert len(findings) == 1, findings
    assert re.search(reason, findings[0]), findings[0]


def test_motor_side_declared_joint_side_is_the_gear_ratio_twice(tmp_path):
    # The example's joint-side angles, converted to the motor side once, then declared
    # joint side again: x N twice.
    log = import_with()
    path = tmp_path / "motor.csv"
    q = np.degrees(log.channels["motor_position"])
    lines = ["t;" + ";".join(f"m{j}" for j in range(6))]
    lines += [";".join(repr(float(x)) for x in (log.t[k], *q[k])) for k in range(log.t.size)]
    path.write_text("\n".join(lines) + "\n")
    column_map = load_config(CsvColumnMap, data=yaml.safe_dump({
        "model": "fanuc_m16ib20", "time_column": "t", "channels": {"motor_position": {
            "columns": [f"m{j}" for j in range(6)], "unit": "deg", "side": "joint"}}}))
    findings = sanity_findings(import_csv(path, column_map))
    assert len(findings) == 1 and "the gear ratio applied twice" in findings[0], findings


def scaled_log(tmp_path, factor: float) -> Path:
    log = import_with()
    scaled = Log(t=log.t, channels={k: v * factor for k, v in log.channels.items()},
                 meta=dict(log.meta))
    return save_log(tmp_path / "scaled.npz", scaled)


def test_a_log_scaled_by_1e6_is_refused_at_load(tmp_path, capsys):
    path = scaled_log(tmp_path, 1e6)
    load_log(path)  # the format itself is sound
    with pytest.raises(DataError, match=r"refused by the unit sanity checks: ee_accel.*"
                                        r"motor_position.*motor_torque"):
        load_log(path, sanity_checks=True)
    assert main(["estimate", "--log", str(path), "--out", str(tmp_path / "est.npz"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "scaled by ~1e6" in err and "--no-sanity-checks overrides" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "est.npz").exists()


def test_no_sanity_checks_overrides(tmp_path, capsys):
    bad_map = tmp_path / "map.yaml"
    bad_map.write_text(yaml.safe_dump(example_map(channels__motor_position__unit="rad")))
    args = ["import", "--csv", str(CSV), "--columns", str(bad_map), "--quiet"]
    assert main(args + ["--out", str(tmp_path / "a.npz")]) == 2
    assert "degrees read as radians" in capsys.readouterr().err
    assert main(args + ["--out", str(tmp_path / "b.npz"), "--no-sanity-checks"]) == 0
    with pytest.raises(DataError, match="degrees read as radians"):
        check_log(load_log(tmp_path / "b.npz"))


def test_joint_side_angles_declared_motor_side_are_told_by_the_accelerometer():
    """q_m too small by N lies within every joint limit; the accelerometer tells: the rigid
    model's specific force along q_m fits the measured one, along q_m / N it does not."""
    from drake_jointest.logs.sanity import check_motor_side

    wrong = import_with(channels__motor_position__side="motor")
    findings = sanity_findings(wrong)
    assert len(findings) == 1, findings
    assert re.search(r"joint-side angles declared motor-side \(declare side: joint", findings[0])
    # The right declaration passes; so does a window at rest, which cannot tell the two apart
    # (the path starts at 1.2 s), and a log without a declared mount.
    assert check_motor_side(import_with()) is None
    assert check_motor_side(wrong.window(1.0, 1.19)) is None
    bare = Log(t=wrong.t, channels=wrong.channels,
               meta={k: v for k, v in wrong.meta.items() if k != "accel_mount"})
    assert check_motor_side(bare) is None
