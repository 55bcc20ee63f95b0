"""Sampled sensor models: motor encoders, motor torque, end-effector accelerometer, link IMUs.

Every sensor is a device model (:class:`SensorChannel`: periodic sample at its own rate, output =
discrete state) fed by the true signal: the motor angle or torque port, or Drake's
``Accelerometer`` / ``Gyroscope`` wired to the plant. A :class:`DiscreteSensor` is one such
channel; :func:`AddSensors` builds the bus with the port names of docs/conventions.md as one
:class:`SensorArray` (all channels, one vectorized update per rate).

True sensors: ``SensorsConfig`` describes the nominal (data-sheet) sensors and
``SensorsConfig.errors`` (:class:`SensorErrors`, drawn by :func:`draw_sensor_errors`) how the
installed ones differ; :func:`truth_record` gives the true values (docs/error_models_sensors.md).

Randomness: counter-based and seeded from the config (``sensors.noise``). The noise row of
sample n is a pure function of (seed, sensor name, n) and n is discrete state, so the random
state lives in the Drake context; the same seed reproduces every signal exactly (also across
processes), a different seed gives an independent realization. ``diagram.SetRandomContext``
does not reseed the sensors (pydrake cannot fix a ``RandomSource`` seed at construction, which
is why ``RandomSource`` is not used).
"""

from drake_jointest.sensors.bus import (
                                        BUS_PORTS,
                                        AddEeAccelerometer,
                                        AddEncoders,
                                        AddLinkImus,
                                        AddSensors,
                                        AddTorqueSensor,
                                        SensorBus,
)
from drake_jointest.sensors.config import (
                                        G0,
                                        AccelerometerConfig,
                                        EncoderConfig,
                                        ImuConfig,
                                        LinkImusConfig,
                                        SensorsConfig,
                                        TorqueSensorConfig,
)
from drake_jointest.sensors.device import DeviceModel, SensorChannel
from drake_jointest.sensors.discrete_sensor import (
                                        AddDiscreteSensor,
                                        DiscreteSensor,
                                        butterworth_state_space,
                                        sampled_values,
)
from drake_jointest.sensors.errors import (
                                        AccelerometerErrors,
                                        EncoderErrors,
                                        SensorErrorDistribution,
                                        SensorErrors,
                                        TorqueSignalErrors,
                                        draw_sensor_errors,
                                        true_accel_mount,
                                        true_accel_pose,
                                        truth_record,
)
from drake_jointest.sensors.mounting import (
                                        AddTrueAccelerometer,
                                        AddTrueGyroscope,
                                        ResolveMounting,
                                        angular_velocity_S,
                                        gravity_W,
                                        specific_force_S,
)
from drake_jointest.sensors.noise import (
                                        GaussianStream,
                                        random_walk_step_std,
                                        white_noise_std,
)
from drake_jointest.sensors.sensor_array import AddSensorArray, SensorArray

__all__ = [
    "BUS_PORTS", "AddEeAccelerometer", "AddEncoders", "AddLinkImus", "AddSensors",
    "AddTorqueSensor", "SensorBus", "G0", "AccelerometerConfig", "EncoderConfig", "ImuConfig",
    "LinkImusConfig", "SensorsConfig", "TorqueSensorConfig", "AddDiscreteSensor",
    "DiscreteSensor", "butterworth_state_space", "sampled_values", "AddTrueAccelerometer",
    "AddTrueGyroscope", "ResolveMounting", "angular_velocity_S", "gravity_W",
    "specific_force_S", "GaussianStream", "random_walk_step_std", "white_noise_std",
    "DeviceModel", "SensorChannel", "AddSensorArray", "SensorArray", "AccelerometerErrors",
    "EncoderErrors", "SensorErrorDistribution", "SensorErrors", "TorqueSignalErrors",
    "draw_sensor_errors", "true_accel_mount", "true_accel_pose", "truth_record",
]
