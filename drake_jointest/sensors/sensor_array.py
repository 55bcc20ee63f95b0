"""Several sampled sensor channels in one system, with one vectorized update per rate.

A Python discrete update has a fixed cost per system and per call (the framework's event
dispatch, the copy of the discrete state, the numpy calls), so the simulated sensor bus
(encoders, torque, accelerometer, gyroscopes) is one :class:`SensorArray`: the channels that
share a rate are concatenated and every device stage (bias, noise, filter, clip, quantize) is
one numpy operation on the elements that have it. Each element goes through exactly the
operations of :mod:`drake_jointest.sensors.device` in the same order, so a channel's signal is
bit for bit the one a :class:`~drake_jointest.sensors.discrete_sensor.DiscreteSensor` of the
same :class:`~drake_jointest.sensors.device.SensorChannel` gives.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem

from drake_jointest.sensors.device import DeviceModel, SensorChannel
from drake_jointest.validation import ConfigError

#: Rows of standard-normal samples fetched from the channel streams at a time.
ROW_CACHE = 1024


def _selection(indices: Sequence[int]):
    """A slice when ``indices`` are contiguous (a cheap view), else an index array; None
    when empty."""
    idx = np.asarray(list(indices), dtype=int)
    if idx.size == 0:
        return None
    if np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


class _RateGroup:
    """The channels of one rate, concatenated (element e of channel c sits at offset_c + e).

    Internal state: [n, b (all elements), filter states (order_c x m_c per filtered channel,
    row-major)]; the sample counter n is shared (the channels tick together)."""

    def __init__(self, models: list[DeviceModel]):
        self.period = models[0].period
        # Set by the owning SensorArray once declared: the channels' input ports, their
        # (output state group, elements) and the internal state group.
        self.inputs: list = []
        self.outputs: list = []
        self.state = -1
        sizes = [m.m for m in models]
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        M = int(offsets[-1])
        self.slices = [slice(int(offsets[i]), int(offsets[i + 1])) for i in range(len(models))]
        ranges = [np.arange(s.start, s.stop) for s in self.slices]
        # Selected inputs: the concatenated inputs are gathered once (None: all, in order).
        starts = np.concatenate([[0], np.cumsum([m.num_inputs for m in models])]).astype(int)
        gather = np.concatenate([starts[i] + m.selector for i, m in enumerate(models)])
        self.gather = None if not any(m.selects for m in models) else gather

        def elements(pick):
            return np.concatenate([r for r, m in zip(ranges, models) if pick(m)] + [[]])

        self.i_bias = slice(1, 1 + M)                    # b of every element, in the state
        biased = elements(lambda m: m.biased).astype(int)
        self.bias_sel = _selection(biased)
        self.bias_state = _selection(1 + biased)
        noisy = elements(lambda m: m.noisy).astype(int)
        walk = elements(lambda m: m.walk).astype(int)
        self.noise_sel = _selection(noisy)
        self.noise_std = np.concatenate([m.noise_std for m in models if m.noisy] + [[]])
        self.walk_state = _selection(1 + walk)
        self.walk_std = np.concatenate([m.walk_std for m in models if m.walk] + [[]])
        self.num_noise = noisy.size
        # Standard-normal rows of all channels side by side: [noise | bias increments].
        self.streams = [m.stream for m in models if m.stream is not None]
        noise_cols, walk_cols, col = [], [], 0
        for m in models:
            if m.stream is None:
                continue
            if m.noisy:
                noise_cols.append(np.arange(col, col + m.m))
            if m.walk:
                walk_cols.append(np.arange(col + m.stream.width - m.m, col + m.stream.width))
            col += m.stream.width
        self.columns = np.concatenate(noise_cols + walk_cols + [[]]).astype(int)
        self.rows = np.empty((0, 0))
        self.rows_start = 0
        # Filters: (elements, state slice, F, x_ss, size of the filter state).
        self.filters, start = [], 1 + M
        for s, m in zip(self.slices, models):
            if m.order:
                k = m.order * m.m
                self.filters.append((s, slice(start, start + k), m.F, m.x_ss, k))
                start += k
        self.internal0 = np.concatenate(
            [[0.0]] + [m.bias0 for m in models] + [np.zeros(start - 1 - M)])
        clipped = np.concatenate([r[np.isfinite(m.range)] for r, m in zip(ranges, models)])
        self.clip_sel = _selection(clipped)
        rng = np.concatenate([m.range[np.isfinite(m.range)] for m in models])
        self.lo, self.hi = -rng, rng

        def quantized(floor):
            pick = [(r[m.quantum > 0], m.quantum[m.quantum > 0]) for r, m in zip(ranges, models)
                    if m.quantize and m.floor == floor]
            return (_selection(np.concatenate([p[0] for p in pick] + [[]]).astype(int)),
                    np.concatenate([p[1] for p in pick] + [[]]))

        self.floor_sel, self.floor_q = quantized(True)
        self.round_sel, self.round_q = quantized(False)

    def noise_row(self, n: int) -> np.ndarray:
        """Row n of the channels' streams, columns [noise | bias increments]."""
        i = n - self.rows_start
        if not 0 <= i < self.rows.shape[0]:
            self.rows = np.hstack([s.rows(n, ROW_CACHE) for s in self.streams])[:, self.columns]
            self.rows_start, i = n, 0
        return self.rows[i]


class SensorArray(LeafSystem):
    """Sampled sensor channels (:class:`~drake_jointest.sensors.device.SensorChannel`), each
    with its own input and output port, updated together per rate.

    .. pydrake_system::

        name: SensorArray
        input_ports:
        - <channel.input_name> (one per channel, the true signal)
        output_ports:
        - <channel.name> (one per channel, the measurement)

    Channel c's output is discrete state (``DeclareStateOutputPort``): it holds y_n from the
    tick at t_n until the next tick, so a discrete estimator at the same rate reads y_(n-1) at
    t_n consistently, and the sensors can sit in a feedback loop. An initialization event
    pre-samples t = 0 (a filter starts at its steady state for the first sample, no noise
    counter is consumed).

    Randomness: channel c's standard-normal rows come from the
    :class:`~drake_jointest.sensors.noise.GaussianStream` fixed by its ``(seed, stream)``; the
    sample counter lives in the discrete state, so the random state is in the context and the
    same seed reproduces the signals exactly. ``diagram.SetRandomContext`` does not change it.
    """

    def __init__(self, *, channels: Sequence[SensorChannel]):
        super().__init__()
        if not channels:
            raise ConfigError("a SensorArray needs at least one channel")
        names = [c.name for c in channels] + [c.input_name for c in channels]
        if len(set(names)) != len(names):
            raise ConfigError(f"channel and input names must be unique, got {names}")
        models = [DeviceModel(c) for c in channels]
        self._models = models
        self._inputs = [self.DeclareVectorInputPort(c.input_name, c.num_inputs)
                        for c in channels]
        self._y = [self.DeclareDiscreteState(m.m) for m in models]
        for c, y in zip(channels, self._y):
            self.DeclareStateOutputPort(c.name, y)
        by_rate: dict[float, list[int]] = {}
        for i, c in enumerate(channels):
            by_rate.setdefault(float(c.rate_hz), []).append(i)
        self._groups = []
        self._where = {}  # channel index -> (group, slice in the group)
        for indices in by_rate.values():
            group = _RateGroup([models[i] for i in indices])
            group.inputs = [self._inputs[i] for i in indices]
            group.outputs = [(self._y[i], s) for i, s in zip(indices, group.slices)]
            group.state = self.DeclareDiscreteState(BasicVector(group.internal0))
            self._groups.append(group)
            for i, s in zip(indices, group.slices):
                self._where[i] = (group, s)
            self.DeclarePeriodicDiscreteUpdateEvent(
                group.period, 0.0, lambda context, state, g=group: self._sample(
                    g, context, state, False))
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)

    def _initialize(self, context: Context, discrete_state) -> None:
        for group in self._groups:
            self._sample(group, context, discrete_state, True)

    @staticmethod
    def _sample(g: _RateGroup, context: Context, discrete_state, initializing: bool) -> None:
        # Per-step cost matters: one numpy operation per configured stage for all channels
        # of the rate; the internal state is written in place (counter, bias, filter).
        raw = np.concatenate([port.Eval(context) for port in g.inputs])
        if g.gather is not None:
            raw = raw[g.gather]
        x_next = discrete_state.get_mutable_value(g.state)
        n = int(x_next[0])
        if g.bias_sel is not None:
            raw[g.bias_sel] += x_next[g.bias_state]
        if g.streams:
            w = g.noise_row(n)
            if g.noise_sel is not None:
                raw[g.noise_sel] += g.noise_std * w[:g.num_noise]  # eq. (7)/(9): + eta
            if g.walk_state is not None and not initializing:
                # beta_dot = eta_beta
                x_next[g.walk_state] = x_next[g.walk_state] + g.walk_std * w[g.num_noise:]
        if not initializing:
            x_next[0] = n + 1.0
        for s, i_f, F, x_ss, k in g.filters:
            xf = np.kron(x_ss, raw[s]) if initializing else x_next[i_f]
            xz = F @ np.concatenate([xf, raw[s]])
            x_next[i_f] = xz[:k]
            raw[s] = xz[k:]
        if g.clip_sel is not None:
            # np.clip's value without its Python wrapper (the same min(max(z, lo), hi)).
            raw[g.clip_sel] = np.minimum(np.maximum(raw[g.clip_sel], g.lo), g.hi)
        if g.floor_sel is not None:
            raw[g.floor_sel] = np.floor(raw[g.floor_sel] / g.floor_q) * g.floor_q
        if g.round_sel is not None:
            raw[g.round_sel] = np.round(raw[g.round_sel] / g.round_q) * g.round_q
        for y, s in g.outputs:
            discrete_state.set_value(y, raw[s])

    def channel_period(self, channel: int = 0) -> float:
        """The sampling period of channel ``channel`` (in construction order)."""
        return self._models[channel].period

    def channel_size(self, channel: int = 0) -> int:
        """The number of outputs of channel ``channel``."""
        return self._models[channel].m

    def sample_index(self, context: Context, channel: int = 0) -> int:
        """Number of periodic samples channel ``channel`` took so far (its noise counter)."""
        group, _ = self._where[channel]
        return int(context.get_discrete_state(group.state).get_value()[0])

    def bias(self, context: Context, channel: int = 0) -> np.ndarray:
        """The current (random-walk) bias b_n of channel ``channel``."""
        group, s = self._where[channel]
        b = context.get_discrete_state(group.state).get_value()[group.i_bias]
        return b[s].copy()


def AddSensorArray(builder: DiagramBuilder, *, name: str,
                   channels: Sequence[SensorChannel]) -> SensorArray:
    """Adds a :class:`SensorArray` named ``name`` and returns it."""
    return builder.AddNamedSystem(name, SensorArray(channels=channels))
