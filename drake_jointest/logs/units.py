"""Units of the importers (CSV, ROS bags): names, SI factors, per-axis conversion, clocks.

Every importer converts a raw column ``x`` of axis ``j`` to SI the same way:

    y_j = sign_j · scale_j · factor(unit, j) · (x_j − offset_j)

with ``offset`` in the raw unit (an encoder zero or homing offset is naturally in counts),
``factor`` the unit's SI factor (per axis for ``counts`` with per-axis resolutions and for ``A``
with per-axis torque constants) and ``scale``/``sign`` per axis. Then a joint-side position or
torque becomes motor-side with the gear ratio N of the nominal model: q_m = N q_l,
τ_m = τ_l / N (eq. 1-2 of Chen & Tomizuka, at zero deflection and without gear losses).

A time column is seconds times a factor, or a free-running clock counter with its rate and its
wrap (modulus): :func:`unwrap_counter`; a sensor's sample counter that wraps is unwrapped by
the same rule (:func:`unwrapped_steps`).

No ``from __future__ import annotations`` here: the dataclasses are YAML-loaded.
"""

import dataclasses as dc
import math
from typing import Sequence

import numpy as np

from drake_jointest.validation import ConfigError, DataError, require_choice

STANDARD_GRAVITY = 9.80665  # m/s², the definition of 1 g
_DEG = math.pi / 180.0

#: Seconds per unit of a time column ("counter" needs a rate, see :func:`unwrap_counter`).
TIME_UNITS: dict[str, float] = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6, "ns": 1e-9,
                                "counter": math.nan}

#: Input unit -> (SI unit, factor). NaN factors depend on a per-axis parameter: "counts" on
#: ``counts_per_revolution`` (2π / counts), "A"/"mA" on ``torque_constant_nm_per_a``. "1" is
#: dimensionless (only ``scale`` applies; the result takes the channel's SI unit); "si" means the
#: column already holds the channel's SI unit.
INPUT_UNITS: dict[str, tuple[str, float]] = {
    "rad": ("rad", 1.0),
    "mrad": ("rad", 1e-3),
    "deg": ("rad", _DEG),
    "rev": ("rad", 2.0 * math.pi),
    "counts": ("rad", math.nan),
    "rad/s": ("rad/s", 1.0),
    "mrad/s": ("rad/s", 1e-3),
    "deg/s": ("rad/s", _DEG),
    "mdeg/s": ("rad/s", 1e-3 * _DEG),  # MEMS gyro data sheets: sensitivity in mdps / LSB
    "rpm": ("rad/s", 2.0 * math.pi / 60.0),
    "rad/s^2": ("rad/s^2", 1.0),
    "deg/s^2": ("rad/s^2", _DEG),
    "N*m": ("N*m", 1.0),
    "mN*m": ("N*m", 1e-3),
    "A": ("N*m", math.nan),
    "mA": ("N*m", math.nan),
    "m/s^2": ("m/s^2", 1.0),
    "g": ("m/s^2", STANDARD_GRAVITY),
    "mg": ("m/s^2", 1e-3 * STANDARD_GRAVITY),
    "m": ("m", 1.0),
    "mm": ("m", 1e-3),
    "m/s": ("m/s", 1.0),
    "mm/s": ("m/s", 1e-3),
    "1": ("", 1.0),
    "si": ("", 1.0),
}
#: Spellings users write for the same unit.
UNIT_ALIASES = {"N·m": "N*m", "Nm": "N*m", "N.m": "N*m", "mN·m": "mN*m", "mNm": "mN*m",
                "m/s²": "m/s^2", "m/s2": "m/s^2", "rad/s²": "rad/s^2", "deg/s²": "deg/s^2",
                "degree": "deg", "degrees": "deg", "radian": "rad", "count": "counts",
                "ticks": "counts", "sec": "s", "usec": "us", "dps": "deg/s", "°/s": "deg/s",
                "deg/sec": "deg/s", "rad/sec": "rad/s", "mdps": "mdeg/s"}
#: Where a joint-side quantity becomes motor-side: position x N, torque / N.
SIDES = ("motor", "joint")


def canonical_unit(unit: str) -> str:
    return UNIT_ALIASES.get(unit, unit)


def _per_axis(name: str, values: Sequence[float], width: int, default: float) -> np.ndarray:
    """``values`` as (width,): [] -> default, one entry -> every axis, else one per axis."""
    if len(values) == 0:
        return np.full(width, default)
    if len(values) == 1:
        return np.full(width, float(values[0]))
    if len(values) != width:
        raise ConfigError(f"{name} has {len(values)} entries for {width} columns; give one "
                          f"value, or one per column")
    return np.asarray(values, dtype=float)


@dc.dataclass
class AxisConversion:
    """How raw values become SI, per axis: sign · scale · unit factor · (raw − offset)."""

    #: One of INPUT_UNITS (or an alias: "N·m", "m/s²", ...).
    unit: str = "si"
    #: Factor on the whole channel (kept for single-number maps, e.g. a torque constant).
    scale: float = 1.0
    #: Per-axis factors (one entry = every axis; [] = 1).
    axis_scale: list[float] = dc.field(default_factory=list)
    #: Per-axis offsets in the raw unit, subtracted first (encoder zero, homing, bias).
    offset: list[float] = dc.field(default_factory=list)
    #: Per-axis signs, +1 or -1 (an axis counted the other way round).
    sign: list[float] = dc.field(default_factory=list)
    #: Encoder counts per motor revolution for unit "counts" (one, or one per axis).
    counts_per_revolution: list[float] = dc.field(default_factory=list)
    #: Motor torque constant K_t [N m/A] for units "A"/"mA" (one, or one per axis).
    torque_constant_nm_per_a: list[float] = dc.field(default_factory=list)

    def validate(self, prefix: str) -> None:
        unit = canonical_unit(self.unit)
        require_choice(f"{prefix}.unit", unit, INPUT_UNITS)
        if not (math.isfinite(self.scale) and self.scale != 0.0):
            raise ConfigError(f"{prefix}.scale must be finite and non-zero, got {self.scale!r}")
        for name in ("axis_scale", "offset", "counts_per_revolution",
                     "torque_constant_nm_per_a"):
            values = getattr(self, name)
            if not all(math.isfinite(v) for v in values):
                raise ConfigError(f"{prefix}.{name} must be finite, got {values!r}")
        if any(v == 0.0 for v in self.axis_scale):
            raise ConfigError(f"{prefix}.axis_scale must be non-zero, got {self.axis_scale!r}")
        if any(s not in (1.0, -1.0) for s in self.sign):
            raise ConfigError(f"{prefix}.sign must hold +1 or -1 per axis, got {self.sign!r}")
        if unit == "counts" and not (self.counts_per_revolution
                                     and all(c > 0 for c in self.counts_per_revolution)):
            raise ConfigError(f"{prefix}.counts_per_revolution must be positive for unit "
                              f"'counts', got {self.counts_per_revolution!r}")
        if unit in ("A", "mA") and not (self.torque_constant_nm_per_a and all(
                k > 0 for k in self.torque_constant_nm_per_a)):
            raise ConfigError(f"{prefix}.torque_constant_nm_per_a must be positive for unit "
                              f"{unit!r} (N m per A at the motor), got "
                              f"{self.torque_constant_nm_per_a!r}")

    def si_unit(self) -> str:
        return INPUT_UNITS[canonical_unit(self.unit)][0]

    def validate_as(self, prefix: str, si: str) -> None:
        """:meth:`validate`, and ConfigError unless the unit converts to ``si`` (a unit with
        no SI dimension, e.g. "si", is taken as it is)."""
        self.validate(prefix)
        got = self.si_unit()
        if got and got != si:
            raise ConfigError(f"{prefix}.unit {self.unit!r} converts to {got}, not {si}")

    def factors(self, width: int, prefix: str = "channel") -> tuple[np.ndarray, np.ndarray]:
        """(gain (width,), offset (width,)): SI = gain · (raw − offset)."""
        unit = canonical_unit(self.unit)
        if unit == "counts":
            base = 2.0 * math.pi / _per_axis(f"{prefix}.counts_per_revolution",
                                             self.counts_per_revolution, width, 1.0)
        elif unit in ("A", "mA"):
            base = (1e-3 if unit == "mA" else 1.0) * _per_axis(
                f"{prefix}.torque_constant_nm_per_a", self.torque_constant_nm_per_a, width, 1.0)
        else:
            base = np.full(width, INPUT_UNITS[unit][1])
        gain = (base * self.scale * _per_axis(f"{prefix}.axis_scale", self.axis_scale, width, 1.0)
                * _per_axis(f"{prefix}.sign", self.sign, width, 1.0))
        return gain, _per_axis(f"{prefix}.offset", self.offset, width, 0.0)

    def convert(self, raw: np.ndarray, prefix: str = "channel") -> np.ndarray:
        """(T, width) raw values in SI."""
        raw = np.asarray(raw, dtype=float)
        gain, offset = self.factors(raw.shape[1], prefix)
        return gain * (raw - offset)


def to_motor_side(name: str, y: np.ndarray, *, side: str, gear_ratio: np.ndarray) -> np.ndarray:
    """A joint-side ``motor_position`` (x N) or ``motor_torque`` (/ N) at the motor; other
    channels and motor-side values unchanged."""
    require_choice("side", side, SIDES)
    if side == "motor":
        return y
    gear_ratio = np.asarray(gear_ratio, dtype=float)
    if y.shape[1] != gear_ratio.size:
        raise ConfigError(f"{name}: {y.shape[1]} columns but the model has {gear_ratio.size} "
                          f"gear ratios")
    if name == "motor_position":
        return y * gear_ratio  # q_m = N q_l (zero deflection)
    if name == "motor_torque":
        return y / gear_ratio  # τ_m = τ_l / N (no gear losses)
    raise ConfigError(f"side 'joint' applies to motor_position and motor_torque, not {name!r}")


def unwrapped_steps(raw: np.ndarray, *, wrap: float, held: bool = False
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(steps, bad) of a counter that wraps at ``wrap`` (> 0; e.g. 2**16, 2**32): the step
    (T - 1,) from each value to the next with one ``wrap`` added where it decreases, and the
    indices of the values whose step a wrap does not explain.

    A wrap is the only decrease a counter makes, and it must leave a forward step below half
    a wrap: a larger one is as much a jump back as a wrap (refused). A repeated value is a
    step of 0 for a ``held`` counter (a sample counter repeats on the rows between its
    samples), else a whole wrap, refused (a clock counter ticks between any two samples).
    Both counters of the importers, a clock's and a sensor's sample counter, unwrap here."""
    raw = np.asarray(raw, dtype=float)
    d = np.diff(raw)
    d = np.where((d < 0.0) | ((d == 0.0) & (not held)), d + wrap, d)
    bad = np.flatnonzero((d < 0.0) | (d >= 0.5 * wrap)) + 1   # (a clock's repeat: d = wrap)
    return d, bad


def unwrap_counter(raw: np.ndarray, *, rate_hz: float, wrap: float = 0.0,
                   where: str = "time") -> np.ndarray:
    """Seconds since the first sample of a clock counter ticking at ``rate_hz``.

    A counter that wraps at ``wrap`` (e.g. 2**32; 0 = never) restarts from 0: every decrease
    adds one ``wrap`` (:func:`unwrapped_steps`). Without a wrap, or a decrease larger than
    half a wrap does not explain (the counter jumped back), the reason names the sample.
    """
    raw = np.asarray(raw, dtype=float)
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ConfigError(f"{where}: a clock counter needs clock_rate_hz > 0, got {rate_hz!r}")
    d = np.diff(raw)
    back = np.flatnonzero(d <= 0.0)
    if back.size and wrap <= 0.0:
        i = int(back[0]) + 1
        raise DataError(f"{where}: the clock counter goes back at sample {i} ({raw[i - 1]!r} -> "
                        f"{raw[i]!r}): a counter wrap? declare clock_wrap (e.g. 4294967296 for "
                        f"32 bits)")
    if wrap > 0.0:
        d, bad = unwrapped_steps(raw, wrap=wrap)
        if bad.size:
            i = int(bad[0])
            raise DataError(f"{where}: the clock counter jumps at sample {i} ({raw[i - 1]!r} -> "
                            f"{raw[i]!r}), which a wrap at {wrap:g} does not explain")
    return np.concatenate([[0.0], np.cumsum(d)]) / rate_hz


def time_in_seconds(raw: np.ndarray, *, unit: str, rate_hz: float = 0.0,
                    wrap: float = 0.0, where: str = "time") -> np.ndarray:
    """A time column in seconds: a factor of :data:`TIME_UNITS`, or :func:`unwrap_counter`
    (then relative to the first sample: a counter has no epoch)."""
    unit = canonical_unit(unit)
    require_choice(f"{where} unit", unit, TIME_UNITS)
    if unit == "counter":
        return unwrap_counter(raw, rate_hz=rate_hz, wrap=wrap, where=where)
    return np.asarray(raw, dtype=float) * TIME_UNITS[unit]
