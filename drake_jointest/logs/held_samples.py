"""The rows of a held (zero-order-hold) channel that hold a new sample, inferred from its values.

A sensor slower than the log's rows (link IMUs at 75 Hz on a 1 kHz log) appears held: its
sample taken at instant s first shows on the first row after s. A log that records these rows
(``meta["sample_rows"]``, :meth:`~drake_jointest.logs.format.Log.sample_rows`) or whose
sensor is clocked from t = 0 (``meta["rates"]``) says where the samples are; one imported from
a CSV file, or an older npz, may not. :func:`infer_sample_rows` finds them from the values:

* a row where any component differs from the row before holds a new sample;
* a sample equal to the one before (a quantized sensor at rest) shows no change, so the
  intervals between changes are counted in nominal periods and each missing sample is put on
  the row its clock gives: the phase of the clock is the one that every nearby change row
  allows (sample j, taken at a + j P, shows on the first row strictly after it), which is
  exact whenever a nearby sample of the same phase against the rows was seen;
* the clock's period is measured (the intervals of one sample, then the span) and must be
  within 5 % of the nominal one; an interval that is not a whole number of periods (to within
  one row and a quarter period: jitter) is refused naming the channel: irregular sampling,
  another rate, or several clocks in one channel (the link IMUs are then inferred one IMU's
  columns at a time, :func:`~drake_jointest.logs.imu_samples.imu_rows_of_log`).

The inference needs at least 4 rows per period (the interval between two changes then counts
its samples unambiguously); faster sensors are left to the recorded rows or the clock rule.

Where a source knows which sample each row holds (a sensor's sequence counter logged next to
its values, the index of the message a bag's resampling held), :func:`rows_from_counter`
gives the rows exactly (a counter that wraps at a declared modulus unwrapped first): the
importers record them (``meta["sample_rows"]``).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from drake_jointest.logs.format import Log
from drake_jointest.logs.units import unwrapped_steps
from drake_jointest.validation import DataError

#: Largest deviation of an interval between changes from a whole number of periods, as a
#: fraction of the period, beyond the one row that the rows' quantization gives.
JITTER_FRACTION = 0.25
#: Largest relative deviation of the clock's period from the nominal one: a MEMS IMU's
#: internal oscillator is specified to a few %; further off, the channel has another rate.
RATE_TOLERANCE = 0.05
#: Neighbouring change rows (on each side) whose constraints fix a missing sample's phase.
PHASE_WINDOW = 24
#: Fewest rows per nominal period for which the inference is defined.
MIN_ROWS_PER_PERIOD = 4.0


def changed_rows(values: np.ndarray) -> np.ndarray:
    """Rows r >= 1 where any component differs from row r - 1 (NaN equal to NaN)."""
    y = np.asarray(values, dtype=float)
    y = y.reshape(y.shape[0], -1)
    a, b = y[1:], y[:-1]
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    return np.flatnonzero(~np.all(same, axis=1)) + 1


def rows_from_counter(counter: np.ndarray, *, name: str,
                      row: Callable[[int], str] = lambda i: f"row {i}",
                      wrap: float = 0.0, wrap_key: str = "") -> np.ndarray:
    """The rows holding a new sample, from a per-row counter of the samples (T,): row 0 (it
    holds the first sample the log has) and every row where the counter differs from the row
    before. The counter identifies the sample a row holds (a sequence number, the sensor's
    own time stamp, a held message's index), so it never decreases, but where it wraps at
    its modulus ``wrap`` (an IMU board's 8- or 16-bit sequence number: 256, 65536; 0 = it
    never wraps): it is unwrapped first, by the clock counter's rule
    (:func:`~drake_jointest.logs.units.unwrapped_steps`: a decrease by more than half a wrap
    is a wrap, skipped samples and all). DataError naming ``name`` and the row (``row(i)``,
    e.g. "line 12" of a CSV file) where it decreases otherwise (or, with a wrap, jumps by
    half a wrap or more, which a wrap does not tell from a decrease), or where it is not
    finite; ``wrap_key`` (the map's key for the modulus) is named in the advice."""
    c = np.asarray(counter, dtype=float).reshape(-1)
    bad = np.flatnonzero(~np.isfinite(c))
    if bad.size:
        i = int(bad[0])
        raise DataError(f"{name}: {row(i)}: the sample counter is not finite "
                        f"({float(c[i])!r})")
    if wrap > 0.0:
        steps, jumps = unwrapped_steps(c, wrap=wrap, held=True)
        if jumps.size:
            i = int(jumps[0])
            raise DataError(f"{name}: {row(i)}: the sample counter jumps "
                            f"({float(c[i - 1])!r} -> {float(c[i])!r}), which a wrap at "
                            f"{wrap:g} does not explain (a wrap leaves a step forward of "
                            f"less than half a wrap: a reset counter, or another modulus?)")
        return np.flatnonzero(np.r_[True, steps != 0.0]).astype(np.int64)
    back = np.flatnonzero(np.diff(c) < 0.0)
    if back.size:
        i = int(back[0]) + 1
        declare = (f"; a counter that wraps: declare its modulus, {wrap_key} (65536 for 16 "
                   f"bits)" if wrap_key else "")
        raise DataError(f"{name}: {row(i)}: the sample counter goes back "
                        f"({float(c[i - 1])!r} -> {float(c[i])!r}): a counter names the "
                        f"sample each row holds and never decreases (a wrapped or reset "
                        f"counter, or not a counter?){declare}")
    return np.flatnonzero(np.r_[True, np.diff(c) != 0.0]).astype(np.int64)


def clock_period(span: float, intervals: int, *, nominal: float | None, h: float) -> float:
    """The period of a clock whose samples ``intervals`` periods apart are ``span`` seconds
    apart on rows of ``h``: the rows' quantization makes the measured one uncertain by
    h / intervals, so the ``nominal`` one unless the clock is measurably off it (the
    measured one without a nominal)."""
    measured = span / float(intervals)
    if nominal is None:
        return measured
    return nominal if abs(measured - nominal) <= h / float(intervals) else measured


def measured_rate_hz(t: np.ndarray, rows: np.ndarray, *,
                     nominal_hz: float | None) -> float | None:
    """The rate of a clock whose samples are on ``rows`` (one per sample, recorded or
    :func:`infer_sample_rows`') of the log's rows ``t``, by :func:`clock_period`: from row
    ``rows[1]`` on (row 0 holds the sample the sensor took before the log started, on no row
    of its clock); ``nominal_hz`` (None without one) with fewer than two such samples."""
    t = np.asarray(t, dtype=float)
    rows = np.asarray(rows, dtype=np.int64)
    if rows.size < 3:
        return None if nominal_hz is None else float(nominal_hz)
    h = float(np.median(np.diff(t)))
    P = None if nominal_hz is None else 1.0 / float(nominal_hz)
    period = clock_period(float(t[rows[-1]] - t[rows[1]]), rows.size - 2, nominal=P, h=h)
    return float(nominal_hz) if period == P else 1.0 / period


def infer_sample_rows(t: np.ndarray, values: np.ndarray, *, rate_hz: float,
                      name: str) -> np.ndarray:
    """The rows of ``values`` (T, ...) on the rows ``t`` (T,) that hold a new sample of a
    sensor of nominal rate ``rate_hz`` (module doc); row 0 holds the first sample. DataError
    naming ``name`` for an irregular or inconsistent channel."""
    t = np.asarray(t, dtype=float)
    T = t.size
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise DataError(f"{name}: the nominal rate must be a positive number of Hz, got "
                        f"{rate_hz!r}")
    if T < 2 or np.shape(values)[0] != T:
        raise DataError(f"{name}: needs (T >= 2) rows of values on the log's {T} rows, got "
                        f"{np.shape(values)}")
    h = float(np.median(np.diff(t)))
    P = 1.0 / float(rate_hz)
    if P < MIN_ROWS_PER_PERIOD * h:
        raise DataError(f"{name}: its nominal period {P * 1e3:.4g} ms is under "
                        f"{MIN_ROWS_PER_PERIOD:g} rows of {h * 1e3:.4g} ms: its sample rows "
                        f"cannot be inferred from the held values (record meta['sample_rows'])")
    shown = changed_rows(values)
    if shown.size == 0:   # nothing to fix the phase: Log.sample_rows' clock from t[0]
        clock = Log(t=t, channels={name: np.zeros((T, 1))}, meta={"rates": {name: rate_hz}})
        return clock.sample_rows(name)
    dt = np.diff(t[shown])
    # the clock's own period from the intervals of one sample (a MEMS oscillator is a few
    # % off its nominal rate), checked against the nominal one, counts the repeats
    single = dt[dt < 1.5 * P]
    P1 = float(np.mean(single)) if single.size else P
    if abs(P1 / P - 1.0) > RATE_TOLERANCE + h / (P * max(single.size, 1)):
        raise DataError(f"{name}: its held values change every {P1 * 1e3:.4g} ms "
                        f"({1.0 / P1:.5g} Hz), the nominal rate is {rate_hz:g} Hz: off by more "
                        f"than {100 * RATE_TOLERANCE:g} % (another rate, or several clocks in "
                        f"one channel)")
    k = np.rint(dt / P1).astype(np.int64)
    off = np.abs(dt - k * P1)
    bad = np.flatnonzero((k < 1) | (off > h + JITTER_FRACTION * P1))
    if bad.size:
        i = int(bad[0])
        raise DataError(f"{name}: a new value on row {int(shown[i + 1])}, {dt[i] * 1e3:.4g} ms "
                        f"after the one on row {int(shown[i])}: not a whole number of nominal "
                        f"periods ({P * 1e3:.4g} ms, {rate_hz:g} Hz) to within a row and "
                        f"{JITTER_FRACTION:g} period ({bad.size} such intervals): irregular "
                        f"sampling, another rate or several clocks in one channel")
    j = np.concatenate([[0], np.cumsum(k)])          # sample index of each change row
    period = P
    if j[-1] > 0:
        period = clock_period(float(t[shown[-1]] - t[shown[0]]), int(j[-1]), nominal=P, h=h)
    # the samples the changes do not show: in the gaps, before the first and after the last
    n_before = math.floor((t[shown[0]] - t[0]) / period + 1e-9) + 1
    n_after = math.floor((t[-1] - t[shown[-1]]) / period + 1e-9) + 1
    have = set(j.tolist())
    missing = [m for m in range(-n_before, int(j[-1]) + n_after + 1) if m not in have]
    # change row r of sample j (taken at a + j period) says t[r-1] <= a + j period < t[r]
    lo_all = t[shown - 1] - j * period
    hi_all = t[shown] - j * period
    eps = 1e-6 * h   # an instant on a row (to rounding) is at that row
    extra = []
    for m in missing:
        i = int(np.searchsorted(j, m))
        window = slice(max(0, i - PHASE_WINDOW), min(j.size, i + PHASE_WINDOW))
        lo, hi = float(np.max(lo_all[window])), float(np.min(hi_all[window]))
        if not lo < hi:   # no phase fits every neighbour (jitter): their mean
            lo = hi = 0.5 * float(np.mean(lo_all[window] + hi_all[window]))
        lo, hi = lo + m * period, hi + m * period
        # before the first change: a new sample only if taken after row 0 (which holds the
        # one before); after the last: only if taken before the last row
        if (m < 0 and not lo > t[0] + eps) or (m > j[-1] and not hi <= t[-1] + eps):
            continue
        r = int(np.searchsorted(t, 0.5 * (lo + hi) + eps, side="right"))
        if 0 < r < T:
            extra.append(r)
    rows = np.unique(np.concatenate([[0], shown, np.asarray(extra, dtype=np.int64)]))
    if rows.size != 1 + shown.size + len(extra):
        raise DataError(f"{name}: {1 + shown.size + len(extra) - rows.size} of the samples the "
                        f"held values do not show fall on a row that holds another sample: "
                        f"irregular sampling")
    return rows.astype(np.int64)
