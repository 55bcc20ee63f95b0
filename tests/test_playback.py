"""LogPlayback: zero-order-hold replay that reproduces what a live estimator saw."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource, ZeroOrderHold
from pydrake.trajectories import PiecewisePolynomial

from drake_jointest.logs.format import Log
from drake_jointest.logs.playback import AddLogPlayback, LogPlayback, sample_grid
from drake_jointest.validation import ConfigError, DataError

H = 1e-3
DURATION = 0.05


class ToyEstimator(LeafSystem):
    """x[n+1] = 0.5 x[n] + u[n]: a discrete update with memory, like an estimator stage.
    Any difference in which sample it read at which tick shows up in its state."""

    def __init__(self, width: int, period: float = H):
        super().__init__()
        self._u = self.DeclareVectorInputPort("u", width)
        state = self.DeclareDiscreteState(width)
        self.DeclareStateOutputPort("x", state)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(0).get_value()
        discrete_state.set_value(0, 0.5 * x + self._u.Eval(context))


def signal(t):
    return np.vstack([np.sin(37.0 * t) + 1.0, np.cos(11.0 * t) - 2.0])


def simulate(builder, sinks, until=DURATION):
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(until)
    context = simulator.get_context()
    return [sink.FindLog(context) for sink in sinks]


def live_run():
    """A sensor sampled by a ZeroOrderHold feeds the estimator; both are logged."""
    builder = DiagramBuilder()
    breaks = np.linspace(0.0, 2 * DURATION, 401)
    source = builder.AddSystem(TrajectorySource(
        PiecewisePolynomial.FirstOrderHold(breaks, signal(breaks))))
    hold = builder.AddSystem(ZeroOrderHold(H, 2))
    estimator = builder.AddSystem(ToyEstimator(2))
    builder.Connect(source.get_output_port(), hold.get_input_port())
    builder.Connect(hold.get_output_port(), estimator.get_input_port())
    sensor_sink = LogVectorOutput(hold.get_output_port(), builder, H)
    estimate_sink = LogVectorOutput(estimator.get_output_port(), builder, H)
    sensor, estimate = simulate(builder, [sensor_sink, estimate_sink])
    log = Log(t=sensor.sample_times().copy(), channels={"motor_position": sensor.data().T.copy(),
                                                        "extra": 3.0 * sensor.data().T.copy()})
    return log, estimate.data().T.copy()


def replay(log, *, estimator_period=H, **kwargs):
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=log, **kwargs)
    estimator = builder.AddSystem(ToyEstimator(2, estimator_period))
    builder.Connect(playback.GetOutputPort("motor_position"), estimator.get_input_port())
    port_sink = LogVectorOutput(playback.GetOutputPort("motor_position"), builder, H)
    estimate_sink = LogVectorOutput(estimator.get_output_port(), builder, H)
    played, estimate = simulate(builder, [port_sink, estimate_sink])
    return played.data().T.copy(), estimate.data().T.copy()


def reference_estimator(u_read):
    """The toy recursion run by hand on the samples the estimator reads at each tick."""
    x = np.zeros(2)
    out = []
    for u in u_read:
        out.append(x.copy())  # the sink logs the state before the tick's update
        x = 0.5 * x + u
    return np.array(out)


def test_replay_reproduces_the_live_estimator_exactly():
    log, live_estimate = live_run()
    played, estimate = replay(log)
    assert estimate.shape == live_estimate.shape
    assert np.array_equal(estimate, live_estimate)  # sample for sample, difference 0.0
    assert np.array_equal(played, log.channels["motor_position"])  # logging it gives the log back
    # And the live estimator really read the logged sample at each tick.
    np.testing.assert_array_equal(reference_estimator(log.channels["motor_position"]),
                                  live_estimate)


def test_zero_order_hold_with_timestamp_jitter():
    log, live_estimate = live_run()
    rng = np.random.default_rng(7)
    jittered = Log(t=log.t + rng.uniform(-0.3 * H, 0.3 * H, size=log.t.size),
                   channels=dict(log.channels))
    played, estimate = replay(jittered, period=H)
    assert np.array_equal(played, log.channels["motor_position"])
    assert np.array_equal(estimate, live_estimate)


def test_skipped_sample_keeps_the_previous_one_held():
    log, _ = live_run()
    skipped = 20
    keep = np.arange(log.t.size) != skipped
    gappy = log.select(keep)
    played, estimate = replay(gappy, period=H)
    y = log.channels["motor_position"]
    expected = y.copy()
    expected[skipped] = y[skipped - 1]  # the hold: the estimator re-reads the previous sample
    np.testing.assert_array_equal(played, expected)
    np.testing.assert_array_equal(estimate, reference_estimator(expected))


def test_slower_estimator_reads_the_latest_sample():
    log, _ = live_run()
    _, estimate = replay(log, estimator_period=2 * H, period=2 * H)
    y = log.channels["motor_position"]
    # The 500 Hz estimator updates at 0, 2h, 4h, ... reading y[0], y[2], y[4], ...
    x = np.zeros(2)
    expected = []
    for k in range(y.shape[0]):
        expected.append(x.copy())
        if k % 2 == 0:
            x = 0.5 * x + y[k]
    np.testing.assert_array_equal(estimate, np.array(expected))


def test_log_time_offset_and_hold_after_the_end():
    t = 100.0 + np.arange(5) * H
    y = np.arange(5.0)[:, None] * np.ones((1, 3))
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=Log(t=t, channels={"ee_accel": y}), name="replay")
    assert playback.get_name() == "replay"
    assert playback.end_time == pytest.approx(4 * H)
    sink = LogVectorOutput(playback.GetOutputPort("ee_accel"), builder, H)
    (data,) = simulate(builder, [sink], until=8 * H)
    np.testing.assert_array_equal(data.data()[0], [0, 1, 2, 3, 4, 4, 4, 4, 4])


def test_channel_subset_and_unknown_channel():
    log, _ = live_run()
    playback = LogPlayback(log=log, channels=["extra"])
    assert [playback.get_output_port(i).get_name()
            for i in range(playback.num_output_ports())] == ["extra", "stacked"]
    assert playback.get_output_port(0).size() == 2
    assert LogPlayback(log=log).channel_names == ["motor_position", "extra"]
    with pytest.raises(DataError, match=r"'link_gyro'.*motor_position"):
        LogPlayback(log=log, channels=["link_gyro"])
    clash = Log(t=log.t, channels={"stacked": log.channels["extra"]}, meta={})
    with pytest.raises(ConfigError, match=r"a channel named 'stacked' would clash"):
        LogPlayback(log=clash)


def test_stacked_port_holds_the_channels_side_by_side():
    log, _ = live_run()
    playback = LogPlayback(log=log, channels=["extra", "motor_position"])
    context = playback.CreateDefaultContext()
    for k in (0, 3, 7):
        context.SetTime(k * H)
        np.testing.assert_array_equal(
            playback.GetOutputPort("stacked").Eval(context),
            np.concatenate([playback.GetOutputPort(name).Eval(context)
                            for name in ("extra", "motor_position")]))


def test_playback_outputs_do_not_feed_through():
    log, _ = live_run()
    playback = LogPlayback(log=log)
    assert playback.num_input_ports() == 0
    assert not playback.HasAnyDirectFeedthrough()
    context = playback.CreateDefaultContext()
    np.testing.assert_array_equal(playback.GetOutputPort("extra").Eval(context),
                                  log.channels["extra"][0])


def test_simulated_log_survives_save_load_and_replay(tmp_path):
    """The simulation's own log (every channel) goes through the npz file and the playback
    and comes back bit for bit: what a sink records on the playback is the logged value."""
    simulation = pytest.importorskip("drake_jointest.station.sim_cell")
    from drake_jointest.logs.format import load_log, save_log
    from drake_jointest.station.scenario import Scenario

    log = simulation.simulate(Scenario(duration=0.05))
    loaded = load_log(save_log(tmp_path / "sim.npz", log), required=["motor_position"])
    builder = DiagramBuilder()
    playback = AddLogPlayback(builder, log=loaded)
    assert playback.period == 1e-3  # the median period, rounded: exactly the control period
    sinks = {name: LogVectorOutput(playback.GetOutputPort(name), builder, playback.period)
             for name in loaded.channels}
    logs = simulate(builder, list(sinks.values()), until=playback.end_time)
    for (name, y), replayed in zip(loaded.channels.items(), logs):
        np.testing.assert_array_equal(replayed.sample_times(), log.t)
        np.testing.assert_array_equal(replayed.data().T, y, err_msg=name)


# ---------------------------------------------------------------- sample_grid (nominal ticks)
def test_sample_grid_of_a_clean_log_is_exact():
    t = 100.0 + np.arange(2000) * H
    grid = sample_grid(t)
    assert grid.period == H and grid.t0 == t[0] and grid.skipped == 0
    np.testing.assert_array_equal(grid.ticks, np.arange(t.size))


def test_sample_grid_recovers_ticks_and_rate_under_jitter_gaps_and_clock_offset():
    """Stamps of a 999.98 Hz clock with ±0.3 h uniform jitter and gaps of 1 and 3 samples:
    the ticks are the true indices and the period is the least-squares slope on them
    (np.polyfit as the independent solve), where the median interval is far off."""
    rng = np.random.default_rng(3)
    h_true = 1.0 / 999.98
    index = np.delete(np.arange(6000), [1000, 4000, 4001, 4002])
    t = 5.0 + index * h_true + rng.uniform(-0.3, 0.3, index.size) * h_true
    grid = sample_grid(t)
    np.testing.assert_array_equal(grid.ticks, index)
    assert grid.skipped == 4 and grid.max_offset < 0.31
    slope, _ = np.polyfit(index, t - t[0], 1)
    assert grid.period == pytest.approx(slope, rel=1e-11)  # the 12-digit rounding
    assert abs(grid.period / h_true - 1.0) < 1e-5
    # The median interval misses by more than a stamp's worth over the log:
    median = np.median(np.diff(t))
    assert abs(median - h_true) * index[-1] > 0.5 * h_true


def test_sample_grid_with_a_given_period_and_refusals():
    t = np.arange(100) * H + 0.2 * H
    grid = sample_grid(t, period=H)
    np.testing.assert_array_equal(grid.ticks, np.arange(100))
    assert grid.t0 == pytest.approx(0.2 * H, abs=1e-15)
    # A period 1 % off: the stamps drift away from the ticks.
    with pytest.raises(DataError, match=r"samples? \d+ .* tick at period 0.00101 s"):
        sample_grid(t, period=1.01 * H)
    late = np.arange(20) * H
    late[10] += 0.48 * H  # 0.456 periods from its tick once t0 takes the mean offset 0.024 h
    with pytest.raises(DataError, match=r"sample 10 .* 0.456 periods from its nominal tick"):
        sample_grid(late, period=H)
    # Sampled twice as fast as the period: two samples per tick.
    with pytest.raises(DataError, match="same tick"):
        sample_grid(np.arange(10) * 0.5 * H, period=H)
    with pytest.raises(DataError, match="at least 2 samples"):
        sample_grid(np.zeros(1))


def test_repeated_time_stamp_is_refused_naming_the_sample():
    t = np.arange(6) * H
    t[3] = t[2]
    with pytest.raises(DataError, match="strictly increasing; sample 3 is not after sample 2"):
        LogPlayback(log=Log(t=t, channels={"y": np.zeros((6, 1))}), period=H)


def test_a_channel_of_the_wrong_shape_is_refused_before_drake_sees_it():
    """Drake's own check of a bad spline ends the process (SystemExit); the playback names
    the channel first."""
    from pydrake.systems.framework import DiagramBuilder

    from drake_jointest.logs.playback import AddLogPlayback

    t = np.arange(100) * 1e-3
    for bad in (np.zeros((99, 6)), np.zeros(100)):
        with pytest.raises(DataError, match=r"LogPlayback: log: channel 'motor_position' must "
                                            r"have shape \(T=100, width\)"):
            AddLogPlayback(DiagramBuilder(), log=Log(t=t, channels={"motor_position": bad}))
    with pytest.raises(DataError, match=r"strictly increasing; sample 1 is not after sample 0"):
        AddLogPlayback(DiagramBuilder(), log=Log(t=t[::-1].copy(),
                                                 channels={"motor_position": np.zeros((100, 6))}))


def test_estimator_helpers_refuse_before_adding_and_warm_start_after_initialize():
    """A refused Add* leaves the builder as it was; the (config, notes) of
    configure_for_log is named; warm_start before Simulator.Initialize (the sensors read
    zeros) is refused instead of settling the stages on zeros; a bad warm-start sample names
    its port."""
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_jointest.estimators.idk import SensorMount
    from drake_jointest.estimators.load_side import (
        AddLoadSideEstimatorCore,
        EstimatorConfig,
        LoadSideEstimatorCore,
    )

    config = EstimatorConfig().with_accel_mount(SensorMount(body="link_6", xyz=[0.1, 0, 0.05]))
    builder = DiagramBuilder()
    wrong = builder.AddSystem(ConstantVectorSource(np.zeros(14)))
    with pytest.raises(ConfigError, match=r"has 15 values; the port .* has 14"):
        AddLoadSideEstimatorCore(builder, config=config, time_step=1e-3,
                                 sensors=wrong.get_output_port())
    assert len(builder.GetSystems()) == 1
    with pytest.raises(TypeError, match=r"configure_for_log returns \(config, notes\)"):
        AddLoadSideEstimatorCore(builder, config=(config, []), time_step=1e-3,
                                 sensors=wrong.get_output_port())
    zeros = builder.AddSystem(ConstantVectorSource(np.zeros(15)))
    core = AddLoadSideEstimatorCore(builder, config=config, time_step=1e-3,
                                    sensors=zeros.get_output_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    with pytest.raises(ConfigError, match=r"call it after Simulator.Initialize\(\)"):
        core.warm_start(core.GetMyMutableContextFromRoot(context))
    with pytest.raises(ConfigError, match=r"sample's 'motor_position' has 5 entries, expected 6"):
        core.warm_start(core.GetMyMutableContextFromRoot(context),
                        {"motor_position": np.zeros(5), "motor_torque": np.zeros(6),
                         "ee_accel": [0, 0, 9.81]})
    with pytest.raises(ConfigError, match=r"has no \['ee_accel'\]"):
        LoadSideEstimatorCore(config=config, time_step=1e-3).stack(
            {"motor_position": np.zeros(6), "motor_torque": np.zeros(6)})
