"""The simulated sensor bus: ``motor_position``, ``motor_torque``, ``ee_accel``, ``link_gyro``,
``link_accel`` (docs/conventions.md), the outputs of one :class:`SensorArray` (the ``Add...``
helpers of single sensors give :class:`DiscreteSensor` systems with the same signals of the
nominal sensors).

:func:`AddSensors` builds the true sensors: the nominal config plus ``config.errors``
(:mod:`drake_jointest.sensors.errors`, docs/error_models_sensors.md).
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, LeafSystem, OutputPort
from pydrake.systems.primitives import Multiplexer

from drake_jointest.sensors.config import (
    AccelerometerConfig,
    EncoderConfig,
    LinkImusConfig,
    SensorsConfig,
    TorqueSensorConfig,
)
from drake_jointest.sensors.device import SensorChannel
from drake_jointest.sensors.discrete_sensor import AddDiscreteSensor, DiscreteSensor
from drake_jointest.sensors.errors import (
    AccelerometerErrors,
    EncoderErrors,
    SensorErrors,
    TorqueSignalErrors,
    true_accel_pose,
    true_link_imus,
)
from drake_jointest.sensors.mounting import (
    AddTrueAccelerometer,
    AddTrueGyroscope,
    ResolveMounting,
)
from drake_jointest.sensors.noise import random_walk_step_std, white_noise_std
from drake_jointest.sensors.sensor_array import AddSensorArray, SensorArray
from drake_jointest.validation import ConfigError

#: Bus port names, in the order AddSensors creates them.
BUS_PORTS = ("motor_position", "motor_torque", "ee_accel", "link_gyro", "link_accel")


@dc.dataclass
class SensorBus:
    """What :func:`AddSensors` added: the exported ``ports`` (bus name -> output port), the
    system of each port (same keys; one :class:`SensorArray` for all) and Drake's noise-free
    ``true_sensors`` (the end-effector ``Accelerometer`` by system name)."""

    ports: dict[str, OutputPort] = dc.field(default_factory=dict)
    systems: dict[str, SensorArray] = dc.field(default_factory=dict)
    true_sensors: dict[str, LeafSystem] = dc.field(default_factory=dict)


def _encoder_channel(config: EncoderConfig, *, num_inputs: int, stream: str,
                     errors: EncoderErrors | None = None) -> dict:
    """DiscreteSensor arguments of the encoders (see AddEncoders), with the eccentricity
    e_i = A_i sin(theta_i + phi_i) of ``errors`` added to the motor angle before counting."""
    device = dict(num_inputs=num_inputs, rate_hz=config.rate_hz,
                  quantum=2.0 * math.pi / config.counts_per_revolution, quantization="floor",
                  stream=stream)
    if errors is not None and any(errors.eccentricity_rad):
        phase = errors.eccentricity_phase_rad or [0.0] * num_inputs
        device.update(harmonic_orders=[1.0],
                      harmonic_amplitude=np.asarray(errors.eccentricity_rad)[:, None],
                      harmonic_phase=np.asarray(phase)[:, None])
    return device


#: Input port of the motor angles that the torque ripple of a true torque sensor reads.
TORQUE_ANGLE_INPUT = "motor_torque_angle"


def _torque_channel(config: TorqueSensorConfig, *, num_inputs: int, seed: int,
                    stream: str, errors: TorqueSignalErrors | None = None) -> dict:
    """DiscreteSensor arguments of the torque sensor (white noise of std ``noise_std``), with
    the current-signal errors of ``errors``: noise (in quadrature with the nominal), offset,
    ripple in the motor angle (port :data:`TORQUE_ANGLE_INPUT`), rounding."""
    device = dict(num_inputs=num_inputs, rate_hz=config.rate_hz, noise_std=config.noise_std,
                  seed=seed, stream=stream)
    if errors is None:
        return device
    if any(errors.noise_std_nm):
        device["noise_std"] = np.sqrt(config.noise_std ** 2
                                      + np.asarray(errors.noise_std_nm, dtype=float) ** 2)
    if any(errors.offset_nm):
        device["bias"] = np.asarray(errors.offset_nm, dtype=float)
    if any(errors.quantum_nm):
        device.update(quantum=np.asarray(errors.quantum_nm, dtype=float),
                      quantization="round")
    if errors.has_ripple:
        H = len(errors.ripple_orders)
        device.update(harmonic_orders=list(errors.ripple_orders),
                      harmonic_amplitude=errors.ripple_amplitude_nm,
                      harmonic_phase=errors.ripple_phase_rad or np.zeros((num_inputs, H)),
                      angle_input_name=TORQUE_ANGLE_INPUT)
    return device


def _ee_accel_channel(config: AccelerometerConfig, *, seed: int, stream: str,
                      errors: AccelerometerErrors | None = None) -> dict:
    """DiscreteSensor arguments of the end-effector accelerometer (see AddEeAccelerometer),
    with the device errors of ``errors`` (its mount errors act on the true signal, see
    :func:`_add_ee_accel_truth`)."""
    e = errors if errors is not None else AccelerometerErrors()
    device_rate = e.sample_rate_hz if e.sample_rate_hz > 0.0 else config.rate_hz
    device = dict(num_inputs=3, rate_hz=config.rate_hz,
                  noise_std=white_noise_std(config.noise_density, device_rate),
                  bias=config.bias, saturation=config.range, low_pass_hz=config.anti_alias_hz,
                  low_pass_order=config.anti_alias_order, seed=seed, stream=stream)
    K = e.sensitivity_matrix()
    if not np.array_equal(K, np.eye(3)):
        device["input_matrix"] = K
    if any(e.bias_m_s2):
        device["bias"] = np.asarray(config.bias, dtype=float) + np.asarray(e.bias_m_s2)
    if any(e.bias_random_walk):
        device["bias_walk_std"] = random_walk_step_std(e.bias_random_walk, device_rate)
    if e.quantum_m_s2 > 0.0:
        device.update(quantum=e.quantum_m_s2, quantization="round")
    if e.bandwidth_hz > 0.0:
        device.update(front_end_hz=e.bandwidth_hz, front_end_order=e.bandwidth_order)
    if e.sample_rate_hz > 0.0:
        device.update(device_rate_hz=e.sample_rate_hz, device_phase_s=e.clock_phase_s)
    if e.latency_s > 0.0:
        device["latency_s"] = e.latency_s
    return device


def _link_imu_channels(config: LinkImusConfig, *, seed: int, name_prefix: str
                       ) -> tuple[dict, dict]:
    """DiscreteSensor arguments of the link gyros and accelerometers (see AddLinkImus)."""
    imus, rate = config.imus, config.rate_hz
    k = len(imus)
    gyro = dict(
        num_inputs=3 * k, selector=[3 * i + 2 for i in range(k)], rate_hz=rate,  # eq. (8)
        noise_std=white_noise_std([m.gyro_noise_density for m in imus], rate),
        bias=[m.gyro_initial_bias for m in imus],
        bias_walk_std=random_walk_step_std([m.gyro_bias_random_walk for m in imus], rate),
        saturation=[m.gyro_range for m in imus],
        quantum=[m.gyro_resolution for m in imus], quantization="round",
        seed=seed, stream=f"{name_prefix}link_gyro")
    accel = dict(
        num_inputs=3 * k, rate_hz=rate,
        noise_std=white_noise_std(np.concatenate([m.accel_noise_density for m in imus]), rate),
        saturation=np.repeat([m.accel_range for m in imus], 3),
        quantum=np.repeat([m.accel_resolution for m in imus], 3), quantization="round",
        seed=seed, stream=f"{name_prefix}link_accel")
    return gyro, accel


def AddEncoders(builder: DiagramBuilder, *, q_motor: OutputPort, config: EncoderConfig,
                name: str = "motor_encoders", field: str = "encoder") -> DiscreteSensor:
    """Adds motor encoders reading ``q_motor`` (n, rad at the motor).

    Truncation to whole counts, ``floor(q_m / Delta) Delta`` with Delta = 2 pi / counts (an
    incremental counter: the reading changes when an edge is passed; same convention as
    Drake's ``RotaryEncoders``), so the error lies in [0, Delta).
    """
    config.validate(field)
    sensor = AddDiscreteSensor(builder, name=name, **_encoder_channel(
        config, num_inputs=q_motor.size(), stream=name))
    builder.Connect(q_motor, sensor.get_input_port())
    return sensor


def AddTorqueSensor(builder: DiagramBuilder, *, motor_torque: OutputPort,
                    config: TorqueSensorConfig, seed: int = 0,
                    name: str = "motor_torque_sensor", field: str = "torque"
                    ) -> DiscreteSensor:
    """Adds the sampled motor torque (the command ``motor_torque``, n) with optional
    current-measurement noise of std ``config.noise_std`` N m per sample."""
    config.validate(field)
    sensor = AddDiscreteSensor(builder, name=name, **_torque_channel(
        config, num_inputs=motor_torque.size(), seed=seed, stream=name))
    builder.Connect(motor_torque, sensor.get_input_port())
    return sensor


def _add_ee_accel_truth(builder: DiagramBuilder, *, plant: MultibodyPlant,
                        config: AccelerometerConfig, name: str, field: str,
                        errors: AccelerometerErrors | None = None) -> LeafSystem:
    """Drake's Accelerometer at the true mount X_BSt = X_BF X_FSt (the nominal one composed
    with the errors, :func:`~drake_jointest.sensors.errors.true_accel_pose`)."""
    if errors is None or not (any(errors.rpy_rad) or any(errors.xyz_m)):
        body, X_BS = ResolveMounting(plant, name=config.body, xyz=config.xyz, rpy=config.rpy,
                                     field=f"{field}.body")
    else:
        body, X_BF = ResolveMounting(plant, name=config.body, xyz=[0.0, 0.0, 0.0],
                                     rpy=[0.0, 0.0, 0.0], field=f"{field}.body")
        X_BS = X_BF @ true_accel_pose(config.xyz, config.rpy, errors)
    return AddTrueAccelerometer(builder, plant=plant, body=body, X_BS=X_BS,
                                name=f"{name}_true")


def AddEeAccelerometer(builder: DiagramBuilder, *, plant: MultibodyPlant,
                       config: AccelerometerConfig, seed: int = 0, name: str = "ee_accel",
                       field: str = "ee_accel") -> tuple[DiscreteSensor, LeafSystem]:
    """Adds the end-effector accelerometer; returns (sampled sensor, Drake Accelerometer).

    Output: f_S = R_SW (a_WS_W - g_W) + bias + noise, anti-alias filtered, clipped to +-range
    (Chen & Tomizuka 2014 eq. (16), p_e_ddot = R_a f_a - g_s: f_a is the acceleration plus
    the gravity effect in the accelerometer frame; at rest it reads R_SW [0, 0, +9.81]).
    """
    config.validate(field)
    true = _add_ee_accel_truth(builder, plant=plant, config=config, name=name, field=field)
    sensor = AddDiscreteSensor(builder, name=name, **_ee_accel_channel(
        config, seed=seed, stream=name))
    builder.Connect(true.get_measurement_output_port(), sensor.get_input_port())
    return sensor, true


def _add_link_imu_truth(builder: DiagramBuilder, *, plant: MultibodyPlant,
                        config: LinkImusConfig, name_prefix: str, field: str
                        ) -> tuple[OutputPort, OutputPort]:
    """Drake's gyroscopes and accelerometers of the IMUs, stacked: (w_WS_S of all IMUs (3k),
    specific forces (3k))."""
    gyros, accels = [], []
    for i, imu in enumerate(config.imus):
        body, X_BS = ResolveMounting(plant, name=imu.body, xyz=imu.xyz, rpy=imu.rpy,
                                     field=f"{field}.imus[{i}].body")
        gyros.append(AddTrueGyroscope(builder, plant=plant, body=body, X_BS=X_BS,
                                      name=f"{name_prefix}link_gyro_true_{i}"))
        accels.append(AddTrueAccelerometer(builder, plant=plant, body=body, X_BS=X_BS,
                                           name=f"{name_prefix}link_accel_true_{i}"))
    return (_stack(builder, [g.get_measurement_output_port() for g in gyros],
                   f"{name_prefix}link_gyro_mux"),
            _stack(builder, [a.get_measurement_output_port() for a in accels],
                   f"{name_prefix}link_accel_mux"))


def AddLinkImus(builder: DiagramBuilder, *, plant: MultibodyPlant, config: LinkImusConfig,
                seed: int, name_prefix: str = "", field: str = "link_imus"
                ) -> dict[str, OutputPort]:
    """Adds one IMU per ``config.imus`` entry; returns ``{"link_gyro": (k), "link_accel":
    (3k)}`` (empty if there are no IMUs).

    IMU i: a uniaxial gyro along z of its sensor frame S_i, omega_i = (w_WS_S)_z + beta_i +
    eta_w (Wang et al. 2013 eq. (7)-(8)), and a 3-axis accelerometer at the origin of S_i,
    a_i = R_SW (a_WS_W - g_W) + eta_a (eq. (9)); ``link_accel`` = [a_1; a_2; ...].
    The sampled systems are reachable with ``port.get_system()``.
    """
    config.validate(field)
    if not config.imus:
        return {}
    gyro_in, accel_in = _add_link_imu_truth(builder, plant=plant, config=config,
                                            name_prefix=name_prefix, field=field)
    gyro_kw, accel_kw = _link_imu_channels(config, seed=seed, name_prefix=name_prefix)
    gyro = AddDiscreteSensor(builder, name=f"{name_prefix}link_gyro", **gyro_kw)
    accel = AddDiscreteSensor(builder, name=f"{name_prefix}link_accel", **accel_kw)
    builder.Connect(gyro_in, gyro.get_input_port())
    builder.Connect(accel_in, accel.get_input_port())
    return {"link_gyro": gyro.get_output_port(), "link_accel": accel.get_output_port()}


def _stack(builder: DiagramBuilder, ports: list[OutputPort], name: str) -> OutputPort:
    """The ports stacked into one vector (the port itself when there is one)."""
    if len(ports) == 1:
        return ports[0]
    mux = builder.AddNamedSystem(name, Multiplexer([p.size() for p in ports]))
    for i, p in enumerate(ports):
        builder.Connect(p, mux.get_input_port(i))
    return mux.get_output_port()


def AddSensors(builder: DiagramBuilder, *, plant: MultibodyPlant, config: SensorsConfig,
               q_motor: OutputPort | None = None, motor_torque: OutputPort | None = None,
               name_prefix: str = "") -> SensorBus:
    """Adds the configured true sensors and returns the bus (ports named as in
    :data:`BUS_PORTS`).

    Skips the encoders if ``q_motor`` is None, the torque sensor if ``motor_torque`` is None,
    the accelerometer if ``config.ee_accel.enabled`` is false and the IMUs if
    ``config.link_imus.imus`` is empty. Raises ConfigError for invalid values or mounting
    bodies that the plant does not have (naming the field and the available bodies).
    Every noise realization is fixed by ``config.seed`` (see ``sensors.noise``).

    The true sensors are the nominal ones of ``config`` with ``config.errors``: the
    accelerometer at the true mount with its sensitivity matrix, bias and walk, resolution,
    bandwidth, own clock and latency; the torque signal (the command ``motor_torque``) with
    the current-signal errors, whose ripple reads ``q_motor``; the encoders with their
    eccentricity. Every exported port is sampled on its nominal grid (``rate_hz``).

    All sampled channels are one :class:`SensorArray` ``{name_prefix}sensors`` (one Python
    update per rate instead of one per sensor); with zero errors each channel's signal equals
    that of the matching ``Add...`` helper (same device model, same noise stream name) bit for
    bit. Its inputs, ``{bus name}_true``, are stacked into its ``true_signals`` port by the
    Multiplexer ``{name_prefix}sensors_inputs``.
    """
    config.validate("sensors")
    errors: SensorErrors = config.errors
    p = name_prefix
    num_joints = next((port.size() for port in (q_motor, motor_torque) if port is not None),
                      None)
    if num_joints is not None:
        errors.validate_joints("sensors.errors", num_joints=num_joints)
    channels: list[tuple[str, dict, OutputPort]] = []  # (bus name, device, true signal)
    extra: list[tuple[str, OutputPort]] = []            # (array input, source)
    if q_motor is not None:
        config.encoder.validate("sensors.encoder")
        channels.append(("motor_position", _encoder_channel(
            config.encoder, num_inputs=q_motor.size(), stream=f"{p}motor_encoders",
            errors=errors.encoder), q_motor))
    if motor_torque is not None:
        config.torque.validate("sensors.torque")
        device = _torque_channel(config.torque, num_inputs=motor_torque.size(),
                                 seed=config.seed, stream=f"{p}motor_torque_sensor",
                                 errors=errors.torque)
        if "angle_input_name" in device:
            if q_motor is None:
                raise ConfigError("sensors.errors.torque.ripple_amplitude_nm: the torque "
                                  "ripple needs the motor angles (q_motor)")
            extra.append((TORQUE_ANGLE_INPUT, q_motor))
        channels.append(("motor_torque", device, motor_torque))
    bus = SensorBus()
    if config.ee_accel.enabled:
        config.ee_accel.validate("sensors.ee_accel")
        true = _add_ee_accel_truth(builder, plant=plant, config=config.ee_accel,
                                   name=f"{p}ee_accel", field="sensors.ee_accel",
                                   errors=errors.ee_accel)
        bus.true_sensors[true.get_name()] = true
        channels.append(("ee_accel", _ee_accel_channel(
            config.ee_accel, seed=config.seed, stream=f"{p}ee_accel", errors=errors.ee_accel),
            true.get_measurement_output_port()))
    if config.link_imus.imus:
        config.link_imus.validate("sensors.link_imus")
        imus = true_link_imus(config.link_imus, errors.link_imus)   # mount and bias errors
        gyro_in, accel_in = _add_link_imu_truth(builder, plant=plant, config=imus,
                                                name_prefix=p, field="sensors.link_imus")
        gyro_kw, accel_kw = _link_imu_channels(imus, seed=config.seed, name_prefix=p)
        channels += [("link_gyro", gyro_kw, gyro_in), ("link_accel", accel_kw, accel_in)]
    if not channels:
        return bus
    # The true signals reach the array stacked by one Multiplexer (the array evaluates one
    # input port per tick, not one per channel).
    sources = {f"{key}_true": source for key, _, source in channels}
    sources.update(extra)
    array = AddSensorArray(builder, name=f"{p}sensors", channels=[
        SensorChannel(name=key, input_name=f"{key}_true", **device)
        for key, device, _ in channels], sources=sources)
    for key, _, _ in channels:
        bus.systems[key] = array
    bus.ports = {key: array.GetOutputPort(key) for key in BUS_PORTS if key in bus.systems}
    return bus
