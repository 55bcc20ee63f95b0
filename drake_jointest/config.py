"""Loading dataclass configs from YAML with Drake's ``yaml_load_typed``, plus validation.

Convention: every config dataclass may define ``validate(self, prefix: str) -> None`` that
raises :class:`~drake_jointest.validation.ConfigError` naming ``prefix + ".field"``.
:func:`load_config` calls it after loading, so a bad file never reaches a simulation.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, TypeVar

from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from drake_jointest.validation import ConfigError

T = TypeVar("T")


def validate_config(config: Any, prefix: str = "") -> None:
    """Calls ``validate(prefix)`` on ``config`` and, recursively, on nested dataclasses that
    the config's own ``validate`` does not cover."""
    if hasattr(config, "validate"):
        config.validate(prefix)
        return
    if dataclasses.is_dataclass(config):
        for f in dataclasses.fields(config):
            value = getattr(config, f.name)
            if dataclasses.is_dataclass(value):
                validate_config(value, f"{prefix}.{f.name}" if prefix else f.name)


def load_config(schema: type[T], *, filename: str | os.PathLike | None = None,
                data: str | None = None, defaults: T | None = None) -> T:
    """Loads ``schema`` from a YAML file or string, rejecting unknown keys, then validates.

    Raises ConfigError (with the file name) for unknown keys, wrong types or invalid values,
    and FileNotFoundError for a missing file.
    """
    if (filename is None) == (data is None):
        raise TypeError("give exactly one of filename= or data=")
    where = str(filename) if filename is not None else "<yaml string>"
    if filename is not None and not Path(filename).is_file():
        raise FileNotFoundError(f"config file {filename} does not exist")
    kwargs: dict[str, Any] = {"schema": schema}
    if defaults is not None:
        kwargs["defaults"] = defaults
    try:
        if filename is not None:
            config = yaml_load_typed(filename=str(filename), **kwargs)
        else:
            config = yaml_load_typed(data=data, **kwargs)
    except (RuntimeError, ValueError, TypeError) as e:
        raise ConfigError(f"{where}: {e}") from None
    try:
        validate_config(config)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    return config


def dump_config(config: Any) -> str:
    """Serializes a config dataclass to YAML (for log metadata and reproducibility)."""
    return yaml_dump_typed(config)
