"""``drake-jointest import``: a controller's CSV export or a ROS bag as a sensor log (.npz).

``--csv FILE --columns MAP.yaml`` (docs/column_map.md) or ``--bag PATH --topics MAP.yaml``
(rosbag2 sqlite3 / MCAP folder or file, ROS 1 ``.bag``). The unit sanity checks run unless
``--no-sanity-checks``. :func:`drake_jointest.logs.reader.read_sensor_log` is the one path every command reads a
log through (``estimate --log FILE.csv --columns MAP.yaml`` too).
"""

from __future__ import annotations

import argparse

from drake_jointest.commands.common import check_out_file, make_say
from drake_jointest.logs.format import save_log
from drake_jointest.logs.reader import read_sensor_log
from drake_jointest.validation import ConfigError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--csv", metavar="FILE.csv", help="a controller's CSV export")
    source.add_argument("--bag", metavar="PATH",
                        help="a ROS bag: rosbag2 folder (sqlite3 or MCAP) or ROS 1 .bag file")
    parser.add_argument("--columns", metavar="MAP.yaml",
                        help="column map of --csv (docs/column_map.md)")
    parser.add_argument("--topics", metavar="MAP.yaml",
                        help="topic map of --bag (docs/column_map.md)")
    parser.add_argument("--out", required=True, metavar="LOG.npz", help="the sensor log")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out")
    parser.add_argument("--no-sanity-checks", action="store_true",
                        help="skip the unit sanity checks (|f| at rest, joint limits, rate, "
                             "torque ratings)")
    parser.add_argument("--allow-gaps", action="store_true",
                        help="accept gaps in the timestamps")
    parser.add_argument("--allow-nonfinite", action="store_true",
                        help="accept non-finite samples")
    parser.add_argument("--quiet", action="store_true")


def run(args: argparse.Namespace) -> int:
    source = args.csv or args.bag
    if args.csv and not args.columns:
        raise ConfigError("--csv needs --columns MAP.yaml (docs/column_map.md)")
    if args.bag and not args.topics:
        raise ConfigError("--bag needs --topics MAP.yaml (docs/column_map.md)")
    if args.csv and args.topics or args.bag and args.columns:
        raise ConfigError("--columns goes with --csv, --topics with --bag")
    check_out_file(args.out, force=args.force, suffix=".npz",
                   inputs=(source, args.columns, args.topics))
    say = make_say("import", quiet=args.quiet)
    log = read_sensor_log(source, columns=args.columns if args.csv else None,
                          topics=args.topics if args.bag else None,
                          allow_gaps=args.allow_gaps, allow_nonfinite=args.allow_nonfinite,
                          sanity_checks=not args.no_sanity_checks, say=say)
    save_log(args.out, log, force=args.force)
    say(f"wrote {args.out}: {', '.join(log.channels)}; {log.report.summary()}")
    return 0
