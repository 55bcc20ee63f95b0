"""Recorded sample rows in the npz: compressed row differences inside ``meta``, not JSON
lists; files written the old way still load; select, window and channel selection keep them
right; bad rows are refused naming the channel."""

import base64
import json
import zlib

import numpy as np
import pytest
from test_logs_csv_imus import OWN_CLOCKS_MAP, own_clocks_csv

from drake_jointest.config import load_config
from drake_jointest.logs.csv_import import CsvColumnMap, import_csv
from drake_jointest.logs.format import (
    MAX_META_CHARS,
    SAMPLE_ROWS_ENCODING,
    Log,
    encode_sample_rows,
    load_log,
    make_meta,
    save_log,
)
from drake_jointest.logs.imu_samples import with_imu_rows
from drake_jointest.validation import DataError

T = 2000
EVERY = 13    # a 77 Hz IMU on 1 kHz rows


def imu_log(num_samples=T, every=EVERY) -> Log:
    rng = np.random.default_rng(8)
    rows = np.arange(0, num_samples, every)
    return Log(t=np.arange(num_samples) * 1e-3, channels={
        "motor_position": rng.normal(size=(num_samples, 2)),
        "link_gyro": rng.normal(size=(num_samples, 2)),
        "link_accel": rng.normal(size=(num_samples, 6))},
        meta=make_meta(rates={"link_gyro": 1e3 / every, "link_accel": 1e3 / every},
                       sample_rows={"link_gyro": rows.tolist(), "link_accel": rows}))


def save_old_format(path, log: Log):
    """The writer before: the rows as JSON lists inside ``meta``."""
    meta = {**log.meta, "units": {}, "sample_rows": {
        name: np.asarray(rows).tolist() for name, rows in log.meta["sample_rows"].items()}}
    np.savez(path, t=log.t, meta=np.array(json.dumps(meta), dtype=np.str_), **log.channels)
    return path


def members(path):
    with np.load(path) as npz:
        return {name: npz[name] for name in npz.files}


def stored_rows(path) -> dict:
    return json.loads(str(members(path)["meta"]))["sample_rows"]


def test_rows_are_compressed_inside_meta(tmp_path):
    log = imu_log()
    rows = np.arange(0, T, EVERY)
    path = save_log(tmp_path / "log.npz", log)
    # the archive keeps one member per channel plus t and meta (the format's contract)
    assert set(members(path)) == {"t", "meta", "motor_position", "link_gyro", "link_accel"}
    for name, record in stored_rows(path).items():
        assert record["encoding"] == SAMPLE_ROWS_ENCODING and record["count"] == rows.size
        assert len(record["data"]) < 100   # 154 rows of one repeated difference
    assert log.meta["sample_rows"]["link_gyro"] == rows.tolist()   # the caller's log as it was
    back = load_log(path)
    assert back.sample_rows("link_accel").dtype == np.int64
    # meta keeps the file's records (JSON-native), the rows decode from them
    assert back.meta["sample_rows"] == stored_rows(path)
    np.testing.assert_array_equal(back.sample_rows("link_gyro"), rows)
    # select and window renumber them as before (rows dropped with their samples)
    part = back.window(0.1, 0.5)
    kept = rows[(rows >= 100) & (rows <= 500)] - 100
    np.testing.assert_array_equal(part.sample_rows("link_gyro"), kept)
    np.testing.assert_array_equal(part.select(np.arange(part.num_samples) % 2 == 0)
                                  .sample_rows("link_accel"), kept[kept % 2 == 0] // 2)
    # and are written again in the encoding
    np.testing.assert_array_equal(load_log(save_log(tmp_path / "part.npz", part))
                                  .sample_rows("link_accel"), kept)


def test_irregular_rows_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    rows = np.sort(rng.choice(T, size=300, replace=False))
    log = imu_log()
    log.meta["sample_rows"] = {"link_gyro": rows}
    back = load_log(save_log(tmp_path / "log.npz", log))
    np.testing.assert_array_equal(back.sample_rows("link_gyro"), rows)


def test_a_file_written_the_old_way_still_loads(tmp_path):
    log = imu_log()
    rows = np.arange(0, T, EVERY)
    path = save_old_format(tmp_path / "old.npz", log)
    assert stored_rows(path)["link_gyro"] == rows.tolist()
    old = load_log(path)
    for name in ("link_gyro", "link_accel"):
        np.testing.assert_array_equal(old.sample_rows(name), rows)
    np.testing.assert_array_equal(old.window(0.1, 0.5).sample_rows("link_gyro"),
                                  rows[(rows >= 100) & (rows <= 500)] - 100)
    # re-saved, it has the encoding and the same rows
    new = save_log(tmp_path / "new.npz", old)
    assert stored_rows(new)["link_gyro"]["encoding"] == SAMPLE_ROWS_ENCODING
    np.testing.assert_array_equal(load_log(new).sample_rows("link_gyro"), rows)


@pytest.mark.parametrize("layout", ["encoded", "old"])
def test_a_channel_selection_reads_the_rows_of_its_channels(tmp_path, layout):
    log = imu_log()
    path = (save_log(tmp_path / "log.npz", log) if layout == "encoded"
            else save_old_format(tmp_path / "log.npz", log))
    some = load_log(path, channels=["link_gyro"])
    assert set(some.meta["sample_rows"]) == {"link_gyro"}
    assert sorted(some.report.unread_channels) == ["link_accel", "motor_position"]
    np.testing.assert_array_equal(some.sample_rows("link_gyro"), np.arange(0, T, EVERY))
    none = load_log(path, channels=["motor_position"])
    assert "sample_rows" not in none.meta


def write_meta_rows(path, rows):
    """The IMU log with ``meta["sample_rows"]`` replaced by ``rows`` (as the file holds it)."""
    log = imu_log()
    meta = {**log.meta, "sample_rows": rows}
    np.savez(path, t=log.t, meta=np.array(json.dumps(meta), dtype=np.str_), **log.channels)
    return path


def encoded(rows, count=None, **changes):
    steps = np.diff(np.asarray(rows), prepend=0).astype("<i8").tobytes()
    record = {"encoding": SAMPLE_ROWS_ENCODING,
              "count": len(rows) if count is None else count,
              "data": base64.b64encode(zlib.compress(steps)).decode()}
    record.update(changes)
    return record


BOMB = base64.b64encode(zlib.compress(bytes(8 * 10**7))).decode()  # 80 MB of zeros


@pytest.mark.parametrize("rows, message", [
    ({"link_gyro": [0, 1.5]}, r"meta\['sample_rows'\]\['link_gyro'\] must be a 1-D list of "
                              r"integer row indices, got dtype float64"),
    # a list of row lists is rows per sensor (own clocks): a 2-D entry of one is still refused
    ({"link_gyro": [[[0]], [[13]]]}, r"\['link_gyro'\]\[0\] \(sensor 0's own clock\) must "
                                     r"be a 1-D list of integer row indices, got dtype int64 "
                                     r"shape \(1, 1\)"),
    ({"link_gyro": [[0], [13], [5]]}, r"\['link_gyro'\] holds rows of 3 sensors, which do "
                                      r"not split the channel's 2 columns evenly"),
    ({"link_gyro": [[0, 5], [3, 2]]}, r"\['link_gyro'\]\[1\] \(sensor 1's own clock\) must "
                                      r"be strictly increasing"),
    ({"link_gyro": [0, [5, 9]]}, r"\['link_gyro'\] must be a 1-D list of integer row "
                                 r"indices or one such list per sensor"),
    ({"link_gyro": [encoded([0, 5]), encoded([0, 5], count=3)]},
     r"\['link_gyro'\]\[1\]\['data'\] must hold 3 rows"),
    ({"link_gyro": [0, 5, 5, 9]}, r"meta\['sample_rows'\]\['link_gyro'\] must be strictly "
                                  r"increasing row indices in \[0, 2000\)"),
    ({"link_gyro": [0, 5, T]}, r"must be strictly increasing"),
    ({"link_gyro": encoded([0, 5, T])}, r"must be strictly increasing"),
    ({"link_gyro": encoded([0, 5, 9], count=4)}, r"\['data'\] must hold 4 rows"),
    ({"link_gyro": encoded([0, 5], count=T + 1)}, r"\['count'\] must be an integer in "
                                                  r"\[0, 2000\], got 2001"),
    ({"link_gyro": encoded([0, 5], count=2, data=BOMB)}, r"\['data'\] must hold 2 rows"),
    ({"link_gyro": encoded([0, 5], data="not base64!")}, r"\['data'\] is not "
                                                         r"delta-int64-zlib-base64 data"),
    ({"link_gyro": encoded([0, 5], encoding="gzip")}, r"must be a list of rows or"),
    ({"link_gyro": {"count": 2}}, r"must be a list of rows or"),
    ({"ee_accel": [0, 5]}, r"sample rows recorded for 'ee_accel', which is no channel of the "
                           r"file"),
    ([0, 5], r"'meta.sample_rows' must be an object"),
])
def test_bad_rows_in_a_file_are_refused(tmp_path, rows, message):
    path = write_meta_rows(tmp_path / "bad.npz", rows)
    with pytest.raises(DataError, match=message) as error:
        load_log(path)
    assert str(path) in str(error.value)


def test_bad_rows_are_refused_at_save(tmp_path):
    log = imu_log()
    log.meta["sample_rows"]["q_load"] = [0, 1]
    with pytest.raises(DataError, match=r"meta\['sample_rows'\] names 'q_load', which is no "
                                        r"channel of the log"):
        save_log(tmp_path / "a.npz", log)
    log = imu_log()
    log.meta["sample_rows"]["link_gyro"] = [3, 2]
    with pytest.raises(DataError, match=r"\['link_gyro'\] must be strictly increasing"):
        save_log(tmp_path / "b.npz", log)
    assert not any(tmp_path.iterdir())


def test_an_hour_of_imu_rows_stays_small(tmp_path):
    """An hour at 1 kHz: 75 Hz IMU rows (the clock's row differences 13, 13, 14, ...) and
    1 kHz IMU rows (every row). As JSON lists the 1 kHz rows would be over the reader's
    meta limit; encoded, both take under a hundredth of it (measured: 70 k characters, zlib's
    ratio tops out near 1000:1)."""
    num = 3_600_000
    slow = np.unique(np.ceil(np.arange(0, num / 1e3, 1 / 75.0) * 1e3).astype(np.int64))
    slow = slow[slow < num]
    log = Log(t=np.arange(num) * 1e-3, channels={"link_gyro": np.zeros((num, 1)),
                                                "link_accel": np.zeros((num, 1))},
              meta=make_meta(sample_rows={"link_gyro": slow, "link_accel": np.arange(num)}))
    path = save_log(tmp_path / "hour.npz", log)
    with np.load(path) as npz:
        meta_chars = len(str(npz["meta"]))
    assert meta_chars < MAX_META_CHARS / 100
    back = load_log(path)
    np.testing.assert_array_equal(back.sample_rows("link_gyro"), slow)
    np.testing.assert_array_equal(back.sample_rows("link_accel"), np.arange(num))
    # the same rows as JSON lists: more characters than the reader accepts
    listed = len(json.dumps({"a": slow.tolist(), "b": np.arange(num).tolist()}))
    assert listed > MAX_META_CHARS


def own_clocks_log() -> tuple[Log, list[np.ndarray]]:
    """The IMU log with its two IMUs on their own clocks (77 Hz from row 0, 71 Hz from 5)."""
    log = imu_log()
    rows = [np.arange(0, T, EVERY), np.arange(5, T, 14)]
    log.meta["sample_rows"] = {"link_gyro": rows, "link_accel": [r.tolist() for r in rows]}
    return log, rows


def test_rows_per_sensor_round_trip_and_renumber(tmp_path):
    log, rows = own_clocks_log()
    path = save_log(tmp_path / "log.npz", log)
    stored = stored_rows(path)["link_gyro"]
    assert [r["encoding"] for r in stored] == [SAMPLE_ROWS_ENCODING] * 2
    back = load_log(path)
    assert back.has_separate_clocks("link_gyro") and back.has_separate_clocks("link_accel")
    for name in ("link_gyro", "link_accel"):
        for got, want in zip(back.sensor_sample_rows(name, sensors=2), rows):
            assert got.dtype == np.int64
            np.testing.assert_array_equal(got, want)
    part = back.window(0.1, 0.5)
    for got, want in zip(part.sensor_sample_rows("link_gyro", sensors=2), rows):
        np.testing.assert_array_equal(got, want[(want >= 100) & (want <= 500)] - 100)
    # a channel selection keeps the rows of the channels read, per sensor
    some = load_log(path, channels=["link_accel"])
    assert set(some.meta["sample_rows"]) == {"link_accel"}
    np.testing.assert_array_equal(some.sensor_sample_rows("link_accel", sensors=2)[1], rows[1])
    # no one set of rows for the channel; the shared form is every sensor's
    with pytest.raises(DataError, match=r"channel 'link_gyro': its 2 sensors are on separate "
                                        r"clocks"):
        back.sample_rows("link_gyro")
    shared = load_log(save_log(tmp_path / "shared.npz", imu_log()))
    assert not shared.has_separate_clocks("link_gyro")
    one = shared.sensor_sample_rows("link_gyro", sensors=2)
    assert len(one) == 2 and all(np.array_equal(r, np.arange(0, T, EVERY)) for r in one)
    with pytest.raises(DataError, match=r"meta\['sample_rows'\]\['link_gyro'\] holds rows of "
                                        r"2 sensors, the channel is read as 1"):
        back.sensor_sample_rows("link_gyro", sensors=1)
    with pytest.raises(DataError, match=r"channel 'link_accel' \(6 columns\) cannot hold 4 "
                                        r"sensors"):
        back.sensor_sample_rows("link_accel", sensors=4)


# ------------------------------------------------- meta stays JSON-native with rows in it
@pytest.mark.parametrize("layout", ["one_clock", "own_clocks", "old"])
def test_logs_loaded_from_one_file_have_equal_meta(tmp_path, layout):
    # the rows stay encoded in meta (the decoded arrays are Log.sample_rows' cache), so
    # ``meta == meta`` compares plain data instead of raising on arrays, and meta is JSON
    log, rows = own_clocks_log() if layout == "own_clocks" else (imu_log(), None)
    path = (save_old_format(tmp_path / "log.npz", log) if layout == "old"
            else save_log(tmp_path / "log.npz", log))
    a, b = load_log(path), load_log(path)
    assert a.meta == b.meta
    assert json.loads(json.dumps(a.meta)) == a.meta
    # the reads decode the rows; meta is still what it was, and still equal
    for got in (a, b):
        sets = (got.sensor_sample_rows("link_gyro", sensors=2) if rows is not None
                else [got.sample_rows("link_gyro")])
        for r, want in zip(sets, rows or [np.arange(0, T, EVERY)]):
            np.testing.assert_array_equal(r, want)
    assert a.meta == b.meta
    # select, window and a save / load give comparable meta too, with the same rows
    assert a.window(0.1, 0.5).meta == b.window(0.1, 0.5).meta
    c = load_log(save_log(tmp_path / "again.npz", a))
    assert c.meta["sample_rows"] == a.meta["sample_rows"]
    if layout != "old":   # (the old writer left the units to the reader; save_log fills them)
        assert c.meta == a.meta
    # a log whose rows differ has another meta
    other = imu_log(every=EVERY + 1)
    assert load_log(save_log(tmp_path / "other.npz", other)).meta != a.meta


def test_round_trip_keeps_rows_exact_and_the_cache_follows_meta(tmp_path):
    rng = np.random.default_rng(21)
    irregular = [np.sort(rng.choice(T, size=n, replace=False)) for n in (300, 151)]
    log = imu_log()
    log.meta["sample_rows"] = {"link_gyro": irregular[0], "link_accel": irregular}
    back = load_log(save_log(tmp_path / "log.npz", log))
    np.testing.assert_array_equal(back.sample_rows("link_gyro"), irregular[0])
    for got, want in zip(back.sensor_sample_rows("link_accel", sensors=2), irregular):
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, want)
    # the decoded rows are the cache's: read-only, so no reader can change them
    rows = back.sample_rows("link_gyro")
    with pytest.raises(ValueError, match="read-only"):
        rows[0] = 5
    # a new entry in meta is read anew, not from the cache (encoded or as an array)
    back.meta["sample_rows"]["link_gyro"] = encode_sample_rows(np.arange(0, T, 7))
    np.testing.assert_array_equal(back.sample_rows("link_gyro"), np.arange(0, T, 7))
    back.meta["sample_rows"]["link_gyro"] = np.arange(0, T, 9)
    np.testing.assert_array_equal(back.sample_rows("link_gyro"), np.arange(0, T, 9))
    # rows a caller gave as an array are not made read-only behind its back
    assert back.meta["sample_rows"]["link_gyro"].flags.writeable


def test_imported_logs_have_comparable_meta(tmp_path):
    # the importers record their rows encoded (link_imu_channels): two imports of one CSV
    # file have equal meta, and the rows per IMU they hold are the file's
    path, _, truth = own_clocks_csv(tmp_path / "imu.csv")
    column_map = load_config(CsvColumnMap, data=OWN_CLOCKS_MAP.replace("rate_hz: 200",
                                                                       "rate_hz: 0"))
    a, b = import_csv(path, column_map), import_csv(path, column_map)
    assert a.meta == b.meta and json.loads(json.dumps(a.meta)) == a.meta
    for got, want in zip(a.sensor_sample_rows("link_gyro", sensors=2), truth):
        np.testing.assert_array_equal(got, want)
    # inferred rows put into a log (imu_samples.with_imu_rows) are encoded alike
    c = with_imu_rows(a, list(truth))
    assert c.meta["sample_rows"] == a.meta["sample_rows"]
