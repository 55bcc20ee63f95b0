"""Sensor-side error models: the true sensors are the data-sheet (nominal) sensors plus errors.

The nominal values are what an integrator believes and stay in
:class:`~drake_jointest.sensors.config.SensorsConfig` (accelerometer pose ``xyz``/``rpy``,
noise density, range, encoder resolution, ...). :class:`SensorErrors` (``SensorsConfig.errors``)
describes how the installed sensors differ from them; :func:`~drake_jointest.sensors.bus.
AddSensors` builds the true sensors from both, and every error set to zero (the default) gives
the signals of the nominal sensors bit for bit. :func:`draw_sensor_errors` draws a set from a
:class:`SensorErrorDistribution` (seeded), :func:`truth_record` writes the true values for a
log's ``meta["truth"]`` (no estimator reads them).

The models, the distributions and the source of every number: docs/error_models_sensors.md.

No ``from __future__ import annotations`` here: ``yaml_load_typed`` needs real annotations.
"""

import dataclasses as dc
import math
from typing import Optional

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_jointest.sensors.butterworth import butter_lowpass_sos, dc_group_delay
from drake_jointest.sensors.noise import stream_id
from drake_jointest.validation import (
    ConfigError,
    require_finite,
    require_nonnegative,
    require_positive,
)

#: Standard gravity (m/s^2); the same value as ``sensors.config.G0`` (which imports this
#: module, hence the copy).
_G0 = 9.80665
#: ADIS16400 accelerometer (data sheet): output resolution 3.33 mg per LSB, internal sample
#: clock 819.2 SPS, sensor bandwidth 330 Hz.
ADIS16400_ACCEL_LSB_M_S2 = 3.33e-3 * _G0
ADIS16400_SAMPLE_RATE_HZ = 819.2
ADIS16400_BANDWIDTH_HZ = 330.0
#: Order of the cross-axis terms in ``AccelerometerErrors.cross_axis``: (row, column) of the
#: sensitivity matrix K, i.e. (measuring axis, axis of the specific force).
CROSS_AXIS_ORDER = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def _dot(prefix: str) -> str:
    return f"{prefix}." if prefix else ""


def _require_len(field: str, value: list, n: int) -> None:
    if len(value) != n:
        raise ConfigError(f"{field} must have {n} entries, got {len(value)}: {value!r}")
    require_finite(field, value)


@dc.dataclass
class AccelerometerErrors:
    """How the installed end-effector accelerometer differs from its nominal config.

    Reading at device sample j (order of the stages as applied):
    ``f_j = K R_StW (a_WSt_W - g_W)(tau_j) + b_j + eta_j`` at the true frame St, then the
    bandwidth low-pass, clipping to the nominal range and rounding to ``quantum_m_s2``;
    K = I + diag(scale) + cross-axis terms; the bias b starts at ``config.bias + bias_m_s2``
    and walks with density ``bias_random_walk``.
    """

    #: Mount misalignment: the true sensor frame St relative to the nominal Sn, R_SnSt as
    #: Drake RollPitchYaw [rad] (rotations about the nominal sensor axes).
    rpy_rad: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Lever-arm error: p_SnSt, from the nominal to the true sensor origin, expressed in the
    #: mounting frame F (the frame named by ``AccelerometerConfig.body``) [m].
    xyz_m: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Per-axis scale-factor errors s (sensitivity 1 + s; 0.01 = +1 %), x, y, z.
    scale: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Cross-axis sensitivities K[a, b], a != b, in the order xy, xz, yx, yz, zx, zy (axis a's
    #: output per unit specific force along b).
    cross_axis: list[float] = dc.field(default_factory=lambda: [0.0] * 6)
    #: Bias added to the nominal ``AccelerometerConfig.bias`` [m/s^2], x, y, z.
    bias_m_s2: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Bias random walk density [m/s^2/sqrt(s)] per axis (Var(b(t) - b(0)) = density^2 t).
    bias_random_walk: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Output resolution [m/s^2] (rounding); 0: none.
    quantum_m_s2: float = 0.0
    #: Sensor bandwidth [Hz]: discrete Butterworth of ``bandwidth_order`` at the device rate,
    #: -3 dB at this frequency, before the nominal anti-alias filter; 0: none.
    bandwidth_hz: float = 0.0
    bandwidth_order: int = 2
    #: The device's own sample clock [Hz]; 0: it samples on the grid at ``rate_hz``.
    sample_rate_hz: float = 0.0
    #: Time of the device's sample 0 [s], in [0, 1 / sample_rate_hz).
    clock_phase_s: float = 0.0
    #: Time from a device sample to the moment the controller can read it [s].
    latency_s: float = 0.0

    def sensitivity_matrix(self) -> np.ndarray:
        """K = I + diag(scale) + cross-axis terms (3 x 3)."""
        K = np.eye(3) + np.diag(np.asarray(self.scale, dtype=float))
        for (a, b), value in zip(CROSS_AXIS_ORDER, self.cross_axis):
            K[a, b] = value
        return K

    @property
    def device_rate_hz(self) -> Optional[float]:
        """The device clock, None when the device samples on the grid."""
        return self.sample_rate_hz if self.sample_rate_hz > 0.0 else None

    def validate(self, prefix: str = "errors.ee_accel") -> None:
        p = _dot(prefix)
        for name in ("rpy_rad", "xyz_m", "scale", "bias_m_s2", "bias_random_walk"):
            _require_len(f"{p}{name}", getattr(self, name), 3)
        _require_len(f"{p}cross_axis", self.cross_axis, 6)
        require_nonnegative(f"{p}bias_random_walk", self.bias_random_walk)
        for i, s in enumerate(self.scale):
            if not s > -1.0:
                raise ConfigError(f"{p}scale[{i}] must be > -1 (sensitivity 1 + scale > 0), "
                                  f"got {s!r}")
        if np.linalg.det(self.sensitivity_matrix()) <= 0.0:
            raise ConfigError(f"{p}scale and {p}cross_axis give a singular or reflecting "
                              f"sensitivity matrix: {self.sensitivity_matrix().tolist()}")
        require_nonnegative(f"{p}quantum_m_s2", self.quantum_m_s2)
        require_nonnegative(f"{p}bandwidth_hz", self.bandwidth_hz)
        if self.bandwidth_order not in (1, 2):
            raise ConfigError(f"{p}bandwidth_order must be 1 or 2, got "
                              f"{self.bandwidth_order!r}")
        require_nonnegative(f"{p}sample_rate_hz", self.sample_rate_hz)
        require_nonnegative(f"{p}latency_s", self.latency_s)
        require_nonnegative(f"{p}clock_phase_s", self.clock_phase_s)
        if self.sample_rate_hz > 0.0 and self.clock_phase_s >= 1.0 / self.sample_rate_hz:
            raise ConfigError(f"{p}clock_phase_s must lie in [0, 1 / sample_rate_hz = "
                              f"{1.0 / self.sample_rate_hz}) s, got {self.clock_phase_s!r}")

    def validate_rate(self, prefix: str, *, rate_hz: float) -> None:
        """Checks the filters and clock against the grid rate ``rate_hz`` of the channel."""
        p = _dot(prefix)
        device = self.sample_rate_hz if self.sample_rate_hz > 0.0 else rate_hz
        if self.bandwidth_hz > 0.0 and self.bandwidth_hz >= 0.5 * device:
            raise ConfigError(f"{p}bandwidth_hz must be below the device's Nyquist frequency "
                              f"{0.5 * device} Hz, got {self.bandwidth_hz!r}")
        if self.sample_rate_hz == 0.0 and self.clock_phase_s != 0.0:
            raise ConfigError(f"{p}clock_phase_s = {self.clock_phase_s!r} needs a device "
                              f"clock ({p}sample_rate_hz > 0)")


@dc.dataclass
class TorqueSignalErrors:
    """How the measured motor torque (K_t times the measured motor current) differs from the
    true command. Per joint i, with the motor angle theta_i:

    ``tau_meas_i = tau_i + offset_i + sum_h a_ih sin(h theta_i + phi_ih) + eta_i``, rounded to
    ``quantum_nm[i]``; eta white with std ``noise_std_nm[i]`` (added to the nominal
    ``TorqueSensorConfig.noise_std`` in quadrature). Every per-joint list is empty (no such
    error) or has one entry per joint; ripple tables have one row per joint and one column
    per entry of ``ripple_orders``.
    """

    #: White-noise std per sample [N m], per joint.
    noise_std_nm: list[float] = dc.field(default_factory=list)
    #: Constant offset [N m], per joint (current-sensor offset).
    offset_nm: list[float] = dc.field(default_factory=list)
    #: Ripple harmonics, in cycles per motor revolution (e.g. pole pairs times 1, 2, 6).
    ripple_orders: list[float] = dc.field(default_factory=list)
    #: Ripple amplitudes a_ih [N m], [joint][harmonic].
    ripple_amplitude_nm: list[list[float]] = dc.field(default_factory=list)
    #: Ripple phases phi_ih [rad], [joint][harmonic] (empty: all zero).
    ripple_phase_rad: list[list[float]] = dc.field(default_factory=list)
    #: Resolution [N m] per joint (rounding); empty or 0: none.
    quantum_nm: list[float] = dc.field(default_factory=list)

    def num_joints(self) -> Optional[int]:
        """The number of joints the lists give (None when all are empty)."""
        for v in (self.noise_std_nm, self.offset_nm, self.ripple_amplitude_nm,
                  self.ripple_phase_rad, self.quantum_nm):
            if v:
                return len(v)
        return None

    @property
    def has_ripple(self) -> bool:
        return bool(self.ripple_orders) and any(a != 0.0 for row in self.ripple_amplitude_nm
                                                for a in row)

    def validate(self, prefix: str = "errors.torque") -> None:
        p = _dot(prefix)
        n = self.num_joints()
        for name in ("noise_std_nm", "offset_nm", "quantum_nm", "ripple_amplitude_nm",
                     "ripple_phase_rad"):
            value = getattr(self, name)
            if value and len(value) != n:
                raise ConfigError(f"{p}{name} must have one entry per joint ({n}, as the "
                                  f"other torque errors), got {len(value)}: {value!r}")
        require_nonnegative(f"{p}noise_std_nm", self.noise_std_nm)
        require_finite(f"{p}offset_nm", self.offset_nm)
        require_nonnegative(f"{p}quantum_nm", self.quantum_nm)
        require_positive(f"{p}ripple_orders", self.ripple_orders)
        H = len(self.ripple_orders)
        for name in ("ripple_amplitude_nm", "ripple_phase_rad"):
            for i, row in enumerate(getattr(self, name)):
                if len(row) != H:
                    raise ConfigError(f"{p}{name}[{i}] must have one entry per ripple order "
                                      f"({H}), got {len(row)}: {row!r}")
                require_finite(f"{p}{name}[{i}]", row)
        for i, row in enumerate(self.ripple_amplitude_nm):
            require_nonnegative(f"{p}ripple_amplitude_nm[{i}]", row)
        if self.ripple_phase_rad and not self.ripple_amplitude_nm:
            raise ConfigError(f"{p}ripple_phase_rad is set but {p}ripple_amplitude_nm is "
                              f"empty")


@dc.dataclass
class EncoderErrors:
    """How the motor encoders differ from ideal counters: a once-per-revolution eccentricity
    error ``e_i = A_i sin(theta_i + phi_i)`` added to the motor angle before counting (the
    count resolution is ``EncoderConfig.counts_per_revolution``)."""

    #: Amplitude A_i [rad at the motor], per joint.
    eccentricity_rad: list[float] = dc.field(default_factory=list)
    #: Phase phi_i [rad], per joint (empty: all zero).
    eccentricity_phase_rad: list[float] = dc.field(default_factory=list)

    def num_joints(self) -> Optional[int]:
        return len(self.eccentricity_rad) if self.eccentricity_rad else None

    def validate(self, prefix: str = "errors.encoder") -> None:
        p = _dot(prefix)
        require_nonnegative(f"{p}eccentricity_rad", self.eccentricity_rad)
        require_finite(f"{p}eccentricity_phase_rad", self.eccentricity_phase_rad)
        if self.eccentricity_phase_rad and (len(self.eccentricity_phase_rad)
                                            != len(self.eccentricity_rad)):
            raise ConfigError(f"{p}eccentricity_phase_rad must have one entry per joint "
                              f"({len(self.eccentricity_rad)}, as {p}eccentricity_rad), got "
                              f"{len(self.eccentricity_phase_rad)}")


@dc.dataclass
class LinkImuErrors:
    """How the installed link IMUs differ from their nominal ``LinkImusConfig.imus``: entry i
    of each list applies to IMU i (a shorter list leaves the rest nominal). The mount error
    composes as the accelerometer's (:func:`true_accel_pose`: ``xyz_m`` in the mounting body,
    ``rpy_rad`` about the nominal sensor axes); ``gyro_bias`` is added to the nominal
    ``gyro_initial_bias`` [rad/s]."""

    rpy_rad: list[list[float]] = dc.field(default_factory=list)
    xyz_m: list[list[float]] = dc.field(default_factory=list)
    gyro_bias: list[float] = dc.field(default_factory=list)

    def validate(self, prefix: str = "errors.link_imus") -> None:
        p = _dot(prefix)
        for name in ("rpy_rad", "xyz_m"):
            for i, v in enumerate(getattr(self, name)):
                _require_len(f"{p}{name}[{i}]", v, 3)
        require_finite(f"{p}gyro_bias", self.gyro_bias)


def true_link_imus(config, errors: LinkImuErrors):
    """The true IMUs of ``config`` (a ``LinkImusConfig``) with ``errors``; ``config`` itself
    when there are none (bit for bit)."""
    if not (errors.rpy_rad or errors.xyz_m or errors.gyro_bias):
        return config
    imus = []
    for i, m in enumerate(config.imus):
        e = AccelerometerErrors(
            rpy_rad=list(errors.rpy_rad[i]) if i < len(errors.rpy_rad) else [0.0] * 3,
            xyz_m=list(errors.xyz_m[i]) if i < len(errors.xyz_m) else [0.0] * 3)
        xyz, rpy = true_accel_mount(m.xyz, m.rpy, e)
        bias = m.gyro_initial_bias + (errors.gyro_bias[i] if i < len(errors.gyro_bias) else 0.0)
        imus.append(dc.replace(m, xyz=xyz, rpy=rpy, gyro_initial_bias=float(bias)))
    return dc.replace(config, imus=imus)


def draw_link_imu_errors(*, num_imus: int, seed: int,
                         misalignment_std_rad: float = math.radians(1.0),
                         lever_arm_std_m: float = 2e-3,
                         gyro_bias_std: float = math.radians(40.0 / 3.0)) -> LinkImuErrors:
    """Seeded errors of ``num_imus`` link IMUs (Sparkfun-stick class, mounted by hand; sources
    as for the gimbal's IMUs, experiments/imu_gimbal.py): mount angles N(0, 1 deg) each,
    lever arm N(0, 2 mm) per axis, gyro zero-rate offset N(0, (40/3 deg/s)^2) (ITG-3200's
    +-40 deg/s as 3 sigma; the filters take it from the static start)."""
    rng = np.random.Generator(np.random.PCG64(
        np.random.SeedSequence([int(seed), stream_id("link_imu_errors")])))
    return LinkImuErrors(
        rpy_rad=(misalignment_std_rad * rng.standard_normal((num_imus, 3))).tolist(),
        xyz_m=(lever_arm_std_m * rng.standard_normal((num_imus, 3))).tolist(),
        gyro_bias=(gyro_bias_std * rng.standard_normal(num_imus)).tolist())


@dc.dataclass
class SensorErrors:
    """The errors of every sensor (all zero by default: the sensors are the nominal ones)."""

    ee_accel: AccelerometerErrors = dc.field(default_factory=AccelerometerErrors)
    torque: TorqueSignalErrors = dc.field(default_factory=TorqueSignalErrors)
    encoder: EncoderErrors = dc.field(default_factory=EncoderErrors)
    link_imus: LinkImuErrors = dc.field(default_factory=LinkImuErrors)

    def validate(self, prefix: str = "errors") -> None:
        p = _dot(prefix)
        self.ee_accel.validate(f"{p}ee_accel")
        self.torque.validate(f"{p}torque")
        self.encoder.validate(f"{p}encoder")
        self.link_imus.validate(f"{p}link_imus")

    def validate_joints(self, prefix: str = "errors", *, num_joints: int) -> None:
        """Checks that the per-joint lists have ``num_joints`` entries."""
        p = _dot(prefix)
        for field, n in ((f"{p}torque", self.torque.num_joints()),
                         (f"{p}encoder", self.encoder.num_joints())):
            if n is not None and n != num_joints:
                raise ConfigError(f"{field}: the per-joint lists have {n} entries, the robot "
                                  f"has {num_joints} joints")


# ----------------------------------------------------------------------------------------
# The distribution and the draw.


@dc.dataclass
class SensorErrorDistribution:
    """Magnitudes of the sensor errors (sources in docs/error_models_sensors.md).

    "std": zero-mean Gaussian per component; "range": uniform on [low, high]; "max": uniform
    on [0, max]; phases are uniform on [0, 2 pi); device constants are not drawn.
    """

    # End-effector accelerometer (ADIS16400 on a hand-made bracket).
    #: std of each mount misalignment angle (roll, pitch, yaw) [rad].
    accel_misalignment_std_rad: float = math.radians(1.0)
    #: std of each lever-arm error component [m].
    accel_lever_arm_std_m: float = 2e-3
    #: std of each per-axis scale-factor error (fraction).
    accel_scale_std: float = 0.01
    #: std of each cross-axis sensitivity (fraction).
    accel_cross_axis_std: float = 0.005
    #: std of each axis's turn-on bias, on top of the nominal ``config.bias`` [m/s^2].
    accel_bias_std_m_s2: float = 3e-3 * _G0
    #: Bias random walk density (constant) [m/s^2/sqrt(s)].
    accel_bias_random_walk: float = 0.02e-3 * _G0
    #: Output resolution (constant) [m/s^2].
    accel_quantum_m_s2: float = ADIS16400_ACCEL_LSB_M_S2
    #: Sensor bandwidth (constant) [Hz] and the order of its low-pass.
    accel_bandwidth_hz: float = ADIS16400_BANDWIDTH_HZ
    accel_bandwidth_order: int = 2
    #: Internal sample clock (constant) [Hz]; the phase is uniform over one period.
    accel_sample_rate_hz: float = ADIS16400_SAMPLE_RATE_HZ
    #: Range of the read latency relative to the encoders [s].
    accel_latency_range_s: list[float] = dc.field(default_factory=lambda: [1e-3, 2e-3])

    # Motor torque from the servo amplifier's current measurement.
    #: Rated torque per motor [N m] (one entry, or one per joint): the scale of the fractions
    #: below. [] (default): the robot model's own, ``rated_torque`` of its drives.yaml.
    rated_torque_nm: list[float] = dc.field(default_factory=list)
    #: Range of the white-noise std per sample, as a fraction of the rated torque.
    torque_noise_fraction_range: list[float] = dc.field(default_factory=lambda: [0.01, 0.02])
    #: std of the offset, as a fraction of the rated torque.
    torque_offset_std_fraction: float = 0.005
    #: Ripple harmonics [cycles per motor revolution] (4 pole pairs: 1x, 2x, 6x electrical).
    torque_ripple_orders: list[float] = dc.field(default_factory=lambda: [4.0, 8.0, 24.0])
    #: Maximum ripple amplitude per harmonic, as a fraction of the rated torque.
    torque_ripple_max_fraction: float = 0.005
    #: Resolution (constant), as a fraction of the rated torque.
    torque_quantum_fraction: float = 6.0 / 4096.0

    # Motor encoders.
    #: Maximum once-per-revolution eccentricity amplitude [rad at the motor].
    encoder_eccentricity_max_rad: float = math.radians(1.0 / 60.0)

    def validate(self, prefix: str = "distribution") -> None:
        p = _dot(prefix)
        for name in ("accel_misalignment_std_rad", "accel_lever_arm_std_m", "accel_scale_std",
                     "accel_cross_axis_std", "accel_bias_std_m_s2", "accel_bias_random_walk",
                     "accel_quantum_m_s2", "accel_bandwidth_hz", "accel_sample_rate_hz",
                     "torque_offset_std_fraction", "torque_ripple_max_fraction",
                     "torque_quantum_fraction", "encoder_eccentricity_max_rad"):
            require_nonnegative(f"{p}{name}", getattr(self, name))
        if self.accel_bandwidth_order not in (1, 2):
            raise ConfigError(f"{p}accel_bandwidth_order must be 1 or 2, got "
                              f"{self.accel_bandwidth_order!r}")
        for name in ("accel_latency_range_s", "torque_noise_fraction_range"):
            lo_hi = getattr(self, name)
            _require_len(f"{p}{name}", lo_hi, 2)
            if not 0.0 <= lo_hi[0] <= lo_hi[1]:
                raise ConfigError(f"{p}{name} must be [low, high] with 0 <= low <= high, got "
                                  f"{lo_hi!r}")
        require_positive(f"{p}rated_torque_nm", self.rated_torque_nm)  # [] = the model's
        require_positive(f"{p}torque_ripple_orders", self.torque_ripple_orders)

    def rated_torque(self, num_joints: int, prefix: str = "distribution") -> np.ndarray:
        """The rated torque of each of ``num_joints`` motors."""
        r = np.asarray(self.rated_torque_nm, dtype=float)
        if r.size == 0:
            raise ConfigError(f"{_dot(prefix)}rated_torque_nm is []: give one torque or one "
                              f"per joint ({num_joints})")
        if r.size == 1:
            return np.full(num_joints, r[0])
        if r.size != num_joints:
            raise ConfigError(f"{_dot(prefix)}rated_torque_nm has {r.size} entries; give one "
                              f"or one per joint ({num_joints})")
        return r


def draw_sensor_errors(distribution: SensorErrorDistribution, *, num_joints: int,
                       seed: int, rated_torque_nm: Optional[list[float]] = None
                       ) -> SensorErrors:
    """One draw of every sensor error (the same ``seed`` gives the same errors).

    ``rated_torque_nm`` (one per joint, e.g. ``DriveParameters.rated_torque`` of the robot's
    model) replaces ``distribution.rated_torque_nm``; when neither gives any, the rated
    torques of the default model's drives (the FANUC M-16iB/20) are used. Independent of the
    sensors' noise streams (its own stream of ``seed``); the draws are taken in a fixed order.
    """
    if rated_torque_nm is None and not distribution.rated_torque_nm:
        from drake_jointest.plant.drives import load_drive_parameters
        from drake_jointest.plant.models import DEFAULT_MODEL

        rated_torque_nm = load_drive_parameters(DEFAULT_MODEL).rated_torque
    if rated_torque_nm is not None:
        distribution = dc.replace(distribution, rated_torque_nm=list(rated_torque_nm))
    distribution.validate("distribution")
    if not (isinstance(num_joints, int) and num_joints > 0):
        raise ConfigError(f"num_joints must be a positive integer, got {num_joints!r}")
    if not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    d, n = distribution, num_joints
    rng = np.random.Generator(np.random.PCG64(
        np.random.SeedSequence([int(seed), stream_id("sensor_errors")])))
    rated = d.rated_torque(n)
    f_d = d.accel_sample_rate_hz
    accel = AccelerometerErrors(
        rpy_rad=(d.accel_misalignment_std_rad * rng.standard_normal(3)).tolist(),
        xyz_m=(d.accel_lever_arm_std_m * rng.standard_normal(3)).tolist(),
        scale=(d.accel_scale_std * rng.standard_normal(3)).tolist(),
        cross_axis=(d.accel_cross_axis_std * rng.standard_normal(6)).tolist(),
        bias_m_s2=(d.accel_bias_std_m_s2 * rng.standard_normal(3)).tolist(),
        bias_random_walk=[d.accel_bias_random_walk] * 3,
        quantum_m_s2=d.accel_quantum_m_s2,
        bandwidth_hz=d.accel_bandwidth_hz,
        bandwidth_order=d.accel_bandwidth_order,
        sample_rate_hz=f_d,
        # [0, 1/f_d): uniform() excludes the upper end.
        clock_phase_s=float(rng.uniform(0.0, 1.0 / f_d)) if f_d > 0.0 else 0.0,
        latency_s=float(rng.uniform(*d.accel_latency_range_s)))
    H = len(d.torque_ripple_orders)
    lo, hi = d.torque_noise_fraction_range
    torque = TorqueSignalErrors(
        noise_std_nm=(rated * rng.uniform(lo, hi, n)).tolist(),
        offset_nm=(rated * d.torque_offset_std_fraction * rng.standard_normal(n)).tolist(),
        ripple_orders=list(d.torque_ripple_orders),
        ripple_amplitude_nm=(rated[:, None] * d.torque_ripple_max_fraction
                             * rng.uniform(0.0, 1.0, (n, H))).tolist(),
        ripple_phase_rad=rng.uniform(0.0, 2.0 * math.pi, (n, H)).tolist(),
        quantum_nm=(rated * d.torque_quantum_fraction).tolist())
    encoder = EncoderErrors(
        eccentricity_rad=(d.encoder_eccentricity_max_rad * rng.uniform(0.0, 1.0, n)).tolist(),
        eccentricity_phase_rad=rng.uniform(0.0, 2.0 * math.pi, n).tolist())
    errors = SensorErrors(ee_accel=accel, torque=torque, encoder=encoder)
    errors.validate("errors")
    return errors


# ----------------------------------------------------------------------------------------
# The true values.


def true_accel_pose(xyz: list[float], rpy: list[float], errors: AccelerometerErrors
                    ) -> RigidTransform:
    """X_FSt, the true pose of the sensor in its mounting frame F: the nominal pose X_FSn
    (``xyz``/``rpy``) composed with the errors, p_FSt = p_FSn + xyz_m (the lever-arm error is
    expressed in F) and R_FSt = R_FSn R_SnSt, R_SnSt = RollPitchYaw(rpy_rad) (a turn about
    the nominal sensor's own axes)."""
    R_FSn = RotationMatrix(RollPitchYaw(np.asarray(rpy, dtype=float)))
    R_SnSt = RotationMatrix(RollPitchYaw(np.asarray(errors.rpy_rad, dtype=float)))
    p_FSt = np.asarray(xyz, dtype=float) + np.asarray(errors.xyz_m, dtype=float)
    return RigidTransform(R_FSn @ R_SnSt, p_FSt)


def true_accel_mount(xyz: list[float], rpy: list[float], errors: AccelerometerErrors
                     ) -> tuple[list[float], list[float]]:
    """:func:`true_accel_pose` as (xyz [m], rpy [rad]), the convention of
    ``AccelerometerConfig.xyz``/``rpy``. With zero mount errors it returns the nominal values
    unchanged (bit for bit)."""
    if not (any(errors.rpy_rad) or any(errors.xyz_m)):
        return [float(v) for v in xyz], [float(v) for v in rpy]
    X_FSt = true_accel_pose(xyz, rpy, errors)
    return X_FSt.translation().tolist(), RollPitchYaw(X_FSt.rotation()).vector().tolist()


def resampling_delay(*, grid_rate_hz: float, device_rate_hz: float, phase_s: float,
                     latency_s: float, num_ticks: int = 1 << 20) -> np.ndarray:
    """The age t_k - tau_j*(k) of the sample read at each grid tick k = 0..num_ticks-1 minus
    the latency: the resampling part of the delay, in [0, 1/device_rate_hz) (the rule of
    ``sensors.device``, computed independently of the system)."""
    t = np.arange(num_ticks) / grid_rate_hz
    j = np.floor((t - latency_s - phase_s) * device_rate_hz + 1e-9)
    return t - latency_s - (phase_s + j / device_rate_hz)


def filter_dc_delay(*, bandwidth_hz: float, order: int, rate_hz: float) -> float:
    """The group delay at 0 Hz of the bandwidth low-pass [s] (0 without one)."""
    if bandwidth_hz <= 0.0:
        return 0.0
    return dc_group_delay(butter_lowpass_sos(order, bandwidth_hz, rate_hz)) / rate_hz


def truth_record(config, errors: SensorErrors, *, acceleration_lag_s: float = 0.0) -> dict:
    """The true sensor values of ``config`` (a :class:`~drake_jointest.sensors.config.
    SensorsConfig`, the nominal sensors) with ``errors``, JSON-able, for ``meta["truth"]``.

    Accelerometer keys are the true device values: ``accel_mount`` {``xyz_m``, ``rpy_rad``}
    (:func:`true_accel_mount`, the pose the simulation uses), ``accel_bias_m_s2``
    (config.bias + drawn bias, the initial value of the walking bias), ``accel_scale``
    (1 + s per axis), ``accel_sensitivity`` (K, 3 x 3), and ``accel_delay_s``: the
    low-frequency delay of the reading relative to the encoders, ``accel_latency_s`` +
    ``accel_resampling_delay_s`` (mean age of the sample read at a grid tick beyond the
    latency) + ``accel_filter_delay_s`` (0 Hz group delay of the
    bandwidth filter) + ``accel_plant_lag_s`` (``acceleration_lag_s``: the age of the
    acceleration the simulated sensor reads; a discrete MultibodyPlant's sampled acceleration
    output holds the acceleration of the step that produced the positions the encoders read,
    one plant step old, measured: logged a_load[k+1] equals the second difference of q_load
    centred at k to 1e-10). Torque and encoder keys are the drawn errors (per joint; empty:
    none).
    """
    cfg, e = config.ee_accel, errors.ee_accel
    xyz, rpy = true_accel_mount(cfg.xyz, cfg.rpy, e)
    grid = float(cfg.rate_hz)
    device = e.sample_rate_hz if e.sample_rate_hz > 0.0 else grid
    clocked = e.sample_rate_hz > 0.0 or e.latency_s > 0.0
    resampling = (float(np.mean(resampling_delay(
        grid_rate_hz=grid, device_rate_hz=device, phase_s=e.clock_phase_s,
        latency_s=e.latency_s))) if clocked else 0.0)
    filt = filter_dc_delay(bandwidth_hz=e.bandwidth_hz, order=e.bandwidth_order,
                           rate_hz=device)
    K = e.sensitivity_matrix()
    t, enc = errors.torque, errors.encoder
    return {
        "accel_mount": {"xyz_m": xyz, "rpy_rad": rpy},
        "accel_mount_error": {"xyz_m": [float(v) for v in e.xyz_m],
                              "rpy_rad": [float(v) for v in e.rpy_rad]},
        "accel_delay_s": float(e.latency_s) + resampling + filt + float(acceleration_lag_s),
        "accel_latency_s": float(e.latency_s),
        "accel_plant_lag_s": float(acceleration_lag_s),
        "accel_resampling_delay_s": resampling,
        "accel_filter_delay_s": filt,
        "accel_bias_m_s2": (np.asarray(cfg.bias, dtype=float)
                            + np.asarray(e.bias_m_s2, dtype=float)).tolist(),
        "accel_bias_random_walk_m_s2_sqrt_s": [float(v) for v in e.bias_random_walk],
        "accel_scale": np.diag(K).tolist(),
        "accel_sensitivity": K.tolist(),
        "accel_quantum_m_s2": float(e.quantum_m_s2),
        "accel_bandwidth_hz": float(e.bandwidth_hz),
        "accel_bandwidth_order": int(e.bandwidth_order),
        "accel_sample_rate_hz": float(device),
        "accel_clock_phase_s": float(e.clock_phase_s),
        "torque_noise_std_nm": [float(v) for v in t.noise_std_nm],
        "torque_offset_nm": [float(v) for v in t.offset_nm],
        "torque_ripple_orders": [float(v) for v in t.ripple_orders],
        "torque_ripple_amplitude_nm": [[float(v) for v in row] for row in t.ripple_amplitude_nm],
        "torque_ripple_phase_rad": [[float(v) for v in row] for row in t.ripple_phase_rad],
        "torque_quantum_nm": [float(v) for v in t.quantum_nm],
        "encoder_eccentricity_rad": [float(v) for v in enc.eccentricity_rad],
        "encoder_eccentricity_phase_rad": [float(v) for v in enc.eccentricity_phase_rad],
        "link_imu_mounts": [{"xyz_m": list(m.xyz), "rpy_rad": list(m.rpy),
                             "gyro_bias_rad_s": float(m.gyro_initial_bias)}
                            for m in true_link_imus(config.link_imus, errors.link_imus).imus],
    }
