"""The device model of one sampled sensor channel vector, validated and precomputed.

Per device sample n (time tau_n; on the channel's grid t_n = n T unless the device has its own
clock, see below):

    theta_n = angle input (the channel's own true input, or its ``angle`` port)
    raw_n  = K u_n[selector]                             # scale / cross-axis (input_matrix)
           + sum_h S_h sin(h theta_n) + C_h cos(h theta_n)   # harmonics (ripple, eccentricity)
           + b_n + sigma_w * w_n                         # bias, white noise
    z_n    = LPF(raw)_n            # device front end (bandwidth), then the anti-alias filter
    y_n    = quantize(clip(z_n, -range, +range))         # ADC full scale, resolution
    b_n+1  = b_n + sigma_b * w'_n                        # bias random walk

which is Wang et al. (2013) eq. (7) for the gyroscope (omega = omega_true + beta + eta_w,
beta_dot = eta_beta) and eq. (9) for the accelerometers (a = a_true - g + eta_a), plus the
sensitivity errors, saturation, filters and quantization of real devices. Every stage that a
channel does not configure is skipped, so a channel without the error stages computes exactly
the operations it computed before they existed.

Own clock (``device_rate_hz`` > 0 or ``latency_s`` > 0): the device samples at
tau_j = phase + j / device_rate_hz, reading the true signal linearly interpolated between the
two grid ticks around tau_j (the plant is discrete; the physical signal is continuous), and a
sample becomes readable ``latency_s`` after it was taken. At grid tick t_k the channel outputs
the latest sample that is readable, j*(k) = floor((t_k - latency - phase) device_rate): the
rule of a controller that reads the device's output register at its own tick.

:class:`SensorChannel` holds the parameters; :class:`DeviceModel` the arrays a
:class:`~drake_jointest.sensors.sensor_array.SensorArray` applies at every tick (several
channels at once).
"""

from __future__ import annotations

import dataclasses as dc
import math
from typing import Optional, Sequence

import numpy as np

from drake_jointest.sensors.butterworth import butter_lowpass_ba
from drake_jointest.sensors.noise import GaussianStream, stream_id
from drake_jointest.validation import (
    ConfigError,
    require_finite,
    require_nonnegative,
    require_positive,
)

QUANTIZATION_MODES = ("floor", "round")


def butterworth_state_space(order: int, cutoff_hz: float, rate_hz: float
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(A, B, C, D) of the discrete Butterworth low-pass (bilinear transform, pre-warped), so
    that ``|H(exp(j 2 pi cutoff_hz / rate_hz))| = 1/sqrt(2)`` exactly (-3 dB at the cut-off);
    the controllable canonical form of ``scipy.signal.tf2ss``."""
    if order not in (1, 2):
        raise ConfigError(f"low-pass order must be 1 or 2, got {order!r}")
    if not 0.0 < cutoff_hz < 0.5 * rate_hz:
        raise ConfigError(f"low-pass cut-off must lie in (0, rate/2 = {0.5 * rate_hz}) Hz, "
                          f"got {cutoff_hz!r}")
    b, a = butter_lowpass_ba(order, cutoff_hz, rate_hz)
    b, a = b / a[0], a / a[0]  # a[0] is 1: tf2ss's normalization, a no-op
    A = np.vstack([-a[1:][None, :], np.eye(order - 1, order)])
    B = np.eye(order, 1)
    C = b[1:] - b[0] * a[1:]
    return A, B.ravel(), C, float(b[0])


def series_state_space(first: tuple, second: tuple
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(A, B, C, D) of the scalar filter ``first`` followed by ``second`` (state [x1; x2])."""
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    k1, k2 = A1.shape[0], A2.shape[0]
    A = np.block([[A1, np.zeros((k1, k2))], [np.outer(B2, C1), A2]])
    B = np.concatenate([B1, B2 * D1])
    C = np.concatenate([D2 * C1, C2])
    return A, B, C, float(D2 * D1)


@dc.dataclass(frozen=True)
class SensorChannel:
    """One measured vector: its ports and device parameters (arrays broadcast to the number of
    outputs).

    Fields:
        name: the output port (``measurement`` of a DiscreteSensor, a bus name in a bus).
        input_name: the input port carrying the true signal (``num_inputs`` entries).
        rate_hz: sampling rate.
        selector: indices of the input that are measured (None: all).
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
        input_matrix: m x m sensitivity matrix K applied to the selected input (None: the
            identity; e.g. I + scale and cross-axis errors).
        harmonic_orders: orders h of the angle-periodic terms (cycles per revolution of the
            angle theta); ``harmonic_amplitude`` and ``harmonic_phase`` (m x H) give
            a sin(h theta + phase) for each element (e.g. torque ripple per motor revolution,
            encoder eccentricity with h = 1).
        angle_input_name: input port of the angles theta (m entries); None: theta is the
            channel's own selected input (an encoder's eccentricity).
        front_end_hz, front_end_order: the device's own bandwidth, a discrete Butterworth at
            the device rate before the anti-alias filter (0: off).
        device_rate_hz: the device's own sample clock (0: the channel samples on its grid at
            ``rate_hz``); ``device_phase_s`` is the time of its sample 0.
        latency_s: time from a device sample to the moment it can be read.
    """

    name: str
    input_name: str
    num_inputs: int
    rate_hz: float
    selector: Optional[Sequence[int]] = None
    noise_std: float | Sequence[float] = 0.0
    bias: float | Sequence[float] = 0.0
    bias_walk_std: float | Sequence[float] = 0.0
    saturation: float | Sequence[float] = math.inf
    quantum: float | Sequence[float] = 0.0
    quantization: str = "round"
    low_pass_hz: float = 0.0
    low_pass_order: int = 2
    seed: int = 0
    stream: str = "sensor"
    input_matrix: Optional[Sequence[Sequence[float]]] = None
    harmonic_orders: Sequence[float] = ()
    harmonic_amplitude: Optional[Sequence[Sequence[float]]] = None
    harmonic_phase: Optional[Sequence[Sequence[float]]] = None
    angle_input_name: Optional[str] = None
    front_end_hz: float = 0.0
    front_end_order: int = 2
    device_rate_hz: float = 0.0
    device_phase_s: float = 0.0
    latency_s: float = 0.0


class DeviceModel:
    """The validated arrays of a :class:`SensorChannel` (raises ConfigError naming the
    argument). Switches (``noisy``, ``walk``, ``biased``, ``clip``, ``quantize``, ``order``,
    ``matrix`` (None: identity), ``harmonic``, ``clocked``) say which stages the channel has;
    ``stream`` gives its standard-normal rows (noise in the first ``m`` columns, bias
    increments in the last ``m``), None without randomness. Filters, noise and walk act per
    device sample (``device_rate``: the own clock, else ``rate_hz``)."""

    def __init__(self, channel: SensorChannel):
        c = channel
        require_positive("rate_hz", c.rate_hz)
        if c.num_inputs < 1:
            raise ConfigError(f"num_inputs must be >= 1, got {c.num_inputs!r}")
        selector = range(c.num_inputs) if c.selector is None else c.selector
        self.selector = np.asarray(list(selector), dtype=int)
        m = self.selector.size
        if m == 0 or self.selector.min() < 0 or self.selector.max() >= c.num_inputs:
            raise ConfigError(f"selector entries must lie in [0, {c.num_inputs}), got "
                              f"{self.selector.tolist()}")
        self.selects = not np.array_equal(self.selector, np.arange(c.num_inputs))

        def vec(field, value):
            v = np.asarray(value, dtype=float)
            if v.ndim > 1 or v.size not in (1, m):
                raise ConfigError(f"{field} must be a scalar or have {m} entries, got "
                                  f"{v.tolist()}")
            return np.broadcast_to(v, (m,)).copy()

        self.noise_std = vec("noise_std", c.noise_std)
        self.walk_std = vec("bias_walk_std", c.bias_walk_std)
        self.bias0 = vec("bias", c.bias)
        self.range = vec("saturation", c.saturation)
        self.quantum = vec("quantum", c.quantum)
        require_nonnegative("noise_std", self.noise_std)
        require_nonnegative("bias_walk_std", self.walk_std)
        require_positive("saturation", np.where(np.isposinf(self.range), 1.0, self.range))
        require_nonnegative("quantum", self.quantum)
        if not np.all(np.isfinite(self.bias0)):
            raise ConfigError(f"bias must be finite, got {self.bias0.tolist()}")
        if c.quantization not in QUANTIZATION_MODES:
            raise ConfigError(f"quantization must be one of {QUANTIZATION_MODES}, "
                              f"got {c.quantization!r}")
        require_nonnegative("low_pass_hz", c.low_pass_hz)
        require_nonnegative("front_end_hz", c.front_end_hz)
        require_nonnegative("device_rate_hz", c.device_rate_hz)
        require_nonnegative("latency_s", c.latency_s)
        require_finite("device_phase_s", c.device_phase_s)

        self.m = m
        self.num_inputs = c.num_inputs
        self.period = 1.0 / c.rate_hz
        # The device's own clock: its samples are taken off the grid and read with a delay.
        self.clocked = c.device_rate_hz > 0.0 or c.latency_s > 0.0
        self.device_rate = c.device_rate_hz if c.device_rate_hz > 0.0 else c.rate_hz
        self.device_phase = float(c.device_phase_s)
        self.latency = float(c.latency_s)
        self.matrix = None
        if c.input_matrix is not None:
            K = np.asarray(c.input_matrix, dtype=float)
            if K.shape != (m, m) or not np.all(np.isfinite(K)):
                raise ConfigError(f"input_matrix must be a finite {m} x {m} matrix, got "
                                  f"{K.tolist()}")
            if not np.array_equal(K, np.eye(m)):
                self.matrix = K
        self._init_harmonics(c, m)
        self.noisy = bool(np.any(self.noise_std > 0))
        self.walk = bool(np.any(self.walk_std > 0))
        self.clip = bool(np.any(np.isfinite(self.range)))
        self.quantize = bool(np.any(self.quantum > 0))
        self.floor = c.quantization == "floor"
        # A bias state to add: a non-zero initial bias or a random walk.
        self.biased = bool(np.any(self.bias0 != 0) or self.walk)
        stages = []
        if c.front_end_hz > 0.0:
            stages.append(butterworth_state_space(c.front_end_order, c.front_end_hz,
                                                  self.device_rate))
        if c.low_pass_hz > 0.0:
            stages.append(butterworth_state_space(c.low_pass_order, c.low_pass_hz,
                                                  self.device_rate))
        if stages:
            A, B, C, D = stages[0] if len(stages) == 1 else series_state_space(*stages)
            self.order = A.shape[0]
            I_m = np.eye(m)
            # One matrix for all axes: [x_f(n+1); z_n] = F [x_f(n); raw_n], with the filter
            # state stored row-major as (order, m), hence kron(., I_m).
            self.F = np.block([[np.kron(A, I_m), np.kron(B[:, None], I_m)],
                               [np.kron(C[None, :], I_m), D * I_m]])
            # Steady state for a constant input u: x_ss = (I - A)^-1 B u.
            self.x_ss = np.linalg.solve(np.eye(self.order) - A, B)
        else:
            self.order = 0
        width = (m if self.noisy else 0) + (m if self.walk else 0)
        self.stream = (GaussianStream(seed=c.seed, stream=stream_id(c.stream), width=width)
                       if width else None)

    def _init_harmonics(self, c: SensorChannel, m: int) -> None:
        """``harmonic``: whether the channel has angle-periodic terms; S, C (m x H) are the
        sin and cos coefficients, a sin(h theta + phi) = a cos(phi) sin(h theta)
        + a sin(phi) cos(h theta), so a step costs two trigonometric calls."""
        orders = np.asarray(list(c.harmonic_orders), dtype=float)
        H = orders.size
        self.harmonic = False
        self.angle_input = c.angle_input_name
        if H == 0:
            return
        if not np.all(np.isfinite(orders)):
            raise ConfigError(f"harmonic_orders must be finite, got {orders.tolist()}")

        def table(field, value):
            v = np.zeros((m, H)) if value is None else np.asarray(value, dtype=float)
            if v.shape != (m, H) or not np.all(np.isfinite(v)):
                raise ConfigError(f"{field} must be a finite {m} x {H} table (element x "
                                  f"harmonic), got {np.asarray(value).tolist()}")
            return v

        a = table("harmonic_amplitude", c.harmonic_amplitude)
        phi = table("harmonic_phase", c.harmonic_phase)
        if not np.any(a != 0.0):
            return
        self.harmonic = True
        self.orders = orders
        self.harmonic_sin = a * np.cos(phi)
        self.harmonic_cos = a * np.sin(phi)
