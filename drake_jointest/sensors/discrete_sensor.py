"""One sampled, noisy, biased, filtered, saturated and quantized sensor channel vector.

Every sensor of the package (encoders, torque, accelerometers, gyroscopes) is this system fed
by the true signal; only the parameters differ. Per sample n (time t_n = n T, T = 1/rate):

    raw_n  = u_n[selector] + b_n + sigma_w * w_n        # white noise, bias
    z_n    = LPF(raw)_n                                  # optional discrete Butterworth
    y_n    = quantize(clip(z_n, -range, +range))         # ADC full scale, resolution
    b_n+1  = b_n + sigma_b * w'_n                        # bias random walk

which is Wang et al. (2013) eq. (7) for the gyroscope (omega = omega_true + beta + eta_w,
beta_dot = eta_beta) and eq. (9) for the accelerometers (a = a_true - g + eta_a), plus the
saturation, anti-alias filter and quantization of real devices.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import scipy.signal
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from drake_jointest.sensors.noise import GaussianStream, stream_id
from drake_jointest.validation import ConfigError, require_nonnegative, require_positive

QUANTIZATION_MODES = ("floor", "round")


def butterworth_state_space(order: int, cutoff_hz: float, rate_hz: float
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(A, B, C, D) of the discrete Butterworth low-pass (bilinear transform, pre-warped), so
    that ``|H(exp(j 2 pi cutoff_hz / rate_hz))| = 1/sqrt(2)`` exactly (-3 dB at the cut-off)."""
    if order not in (1, 2):
        raise ConfigError(f"low-pass order must be 1 or 2, got {order!r}")
    if not 0.0 < cutoff_hz < 0.5 * rate_hz:
        raise ConfigError(f"low-pass cut-off must lie in (0, rate/2 = {0.5 * rate_hz}) Hz, "
                          f"got {cutoff_hz!r}")
    b, a = scipy.signal.butter(order, cutoff_hz, btype="low", fs=rate_hz)
    A, B, C, D = scipy.signal.tf2ss(b, a)
    return A, B.ravel(), C.ravel(), float(D.item())


class DiscreteSensor(LeafSystem):
    """Samples a vector signal at a fixed rate and applies a device model.

    .. pydrake_system::

        name: DiscreteSensor
        input_ports:
        - u
        output_ports:
        - measurement

    ``u`` has ``num_inputs`` entries; ``measurement`` has ``len(selector)`` entries (all inputs
    when ``selector`` is None). The output is discrete state (``DeclareStateOutputPort``): it
    holds y_n from the tick at t_n until the next tick, so a discrete estimator at the same rate
    reads y_(n-1) at t_n consistently, and the sensor can sit in a feedback loop.

    An initialization event pre-samples t = 0 (the filter starts at its steady state for the
    first sample, no noise counter is consumed), so the output is meaningful before the first
    tick.

    Randomness: the standard-normal rows come from a :class:`GaussianStream` fixed by
    ``(seed, stream)``; the sample counter lives in the discrete state, so the random state is
    in the context and the same seed reproduces the signal exactly.
    ``diagram.SetRandomContext`` does not change it; use another ``seed`` for another
    realization.

    Arguments (keyword-only; arrays broadcast to the number of outputs):
        num_inputs: size of ``u``.
        rate_hz: sampling rate.
        selector: indices of ``u`` that are measured (None: all).
        noise_std: per-sample white-noise std (already discretized, see ``noise.py``).
        bias: constant bias, and the initial value of the random-walk bias.
        bias_walk_std: per-sample std of the bias increment (0: constant bias).
        saturation: full-scale range, output clipped to [-saturation, saturation] (inf: off).
        quantum: resolution (0: off); ``quantization`` is "floor" (an incremental encoder's
            count of edges passed, error in [0, quantum)) or "round" (an ADC, error within
            +-quantum/2).
        low_pass_hz, low_pass_order: discrete Butterworth anti-alias filter at the sensor rate
            (0: off).
        seed, stream: select the noise realization (stream names make sensors independent).
    """

    def __init__(self, *, num_inputs: int, rate_hz: float,
                 selector: Sequence[int] | None = None,
                 noise_std: float | Sequence[float] = 0.0,
                 bias: float | Sequence[float] = 0.0,
                 bias_walk_std: float | Sequence[float] = 0.0,
                 saturation: float | Sequence[float] = math.inf,
                 quantum: float | Sequence[float] = 0.0,
                 quantization: str = "round",
                 low_pass_hz: float = 0.0, low_pass_order: int = 2,
                 seed: int = 0, stream: str = "sensor"):
        super().__init__()
        require_positive("rate_hz", rate_hz)
        if num_inputs < 1:
            raise ConfigError(f"num_inputs must be >= 1, got {num_inputs!r}")
        if selector is None:
            selector = range(num_inputs)
        self._selector = np.asarray(list(selector), dtype=int)
        m = self._selector.size
        if m == 0 or self._selector.min() < 0 or self._selector.max() >= num_inputs:
            raise ConfigError(f"selector entries must lie in [0, {num_inputs}), got "
                              f"{self._selector.tolist()}")
        self._select = not np.array_equal(self._selector, np.arange(num_inputs))

        def vec(field, value):
            v = np.asarray(value, dtype=float)
            if v.ndim > 1 or v.size not in (1, m):
                raise ConfigError(f"{field} must be a scalar or have {m} entries, got "
                                  f"{v.tolist()}")
            return np.broadcast_to(v, (m,)).copy()

        self._noise_std = vec("noise_std", noise_std)
        self._walk_std = vec("bias_walk_std", bias_walk_std)
        self._bias0 = vec("bias", bias)
        self._range = vec("saturation", saturation)
        self._quantum = vec("quantum", quantum)
        require_nonnegative("noise_std", self._noise_std)
        require_nonnegative("bias_walk_std", self._walk_std)
        require_positive("saturation", np.where(np.isposinf(self._range), 1.0, self._range))
        require_nonnegative("quantum", self._quantum)
        if not np.all(np.isfinite(self._bias0)):
            raise ConfigError(f"bias must be finite, got {self._bias0.tolist()}")
        if quantization not in QUANTIZATION_MODES:
            raise ConfigError(f"quantization must be one of {QUANTIZATION_MODES}, "
                              f"got {quantization!r}")
        require_nonnegative("low_pass_hz", low_pass_hz)

        self._m = m
        self._period = 1.0 / rate_hz
        # Precomputed switches keep the per-step work to what is configured.
        self._noisy = bool(np.any(self._noise_std > 0))
        self._walk = bool(np.any(self._walk_std > 0))
        self._clip = bool(np.any(np.isfinite(self._range)))
        self._quantize = bool(np.any(self._quantum > 0))
        self._quantum_safe = np.where(self._quantum > 0, self._quantum, 1.0)
        self._all_quantized = bool(np.all(self._quantum > 0))
        self._floor = quantization == "floor"
        self._filter = low_pass_hz > 0.0
        # A bias state to add: a non-zero initial bias or a random walk.
        self._biased = bool(np.any(self._bias0 != 0) or self._walk)
        if self._filter:
            A, B, C, D = butterworth_state_space(low_pass_order, low_pass_hz, rate_hz)
            self._order = A.shape[0]
            I_m = np.eye(m)
            # One matrix for all axes: [x_f(n+1); z_n] = F [x_f(n); raw_n], with the filter
            # state stored row-major as (order, m), hence kron(., I_m).
            self._F = np.block([[np.kron(A, I_m), np.kron(B[:, None], I_m)],
                                [np.kron(C[None, :], I_m), D * I_m]])
            # Steady state for a constant input u: x_ss = (I - A)^-1 B u.
            self._x_ss = np.linalg.solve(np.eye(self._order) - A, B)
        else:
            self._order = 0
        width = (m if self._noisy else 0) + (m if self._walk else 0)
        self._stream = (GaussianStream(seed=seed, stream=stream_id(stream), width=width)
                        if width else None)

        # Internal state: [n, b (m), filter state (order x m, row-major)].
        self._i_bias = slice(1, 1 + m)
        self._i_filter = slice(1 + m, 1 + m + self._order * m)
        internal0 = np.concatenate([[0.0], self._bias0, np.zeros(self._order * m)])

        self._u = self.DeclareVectorInputPort("u", num_inputs)
        self._y_group = self.DeclareDiscreteState(m)
        self._x_group = self.DeclareDiscreteState(BasicVector(internal0))
        self.DeclareStateOutputPort("measurement", self._y_group)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)

    @property
    def period(self) -> float:
        return self._period

    @property
    def num_outputs(self) -> int:
        return self._m

    def _sample(self, context, discrete_state, initializing: bool) -> None:
        # Per-step cost matters (one call per sensor per tick): only the configured stages
        # run, and the internal state is written in place (counter, bias, filter).
        u = self._u.Eval(context)
        if self._select:
            u = u[self._selector]
        x_next = discrete_state.get_mutable_vector(self._x_group).get_mutable_value()
        n = int(x_next[0])
        raw = u + x_next[self._i_bias] if self._biased else u
        if self._stream is not None:
            w = self._stream.row(n)
            if self._noisy:
                raw = raw + self._noise_std * w[:self._m]  # eq. (7)/(9): + eta_w, + eta_a
            if self._walk and not initializing:
                # beta_dot = eta_beta
                x_next[self._i_bias] = x_next[self._i_bias] + self._walk_std * w[-self._m:]
        if not initializing:
            x_next[0] = n + 1.0
        if self._filter:
            n_f = self._order * self._m
            xf = np.kron(self._x_ss, raw) if initializing else x_next[self._i_filter]
            xz = self._F @ np.concatenate([xf, raw])
            x_next[self._i_filter] = xz[:n_f]
            z = xz[n_f:]
        else:
            z = raw
        if self._clip:
            z = np.clip(z, -self._range, self._range)
        if self._quantize:
            steps = z / self._quantum_safe
            steps = (np.floor(steps) if self._floor else np.round(steps)) * self._quantum_safe
            z = steps if self._all_quantized else np.where(self._quantum > 0, steps, z)
        discrete_state.set_value(self._y_group, z)

    def _update(self, context, discrete_state) -> None:
        self._sample(context, discrete_state, initializing=False)

    def _initialize(self, context, discrete_state) -> None:
        self._sample(context, discrete_state, initializing=True)

    def sample_index(self, context) -> int:
        """Number of periodic samples taken so far (the noise counter n)."""
        return int(context.get_discrete_state(self._x_group).get_value()[0])

    def bias(self, context) -> np.ndarray:
        """The current (random-walk) bias b_n."""
        return context.get_discrete_state(self._x_group).get_value()[self._i_bias].copy()


def AddDiscreteSensor(builder: DiagramBuilder, *, name: str, **kwargs) -> DiscreteSensor:
    """Adds a :class:`DiscreteSensor` named ``name`` (kwargs as its constructor) and returns
    it."""
    sensor = builder.AddNamedSystem(name, DiscreteSensor(**kwargs))
    return sensor


def sampled_values(log) -> tuple[np.ndarray, np.ndarray]:
    """(t_n, y_n) from a ``VectorLog`` of a sensor output logged with ``publish_period`` equal
    to the sensor period (``LogVectorOutput(port, builder, publish_period=sensor.period)``).

    A publish at t_k runs before the discrete update of the same tick, so the log holds at
    t_k the sample taken at t_(k-1) (and the initialization sample at t_0). This drops the
    initialization entry and returns y_n with the time t_n at which it was sampled.
    """
    t = log.sample_times()
    return t[:-1], log.data()[:, 1:]
