"""``drake-jointest <command>``: the command-line entry point.

Each command lives in ``drake_jointest/commands/<name>.py`` and defines
``add_arguments(parser)`` and ``run(args) -> int``. Only the chosen command's module is
imported (``--help`` lists the commands from :data:`COMMANDS`), so a command module imports
what it needs at its top without slowing the others down. Refused input (bad config, bad data,
an existing output) exits with status 2 and a one-line reason on stderr; an interrupt with 130.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from drake_jointest import __version__
from drake_jointest.fileio import OutputExistsError
from drake_jointest.validation import ConfigError, DataError

#: command name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("drake_jointest.commands.demo",
             "reproduce Chen & Tomizuka's study: simulate, estimate, report (Table I, Fig. 4-8)"),
    "simulate": ("drake_jointest.commands.simulate",
                 "simulate a scenario (default: the square path) and write a sensor log"),
    "estimate": ("drake_jointest.commands.estimate",
                 "run the estimators on a sensor log and write their estimates"),
    "evaluate": ("drake_jointest.commands.evaluate",
                 "compare estimates with a simulated log's ground truth"),
    "imu-demo": ("drake_jointest.commands.imu_demo",
                 "reproduce Wang, Chen & Tomizuka's gimbal experiment (Table 2)"),
    "ilc": ("drake_jointest.commands.ilc",
            "iterative learning control on the square path with the load-side estimates"),
    "feedback": ("drake_jointest.commands.feedback",
                 "online feedback (active damping) with KKF-Online in the loop"),
    "calibrate": ("drake_jointest.commands.calibrate",
                  "calibrate the accelerometer mount, delay and joint stiffness from a log"),
    "sweep": ("drake_jointest.commands.sweep",
              "Monte-Carlo study over randomized robots on Dask (local or a cluster)"),
    "import": ("drake_jointest.commands.import_log",
               "import a controller's CSV export or a ROS bag as a sensor log"),
    "export": ("drake_jointest.commands.export", "write an estimates file as CSV"),
    "bench": ("drake_jointest.commands.bench", "measure speed figures and write them as JSON"),
}

#: Exceptions that mean "refused input": reported in one line, exit status 2.
REFUSALS = (ConfigError, DataError, OutputExistsError, FileNotFoundError, PermissionError,
            NotADirectoryError, IsADirectoryError)


def chosen_command(argv: Sequence[str]) -> str | None:
    """The command that ``argv`` names: its first argument that is not an option (the
    top-level options take no value), or None (then the parser reports what is wrong)."""
    first = next((arg for arg in argv if not arg.startswith("-")), None)
    return first if first in COMMANDS else None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command name; only ``command`` gets its arguments (its module is
    imported here)."""
    parser = argparse.ArgumentParser(
        prog="drake-jointest",
        description="Load-side joint state estimation for elastic-joint robots (Drake).")
    parser.add_argument("--version", action="version", version=f"drake-jointest {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name != command:
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name != module_name:
                raise
            p.set_defaults(_missing=name)
            continue
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(chosen_command(argv)).parse_args(argv)
    if getattr(args, "_missing", None):
        print(f"drake-jointest: command {args._missing!r} is not available in this version",
              file=sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except REFUSALS as e:
        print(f"drake-jointest {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"drake-jointest {args.command}: interrupted; no partial output was kept",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
