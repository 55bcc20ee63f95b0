"""SensorArray with one stacked input port (what AddSensors builds: a Multiplexer of the true
signals, one port evaluation per tick) gives the signals of the per-channel input ports, bit
for bit, on both the compiled and the numpy path."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder
from test_sensor_errors import _log_run, _ramp, _sines, mixed_channels

from drake_jointest.sensors.device import SensorChannel
from drake_jointest.sensors.sensor_array import AddSensorArray, SensorArray
from drake_jointest.validation import ConfigError


def _channels():
    return [*mixed_channels(),
            SensorChannel(name="slow", input_name="s", num_inputs=3, rate_hz=100.0,
                          noise_std=0.1, seed=1, stream="slow")]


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
