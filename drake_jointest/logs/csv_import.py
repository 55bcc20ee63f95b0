"""Importing a CSV recording into a :class:`~drake_jointest.logs.format.Log` with a column map.

A :class:`CsvColumnMap` (a YAML file loaded with :func:`load_column_map`) names the time
column and its unit, and for every channel the CSV columns (in component order) and how to
convert them to SI: motor encoders in counts (with ``counts_per_revolution``), degrees or
radians; torque in N m (or another unit) times an optional ``scale``; accelerations in g or
m/s^2; or a dimensionless column times an explicit ``scale``. docs/log_format.md has an example.

The whole file is parsed and checked before a Log is returned, so a bad file never yields a
partial log. Every problem is a :class:`~drake_jointest.validation.DataError` naming the file,
the line and the column.

No ``from __future__ import annotations`` here: yaml_load_typed needs real annotations.
"""

import csv
import dataclasses as dc
import io
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from drake_jointest.config import dump_config, load_config
from drake_jointest.logs.format import DEFAULT_UNITS, Log, make_meta, validate_log
from drake_jointest.validation import ConfigError, DataError, require_choice

#: Seconds per unit of the time column.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}

_DEG = math.pi / 180.0
#: Input unit -> (SI unit it converts to, factor). "counts" needs counts_per_revolution
#: (factor 2 pi / counts_per_revolution); "1" is dimensionless (only ``scale`` applies, the
#: result takes the channel's SI unit); "si" means the column already holds the channel's SI unit.
INPUT_UNITS: dict[str, tuple[str, float]] = {
    "rad": ("rad", 1.0),
    "deg": ("rad", _DEG),
    "counts": ("rad", math.nan),
    "rad/s": ("rad/s", 1.0),
    "deg/s": ("rad/s", _DEG),
    "rad/s^2": ("rad/s^2", 1.0),
    "deg/s^2": ("rad/s^2", _DEG),
    "N*m": ("N*m", 1.0),
    "mN*m": ("N*m", 1e-3),
    "m/s^2": ("m/s^2", 1.0),
    "g": ("m/s^2", 9.80665),  # standard gravity
    "m": ("m", 1.0),
    "mm": ("m", 1e-3),
    "m/s": ("m/s", 1.0),
    "mm/s": ("m/s", 1e-3),
    "1": ("", 1.0),
    "si": ("", 1.0),
}

#: Files above this size are refused before reading (1 GiB).
MAX_CSV_BYTES = 1 << 30


@dc.dataclass
class CsvChannel:
    """How one log channel is read from CSV columns: SI value = raw x unit factor x scale."""

    #: The CSV header names of the channel's components, in component order.
    columns: list[str] = dc.field(default_factory=list)
    #: One of INPUT_UNITS ("counts", "deg", "rad", "N*m", "g", "m/s^2", "1", "si", ...).
    unit: str = "si"
    #: Extra factor (e.g. a torque constant for a current column, or -1 for a flipped axis).
    scale: float = 1.0
    #: Encoder counts per motor revolution (required for unit "counts").
    counts_per_revolution: float = 0.0

    def validate(self, prefix: str) -> None:
        if not self.columns:
            raise ConfigError(f"{prefix}.columns must list at least one CSV column, got []")
        if len(set(self.columns)) != len(self.columns):
            raise ConfigError(f"{prefix}.columns has duplicates: {self.columns}")
        require_choice(f"{prefix}.unit", self.unit, INPUT_UNITS)
        if not (math.isfinite(self.scale) and self.scale != 0.0):
            raise ConfigError(f"{prefix}.scale must be finite and non-zero, got {self.scale!r}")
        if self.unit == "counts" and not (math.isfinite(self.counts_per_revolution)
                                          and self.counts_per_revolution > 0.0):
            raise ConfigError(f"{prefix}.counts_per_revolution must be positive for unit "
                              f"'counts', got {self.counts_per_revolution!r}")

    def factor(self) -> float:
        """The SI factor applied to the raw column values."""
        if self.unit == "counts":
            return 2.0 * math.pi / self.counts_per_revolution * self.scale
        return INPUT_UNITS[self.unit][1] * self.scale


@dc.dataclass
class CsvColumnMap:
    """Maps the columns of a CSV file to log channels (see docs/log_format.md)."""

    #: The header name of the time column and its unit ("s", "ms" or "us").
    time_column: str = "time"
    time_unit: str = "s"
    #: Log channel name -> how to read it.
    channels: dict[str, CsvChannel] = dc.field(default_factory=dict)
    #: Field separator.
    delimiter: str = ","
    #: The robot model the recording belongs to (stored in the log's meta), optional.
    model: str = ""

    def validate(self, prefix: str = "") -> None:
        p = f"{prefix}." if prefix else ""
        require_choice(f"{p}time_unit", self.time_unit, TIME_UNITS)
        if not self.time_column:
            raise ConfigError(f"{p}time_column must name a column, got {self.time_column!r}")
        if len(self.delimiter) != 1 or self.delimiter in "\"\r\n":
            raise ConfigError(f"{p}delimiter must be one character, got {self.delimiter!r}")
        if not self.channels:
            raise ConfigError(f"{p}channels must map at least one channel, got {{}}")
        for name, channel in self.channels.items():
            where = f"{p}channels.{name}"
            if not name.isidentifier() or name in ("t", "meta"):
                raise ConfigError(f"{where}: invalid channel name {name!r}")
            channel.validate(where)
            si_unit = INPUT_UNITS[channel.unit][0]
            if si_unit and name in DEFAULT_UNITS and si_unit != DEFAULT_UNITS[name]:
                raise ConfigError(f"{where}.unit {channel.unit!r} converts to {si_unit}, but "
                                  f"{name} is in {DEFAULT_UNITS[name]}")

    def si_unit(self, name: str) -> str:
        """The unit of channel ``name`` after conversion."""
        return INPUT_UNITS[self.channels[name].unit][0] or DEFAULT_UNITS.get(name, "")


def load_column_map(filename: str | os.PathLike) -> CsvColumnMap:
    """Loads and validates a column map YAML file (ConfigError names the field)."""
    return load_config(CsvColumnMap, filename=filename)


def _read_rows(path: Path, delimiter: str) -> tuple[list[str], list[list[str]], np.ndarray]:
    """(header, data rows, their line numbers); DataError for an empty, ragged or undecodable
    file."""
    if not path.is_file():
        raise DataError(f"CSV file {path} does not exist")
    size = path.stat().st_size
    if size > MAX_CSV_BYTES:
        raise DataError(f"{path}: {size} bytes, above the {MAX_CSV_BYTES} byte CSV limit")
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise DataError(f"{path}: not UTF-8 text (byte {e.start}: {e.reason})") from None
    if not text.strip():
        raise DataError(f"{path}: empty file")
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter, strict=True)
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        header = [name.strip() for name in next(reader)]
        for row in reader:
            if not row or (len(row) == 1 and not row[0].strip()):
                continue  # blank line
            if len(row) != len(header):
                raise DataError(f"{path}: line {reader.line_num} has {len(row)} fields, the "
                                f"header has {len(header)} (ragged rows)")
            rows.append(row)
            lines.append(reader.line_num)
    except csv.Error as e:
        raise DataError(f"{path}: line {reader.line_num}: malformed CSV ({e})") from None
    if len(set(header)) != len(header):
        duplicates = sorted({name for name in header if header.count(name) > 1})
        raise DataError(f"{path}: duplicate header names {duplicates}")
    if not rows:
        raise DataError(f"{path}: no data rows below the header")
    return header, rows, np.array(lines)


def _parse_column(path: Path, rows: list[list[str]], line_numbers: np.ndarray, index: int,
                  name: str) -> np.ndarray:
    cells = [row[index] for row in rows]
    try:
        return np.array(cells, dtype=np.float64)
    except ValueError:
        for k, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                raise DataError(f"{path}: line {line_numbers[k]}, column {name!r}: cannot parse "
                                f"{cell[:40]!r} as a number") from None
        raise  # unreachable: numpy and float() accept the same strings


def import_csv(path: str | os.PathLike, column_map: CsvColumnMap, *,
               required: Sequence[str] = (), expected_rate_hz: float | None = None,
               allow_gaps: bool = False, allow_nonfinite: bool = False) -> Log:
    """Reads the CSV file ``path`` into a validated Log with SI channels (see the module doc).

    The validation options are those of :func:`~drake_jointest.logs.format.load_log`; sample
    i of the log is data row i (line i + 2 when the file has no blank lines).
    """
    path = Path(path)
    column_map.validate()
    header, rows, line_numbers = _read_rows(path, column_map.delimiter)
    wanted = [column_map.time_column] + [c for ch in column_map.channels.values()
                                         for c in ch.columns]
    missing = [name for name in dict.fromkeys(wanted) if name not in header]
    if missing:
        raise DataError(f"{path}: missing columns {missing}; the header has {header}")
    column = {name: _parse_column(path, rows, line_numbers, header.index(name), name)
              for name in dict.fromkeys(wanted)}
    t = column[column_map.time_column] * TIME_UNITS[column_map.time_unit]
    channels = {name: np.column_stack([column[c] for c in ch.columns]) * ch.factor()
                for name, ch in column_map.channels.items()}
    meta = make_meta(units={name: column_map.si_unit(name) for name in channels},
                     model=column_map.model or None, source=str(path),
                     column_map=dump_config(column_map))
    log = Log(t=t, channels=channels, meta=meta)
    validate_log(log, required=required, expected_rate_hz=expected_rate_hz,
                 allow_gaps=allow_gaps, allow_nonfinite=allow_nonfinite,
                 source=f"{path} (sample i is data row i)")
    return log
