"""The npz log format: bit-exact round trip, safe writes, and every refused input named."""

import json
import zipfile

import numpy as np
import pytest

from drake_jointest.fileio import OutputExistsError
from drake_jointest.logs import format as logformat
from drake_jointest.logs.format import Log, load_log, make_meta, save_log, validate_log
from drake_jointest.validation import DataError

T = 200
H = 1e-3


def make_log(seed: int = 0, num_samples: int = T) -> Log:
    rng = np.random.default_rng(seed)
    t = np.arange(num_samples) * H
    channels = {
        "motor_position": rng.normal(size=(num_samples, 6)),
        "motor_torque": rng.normal(size=(num_samples, 6)),
        "ee_accel": rng.normal(size=(num_samples, 3)),
        "q_load": rng.normal(size=(num_samples, 6)),
        "v_load": rng.normal(size=(num_samples, 6)),
        "a_load": rng.normal(size=(num_samples, 6)),
        "q_desired": rng.normal(size=(num_samples, 6)),  # an extra channel
    }
    meta = make_meta(model="fanuc_m16ib20", rates={"motor_position": 1000.0},
                     config="time_step: 0.001\n", seed=seed)
    return Log(t=t, channels=channels, meta=meta)


def write_npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def good_arrays(log=None):
    log = log or make_log()
    meta = json.dumps({"format": "drake_jointest.log", "version": 1, "units": {}})
    return {"t": log.t, "meta": np.array(meta), **log.channels}


def test_round_trip_is_bit_exact(tmp_path):
    log = make_log()
    path = save_log(tmp_path / "run.npz", log)
    loaded = load_log(path, required=["motor_position", "ee_accel"], expected_rate_hz=1000.0)
    assert loaded.t.tobytes() == log.t.tobytes()
    assert list(loaded.channels) == list(log.channels)  # order and unknown channels kept
    for name, y in log.channels.items():
        assert loaded.channels[name].dtype == np.float64
        assert loaded.channels[name].tobytes() == y.tobytes(), name
    assert loaded.meta["model"] == "fanuc_m16ib20"
    assert loaded.meta["config"] == "time_step: 0.001\n"
    assert loaded.meta["units"]["motor_torque"] == "N*m"
    assert loaded.unit("q_desired") == ""
    assert loaded.has_ground_truth
    assert loaded.sample_period == pytest.approx(H, rel=1e-12)
    assert loaded.report.extra_channels == ["q_desired"]
    # No pickles anywhere: every member loads with allow_pickle=False, meta is unicode.
    with zipfile.ZipFile(path) as zf:
        assert sorted(zf.namelist()) == sorted(f"{k}.npy" for k in ["t", "meta", *log.channels])
    with np.load(path, allow_pickle=False) as npz:
        assert npz["meta"].dtype.kind == "U"


def test_channel_lookup_names_what_is_there():
    log = make_log()
    with pytest.raises(DataError, match=r"'link_gyro'.*motor_position"):
        log.channel("link_gyro")
    no_truth = Log(t=log.t, channels={"motor_position": log.channels["motor_position"]})
    assert not no_truth.has_ground_truth


def test_refuses_overwrite_and_force_overwrites(tmp_path):
    path = save_log(tmp_path / "run.npz", make_log(seed=0))
    with pytest.raises(OutputExistsError, match="exists"):
        save_log(path, make_log(seed=1))
    old, new = make_log(seed=0).channels["ee_accel"], make_log(seed=1).channels["ee_accel"]
    assert np.array_equal(load_log(path).channels["ee_accel"], old)
    save_log(path, make_log(seed=1), force=True)
    assert np.array_equal(load_log(path).channels["ee_accel"], new)


def test_failing_write_leaves_nothing(tmp_path, monkeypatch):
    def savez_then_fail(file, **arrays):
        with open(file, "wb") as f:
            f.write(b"PK\x03\x04 half an archive")
        raise OSError("disk full")

    monkeypatch.setattr(logformat.np, "savez", savez_then_fail)
    with pytest.raises(OSError, match="disk full"):
        save_log(tmp_path / "run.npz", make_log())
    assert list(tmp_path.iterdir()) == []


def test_failing_overwrite_keeps_the_old_file(tmp_path, monkeypatch):
    path = save_log(tmp_path / "run.npz", make_log(seed=0))
    before = path.read_bytes()

    def fail(file, **arrays):
        raise KeyboardInterrupt

    monkeypatch.setattr(logformat.np, "savez", fail)
    with pytest.raises(KeyboardInterrupt):
        save_log(path, make_log(seed=1), force=True)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]


def test_save_refuses_invalid_logs(tmp_path):
    log = make_log()
    log.channels["ee_accel"] = log.channels["ee_accel"][:-1]
    with pytest.raises(DataError, match=r"'ee_accel'.*\(T=200, width\).*\(199, 3\)"):
        save_log(tmp_path / "a.npz", log)
    log = make_log()
    log.channels["bad name"] = np.zeros((T, 1))
    with pytest.raises(DataError, match="invalid channel name 'bad name'"):
        save_log(tmp_path / "b.npz", log)
    log = make_log()
    log.meta["obj"] = object()
    with pytest.raises(DataError, match="not JSON-serializable"):
        save_log(tmp_path / "c.npz", log)
    assert list(tmp_path.iterdir()) == []


def test_missing_file_and_not_an_npz(tmp_path):
    with pytest.raises(DataError, match=r"nothere\.npz does not exist"):
        load_log(tmp_path / "nothere.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(DataError, match=r"text\.npz"):
        load_log(tmp_path / "text.npz")
    np.save(tmp_path / "plain.npy", np.zeros(3))
    with pytest.raises(DataError, match=r"plain\.npy: not an \.npz"):
        load_log(tmp_path / "plain.npy")


def test_truncated_file_names_the_file(tmp_path):
    path = save_log(tmp_path / "run.npz", make_log())
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 30, 100):
        (tmp_path / "cut.npz").write_bytes(data[:cut])
        with pytest.raises(DataError, match=r"cut\.npz"):
            load_log(tmp_path / "cut.npz")


def test_time_must_be_present_finite_and_increasing(tmp_path):
    arrays = good_arrays()
    del arrays["t"]
    with pytest.raises(DataError, match=r"no 't' array"):
        load_log(write_npz(tmp_path / "a.npz", **arrays))
    arrays = good_arrays()
    arrays["t"] = arrays["t"].reshape(-1, 1)
    with pytest.raises(DataError, match=r"'t' must be 1-D.*\(200, 1\)"):
        load_log(write_npz(tmp_path / "b.npz", **arrays))
    arrays = good_arrays()
    arrays["t"] = arrays["t"].copy()
    arrays["t"][17] = np.nan
    with pytest.raises(DataError, match=r"not finite at sample 17"):
        load_log(write_npz(tmp_path / "c.npz", **arrays))
    arrays = good_arrays()
    arrays["t"] = arrays["t"].copy()
    arrays["t"][42] = arrays["t"][41]
    with pytest.raises(DataError, match=r"strictly increasing; sample 42 has t\[42\] = 0\.041"):
        load_log(write_npz(tmp_path / "d.npz", **arrays))


def test_meta_must_be_json_of_this_format(tmp_path):
    cases = {
        "notjson": (np.array("{not json"), "not valid JSON"),
        "list": (np.array("[1, 2]"), "must be a JSON object"),
        "format": (np.array(json.dumps({"format": "other", "version": 1})), "meta.format"),
        "version": (np.array(json.dumps({"format": "drake_jointest.log", "version": 7})),
                    "unsupported log version 7"),
        "bytes": (np.frombuffer(b"{}", dtype=np.uint8), "0-d unicode"),
    }
    for key, (meta, message) in cases.items():
        arrays = good_arrays()
        arrays["meta"] = meta
        with pytest.raises(DataError, match=message):
            load_log(write_npz(tmp_path / f"{key}.npz", **arrays))
    arrays = good_arrays()
    del arrays["meta"]
    with pytest.raises(DataError, match="no 'meta' array"):
        load_log(write_npz(tmp_path / "nometa.npz", **arrays))


def test_channels_must_be_real_2d_with_t_rows(tmp_path):
    cases = {
        "shape1d": (np.zeros(T), r"'ee_accel' must have shape \(T=200, width\), got \(200,\)"),
        "rows": (np.zeros((T + 1, 3)), r"'ee_accel'.*got \(201, 3\)"),
        "complex": (np.zeros((T, 3), dtype=complex), r"'ee_accel' must hold real.*complex"),
        "string": (np.full((T, 3), "a"), r"'ee_accel' must hold real.*<U1"),
        "bool": (np.zeros((T, 3), dtype=bool), r"'ee_accel' must hold real.*bool"),
    }
    for key, (value, message) in cases.items():
        arrays = good_arrays()
        arrays["ee_accel"] = value
        with pytest.raises(DataError, match=message):
            load_log(write_npz(tmp_path / f"{key}.npz", **arrays))
    arrays = good_arrays()
    arrays["ee_accel"] = np.ones((T, 3), dtype=np.int32)  # integers are converted
    assert load_log(write_npz(tmp_path / "int.npz", **arrays)).channels["ee_accel"].dtype == float


def test_object_arrays_are_refused_without_unpickling(tmp_path):
    arrays = good_arrays()
    arrays["ee_accel"] = np.array([[object()]] * T, dtype=object)
    with pytest.raises(DataError, match=r"'ee_accel\.npy'.*Python objects"):
        load_log(write_npz(tmp_path / "obj.npz", **arrays))


def test_nonfinite_samples_named_and_allowed_on_request(tmp_path):
    arrays = good_arrays()
    arrays["ee_accel"] = arrays["ee_accel"].copy()
    arrays["ee_accel"][[33, 90], 1] = [np.inf, np.nan]
    path = write_npz(tmp_path / "nan.npz", **arrays)
    with pytest.raises(DataError, match=r"'ee_accel' is not finite at sample 33 \(column 1"):
        load_log(path)
    log = load_log(path, allow_nonfinite=True)
    assert list(log.report.nonfinite) == ["ee_accel"]
    np.testing.assert_array_equal(log.report.nonfinite["ee_accel"], [33, 90])
    assert np.isnan(log.channels["ee_accel"][90, 1])  # kept as data


def test_missing_required_channels_listed(tmp_path):
    path = save_log(tmp_path / "run.npz", make_log())
    with pytest.raises(DataError, match=r"missing required channels \['link_gyro', 'link_accel'\]"
                                        r".*'a_load', 'ee_accel'"):
        load_log(path, required=["motor_position", "link_gyro", "link_accel"])


def test_rate_mismatch_names_both(tmp_path):
    path = save_log(tmp_path / "run.npz", make_log())
    with pytest.raises(DataError, match=r"rate 1000 Hz.*expected 500 Hz"):
        load_log(path, expected_rate_hz=500.0)
    assert load_log(path, expected_rate_hz=1005.0, rate_tolerance=0.01).report.rate_hz == \
        pytest.approx(1000.0)


def test_gaps_refused_unless_allowed_and_recorded(tmp_path):
    log = make_log()
    keep = np.ones(T, dtype=bool)
    keep[[50, 51, 52, 120]] = False  # 3 samples missing after 49, 1 after 119 (new index 116)
    path = save_log(tmp_path / "gaps.npz", log.select(keep))
    with pytest.raises(DataError, match=r"gap in 't' after sample 49.*2 gaps"):
        load_log(path)
    report = load_log(path, allow_gaps=True).report
    np.testing.assert_array_equal(report.gaps, [49, 116])
    assert report.skipped == 4
    assert "2 gaps (4 samples skipped)" in report.summary()


def test_huge_declared_shape_refused_from_header(tmp_path):
    # A member whose header declares 10^12 x 6 float64 but holds 48 bytes.
    path = tmp_path / "huge.npz"
    save_log(path, make_log())
    header = np.lib.format.header_data_from_array_1_0(np.zeros((2, 6)))
    header["shape"] = (10**12, 6)
    with zipfile.ZipFile(path, "a") as zf, zf.open("huge_channel.npy", "w") as f:
        np.lib.format.write_array_header_1_0(f, header)
        f.write(np.zeros(6).tobytes())
    with pytest.raises(DataError, match=r"huge_channel\.npy.*\(1000000000000, 6\).*limit"):
        load_log(path)


def test_size_mismatch_between_header_and_member_refused(tmp_path):
    path = tmp_path / "lying.npz"
    save_log(path, make_log())
    header = np.lib.format.header_data_from_array_1_0(np.zeros((T, 6)))
    with zipfile.ZipFile(path, "a") as zf, zf.open("short.npy", "w") as f:
        np.lib.format.write_array_header_1_0(f, header)
        f.write(np.zeros((T - 1) * 6).tobytes())
    with pytest.raises(DataError, match=r"short\.npy.*truncated or corrupt"):
        load_log(path)


def test_validate_log_on_in_memory_log():
    log = make_log()
    log.t = log.t.astype(np.float32).astype(np.int64)  # all zeros: not increasing
    with pytest.raises(DataError, match="strictly increasing; sample 1"):
        validate_log(log)
    report = validate_log(make_log(), required=["q_load"])
    assert report.num_samples == T and report.gaps.size == 0 and report.skipped == 0
