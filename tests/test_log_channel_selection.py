"""Issue 16: a command reads only the log channels it uses (``load_log(channels=...)``,
``read_sensor_log(channels=...)``); the channels read are the full reader's, bit for bit, and
the bytes allocated follow the channels read, not the file (counted by tracemalloc, which sees
numpy's buffers)."""

import tracemalloc

import numpy as np
import pytest

from drake_jointest.commands.estimate import log_channels
from drake_jointest.estimators.load_side import SENSOR_PORTS, EstimatorConfig
from drake_jointest.logs.format import Log, load_log, make_meta, save_log
from drake_jointest.logs.reader import read_sensor_log
from drake_jointest.validation import DataError

H = 1e-3
WIDTHS = {"motor_position": 6, "motor_torque": 6, "ee_accel": 3, "q_load": 6, "v_load": 6,
          "a_load": 6, "link_gyro": 6, "link_accel": 18, "tcp_pose": 7}


def make_log(num_samples: int, seed: int = 0) -> Log:
    rng = np.random.default_rng(seed)
    return Log(t=np.arange(num_samples) * H,
               channels={name: rng.normal(size=(num_samples, w)) for name, w in WIDTHS.items()},
               meta=make_meta(rates={"motor_position": 1000.0}))


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "log.npz"
    save_log(path, make_log(3000))
    return path


def test_selected_channels_are_the_full_readers_bit_for_bit(log_file):
    full = load_log(log_file)
    some = load_log(log_file, channels=["ee_accel", "motor_position"],
                    required=["motor_torque"])
    assert set(some.channels) == {"ee_accel", "motor_position", "motor_torque"}
    for name, y in some.channels.items():
        assert y.tobytes() == full.channels[name].tobytes(), name
    assert some.t.tobytes() == full.t.tobytes() and some.meta == full.meta
    assert sorted(some.report.unread_channels) == sorted(set(WIDTHS) - set(some.channels))
    assert full.report.unread_channels == []
    # A name the file lacks is skipped, not refused (the caller names what it may use).
    assert set(load_log(log_file, channels=["ee_accel", "no_such"]).channels) == {"ee_accel"}


def test_allocated_bytes_follow_the_channels_read(log_file):
    """Reading 3 of 9 channels allocates about their bytes (15 of 64 values per sample), and
    reading all allocates at least all of them: the count can tell the two apart."""
    T = 3000

    def allocated(**kwargs) -> int:
        tracemalloc.start()
        log = load_log(log_file, **kwargs)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        del log
        return peak

    some = allocated(channels=list(SENSOR_PORTS))
    every = allocated()
    assert every >= 8 * T * (sum(WIDTHS.values()) + 1)
    # The channels read, t, and at most one member's read buffer (the largest one read).
    assert some <= 8 * T * (15 + 1) * 2


def test_unread_channels_are_not_validated_but_their_headers_are(tmp_path):
    log = make_log(500)
    log.channels["q_load"][10, 2] = np.nan
    path = save_log(tmp_path / "nan.npz", log)
    with pytest.raises(DataError, match="q_load"):
        load_log(path)
    assert "q_load" not in load_log(path, channels=list(SENSOR_PORTS)).channels
    # A member whose data does not match its header is refused even when not read.
    import zipfile

    bad = tmp_path / "bad.npz"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            dst.writestr(info, data[:-8] if info.filename == "q_load.npy" else data)
    with pytest.raises(DataError, match="q_load"):
        load_log(bad, channels=list(SENSOR_PORTS))


def test_missing_required_channel_names_every_channel_of_the_file(tmp_path):
    log = make_log(200)
    del log.channels["motor_torque"]
    path = save_log(tmp_path / "no_torque.npz", log)
    with pytest.raises(DataError, match=r"missing required channels \['motor_torque'\].*q_load"):
        load_log(path, required=["motor_torque"], channels=["ee_accel"])


def test_csv_reader_keeps_the_same_channels(tmp_path):
    """A CSV export is imported whole, then cut to the channels asked for: the same channels
    and values as the npz reader gives."""
    import yaml

    log = make_log(400)
    names = ["motor_position", "ee_accel", "q_load"]
    header = ["time"] + [f"{n}_{j}" for n in names for j in range(WIDTHS[n])]
    rows = np.column_stack([log.t] + [log.channels[n] for n in names])
    csv = tmp_path / "log.csv"
    np.savetxt(csv, rows, delimiter=",", header=",".join(header), comments="", fmt="%.17g")
    columns = tmp_path / "map.yaml"
    columns.write_text(yaml.safe_dump({"time_column": "time", "channels": {
        n: {"columns": [f"{n}_{j}" for j in range(WIDTHS[n])]} for n in names}}))
    some = read_sensor_log(csv, columns=str(columns), channels=["ee_accel", "motor_position"],
                           sanity_checks=False)
    assert set(some.channels) == {"ee_accel", "motor_position"}
    assert some.report.unread_channels == ["q_load"]
    npz = save_log(tmp_path / "same.npz", Log(t=log.t, channels={n: log.channels[n]
                                                                 for n in names}))
    ref = read_sensor_log(npz, channels=["ee_accel", "motor_position"], sanity_checks=False)
    for name in some.channels:
        np.testing.assert_array_equal(some.channels[name], ref.channels[name])


def test_estimate_reads_the_sensor_bus_only_unless_an_imu_method_is_asked_for():
    config = EstimatorConfig()
    assert set(log_channels(["Motor", "KKF-Offline"], config)) == set(SENSOR_PORTS)
    assert log_channels(["KKF-Online", "EKF"], config) is None


def test_a_renamed_channel_is_read_under_its_new_name(tmp_path):
    """Logs of earlier versions name the desired motor acceleration ``a_motor_desired``."""
    log = make_log(300)
    log.channels["a_motor_desired"] = log.channels.pop("q_load")
    path = save_log(tmp_path / "old.npz", log)
    some = load_log(path, channels=["motor_acceleration_desired", "ee_accel"])
    assert set(some.channels) == {"motor_acceleration_desired", "ee_accel"}
    np.testing.assert_array_equal(some.channels["motor_acceleration_desired"],
                                  log.channels["a_motor_desired"])
    assert "a_motor_desired" not in some.report.unread_channels
