"""Several sampled sensor channels in one system, with one vectorized update per rate.

A Python discrete update has a fixed cost per system and per call (the framework's event
dispatch, the copy of the discrete state, the numpy calls), so the simulated sensor bus
(encoders, torque, accelerometer, gyroscopes) is one :class:`SensorArray`: the channels that
share a rate are concatenated and every device stage (bias, noise, filter, clip, quantize) is
one numpy operation on the elements that have it. Each element goes through exactly the
operations of :mod:`drake_jointest.sensors.device` in the same order, so a channel's signal is
bit for bit the one a :class:`~drake_jointest.sensors.discrete_sensor.DiscreteSensor` of the
same :class:`~drake_jointest.sensors.device.SensorChannel` gives.

A channel with its own device clock or a read latency (``DeviceModel.clocked``, the true
end-effector accelerometer) is a :class:`_ClockedChannel`: at every grid tick it runs the
same stages on the device samples taken since the previous tick and outputs the latest
readable one (the rule is in :mod:`drake_jointest.sensors.device`). It is updated by the
event of its grid rate, so the array still has one Python update per rate.

Two implementations of the same stages: this numpy one (the reference), which runs every
rate without error stages, so the nominal sensors' signals are what they always were; and
:class:`_CompiledRate` (:mod:`drake_jointest.sensors.kernels`), one compiled call per tick
for a rate with error stages (sensitivity matrix, harmonics, own clock), whose small
per-sample operations would cost more in numpy than the rest of the simulation step.
tests/test_sensor_errors.py checks that both give the same signals.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import Multiplexer

from drake_jointest.sensors import kernels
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


class _StackedInput:
    """One channel's part ``index`` of the array's stacked input port (``stacked_input``):
    it stands in for the channel's own port; a rate whose ports are all parts reads the
    stacked port once per tick and gathers (:func:`_stacked_reader`)."""

    def __init__(self, port, start: int, size: int):
        self.port = port
        self.index = np.arange(start, start + size)
        self._slice = slice(start, start + size)

    def Eval(self, context: Context) -> np.ndarray:
        return self.port.Eval(context)[self._slice]


def _stacked_reader(ports: list):
    """(stacked port, gather index) when every one of ``ports`` is a :class:`_StackedInput`
    of one port, else None: their concatenated values are ``port.Eval(context)[index]``."""
    if not ports or not all(isinstance(p, _StackedInput) for p in ports):
        return None
    if any(p.port is not ports[0].port for p in ports):
        return None
    return ports[0].port, np.concatenate([p.index for p in ports])


class _RateGroup:
    """The channels of one rate, concatenated (element e of channel c sits at offset_c + e).

    Internal state: [n, b (all elements), filter states (order_c x m_c per filtered channel,
    row-major)]; the sample counter n is shared (the channels tick together)."""

    def __init__(self, models: list[DeviceModel], *, packed: bool = False):
        self.period = models[0].period
        # Set by the owning SensorArray once declared: the channels' input ports, their
        # (output state group, elements) and the internal state group.
        self.inputs: list = []
        self.outputs: list = []
        self.state = -1
        #: (stacked port, gather index) of the inputs (see _stacked_reader), or None.
        self.stacked = None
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
        self._elements = dict(
            M=M, gather=gather, biased=biased, noisy=noisy, walk=walk, clipped=clipped,
            floor=np.concatenate([r[m.quantum > 0] for r, m in zip(ranges, models)
                                  if m.quantize and m.floor] + [[]]).astype(int),
            round=np.concatenate([r[m.quantum > 0] for r, m in zip(ranges, models)
                                  if m.quantize and not m.floor] + [[]]).astype(int),
            ranges=ranges, starts=starts)
        # Sensitivity matrices (elements, K) and the harmonic terms, only where configured.
        self.matrices = [(s, m.matrix) for s, m in zip(self.slices, models)
                         if m.matrix is not None]
        harmonic = [(r, m) for r, m in zip(ranges, models) if m.harmonic]
        self.harm_sel = None
        #: (own input elements or None, index of the angle port in ``angle_ports``) per
        #: harmonic channel, in element order; the ports are set by the owner.
        self.angle_sources: list[tuple] = []
        self.angle_ports: list = []
        if harmonic:
            self.harm_sel = _selection(np.concatenate([r for r, _ in harmonic]))
            H = max(m.orders.size for _, m in harmonic)

            def padded(rows):  # (m x H_c) tables stacked, zero-padded to H columns
                return np.vstack([np.pad(t, ((0, 0), (0, H - t.shape[1]))) for t in rows])

            self.harm_orders = padded([np.broadcast_to(m.orders, (m.m, m.orders.size))
                                       for _, m in harmonic])
            self.harm_S = padded([m.harmonic_sin for _, m in harmonic])
            self.harm_C = padded([m.harmonic_cos for _, m in harmonic])
            for s, m in zip(self.slices, models):
                if m.harmonic:
                    self.angle_sources.append((s if m.angle_input is None else None,
                                               m.angle_input))
        self.models = models
        if packed:  # for the compiled path (a _CompiledRate)
            self.ip, self.fp = self._pack().arrays()

    def _pack(self) -> kernels.PackedStages:
        """The stages as :class:`~drake_jointest.sensors.kernels.PackedStages`; the gathered
        input reads ext = [inputs of all channels, then the angle ports in order]."""
        el, models = self._elements, self.models
        P = kernels.PackedStages()
        P.set(kernels.H_NUM_IN, el["M"])
        P.ints(kernels.H_GATHER, el["gather"])
        rows, ptr, cols, vals = [], [0], [], []
        for s, K in self.matrices:
            for a in range(K.shape[0]):
                rows.append(s.start + a)
                nz = np.flatnonzero(K[a])
                cols += (s.start + nz).tolist()
                vals += K[a, nz].tolist()
                ptr.append(len(cols))
        P.set(kernels.H_MAT_N, len(rows))
        P.ints(kernels.H_MAT_ROWS, rows)
        P.ints(kernels.H_MAT_PTR, ptr)
        P.ints(kernels.H_MAT_COLS, cols)
        P.floats(kernels.H_MAT_VALS, vals)
        harm_elems, angle_index = [], []
        num_inputs = int(el["starts"][-1])
        port_offset = num_inputs
        for r, m in zip(el["ranges"], models):
            if not m.harmonic:
                continue
            harm_elems += r.tolist()
            if m.angle_input is None:  # the true input of the element itself
                angle_index += el["gather"][r].tolist()
            else:
                angle_index += range(port_offset, port_offset + m.m)
                port_offset += m.m
        P.set(kernels.H_HARM_N, len(harm_elems))
        P.ints(kernels.H_HARM_ELEMS, harm_elems)
        P.ints(kernels.H_HARM_ANGLE, angle_index)
        if harm_elems:
            P.set(kernels.H_HARM_H, self.harm_orders.shape[1])
            P.floats(kernels.H_HARM_ORD, self.harm_orders)
            P.floats(kernels.H_HARM_S, self.harm_S)
            P.floats(kernels.H_HARM_C, self.harm_C)
        P.set(kernels.H_BIAS_N, el["biased"].size)
        P.ints(kernels.H_BIAS_ELEMS, el["biased"])
        P.ints(kernels.H_BIAS_STATE, 1 + el["biased"])
        P.set(kernels.H_NOISE_N, el["noisy"].size)
        P.ints(kernels.H_NOISE_ELEMS, el["noisy"])
        P.floats(kernels.H_NOISE_STD, self.noise_std)
        P.set(kernels.H_WALK_N, el["walk"].size)
        P.ints(kernels.H_WALK_STATE, 1 + el["walk"])
        P.floats(kernels.H_WALK_STD, self.walk_std)
        meta = []
        for s, i_f, F, x_ss, k in self.filters:
            m = s.stop - s.start
            meta += [s.start, m, i_f.start, k // m, P.append_floats(F), P.append_floats(x_ss)]
        P.set(kernels.H_FILT_N, len(self.filters))
        P.ints(kernels.H_FILT_META, meta)
        P.set(kernels.H_CLIP_N, el["clipped"].size)
        P.ints(kernels.H_CLIP_ELEMS, el["clipped"])
        P.floats(kernels.H_CLIP_LO, self.lo)
        P.floats(kernels.H_CLIP_HI, self.hi)
        P.set(kernels.H_FLOOR_N, el["floor"].size)
        P.ints(kernels.H_FLOOR_ELEMS, el["floor"])
        P.floats(kernels.H_FLOOR_Q, self.floor_q)
        P.set(kernels.H_ROUND_N, el["round"].size)
        P.ints(kernels.H_ROUND_ELEMS, el["round"])
        P.floats(kernels.H_ROUND_Q, self.round_q)
        return P

    def noise_row(self, n: int) -> np.ndarray:
        """Row n of the channels' streams, columns [noise | bias increments]."""
        i = n - self.rows_start
        if not 0 <= i < self.rows.shape[0]:
            self._fill_rows(n, ROW_CACHE)
            i = 0
        return self.rows[i]

    def _fill_rows(self, n: int, count: int) -> None:
        # C order: a row is contiguous (and the compiled kernels see one array layout).
        self.rows = np.ascontiguousarray(
            np.hstack([s.rows(n, count) for s in self.streams])[:, self.columns])
        self.rows_start = n

    def noise_rows(self, n: int, count: int) -> tuple[np.ndarray, int]:
        """The row cache holding rows n .. n+count-1 and the index of its first row (a
        (0, 0) array without randomness)."""
        if not self.streams:
            return self.rows, 0
        if n < self.rows_start or n + count > self.rows_start + self.rows.shape[0]:
            self._fill_rows(n, max(ROW_CACHE, count))
        return self.rows, self.rows_start

    def angles(self, raw: np.ndarray, context: Context) -> np.ndarray | None:
        """theta of the harmonic elements: the true input (before any stage) or the port."""
        if self.harm_sel is None:
            return None
        return np.concatenate([raw[own] if own is not None else self.angle_ports[i].Eval(context)
                               for i, (own, _) in enumerate(self.angle_sources)])

    def sample(self, context: Context, discrete_state, initializing: bool) -> None:
        """One tick of the synchronous channels: read, process, write the outputs."""
        if self.stacked is not None:
            raw = self.stacked[0].Eval(context)[self.stacked[1]]
        else:
            raw = np.concatenate([port.Eval(context) for port in self.inputs])
        if self.gather is not None:
            raw = raw[self.gather]
        theta = self.angles(raw, context)
        raw = _process(self, raw, discrete_state.get_mutable_value(self.state), initializing,
                       theta)
        for y, s in self.outputs:
            discrete_state.set_value(y, raw[s])


def _process(g: _RateGroup, raw: np.ndarray, x_next: np.ndarray, initializing: bool,
             theta: np.ndarray | None) -> np.ndarray:
    """The device stages of one sample of group ``g``'s elements ``raw`` (changed in place and
    returned); ``x_next`` is the group's internal state (a writable view, updated in place:
    counter, bias, filter) and ``theta`` the angles of its harmonic elements."""
    # Per-step cost matters: one numpy operation per configured stage for all channels
    # of the rate; a stage no channel has costs nothing.
    for s, K in g.matrices:
        raw[s] = K @ raw[s]
    if g.harm_sel is not None:
        arg = theta[:, None] * g.harm_orders
        raw[g.harm_sel] += np.sum(g.harm_S * np.sin(arg) + g.harm_C * np.cos(arg), axis=1)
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
    return raw


#: Slack of the sample-index rule against rounding of t_k (seconds times a rate, so 1e-9 of
#: a sample; a sample due exactly at a tick counts as taken / readable at that tick).
_INDEX_SLACK = 1e-9


class _ClockedChannel:
    """One channel with its own device clock and latency, driven by its grid's event.

    Device sample j is taken at tau_j = phase + j / f_d from the true signal interpolated
    linearly between the grid ticks around it, processed by the channel's stages (an inner
    :class:`_RateGroup` running on the device samples: the noise counter, bias walk and
    filters advance once per device sample) and stored in a ring buffer of ``B`` samples. At
    tick t_k the output is sample j*(k) = floor((t_k - latency - phase) f_d), the latest one
    readable at t_k. The initialization event fills the buffer with the processed t = 0
    sample (the device ran on the initial state before t = 0).

    Internal state: [j_next, u_prev (w), buffer (B x m, row-major), inner internal state],
    with w = m (+ m angles when the channel reads an angle port).
    """

    def __init__(self, model: DeviceModel, *, packed: bool = False):
        self.model = model
        self.period = model.period
        self.inner = _RateGroup([model], packed=packed)
        self.m = m = model.m
        self.f_d = model.device_rate
        self.phase = model.device_phase
        self.latency = model.latency
        # Samples that can be pending between "taken" and "readable": latency * f_d + 1, and
        # the one being read.
        self.B = int(math.ceil(self.latency * self.f_d)) + 2
        self.gather = model.selector if model.selects else None
        w = m * (2 if (model.harmonic and model.angle_input is not None) else 1)
        self.i_u = slice(1, 1 + w)
        self.i_buf = slice(1 + w, 1 + w + self.B * m)
        self.i_inner = slice(1 + w + self.B * m, None)
        self.internal0 = np.concatenate([[0.0], np.zeros(w), np.zeros(self.B * m),
                                         self.inner.internal0])
        self.cip = np.array([m, w, self.B, self.i_u.start, self.i_buf.start,
                             self.i_inner.start, int(w == 2 * m), 0], dtype=np.int64)
        self.cfc = np.array([self.period, self.phase, self.f_d, self.latency, _INDEX_SLACK])
        # Device samples a tick can take (the noise rows the compiled call may need).
        self.max_count = int(math.ceil(self.period * self.f_d)) + 1
        # Set by the owning SensorArray: input port, angle port (or None), output, state.
        self.input = None
        self.angle_port = None
        self.output = -1
        self.state = -1

    def taken(self, t: float) -> int:
        """Index of the last device sample taken at or before t."""
        return math.floor((t - self.phase) * self.f_d + _INDEX_SLACK)

    def readable(self, t: float) -> int:
        """Index of the last device sample readable at t (taken at or before t - latency)."""
        return math.floor((t - self.latency - self.phase) * self.f_d + _INDEX_SLACK)

    def noise_cache(self, x: np.ndarray) -> tuple[np.ndarray, int]:
        """(rows, first row) of the noise cache covering the samples of this tick (``x``:
        the rate's state vector)."""
        return self.inner.noise_rows(int(x[self.n_index]), self.max_count)

    def _device_sample(self, u: np.ndarray, x_inner: np.ndarray, initializing: bool
                       ) -> np.ndarray:
        m = self.m
        raw = u[:m].copy()
        theta = None
        if self.inner.harm_sel is not None:
            theta = u[m:].copy() if self.angle_port is not None else raw.copy()
        return _process(self.inner, raw, x_inner, initializing, theta)

    def sample(self, context: Context, discrete_state, initializing: bool) -> None:
        u = self.input.Eval(context)
        if self.gather is not None:
            u = u[self.gather]
        if self.angle_port is not None:
            u = np.concatenate([u, self.angle_port.Eval(context)])
        x = discrete_state.get_mutable_value(self.state)
        h, m = self.period, self.m
        k = round(context.get_time() / h)  # the tick index (t_k = k h)
        t_k = k * h
        last = self.taken(t_k)
        buf = x[self.i_buf]
        if initializing:
            y = self._device_sample(u, x[self.i_inner], True)
            buf[:] = np.tile(y, self.B)
            x[0] = last + 1
            x[self.i_u] = u
            discrete_state.set_value(self.output, y)
            return
        j = int(x[0])
        if j <= last:
            u_prev = x[self.i_u].copy()
            du = u - u_prev
            t_prev = t_k - h
            x_inner = x[self.i_inner]
            while j <= last:
                # tau_j in (t_(k-1), t_k]: the true signal at tau_j, linearly interpolated.
                alpha = (self.phase + j / self.f_d - t_prev) / h
                u_j = u.copy() if alpha >= 1.0 - _INDEX_SLACK else u_prev + max(alpha, 0.0) * du
                i = (j % self.B) * m
                buf[i:i + m] = self._device_sample(u_j, x_inner, False)
                j += 1
            x[0] = j
        x[self.i_u] = u
        i = (self.readable(t_k) % self.B) * m
        discrete_state.set_value(self.output, buf[i:i + m])


_NO_ROW = np.empty(0)


class _CompiledRate:
    """Every channel of one rate in one compiled call per tick
    (:func:`~drake_jointest.sensors.kernels.rate_tick`): the synchronous ones as one packed
    :class:`_RateGroup`, then the clocked ones (the first in the same call, any further one
    in its own).

    The call reads ext = [inputs of the synchronous channels, their angle ports, then per
    clocked channel its input and angle port]; internal state: [group's | each clocked
    channel's]; the outputs are the group's elements followed by each clocked channel's.
    """

    def __init__(self, models: list[DeviceModel]):
        self.period = models[0].period
        sync = [m for m in models if not m.clocked]
        self.group = _RateGroup(sync, packed=True) if sync else None
        self.clocked = [_ClockedChannel(m, packed=True) for m in models if m.clocked]
        if self.group is not None:
            self.ip, self.fp = self.group.ip, self.group.fp
            self.n_sync = self.group.internal0.size
            ext = int(sum(m.num_inputs for m in sync)
                      + sum(m.m for m in sync if m.harmonic and m.angle_input is not None))
        else:
            self.ip, self.fp = kernels.PackedStages().arrays()
            self.n_sync, ext = 0, 0
        state = self.n_sync
        for c in self.clocked:
            m = c.model
            index = ext + m.selector
            ext += m.num_inputs
            if c.cip[kernels.C_ANGLE]:
                index = np.concatenate([index, ext + np.arange(m.m)])
                ext += m.m
            c.ext_index = index.astype(np.int64)
            c.offset = state
            c.cip[kernels.C_OFFSET] = state
            c.n_index = state + c.i_inner.start  # its noise counter in the rate's state
            state += c.internal0.size
        self.internal0 = np.concatenate(
            ([] if self.group is None else [self.group.internal0])
            + [c.internal0 for c in self.clocked] + [[]])
        # Set by the owning SensorArray: ports in ext order, (output, elements of y), state,
        # and (stacked port, gather index) when the ports are parts of one stacked input.
        self.ports: list = []
        self.outputs: list = []
        self.state = -1
        self.stacked = None

    def sample(self, context: Context, discrete_state, initializing: bool) -> None:
        if self.stacked is not None:  # one port evaluation instead of one per input
            ext = self.stacked[0].Eval(context)[self.stacked[1]]
        else:
            ext = np.concatenate([port.Eval(context) for port in self.ports])
        x = discrete_state.get_mutable_value(self.state)
        g = self.group
        w = g.noise_row(int(x[0])) if g is not None and g.streams else _NO_ROW
        if self.clocked:
            t = context.get_time()
            c = self.clocked[0]
            rows, row0 = c.noise_cache(x)
            y = kernels.rate_tick(ext, x, w, self.ip, self.fp, c.ext_index, rows, row0,
                                  c.inner.ip, c.inner.fp, c.cip, c.cfc, t, initializing)
            if len(self.clocked) > 1:
                y = np.concatenate([y] + [kernels.clocked_tick(
                    ext[c.ext_index], x[c.offset:], *c.noise_cache(x), c.inner.ip,
                    c.inner.fp, c.cip, c.cfc, t, initializing) for c in self.clocked[1:]])
        else:
            y = kernels.group_sample(ext, x, w, self.ip, self.fp, initializing)
        for port, s in self.outputs:
            discrete_state.set_value(port, y[s])


class SensorArray(LeafSystem):
    """Sampled sensor channels (:class:`~drake_jointest.sensors.device.SensorChannel`), each
    with its own input and output port, updated together per rate.

    .. pydrake_system::

        name: SensorArray
        input_ports:
        - <channel.input_name> (one per channel, the true signal; or, with
          stacked_input, the one port true_signals)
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

    ``compiled``: None runs the groups with error stages (and the clocked channels) through
    :mod:`~drake_jointest.sensors.kernels` and the others through numpy; True or False forces
    one path for all (the tests compare them).

    ``stacked_input``: instead of one input port per channel (and angle input), one port
    ``true_signals`` with all of them stacked in channel order, then the angle inputs in
    channel order (:meth:`stacked_layout`); a rate then evaluates one port per tick instead
    of one per channel (:func:`AddSensorArray` with ``sources`` wires it with a C++
    ``Multiplexer``). The signals are the same.
    """

    def __init__(self, *, channels: Sequence[SensorChannel], compiled: bool | None = None,
                 stacked_input: bool = False):
        super().__init__()
        if not channels:
            raise ConfigError("a SensorArray needs at least one channel")
        names = ([c.name for c in channels] + [c.input_name for c in channels]
                 + [c.angle_input_name for c in channels if c.angle_input_name is not None])
        if len(set(names)) != len(names):
            raise ConfigError(f"channel and input names must be unique, got {names}")
        models = [DeviceModel(c) for c in channels]
        self._models = models
        # (input name, size) of each part of the stacked input, in order.
        self._layout = ([(c.input_name, c.num_inputs) for c in channels]
                        + [(c.angle_input_name, m.m) for c, m in zip(channels, models)
                           if c.angle_input_name is not None])
        if stacked_input:
            port = self.DeclareVectorInputPort("true_signals",
                                               sum(size for _, size in self._layout))
            parts, start = {}, 0
            for name, size in self._layout:
                parts[name] = _StackedInput(port, start, size)
                start += size
            self._inputs = [parts[c.input_name] for c in channels]
            self._angle_inputs = [None if c.angle_input_name is None else
                                  parts[c.angle_input_name] for c in channels]
        else:
            self._inputs = [self.DeclareVectorInputPort(c.input_name, c.num_inputs)
                            for c in channels]
            self._angle_inputs = [None if c.angle_input_name is None else
                                  self.DeclareVectorInputPort(c.angle_input_name, m.m)
                                  for c, m in zip(channels, models)]
        self._y = [self.DeclareDiscreteState(m.m) for m in models]
        for c, y in zip(channels, self._y):
            self.DeclareStateOutputPort(c.name, y)
        by_rate: dict[float, list[int]] = {}
        for i, c in enumerate(channels):
            by_rate.setdefault(float(c.rate_hz), []).append(i)
        self._tasks = []  # the updates of every rate
        # channel index -> (state group, start of the channel's group internal state in it,
        # that group, the channel's elements in the group)
        self._where = {}
        for indices in by_rate.values():
            errors = any(models[i].clocked or models[i].matrix is not None
                         or models[i].harmonic for i in indices)
            if compiled or (compiled is None and errors):
                tasks = [self._compiled_rate(models, indices)]
            else:
                tasks = self._numpy_rate(models, indices)
            self._tasks += tasks
            self.DeclarePeriodicDiscreteUpdateEvent(
                tasks[0].period, 0.0,
                (lambda context, state, t=tasks[0]: t.sample(context, state, False))
                if len(tasks) == 1 else
                (lambda context, state, ts=tuple(tasks): self._sample_all(ts, context, state)))
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)

    def _numpy_rate(self, models: list[DeviceModel], indices: list[int]) -> list:
        """The numpy updates of a rate: one group of the synchronous channels, one task per
        clocked channel."""
        tasks = []
        synchronous = [i for i in indices if not models[i].clocked]
        if synchronous:
            group = _RateGroup([models[i] for i in synchronous])
            group.inputs = [self._inputs[i] for i in synchronous]
            group.outputs = [(self._y[i], s) for i, s in zip(synchronous, group.slices)]
            group.angle_ports = [self._angle_inputs[i] for i in synchronous
                                 if models[i].harmonic]
            group.state = self.DeclareDiscreteState(BasicVector(group.internal0))
            group.stacked = _stacked_reader(group.inputs)
            tasks.append(group)
            for i, s in zip(synchronous, group.slices):
                self._where[i] = (group.state, 0, group, s)
        for i in indices:
            if not models[i].clocked:
                continue
            clocked = _ClockedChannel(models[i])
            clocked.input = self._inputs[i]
            clocked.angle_port = self._angle_inputs[i] if models[i].harmonic else None
            clocked.output = self._y[i]
            clocked.state = self.DeclareDiscreteState(BasicVector(clocked.internal0))
            tasks.append(clocked)
            self._where[i] = (clocked.state, clocked.i_inner.start, clocked.inner,
                              slice(0, models[i].m))
        return tasks

    def _compiled_rate(self, models: list[DeviceModel], indices: list[int]) -> _CompiledRate:
        """The compiled update of a rate (all its channels in one kernel call)."""
        synchronous = [i for i in indices if not models[i].clocked]
        clocked = [i for i in indices if models[i].clocked]
        rate = _CompiledRate([models[i] for i in synchronous + clocked])
        rate.ports = ([self._inputs[i] for i in synchronous]
                      + [self._angle_inputs[i] for i in synchronous
                         if models[i].harmonic and self._angle_inputs[i] is not None])
        for i, c in zip(clocked, rate.clocked):
            rate.ports.append(self._inputs[i])
            if c.cip[kernels.C_ANGLE]:
                rate.ports.append(self._angle_inputs[i])
        rate.state = self.DeclareDiscreteState(BasicVector(rate.internal0))
        rate.stacked = _stacked_reader(rate.ports)
        start = 0
        if rate.group is not None:
            for i, s in zip(synchronous, rate.group.slices):
                rate.outputs.append((self._y[i], s))
                self._where[i] = (rate.state, 0, rate.group, s)
            start = rate.group.slices[-1].stop
        for i, c in zip(clocked, rate.clocked):
            m = models[i].m
            rate.outputs.append((self._y[i], slice(start, start + m)))
            self._where[i] = (rate.state, c.offset + c.i_inner.start, c.inner, slice(0, m))
            start += m
        return rate

    @staticmethod
    def _sample_all(tasks, context: Context, discrete_state) -> None:
        for task in tasks:
            task.sample(context, discrete_state, False)

    def _initialize(self, context: Context, discrete_state) -> None:
        for task in self._tasks:
            task.sample(context, discrete_state, True)

    def stacked_layout(self) -> list[tuple[str, int]]:
        """(input name, size) of each part of the ``true_signals`` port, in order (the
        per-channel input ports' names and sizes without ``stacked_input``)."""
        return list(self._layout)

    def channel_period(self, channel: int = 0) -> float:
        """The sampling period of channel ``channel`` (in construction order)."""
        return self._models[channel].period

    def channel_size(self, channel: int = 0) -> int:
        """The number of outputs of channel ``channel``."""
        return self._models[channel].m

    def _internal(self, context: Context, channel: int) -> tuple[_RateGroup, np.ndarray, slice]:
        """(group, its internal state, the channel's elements) of ``channel``; a clocked
        channel's group is the one that runs on its device samples."""
        state, start, group, s = self._where[channel]
        x = context.get_discrete_state(state).get_value()
        return group, x[start:start + group.internal0.size], s

    def sample_index(self, context: Context, channel: int = 0) -> int:
        """Number of periodic samples channel ``channel`` took so far (its noise counter;
        device samples for a channel with its own clock)."""
        _, x, _ = self._internal(context, channel)
        return int(x[0])

    def bias(self, context: Context, channel: int = 0) -> np.ndarray:
        """The current (random-walk) bias b_n of channel ``channel``."""
        group, x, s = self._internal(context, channel)
        return x[group.i_bias][s].copy()

    def is_clocked(self, channel: int = 0) -> bool:
        """Whether channel ``channel`` has its own device clock or a latency."""
        return self._models[channel].clocked


def AddSensorArray(builder: DiagramBuilder, *, name: str,
                   channels: Sequence[SensorChannel], compiled: bool | None = None,
                   sources: dict | None = None) -> SensorArray:
    """Adds a :class:`SensorArray` named ``name`` and returns it.

    ``sources`` (input name -> output port, for every input of the channels): the array is
    built with ``stacked_input`` and the sources are stacked into it by a ``Multiplexer``
    named ``{name}_inputs`` (compiled, no Python per tick)."""
    if sources is None:
        return builder.AddNamedSystem(name, SensorArray(channels=channels, compiled=compiled))
    array = builder.AddNamedSystem(name, SensorArray(channels=channels, compiled=compiled,
                                                     stacked_input=True))
    layout = array.stacked_layout()
    missing = [key for key, _ in layout if key not in sources]
    if missing:
        raise ConfigError(f"AddSensorArray.sources has no source for the inputs {missing}")
    mux = builder.AddNamedSystem(f"{name}_inputs", Multiplexer([size for _, size in layout]))
    for i, (key, _) in enumerate(layout):
        builder.Connect(sources[key], mux.get_input_port(i))
    builder.Connect(mux.get_output_port(), array.GetInputPort("true_signals"))
    return array
