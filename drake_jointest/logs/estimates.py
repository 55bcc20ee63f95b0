"""Estimates files (``estimate --out EST.npz``): every method's estimates with timestamps.

Layout 2 (written today; docs/log_format.md): one ``.npz`` without pickles, members

* ``t`` (T,) seconds, the log's sample times;
* ``<method>/q``, ``<method>/v`` and, when the method estimates it, ``<method>/a``: (T, n)
  load-side joint angle, rate and acceleration (rad, rad/s, rad/s²), keyed by the method's
  name (``KKF-Online/q``);
* optional diagnostics ``<method>/<name>`` (T, width), e.g. the KKF's ``kkf_innovation``,
  ``kkf_covariance``, ``kkf_noise_covariance``, ``kkf_measurement_valid``;
* ``meta``: the log format's JSON object with ``kind: "estimates"``, ``layout: 2``,
  ``methods`` (in order), ``units`` per quantity, and the estimator configuration.

Layout 1 (files written before): channels ``method<i>_q`` … for the i-th name of
``meta["methods"]``; :func:`load_estimates` reads both.
"""

from __future__ import annotations

import dataclasses as dc
import json
import os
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


def save_estimates(path: str | os.PathLike, estimates: MethodEstimates, *,
                   meta: Mapping[str, Any] | None = None, force: bool = False,
                   diagnostics: Mapping[str, Mapping[str, np.ndarray]] | None = None) -> Path:
    """Writes ``estimates`` (and per-method ``diagnostics``) atomically; a config dataclass
    in ``meta`` is stored as YAML."""
    t = _check_time(np.asarray(estimates.t), str(path))
    arrays: dict[str, np.ndarray] = {"t": t}
    for name in estimates:
        if "/" in name or not name:
            raise DataError(f"{path}: method name {name!r} may not be empty or hold '/'")
        e = estimates[name]
        for quantity in QUANTITY_UNITS:
            value = getattr(e, quantity)
            if value is not None:
                arrays[_member(name, quantity)] = np.asarray(value, dtype=np.float64)
    for method, extra in (diagnostics or {}).items():
        for name, value in extra.items():
            value = np.asarray(value, dtype=np.float64)
            if value.ndim == 1:
                value = value[:, None]
            if value.ndim != 2 or value.shape[0] != t.size or name in QUANTITY_UNITS:
                raise DataError(f"{path}: diagnostic {method}/{name} must be (T={t.size}, "
                                f"width) and not named q, v or a; got {value.shape}")
            arrays[_member(method, name)] = value
    extra_meta = {}
    for key, value in (meta or {}).items():
        extra_meta[key] = value if isinstance(value, (str, int, float, list, dict, type(None))) \
            else dump_config(value)
    record = {**extra_meta, "format": FORMAT_NAME, "version": FORMAT_VERSION, "kind": KIND,
              "layout": LAYOUT, "methods": estimates.names, "units": dict(QUANTITY_UNITS)}
    try:
        text = json.dumps(record, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise DataError(f"{path}: estimates meta is not JSON-serializable: {e}") from None
    arrays["meta"] = np.array(text, dtype=np.str_)
    with atomic_output(path, force=force, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)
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
