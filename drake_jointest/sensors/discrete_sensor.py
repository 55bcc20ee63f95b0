"""One sampled, noisy, biased, filtered, saturated and quantized sensor channel vector.

Every sensor of the package (encoders, torque, accelerometers, gyroscopes) is this device
model (:mod:`drake_jointest.sensors.device`) fed by the true signal; only the parameters
differ. :class:`DiscreteSensor` is a :class:`~drake_jointest.sensors.sensor_array.SensorArray`
of one channel with the ports ``u`` and ``measurement``; the simulated bus puts all its
channels into one array instead (:func:`drake_jointest.sensors.bus.AddSensors`).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from pydrake.systems.framework import DiagramBuilder

from drake_jointest.sensors.device import (
    QUANTIZATION_MODES,
    SensorChannel,
    butterworth_state_space,
)
from drake_jointest.sensors.sensor_array import SensorArray

__all__ = ["QUANTIZATION_MODES", "butterworth_state_space", "DiscreteSensor",
           "AddDiscreteSensor", "sampled_values"]


class DiscreteSensor(SensorArray):
    """Samples a vector signal at a fixed rate and applies a device model.

    .. pydrake_system::

        name: DiscreteSensor
        input_ports:
        - u
        - <angle_input_name> (optional)
        output_ports:
        - measurement

    ``u`` has ``num_inputs`` entries; ``measurement`` has ``len(selector)`` entries (all inputs
    when ``selector`` is None). With ``angle_input_name`` set the system has that second input
    port (the angles of the harmonic terms, one per output). The output is discrete state: it
    holds y_n from the tick at t_n until the next tick, and an initialization event
    pre-samples t = 0 (see
    :class:`~drake_jointest.sensors.sensor_array.SensorArray`, also for the randomness: the
    rows come from the stream fixed by ``(seed, stream)``, the counter is context state).

    Arguments (keyword-only): the fields of
    :class:`~drake_jointest.sensors.device.SensorChannel` other than the port names.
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
                 seed: int = 0, stream: str = "sensor",
                 input_matrix: Sequence[Sequence[float]] | None = None,
                 harmonic_orders: Sequence[float] = (),
                 harmonic_amplitude: Sequence[Sequence[float]] | None = None,
                 harmonic_phase: Sequence[Sequence[float]] | None = None,
                 angle_input_name: str | None = None,
                 front_end_hz: float = 0.0, front_end_order: int = 2,
                 device_rate_hz: float = 0.0, device_phase_s: float = 0.0,
                 latency_s: float = 0.0):
        super().__init__(channels=[SensorChannel(
            name="measurement", input_name="u", num_inputs=num_inputs, rate_hz=rate_hz,
            selector=selector, noise_std=noise_std, bias=bias, bias_walk_std=bias_walk_std,
            saturation=saturation, quantum=quantum, quantization=quantization,
            low_pass_hz=low_pass_hz, low_pass_order=low_pass_order, seed=seed,
            stream=stream, input_matrix=input_matrix, harmonic_orders=harmonic_orders,
            harmonic_amplitude=harmonic_amplitude, harmonic_phase=harmonic_phase,
            angle_input_name=angle_input_name, front_end_hz=front_end_hz,
            front_end_order=front_end_order, device_rate_hz=device_rate_hz,
            device_phase_s=device_phase_s, latency_s=latency_s)])

    @property
    def period(self) -> float:
        return self.channel_period(0)

    @property
    def num_outputs(self) -> int:
        return self.channel_size(0)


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
