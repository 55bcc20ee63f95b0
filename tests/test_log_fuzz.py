"""Fuzzing the readers: damaged or hostile input is always a DataError, never another
exception type and never a hang (bounded, derandomized examples, so the run is reproducible)."""

import io
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drake_jointest.logs.csv_import import CsvChannel, CsvColumnMap, import_csv
from drake_jointest.logs.format import Log, load_log, save_log
from drake_jointest.validation import DataError

FUZZ = settings(derandomize=True, max_examples=40, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

T = 50


def valid_log_bytes() -> bytes:
    """A small valid log, written by save_log."""
    rng = np.random.default_rng(5)
    log = Log(t=np.arange(T) * 1e-3, channels={"motor_position": rng.normal(size=(T, 2)),
                                               "ee_accel": rng.normal(size=(T, 3))},
              meta={"model": "planar_2link"})
    with tempfile.TemporaryDirectory() as folder:
        return save_log(Path(folder) / "valid.npz", log).read_bytes()


VALID = valid_log_bytes()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("log_fuzz")


def load_bytes(folder: Path, data: bytes, **kwargs):
    """load_log on ``data``: returns the Log, or None for a DataError; anything else fails."""
    path = folder / "fuzz.npz"
    path.write_bytes(data)
    try:
        return load_log(path, **kwargs)
    except DataError:
        return None


def npz_bytes(**arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def good_members():
    meta = np.array('{"format": "drake_jointest.log", "version": 1, "units": {}}')
    return {"t": np.arange(T) * 1e-3, "meta": meta, "ee_accel": np.zeros((T, 3))}


def test_valid_bytes_load(scratch):
    assert load_bytes(scratch, VALID) is not None


@FUZZ
@given(cut=st.integers(min_value=0, max_value=len(VALID) - 1))
def test_truncated_files(scratch, cut):
    assert load_bytes(scratch, VALID[:cut]) is None


@FUZZ
@given(flips=st.lists(st.tuples(st.integers(0, len(VALID) - 1), st.integers(1, 255)),
                      min_size=1, max_size=8))
def test_flipped_bytes(scratch, flips):
    data = bytearray(VALID)
    for position, mask in flips:
        data[position] ^= mask
    log = load_bytes(scratch, bytes(data))  # either a DataError or a log that passed every check
    if log is not None:
        assert log.t.ndim == 1 and np.all(np.diff(log.t) > 0)
        assert all(y.dtype == np.float64 and y.shape[0] == log.t.size
                   for y in log.channels.values())


WRONG_VALUES = st.sampled_from([
    np.array([[object()]] * T, dtype=object),
    np.full((T, 2), "text"),
    np.full((T, 2), b"bytes"),
    np.zeros((T, 2), dtype=complex),
    np.zeros((T, 2), dtype=bool),
    np.zeros((T, 2), dtype="datetime64[ns]"),
    np.zeros((T, 2), dtype=[("a", float), ("b", int)]),
    np.zeros((T, 2, 2)),
    np.zeros((T,)),
    np.zeros((T - 1, 2)),
    np.zeros((0, 2)),
    np.zeros((T, 0)),
    np.float64(1.0),
])


@FUZZ
@given(value=WRONG_VALUES, member=st.sampled_from(["t", "meta", "ee_accel"]))
def test_wrong_dtypes_and_shapes(scratch, value, member):
    arrays = good_members()
    arrays[member] = value
    assert load_bytes(scratch, npz_bytes(**arrays)) is None


def huge_member_bytes(shape, dtype) -> bytes:
    buffer = io.BytesIO(npz_bytes(**good_members()))
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
              "shape": tuple(shape)}
    with zipfile.ZipFile(buffer, "a") as zf, zf.open("huge.npy", "w") as f:
        np.lib.format.write_array_header_2_0(f, header)
        f.write(b"\x00" * 64)
    return buffer.getvalue()


@FUZZ
@given(shape=st.lists(st.integers(0, 2**62), min_size=1, max_size=4),
       dtype=st.sampled_from(["<f8", "<f4", "<i8", "u1"]))
def test_huge_dimensions(scratch, shape, dtype):
    # A few bytes of data whatever the header declares: refused from the header alone, before
    # any allocation (a shape whose size happens to be 64 bytes is a valid but wrong array).
    log = load_bytes(scratch, huge_member_bytes(shape, dtype))
    if log is not None:
        assert np.prod(shape) * np.dtype(dtype).itemsize == 64


@FUZZ
@given(index=st.integers(0, T - 1), bad=st.sampled_from([np.nan, np.inf, -np.inf]))
def test_nonfinite_timestamps(scratch, index, bad):
    arrays = good_members()
    arrays["t"] = arrays["t"].copy()
    arrays["t"][index] = bad
    assert load_bytes(scratch, npz_bytes(**arrays), allow_nonfinite=True, allow_gaps=True) is None


# ---- CSV ------------------------------------------------------------------------------------

COLUMN_MAP = CsvColumnMap(time_column="t", channels={
    "motor_position": CsvChannel(columns=["e1", "e2"], unit="counts",
                                 counts_per_revolution=4096.0),
    "ee_accel": CsvChannel(columns=["ax"], unit="g")})
VALID_CSV = "t,e1,e2,ax\n" + "".join(f"{k * 1e-3!r},{k},{-k},{0.01 * k!r}\n" for k in range(T))


def import_text(folder: Path, data: bytes):
    path = folder / "fuzz.csv"
    path.write_bytes(data)
    try:
        return import_csv(path, COLUMN_MAP)
    except DataError:
        return None


def test_valid_csv_imports(scratch):
    assert import_text(scratch, VALID_CSV.encode()) is not None


@FUZZ
@given(data=st.binary(max_size=400))
def test_csv_random_bytes(scratch, data):
    import_text(scratch, data)  # any outcome but an exception other than DataError


@FUZZ
@given(text=st.text(alphabet=st.sampled_from(list("t,e12ax\n\r\"0.-5eE+nai ;\x00")),
                    max_size=300))
def test_csv_random_text(scratch, text):
    import_text(scratch, ("t,e1,e2,ax\n" + text).encode())


@FUZZ
@given(cut=st.integers(0, len(VALID_CSV) - 1),
       flips=st.lists(st.tuples(st.integers(0, len(VALID_CSV) - 1), st.integers(1, 127)),
                      max_size=4))
def test_csv_truncated_and_flipped(scratch, cut, flips):
    data = bytearray(VALID_CSV.encode())
    for position, mask in flips:
        data[position] ^= mask
    log = import_text(scratch, bytes(data[:cut]))
    if log is not None:
        assert np.all(np.diff(log.t) > 0) and np.all(np.isfinite(log.channels["ee_accel"]))


def imu_rows_log(rows) -> Log:
    return Log(t=np.arange(T) * 1e-3, channels={"link_gyro": np.zeros((T, 2))},
               meta={"sample_rows": {"link_gyro": rows}})


@FUZZ
@given(st.sets(st.integers(0, T - 1)).map(sorted),
       st.lists(st.sets(st.integers(0, T - 1), min_size=1).map(sorted), min_size=2,
                max_size=2))
def test_sample_rows_round_trip_exactly(scratch, shared, per_imu):
    # the compressed encoding inside meta: any strictly increasing rows come back as they
    # were, one set or one per IMU
    for rows in (shared, per_imu):
        path = save_log(scratch / "rows.npz", imu_rows_log(rows), force=True)
        back = load_log(path)
        if rows and isinstance(rows[0], list):
            assert [r.tolist() for r in back.sensor_sample_rows("link_gyro",
                                                                sensors=len(rows))] == rows
        else:
            assert back.sample_rows("link_gyro").tolist() == rows


@FUZZ
@given(st.integers(0, 10**6), st.integers(0, 255), st.integers(-3, 3))
def test_a_tampered_sample_rows_record_is_a_data_error(scratch, where, byte, count_change):
    # a byte of the encoded record's data replaced, or its count changed: the rows load
    # exactly as written or the file is refused (DataError), never another exception
    import json
    rows = list(range(0, T, 7))
    path = save_log(scratch / "rows.npz", imu_rows_log(rows), force=True)
    with np.load(path) as npz:
        members = {name: npz[name] for name in npz.files}
    meta = json.loads(str(members["meta"]))
    record = meta["sample_rows"]["link_gyro"]
    data = bytearray(record["data"].encode())
    data[where % len(data)] = byte
    record["data"] = data.decode("latin-1")
    record["count"] += count_change
    members["meta"] = np.array(json.dumps(meta), dtype=np.str_)
    log = load_bytes(scratch, npz_bytes(**members))
    if log is not None:
        assert log.sample_rows("link_gyro").tolist() == rows
