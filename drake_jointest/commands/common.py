"""What the commands share: progress messages, config files given by name, output checks."""

import argparse
import dataclasses as dc
import os
import sys
from pathlib import Path
from typing import Callable, Sequence, TypeVar

from drake_jointest.config import load_config
from drake_jointest.fileio import check_output_file
from drake_jointest.station.budget import (
    HOURS_ENV,
    MEMORY_ENV,
    check_budget,
    estimation_budget,
    resource_limits,
    run_budget,
)
from drake_jointest.station.scenario import (
    DEFAULT_SCENARIO,
    SCENARIOS,
    Scenario,
    load_scenario,
    scenario_name,
)
from drake_jointest.validation import ConfigError

T = TypeVar("T")

#: Per command, (simulations, estimation passes) of one run, for the resource estimate (ilc
#: repeats its simulation per iteration: counted once, so its estimate is a lower bound).
COMMAND_WORK = {"simulate": (1, 0), "demo": (1, 2), "feedback": (2, 1), "ilc": (1, 1)}
#: A run estimated to take longer than this [s] says so before it starts.
ANNOUNCE_SECONDS = 30.0


def make_say(command: str, *, quiet: bool = False) -> Callable[[str], None]:
    """Returns ``say(message)``, which prints ``[command] message`` on stderr (stdout is kept
    for results); flushed, so progress shows while a long run goes on. Silent with ``quiet``."""
    if quiet:
        return lambda message: None

    def say(message: str) -> None:
        print(f"[{command}] {message}", file=sys.stderr, flush=True)

    return say


def load_config_or_default(schema: type[T], *, filename: str | os.PathLike | None) -> T:
    """The config in ``filename`` loaded as ``schema`` (unknown keys and invalid values are
    refused), or ``schema()`` — the defaults — when no file is given."""
    return load_config(schema, filename=filename) if filename else schema()


def check_out_file(out: str | os.PathLike, *, force: bool, suffix: str | None = None,
                   inputs: Sequence[str | os.PathLike | None] = ()) -> Path:
    """Checks ``--out`` before any long computation: its ``suffix`` (a ConfigError naming the
    value), that it is none of the command's ``inputs`` (not even with ``force``: same
    resolved path or same file), that it does not exist unless ``force``, and that its folder
    exists and is writable."""
    if suffix is not None and not str(out).endswith(suffix):
        raise ConfigError(f"--out must name a {suffix} file, got {str(out)!r}")
    target = Path(out)
    for source in inputs:
        if source is None:
            continue
        same = Path(source).resolve() == target.resolve()
        if not same and target.exists() and Path(source).exists():
            same = os.path.samefile(source, target)
        if same:
            raise ConfigError(f"--out {str(out)!r} is an input of this command ({str(source)!r}); "
                              "--force never replaces an input: choose another --out")
    return check_output_file(out, force=force)


def add_scenario_arguments(parser: argparse.ArgumentParser) -> None:
    """``--scenario NAME|FILE`` (default :data:`DEFAULT_SCENARIO`), ``--seed`` and the
    resource limits ``--max-memory-gb``, ``--max-hours``."""
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO, metavar="NAME|FILE.yaml",
                        help=f"a shipped scenario ({', '.join(SCENARIOS)}) or a scenario file "
                             f"(default: {DEFAULT_SCENARIO})")
    parser.add_argument("--seed", type=int, default=None, metavar="N",
                        help="seed of every random source (default: the scenario's)")
    add_limit_arguments(parser)


def add_log_arguments(parser: argparse.ArgumentParser, *, log_help: str) -> None:
    """``--log`` (an .npz log, a CSV export or a ROS bag) and the maps a CSV or a bag needs:
    what :func:`drake_jointest.logs.reader.read_sensor_log` takes."""
    parser.add_argument("--log", required=True, metavar="LOG.npz|FILE.csv|BAG", help=log_help)
    parser.add_argument("--columns", default=None, metavar="MAP.yaml",
                        help="column map of a CSV --log (docs/column_map.md)")
    parser.add_argument("--topics", default=None, metavar="MAP.yaml",
                        help="topic map of a ROS bag --log (docs/column_map.md)")


def add_limit_arguments(parser: argparse.ArgumentParser) -> None:
    """``--max-memory-gb`` and ``--max-hours``: the largest run accepted
    (:mod:`drake_jointest.station.budget`)."""
    parser.add_argument("--max-memory-gb", type=float, default=None, metavar="GB",
                        help=f"refuse a run estimated to need more memory (default: "
                             f"${MEMORY_ENV}, else 80%% of physical memory)")
    parser.add_argument("--max-hours", type=float, default=None, metavar="H",
                        help=f"refuse a run estimated to need more CPU time (default: "
                             f"${HOURS_ENV}, else 12)")


def scenario_from_arguments(args: argparse.Namespace) -> tuple[Scenario, str]:
    """The scenario ``--scenario`` names, with ``--seed`` (and ``--duration``, for a command
    that has it) applied and validated, naming the option in a refusal; and the scenario's
    name (what reports call it)."""
    scenario = load_scenario(args.scenario)
    for option in ("seed", "duration"):
        value = getattr(args, option, None)
        if value is None:
            continue
        scenario = dc.replace(scenario, **{option: value})
        try:
            scenario.validate()
        except ConfigError as e:
            raise ConfigError(f"--{option}: {e}") from None
    check_scenario_budget(args, scenario)
    return scenario, scenario_name(args.scenario)


def check_scenario_budget(args: argparse.Namespace, scenario: Scenario) -> None:
    """Refuses (ConfigError, one line with the numbers and the limit) a run of ``scenario``
    by ``args.command`` estimated to exceed the resource limits; says the estimate on stderr
    when the run will take more than :data:`ANNOUNCE_SECONDS` (a progress bar that moves
    every 5 % would otherwise be silent for minutes)."""
    simulations, estimations = COMMAND_WORK.get(getattr(args, "command", None), (1, 0))
    limits = resource_limits(max_memory_gb=getattr(args, "max_memory_gb", None),
                             max_hours=getattr(args, "max_hours", None))
    # A command whose work depends on its options (ilc: trials x learners) sets args.budget.
    estimate = getattr(args, "budget", None) or (lambda s: run_budget(
        s, simulations=simulations, estimation_passes=estimations))
    budget = check_budget(estimate(scenario), limits)
    if budget.seconds > ANNOUNCE_SECONDS and not getattr(args, "quiet", False):
        make_say(getattr(args, "command", None) or "run")(f"estimated: {budget.summary()}")


def check_log_budget(args: argparse.Namespace, *, num_samples: int,
                     methods: Sequence[str]) -> None:
    """Refuses (ConfigError, one line) estimating ``methods`` on a log of ``num_samples``
    samples when it is estimated to exceed the resource limits (``--max-memory-gb``,
    ``--max-hours`` or their environment variables)."""
    passes = 2 if any(m.endswith("-Unc") or "-Unc-" in m for m in methods) else 1
    limits = resource_limits(max_memory_gb=getattr(args, "max_memory_gb", None),
                             max_hours=getattr(args, "max_hours", None))
    check_budget(estimation_budget(num_samples, passes=passes), limits,
                 shorten="a shorter log, fewer --methods")
