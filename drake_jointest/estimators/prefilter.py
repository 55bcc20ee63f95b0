"""Signal conditioning of §V-B (Chen & Tomizuka 2014): Butterworth low-pass filters.

KKF-Offline applies a 30 Hz *zero-phase* low-pass (forward-backward, :func:`zero_phase_lowpass`)
to the accelerometer signal and the rough estimate; KKF-Online a 100 Hz *causal* one
(:class:`DiscreteLowPassFilter`, a discrete-state Drake system; where the fused estimator
applies it, ``online_prefilter.mode``, is in :mod:`drake_jointest.estimators.load_side` and
docs/online_filter.md). Both use the same digital
Butterworth design (``scipy.signal.butter``'s, bilinear transform with pre-warping, so the
gain is exactly -3 dB at the cut-off), computed by :mod:`drake_jointest.sensors.butterworth`
(SciPy's arithmetic, without importing scipy.signal).
"""

import math

import numpy as np
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from drake_jointest.jit import kernel
from drake_jointest.sensors import butterworth
from drake_jointest.validation import ConfigError, DataError


def butterworth_sos(*, cutoff_hz: float, sample_rate_hz: float, order: int = 2) -> np.ndarray:
    """Digital Butterworth low-pass as second-order sections (n_sections, 6)."""
    if not (isinstance(order, (int, np.integer)) and 1 <= order <= 12):
        raise ConfigError(f"low-pass order must be an integer in [1, 12], got {order!r}")
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ConfigError(f"sample_rate_hz must be positive and finite, got {sample_rate_hz!r}")
    nyquist = 0.5 * sample_rate_hz
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < nyquist):
        raise ConfigError(f"cutoff_hz must be in (0, {nyquist:g}) (below the Nyquist frequency "
                          f"of {sample_rate_hz:g} Hz sampling), got {cutoff_hz!r}")
    return butterworth.butter_lowpass_sos(int(order), cutoff_hz, sample_rate_hz)


def zero_phase_lowpass(x, *, cutoff_hz: float, sample_rate_hz: float, order: int = 2
                       ) -> np.ndarray:
    """Forward-backward Butterworth low-pass along axis 0 (zero phase, gain |H|²).

    ``x`` (T,) or (T, m) finite samples. Raises DataError for non-finite samples or a signal
    too short for the edge padding of ``scipy.signal.sosfiltfilt`` (:func:`butterworth.sosfiltfilt`).
    """
    sos = butterworth_sos(cutoff_hz=cutoff_hz, sample_rate_hz=sample_rate_hz, order=order)
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        raise DataError("zero_phase_lowpass needs an array of samples, got a scalar")
    bad = np.argwhere(~np.isfinite(x))
    if bad.size:
        raise DataError(f"zero_phase_lowpass: non-finite sample at index {tuple(bad[0])}; "
                        f"mask or interpolate it first")
    padlen = butterworth.padding_length(sos)
    if x.shape[0] <= padlen:
        raise DataError(f"zero_phase_lowpass: need more than {padlen} samples for order "
                        f"{order}, got {x.shape[0]}")
    return butterworth.sosfiltfilt(sos, x)


@kernel
def _sos_step(sos, z, x, y):
    """One sample of cascaded direct-form-II-transposed sections for every channel, in place.

    z is (n_sections * 2 * width,) laid out [section][z1 | z2][channel]; a non-finite input
    sample leaves that channel's state and output unchanged.
    """
    width = x.shape[0]
    ns = sos.shape[0]
    for c in range(width):
        v = x[c]
        if not math.isfinite(v):
            continue
        for s in range(ns):
            b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
            i1 = (2 * s) * width + c
            i2 = (2 * s + 1) * width + c
            out = b0 * v + z[i1]
            z[i1] = b1 * v - a1 * out + z[i2]
            z[i2] = b2 * v - a2 * out
            v = out
        y[c] = v


class DiscreteLowPassFilter(LeafSystem):
    """Causal Butterworth low-pass (cascaded SOS, direct form II transposed) with discrete
    state and a periodic update at ``1 / sample_rate_hz``; any vector width.

    .. pydrake_system::

        name: DiscreteLowPassFilter
        input_ports:
        - u
        output_ports:
        - y

    ``y`` (state) holds the filtered value of the sample read at the latest tick, so sample k
    of ``y`` equals ``scipy.signal.sosfilt`` of the input samples 0..k (with the steady-state
    initial conditions below). Initial state: with ``initial_value`` given, the filter starts
    in steady state at that value; otherwise it is set to steady state at the first sample at
    the first tick. Either way a static start has no transient. A non-finite input sample
    holds that channel (state and output unchanged).
    """

    def __init__(self, *, width: int, cutoff_hz: float, sample_rate_hz: float, order: int = 2,
                 initial_value: np.ndarray | float | None = None):
        super().__init__()
        if not (isinstance(width, (int, np.integer)) and width >= 1):
            raise ConfigError(f"width must be a positive integer, got {width!r}")
        self._sos = np.ascontiguousarray(butterworth_sos(
            cutoff_hz=cutoff_hz, sample_rate_hz=sample_rate_hz, order=order))
        self._zi = np.ascontiguousarray(butterworth.sosfilt_zi(self._sos))  # (n_sections, 2): unit step
        self._width = int(width)
        if initial_value is None:
            y0 = np.zeros(width)
            self._start_at_first_sample = True
        else:
            value = np.asarray(initial_value, dtype=float)
            if value.size not in (1, width):
                raise ConfigError(f"initial_value must have 1 or {width} entries (the filter's "
                                  f"width), got {value.size}")
            y0 = np.broadcast_to(value.reshape(-1) if value.size > 1 else value,
                                 (width,)).copy()
            if not np.all(np.isfinite(y0)):
                raise ConfigError(f"initial_value must be finite, got {y0.tolist()}")
            self._start_at_first_sample = False
        self.DeclareVectorInputPort("u", width)
        self._z = self.DeclareDiscreteState(self._steady_state(y0))
        self._y = self.DeclareDiscreteState(BasicVector(y0))
        self._started = self.DeclareDiscreteState(
            np.array([0.0 if self._start_at_first_sample else 1.0]))
        self.DeclareStateOutputPort("y", self._y)
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=1.0 / sample_rate_hz,
                                                offset_sec=0.0, update=self._update)

    @property
    def sos(self) -> np.ndarray:
        """The second-order sections (n_sections, 6), as ``scipy.signal.sosfilt`` takes them."""
        return self._sos.copy()

    def _steady_state(self, value):
        return (self._zi[:, :, None] * np.asarray(value)[None, None, :]).ravel()

    @property
    def zi(self) -> np.ndarray:
        """Steady-state section states for a unit input (n_sections, 2), C-contiguous."""
        return self._zi.copy()

    def _update(self, context, discrete_state):
        lowpass_step(self._sos, self._zi, discrete_state.get_mutable_value(self._z),
                     discrete_state.get_mutable_value(self._y),
                     discrete_state.get_mutable_value(self._started),
                     self.get_input_port().Eval(context))


@kernel
def lowpass_step(sos, zi, z, y, started, x):
    """One tick of :class:`DiscreteLowPassFilter` in place on its state (``z``, ``y``,
    ``started`` (1)): on the first tick (started 0) the sections start in steady state at the
    sample (0 for a non-finite channel), then :func:`_sos_step`."""
    if started[0] == 0.0:
        width = x.shape[0]
        for s in range(sos.shape[0]):
            for k in range(2):
                for c in range(width):
                    v = x[c] if math.isfinite(x[c]) else 0.0
                    z[(2 * s + k) * width + c] = zi[s, k] * v
        started[0] = 1.0
    _sos_step(sos, z, x, y)


def AddDiscreteLowPassFilter(builder: DiagramBuilder, *, width: int, cutoff_hz: float,
                             sample_rate_hz: float, order: int = 2,
                             initial_value: np.ndarray | float | None = None,
                             name: str = "lowpass") -> DiscreteLowPassFilter:
    """Adds a :class:`DiscreteLowPassFilter` named ``name`` to ``builder``; returns it."""
    system = builder.AddSystem(DiscreteLowPassFilter(
        width=width, cutoff_hz=cutoff_hz, sample_rate_hz=sample_rate_hz, order=order,
        initial_value=initial_value))
    system.set_name(name)
    return system
