"""The drake_jointest log format, version 1: one ``.npz`` file, no pickled objects.

Members of the archive:

* ``t``: sample times in seconds, float64, shape (T,), finite and strictly increasing;
* one float64 array per channel, shape (T, width) (the sensor bus, ground truth, extras);
* ``meta``: a 0-d unicode array holding a JSON object with at least
  ``{"format": "drake_jointest.log", "version": 1, "units": {channel: unit}}``, and usually
  ``rates``, ``model`` and ``config`` (YAML text of the run's config);
* ``meta["sample_rows"]`` (optional): per channel of a sensor slower than the rows, the rows
  that hold a new sample (:meth:`Log.sample_rows`), written as {"encoding":
  SAMPLE_ROWS_ENCODING, "count", "data"}: the row differences as little-endian int64,
  zlib-compressed, base64. A fixed-rate sensor's differences repeat: an hour of 75 Hz IMU
  rows on a 1 kHz log takes 14 k characters where a JSON list took 2.3 M, and 1 kHz IMUs'
  rows 56 k where the list's 31 M went over the reader's ``meta`` limit. Files with plain
  lists still load. In memory ``meta`` keeps the encoded records too (the importers, the
  reader and :meth:`Log.select` put them there), so ``meta`` stays JSON-native: two logs'
  ``meta`` compare with ``==`` and copy as plain data. The rows as int64 arrays come from
  :meth:`Log.sample_rows` / :meth:`Log.sensor_sample_rows`, decoded and checked once and
  cached (read-only); rows given as a list or an array, as a caller may put them into
  ``meta``, are read alike.
  A channel of k sensors on separate clocks (link IMUs each on its own board) records a
  list of k such row sets instead, one per sensor in column order (sensor j owning columns
  j*w/k .. (j+1)*w/k - 1 of a channel w wide), each encoded alike
  (:meth:`Log.sensor_sample_rows`).

:func:`load_log` checks every member's ``.npy`` header (dtype, shape, size against the zip
directory) before reading any data, so a corrupt, truncated or hostile file is refused with a
:class:`~drake_jointest.validation.DataError` naming the file and the member instead of hanging
or exhausting memory. docs/log_format.md describes the format and the validation rules.
``load_log(..., channels=[...])`` reads only the named channels (an ``.npz`` member is read on
demand): the estimator reads 3-4 of a simulated log's ~15 channels, ~0.12 of its bytes.
"""

from __future__ import annotations

import base64
import dataclasses as dc
import json
import math
import os
import re
import struct
import zipfile
import zlib
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from drake_jointest.fileio import atomic_output
from drake_jointest.validation import DataError

FORMAT_NAME = "drake_jointest.log"
FORMAT_VERSION = 1

#: The sensor bus channels (simulation and log sources alike) and their SI units.
SENSOR_CHANNELS: dict[str, str] = {
    "motor_position": "rad",
    "motor_torque": "N*m",
    "ee_accel": "m/s^2",
    "link_gyro": "rad/s",
    "link_accel": "m/s^2",
}
#: Ground-truth channels (simulation only) and their units (of the leading, translational
#: columns). Translation first: ``tcp_pose`` = [p_WT_W (m); quaternion w, x, y, z of R_WT],
#: ``tcp_velocity`` = [v_WT_W (m/s); w_WT_W (rad/s)], ``tcp_acceleration`` = [a_WT_W (m/s^2);
#: alpha_WT_W (rad/s^2)]; a 3-wide TCP channel holds the translation only.
GROUND_TRUTH_CHANNELS: dict[str, str] = {
    "q_load": "rad",
    "v_load": "rad/s",
    "a_load": "rad/s^2",
    "q_motor": "rad",
    "v_motor": "rad/s",
    "tcp_pose": "m",
    "tcp_velocity": "m/s",
    "tcp_acceleration": "m/s^2",
}
DEFAULT_UNITS: dict[str, str] = {**SENSOR_CHANNELS, **GROUND_TRUTH_CHANNELS}
#: Channels that logs written by earlier versions name differently: old name → name.
RENAMED_CHANNELS = {"a_motor_desired": "motor_acceleration_desired"}

#: A channel name is also the archive member name and a Drake port name.
_CHANNEL_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_RESERVED = ("t", "meta")
#: How :func:`save_log` writes recorded sample rows into the meta JSON (module doc).
SAMPLE_ROWS_ENCODING = "delta-int64-zlib-base64"

#: Largest array (bytes of data) the reader accepts: 2 GiB, i.e. 268M float64 values, or more
#: than 12 h of 100 channels at 1 kHz. Larger declared shapes are refused from the header alone.
MAX_ARRAY_BYTES = 2 << 30
#: Largest ``meta`` string the reader accepts (characters).
MAX_META_CHARS = 16 << 20

#: A gap is an interval longer than this many median sample periods.
GAP_FACTOR = 1.5

# Everything that reading a damaged archive can raise (zipfile, zlib, numpy's header parser).
_READ_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, ValueError, EOFError,
                OSError, KeyError, NotImplementedError, RuntimeError, IndexError, TypeError,
                OverflowError, UnicodeError, SyntaxError, struct.error)


@dc.dataclass(eq=False)
class LogReport:
    """What :func:`validate_log` found (and the loader tolerated)."""

    #: Number of samples T.
    num_samples: int = 0
    #: Median sample period (s) and its inverse (Hz).
    sample_period: float = math.nan
    rate_hz: float = math.nan
    #: Indices i with t[i+1] - t[i] > GAP_FACTOR * sample_period (the gap follows sample i).
    gaps: np.ndarray = dc.field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    #: Estimated number of samples missing in the gaps (round(dt / period) - 1 summed).
    skipped: int = 0
    #: Per channel, the sample (row) indices with a NaN or infinite entry.
    nonfinite: dict[str, np.ndarray] = dc.field(default_factory=dict)
    #: Channels present that are neither sensor bus nor ground truth (kept, never dropped).
    extra_channels: list[str] = dc.field(default_factory=list)
    #: Channels in the file that the caller did not ask for (``load_log(channels=...)``):
    #: their headers were checked, their samples neither read nor validated.
    unread_channels: list[str] = dc.field(default_factory=list)

    def summary(self) -> str:
        """One line for the CLI."""
        parts = [f"{self.num_samples} samples at {self.rate_hz:.6g} Hz"]
        if self.gaps.size:
            parts.append(f"{self.gaps.size} gaps ({self.skipped} samples skipped), first after "
                         f"sample {int(self.gaps[0])}")
        for name, rows in self.nonfinite.items():
            parts.append(f"{name}: {rows.size} non-finite samples, first {int(rows[0])}")
        return "; ".join(parts)


@dc.dataclass(eq=False)
class Log:
    """A recorded run: sample times ``t`` (T,), channels (T, width) and metadata."""

    t: np.ndarray
    channels: dict[str, np.ndarray]
    meta: dict = dc.field(default_factory=dict)
    #: Filled by :func:`load_log` / :func:`validate_log`.
    report: LogReport | None = dc.field(default=None, repr=False)
    #: The recorded rows decoded (:meth:`recorded_sample_rows`): channel -> (what the entry
    #: held when decoded, the checked rows). Not meta: meta holds the encoded records.
    _decoded_rows: dict = dc.field(default_factory=dict, init=False, repr=False)

    def channel(self, name: str) -> np.ndarray:
        """The (T, width) array of channel ``name``; DataError names what is there if absent."""
        try:
            return self.channels[name]
        except KeyError:
            raise DataError(f"log has no channel {name!r}; channels present: "
                            f"{sorted(self.channels)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.channels

    @property
    def num_samples(self) -> int:
        return int(np.shape(self.t)[0])

    @property
    def sample_period(self) -> float:
        """The median sample interval (s): robust to jitter and to a few gaps."""
        t = np.asarray(self.t, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise DataError(f"log needs at least 2 samples for a sample period, got {t.size}")
        return float(np.median(np.diff(t)))

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def has_ground_truth(self) -> bool:
        """True when the load-side ground truth ``q_load``, ``v_load``, ``a_load`` is present."""
        return all(name in self.channels for name in ("q_load", "v_load", "a_load"))

    def unit(self, name: str) -> str:
        """The unit recorded for channel ``name`` (the SI default for known channels)."""
        self.channel(name)
        return self.meta.get("units", {}).get(name, DEFAULT_UNITS.get(name, ""))

    def recorded_sample_rows(self, name: str, *, where: str = ""
                             ) -> np.ndarray | list[np.ndarray] | None:
        """Channel ``name``'s ``meta["sample_rows"]`` entry as checked int64 arrays (one row
        set, or a list of one per sensor), None when none is recorded. An encoded record is
        decoded once and cached (read-only arrays, so no caller can change the cache); the
        cache is used while the entry holds the same records (a new entry is decoded anew).
        DataError (starting with ``where``) naming the channel, and the sensor, for rows that
        are not strictly increasing rows of the log or not a valid record."""
        recorded = (self.meta.get("sample_rows") or {}).get(name)
        if recorded is None:
            return None
        T = self.num_samples
        width = self.channels[name].shape[1] if name in self.channels else None
        key = _records_key(recorded, T, width)
        hit = self._decoded_rows.get(name)
        if key is not None and hit is not None and hit[0] == key:
            rows = hit[1]
        else:
            rows = check_recorded_rows(name, _decoded_sample_rows(recorded, name, T, where),
                                       T, where, width=width)
            if key is not None:   # decoded here: arrays of the cache's own
                for r in _row_sets(rows):
                    r.flags.writeable = False
                self._decoded_rows[name] = (key, rows)
        return list(rows) if isinstance(rows, list) else rows

    def select(self, mask: np.ndarray) -> "Log":
        """A new log with the samples where the boolean ``mask`` (T,) is true (recorded
        ``meta["sample_rows"]`` are renumbered, rows dropped with the samples)."""
        mask = np.asarray(mask, dtype=bool)
        meta = dict(self.meta)
        if isinstance(meta.get("sample_rows"), dict):
            new_index = np.cumsum(mask) - 1
            renumbered = {}
            for name in meta["sample_rows"]:
                recorded = self.recorded_sample_rows(name)
                if recorded is None:
                    continue
                kept = [new_index[rows[mask[rows]]] for rows in _row_sets(recorded)]
                renumbered[name] = encode_sample_rows(
                    kept if isinstance(recorded, list) else kept[0])
            meta["sample_rows"] = renumbered
        return Log(t=self.t[mask], channels={k: v[mask] for k, v in self.channels.items()},
                   meta=meta)

    def sample_rows(self, name: str) -> np.ndarray:
        """The rows of channel ``name`` that hold a new sample of a sensor slower than the
        rows (e.g. link IMUs at 75 Hz on a 1 kHz log, held in between): the log's
        ``meta["sample_rows"][name]`` when recorded (validated), else the rule of a
        sensor clocked from t = 0 at ``meta["rates"][name]``: sample j, taken at j / rate,
        is first seen on the first row strictly after that time (the row at the same
        instant may still hold the previous one), else every row. DataError for a channel
        whose sensors record rows of their own (:meth:`sensor_sample_rows`)."""
        self.channel(name)
        T = self.num_samples
        recorded = self.recorded_sample_rows(name)
        if recorded is not None:
            if isinstance(recorded, list):
                raise DataError(f"channel {name!r}: its {len(recorded)} sensors are on "
                                f"separate clocks (meta['sample_rows'][{name!r}] holds rows "
                                f"per sensor): no one set of rows (Log.sensor_sample_rows)")
            return recorded
        rate = (self.meta.get("rates") or {}).get(name)
        if T < 2 or not isinstance(rate, (int, float)) or not rate > 0 \
                or rate * self.sample_period > 1.0 - 1e-6:
            return np.arange(T, dtype=np.int64)
        t = np.asarray(self.t, dtype=float)
        j = np.arange(math.floor((t[-1] - t[0]) * rate + 1e-9) + 1)
        times = t[0] + j / rate
        rows = np.searchsorted(t, times + 1e-6 * self.sample_period, side="right")
        rows[0] = 0  # sample 0 is on the first row (the sensor is initialised with it)
        return np.unique(rows[rows < T]).astype(np.int64)

    def has_separate_clocks(self, name: str) -> bool:
        """True when channel ``name`` records sample rows per sensor (module doc)."""
        return _is_per_sensor((self.meta.get("sample_rows") or {}).get(name))

    def sensor_sample_rows(self, name: str, *, sensors: int) -> list[np.ndarray]:
        """The rows holding a new sample of each of the ``sensors`` sensors of channel
        ``name`` (e.g. the link IMUs, one per column group): the recorded rows per sensor,
        else :meth:`sample_rows` (one clock) for each. DataError naming the channel when the
        recorded rows are for another number of sensors or the width does not split."""
        width = self.channel(name).shape[1]
        if not (isinstance(sensors, int) and sensors >= 1 and width % sensors == 0):
            raise DataError(f"channel {name!r} ({width} columns) cannot hold {sensors!r} "
                            f"sensors of equal width")
        if not self.has_separate_clocks(name):
            return [self.sample_rows(name)] * sensors
        recorded = self.recorded_sample_rows(name)
        if len(recorded) != sensors:
            raise DataError(f"meta['sample_rows'][{name!r}] holds rows of {len(recorded)} "
                            f"sensors, the channel is read as {sensors}")
        return recorded

    def window(self, t_start: float = -math.inf, t_end: float = math.inf) -> "Log":
        """The samples with t_start <= t <= t_end."""
        return self.select((self.t >= t_start) & (self.t <= t_end))


def make_meta(*, units: Mapping[str, str] | None = None, rates: Mapping[str, float] | None = None,
              model: str | None = None, config: str | None = None, **extra: Any) -> dict:
    """The ``meta`` dict of a version-1 log (``units`` default to the SI units of known
    channels at save time)."""
    meta: dict[str, Any] = {"format": FORMAT_NAME, "version": FORMAT_VERSION}
    meta["units"] = dict(units or {})
    meta["rates"] = dict(rates or {})
    if model is not None:
        meta["model"] = model
    if config is not None:
        meta["config"] = config
    meta.update(extra)
    return meta


# --------------------------------------------------------------------------------------------
# Validation (shared by the reader, the writer and the CSV importer).

def check_sample_rows(name: str, rows, num_samples: int, where: str = "", *,
                      sensor: int | None = None) -> np.ndarray:
    """Channel ``name``'s recorded sample rows (a list or an integer array) as int64,
    DataError (starting with ``where``, naming ``meta['sample_rows'][name]`` and, for rows
    per sensor, ``[sensor]`` and the sensor) unless they are strictly increasing row indices
    in [0, num_samples)."""
    what = (f"{where}: " if where else "") + f"meta['sample_rows'][{name!r}]"
    if sensor is not None:
        what += f"[{sensor}] (sensor {sensor}'s own clock)"
    try:
        array = np.asarray(rows)
    except ValueError:   # ragged: row lists mixed with rows
        raise DataError(f"{what} must be a 1-D list of integer row indices or one such list "
                        f"per sensor, got {type(rows).__name__} of mixed entries") from None
    if array.ndim != 1 or (array.size and not np.issubdtype(array.dtype, np.integer)):
        raise DataError(f"{what} must be a 1-D list of integer row indices, got dtype "
                        f"{array.dtype} shape {array.shape}")
    array = array.astype(np.int64, copy=False)
    if array.size and (array[0] < 0 or array[-1] >= num_samples
                       or np.any(np.diff(array) <= 0)):
        raise DataError(f"{what} must be strictly increasing row indices in "
                        f"[0, {num_samples})")
    return array


def _is_per_sensor(recorded) -> bool:
    """Rows per sensor (a list of row sets) rather than one row set (module doc)."""
    return isinstance(recorded, (list, tuple)) and len(recorded) > 0 and all(
        isinstance(r, (list, tuple, np.ndarray, Mapping)) for r in recorded)


def _row_sets(recorded) -> list:
    """The row sets of a recorded entry: each sensor's, or the one shared."""
    return list(recorded) if _is_per_sensor(recorded) else [recorded]


def check_recorded_rows(name: str, recorded, num_samples: int, where: str = "", *,
                        width: int | None = None):
    """Channel ``name``'s ``meta["sample_rows"]`` entry checked: one row set as
    :func:`check_sample_rows` gives it, or rows per sensor (module doc) as a list of such
    arrays, each checked naming the sensor, and (with the channel's ``width``) as many
    sensors as split the columns evenly."""
    if not _is_per_sensor(recorded):
        return check_sample_rows(name, recorded, num_samples, where)
    k = len(recorded)
    if width is not None and width % k:
        raise DataError((f"{where}: " if where else "") + f"meta['sample_rows'][{name!r}] "
                        f"holds rows of {k} sensors, which do not split the channel's "
                        f"{width} columns evenly")
    return [check_sample_rows(name, rows, num_samples, where, sensor=j)
            for j, rows in enumerate(recorded)]


def _check_time(t: np.ndarray, where: str) -> np.ndarray:
    if t.ndim != 1:
        raise DataError(f"{where}: 't' must be 1-D (T,), got shape {t.shape}")
    if not np.issubdtype(t.dtype, np.floating) and not np.issubdtype(t.dtype, np.integer):
        raise DataError(f"{where}: 't' must be a real number array, got dtype {t.dtype}")
    t = t.astype(np.float64, copy=False)
    if t.size < 2:
        raise DataError(f"{where}: a log needs at least 2 samples, 't' has {t.size}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        i = int(bad[0])
        raise DataError(f"{where}: 't' is not finite at sample {i} (t[{i}] = {float(t[i])!r})")
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0.0)
    if bad.size:
        i = int(bad[0]) + 1
        raise DataError(f"{where}: 't' must be strictly increasing; sample {i} has "
                        f"t[{i}] = {float(t[i])!r} <= t[{i - 1}] = {float(t[i - 1])!r}")
    return t


def check_channel(name: str, y: np.ndarray, num_samples: int, where: str) -> np.ndarray:
    """``y`` as a float64 channel of ``num_samples`` rows; DataError naming ``where`` and the
    channel for a bad name, dtype or shape."""
    if not isinstance(name, str) or not _CHANNEL_NAME.match(name) or name in _RESERVED:
        raise DataError(f"{where}: invalid channel name {name!r} (letters, digits, '_'; not "
                        f"{_RESERVED})")
    y = np.asarray(y)
    if y.dtype == np.bool_ or not (np.issubdtype(y.dtype, np.floating)
                                   or np.issubdtype(y.dtype, np.integer)):
        raise DataError(f"{where}: channel {name!r} must hold real numbers, got dtype {y.dtype}")
    if y.ndim != 2 or y.shape[0] != num_samples:
        raise DataError(f"{where}: channel {name!r} must have shape (T={num_samples}, width), "
                        f"got {y.shape}")
    if y.shape[1] == 0:
        raise DataError(f"{where}: channel {name!r} has width 0")
    return y.astype(np.float64, copy=False)


def validate_log(log: Log, *, required: Sequence[str] = (), expected_rate_hz: float | None = None,
                 rate_tolerance: float = 0.01, allow_gaps: bool = False,
                 allow_nonfinite: bool = False, source: str = "log") -> LogReport:
    """Checks ``log`` and returns what was found; raises DataError naming ``source``.

    Converts ``t`` and integer channels to float64 in place (the log's arrays may be replaced).
    """
    t = _check_time(np.asarray(log.t), source)
    log.t = t
    for name in list(log.channels):
        log.channels[name] = check_channel(name, log.channels[name], t.size, source)
    missing = [name for name in required if name not in log.channels]
    if missing:
        raise DataError(f"{source}: missing required channels {missing}; channels present: "
                        f"{sorted(log.channels)}")

    report = LogReport(num_samples=t.size)
    dt = np.diff(t)
    period = float(np.median(dt))
    report.sample_period, report.rate_hz = period, 1.0 / period
    if expected_rate_hz is not None:
        if not (math.isfinite(expected_rate_hz) and expected_rate_hz > 0.0):
            raise DataError(f"expected_rate_hz must be positive, got {expected_rate_hz!r}")
        if abs(report.rate_hz - expected_rate_hz) > rate_tolerance * expected_rate_hz:
            raise DataError(f"{source}: sampling rate {report.rate_hz:.6g} Hz (median period "
                            f"{period:.6g} s) differs from the expected {expected_rate_hz:.6g} Hz"
                            f" by more than {100 * rate_tolerance:g} %")
    report.gaps = np.flatnonzero(dt > GAP_FACTOR * period).astype(np.int64)
    if report.gaps.size:
        report.skipped = int(np.sum(np.rint(dt[report.gaps] / period) - 1.0))
        if not allow_gaps:
            i = int(report.gaps[0])
            raise DataError(f"{source}: gap in 't' after sample {i}: t[{i}] = {float(t[i])!r}, "
                            f"t[{i + 1}] = {float(t[i + 1])!r} (dt = {dt[i]:.6g} s > "
                            f"{GAP_FACTOR} x median {period:.6g} s); {report.gaps.size} gaps "
                            f"in all (--allow-gaps, or allow_gaps=True, accepts them)")
    for name, y in log.channels.items():
        rows = np.flatnonzero(~np.all(np.isfinite(y), axis=1))
        if rows.size:
            if not allow_nonfinite:
                i = int(rows[0])
                col = int(np.flatnonzero(~np.isfinite(y[i]))[0])
                raise DataError(f"{source}: channel {name!r} is not finite at sample {i} "
                                f"(column {col}: {float(y[i, col])!r}); {rows.size} such samples "
                                f"(--allow-nonfinite, or allow_nonfinite=True, accepts them)")
            report.nonfinite[name] = rows
    report.extra_channels = [name for name in log.channels if name not in DEFAULT_UNITS]
    log.report = report
    return report


# --------------------------------------------------------------------------------------------
# Writing.

def save_log(path: str | os.PathLike, log: Log, *, force: bool = False) -> Path:
    """Writes ``log`` to ``path`` (.npz) atomically; refuses to overwrite unless ``force``.

    The log is validated first (gaps and non-finite samples are kept: they are data; as in
    :func:`validate_log`, ``t`` and integer channels become float64 and ``log.report`` is set).
    Units of known channels default to SI. ``meta["sample_rows"]`` is written compressed
    (module doc). Returns the path.
    """
    validate_log(log, allow_gaps=True, allow_nonfinite=True, source=str(path))
    meta = dict(log.meta)
    if meta.get("sample_rows") is not None:
        meta["sample_rows"] = _encoded_sample_rows(meta["sample_rows"], log, str(path))
    meta["format"], meta["version"] = FORMAT_NAME, FORMAT_VERSION
    units = {name: DEFAULT_UNITS[name] for name in log.channels if name in DEFAULT_UNITS}
    units.update(meta.get("units", {}))
    meta["units"] = units
    try:
        meta_text = json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise DataError(f"{path}: log meta is not JSON-serializable: {e}") from None
    arrays = {"t": log.t, "meta": np.array(meta_text, dtype=np.str_), **log.channels}
    with atomic_output(path, force=force, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)
    return Path(path)


def _encoded_sample_rows(recorded, log: Log, where: str) -> dict[str, dict]:
    """``meta["sample_rows"]`` (validated) in the file's encoding (module doc)."""
    if not isinstance(recorded, Mapping):
        raise DataError(f"{where}: meta['sample_rows'] must map channel names to rows, got "
                        f"{type(recorded).__name__}")
    encoded = {}
    for name in recorded:
        if name not in log.channels:
            raise DataError(f"{where}: meta['sample_rows'] names {name!r}, which is no channel "
                            f"of the log; channels: {sorted(log.channels)}")
        encoded[name] = encode_sample_rows(log.recorded_sample_rows(name, where=where))
    return encoded


def encode_sample_rows(rows) -> dict | list[dict]:
    """One row set (a list or an integer array), or a list of one per sensor, in the file's
    encoding (module doc), as ``meta["sample_rows"][channel]`` holds it in memory too: what
    a source that records rows puts into ``meta`` (checked against the log when read,
    :meth:`Log.recorded_sample_rows`)."""
    if _is_per_sensor(rows):
        return [_encoded_rows(np.asarray(r, dtype=np.int64)) for r in rows]
    return _encoded_rows(np.asarray(rows, dtype=np.int64))


def _records_key(recorded, num_samples: int, width: int | None):
    """What :meth:`Log.recorded_sample_rows`' cache is keyed on: the records' count and data
    (immutable strings: a record changed in place is decoded anew) and the log's length and
    the channel's width (the checks depend on them); None for rows not encoded (a list or an
    array, checked on every read as before, not cached)."""
    sets = _row_sets(recorded)
    if not all(isinstance(r, Mapping) for r in sets):
        return None
    return (num_samples, width, _is_per_sensor(recorded),
            tuple((r.get("encoding"), r.get("count"), r.get("data")) for r in sets))


def _encoded_rows(rows: np.ndarray) -> dict:
    """One row set in the file's encoding (module doc)."""
    steps = np.diff(rows, prepend=0).astype("<i8")
    return {"encoding": SAMPLE_ROWS_ENCODING, "count": int(rows.size),
            "data": base64.b64encode(zlib.compress(steps.tobytes(), 9)).decode()}


def _decoded_sample_rows(record, name: str, num_samples: int, where: str):
    """Channel ``name``'s rows as the file holds them: a list (files written before the
    encoding) as is, an encoded record decoded (its size bounded by the log's length before
    anything is decompressed), rows per sensor each so. DataError naming the channel (and
    the sensor) for anything else."""
    if _is_per_sensor(record):
        return [_decoded_rows(r, f"{where}: meta['sample_rows'][{name!r}][{j}]", num_samples)
                for j, r in enumerate(record)]
    return _decoded_rows(record, f"{where}: meta['sample_rows'][{name!r}]", num_samples)


def _decoded_rows(record, what: str, num_samples: int):
    """One row set of :func:`_decoded_sample_rows`, ``what`` naming it in errors."""
    if not isinstance(record, Mapping):
        return record
    if set(record) != {"encoding", "count", "data"} or \
            record["encoding"] != SAMPLE_ROWS_ENCODING:
        raise DataError(f"{what} must be a list of rows or {{'encoding': "
                        f"{SAMPLE_ROWS_ENCODING!r}, 'count', 'data'}}, got keys "
                        f"{sorted(record)}")
    count, data = record["count"], record["data"]
    if not isinstance(count, int) or isinstance(count, bool) or not 0 <= count <= num_samples:
        raise DataError(f"{what}['count'] must be an integer in [0, {num_samples}], got "
                        f"{count!r}")
    try:
        raw = base64.b64decode(data, validate=True) if isinstance(data, str) else None
        inflater = zlib.decompressobj()
        steps = None if raw is None else inflater.decompress(raw, 8 * count + 1)
    except (ValueError, zlib.error) as e:  # binascii.Error, and a non-ASCII str in b64decode
        raise DataError(f"{what}['data'] is not {SAMPLE_ROWS_ENCODING} data: {e}") from None
    if steps is None or len(steps) != 8 * count or not inflater.eof:
        raise DataError(f"{what}['data'] must hold {count} rows ({SAMPLE_ROWS_ENCODING})")
    return np.cumsum(np.frombuffer(steps, dtype="<i8"))


# --------------------------------------------------------------------------------------------
# Reading.

def _read_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str):
    """(shape, fortran_order, dtype) of one ``.npy`` member, checked against the directory."""
    member = f"{where}: member {info.filename!r}"
    with zf.open(info) as fp:
        version = np.lib.format.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
        else:
            raise DataError(f"{member}: unsupported .npy version {version}")
        header_len = fp.tell()
    if dtype.hasobject:
        raise DataError(f"{member}: holds Python objects (dtype {dtype}); refusing to unpickle")
    if any(d < 0 for d in shape):
        raise DataError(f"{member}: negative dimension in shape {shape}")
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > MAX_ARRAY_BYTES:
        raise DataError(f"{member}: declared shape {shape} of {dtype} is {nbytes} bytes, above "
                        f"the {MAX_ARRAY_BYTES} byte limit")
    if header_len + nbytes != info.file_size:
        raise DataError(f"{member}: truncated or corrupt (shape {shape} of {dtype} needs "
                        f"{nbytes} bytes, the member holds {info.file_size - header_len})")
    return shape, fortran, dtype


def _parse_meta(meta_array: np.ndarray, where: str) -> dict:
    if meta_array.dtype.kind != "U" or meta_array.ndim != 0:
        raise DataError(f"{where}: 'meta' must be a 0-d unicode (JSON) array, got dtype "
                        f"{meta_array.dtype} shape {meta_array.shape}")
    try:
        meta = json.loads(str(meta_array))
    except ValueError as e:
        raise DataError(f"{where}: 'meta' is not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise DataError(f"{where}: 'meta' must be a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT_NAME:
        raise DataError(f"{where}: 'meta.format' must be {FORMAT_NAME!r}, got "
                        f"{meta.get('format')!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise DataError(f"{where}: unsupported log version {meta.get('version')!r} (this reader "
                        f"reads version {FORMAT_VERSION})")
    if not isinstance(meta.get("units", {}), dict):
        raise DataError(f"{where}: 'meta.units' must be an object, got {meta.get('units')!r}")
    return meta


def _read_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every member of the archive (headers checked first)."""
    return _read_some_arrays(path, None)[0]


def _read_some_arrays(path: Path, wanted) -> tuple[dict[str, np.ndarray], list[str]]:
    """The members named in ``wanted`` (every member when None) and the names of the
    others; every member's header is checked either way."""
    where = str(path)
    if not zipfile.is_zipfile(path):  # np.load would read a bare .npy whole
        if path.suffix.lower() in (".csv", ".bag", ".mcap", ".db3"):
            raise DataError(f"{where}: not an .npz log; a CSV export or a ROS bag becomes one "
                            f"with `drake-jointest import` (docs/column_map.md)")
        raise DataError(f"{where}: not an .npz archive (no zip directory; truncated?)")
    with np.load(path, allow_pickle=False) as npz:
        infos = npz.zip.infolist()
        for info in infos:
            if not info.filename.endswith(".npy"):
                raise DataError(f"{where}: unexpected member {info.filename!r} (not an array)")
            shape, _, dtype = _read_header(npz.zip, info, where)
            if info.filename == "meta.npy" and dtype.itemsize * math.prod(shape) > \
                    4 * MAX_META_CHARS:
                raise DataError(f"{where}: 'meta' is larger than {MAX_META_CHARS} characters")
        names = [info.filename[:-4] for info in infos]
        if len(set(names)) != len(names):
            raise DataError(f"{where}: duplicate members in the archive")
        read = [name for name in names if wanted is None or name in wanted]
        return {name: npz[name] for name in read}, [n for n in names if n not in read]


def _recorded_sample_rows(meta: dict, arrays: dict, unread: list[str], where: str) -> dict:
    """Takes ``meta["sample_rows"]`` out of ``meta``: {channel read: rows as the file holds
    them (see :func:`_decoded_sample_rows`)}. DataError for rows of a channel the file does
    not have."""
    recorded = meta.pop("sample_rows", None)
    if recorded is None:
        return {}
    if not isinstance(recorded, dict):
        raise DataError(f"{where}: 'meta.sample_rows' must be an object (channel: rows), got "
                        f"{type(recorded).__name__}")
    in_file = {*arrays, *unread}
    for name in recorded:
        if name not in in_file:
            raise DataError(f"{where}: sample rows recorded for {name!r}, which is no channel "
                            f"of the file; channels: {sorted(in_file)}")
    return {name: rows for name, rows in recorded.items() if name in arrays}


def load_log(path: str | os.PathLike, *, required: Sequence[str] = (),
             expected_rate_hz: float | None = None, rate_tolerance: float = 0.01,
             allow_gaps: bool = False, allow_nonfinite: bool = False,
             sanity_checks: bool = False, channels: Sequence[str] | None = None) -> Log:
    """Reads and validates a version-1 log; raises DataError naming the file and what is wrong.

    ``required`` channels must be present; ``expected_rate_hz`` (if given) must match the median
    rate within ``rate_tolerance`` (relative). Gaps (dt > 1.5 x median) and NaN/inf samples are
    refused unless allowed; what was tolerated is in ``log.report``. Unknown channels are kept.
    ``channels``: read only these (and ``required``; a name the file lacks is skipped), the
    others are listed in ``log.report.unread_channels`` and their samples are not validated
    (default: read every channel). ``sanity_checks`` runs
    :func:`drake_jointest.logs.sanity.check_log` (units against physics and the nominal
    model) after the validation, on the channels read.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"log file {path} does not exist")
    if not path.is_file():
        raise DataError(f"log file {path} is not a file")
    wanted = None
    if channels is not None:
        # A renamed channel is read under either name (it is renamed below).
        wanted = {"t", "meta", *channels, *required}
        wanted |= {old for old, name in RENAMED_CHANNELS.items() if name in wanted}
    try:
        arrays, unread = _read_some_arrays(path, wanted)
    except DataError:
        raise
    except MemoryError:
        raise DataError(f"{path}: too large to load") from None
    except _READ_ERRORS as e:
        raise DataError(f"{path}: not a readable .npz log ({type(e).__name__}: {e})") from None
    if "t" not in arrays:
        raise DataError(f"{path}: no 't' array (members: {sorted([*arrays, *unread])})")
    if "meta" not in arrays:
        raise DataError(f"{path}: no 'meta' array (members: {sorted([*arrays, *unread])})")
    meta = _parse_meta(arrays.pop("meta"), str(path))
    t = arrays.pop("t")
    recorded = _recorded_sample_rows(meta, arrays, unread, str(path))
    for old_name, name in RENAMED_CHANNELS.items():
        if old_name in arrays and name not in arrays:
            arrays[name] = arrays.pop(old_name)
    unread = [RENAMED_CHANNELS.get(name, name) for name in unread]
    missing = [name for name in required if name not in arrays]
    if missing and unread:  # name every channel of the file, not only those read
        raise DataError(f"{path}: missing required channels {missing}; channels present: "
                        f"{sorted([*arrays, *unread])}")
    log = Log(t=t, channels=arrays, meta=meta)
    validate_log(log, required=required, expected_rate_hz=expected_rate_hz,
                 rate_tolerance=rate_tolerance, allow_gaps=allow_gaps,
                 allow_nonfinite=allow_nonfinite, source=str(path))
    log.report.unread_channels = unread
    if recorded:
        # meta keeps the encoded records (JSON-native: comparable, as the file holds them;
        # a file's plain lists are encoded), each checked here, naming the file, and its
        # decoded rows cached on the log
        log.meta["sample_rows"] = {}
        for name, rows in recorded.items():
            name = RENAMED_CHANNELS.get(name, name)
            log.meta["sample_rows"][name] = rows
            checked = log.recorded_sample_rows(name, where=str(path))
            if _records_key(rows, log.num_samples, None) is None:   # plain lists
                log.meta["sample_rows"][name] = encode_sample_rows(checked)
    if sanity_checks:  # the unit checks of logs/sanity.py (the commands' default)
        from drake_jointest.logs.sanity import check_log

        check_log(log, source=str(path))
    return log
