"""SensorArray with one stacked input port (what AddSensors builds: a Multiplexer of the true
signals, one port evaluation per tick) gives the signals of the per-channel input ports, bit
for bit, on both the compiled and the numpy path."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_jointest.sensors.device import SensorChannel
from drake_jointest.sensors.errors import SensorErrorDistribution, draw_sensor_errors
from drake_jointest.sensors.sensor_array import AddSensorArray, SensorArray
from drake_jointest.validation import ConfigError
from test_sensor_errors import F_D, _log_run, _ramp, _sines


def _channels():
    e = draw_sensor_errors(SensorErrorDistribution(), num_joints=6, seed=4).ee_accel
    return [
        SensorChannel(name="torque", input_name="tau", num_inputs=2, rate_hz=1000.0,
                      noise_std=[0.02, 0.01], bias=[0.1, -0.1], quantum=[0.01, 0.005],
                      harmonic_orders=[4.0, 24.0], harmonic_amplitude=[[0.05, 0.01], [0.0, 0.02]],
                      harmonic_phase=[[0.1, 0.2], [0.3, 0.4]], angle_input_name="theta",
                      seed=1, stream="torque"),
        SensorChannel(name="plain", input_name="p", num_inputs=3, selector=[2, 0],
                      rate_hz=1000.0, noise_std=0.01, low_pass_hz=60.0, seed=1, stream="plain"),
        SensorChannel(name="accel", input_name="a", num_inputs=3, rate_hz=1000.0,
                      input_matrix=e.sensitivity_matrix(), noise_std=0.03, bias_walk_std=1e-3,
                      front_end_hz=330.0, quantum=e.quantum_m_s2, device_rate_hz=F_D,
                      device_phase_s=e.clock_phase_s, latency_s=e.latency_s, seed=1,
                      stream="accel"),
        SensorChannel(name="slow", input_name="s", num_inputs=3, rate_hz=100.0, noise_std=0.1,
                      seed=1, stream="slow"),
    ]


def _run(*, compiled, stacked):
    channels = _channels()
    builder = DiagramBuilder()
    sines = _sines(builder, [1.0, 2.0, 0.5], [4.0, 9.0, 15.0])
    theta = _ramp(builder, [0.0, 1.0], [20.0, -9.0], 1.0)
    sources = {"p": sines, "a": sines, "s": sines, "tau": theta, "theta": theta}
    if stacked:
        array = AddSensorArray(builder, name="array", channels=channels, compiled=compiled,
                               sources=sources)
        assert array.num_input_ports() == 1
    else:
        array = builder.AddSystem(SensorArray(channels=channels, compiled=compiled))
        for name, port in sources.items():
            builder.Connect(port, array.GetInputPort(name))
    return _log_run(builder, {c.name: array.GetOutputPort(c.name) for c in channels}, 0.2)


@pytest.mark.parametrize("compiled", [None, False])
def test_stacked_input_gives_the_same_signals(compiled):
    a, b = _run(compiled=compiled, stacked=False), _run(compiled=compiled, stacked=True)
    for key in a:
        np.testing.assert_array_equal(a[key][1], b[key][1], err_msg=key)
        assert np.ptp(a[key][1]) > 0.1, key


def test_stacked_layout_and_a_missing_source():
    channels = _channels()
    array = SensorArray(channels=channels, stacked_input=True)
    assert array.stacked_layout() == [("tau", 2), ("p", 3), ("a", 3), ("s", 3), ("theta", 2)]
    assert array.GetInputPort("true_signals").size() == 13
    builder = DiagramBuilder()
    sines = _sines(builder, [1.0, 2.0, 0.5], [4.0, 9.0, 15.0])
    with pytest.raises(ConfigError, match=r"no source for the inputs \['tau', 'theta'\]"):
        AddSensorArray(builder, name="array", channels=channels,
                       sources={"p": sines, "a": sines, "s": sines})
