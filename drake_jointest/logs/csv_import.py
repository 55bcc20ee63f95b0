"""Importing a CSV recording into a :class:`~drake_jointest.logs.format.Log` with a column map.

A :class:`CsvColumnMap` (a YAML file loaded with :func:`load_column_map`; docs/column_map.md
describes every key, docs/examples/controller_export.yaml is a complete map) names the time
column and its unit (s, ms, us, ns, or a clock counter with its rate and wrap), and for every
channel the CSV columns in component order and how they become SI
(:mod:`~drake_jointest.logs.units`): per-axis sign, scale and offset, a unit by name (counts,
rad, mrad, deg; m/s², g, mg; A with torque constants, N·m, mN·m; ...) and, for positions and
torques, whether they are logged at the joint or at the motor (gear ratios of the model's
nominal drives). The delimiter and a
decimal comma are detected unless declared.

``link_imus`` maps one IMU per link (Wang et al. 2013): per IMU its 3 gyro and 3
accelerometer columns (axes x, y, z of the IMU frame S) and its mount, for all IMUs their rate
and a column that marks the rows holding a new IMU sample (a sample counter or a 0/1 flag),
or one such column per IMU when each IMU is on its own clock (its own board).
They become the channels and meta every source of link IMUs gives (:func:`link_imu_channels`,
shared with the bag importer): ``link_gyro`` (the gyro axis z of each IMU), ``link_accel``,
``meta["link_imus"]``, ``meta["rates"]`` and, with a sample column, ``meta["sample_rows"]``.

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
import re
import typing
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from drake_jointest.config import dump_config, load_config
from drake_jointest.logs.format import (
    DEFAULT_UNITS,
    Log,
    encode_sample_rows,
    make_meta,
    validate_log,
)
from drake_jointest.logs.held_samples import (
    RATE_TOLERANCE,
    changed_rows,
    measured_rate_hz,
    rows_from_counter,
)
from drake_jointest.logs.imu_samples import LINK_IMU_CHANNELS
from drake_jointest.logs.units import (
    INPUT_UNITS,
    SIDES,
    TIME_UNITS,
    AxisConversion,
    canonical_unit,
    time_in_seconds,
    to_motor_side,
)
from drake_jointest.validation import ConfigError, DataError, require_choice

#: Files above this size are refused before reading (1 GiB).
MAX_CSV_BYTES = 1 << 30
#: Field separators the detection chooses from (the header line decides).
DELIMITERS = (",", ";", "\t", "|")
#: The gyro axis of a link IMU: z of its frame S, mounted along the joint axis
#: (sensors.config.ImuConfig). An importer keeps this axis of a 3-axis gyro in link_gyro.
GYRO_AXIS = 2
#: How a column marks the rows with a new link IMU sample: "counter", a value that changes
#: on those rows (a sequence number, the IMU's own time stamp); "flag", 1 on those rows, else 0.
SAMPLE_MARKERS = ("counter", "flag")
_DECIMAL_COMMA = re.compile(r"^\s*[+-]?\d+,\d*([eE][+-]?\d+)?\s*$")


@dc.dataclass
class CsvChannel:
    """How one log channel is read from CSV columns:
    SI value_j = sign_j · scale · axis_scale_j · unit factor_j · (raw_j − offset_j), then
    joint side -> motor side with the model's gear ratios (``side: joint``)."""

    #: The CSV header names of the channel's components, in component order.
    columns: list[str] = dc.field(default_factory=list)
    #: One of INPUT_UNITS ("counts", "deg", "rad", "N*m", "A", "g", "mg", "m/s^2", "1", "si").
    unit: str = "si"
    #: Extra factor on every column (e.g. -1 for a flipped channel).
    scale: float = 1.0
    #: Per-column factors (one entry = every column).
    axis_scale: list[float] = dc.field(default_factory=list)
    #: Per-column offsets in the raw unit, subtracted first (encoder zero, homing offset).
    offset: list[float] = dc.field(default_factory=list)
    #: Per-column signs (+1 / -1).
    sign: list[float] = dc.field(default_factory=list)
    #: Encoder counts per motor revolution (required for unit "counts").
    counts_per_revolution: float = 0.0
    #: Per-column counts per revolution, when the encoders differ (overrides the one above).
    axis_counts_per_revolution: list[float] = dc.field(default_factory=list)
    #: Motor torque constants K_t [N m/A] for unit "A"/"mA" (one, or one per column).
    torque_constant_nm_per_a: list[float] = dc.field(default_factory=list)
    #: "motor" or "joint": where motor_position / motor_torque were measured (joint-side
    #: angles, what most controllers log, are multiplied by the gear ratio N).
    side: str = "motor"

    def conversion(self) -> AxisConversion:
        cpr = self.axis_counts_per_revolution or ([self.counts_per_revolution]
                                                  if self.counts_per_revolution else [])
        return AxisConversion(unit=self.unit, scale=self.scale, axis_scale=self.axis_scale,
                              offset=self.offset, sign=self.sign, counts_per_revolution=cpr,
                              torque_constant_nm_per_a=self.torque_constant_nm_per_a)

    def validate(self, prefix: str) -> None:
        if not self.columns:
            raise ConfigError(f"{prefix}.columns must list at least one CSV column, got []")
        if len(set(self.columns)) != len(self.columns):
            raise ConfigError(f"{prefix}.columns has duplicates: {self.columns}")
        require_choice(f"{prefix}.unit", canonical_unit(self.unit), INPUT_UNITS)
        require_choice(f"{prefix}.side", self.side, SIDES)
        if canonical_unit(self.unit) == "counts" and not self.axis_counts_per_revolution \
                and not (math.isfinite(self.counts_per_revolution)
                         and self.counts_per_revolution > 0.0):
            raise ConfigError(f"{prefix}.counts_per_revolution must be positive for unit "
                              f"'counts', got {self.counts_per_revolution!r}")
        conversion = self.conversion()
        conversion.validate(prefix)
        conversion.factors(len(self.columns), prefix)  # per-column lists of the right length

    def factor(self) -> float:
        """The SI factor of the first column (the whole channel when nothing is per column)."""
        return float(self.conversion().factors(len(self.columns))[0][0])


@dc.dataclass
class AccelMountDeclaration:
    """Where the integrator says the end-effector accelerometer is: the pose X_BS of its frame
    S in body (or frame) B of the model, stored as the log's ``meta["accel_mount"]``."""

    body: str = ""
    xyz_m: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_rad: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self, prefix: str) -> None:
        if not self.body:
            raise ConfigError(f"{prefix}.body must name a body or frame of the model, got ''")
        for name in ("xyz_m", "rpy_rad"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise ConfigError(f"{prefix}.{name} must be 3 finite numbers, got {value!r}")

    def as_meta(self) -> dict:
        return {"body": self.body, "xyz_m": list(self.xyz_m), "rpy_rad": list(self.rpy_rad)}


def check_link_imu_mounts(prefix: str, mounts: Sequence[Optional[AccelMountDeclaration]]
                          ) -> None:
    """ConfigError unless every link IMU has a mount or none has (``meta["link_imus"]``
    lists them all: an estimator cannot use some)."""
    given = [m is not None for m in mounts]
    if any(given) and not all(given):
        raise ConfigError(f"{prefix}: give a mount for every IMU or for none (missing for "
                          f"{[i for i, g in enumerate(given) if not g]})")


@dc.dataclass
class CsvLinkImu:
    """One link IMU's columns: its gyro and its accelerometer, 3 columns each (the x, y, z
    axes of the IMU frame S; z, the gyro axis, is along the joint axis), read as any channel
    (unit, sign, scale, offset per axis), and the pose X_BS of S on its link."""

    gyro: CsvChannel = dc.field(default_factory=CsvChannel)
    accel: CsvChannel = dc.field(default_factory=CsvChannel)
    mount: Optional[AccelMountDeclaration] = None
    #: The column marking the rows that hold a new sample of this IMU, when each IMU is on
    #: its own clock ("" = the IMUs' shared ``sample_column``, if any); every IMU or none.
    sample_column: str = ""

    def validate(self, prefix: str) -> None:
        for name, si in (("gyro", "rad/s"), ("accel", "m/s^2")):
            channel, where = getattr(self, name), f"{prefix}.{name}"
            if len(channel.columns) != 3:
                raise ConfigError(f"{where}.columns must list 3 columns (the x, y, z axes of "
                                  f"the IMU frame), got {len(channel.columns)}: "
                                  f"{channel.columns}")
            channel.validate(where)
            channel.conversion().validate_as(where, si)
            if channel.side != "motor":
                raise ConfigError(f"{where}.side {channel.side!r} applies to motor_position "
                                  f"and motor_torque only")
        if self.mount is not None:
            self.mount.validate(f"{prefix}.mount")


@dc.dataclass
class CsvLinkImus:
    """The link IMUs of a recording, in the log's IMU order (link_gyro column i,
    link_accel columns 3i..3i+2), sampled on one clock (``sample_column``) or each on its
    own (every IMU's ``sample_column``)."""

    imus: list[CsvLinkImu] = dc.field(default_factory=list)
    #: Their sampling rate [Hz]; 0 = not declared (then measured from sample_column, if any).
    rate_hz: float = 0.0
    #: The column that marks the rows holding a new IMU sample ("" = none: the estimators
    #: infer the rows from where the held values change, logs/held_samples.py).
    sample_column: str = ""
    #: How it marks them: one of SAMPLE_MARKERS.
    sample_marker: str = "counter"
    #: The modulus a counter wraps at (an IMU board's 16-bit sequence number: 65536; 0 =
    #: never wraps), every sample column's: the counter is unwrapped before its rows are
    #: taken, as the time column's clock counter is at ``clock_wrap``.
    sample_wrap: float = 0.0

    def validate(self, prefix: str) -> None:
        if not self.imus:
            raise ConfigError(f"{prefix}.imus must list at least one IMU, got []")
        for i, imu in enumerate(self.imus):
            imu.validate(f"{prefix}.imus[{i}]")
        check_link_imu_mounts(f"{prefix}.imus", [imu.mount for imu in self.imus])
        if not (math.isfinite(self.rate_hz) and self.rate_hz >= 0.0):
            raise ConfigError(f"{prefix}.rate_hz must be >= 0 (0 = not declared), got "
                              f"{self.rate_hz!r}")
        require_choice(f"{prefix}.sample_marker", self.sample_marker, SAMPLE_MARKERS)
        if not (math.isfinite(self.sample_wrap) and self.sample_wrap >= 0.0):
            raise ConfigError(f"{prefix}.sample_wrap must be >= 0 (the sample counter's "
                              f"modulus, 0 = never wraps), got {self.sample_wrap!r}")
        if self.sample_wrap and self.sample_marker != "counter":
            raise ConfigError(f"{prefix}.sample_wrap {self.sample_wrap!r} is a counter's "
                              f"modulus; sample_marker is {self.sample_marker!r}")
        own = [bool(imu.sample_column) for imu in self.imus]
        if any(own) and (self.sample_column or not all(own)):
            raise ConfigError(f"{prefix}: give either one sample_column for all IMUs or one "
                              f"per IMU (imus[i].sample_column) for every IMU; per IMU it is "
                              f"missing for {[i for i, g in enumerate(own) if not g]}"
                              + (f" and the shared one is {self.sample_column!r}"
                                 if self.sample_column else ""))

    def sample_columns(self) -> list[str]:
        """The sample columns: the shared one, or one per IMU (on its own clock), or none."""
        if self.sample_column:
            return [self.sample_column]
        return [imu.sample_column for imu in self.imus if imu.sample_column]

    def columns(self) -> list[str]:
        """Every CSV column the IMUs read."""
        names = [c for imu in self.imus for c in (*imu.gyro.columns, *imu.accel.columns)]
        return names + self.sample_columns()


@dc.dataclass
class CsvColumnMap:
    """Maps the columns of a CSV file to log channels (see docs/column_map.md)."""

    #: What a file of this schema is called in messages (config.config_kind).
    CONFIG_KIND: typing.ClassVar[str] = "column map"

    #: The header name of the time column and its unit (s, ms, us, ns or counter).
    time_column: str = "time"
    time_unit: str = "s"
    #: For time_unit "counter": ticks per second, and the modulus it wraps at (0 = never).
    clock_rate_hz: float = 0.0
    clock_wrap: float = 0.0
    #: Log channel name -> how to read it.
    channels: dict[str, CsvChannel] = dc.field(default_factory=dict)
    #: Field separator, or "auto" (the one of DELIMITERS the header line holds most of).
    delimiter: str = "auto"
    #: Decimal mark "." or ",", or "auto" (a comma when cells look like "1,25" and the
    #: delimiter is not a comma).
    decimal: str = "auto"
    #: The robot model the recording belongs to (meta["model"]; needed for side: joint).
    model: str = ""
    #: The sampling rate the controller was set to [Hz] (0 = not declared): checked at load.
    sample_rate_hz: float = 0.0
    #: Rated (continuous) motor torques [N m] (one, or one per joint; [] = unknown).
    rated_torque_nm: list[float] = dc.field(default_factory=list)
    #: The end-effector accelerometer's mount (meta["accel_mount"]), if known.
    accel_mount: Optional[AccelMountDeclaration] = None
    #: One IMU per link (link_gyro, link_accel, meta["link_imus"]), if recorded.
    link_imus: Optional[CsvLinkImus] = None

    def validate(self, prefix: str = "") -> None:
        p = f"{prefix}." if prefix else ""
        require_choice(f"{p}time_unit", canonical_unit(self.time_unit), TIME_UNITS)
        if canonical_unit(self.time_unit) == "counter" and not (
                math.isfinite(self.clock_rate_hz) and self.clock_rate_hz > 0.0):
            raise ConfigError(f"{p}clock_rate_hz must be positive for time_unit 'counter', got "
                              f"{self.clock_rate_hz!r}")
        if not (math.isfinite(self.clock_wrap) and self.clock_wrap >= 0.0):
            raise ConfigError(f"{p}clock_wrap must be >= 0, got {self.clock_wrap!r}")
        if not self.time_column:
            raise ConfigError(f"{p}time_column must name a column, got {self.time_column!r}")
        if self.delimiter != "auto" and (len(self.delimiter) != 1
                                         or self.delimiter in "\"\r\n"):
            raise ConfigError(f"{p}delimiter must be one character or 'auto', got "
                              f"{self.delimiter!r}")
        require_choice(f"{p}decimal", self.decimal, (".", ",", "auto"))
        if self.decimal == "," and self.delimiter == ",":
            raise ConfigError(f"{p}decimal ',' needs another delimiter than ','")
        if not (math.isfinite(self.sample_rate_hz) and self.sample_rate_hz >= 0.0):
            raise ConfigError(f"{p}sample_rate_hz must be >= 0, got {self.sample_rate_hz!r}")
        if not all(math.isfinite(r) and r > 0.0 for r in self.rated_torque_nm):
            raise ConfigError(f"{p}rated_torque_nm must be positive, got "
                              f"{self.rated_torque_nm!r}")
        if self.accel_mount is not None:
            self.accel_mount.validate(f"{p}accel_mount")
        if self.link_imus is not None:
            self.link_imus.validate(f"{p}link_imus")
            twice = [name for name in LINK_IMU_CHANNELS if name in self.channels]
            if twice:
                raise ConfigError(f"{p}channels.{twice[0]}: {twice[0]} is made by link_imus; "
                                  f"map it in one place")
        elif not self.channels:
            raise ConfigError(f"{p}channels must map at least one channel, got {{}}")
        for name, channel in self.channels.items():
            where = f"{p}channels.{name}"
            if not name.isidentifier() or name in ("t", "meta"):
                raise ConfigError(f"{where}: invalid channel name {name!r}")
            channel.validate(where)
            si_unit = INPUT_UNITS[canonical_unit(channel.unit)][0]
            if si_unit and name in DEFAULT_UNITS and si_unit != DEFAULT_UNITS[name]:
                raise ConfigError(f"{where}.unit {channel.unit!r} converts to {si_unit}, but "
                                  f"{name} is in {DEFAULT_UNITS[name]}")
            if channel.side == "joint":
                if name not in ("motor_position", "motor_torque"):
                    raise ConfigError(f"{where}.side 'joint' applies to motor_position and "
                                      f"motor_torque only")
                if not self.model:
                    raise ConfigError(f"{where}.side 'joint' needs the map's model (its gear "
                                      f"ratios), got model ''")

    def si_unit(self, name: str) -> str:
        """The unit of channel ``name`` after conversion."""
        return (INPUT_UNITS[canonical_unit(self.channels[name].unit)][0]
                or DEFAULT_UNITS.get(name, ""))


def load_column_map(filename: str | os.PathLike) -> CsvColumnMap:
    """Loads and validates a column map YAML file (ConfigError names the field)."""
    return load_config(CsvColumnMap, filename=filename)


def _read_text(path: Path) -> str:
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
    return text


def detect_delimiter(text: str) -> str:
    """The field separator of DELIMITERS that the header line holds most of (',' if none):
    header names rarely contain ';', tab or '|', and never a decimal comma."""
    header = next((line for line in text.splitlines() if line.strip()), "")
    counts = {d: header.count(d) for d in DELIMITERS}
    best = max(counts, key=lambda d: counts[d])
    return best if counts[best] > 0 else ","


def detect_decimal(rows: list[list[str]], delimiter: str) -> str:
    """"," when the first data rows hold cells like "1,25" (only possible when the fields are
    not separated by commas), else "."."""
    if delimiter == ",":
        return "."
    for row in rows[:20]:
        if any(_DECIMAL_COMMA.match(cell) for cell in row):
            return ","
    return "."


def _read_rows(path: Path, delimiter: str, text: str | None = None
               ) -> tuple[list[str], list[list[str]], np.ndarray]:
    """(header, data rows, their line numbers); DataError for an empty, ragged or undecodable
    file."""
    text = _read_text(path) if text is None else text
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter, strict=True)
    rows: list[list[str]] = []
    lines: list[int] = []
    # The line a record starts on: the reader's line_num is where it ended, which for an
    # unterminated quote is the end of the file, far from the mistake.
    start = 1
    try:
        header = [name.strip() for name in next(reader)]
        start = reader.line_num + 1
        for row in reader:
            if not row or (len(row) == 1 and not row[0].strip()):
                start = reader.line_num + 1
                continue  # blank line
            if len(row) != len(header):
                raise DataError(f"{path}: line {reader.line_num} has {len(row)} fields, the "
                                f"header has {len(header)} (ragged rows; "
                                f"{_delimiter_hint(text, delimiter, len(header))})")
            rows.append(row)
            lines.append(reader.line_num)
            start = reader.line_num + 1
    except csv.Error as e:
        if "unexpected end of data" in str(e):
            end = f", line {reader.line_num}" if reader.line_num > start else ""
            raise DataError(f"{path}: line {start}: a quoted field opened on this line is "
                            f"never closed (the file ends inside it{end}): a missing or stray "
                            f"'\"'") from None
        raise DataError(f"{path}: line {reader.line_num}: malformed CSV ({e})") from None
    if len(set(header)) != len(header):
        duplicates = sorted({name for name in header if header.count(name) > 1})
        raise DataError(f"{path}: duplicate header names {duplicates}")
    if not rows:
        raise DataError(f"{path}: no data rows below the header")
    return header, rows, np.array(lines)


def _delimiter_hint(text: str, delimiter: str, header_fields: int) -> str:
    """What a ragged file read with ``delimiter`` most likely needs: another delimiter that
    the header line holds (a ';'-separated export with decimal commas is the common case), or
    a decimal comma that splits every number when the delimiter is ','."""
    header = next((line for line in text.splitlines() if line.strip()), "")
    others = {d: header.count(d) for d in DELIMITERS if d != delimiter and header.count(d)}
    read = f"read with delimiter {delimiter!r}"
    if others:
        best = max(others, key=lambda d: others[d])
        decimal = " and decimal: ','" if best != "," else ""
        return (f"{read}, but the header line holds {best!r} {others[best]} times: set "
                f"delimiter: {best!r} in the column map (and decimal: ',' if the numbers use "
                f"decimal commas)" if decimal else
                f"{read}, but the header line holds {best!r} {others[best]} times: set "
                f"delimiter: {best!r} in the column map")
    if delimiter == ",":
        return (f"{read}: decimal commas need another delimiter (';' or a tab), declared "
                f"with delimiter and decimal: ',' in the column map")
    return f"{read}; set the column map's delimiter and decimal for this file"


def _parse_column(path: Path, rows: list[list[str]], line_numbers: np.ndarray, index: int,
                  name: str, decimal: str = ".") -> np.ndarray:
    cells = [row[index] for row in rows]
    if decimal == ",":
        cells = [cell.replace(",", ".") for cell in cells]
    try:
        return np.array(cells, dtype=np.float64)
    except ValueError:
        for k, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                hint = ("; it looks like a decimal comma: set decimal: ',' in the column map"
                        if decimal == "." and _DECIMAL_COMMA.match(rows[k][index]) else "")
                raise DataError(f"{path}: line {line_numbers[k]}, column {name!r}: cannot parse "
                                f"{rows[k][index][:40]!r} as a number (decimal mark "
                                f"{decimal!r}){hint}") from None
        raise  # unreachable: numpy and float() accept the same strings


def gear_ratios(model: str) -> np.ndarray:
    """N of the model's nominal drives (drives.yaml), for joint-side channels."""
    from drake_jointest.plant.drives import load_drive_parameters

    return np.asarray(load_drive_parameters(model).gear_ratio, dtype=float)


def import_meta(column_map: CsvColumnMap, **extra) -> dict:
    """What a column map declares about the robot, as log meta (shared with the bag import)."""
    declared = {}
    if column_map.sample_rate_hz:
        declared["sample_rate_hz"] = column_map.sample_rate_hz
    if column_map.rated_torque_nm:
        declared["rated_torque_nm"] = list(column_map.rated_torque_nm)
    if column_map.accel_mount is not None:
        declared["accel_mount"] = column_map.accel_mount.as_meta()
    return {**declared, **extra}


def link_imu_channels(gyro: Sequence[np.ndarray], accel: Sequence[np.ndarray], *,
                      mounts: Sequence[Optional[AccelMountDeclaration]],
                      rate_hz: Optional[float] = None,
                      sample_rows: Optional[np.ndarray | Sequence[np.ndarray]] = None
                      ) -> tuple[dict[str, np.ndarray], dict[str, float], dict]:
    """The link IMUs of an imported log, as every source gives them (the CSV and bag
    importers call this; the simulator's log has the same channels and rates, and its
    scenario in meta["config"] for the mounts): (channels, rates, meta entries).

    ``gyro[i]`` (T, 1): IMU i's rate about its gyro axis [rad/s], column i of ``link_gyro``;
    ``accel[i]`` (T, 3): its specific force in its frame S [m/s²], columns 3i..3i+2 of
    ``link_accel``. ``rate_hz`` (if known) is both channels' meta["rates"] entry;
    ``sample_rows`` (if known) both channels' meta["sample_rows"]: one array for IMUs on one
    clock, a list of one array per IMU for IMUs on their own clocks (Log.sensor_sample_rows).
    ``mounts`` (every IMU's
    or none) become meta["link_imus"] = {"imus": [{"body", "xyz", "rpy"}], "rate_hz"}, the
    nominal IMUs as :func:`~drake_jointest.experiments.imu_arm.link_imus_of_log` reads them
    (data-sheet noise: ImuConfig's defaults)."""
    channels = {"link_gyro": np.hstack(list(gyro)), "link_accel": np.hstack(list(accel))}
    rates = dict.fromkeys(channels, float(rate_hz)) if rate_hz else {}
    meta: dict = {}
    if mounts and all(m is not None for m in mounts):
        meta["link_imus"] = {"imus": [{"body": m.body, "xyz": list(m.xyz_m),
                                       "rpy": list(m.rpy_rad)} for m in mounts]}
        if rate_hz:
            meta["link_imus"]["rate_hz"] = float(rate_hz)
    if sample_rows is not None:
        # encoded, as meta holds recorded rows (JSON-native; Log.sample_rows decodes them)
        meta["sample_rows"] = {name: encode_sample_rows(sample_rows) for name in channels}
    return channels, rates, meta


def _rows_from_flags(flags: np.ndarray, *, name: str, row) -> np.ndarray:
    """Row 0 (it holds the first sample the log has) and the rows flagged 1; DataError
    naming the row of a flag that is not 0 or 1."""
    bad = np.flatnonzero((flags != 0.0) & (flags != 1.0))   # NaN too
    if bad.size:
        i = int(bad[0])
        raise DataError(f"{name}: {row(i)}: a sample flag must be 0 or 1, got "
                        f"{float(flags[i])!r} (sample_marker: counter for a sequence number)")
    return np.flatnonzero(np.r_[True, flags[1:] != 0.0]).astype(np.int64)


def _link_imu_sample_rows(path: Path, spec: CsvLinkImus, sample_column: str,
                          values: np.ndarray, column: dict[str, np.ndarray],
                          line_numbers: np.ndarray) -> np.ndarray:
    """The rows that ``sample_column`` marks, checked against the values of the IMUs it
    marks (T, 6k; raw or SI): a held value changes only on a marked row."""
    name = f"{path}: column {sample_column!r}"

    def row(i: int) -> str:
        return f"line {line_numbers[i]}"

    marks = column[sample_column]
    rows = (rows_from_counter(marks, name=name, row=row, wrap=spec.sample_wrap,
                              wrap_key="link_imus.sample_wrap")
            if spec.sample_marker == "counter" else _rows_from_flags(marks, name=name, row=row))
    unmarked = np.setdiff1d(changed_rows(values), rows)
    if unmarked.size:
        i = int(unmarked[0])
        raise DataError(f"{name}: {row(i)}: the link IMU values change, but the "
                        f"{spec.sample_marker} marks no new sample there ({unmarked.size} such "
                        f"rows): the column does not mark these IMUs' samples")
    return rows


def _link_imu_rate(path: Path, spec: CsvLinkImus, sample_column: str, t: np.ndarray,
                   rows: np.ndarray) -> Optional[float]:
    """The IMUs' rate: declared, else measured over the rows ``sample_column`` marks
    (:func:`~drake_jointest.logs.held_samples.measured_rate_hz`), else None. A declared rate
    the marked rows contradict (by more than a MEMS clock's few %) is refused."""
    declared = spec.rate_hz or None
    # (a time column that is not increasing is refused with its own reason by validate_log)
    if not np.all(np.diff(t) > 0.0):
        return declared
    measured = measured_rate_hz(t, rows, nominal_hz=declared)
    if declared and abs(measured / declared - 1.0) > RATE_TOLERANCE:
        raise DataError(f"{path}: column {sample_column!r} marks {rows.size - 1} new "
                        f"link IMU samples in {float(t[rows[-1]] - t[rows[1]]):.6g} s "
                        f"({measured:.6g} Hz), but link_imus.rate_hz is {declared:g} Hz: "
                        f"off by more than {100 * RATE_TOLERANCE:g} %")
    return declared or measured


def _import_link_imus(path: Path, spec: CsvLinkImus, column: dict[str, np.ndarray],
                      t: np.ndarray, line_numbers: np.ndarray
                      ) -> tuple[dict[str, np.ndarray], dict[str, float], dict]:
    """:func:`link_imu_channels` of the map's link IMUs."""
    gyro, accel = [], []
    for i, imu in enumerate(spec.imus):
        for channel, out, name in ((imu.gyro, gyro, "gyro"), (imu.accel, accel, "accel")):
            raw = np.column_stack([column[c] for c in channel.columns])
            out.append(channel.conversion().convert(raw, f"link_imus.imus[{i}].{name}"))
    rows, rate = None, spec.rate_hz or None
    if spec.sample_column:
        rows = _link_imu_sample_rows(path, spec, spec.sample_column, np.hstack(gyro + accel),
                                     column, line_numbers)
        rate = _link_imu_rate(path, spec, spec.sample_column, t, rows)
    elif spec.sample_columns():   # each IMU on its own clock: rows per IMU
        rows = [_link_imu_sample_rows(path, spec, imu.sample_column,
                                      np.hstack([gyro[i], accel[i]]), column, line_numbers)
                for i, imu in enumerate(spec.imus)]
        rates = [_link_imu_rate(path, spec, imu.sample_column, t, r)
                 for imu, r in zip(spec.imus, rows)]
        # the slowest IMU's (as the bag importer): no rule may invent samples of a slower one
        rate = None if None in rates else min(rates)
    return link_imu_channels([g[:, GYRO_AXIS:GYRO_AXIS + 1] for g in gyro], accel,
                             mounts=[imu.mount for imu in spec.imus], rate_hz=rate,
                             sample_rows=rows)


def import_csv(path: str | os.PathLike, column_map: CsvColumnMap, *,
               required: Sequence[str] = (), expected_rate_hz: float | None = None,
               allow_gaps: bool = False, allow_nonfinite: bool = False,
               sanity_checks: bool = False) -> Log:
    """Reads the CSV file ``path`` into a validated Log with SI channels (see the module doc).

    The validation options are those of :func:`~drake_jointest.logs.format.load_log`; sample
    i of the log is data row i (line i + 2 when the file has no blank lines). With
    ``sanity_checks`` the unit checks of :mod:`drake_jointest.logs.sanity` run too (a
    DataError with the likely mistake).
    """
    path = Path(path)
    column_map.validate()
    text = _read_text(path)
    delimiter = (detect_delimiter(text) if column_map.delimiter == "auto"
                 else column_map.delimiter)
    header, rows, line_numbers = _read_rows(path, delimiter, text)
    decimal = (detect_decimal(rows, delimiter) if column_map.decimal == "auto"
               else column_map.decimal)
    wanted = [column_map.time_column] + [c for ch in column_map.channels.values()
                                         for c in ch.columns]
    if column_map.link_imus is not None:
        wanted += column_map.link_imus.columns()
    missing = [name for name in dict.fromkeys(wanted) if name not in header]
    if missing:
        raise DataError(f"{path}: missing columns {missing}; the header has {header}")
    column = {name: _parse_column(path, rows, line_numbers, header.index(name), name, decimal)
              for name in dict.fromkeys(wanted)}
    t = time_in_seconds(column[column_map.time_column], unit=column_map.time_unit,
                        rate_hz=column_map.clock_rate_hz, wrap=column_map.clock_wrap,
                        where=f"{path}: column {column_map.time_column!r}")
    channels = {}
    for name, ch in column_map.channels.items():
        raw = np.column_stack([column[c] for c in ch.columns])
        y = ch.conversion().convert(raw, f"channels.{name}")
        if ch.side == "joint":
            y = to_motor_side(name, y, side=ch.side, gear_ratio=gear_ratios(column_map.model))
        channels[name] = y
    units = {name: column_map.si_unit(name) for name in channels}
    rates: dict[str, float] = {}
    imu_meta: dict = {}
    if column_map.link_imus is not None:
        imu_channels, rates, imu_meta = _import_link_imus(path, column_map.link_imus, column, t,
                                                          line_numbers)
        channels.update(imu_channels)
        units.update({name: DEFAULT_UNITS[name] for name in imu_channels})
    meta = make_meta(units=units, rates=rates, model=column_map.model or None,
                     source=str(path), column_map=dump_config(column_map),
                     csv={"delimiter": delimiter, "decimal": decimal},
                     **import_meta(column_map), **imu_meta)
    log = Log(t=t, channels=channels, meta=meta)
    validate_log(log, required=required, expected_rate_hz=expected_rate_hz,
                 allow_gaps=allow_gaps, allow_nonfinite=allow_nonfinite,
                 source=f"{path} (sample i is data row i)")
    if sanity_checks:
        from drake_jointest.logs.sanity import check_log

        check_log(log, source=str(path))
    return log
