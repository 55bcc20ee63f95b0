"""Boundary validation shared by every config and data loader.

Every error names the offending field (dotted path) and the value, so a user can fix a YAML file
or a log without reading our source.
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import numpy as np


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field and the value."""


class DataError(ValueError):
    """Input data (a log, a CSV file, an array) is invalid; the message names the channel,
    the sample index or the line."""


def require_number(field: str, value) -> None:
    """Raises ConfigError unless ``value`` is one finite real number (not a bool, a string or
    a list)."""
    if (isinstance(value, bool) or not isinstance(value, (int, float))
            or not math.isfinite(value)):
        raise ConfigError(f"{field} must be one finite number, got {value!r}")


def require_positive(field: str, value: float | Sequence[float]) -> None:
    """Raises ConfigError unless every entry of ``value`` is finite and > 0."""
    values = np.atleast_1d(np.asarray(value, dtype=float))
    for i, v in enumerate(values):
        if not (math.isfinite(v) and v > 0.0):
            where = field if values.size == 1 else f"{field}[{i}]"
            raise ConfigError(f"{where} must be positive and finite, got {float(v)!r}")


def require_nonnegative(field: str, value: float | Sequence[float]) -> None:
    """Raises ConfigError unless every entry of ``value`` is finite and >= 0."""
    values = np.atleast_1d(np.asarray(value, dtype=float))
    for i, v in enumerate(values):
        if not (math.isfinite(v) and v >= 0.0):
            where = field if values.size == 1 else f"{field}[{i}]"
            raise ConfigError(f"{where} must be non-negative and finite, got {float(v)!r}")


def require_finite(field: str, value: float | Sequence[float]) -> None:
    """Raises ConfigError unless every entry of ``value`` is finite."""
    values = np.atleast_1d(np.asarray(value, dtype=float))
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        i = int(bad[0])
        where = field if values.size == 1 else f"{field}[{i}]"
        raise ConfigError(f"{where} must be finite, got {float(values[i])!r}")


def require_length(field: str, value: Sequence, n: int, *, per: str = "joint") -> None:
    """Raises ConfigError unless ``len(value) == n`` (``per``: what one entry is for)."""
    if len(value) != n:
        raise ConfigError(f"{field} must have {n} entries (one per {per}), got {len(value)}")


def require_choice(field: str, value: str, choices: Iterable[str]) -> None:
    """Raises ConfigError unless ``value`` is one of ``choices``."""
    choices = list(choices)
    if value not in choices:
        raise ConfigError(f"{field} must be one of {choices}, got {value!r}")


def require_spd(field: str, matrix: np.ndarray) -> None:
    """Raises ConfigError unless ``matrix`` is finite, symmetric and positive definite."""
    m = np.asarray(matrix, dtype=float)
    if m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ConfigError(f"{field} must be a square matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ConfigError(f"{field} must be finite")
    if not np.allclose(m, m.T, rtol=1e-9, atol=1e-12):
        raise ConfigError(f"{field} must be symmetric")
    try:
        np.linalg.cholesky(m)
    except np.linalg.LinAlgError:
        raise ConfigError(f"{field} must be positive definite, eigenvalues "
                          f"{np.linalg.eigvalsh(m).tolist()}") from None


def per_joint(field: str, value, n: int, width: int = 1) -> np.ndarray:
    """``value`` broadcast to (n, width): one value (or one width-vector) for every joint, or
    one per joint; ConfigError names the field for a wrong length."""
    v = np.asarray(value, dtype=float).ravel()
    if v.size == width:
        return np.tile(v, (n, 1))
    if v.size == n * width:
        return v.reshape(n, width)
    raise ConfigError(f"{field} must have {width} or {n * width} entries for {n} joints, "
                      f"got {v.size}")
