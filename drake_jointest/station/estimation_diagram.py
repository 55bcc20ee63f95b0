"""Diagram factories: the same load-side estimator next to the simulated robot or on a log.

In the spirit of ``MakeHardwareStation(..., hardware=...)``: :func:`MakeEstimationDiagram`
builds the estimator of :mod:`drake_jointest.estimators.load_side` and connects it to a source chosen by
``source`` — ``"sim"``, the simulated robot cell of :mod:`drake_jointest.station.sim_cell`, or
``"log"``, a :class:`~drake_jointest.logs.playback.LogPlayback` exporting the same sensor-bus
port names. :func:`run_estimation` runs either and returns the estimates on the sensor sample
times (each output shifted back by its latency, so row k is the estimate for sample k).

Replaying a log (:func:`estimate_from_log`, :func:`log_sample_grid`): the estimator ticks at
the log's *nominal* rate, the playback holds each sample from its time stamp to the next one,
and row k of the result is the output of the tick that first saw sample k (its nearest tick,
:class:`~drake_jointest.logs.playback.SampleGrid`). So jittered stamps land on their nominal
ticks (the estimator sees exactly the samples of a clean log) and a skipped sample leaves one
tick that re-reads the previous sample, with every later sample on its own tick. The rate:

1. ``rate_hz`` given by the caller (the stamps must fit it);
2. else the rate the log declares, ``meta["control_rate_hz"]`` (the simulator samples its
   logs on the control clock), else the fastest ``meta["rates"]`` entry of the played
   channels — used when the median interval is one such period and the stamps fit it
   (every sample within 0.45 periods of a tick of its own): a declared rate can be wrong for
   a log decimated, resampled or recorded elsewhere;
3. else a least-squares fit of the stamps (rounded to 12 significant digits: exactly 1e-3 s
   for a clean 1 kHz log, so the live-vs-replay round trip stays exact). The median interval
   is no nominal rate: under ±0.2 ms jitter the ticks would drift off the stamps.

What the source declares completes the estimator configuration
(:func:`configure_for_log`, :func:`configure_for_scenario`): the accelerometer mount (a
log's ``meta["accel_mount"]``, a scenario's nominal ``sensors.ee_accel`` pose) unless the
configuration gives one, and the robot model.
"""

from __future__ import annotations

import dataclasses as dc
import math
from collections.abc import Sequence
from typing import Callable, Optional

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import Gain, LogVectorOutput, Multiplexer, VectorLogSink

from drake_jointest.estimators.idk import SensorMount
from drake_jointest.estimators.load_side import (
    DESIRED_ACCELERATION_PORT,
    AddLoadSideEstimatorCore,
    EstimatorConfig,
    LoadSideEstimatorCore,
    estimator_input_ports,
    required_sensor_ports,
)
from drake_jointest.logs.format import Log
from drake_jointest.logs.playback import (
    STACKED_PORT,
    AddLogPlayback,
    SampleGrid,
    sample_grid,
)
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.station.scenario import Scenario
from drake_jointest.station.sim_cell import (
    AddSimulatedCell,
    SetInitialState,
    collect_log,
    sample_count,
)
from drake_jointest.validation import ConfigError, DataError

#: Estimator outputs returned by :func:`run_estimation` by default (one sink on the
#: estimator's ``estimates`` vector; a caller may ask for fewer with ``outputs``).
LOGGED_OUTPUTS = ("q_rough", "v_rough", "a_estimate", "q_estimate", "v_estimate",
                  "kkf_covariance", "kkf_innovation", "kkf_noise_covariance",
                  "kkf_measurement_valid", "idk_residual", "idk_singular", "idk_valid",
                  "rough_valid", "idk_gated", "accel_saturated")
#: Sink samples held at once when the diagram has no continuous state: the run advances in
#: chunks of this many ticks and moves each chunk into the preallocated outputs, so the sink
#: costs O(chunk) memory instead of a second copy of every output of the whole log (720 B per
#: sample for the 6-joint estimator's 90 values).
SINK_CHUNK_SAMPLES = 4096


@dc.dataclass
class EstimationHandles:
    """What :func:`MakeEstimationDiagram` built."""

    source: str
    #: The fused estimator (its stacked ``sensors`` input, its ``estimates`` output; see
    #: :class:`~drake_jointest.estimators.load_side.LoadSideEstimator` for named ports).
    estimator: LoadSideEstimatorCore
    #: The sink on the estimator's ``estimates`` port (split by ``estimator.output_slices``).
    logger: VectorLogSink
    time_step: float
    #: The sensor sample fed to :meth:`LoadSideEstimatorCore.warm_start` (log source), or
    #: None (simulation source: evaluated from the initialised context).
    first_sample: Optional[dict[str, np.ndarray]] = None
    #: Simulation source: the simulation's own handles (drake_jointest.station.sim_cell).
    simulation: object = None
    #: Log source: the playback system.
    playback: object = None
    #: Log source: the log's samples on the estimator's tick grid.
    grid: Optional[SampleGrid] = None


def _mount_text(mount: SensorMount) -> str:
    return (f"body {mount.body}, xyz {[round(x, 6) for x in mount.xyz]} m, "
            f"rpy {[round(x, 6) for x in mount.rpy]} rad")


def log_accel_mount(log: Log) -> Optional[SensorMount]:
    """The accelerometer mount a log declares (``meta["accel_mount"]``), or None."""
    record = log.meta.get("accel_mount")
    return None if record is None else SensorMount.from_meta(record)


def _declared_drives(record: dict) -> DriveParameters:
    try:
        drives = DriveParameters(**record)
    except TypeError as e:
        raise ConfigError(f"meta['nominal_drives'] is not a drive parameter record ({e})") \
            from None
    drives.validate("meta['nominal_drives']")
    return drives


def _with_declared_drives(config: EstimatorConfig, declared: DriveParameters
                          ) -> EstimatorConfig:
    """``config`` over the source's ``declared`` nominal drives: those when the config gives
    none, the fields its partial ``rough.drives`` leaves out otherwise."""
    given = config.rough.drives
    if given is None:
        return config.with_drives(declared)
    return config if given.is_complete else config.with_drives(given.over(declared))


def configure_for_log(config: EstimatorConfig, log: Log, *, adopt_model: bool = True
                      ) -> tuple[EstimatorConfig, list[str]]:
    """``config`` completed from what ``log`` declares, and one line per thing worth saying.

    The nominal drives: ``config.rough.drives`` when given, else the log's
    ``meta["nominal_drives"]`` (what the robot's integrator declares), else the model's
    drives.yaml; a field ``config.rough.drives`` leaves out is the log's (or the model's).
    The accelerometer mount: ``config.idk.accel`` when given (a disagreement with the log's
    ``meta["accel_mount"]`` is said), else the log's; ConfigError when neither has one. The
    model: the log's ``meta["model"]`` replaces ``config.model`` when ``adopt_model``
    (said), else a different one is refused.
    """
    notes = []
    model = log.meta.get("model")
    if model and model != config.model:
        if not adopt_model:
            raise ConfigError(f"the log is of model {model!r} but the estimator config's model "
                              f"is {config.model!r}")
        config = config.with_model(model)
    if log.meta.get("nominal_drives") is not None:
        config = _with_declared_drives(config, _declared_drives(log.meta["nominal_drives"]))
    declared = log_accel_mount(log)
    if config.idk.accel is None:
        if declared is None:
            raise ConfigError("the log declares no accelerometer mount (meta['accel_mount']) "
                              "and the estimator config gives none: set idk.accel (body, "
                              "xyz, rpy) in --config")
        config = config.with_accel_mount(declared)
    elif declared is not None and config.idk.accel.differs_from(declared):
        notes.append(f"the estimator config's accelerometer mount "
                     f"({_mount_text(config.idk.accel)}) overrides the log's "
                     f"({_mount_text(declared)})")
    kkf = config.kkf
    unused = [name for name in ("x1", "P1", "Q", "R") if getattr(kkf, name)]
    if kkf.initial == "static" and unused:
        verb = "is" if len(unused) == 1 else "are"
        notes.append(f"kkf.{', kkf.'.join(unused)} {verb} not used: kkf.initial is 'static' "
                     f"(the KKF starts from the log's static period); set it to 'config' to "
                     f"use {'it' if len(unused) == 1 else 'them'}")
    config.validate("estimator")
    return config, notes


def configure_for_scenario(config: EstimatorConfig, scenario: Scenario) -> EstimatorConfig:
    """``config`` for the robot of ``scenario``: its model, its nominal drives (when the
    scenario overrides the model's drives.yaml) and, unless ``config`` gives one, its
    nominal accelerometer mount. No truth value of the scenario is read."""
    config = config.with_model(scenario.robot.model)
    if scenario.robot.drives is not None:
        config = _with_declared_drives(config, scenario.nominal_drives)
    if config.idk.accel is None:
        config = config.with_accel_mount(scenario.nominal_accel_mount())
    config.validate("estimator")
    return config


def _log_outputs(builder: DiagramBuilder, estimator: LoadSideEstimatorCore,
                 time_step: float) -> VectorLogSink:
    sink = LogVectorOutput(estimator.GetOutputPort("estimates"), builder,
                           publish_period=time_step)
    sink.set_name("log_estimates")
    return sink


def _log_sensor_ports(log: Log, config: EstimatorConfig) -> list[str]:
    channels = list(estimator_input_ports(config))
    if DESIRED_ACCELERATION_PORT in channels and DESIRED_ACCELERATION_PORT not in log.channels:
        raise DataError("the estimator config uses the desired motor acceleration "
                        "(rough.use_desired_acceleration) but the log has no channel "
                        f"{DESIRED_ACCELERATION_PORT!r}; channels: {sorted(log.channels)}")
    for name in channels:
        log.channel(name)  # DataError naming a missing channel
    return channels


def log_sample_grid(log: Log, *, channels: Optional[list[str]] = None,
                    rate_hz: Optional[float] = None) -> SampleGrid:
    """The tick grid a replay of ``log`` runs on (rules in the module docstring);
    ``channels``: the played channels whose ``meta["rates"]`` may declare the rate."""
    if rate_hz is not None:
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError(f"rate_hz must be positive and finite, got {rate_hz!r}")
        return sample_grid(log.t, period=1.0 / rate_hz)
    declared = [log.meta.get("control_rate_hz")]
    rates = log.meta.get("rates") or {}
    played = [rates[c] for c in (channels or []) if c in rates]
    declared.append(max(played) if played else None)
    median = log.sample_period if log.t.shape[0] > 1 else math.nan
    for rate in declared:
        # A declared rate must be the rows' rate: a log decimated after recording keeps its
        # meta but would otherwise replay with a held sample on every other tick.
        if (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0
                and round(median * rate) == 1):
            try:
                return sample_grid(log.t, period=1.0 / float(rate))
            except DataError:
                continue  # the stamps contradict the declared rate: fit them instead
    return sample_grid(log.t)


def MakeEstimationDiagram(*, config: EstimatorConfig, source: str, log: Log | None = None,
                          scenario: Scenario | None = None, prefilter: bool = True,
                          rate_hz: Optional[float] = None
                          ) -> tuple[Diagram, EstimationHandles]:
    """Builds the estimator fed by ``source`` = "sim" (``scenario``) or "log" (``log``,
    replayed on :func:`log_sample_grid` with ``rate_hz``). ``config`` is completed from the
    source (:func:`configure_for_log`, :func:`configure_for_scenario`). The estimator is the
    fused core (one stacked input, one ``estimates`` output, logged by a sink): a log's
    playback feeds it its ``stacked`` port, the simulated sensors a Multiplexer. Its values
    are those of :class:`LoadSideEstimator`, ~1 µs a tick cheaper (no named-port split)."""
    builder = DiagramBuilder()
    grid = None
    if source == "log":
        if log is None:
            raise ConfigError("source 'log' needs a log")
        config, _ = configure_for_log(config, log)
        channels = _log_sensor_ports(log, config)
        # The filter, lag and IDK coefficients depend on the period: a clean 1 kHz log runs
        # the estimator at exactly the live 1e-3 s, so the round trip is exact.
        grid = log_sample_grid(log, channels=channels, rate_hz=rate_hz)
        playback = AddLogPlayback(builder, log=log, channels=channels, period=grid.period,
                                  timestamp_tolerance=0.5 * grid.period,
                                  log_time_at_zero=grid.t0)
        time_step = grid.period
        sensors = playback.GetOutputPort(STACKED_PORT)
        first = {name: log.channels[name][0] for name in channels}
        sim_handles = None
    elif source == "sim":
        if scenario is None:
            raise ConfigError("source 'sim' needs a scenario")
        config = configure_for_scenario(config, scenario)
        sim_handles = AddSimulatedCell(builder, scenario=scenario)
        time_step = sim_handles.log_period
        ports = dict(sim_handles.sensors.ports)
        if config.rough.use_desired_acceleration:
            ports[DESIRED_ACCELERATION_PORT] = _motor_acceleration_desired(builder, sim_handles)
        sensors = _stacked_sensors(builder, ports, required_sensor_ports(config, ports))
        playback, first = None, None
    else:
        raise ConfigError(f"source must be 'sim' or 'log', got {source!r}")
    estimator = AddLoadSideEstimatorCore(builder, config=config, time_step=time_step,
                                         sensors=sensors, prefilter=prefilter)
    logger = _log_outputs(builder, estimator, time_step)
    diagram = builder.Build()
    diagram.set_name(f"estimation_from_{source}")
    return diagram, EstimationHandles(source=source, estimator=estimator, logger=logger,
                                      time_step=time_step, first_sample=first,
                                      simulation=sim_handles, playback=playback, grid=grid)


def _stacked_sensors(builder: DiagramBuilder, ports: dict[str, OutputPort],
                     names: Sequence[str]) -> OutputPort:
    """The sensor-bus ``ports`` named ``names`` stacked in that order (a Multiplexer)."""
    stack = builder.AddNamedSystem("sensor_stack", Multiplexer([ports[n].size() for n in names]))
    for i, name in enumerate(names):
        builder.Connect(ports[name], stack.get_input_port(i))
    return stack.get_output_port()


def _motor_acceleration_desired(builder: DiagramBuilder, sim_handles) -> OutputPort:
    """q̈_md = N̂ q̈_d from the trajectory source (what eq. 3 may use in place of q̈_m), with the
    nominal gear ratio (what the controller knows)."""
    N = np.asarray(sim_handles.scenario.nominal_drives.gear_ratio, dtype=float)
    gain = builder.AddNamedSystem(DESIRED_ACCELERATION_PORT, Gain(N))
    builder.Connect(sim_handles.trajectory_source.GetOutputPort("a_desired"),
                    gain.get_input_port())
    return gain.get_output_port()


@dc.dataclass
class EstimationRun:
    """Estimator outputs on the sensor sample times ``t`` (row k: estimate for sample k)."""

    t: np.ndarray
    outputs: dict[str, np.ndarray]
    latency_ticks: dict[str, int]
    #: The simulation log (simulation source only).
    log: Optional[Log] = None
    #: Log source: the tick grid the estimator ran on (row k is the output of the tick
    #: ``grid.ticks[k]``; the period is ``grid.period``).
    grid: Optional[SampleGrid] = None


def _advance_points(t_end: float, *, time_step: float, chunked: bool,
                    progress: bool) -> list[float]:
    """The times :func:`run_estimation` advances to. With continuous state the stops are those
    of the plain run (20 with a progress report, else one): an integrator's steps end at
    each stop, so other stops would change the simulated robot. A discrete-only diagram takes
    the same ticks whatever the stops, so it stops every :data:`SINK_CHUNK_SAMPLES` ticks."""
    if not chunked:
        count = 20 if progress else 1
        return [t_end * i / count for i in range(1, count + 1)]
    ticks = int(math.floor(t_end / time_step + 1e-9))
    return [min(k * time_step, t_end) for k in range(SINK_CHUNK_SAMPLES, ticks,
                                                       SINK_CHUNK_SAMPLES)] + [t_end]


def run_estimation(diagram: Diagram, handles: EstimationHandles, *, num_samples: int,
                   progress: Optional[Callable[[float, float], None]] = None,
                   outputs: Optional[Sequence[str]] = None,
                   float32_outputs: Sequence[str] = ()) -> EstimationRun:
    """Runs ``diagram`` over ``num_samples`` sensor samples (plus the pipeline latency) and
    returns the ``outputs`` (names of the estimator's outputs; default
    :data:`LOGGED_OUTPUTS`) aligned to the samples, each an array allocated once: float64,
    float32 for the names in ``float32_outputs`` (diagnostics, at half the memory)."""
    estimator = handles.estimator
    names = LOGGED_OUTPUTS if outputs is None else tuple(outputs)
    unknown = [name for name in names if name not in estimator.output_slices]
    if unknown:
        raise ConfigError(f"unknown estimator outputs {unknown}; choose from "
                          f"{list(estimator.output_slices)}")
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if handles.source == "sim":
        SetInitialState(diagram, context, handles.simulation)
    simulator.Initialize()
    estimator.warm_start(estimator.GetMyMutableContextFromRoot(context), handles.first_sample)
    t_end = estimator.run_time(num_samples)
    chunked = context.num_continuous_states() == 0
    stops = _advance_points(t_end, time_step=handles.time_step, chunked=chunked,
                            progress=progress is not None)
    # The sink's storage at its final (chunk) size up front: a growing VectorLog doubles its
    # capacity (up to 2x the samples, and a copy of all of them at each doubling).
    ticks = int(math.floor(t_end / handles.time_step + 1e-9))
    capacity = (min(SINK_CHUNK_SAMPLES, ticks) if chunked else ticks) + 2
    sink = handles.logger.FindMutableLog(context)
    sink.Reserve(capacity)
    lag = {name: estimator.latency_ticks[name] for name in names}
    values = {name: np.empty((num_samples, estimator.output_slices[name].stop
                              - estimator.output_slices[name].start),
                             dtype=np.float32 if name in float32_outputs else np.float64)
              for name in names}
    t = np.empty(num_samples)
    consumed = 0  # sink samples (published ticks, from t = 0) moved into ``values`` so far
    reported = -1
    for stop in stops:
        simulator.AdvanceTo(stop)
        data, times = sink.data(), sink.sample_times()
        m = times.shape[0]
        end = min(consumed + m, num_samples)
        if end > consumed:
            t[consumed:end] = times[:end - consumed]
        estimator.copy_published(data, first_tick=consumed, into=values)
        consumed += m
        sink.Clear()
        if stop < stops[-1]:  # the diagram outlives the run (see estimate_from_log)
            sink.Reserve(capacity)
        if progress is not None:
            percent = int(100 * min(stop, t_end) / t_end)
            if not chunked or percent // 5 > reported:
                reported = percent // 5
                progress(min(context.get_time(), t_end), t_end)
    for name in names:
        if consumed < num_samples + lag[name]:
            raise RuntimeError(f"estimator output {name!r} has {consumed} samples, expected "
                               f"{num_samples + lag[name]}: advance to run_time()")
    sim_log = (collect_log(handles.simulation, context, num_samples=num_samples)
               if handles.source == "sim" else None)
    return EstimationRun(t=t, outputs=values, latency_ticks=dict(estimator.latency_ticks),
                         log=sim_log)


def estimate_from_log(log: Log, config: EstimatorConfig, *, prefilter: bool = True,
                      rate_hz: Optional[float] = None,
                      progress: Optional[Callable[[float, float], None]] = None,
                      outputs: Optional[Sequence[str]] = None,
                      float32_outputs: Sequence[str] = ()) -> EstimationRun:
    """Replays ``log`` through the causal estimator at its nominal rate (module docstring;
    ``rate_hz`` overrides it); row k of each of ``outputs`` (default
    :data:`LOGGED_OUTPUTS`; ``float32_outputs`` of them in float32) is the estimate for
    sample k, from the tick that first saw it. ``run.grid`` says which tick that was."""
    diagram, handles = MakeEstimationDiagram(config=config, source="log", log=log,
                                             prefilter=prefilter, rate_hz=rate_hz)
    grid = handles.grid
    run = run_estimation(diagram, handles, num_samples=grid.num_ticks, progress=progress,
                         outputs=outputs, float32_outputs=float32_outputs)
    # The playback's copy of the log, before any reindexing: pydrake keeps the diagram (it
    # holds Python systems) until the process ends, so its samples are freed by hand.
    handles.playback.release()
    del diagram, handles
    if grid.skipped:
        run.outputs = {name: value[grid.ticks] for name, value in run.outputs.items()}
    run.t = log.t.copy()
    run.grid = grid
    return run


def simulate_with_estimator(scenario: Scenario, config: EstimatorConfig, *,
                            prefilter: bool = True,
                            progress: Optional[Callable[[float, float], None]] = None
                            ) -> EstimationRun:
    """Simulates ``scenario`` with the estimator running live next to the robot."""
    diagram, handles = MakeEstimationDiagram(config=config, source="sim", scenario=scenario,
                                             prefilter=prefilter)
    num_samples = sample_count(scenario.end_time, period=handles.time_step)
    return run_estimation(diagram, handles, num_samples=num_samples, progress=progress)
