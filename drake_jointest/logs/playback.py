"""Replaying a log as the sensor bus: :class:`LogPlayback` exports the log's channels as ports.

Timing contract (measured on the live diagrams, see DRAKE_NOTES "Update order"): a simulated
sensor is a ``ZeroOrderHold`` (or a discrete sensor system) at the sensor period h, and a
``VectorLogSink`` on its output records at tick t_k the value that every discrete update at
t_k reads (the hold's state before its own update at t_k). So a log sample stamped t_k is *the
value available to an update at t_k*, held until the next sample.

LogPlayback honours that contract with Drake's own compiled blocks: a ``TrajectorySource`` of
``PiecewisePolynomial.ZeroOrderHold`` over the stacked channels whose breaks are the time
stamps shifted back by ``timestamp_tolerance`` (default h/2), and a ``Demultiplexer`` into one
port per channel. An update at tick τ therefore reads the latest sample stamped at or before
τ + tolerance: a downstream system updating at the ticks sees exactly the samples the live
estimator saw (sample for sample, difference 0.0), a log sink on a playback port records the
log back unchanged, jittered time stamps land on their nominal tick (the mid-sample breaks
are far from every tick, so no round-off decides) and a skipped sample keeps the previous one
held. Nothing runs in Python per tick (the former discrete-state LeafSystem cost ~14 µs a
tick for three channels).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_jointest.logs.format import Log
from drake_jointest.validation import ConfigError, DataError, require_nonnegative, \
    require_positive


class LogPlayback(Diagram):
    r"""Plays a :class:`~drake_jointest.logs.format.Log` back as zero-order-held output ports.

    .. pydrake_system::

        name: LogPlayback
        output_ports:
        - <channel 0> (e.g. motor_position)
        - ...
        - <channel N-1> (e.g. ee_accel)

    One output port per played channel, named after it, of the channel's width. Outputs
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
        names = list(log.channels) if channels is None else list(channels)
        if not names:
            raise ConfigError("LogPlayback.channels must name at least one channel, got []")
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
        # Breaks on the simulator clock, shifted by the tolerance; one more break after the
        # last sample, because a ZOH trajectory's last sample only ends its last segment.
        breaks = np.append(t - t0 - tolerance, t[-1] - t0 - tolerance + self._period)
        samples = np.hstack(values)
        samples = np.vstack([samples, samples[-1:]]).T
        builder = DiagramBuilder()
        source = builder.AddNamedSystem("samples", TrajectorySource(
            PiecewisePolynomial.ZeroOrderHold(breaks, samples)))
        split = builder.AddNamedSystem("split", Demultiplexer([y.shape[1] for y in values]))
        builder.Connect(source.get_output_port(), split.get_input_port())
        for i, name in enumerate(names):
            builder.ExportOutput(split.get_output_port(i), name)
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


def AddLogPlayback(builder: DiagramBuilder, *, log: Log, channels: Sequence[str] | None = None,
                   name: str = "log_playback", period: float | None = None,
                   timestamp_tolerance: float | None = None,
                   log_time_at_zero: float | None = None) -> LogPlayback:
    """Adds a :class:`LogPlayback` named ``name`` to ``builder`` and returns it."""
    playback = builder.AddNamedSystem(name, LogPlayback(
        log=log, channels=channels, period=period, timestamp_tolerance=timestamp_tolerance,
        log_time_at_zero=log_time_at_zero))
    return playback
