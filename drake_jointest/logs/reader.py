"""One path from a file on disk to a validated sensor log: an ``.npz`` log, a controller's CSV
export with its column map, or a ROS bag with its topic map (every command reads its ``--log``
through :func:`read_sensor_log`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Optional, Sequence

from drake_jointest.logs.format import Log, load_log
from drake_jointest.validation import ConfigError

#: Suffixes of a bag given as a file (a rosbag2 folder is recognised by its metadata.yaml).
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def is_bag(path: str | os.PathLike) -> bool:
    p = Path(path)
    return p.suffix in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file())


def read_sensor_log(path: str | os.PathLike, *, columns: Optional[str] = None,
                    topics: Optional[str] = None, required: Sequence[str] = (),
                    expected_rate_hz: float | None = None, allow_gaps: bool = False,
                    allow_nonfinite: bool = False, sanity_checks: bool = True,
                    channels: Optional[Sequence[str]] = None,
                    say: Callable[[str], None] = lambda message: None) -> Log:
    """A sensor log from an ``.npz`` log, a CSV file with its column map ``columns`` or a bag
    with its topic map ``topics``; validated, and sanity-checked unless ``sanity_checks`` is
    False. ConfigError when a CSV comes without a map (or a map without a CSV).

    ``channels``: the channels the caller uses (with ``required``; default every channel).
    An ``.npz`` log reads only those (:func:`~drake_jointest.logs.format.load_log`); a CSV or
    bag is imported and validated whole, then the others are dropped. Either way the log holds
    the same channels and ``log.report.unread_channels`` names the others."""
    path = str(path)
    if path.endswith(".csv"):
        if not columns:
            raise ConfigError(f"{path} is a CSV file: give its column map with --columns "
                              f"MAP.yaml (docs/column_map.md)")
        from drake_jointest.logs.csv_import import import_csv, load_column_map

        log = import_csv(path, load_column_map(columns), required=required,
                         expected_rate_hz=expected_rate_hz, allow_gaps=allow_gaps,
                         allow_nonfinite=allow_nonfinite, sanity_checks=sanity_checks)
    elif is_bag(path) or topics:
        if not topics:
            raise ConfigError(f"{path} is a ROS bag: give its topic map with --topics MAP.yaml "
                              f"(docs/column_map.md)")
        from drake_jointest.logs.format import validate_log
        from drake_jointest.logs.rosbag_import import (
            import_bag,
            latency_summary,
            load_topic_map,
        )

        log = import_bag(path, load_topic_map(topics), sanity_checks=sanity_checks)
        validate_log(log, required=required, expected_rate_hz=expected_rate_hz,
                     allow_gaps=allow_gaps, allow_nonfinite=allow_nonfinite, source=path)
        say(f"resampled onto {log.meta['sample_rate_hz']:.6g} Hz by "
            f"{log.meta['resampling']['rule']}; {latency_summary(log)}")
    else:
        if columns:
            raise ConfigError(f"--columns is for a CSV log; {path} is not a .csv file")
        return load_log(path, required=required, expected_rate_hz=expected_rate_hz,
                        allow_gaps=allow_gaps, allow_nonfinite=allow_nonfinite,
                        sanity_checks=sanity_checks, channels=channels)
    if channels is not None:
        keep = {*channels, *required}
        dropped = [name for name in log.channels if name not in keep]
        for name in dropped:
            del log.channels[name]
        if isinstance(log.meta.get("sample_rows"), dict):  # as load_log: rows of channels read
            log.meta["sample_rows"] = {k: v for k, v in log.meta["sample_rows"].items()
                                       if k in log.channels}
        if log.report is not None:
            log.report.unread_channels = dropped
            log.report.extra_channels = [n for n in log.report.extra_channels if n in keep]
            log.report.nonfinite = {n: r for n, r in log.report.nonfinite.items() if n in keep}
    return log
