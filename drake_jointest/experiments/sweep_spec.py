"""The specification of a Monte-Carlo sweep and the tasks it expands to.

A :class:`SweepSpec` (YAML, loaded by :func:`load_spec`; unknown keys refused) names a
scenario, how many randomized robots to draw from its error distributions, a seed, the Table I
methods, and an optional ``grid`` of overrides crossed with the robots:

.. code-block:: yaml

    scenario: realistic
    robots: 20
    seed: 0
    grid:
      scenario.distribution.plant.stiffness_log_std: [0.05, 0.15, 0.3]
      estimator.online_prefilter.cutoff_hz: [50, 100]

A grid key is a dotted path into the :class:`~drake_jointest.station.scenario.Scenario`
(``scenario.``) or the :class:`~drake_jointest.estimators.load_side.EstimatorConfig`
(``estimator.``) to a scalar field, or to one entry of a list field (``...range_kg[1]``).

:func:`plan_tasks` expands a spec into :class:`TaskSpec` entries (robots × grid points). Robot
``k``'s seed is drawn from ``SeedSequence([seed, k])``: it seeds both the draw of the robot
and the sensor noise, and it is the same at every grid point (common random numbers, so grid
points differ by their setting only). A task's key is the SHA-256 of its canonical JSON, which
holds the full scenario and estimator configuration as YAML text and the package version:
a changed scenario file, setting or version gives new keys, and nothing stale is reused.

No ``from __future__ import annotations`` here: ``yaml_load_typed`` needs real annotations.
"""

import dataclasses as dc
import functools
import hashlib
import itertools
import json
import math
import os
import re
import typing
from pathlib import Path
from typing import Any, Optional

import numpy as np

from drake_jointest import __version__
from drake_jointest.config import dump_config, load_config, shipped_or_file
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.methods import (
    CALIBRATED_METHODS,
    METHODS,
    check_methods,
)
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.scenario import SCENARIOS, Scenario, load_scenario
from drake_jointest.validation import ConfigError, require_positive

#: The roots a grid key may start with, and the configuration each one overrides.
GRID_ROOTS = {"scenario": Scenario, "estimator": EstimatorConfig}
#: Scenario fields a grid may not override: each task sets them (the drawn errors, the seed).
_TASK_OWNED = ("scenario.robot.errors", "scenario.sensors.errors", "scenario.seed",
               "scenario.sensors.seed")
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


@dc.dataclass
class SweepSpec:
    """What ``drake-jointest sweep`` runs (the module docstring shows a file)."""

    #: What a file of this schema is called in messages (config.config_kind).
    CONFIG_KIND: typing.ClassVar[str] = "sweep spec"

    #: A shipped scenario name or a scenario YAML file (relative to the spec's folder).
    scenario: str = "realistic"
    #: How many robots to draw from the scenario's error distributions.
    robots: int = 20
    #: The seed every robot's seed is drawn from.
    seed: int = 0
    #: The methods to run (Motor, the reference of the ratios, is always run).
    methods: list[str] = dc.field(default_factory=lambda: list(METHODS))
    #: Overrides crossed with the robots: dotted path -> the values it takes.
    grid: dict[str, list[float]] = dc.field(default_factory=dict)
    #: Simulated time [s] of every run; None = the scenario's (the whole square path).
    duration_s: Optional[float] = None
    #: An estimator configuration file (relative to the spec's folder); None = the defaults.
    estimator: Optional[str] = None
    #: Also run the -Cal methods: each task first calibrates the estimator on its own log
    #: (:func:`~drake_jointest.experiments.calibration.calibrate_from_log`, issue #15).
    calibrate: bool = False

    def validate(self, prefix: str = "") -> None:
        p = f"{prefix}." if prefix else ""
        if not (isinstance(self.robots, int) and self.robots >= 1):
            raise ConfigError(f"{p}robots must be an integer >= 1, got {self.robots!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError(f"{p}seed must be a non-negative integer, got {self.seed!r}")
        if not self.scenario:
            raise ConfigError(f"{p}scenario must name a scenario or a file, got ''")
        try:
            check_methods(self.methods)
        except ConfigError as e:
            raise ConfigError(f"{p}methods: {e}") from None
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"{p}methods lists a method twice: {self.methods}")
        if self.duration_s is not None:
            require_positive(f"{p}duration_s", self.duration_s)
        for path, values in self.grid.items():
            field = f"{p}grid[{path!r}]"
            kind = grid_field_type(path, where=field)
            if not values:
                raise ConfigError(f"{field} has no values")
            for i, v in enumerate(values):
                if not math.isfinite(v):
                    raise ConfigError(f"{field}[{i}] must be finite, got {v!r}")
                if kind is int and not float(v).is_integer():
                    raise ConfigError(f"{field}[{i}] must be an integer, got {v!r}")
                if kind is bool and v not in (0.0, 1.0):
                    raise ConfigError(f"{field}[{i}] must be 0 or 1 (a yes/no field), got {v!r}")
            if len(set(values)) != len(values):
                raise ConfigError(f"{field} lists a value twice: {values}")

    @property
    def run_methods(self) -> list[str]:
        """The methods run: ``methods`` with Motor first (the ratios' reference), and with
        ``calibrate`` the -Cal methods not listed."""
        methods = ["Motor"] + [m for m in self.methods if m != "Motor"]
        if self.calibrate:
            methods += [m for m in CALIBRATED_METHODS if m not in methods]
        return methods


@dc.dataclass(frozen=True)
class TaskSpec:
    """One run (simulate → estimate → evaluate), self-contained: a worker needs no file."""

    #: Robot index k = 0 .. robots-1.
    robot: int
    #: The robot's seed (its drawn errors and its sensor noise).
    seed: int
    #: The grid point: dotted path -> value, in the spec's key order.
    params: dict
    #: What the task runs (JSON-able): the base scenario and estimator as YAML text, the
    #: duration, the methods and the package version.
    payload: dict

    @functools.cached_property
    def key(self) -> str:
        """SHA-256 of the canonical JSON of everything the task depends on."""
        return task_key(self.as_json())

    def as_json(self) -> dict:
        return {"robot": self.robot, "seed": self.seed, "params": dict(self.params),
                **self.payload}


def task_key(spec_json: dict) -> str:
    """The SHA-256 (hex) of ``spec_json`` as canonical JSON (sorted keys, no spaces)."""
    text = json.dumps(spec_json, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


#: The shipped sweep specs, by name (``specs/NAME.yaml``, in the wheel too).
SPECS_DIR = Path(__file__).resolve().parent / "specs"
SPECS = tuple(sorted(p.stem for p in SPECS_DIR.glob("*.yaml")))


def load_spec(name_or_file: str | os.PathLike) -> tuple[SweepSpec, Path]:
    """Loads and validates a shipped spec (by name: :data:`SPECS`) or a spec file; returns it
    and the folder its relative paths are in."""
    path = shipped_or_file(name_or_file, folder=SPECS_DIR, names=SPECS, kind="sweep spec")
    return load_config(SweepSpec, filename=path), path.resolve().parent


def robot_seed(spec_seed: int, robot: int) -> int:
    """Robot ``robot``'s seed, drawn from ``SeedSequence([spec_seed, robot])``."""
    return int(np.random.SeedSequence([spec_seed, robot]).generate_state(1)[0])


def grid_field_type(path: str, *, where: str = "grid key") -> type:
    """The type (float, int or bool) of the scalar that ``path`` names; ConfigError naming
    ``where`` and the path when it names nothing, a non-scalar, or a field each task sets."""
    segments = path.split(".")
    root = GRID_ROOTS.get(segments[0])
    if root is None or len(segments) < 2:
        raise ConfigError(f"{where}: {path!r} must start with one of "
                          f"{[r + '.' for r in GRID_ROOTS]}")
    if any(path == owned or path.startswith(owned + ".") or path.startswith(owned + "[")
           for owned in _TASK_OWNED):
        raise ConfigError(f"{where}: {path!r} is set by each task (the drawn errors and the "
                          "seed); vary scenario.distribution.* instead")
    cls: Any = root
    for depth, segment in enumerate(segments[1:], start=1):
        m = _SEGMENT.match(segment)
        if m is None or not dc.is_dataclass(cls):
            raise ConfigError(f"{where}: {path!r} has no field {'.'.join(segments[:depth + 1])!r}")
        name, index = m.group(1), m.group(2)
        hints = typing.get_type_hints(cls)
        if name not in {f.name for f in dc.fields(cls)}:
            raise ConfigError(f"{where}: {path!r}: {'.'.join(segments[:depth])!r} has no field "
                              f"{name!r}; fields: {sorted(f.name for f in dc.fields(cls))}")
        cls = _unoptional(hints[name])
        if index is not None:
            if typing.get_origin(cls) is not list:
                raise ConfigError(f"{where}: {path!r}: {name!r} is not a list")
            cls = typing.get_args(cls)[0]
    if cls not in (float, int, bool):
        raise ConfigError(f"{where}: {path!r} is not a number field (it is {cls!r}); a grid "
                          "varies numbers: name a scalar, or one entry of a list as name[i]")
    return cls


def _unoptional(t: Any) -> Any:
    args = typing.get_args(t)
    if typing.get_origin(t) is typing.Union and len(args) == 2 and type(None) in args:
        return next(a for a in args if a is not type(None))
    return t


def apply_overrides(config: Any, overrides: dict, *, root: str) -> Any:
    """``config`` (the ``root`` of :data:`GRID_ROOTS`) with each override of ``overrides``
    whose path starts with ``root.`` applied (a copy; ``config`` is not changed)."""
    for path, value in overrides.items():
        segments = path.split(".")
        if segments[0] == root:
            kind = grid_field_type(path)
            config = _replaced(config, segments[1:], kind(value), path)
    return config


def _replaced(obj: Any, segments: list[str], value: Any, path: str) -> Any:
    m = _SEGMENT.match(segments[0])
    name, index = m.group(1), m.group(2)
    current = getattr(obj, name)
    if index is not None:
        items = list(current)
        i = int(index)
        if i >= len(items):
            raise ConfigError(f"grid[{path!r}]: {name!r} has {len(items)} entries")
        items[i] = value
        new = items
    elif len(segments) > 1:
        if current is None:
            raise ConfigError(f"grid[{path!r}]: {name!r} is not set in this configuration")
        new = _replaced(current, segments[1:], value, path)
    else:
        new = value
    return dc.replace(obj, **{name: new})


def resolve_path(text: str, base_dir: Path) -> str:
    """A spec's file reference: a shipped scenario name as is, a relative path against the
    spec's folder."""
    if text in SCENARIOS or Path(text).is_absolute():
        return text
    return str(base_dir / text)


def base_configs(spec: SweepSpec, *, base_dir: Path) -> tuple[Scenario, EstimatorConfig]:
    """The scenario (with ``duration_s``) and the estimator configuration every task starts
    from (before its robot is drawn and its grid point applied)."""
    try:
        scenario = load_scenario(resolve_path(spec.scenario, base_dir))
    except FileNotFoundError as e:  # say which key of the spec named it
        raise ConfigError(f"the sweep spec's scenario: {e}") from None
    if spec.duration_s is not None:
        scenario = dc.replace(scenario, duration=spec.duration_s)
        scenario.validate()
    try:
        estimator = (load_config(EstimatorConfig,
                                 filename=resolve_path(spec.estimator, base_dir))
                     if spec.estimator else EstimatorConfig())
    except FileNotFoundError as e:
        raise ConfigError(f"the sweep spec's estimator: {e}") from None
    return scenario, estimator


def grid_points(spec: SweepSpec) -> list[dict]:
    """Every combination of the grid's values (the first key varies slowest); ``[{}]`` for
    no grid."""
    keys = list(spec.grid)
    return [dict(zip(keys, values)) for values in itertools.product(*spec.grid.values())]


def plan_tasks(spec: SweepSpec, *, base_dir: Path) -> list[TaskSpec]:
    """The tasks of ``spec``, robot-major. Every grid value is applied to the base
    configurations and validated first (ConfigError naming ``grid[PATH][i]`` and the value),
    so a bad value is refused before any task runs."""
    scenario, estimator = base_configs(spec, base_dir=base_dir)
    for path, values in spec.grid.items():
        for i, value in enumerate(values):
            try:
                s = apply_overrides(scenario, {path: value}, root="scenario")
                s.validate("scenario")
                e = apply_overrides(estimator, {path: value}, root="estimator")
                configure_for_scenario(e, s)
            except ConfigError as err:
                raise ConfigError(f"grid[{path!r}][{i}] = {value!r}: {err}") from None
    payload = {"scenario_yaml": dump_config(scenario), "estimator_yaml": dump_config(estimator),
               "methods": spec.run_methods, "version": __version__}
    points = grid_points(spec)
    return [TaskSpec(robot=k, seed=robot_seed(spec.seed, k), params=point, payload=payload)
            for k in range(spec.robots) for point in points]
