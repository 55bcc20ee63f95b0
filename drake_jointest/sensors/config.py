"""Sensor configuration dataclasses (loaded with ``drake_jointest.config.load_config``).

No ``from __future__ import annotations`` here: ``yaml_load_typed`` needs real annotations.

Units are SI (rad, m/s^2, N m, s). Noise densities are per sqrt(Hz) and become per-sample
standard deviations ``density * sqrt(rate_hz)`` (``drake_jointest.sensors.noise``). Default
values and their sources:

- Encoders: FANUC alpha-i pulsecoder, 1,000,000 counts per motor revolution, read at 1 kHz.
- End-effector accelerometer: Analog Devices ADIS16400 (Chen & Tomizuka 2014, Sec. V):
  +-18 g range, ~0.5 mg/sqrt(Hz) noise density, sampled at 1 kHz.
- Link IMUs (Wang et al. 2013, Sec. 4, Sparkfun 9-DOF stick, 75 Hz): ITG-3200 gyroscope, rate
  noise density 0.03 deg/s/sqrt(Hz) used as the angle random walk sigma_w, +-2000 deg/s range,
  14.375 LSB/(deg/s); the datasheet gives no rate random walk, so sigma_beta = 0.003
  deg/s/sqrt(s) (consumer-MEMS Allan bias-instability class) and an initial bias of 0.5 deg/s
  (residual after a static calibration; the uncalibrated zero-rate output is up to +-40 deg/s).
  ADXL345 accelerometer in full resolution: 3.9 mg/LSB, +-16 g; datasheet noise 0.75 LSB rms
  (x, y) and 1.1 LSB rms (z) at 100 Hz output rate, i.e. 2.9 mg and 4.3 mg rms, which under
  the ``density * sqrt(rate)`` convention is 0.29 and 0.43 mg/sqrt(Hz).
"""

import dataclasses as dc
import math

from drake_jointest.sensors.errors import SensorErrors
from drake_jointest.validation import (
    ConfigError,
    require_finite,
    require_nonnegative,
    require_positive,
)

#: Standard gravity (m/s^2), for datasheet values given in g.
G0 = 9.80665


def _require_length3(field: str, value: list[float]) -> None:
    if len(value) != 3:
        raise ConfigError(f"{field} must have 3 entries, got {len(value)}: {value!r}")
    require_finite(field, value)


def _require_anti_alias(prefix: str, cutoff_hz: float, order: int, rate_hz: float) -> None:
    require_nonnegative(f"{prefix}anti_alias_hz", cutoff_hz)
    if cutoff_hz > 0.0 and cutoff_hz >= 0.5 * rate_hz:
        raise ConfigError(f"{prefix}anti_alias_hz must be below the Nyquist frequency "
                          f"{0.5 * rate_hz} Hz (rate_hz/2), got {cutoff_hz!r}")
    if order not in (1, 2):
        raise ConfigError(f"{prefix}anti_alias_order must be 1 or 2, got {order!r}")


def _dot(prefix: str) -> str:
    return f"{prefix}." if prefix else ""


@dc.dataclass
class EncoderConfig:
    """Motor encoders: the motor angle q_m quantized by truncation to counts (floor)."""

    counts_per_revolution: int = 1_000_000
    rate_hz: float = 1000.0

    def validate(self, prefix: str = "encoder") -> None:
        p = _dot(prefix)
        if not (isinstance(self.counts_per_revolution, int) and self.counts_per_revolution > 0):
            raise ConfigError(f"{p}counts_per_revolution must be a positive integer, got "
                              f"{self.counts_per_revolution!r}")
        require_positive(f"{p}rate_hz", self.rate_hz)


@dc.dataclass
class TorqueSensorConfig:
    """Motor torque: the commanded tau_m, plus optional current-measurement noise (N m)."""

    noise_std: float = 0.0
    rate_hz: float = 1000.0

    def validate(self, prefix: str = "torque") -> None:
        p = _dot(prefix)
        require_nonnegative(f"{p}noise_std", self.noise_std)
        require_positive(f"{p}rate_hz", self.rate_hz)


@dc.dataclass
class AccelerometerConfig:
    """End-effector 3-axis accelerometer (specific force in the sensor frame S).

    The sensor frame S is posed at ``xyz`` / ``rpy`` (m, rad; Drake's RollPitchYaw) in the
    body or frame named ``body``. ``anti_alias_hz`` = 0 turns the discrete Butterworth
    low-pass (order ``anti_alias_order``) off.
    """

    enabled: bool = True
    body: str = "link_6"
    xyz: list[float] = dc.field(default_factory=lambda: [0.1, 0.0, 0.05])
    rpy: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    noise_density: float = 0.5e-3 * G0
    bias: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    range: float = 18.0 * G0
    anti_alias_hz: float = 0.0
    anti_alias_order: int = 2
    rate_hz: float = 1000.0

    def validate(self, prefix: str = "ee_accel") -> None:
        p = _dot(prefix)
        _require_length3(f"{p}xyz", self.xyz)
        _require_length3(f"{p}rpy", self.rpy)
        _require_length3(f"{p}bias", self.bias)
        require_nonnegative(f"{p}noise_density", self.noise_density)
        require_positive(f"{p}range", self.range)
        require_positive(f"{p}rate_hz", self.rate_hz)
        _require_anti_alias(p, self.anti_alias_hz, self.anti_alias_order, self.rate_hz)
        if not self.body:
            raise ConfigError(f"{p}body must name a body or frame, got {self.body!r}")


@dc.dataclass
class ImuConfig:
    """One link IMU (Wang et al. 2013, Sec. 2.2): a uniaxial gyro along the sensor z axis
    (mount it with z along the joint axis) and a 3-axis accelerometer at the sensor origin.

    ``accel_noise_density`` is a list of 3 densities (x, y, z axes of S), m/s^2/sqrt(Hz).
    ``*_resolution`` = 0 turns quantization off; ranges are full scale (+-).
    """

    body: str = "link_1"
    xyz: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    gyro_noise_density: float = math.radians(0.03)
    gyro_bias_random_walk: float = math.radians(0.003)
    gyro_initial_bias: float = math.radians(0.5)
    gyro_range: float = math.radians(2000.0)
    gyro_resolution: float = math.radians(1.0 / 14.375)
    accel_noise_density: list[float] = dc.field(
        default_factory=lambda: [0.29e-3 * G0, 0.29e-3 * G0, 0.43e-3 * G0])
    accel_range: float = 16.0 * G0
    accel_resolution: float = 3.9e-3 * G0

    def validate(self, prefix: str = "imu") -> None:
        p = _dot(prefix)
        if not self.body:
            raise ConfigError(f"{p}body must name a body or frame, got {self.body!r}")
        _require_length3(f"{p}xyz", self.xyz)
        _require_length3(f"{p}rpy", self.rpy)
        require_nonnegative(f"{p}gyro_noise_density", self.gyro_noise_density)
        require_nonnegative(f"{p}gyro_bias_random_walk", self.gyro_bias_random_walk)
        require_finite(f"{p}gyro_initial_bias", self.gyro_initial_bias)
        require_positive(f"{p}gyro_range", self.gyro_range)
        require_nonnegative(f"{p}gyro_resolution", self.gyro_resolution)
        if len(self.accel_noise_density) != 3:
            raise ConfigError(f"{p}accel_noise_density must have 3 entries (x, y, z), got "
                              f"{len(self.accel_noise_density)}: {self.accel_noise_density!r}")
        require_nonnegative(f"{p}accel_noise_density", self.accel_noise_density)
        require_positive(f"{p}accel_range", self.accel_range)
        require_nonnegative(f"{p}accel_resolution", self.accel_resolution)


@dc.dataclass
class LinkImusConfig:
    """The per-link IMUs, all sampled at ``rate_hz`` (75 Hz in Wang et al. 2013)."""

    imus: list[ImuConfig] = dc.field(default_factory=list)
    rate_hz: float = 75.0

    def validate(self, prefix: str = "link_imus") -> None:
        p = _dot(prefix)
        require_positive(f"{p}rate_hz", self.rate_hz)
        for i, imu in enumerate(self.imus):
            imu.validate(f"{p}imus[{i}]")


@dc.dataclass
class SensorsConfig:
    """All sensors of a simulated robot; ``seed`` fixes every noise realization.

    The sections describe the nominal (data-sheet / CAD) sensors; ``errors`` how the true
    sensors differ from them (:mod:`drake_jointest.sensors.errors`; all zero by default, the
    true sensors are then the nominal ones).
    """

    encoder: EncoderConfig = dc.field(default_factory=EncoderConfig)
    torque: TorqueSensorConfig = dc.field(default_factory=TorqueSensorConfig)
    ee_accel: AccelerometerConfig = dc.field(default_factory=AccelerometerConfig)
    link_imus: LinkImusConfig = dc.field(default_factory=LinkImusConfig)
    errors: SensorErrors = dc.field(default_factory=SensorErrors)
    seed: int = 0

    def validate(self, prefix: str = "") -> None:
        p = _dot(prefix)
        self.encoder.validate(f"{p}encoder")
        self.torque.validate(f"{p}torque")
        self.ee_accel.validate(f"{p}ee_accel")
        self.link_imus.validate(f"{p}link_imus")
        self.errors.validate(f"{p}errors")
        accel = self.errors.ee_accel
        accel.validate_rate(f"{p}errors.ee_accel", rate_hz=self.ee_accel.rate_hz)
        device = accel.device_rate_hz
        if device is not None and self.ee_accel.anti_alias_hz >= 0.5 * device:
            raise ConfigError(f"{p}ee_accel.anti_alias_hz = {self.ee_accel.anti_alias_hz!r} "
                              f"must be below the Nyquist frequency {0.5 * device} Hz of the "
                              f"device clock {p}errors.ee_accel.sample_rate_hz")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError(f"{p}seed must be a non-negative integer, got {self.seed!r}")
