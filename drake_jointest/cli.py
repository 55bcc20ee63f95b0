"""``drake-jointest <command>``: the command-line entry point.

Each command lives in ``drake_jointest/commands/<name>.py`` and defines
``add_arguments(parser)`` and ``run(args) -> int``. Refused input (bad config, bad data, an
existing output) exits with status 2 and a one-line reason on stderr; an interrupt with 130.
"""

from __future__ import annotations

import argparse
import importlib
import sys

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
    "bench": ("drake_jointest.commands.bench", "measure speed figures and write them as JSON"),
}

#: Exceptions that mean "refused input": reported in one line, exit status 2.
REFUSALS = (ConfigError, DataError, OutputExistsError, FileNotFoundError, PermissionError,
            NotADirectoryError, IsADirectoryError)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drake-jointest",
        description="Load-side joint state estimation for elastic-joint robots (Drake).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
