"""Where a log's link-IMU samples are: the rows of ``link_gyro`` / ``link_accel`` that hold a
new sample (the IMUs at 75 Hz are held on the 1 kHz rows), recorded or inferred, on one clock
or one clock per IMU (each on its own board).

* :func:`imu_sample_ticks`: one clock: the recorded rows, else inferred from where the held
  values change (:func:`~drake_jointest.logs.held_samples.infer_sample_rows`), else the rule
  of a clock from t = 0 (:meth:`~drake_jointest.logs.format.Log.sample_rows`).
* :func:`imu_rows_of_log`: one clock, or rows per IMU: recorded, or inferred per IMU from its
  own columns where no one clock explains the held values (:func:`inferred_imu_clocks`).
* :func:`imu_clock_samples`, :func:`imu_clock_rates`: IMUs on their own clocks as the fused
  cascade takes them (each IMU's samples on its own ticks, NaN elsewhere) and each IMU's
  measured rate.

The IMU estimators (:mod:`drake_jointest.experiments.imu_arm`) read their samples through
these; nothing here depends on an estimator.
"""

from typing import Callable, Optional

import numpy as np

from drake_jointest.logs.format import Log, encode_sample_rows
from drake_jointest.logs.held_samples import (
    MIN_ROWS_PER_PERIOD,
    infer_sample_rows,
    measured_rate_hz,
)
from drake_jointest.validation import DataError

#: The link-IMU channels of the sensor bus: one gyro column (the joint axis) and three
#: accelerometer columns per IMU.
LINK_IMU_CHANNELS = ("link_gyro", "link_accel")


def imu_sample_ticks(log: Log, name: str = "link_gyro", *, rate_hz: float | None = None,
                     also: tuple[str, ...] = (),
                     say: Optional[Callable[[str], None]] = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(rows, ticks): the rows holding sample m of channel ``name`` and the row at which the
    filters use it. Recorded rows (``meta["sample_rows"]``) are both. Otherwise the rows are
    inferred from where the held values of ``name`` and the channels ``also`` (sampled with
    it, e.g. the accelerometers of the same IMUs) change, at the nominal rate
    ``meta["rates"][name]`` or ``rate_hz``
    (:func:`~drake_jointest.logs.held_samples.infer_sample_rows`; DataError naming the channel
    when they are irregular), and used where they show, unless they are the rows of a clock
    from t = 0 at the declared rate (:meth:`Log.sample_rows`' rule, a simulated log): then
    each sample is used on the row nearest the instant j / rate it was taken. A rate of
    fewer than 4 rows per period (the end-effector accelerometer) keeps the clock's rows."""
    say = say or (lambda line: None)
    if (log.meta.get("sample_rows") or {}).get(name) is not None:
        rows = log.sample_rows(name)
        return rows, rows.copy()
    declared = _declared_rate(log, name)
    nominal = _inference_rate(log, name, rate_hz=rate_hz)
    if nominal is not None:
        values = np.hstack([log.channel(c) for c in (name, *also)])
        rows = infer_sample_rows(log.t, values, rate_hz=float(nominal), name=name)
        clock = log.sample_rows(name) if declared else None
        if clock is None or not np.array_equal(rows, clock):
            if clock is not None:
                say(f"{name}: its held values change on rows that a clock from t = 0 at "
                    f"meta['rates'] ({declared:g} Hz) does not give (first row "
                    f"{int(np.setxor1d(rows, clock)[0])}): its samples are used on the rows "
                    f"where they show")
            return rows, rows.copy()
    rows = log.sample_rows(name)
    if not declared or rows.size == log.num_samples:
        return rows, rows.copy()
    # the rule gives one row per sample j, taken at j / rate after the first row
    ticks = np.clip(np.rint(np.arange(rows.size) / declared / log.sample_period)
                    .astype(np.int64), 0, log.num_samples - 1)
    return rows, np.maximum.accumulate(ticks)


def _declared_rate(log: Log, name: str) -> float | None:
    """``meta["rates"][name]`` when it is a positive number (a clock from t = 0), else None
    (no clock: Log.sample_rows gives every row)."""
    declared = (log.meta.get("rates") or {}).get(name)
    return declared if isinstance(declared, (int, float)) and declared > 0 else None


def _inference_rate(log: Log, name: str, *, rate_hz: float | None) -> float | None:
    """The nominal rate at which channel ``name``'s rows are inferred from its held values
    (the declared one, else ``rate_hz``), None where there is none or it leaves fewer than
    :data:`~drake_jointest.logs.held_samples.MIN_ROWS_PER_PERIOD` rows per period (the
    intervals between changes do not count the samples there)."""
    nominal = _declared_rate(log, name) or rate_hz
    if nominal and 1.0 / nominal >= MIN_ROWS_PER_PERIOD * log.sample_period:
        return float(nominal)
    return None


def _imu_columns(log: Log, j: int, *, num_imus: int) -> tuple[slice, slice]:
    """IMU ``j``'s columns of ``link_gyro`` and of ``link_accel`` (sensor j owns the j-th
    of ``num_imus`` equal column groups of each channel, docs/log_format.md)."""
    wg = log.channel("link_gyro").shape[1] // num_imus
    wa = log.channel("link_accel").shape[1] // num_imus
    return slice(wg * j, wg * (j + 1)), slice(wa * j, wa * (j + 1))


def inferred_imu_clocks(log: Log, *, num_imus: int, rate_hz: float | None = None
                        ) -> list[np.ndarray] | None:
    """The link IMUs' rows inferred per IMU, for a log that records none for the link IMU
    channels: IMU j's from where its own columns (gyro and accelerometer together, one
    sensor) change, at the nominal rate of :func:`imu_sample_ticks`
    (:func:`~drake_jointest.logs.held_samples.infer_sample_rows`; DataError naming the
    channels and the IMU). None where the log records rows, where the rate is too fast to
    infer them, or where every IMU's rows are the same (one clock: :func:`imu_sample_ticks`
    gives them as before); else the rows of each IMU, a clock of its own."""
    recorded = log.meta.get("sample_rows") or {}
    if any(recorded.get(c) is not None for c in LINK_IMU_CHANNELS):
        return None
    nominal = _inference_rate(log, "link_gyro", rate_hz=rate_hz)
    if nominal is None:
        return None
    for c in LINK_IMU_CHANNELS:   # the width check of recorded rows per IMU, for inferred ones
        log.sensor_sample_rows(c, sensors=num_imus)
    G, A = log.channel("link_gyro"), log.channel("link_accel")
    rows = []
    for j in range(num_imus):
        g, a = _imu_columns(log, j, num_imus=num_imus)
        rows.append(infer_sample_rows(log.t, np.hstack([G[:, g], A[:, a]]), rate_hz=nominal,
                                      name=f"link_gyro / link_accel: IMU {j}"))
    if all(np.array_equal(r, rows[0]) for r in rows[1:]):
        return None
    return rows


def with_imu_rows(log: Log, rows: list[np.ndarray]) -> Log:
    """``log`` recording ``rows`` (one row set per IMU) for both link IMU channels: the log
    its IMUs on their own clocks would have recorded (:meth:`Log.sensor_sample_rows`)."""
    recorded = {**(log.meta.get("sample_rows") or {}),
                **{c: encode_sample_rows(list(rows)) for c in LINK_IMU_CHANNELS}}
    return Log(t=log.t, channels=log.channels, meta={**log.meta, "sample_rows": recorded})


def imu_clock_rates(log: Log, *, num_imus: int, nominal_hz: float) -> np.ndarray:
    """(n,): each link IMU's own rate as its recorded rows per IMU measure it
    (:func:`~drake_jointest.logs.held_samples.measured_rate_hz`: the nominal one unless the
    clock is measurably off it)."""
    return np.array([measured_rate_hz(log.t, rows, nominal_hz=nominal_hz)
                     for rows in log.sensor_sample_rows("link_gyro", sensors=num_imus)])


def imu_rows_of_log(log: Log, *, num_imus: int, rate_hz: float,
                    say: Optional[Callable[[str], None]] = None
                    ) -> tuple[Log, tuple[np.ndarray, np.ndarray] | None]:
    """Where the link IMUs' samples are. IMUs on one clock: ``(log, (rows, ticks))`` of
    :func:`imu_sample_ticks` (recorded, or inferred on both channels together). IMUs on
    their own clocks: ``(log recording the rows per IMU, None)``, recorded, or, where no one
    clock explains the held values (:func:`imu_sample_ticks` refuses them), inferred per IMU
    (:func:`inferred_imu_clocks`, DataError naming the IMU) and said; where every IMU's rows
    are then the same, the one-clock refusal stands. A clock shared by every IMU is tried
    first: on one off its nominal rate, an IMU's repeated sample at rest is placed to within
    a row, so the IMUs' own rows can differ by a row where the other IMUs' changes show it."""
    say = say or (lambda line: None)
    if has_separate_imu_clocks(log):
        return log, None
    try:
        return log, imu_sample_ticks(log, "link_gyro", rate_hz=rate_hz, also=("link_accel",),
                                     say=say)
    except DataError:
        own = inferred_imu_clocks(log, num_imus=num_imus, rate_hz=rate_hz)
        if own is None:
            raise
    j = next(j for j, r in enumerate(own) if not np.array_equal(r, own[0]))
    say(f"link_gyro / link_accel: no one clock gives the IMUs' held values; each IMU's own "
        f"do (IMU {j}'s and IMU 0's rows first differ on row "
        f"{int(np.setxor1d(own[j], own[0])[0])}): each IMU's samples are used on its own "
        f"rows, as for IMUs on their own clocks")
    return with_imu_rows(log, own), None


def has_separate_imu_clocks(log: Log) -> bool:
    """True when the log records the link IMUs' sample rows per IMU (each on its own clock)."""
    return any(log.has_separate_clocks(c) for c in LINK_IMU_CHANNELS if c in log.channels)


def imu_clock_samples(log: Log, *, num_imus: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The link IMUs on their own clocks (rows per IMU, :meth:`Log.sensor_sample_rows`) as
    the fused cascade takes them: the ticks where any IMU has a new sample (M,), and there
    ``link_gyro`` (M, n) and ``link_accel`` (M, 3n) with IMU j's sample on the ticks of its
    own rows and NaN on the others (the cascade skips joint j's IMU update there,
    :func:`~drake_jointest.estimators.imu_fusion.fusion_tick`). Each sample is used on the row
    where it shows (the recorded rows are exact). DataError naming the IMU when its gyro's
    and accelerometer's rows differ (one sensor: they are sampled together)."""
    gyro_rows = log.sensor_sample_rows("link_gyro", sensors=num_imus)
    accel_rows = log.sensor_sample_rows("link_accel", sensors=num_imus)
    for j, (g, a) in enumerate(zip(gyro_rows, accel_rows)):
        if not np.array_equal(g, a):
            raise DataError(f"link_gyro / link_accel: IMU {j}'s sample rows differ between the "
                            f"channels (meta['sample_rows'][...][{j}]); its gyro and "
                            f"accelerometer are one sensor, sampled together")
    ticks = np.unique(np.concatenate(gyro_rows))
    G, A = log.channel("link_gyro"), log.channel("link_accel")
    gyro = np.full((ticks.size, G.shape[1]), np.nan)
    accel = np.full((ticks.size, A.shape[1]), np.nan)
    for j, rows in enumerate(gyro_rows):
        m = np.searchsorted(ticks, rows)
        g, a = _imu_columns(log, j, num_imus=num_imus)
        gyro[m, g] = G[rows, g]
        accel[m, a] = A[rows, a]
    return ticks, gyro, accel
