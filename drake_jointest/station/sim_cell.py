"""The simulated robot cell: trajectory → motor-side controller → elastic robot → sensors.

:func:`MakeSimulationDiagram` builds the diagram (with a log sink on every sensor bus port,
the ground truth, the desired trajectory and the controller's motor reference);
:func:`simulate` runs it and returns a :class:`~drake_jointest.logs.format.Log`.

Timing (the contract of ``drake_jointest.logs.playback``): every sink records at tick t_k the
value that any discrete update at t_k reads. All systems here are discrete on the control
clock (or a multiple of it), so the log is sampled at the control rate; slower sensors (the
link IMUs) appear zero-order held, and ``meta["rates"]`` gives each channel's true rate.
"""

from __future__ import annotations

import collections
import dataclasses as dc
import math
import sys
from typing import Callable, Optional

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from drake_jointest.config import dump_config
from drake_jointest.control.controller import (
    AddMotorSideController,
    MotorSideController,
)
from drake_jointest.control.source import (
    AddJointTrajectorySource,
    JointTrajectorySource,
)
from drake_jointest.control.trajectory import JointTrajectory, MakeSquarePathTrajectory
from drake_jointest.logs.format import DEFAULT_UNITS, Log, make_meta
from drake_jointest.plant.elastic import AddElasticRobot, ElasticRobot
from drake_jointest.plant.rigid import MakeRigidRobot, RigidRobot
from drake_jointest.sensors import AddSensors, SensorBus
from drake_jointest.station.scenario import Scenario
from drake_jointest.validation import ConfigError

#: Ground-truth ports of the elastic robot that are logged (docs/conventions.md).
GROUND_TRUTH_PORTS = ("q_load", "v_load", "a_load", "q_motor", "v_motor", "tcp_pose",
                      "tcp_velocity", "tcp_acceleration")
#: Units of the extra channels of a simulation log.
EXTRA_UNITS = {"q_desired": "rad", "v_desired": "rad/s", "a_desired": "rad/s^2",
               "q_motor_desired": "rad", "v_motor_desired": "rad/s",
               "motor_acceleration_desired": "rad/s^2", "motor_torque_command": "N*m"}


@dc.dataclass
class SimulationHandles:
    """What :func:`AddSimulatedCell` built (all systems belong to the diagram)."""

    scenario: Scenario
    rigid: RigidRobot
    trajectory: JointTrajectory
    robot: ElasticRobot
    trajectory_source: JointTrajectorySource
    controller: MotorSideController
    sensors: SensorBus
    #: The log sink (one sample per ``log_period``) of every logged port, stacked by one
    #: Multiplexer (one publish per tick): ``log_columns`` gives each port's rows in it.
    #: "truth_sample" is the plant's sample [q; v; v̇] (``robot.truth_sample``), mapped to
    #: the ground-truth channels by :func:`collect_log`; the desired and motor-reference
    #: channels are known in advance and come from the trajectory and the controller's
    #: table there.
    logger: VectorLogSink
    log_columns: dict[str, slice]
    #: channel name -> sampling rate of the underlying signal [Hz].
    rates: dict[str, float]
    log_period: float


def _log(builder: DiagramBuilder, ports: dict[str, OutputPort], period: float
         ) -> tuple[VectorLogSink, dict[str, slice]]:
    """One sink of all ``ports`` stacked, and each port's rows in it."""
    sizes = [port.size() for port in ports.values()]
    mux = builder.AddNamedSystem("log_mux", Multiplexer(sizes))
    columns, start = {}, 0
    for i, (name, port) in enumerate(ports.items()):
        builder.Connect(port, mux.get_input_port(i))
        columns[name] = slice(start, start + sizes[i])
        start += sizes[i]
    sink = LogVectorOutput(mux.get_output_port(), builder, publish_period=period)
    sink.set_name("log")
    return sink, columns


def AddSimulatedCell(builder: DiagramBuilder, *, scenario: Scenario,
                     trajectory: Optional[JointTrajectory] = None,
                     reference_offset: Optional[np.ndarray] = None,
                     controller_torque_input: bool = False) -> SimulationHandles:
    """Adds the closed-loop robot cell of ``scenario`` (trajectory, controller, elastic robot,
    sensors, log sinks) to ``builder`` and returns its handles; the sensor bus ports are
    ``handles.sensors.ports``.

    Hooks for closed-loop experiments (see MotorSideController): ``trajectory`` reuses an
    already solved square path of this scenario (skips the IK), ``reference_offset`` (T, n)
    is a load-side offset added to the controller's reference (an ILC input), and
    ``controller_torque_input`` leaves the controller's ``torque_correction`` input port
    for the caller to connect.

    The controller precomputes its reference and feed-forward over the trajectory (it is known
    in advance; see MotorSideController) and reads the encoders; the encoders sample
    ``robot.motor_angle``, the plant state that Drake's accelerometer reads at the same tick.

    Raises ConfigError (naming the field) for invalid values, an unreachable path or a path
    outside the joint limits, before anything is simulated.
    """
    scenario.validate()
    handles = _add_cell(builder, scenario, trajectory=trajectory,
                        reference_offset=reference_offset,
                        controller_torque_input=controller_torque_input)
    # Drake refuses duplicate names only at Build, by ending the process: say it here.
    counts = collections.Counter(system.get_name() for system in builder.GetSystems())
    clash = sorted(name for name, count in counts.items() if count > 1)
    if clash:
        raise ConfigError(f"the builder already has systems named {clash}, which the "
                          f"simulated cell uses; build the cell in a builder without them")
    return handles


def _add_cell(builder: DiagramBuilder, scenario: Scenario, *,
              trajectory: Optional[JointTrajectory], reference_offset: Optional[np.ndarray],
              controller_torque_input: bool) -> SimulationHandles:
    """:func:`AddSimulatedCell`'s systems."""
    rigid = MakeRigidRobot(scenario.robot.model)
    h = 1.0 / scenario.controller.rate_hz
    if trajectory is None:
        trajectory = MakeSquarePathTrajectory(scenario.trajectory, robot=rigid, time_step=h)

    robot = AddElasticRobot(builder, config=scenario.robot, name="robot")
    source = AddJointTrajectorySource(builder, trajectory=trajectory, name="trajectory")
    controller = AddMotorSideController(builder, robot=rigid, drives=scenario.nominal_drives,
                                        config=scenario.controller, q_nominal=trajectory.q[0],
                                        trajectory=trajectory,
                                        reference_offset=reference_offset,
                                        torque_input=controller_torque_input,
                                        name="controller")
    torque = controller.GetOutputPort("motor_torque")
    sensors = AddSensors(builder, plant=robot.plant, config=scenario.sensors_seeded,
                         q_motor=robot.motor_angle, motor_torque=torque)
    builder.Connect(sensors.ports["motor_position"], controller.GetInputPort("motor_position"))
    builder.Connect(torque, robot.motor_torque_input)

    rates: dict[str, float] = {}
    s = scenario.sensors
    # The accelerometer's own clock (819.2 Hz for the ADIS16400) when it has one: its samples
    # are held on the 1 kHz bus, so the bus rate would overstate the channel's bandwidth.
    accel_rate = s.errors.ee_accel.device_rate_hz or s.ee_accel.rate_hz
    sensor_rates = {"motor_position": s.encoder.rate_hz, "motor_torque": s.torque.rate_hz,
                    "ee_accel": accel_rate, "link_gyro": s.link_imus.rate_hz,
                    "link_accel": s.link_imus.rate_hz}
    for name in sensors.ports:
        rates[name] = sensor_rates[name]
    for name in GROUND_TRUTH_PORTS:
        rates[name] = 1.0 / scenario.robot.time_step
    for name in ("q_desired", "v_desired", "a_desired", "q_motor_desired", "v_motor_desired",
                 "motor_acceleration_desired", "motor_torque_command"):
        rates[name] = scenario.controller.rate_hz
    logger, columns = _log(builder, {**sensors.ports, "motor_torque_command": torque,
                                     "truth_sample": robot.truth_sample}, h)
    return SimulationHandles(
        scenario=scenario, rigid=rigid, trajectory=trajectory, robot=robot,
        trajectory_source=source, controller=controller, sensors=sensors, logger=logger,
        log_columns=columns, rates=rates, log_period=h)


def MakeSimulationDiagram(scenario: Scenario, **hooks) -> tuple[Diagram, SimulationHandles]:
    """Builds the closed-loop simulation of ``scenario`` (see :func:`AddSimulatedCell`, whose
    keyword-only ``hooks`` it passes on)."""
    builder = DiagramBuilder()
    handles = AddSimulatedCell(builder, scenario=scenario, **hooks)
    diagram = builder.Build()
    diagram.set_name("simulation")
    return diagram, handles


def SetInitialState(diagram: Diagram, context: Context, handles: SimulationHandles) -> None:
    """Puts the robot at rest in static equilibrium at the trajectory's first sample (call it
    before ``Simulator.Initialize``, whose initialization events sample this state)."""
    robot = handles.robot
    q_l = handles.trajectory.q[0]
    q_m, _ = robot.static_equilibrium(q_l)
    robot.set_state(robot.plant.GetMyMutableContextFromRoot(context), q_load=q_l, q_motor=q_m)


def collect_log(handles: SimulationHandles, context: Context, *,
                num_samples: Optional[int] = None) -> Log:
    """The log sink's data as a Log on its sample times (the first ``num_samples`` samples,
    or all)."""
    log = handles.logger.FindLog(context)
    t = log.sample_times()
    T = t.size if num_samples is None else int(num_samples)
    if not 0 < T <= t.size:
        raise ValueError(f"num_samples = {num_samples!r} must lie in [1, {t.size}]")
    data = log.data()[:, :T]
    # The desired trajectory and the controller's motor reference at t_k: trajectory sample
    # min(k, last), what the trajectory source outputs at t_k and the controller's table row
    # of that tick (its motor_reference state holds it one tick later): q_d, q̇_d, q̈_d and
    # θ_d, N q̇_d, N q̈_d (q̈_md of eq. 3).
    k = np.rint(t[:T] / handles.log_period).astype(int)
    desired = handles.trajectory
    channels = {name: data[rows].T.copy() for name, rows in handles.log_columns.items()
                if name in handles.sensors.ports}
    for name, values in (("q_desired", desired.q), ("v_desired", desired.v),
                         ("a_desired", desired.a)):
        channels[name] = values[np.minimum(k, len(values) - 1)].copy()
    channels["motor_torque_command"] = data[handles.log_columns["motor_torque_command"]].T.copy()
    # The ground truth: the truth system's output maps, applied to every logged sample.
    truth = handles.robot.truth.values(data[handles.log_columns["truth_sample"]].T)
    channels.update({name: truth[name] for name in GROUND_TRUTH_PORTS})
    n = handles.rigid.num_joints
    table = handles.controller.table.motor_reference
    motor = table[np.minimum(k, len(table) - 1)]
    channels["q_motor_desired"] = motor[:, :n].copy()
    channels["v_motor_desired"] = motor[:, n:2 * n].copy()
    channels["motor_acceleration_desired"] = motor[:, 2 * n:].copy()
    scenario = handles.scenario
    units = {name: {**DEFAULT_UNITS, **EXTRA_UNITS}.get(name, "") for name in channels}
    meta = make_meta(units=units, rates=dict(handles.rates), model=scenario.robot.model,
                     config=dump_config(scenario), source="simulation",
                     accel_mount=scenario.nominal_accel_mount().as_meta(),
                     nominal_drives=dc.asdict(scenario.nominal_drives),
                     truth=scenario.truth_record(),
                     control_rate_hz=scenario.controller.rate_hz,
                     plant_time_step=scenario.robot.time_step,
                     joints=[j.name() for j in handles.rigid.joints])
    return Log(t=t[:T].copy(), channels=channels, meta=meta)


def simulate(scenario: Scenario, *,
             progress: Optional[Callable[[float, float], None]] = None,
             trajectory: Optional[JointTrajectory] = None,
             reference_offset: Optional[np.ndarray] = None) -> Log:
    """Simulates ``scenario`` and returns its log (t strictly increasing, channels (T, w)).

    ``progress(t, t_end)`` is called every 5 % of simulated time, and at least every simulated
    second (a long run shows progress from its first second); ``trajectory`` and
    ``reference_offset``: see :func:`AddSimulatedCell`.
    """
    diagram, handles = MakeSimulationDiagram(scenario, trajectory=trajectory,
                                             reference_offset=reference_offset)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    SetInitialState(diagram, context, handles)
    simulator.Initialize()
    # Finish on the last log tick, so every channel has its sample there.
    num_samples = sample_count(scenario.end_time, period=handles.log_period)
    t_end = (num_samples - 1) * handles.log_period
    # The sink at its final size up front (a growing VectorLog doubles and copies).
    handles.logger.FindMutableLog(context).Reserve(num_samples + 1)
    chunks = max(20, math.ceil(t_end)) if progress is not None else 1
    for i in range(1, chunks + 1):
        simulator.AdvanceTo(t_end * i / chunks)
        if progress is not None:
            progress(context.get_time(), t_end)
    return collect_log(handles, context)


def sample_count(end_time: float, *, period: float) -> int:
    """The samples a run of ``end_time`` seconds logs at ``period``: t = 0, h, ..., ≤ end_time."""
    return int(math.floor(end_time / period + 1e-9)) + 1


def print_progress(t: float, t_end: float) -> None:
    """A ``progress`` callback that draws a one-line bar on stderr."""
    frac = 0.0 if t_end <= 0 else min(1.0, t / t_end)
    bar = "#" * int(30 * frac)
    sys.stderr.write(f"\rsimulating {bar:<30} {t:6.3f} / {t_end:.3f} s")
    if frac >= 1.0:
        sys.stderr.write("\n")
    sys.stderr.flush()
