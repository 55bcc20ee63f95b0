"""Sensor configs: YAML loading, validation messages, skipping, mounting lookups."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import FixedOffsetFrame
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_jointest.config import load_config
from drake_jointest.plant.models import model_path
from drake_jointest.sensors import (
    BUS_PORTS,
    AccelerometerConfig,
    AddSensors,
    ImuConfig,
    LinkImusConfig,
    ResolveMounting,
    SensorsConfig,
)
from drake_jointest.validation import ConfigError


def _builder_and_plant(model="fanuc_m16ib20"):
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=1e-3), builder)
    Parser(plant).AddModels(str(model_path(model)))
    plant.Finalize()
    return builder, plant


def test_yaml_round_trip_with_nested_imus():
    config = load_config(SensorsConfig, data="""
seed: 4
encoder: {counts_per_revolution: 2048}
ee_accel: {body: tcp, xyz: [0, 0, 0.01], anti_alias_hz: 100.0}
link_imus:
  rate_hz: 75.0
  imus:
    - {body: link_1, xyz: [0.1, 0, 0], accel_noise_density: [0.001, 0.001, 0.002]}
    - {body: link_2}
""")
    assert config.seed == 4 and config.encoder.counts_per_revolution == 2048
    assert config.ee_accel.body == "tcp" and config.ee_accel.rate_hz == 1000.0
    assert [m.body for m in config.link_imus.imus] == ["link_1", "link_2"]
    assert config.link_imus.imus[1].gyro_noise_density == pytest.approx(math.radians(0.03))


@pytest.mark.parametrize("yaml, field", [
    ("encoder: {rate_hz: 0.0}", "encoder.rate_hz"),
    ("encoder: {counts_per_revolution: -5}", "encoder.counts_per_revolution"),
    ("torque: {noise_std: -0.1}", "torque.noise_std"),
    ("ee_accel: {xyz: [0.1, 0.0]}", "ee_accel.xyz"),
    ("ee_accel: {noise_density: -1.0}", "ee_accel.noise_density"),
    ("ee_accel: {anti_alias_hz: 600.0}", "ee_accel.anti_alias_hz"),
    ("ee_accel: {anti_alias_order: 3}", "ee_accel.anti_alias_order"),
    ("ee_accel: {range: 0.0}", "ee_accel.range"),
    ("link_imus: {rate_hz: -75.0}", "link_imus.rate_hz"),
    ("link_imus: {imus: [{accel_noise_density: [0.1]}]}", "link_imus.imus[0].accel_noise_density"),
    ("link_imus: {imus: [{gyro_bias_random_walk: -1.0}]}",
     "link_imus.imus[0].gyro_bias_random_walk"),
    ("seed: -1", "seed"),
])
def test_invalid_values_name_the_field(yaml, field):
    with pytest.raises(ConfigError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_config(SensorsConfig, data=yaml)


def test_unknown_key_is_rejected():
    with pytest.raises(ConfigError, match="noise_densty"):
        load_config(SensorsConfig, data="ee_accel: {noise_densty: 1.0}")


def test_unknown_body_names_field_and_available_bodies():
    builder, plant = _builder_and_plant()
    config = SensorsConfig(ee_accel=AccelerometerConfig(body="link_9"))
    with pytest.raises(ConfigError, match=r"sensors\.ee_accel\.body.*link_9.*link_6"):
        AddSensors(builder, plant=plant, config=config)
    config = SensorsConfig(ee_accel=AccelerometerConfig(enabled=False),
                           link_imus=LinkImusConfig(imus=[ImuConfig(body="link_1"),
                                                          ImuConfig(body="nope")]))
    with pytest.raises(ConfigError, match=r"sensors\.link_imus\.imus\[1\]\.body.*'nope'"):
        AddSensors(builder, plant=plant, config=config)


def test_bus_exports_only_configured_sensors():
    builder, plant = _builder_and_plant()
    src = builder.AddSystem(ConstantVectorSource(np.zeros(6))).get_output_port()
    bus = AddSensors(builder, plant=plant, config=SensorsConfig(), q_motor=src)
    assert list(bus.ports) == ["motor_position", "ee_accel"]
    bus = AddSensors(builder, plant=plant, name_prefix="b_", q_motor=src, motor_torque=src,
                     config=SensorsConfig(link_imus=LinkImusConfig(
                         imus=[ImuConfig(body="link_2"), ImuConfig(body="link_3")])))
    assert list(bus.ports) == list(BUS_PORTS)
    sizes = {k: p.size() for k, p in bus.ports.items()}
    assert sizes == {"motor_position": 6, "motor_torque": 6, "ee_accel": 3, "link_gyro": 2,
                     "link_accel": 6}
    for port in bus.ports.values():  # sampled: outputs are state, no feedthrough
        assert not port.get_system().HasAnyDirectFeedthrough()


def test_frame_mounting_composes_the_frame_offset():
    """A frame that is not a body frame: X_BS = X_BF X_FS (checked against the plant's own
    relative transform)."""
    # A welded URDF link is its own body; an extra frame on link_2 exercises the frame branch.
    builder = DiagramBuilder()
    plant2, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=1e-3), builder)
    Parser(plant2).AddModels(str(model_path("planar_2link")))
    X_BF = RigidTransform(RollPitchYaw(0.1, 0.2, 0.3), [0.4, 0.0, 0.02])
    plant2.AddFrame(FixedOffsetFrame("sensor_mount", plant2.GetFrameByName("link_2"), X_BF))
    plant2.Finalize()
    body, X_BS = ResolveMounting(plant2, name="sensor_mount", xyz=[0.01, 0.02, 0.03],
                                 rpy=[0.0, 0.5, 0.0], field="f")
    assert body.name() == "link_2"
    expected = X_BF @ RigidTransform(RollPitchYaw(0.0, 0.5, 0.0), [0.01, 0.02, 0.03])
    np.testing.assert_allclose(X_BS.GetAsMatrix4(), expected.GetAsMatrix4(), atol=1e-15)
