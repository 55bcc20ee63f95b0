"""Estimates files (``estimate --out EST.npz``): every method's estimates with timestamps.

Layout 2 (written today; docs/log_format.md): one ``.npz`` without pickles, members

* ``t`` (T,) seconds, the log's sample times;
* ``<method>/q``, ``<method>/v`` and, when the method estimates it, ``<method>/a``: (T, n)
  load-side joint angle, rate and acceleration (rad, rad/s, rad/s²), keyed by the method's
  name (``KKF-Online/q``);
* optional diagnostics ``<method>/<name>`` (T, width), e.g. the KKF's ``kkf_innovation``,
  ``kkf_covariance``, ``kkf_noise_covariance``, ``kkf_measurement_valid``: float64, or
  float32 where the writer gave float32 (``estimate`` does: they feed normalized-innovation
  tests; read back as float64);
* ``meta``: the log format's JSON object with ``kind: "estimates"``, ``layout: 2``,
  ``methods`` (in order), ``units`` per quantity, and the estimator configuration.

Layout 1 (files written before): channels ``method<i>_q`` … for the i-th name of
``meta["methods"]``; :func:`load_estimates` reads both.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import json
import os
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from drake_jointest.config import dump_config
from drake_jointest.experiments.metrics import MethodEstimates
from drake_jointest.fileio import atomic_output
from drake_jointest.logs.format import (
    _READ_ERRORS,
    FORMAT_NAME,
    FORMAT_VERSION,
    _check_time,
    _parse_meta,
    _read_arrays,
)
from drake_jointest.validation import DataError

KIND = "estimates"
LAYOUT = 2
#: The estimated quantities and their units.
QUANTITY_UNITS = {"q": "rad", "v": "rad/s", "a": "rad/s^2"}


@dc.dataclass
class EstimatesFile:
    """What an estimates file holds: the estimates, the meta, the per-method diagnostics."""

    estimates: MethodEstimates
    meta: dict
    #: method -> diagnostic name -> (T, width) array.
    diagnostics: dict[str, dict[str, np.ndarray]] = dc.field(default_factory=dict)


def _member(method: str, name: str) -> str:
    return f"{method}/{name}"


class EstimatesWriter:
    """Writes an estimates file method by method, so that its writer holds one method's
    arrays at a time: :meth:`add` writes them into the file at once, :meth:`close` writes the
    meta. Use as a context manager: the file is written beside ``path`` and renamed onto it
    when the block ends after :meth:`close`; an exception, or a block that ends without
    :meth:`close`, leaves ``path`` untouched and no file behind.

    Float32 diagnostics stay float32 on disk (the writer's choice of precision, e.g.
    ``estimate``'s); every other array is written as float64.
    """

    def __init__(self, path: str | os.PathLike, *, t: np.ndarray, force: bool = False):
        self._path = Path(path)
        self._t = _check_time(np.asarray(t), str(path))
        self._force = force
        self._names: list[str] = []
        self._members: set[str] = set()
        self._closed = False

    def __enter__(self) -> "EstimatesWriter":
        self._stack = contextlib.ExitStack()
        try:
            tmp = self._stack.enter_context(
                atomic_output(self._path, force=self._force, suffix=".npz"))
            # Closed before atomic_output renames the file (the stack unwinds in reverse).
            self._zip = self._stack.enter_context(zipfile.ZipFile(tmp, "w", allowZip64=True))
            self._write("t", self._t)
        except BaseException as e:  # as a failure: atomic_output must not rename the file
            self._stack.__exit__(type(e), e, e.__traceback__)
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None and not self._closed:
            exc = RuntimeError(f"{self._path}: EstimatesWriter ended without close(meta=...)")
            self._stack.__exit__(type(exc), exc, None)
            raise exc
        return self._stack.__exit__(exc_type, exc, tb)

    def _write(self, member: str, value: np.ndarray) -> None:
        if member in self._members:
            raise DataError(f"{self._path}: member {member!r} written twice")
        self._members.add(member)
        with self._zip.open(member + ".npy", "w", force_zip64=True) as f:
            np.lib.format.write_array(f, np.asanyarray(value), allow_pickle=False)

    def add(self, estimates: MethodEstimates, *,
            diagnostics: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> None:
        """Writes every method of ``estimates`` (on this file's sample times) and the
        per-method ``diagnostics`` (method -> name -> (T, width))."""
        if self._closed:
            raise RuntimeError(f"{self._path}: add() after close()")
        T = self._t.size
        if np.shape(estimates.t) != (T,) or not np.array_equal(estimates.t, self._t):
            raise DataError(f"{self._path}: estimates on other sample times than the file's")
        for name in estimates:
            if "/" in name or not name:
                raise DataError(f"{self._path}: method name {name!r} may not be empty or "
                                f"hold '/'")
            if name in self._names:
                raise DataError(f"{self._path}: method {name!r} written twice")
            e = estimates[name]
            for quantity in QUANTITY_UNITS:
                value = getattr(e, quantity)
                if value is not None:
                    self._write(_member(name, quantity), np.asarray(value, dtype=np.float64))
            self._names.append(name)
        for method, extra in (diagnostics or {}).items():
            for name, value in extra.items():
                value = np.asarray(value)
                value = value.astype(value.dtype if value.dtype == np.float32 else np.float64,
                                     copy=False)
                if value.ndim == 1:
                    value = value[:, None]
                if value.ndim != 2 or value.shape[0] != T or name in QUANTITY_UNITS:
                    raise DataError(f"{self._path}: diagnostic {method}/{name} must be "
                                    f"(T={T}, width) and not named q, v or a; got "
                                    f"{value.shape}")
                self._write(_member(method, name), value)

    def close(self, *, meta: Mapping[str, Any] | None = None,
              order: Sequence[str] | None = None) -> None:
        """Writes the meta (a config dataclass in ``meta`` is stored as YAML); its
        ``methods`` lists the written methods in ``order`` (names it does not hold last, in
        the order written; default: the order written)."""
        extra_meta = {}
        for key, value in (meta or {}).items():
            extra_meta[key] = value if isinstance(value, (str, int, float, list, dict,
                                                          type(None))) else dump_config(value)
        names = list(self._names)
        if order is not None:
            rank = {name: i for i, name in enumerate(order)}
            names.sort(key=lambda name: rank.get(name, len(rank)))
        record = {**extra_meta, "format": FORMAT_NAME, "version": FORMAT_VERSION,
                  "kind": KIND, "layout": LAYOUT, "methods": names,
                  "units": dict(QUANTITY_UNITS)}
        try:
            text = json.dumps(record, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise DataError(f"{self._path}: estimates meta is not JSON-serializable: "
                            f"{e}") from None
        self._write("meta", np.array(text, dtype=np.str_))
        self._closed = True


def save_estimates(path: str | os.PathLike, estimates: MethodEstimates, *,
                   meta: Mapping[str, Any] | None = None, force: bool = False,
                   diagnostics: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> Path:
    """Writes ``estimates`` (and per-method ``diagnostics``) atomically in one go
    (:class:`EstimatesWriter`)."""
    with EstimatesWriter(path, t=estimates.t, force=force) as writer:
        writer.add(estimates, diagnostics=diagnostics)
        writer.close(meta=meta)
    return Path(path)


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    if not path.is_file():
        raise DataError(f"estimates file {path} does not exist")
    try:
        arrays = _read_arrays(path)
    except DataError:
        raise
    except _READ_ERRORS as e:
        raise DataError(f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from None
    if "meta" not in arrays or "t" not in arrays:
        raise DataError(f"{path}: no 't' or 'meta' array (members: {sorted(arrays)})")
    meta = _parse_meta(arrays.pop("meta"), str(path))
    if meta.get("kind") != KIND:
        raise DataError(f"{path}: not an estimates file (meta kind {meta.get('kind')!r}; a "
                        f"sensor log? pass it as --log)")
    return arrays, meta


def _array(arrays: dict, key: str, num_samples: int, path: Path) -> np.ndarray:
    if key not in arrays:
        raise DataError(f"{path}: no member {key!r} (members: {sorted(arrays)})")
    y = np.asarray(arrays[key])
    if y.ndim != 2 or y.shape[0] != num_samples or y.dtype.kind not in "fiu":
        raise DataError(f"{path}: member {key!r} must be real (T={num_samples}, n), got "
                        f"{y.dtype} {y.shape}")
    return y.astype(np.float64, copy=False)


def read_estimates_file(path: str | os.PathLike) -> EstimatesFile:
    """Reads an estimates file of either layout; DataError names what is wrong."""
    path = Path(path)
    arrays, meta = _read(path)
    t = _check_time(np.asarray(arrays.pop("t")), str(path))
    estimates = MethodEstimates(t=t)
    methods = meta.get("methods", [])
    if not isinstance(methods, list) or not all(isinstance(m, str) for m in methods):
        raise DataError(f"{path}: meta 'methods' must be a list of names, got {methods!r}")
    diagnostics: dict[str, dict[str, np.ndarray]] = {}
    if meta.get("layout", 1) == 1:
        for i, name in enumerate(methods):
            a = f"method{i}_a"
            estimates.add(name, q=_array(arrays, f"method{i}_q", t.size, path),
                          v=_array(arrays, f"method{i}_v", t.size, path),
                          a=_array(arrays, a, t.size, path) if a in arrays else None)
        return EstimatesFile(estimates=estimates, meta=meta)
    for name in methods:
        a = _member(name, "a")
        estimates.add(name, q=_array(arrays, _member(name, "q"), t.size, path),
                      v=_array(arrays, _member(name, "v"), t.size, path),
                      a=_array(arrays, a, t.size, path) if a in arrays else None)
    for key in arrays:
        method, _, name = key.partition("/")
        if method in methods and name not in QUANTITY_UNITS:
            diagnostics.setdefault(method, {})[name] = _array(arrays, key, t.size, path)
    return EstimatesFile(estimates=estimates, meta=meta, diagnostics=diagnostics)


def load_estimates(path: str | os.PathLike) -> tuple[MethodEstimates, dict]:
    """Reads an estimates file (either layout): (estimates, meta)."""
    f = read_estimates_file(path)
    return f.estimates, f.meta
