"""``drake-jointest <command>``: the command-line entry point.

Each command lives in ``drake_jointest/commands/<name>.py`` and defines
``add_arguments(parser)`` and ``run(args) -> int``. Only the chosen command's module is
imported (``--help`` lists the commands from :data:`COMMANDS`), so a command module imports
what it needs at its top without slowing the others down.

One path for every failure (:func:`main`): refused input (bad config, bad data, an existing
output, a bad option, a run too large for the resource limits, a full disk) exits with status 2
and one line on stderr naming the file, the field, channel or line, and the value; an interrupt
(Ctrl-C) with 130 and one line, nothing half-written left behind (SIGTERM alike, with 143); what
an interrupted command keeps on purpose (``sweep``: its finished tasks) it says in its module's
``ON_INTERRUPT`` (see :data:`NOTHING_KEPT`), which the line quotes; an unexpected exception with
status 1 and one line that says how to see the traceback (``--traceback`` anywhere on the
command line, or ``DRAKE_JOINTEST_TRACEBACK=1``).
"""

from __future__ import annotations

import argparse
import atexit
import errno
import gc
import importlib
import os
import sys
import traceback
from typing import Callable, Sequence

from drake_jointest import __version__
from drake_jointest.fileio import OutputExistsError, Terminated, terminate_as_interrupt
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


#: Options that show the traceback of an unexpected exception (accepted anywhere in argv).
TRACEBACK_OPTIONS = ("--traceback", "--debug")
#: The environment variable that does the same as ``--traceback``.
TRACEBACK_ENV = "DRAKE_JOINTEST_TRACEBACK"
_HINT = f"run with --traceback (or {TRACEBACK_ENV}=1) for details"

#: What a run stopped part way (an interrupt, a full disk) leaves, unless the command's module
#: defines ``ON_INTERRUPT``: the text to say instead, formatted with the parsed arguments
#: (``"the finished tasks under {out}/tasks are kept"``).
NOTHING_KEPT = "no partial output was kept"


class _OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose refusal is one line (argparse prints the usage block first;
    ``--help`` shows it when wanted)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {one_line(message)} (see {self.prog} --help)\n")


def one_line(text: str) -> str:
    """``text`` with every run of whitespace (newlines included) as one space."""
    return " ".join(str(text).split())


def describe_os_error(e: OSError, *, kept: str = NOTHING_KEPT) -> str:
    """One line for an OSError: what failed, on which file; for a full disk or quota, what
    was left (``kept``; every writer goes through :func:`fileio.atomic_output`)."""
    what = e.strerror or one_line(str(e)) or type(e).__name__
    files = " -> ".join(str(f) for f in (e.filename, e.filename2) if f is not None)
    text = f"{what}: {files}" if files else what
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        text += f" (the disk is full; {kept}: free space and run again)"
    return text


def chosen_command(argv: Sequence[str]) -> str | None:
    """The command that ``argv`` names: its first argument that is not an option (the
    top-level options take no value), or None (then the parser reports what is wrong)."""
    first = next((arg for arg in argv if not arg.startswith("-")), None)
    return first if first in COMMANDS else None


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every command name; only ``command`` gets its arguments (its module is
    imported here)."""
    parser = _OneLineParser(
        prog="drake-jointest",
        description="Load-side joint state estimation for elastic-joint robots (Drake).")
    parser.add_argument("--version", action="version", version=f"drake-jointest {__version__}")
    parser.add_argument(*TRACEBACK_OPTIONS, action="store_true", dest="traceback",
                        help=f"show the traceback of an unexpected error (anywhere on the "
                             f"command line; or set {TRACEBACK_ENV}=1)")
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
        p.set_defaults(_run=module.run, _on_interrupt=getattr(module, "ON_INTERRUPT", None))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command ``argv`` names; returns the exit status (0, 1, 2, 130 or 143)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    skip_final_collection()
    show_traceback = (any(a in TRACEBACK_OPTIONS for a in argv)
                      or os.environ.get(TRACEBACK_ENV, "") not in ("", "0"))
    argv = [a for a in argv if a not in TRACEBACK_OPTIONS]
    command = chosen_command(argv)
    label = f"drake-jointest {command}" if command else "drake-jointest"
    args = None
    try:
        with terminate_as_interrupt():
            # Inside the try: importing a command (pydrake) takes a second and may be
            # interrupted.
            args = build_parser(command).parse_args(argv)
            if getattr(args, "_missing", None):
                print(f"drake-jointest: command {args._missing!r} is not available in this "
                      f"version", file=sys.stderr)
                return 2
            return int(args._run(args) or 0)
    except KeyboardInterrupt as e:
        return _interrupted(label, e, kept_output(args))
    except REFUSALS as e:
        _maybe_traceback(show_traceback)
        print(f"{label}: {one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:
        _maybe_traceback(show_traceback)
        print(f"{label}: {describe_os_error(e, kept=kept_output(args))}", file=sys.stderr)
        return 2
    except Exception as e:
        _maybe_traceback(show_traceback)
        message = one_line(e)
        print(f"{label}: internal error ({type(e).__name__}{': ' + message if message else ''}"
              f"); {_HINT}", file=sys.stderr)
        return 1


def run_script(label: str, function: Callable[[], int | None]) -> int:
    """Runs a study script's ``function`` with :func:`main`'s rule for refused input and
    interrupts: one line on stderr naming ``label`` and exit status 2 (130 for Ctrl-C,
    143 for SIGTERM) instead of a traceback; anything else propagates (a script is a
    developer's tool)."""
    try:
        with terminate_as_interrupt():
            return int(function() or 0)
    except KeyboardInterrupt as e:
        return _interrupted(label, e, NOTHING_KEPT)
    except REFUSALS as e:
        print(f"{label}: {one_line(e)}", file=sys.stderr)
        return 2


def _interrupted(label: str, e: KeyboardInterrupt, kept: str) -> int:
    """The one line of an interrupt (Ctrl-C: 130) or SIGTERM (143), saying what was kept."""
    what = "terminated (SIGTERM)" if isinstance(e, Terminated) else "interrupted"
    print(f"{label}: {what}; {kept}", file=sys.stderr)
    return e.exit_status if isinstance(e, Terminated) else 130


def skip_final_collection() -> None:
    """At the exit of the process, after every ``atexit`` handler registered from now on has
    run, moves all objects out of the collector's reach (``gc.freeze``): the interpreter's
    teardown then skips its full collections over the ~150 000 objects that numba and pydrake
    leave, 0.1-0.3 s of every command. Objects still alive at exit are not promised a
    finalizer anyway (Python's data model), and every writer here closes its files itself
    (:func:`drake_jointest.fileio.atomic_output`). Registered once per process."""
    global _final_collection_skipped
    if not _final_collection_skipped:
        atexit.register(gc.freeze)
        _final_collection_skipped = True


_final_collection_skipped = False


def kept_output(args: argparse.Namespace | None) -> str:
    """What a run stopped part way leaves: the command module's ``ON_INTERRUPT`` formatted
    with ``args``, else :data:`NOTHING_KEPT` (also before the arguments are parsed)."""
    template = getattr(args, "_on_interrupt", None)
    if not template:
        return NOTHING_KEPT
    try:
        return one_line(template.format_map(vars(args)))
    except (KeyError, IndexError, ValueError, AttributeError):
        return one_line(template)


def _maybe_traceback(show: bool) -> None:
    if show:
        traceback.print_exc(file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
