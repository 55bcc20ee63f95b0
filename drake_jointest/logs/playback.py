"""Replaying a log as the sensor bus: :class:`LogPlayback` exports the log's channels as ports.

Timing contract (measured on the live diagrams, see DRAKE_NOTES "Update order"): a simulated
sensor is a ``ZeroOrderHold`` (or a discrete sensor system) at the sensor period h, and a
``VectorLogSink`` on its output records at tick t_k the value that every discrete update at
t_k reads (the hold's state before its own update at t_k). So a log sample stamped t_k is *the
value available to an update at t_k*, held until the next sample.

LogPlayback honours that contract with Drake's own compiled blocks: a ``TrajectorySource`` of
an order-1 ``BsplineTrajectory`` (piecewise constant, right-continuous: the value on
[knot_k, knot_(k+1)) is sample k) over the stacked channels whose knots are the time stamps
shifted back by ``timestamp_tolerance`` (default h/2), and a ``Demultiplexer`` into one port
per channel. An update at tick τ therefore reads the latest sample stamped at or before
τ + tolerance: a downstream system updating at the ticks sees exactly the samples the live
estimator saw (sample for sample, difference 0.0), a log sink on a playback port records the
log back unchanged, jittered time stamps land on their nominal tick (the mid-sample knots
are far from every tick, so no round-off decides) and a skipped sample keeps the previous one
held. Nothing runs in Python per tick (a Python LeafSystem would cost ~14 µs a tick for
three channels). Memory: the spline stores each sample as one dense column (8 bytes per
value plus ~40 bytes of bookkeeping per sample, :func:`playback_bytes_per_sample`); a
``PiecewisePolynomial.ZeroOrderHold`` of the same samples kept one ``Polynomial`` object per
value, ~2.8 KB per sample of a 15-value log. pydrake 1.51 never frees a diagram that holds a
Python system (drake issue #22515; the estimator is one, and so is this Diagram subclass), so
a playback would keep its samples until the process ends (~0.16 KB per sample of the
estimator's 15 inputs, 19 MB per replay of a 120 s log): :meth:`LogPlayback.release` swaps
the spline for a one-sample one (``TrajectorySource.UpdateTrajectory``), which frees them.

:func:`sample_grid` finds the tick grid of a log whose stamps are jittered or have gaps: the
period (given, or a least-squares fit of the stamps to integer tick indices), the log time of
tick 0, and the tick that first shows each sample (its nearest tick) — what a replay needs to
tick at the nominal rate and to hand each estimate back at its own sample.
"""

from __future__ import annotations

import dataclasses as dc
from typing import Sequence

import numpy as np
from pydrake.math import BsplineBasis
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, TrajectorySource
from pydrake.trajectories import BsplineTrajectory

from drake_jointest.logs.format import Log, check_channel
from drake_jointest.validation import (
    ConfigError,
    DataError,
    require_nonnegative,
    require_positive,
)

#: The output port of every played channel stacked.
STACKED_PORT = "stacked"
#: A sample may sit at most this fraction of a period from its tick (the playback's default
#: tolerance is half a period; the margin keeps the breaks away from the ticks).
MAX_TICK_OFFSET = 0.45


@dc.dataclass(frozen=True)
class SampleGrid:
    """A log's samples on a uniform tick grid: sample k (stamped ``t[k]``) belongs to tick
    ``ticks[k]`` at log time ``t0 + ticks[k] * period``, the nearest tick. A playback with
    ``period``, ``log_time_at_zero=t0`` and the default tolerance (half a period) shows sample
    k first at that tick and holds it until the next sample's tick (a skipped sample leaves a
    tick that re-reads the previous one)."""

    period: float
    t0: float
    ticks: np.ndarray          # (T,) int64, strictly increasing, ticks[0] = 0
    #: Largest |t[k] - t0 - ticks[k] period| / period.
    max_offset: float

    @property
    def num_ticks(self) -> int:
        return int(self.ticks[-1]) + 1

    @property
    def skipped(self) -> int:
        """Ticks without a sample of their own (they re-read the previous sample)."""
        return self.num_ticks - int(self.ticks.size)


def _round_ticks(d: np.ndarray, t0: float, period: float) -> np.ndarray:
    return np.rint((d - t0) / period).astype(np.int64)


def _fit_line(d: np.ndarray, ticks: np.ndarray) -> tuple[float, float]:
    """Least squares d ≈ t0 + ticks · h; returns (h, t0)."""
    n = ticks.astype(float)
    nm, dm = n.mean(), d.mean()
    h = float(np.dot(n - nm, d - dm) / np.dot(n - nm, n - nm))
    return h, float(dm - h * nm)


def sample_grid(t: np.ndarray, *, period: float | None = None) -> SampleGrid:
    """The tick grid of the stamps ``t`` (see :class:`SampleGrid`).

    ``period`` given: t0 is the mean offset of the stamps from their ticks. ``period`` None:
    the least-squares slope of t[k] against integer tick indices (started from the phase of
    the stamps on the median interval's grid, re-indexed until stable), rounded to 12
    significant digits so that a clean 1 kHz log gives exactly 1e-3 s. Unlike the median interval this averages
    the jitter over the whole log: ±0.2 ms uniform jitter on 5500 samples leaves ~1e-6 of
    relative error (the median of the intervals is off by ~6e-4, 3 samples after 5.5 s). The
    offset t0 is then the mean of t[k] - ticks[k] period (jitter centred on the ticks).

    Raises DataError naming the sample when a stamp is more than
    :data:`MAX_TICK_OFFSET` periods from its tick or two samples share a tick.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)):
        raise DataError(f"sample_grid: the stamps must be a finite 1-D array, got shape "
                        f"{t.shape}")
    d = t - t[0]
    if period is not None:
        require_positive("sample_grid.period", period)
        h = float(period)
        ticks, t0 = _round_ticks(d, 0.0, h), 0.0
        for _ in range(5):  # t0 from the stamps' mean offset, not from t[0]'s own jitter
            t0 = float(np.mean(d - ticks * h))
            new = _round_ticks(d, t0, h)
            if np.array_equal(new, ticks):
                break
            ticks = new
    else:
        if t.size < 2:
            raise DataError("sample_grid: need at least 2 samples to fit a period, got 1")
        step = np.diff(d)
        h0 = float(np.median(step))
        if not h0 > 0.0:
            raise DataError(f"sample_grid: the median sample interval is {h0!r}; the stamps "
                            f"must increase")
        # Index the samples by their phase on the median-interval grid, p = d / h0: the
        # fractional part of p is each stamp's offset from a tick plus a slow drift (the
        # median's error, ~1e-3 per sample). Its circular mean over 33 samples follows the
        # drift, unwrapped it is the reference that rint(p - reference) needs; gaps do not
        # move it. (Indexing by the intervals instead would read jitter above ±h/4 as
        # skipped samples, and the median grid alone drifts periods off over a long log.)
        p = d / h0
        z = np.exp(2j * np.pi * (p - np.rint(p)))
        smooth = np.convolve(z, np.ones(min(t.size, 33)), mode="same")
        reference = np.unwrap(np.angle(smooth)) / (2.0 * np.pi)
        ticks = np.rint(p - reference).astype(np.int64)
        h, t0 = _fit_line(d, ticks) if ticks[-1] > ticks[0] else (h0, 0.0)
        for _ in range(5):
            new = _round_ticks(d, t0, h)
            if np.array_equal(new, ticks):
                break
            ticks = new
            if ticks[-1] > ticks[0]:
                h, t0 = _fit_line(d, ticks)
        h = float(f"{h:.12g}")
        t0 = float(np.mean(d - ticks * h))
        ticks = _round_ticks(d, t0, h)
    shift = int(ticks[0])
    ticks = ticks - shift
    t0 += shift * h
    same = np.flatnonzero(np.diff(ticks) < 1)
    if same.size:
        k = int(same[0])
        raise DataError(f"samples {k} and {k + 1} (t = {float(t[k])!r}, {float(t[k + 1])!r} s) "
                        f"fall on the same tick at period {h!r} s: the log is sampled faster "
                        f"than that")
    offset = np.abs(d - t0 - ticks * h) / h
    far = np.flatnonzero(offset > MAX_TICK_OFFSET)
    if far.size:
        k = int(far[0])
        raise DataError(f"sample {k} (t = {float(t[k])!r} s) is {offset[k]:.3f} periods from "
                        f"its nominal tick at period {h!r} s (more than {MAX_TICK_OFFSET}): "
                        f"the stamps do not fit a uniform grid at this rate")
    return SampleGrid(period=h, t0=float(t[0] + t0), ticks=ticks,
                      max_offset=float(offset.max()))


class LogPlayback(Diagram):
    r"""Plays a :class:`~drake_jointest.logs.format.Log` back as zero-order-held output ports.

    .. pydrake_system::

        name: LogPlayback
        output_ports:
        - <channel 0> (e.g. motor_position)
        - ...
        - <channel N-1> (e.g. ee_accel)
        - stacked

    One output port per played channel, named after it, of the channel's width, and
    ``stacked``: every played channel side by side in :attr:`channel_names` order (the
    spline's own output; a reader that wants them so, as the fused estimator core, skips a
    Demultiplexer and a Multiplexer per tick). Outputs
    depend on time only (no inputs, no feedthrough), so the playback can sit anywhere in a
    diagram. Simulator time 0 is log time ``log_time_at_zero`` (default ``log.t[0]``); before
    the first sample and after the last, the first/last sample is held.
    """

    def __init__(self, *, log: Log, channels: Sequence[str] | None = None,
                 period: float | None = None, timestamp_tolerance: float | None = None,
                 log_time_at_zero: float | None = None):
        """
        Args:
            log: the log to play (its channels are copied).
            channels: the channels to export (default: all, in the log's order).
            period: the sample period h (s) of the systems reading the playback, normally the
                estimator's period (:attr:`period`, the hold after the last sample); default
                the log's median sample period (rounded to 12 significant digits).
            timestamp_tolerance: a sample stamped up to this long after a tick belongs to that
                tick (s); default half the log's median sample period.
            log_time_at_zero: the log time that simulator time 0 corresponds to.
        """
        super().__init__()
        t = np.asarray(log.t, dtype=float)
        if t.ndim != 1 or t.size < 1:
            raise DataError(f"LogPlayback: log.t must be a non-empty 1-D array, got {t.shape}")
        # Each channel's shape before any array reaches Drake, whose own refusal of a bad
        # spline ends the process (the stamps are checked below).
        for name, y in log.channels.items():
            check_channel(name, y, t.size, "LogPlayback: log")
        _check_increasing(t)
        names = list(log.channels) if channels is None else list(channels)
        if not names:
            raise ConfigError("LogPlayback.channels must name at least one channel, got []")
        if STACKED_PORT in names:
            raise ConfigError(f"LogPlayback: a channel named {STACKED_PORT!r} would clash with "
                              f"the port of all channels stacked; rename it in the log")
        # Default: the median period to 12 significant digits, so that a 1 kHz log ticks at
        # exactly the estimator's 1 ms and not at 1 ms + round-off.
        self._period = float(f"{log.sample_period:.12g}") if period is None else float(period)
        require_positive("LogPlayback.period", self._period)
        if timestamp_tolerance is None:
            tolerance = 0.5 * (log.sample_period if t.size > 1 else self._period)
        else:
            tolerance = float(timestamp_tolerance)
        require_nonnegative("LogPlayback.timestamp_tolerance", tolerance)
        t0 = float(t[0]) if log_time_at_zero is None else float(log_time_at_zero)
        values = [np.asarray(log.channel(name), dtype=float) for name in names]
        self._names = names
        self._end_time = float(t[-1] - t0)
        # Knots on the simulator clock, shifted by the tolerance; one more knot after the
        # last sample closes its interval (the spline holds its last value beyond it).
        knots = np.append(t - t0 - tolerance, t[-1] - t0 - tolerance + self._period)
        source = _zero_order_hold_source(knots, values)
        self._source = source
        self._last_knot = float(knots[-2])
        self._last_sample = np.concatenate([y[-1] for y in values])
        builder = DiagramBuilder()
        builder.AddNamedSystem("samples", source)
        split = builder.AddNamedSystem("split", Demultiplexer([y.shape[1] for y in values]))
        builder.Connect(source.get_output_port(), split.get_input_port())
        for i, name in enumerate(names):
            builder.ExportOutput(split.get_output_port(i), name)
        builder.ExportOutput(source.get_output_port(), STACKED_PORT)
        builder.BuildInto(self)

    @property
    def period(self) -> float:
        return self._period

    @property
    def end_time(self) -> float:
        """Simulator time of the last sample (simulate to here to replay the whole log)."""
        return self._end_time

    @property
    def channel_names(self) -> list[str]:
        return list(self._names)

    def release(self) -> None:
        """Frees the samples once the replay is over: from then on every port holds the last
        sample at all times (the diagram that holds this playback is never freed, see the
        module docstring)."""
        self._source.UpdateTrajectory(BsplineTrajectory(
            BsplineBasis(1, np.array([self._last_knot, self._last_knot + self._period])),
            [self._last_sample[:, None]]))


def _check_increasing(t: np.ndarray) -> None:
    """DataError naming the first sample not after its predecessor (a repeated knot would
    silently drop a sample: an empty interval)."""
    if np.any(np.diff(t) <= 0.0):
        k = int(np.flatnonzero(np.diff(t) <= 0.0)[0])
        raise DataError(f"LogPlayback: the sample times must be strictly increasing; sample "
                        f"{k + 1} is not after sample {k}")


def _zero_order_hold_source(knots: np.ndarray, values: list[np.ndarray]) -> TrajectorySource:
    """A TrajectorySource holding row k of the stacked ``values`` (each (T, w)) on
    [knots[k], knots[k + 1]) and the first/last row before/after the knots (strictly
    increasing: the stamps are checked by the constructor, :func:`_check_increasing`)."""
    # One column per control point: the (T, w_total) stack, then a column view per sample
    # (the spline copies each into its own dense vector).
    samples = np.hstack(values) if len(values) > 1 else values[0]
    points = list(np.ascontiguousarray(samples)[:, :, None])
    spline = BsplineTrajectory(BsplineBasis(1, knots), points)
    del points, samples
    # TrajectorySource keeps its own clone; the local spline is freed on return.
    return TrajectorySource(spline)


def playback_bytes_per_sample(width: int) -> int:
    """Bytes the playback's spline holds per sample of ``width`` stacked values: the values,
    the vector's header (pointer and two sizes) and the allocator's block header."""
    return 8 * width + 24 + 16


def AddLogPlayback(builder: DiagramBuilder, *, log: Log, channels: Sequence[str] | None = None,
                   name: str = "log_playback", period: float | None = None,
                   timestamp_tolerance: float | None = None,
                   log_time_at_zero: float | None = None) -> LogPlayback:
    """Adds a :class:`LogPlayback` named ``name`` to ``builder`` and returns it."""
    playback = builder.AddNamedSystem(name, LogPlayback(
        log=log, channels=channels, period=period, timestamp_tolerance=timestamp_tolerance,
        log_time_at_zero=log_time_at_zero))
    return playback
