"""Log schema, npz and CSV I/O, and LogPlayback (replaying a log as the sensor bus)."""

from drake_jointest.logs.csv_import import (  # noqa: F401
    CsvChannel,
    CsvColumnMap,
    import_csv,
    load_column_map,
)
from drake_jointest.logs.format import (  # noqa: F401
    DEFAULT_UNITS,
    GROUND_TRUTH_CHANNELS,
    SENSOR_CHANNELS,
    Log,
    LogReport,
    load_log,
    make_meta,
    save_log,
    validate_log,
)
from drake_jointest.logs.playback import AddLogPlayback, LogPlayback  # noqa: F401
