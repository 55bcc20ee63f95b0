"""``drake-jointest export``: an estimates file as CSV for users' own tools.

One header line, then one row per sample: ``t [s]``, then for every method, joint and
quantity a column ``<method>/<joint>/<q|v|a> [<unit>]`` (e.g. ``KKF-Online/joint_1/q [rad]``;
joints by the log's joint names when the estimates file records them, else J1…Jn). Numbers
with 17 significant digits (a float64 reads back exactly); a non-finite estimate is ``nan``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from drake_jointest.commands.common import check_out_file, make_say
from drake_jointest.fileio import atomic_output
from drake_jointest.logs.estimates import QUANTITY_UNITS, load_estimates
from drake_jointest.validation import ConfigError


def export_columns(estimates, meta: dict, methods: Sequence[str]
                   ) -> tuple[list[str], np.ndarray]:
    """(header names, (T, columns) data) of the CSV."""
    n = estimates[methods[0]].q.shape[1]
    joints = meta.get("joints")
    if not (isinstance(joints, list) and len(joints) == n):
        joints = [f"J{j + 1}" for j in range(n)]
    names = ["t [s]"]
    data = [estimates.t[:, None]]
    for method in methods:
        e = estimates[method]
        for quantity, unit in QUANTITY_UNITS.items():
            value = getattr(e, quantity)
            if value is None:
                continue
            names += [f"{method}/{joint}/{quantity} [{unit}]" for joint in joints]
            data.append(value)
    return names, np.hstack(data)


def write_estimates_csv(path: str | os.PathLike, estimates, meta: dict, *,
                        methods: Sequence[str] | None = None, force: bool = False) -> Path:
    """Writes the CSV atomically; ConfigError naming a method the file does not hold."""
    methods = list(methods or estimates.names)
    unknown = [m for m in methods if m not in estimates]
    if unknown:
        raise ConfigError(f"--methods {unknown} not in the estimates file; it holds "
                          f"{estimates.names}")
    names, data = export_columns(estimates, meta, methods)
    with atomic_output(path, force=force, suffix=".csv") as tmp:
        np.savetxt(tmp, data, fmt="%.17g", delimiter=",", header=",".join(names), comments="")
    return Path(path)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--estimates", required=True, metavar="EST.npz",
                        help="estimates (from `estimate`)")
    parser.add_argument("--out", required=True, metavar="FILE.csv", help="the CSV file")
    parser.add_argument("--methods", default=None,
                        help="comma-separated methods (default: every method in the file)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out")
    parser.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    check_out_file(args.out, force=args.force, suffix=".csv", inputs=(args.estimates,))
    estimates, meta = load_estimates(args.estimates)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()] if args.methods else None
    write_estimates_csv(args.out, estimates, meta, methods=methods, force=args.force)
    make_say("export", quiet=args.quiet)(
        f"wrote {args.out}: {estimates.t.size} rows, {', '.join(methods or estimates.names)}")
    return 0
