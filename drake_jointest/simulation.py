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

import dataclasses as dc
import math
import sys
from typing import Callable, Optional

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, OutputPort
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from drake_jointest.config import dump_config
from drake_jointest.control.controller import AddMotorSideController, MotorSideController
from drake_jointest.control.source import AddJointTrajectorySource, JointTrajectorySource
from drake_jointest.control.trajectory import JointTrajectory, MakeSquarePathTrajectory
from drake_jointest.logs.format import DEFAULT_UNITS, Log, make_meta
from drake_jointest.plant.elastic import AddElasticRobot, ElasticRobot
from drake_jointest.plant.rigid import MakeRigidRobot, RigidRobot
from drake_jointest.scenario import Scenario
from drake_jointest.sensors import AddSensors, SensorBus

#: Ground-truth ports of the elastic robot that are logged (docs/conventions.md).
GROUND_TRUTH_PORTS = ("q_load", "v_load", "a_load", "q_motor", "v_motor", "tcp_pose",
                      "tcp_velocity", "tcp_acceleration")
#: Units of the extra channels of a simulation log.
EXTRA_UNITS = {"q_desired": "rad", "v_desired": "rad/s", "a_desired": "rad/s^2",
               "q_motor_desired": "rad", "v_motor_desired": "rad/s",
               "a_motor_desired": "rad/s^2", "motor_torque_command": "N*m"}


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
    #: logged channel name -> its log sink (one sample per ``log_period``). The ground truth
    #: is logged as the truth sampler's raw plant sample (``truth_logger``) and mapped to its
    #: channels by :func:`collect_log`.
    loggers: dict[str, VectorLogSink]
    #: The sink of ``robot.truth``'s ``sample`` port ([q; v; v̇] of the plant).
    truth_logger: VectorLogSink
    #: channel name -> sampling rate of the underlying signal [Hz].
    rates: dict[str, float]
    log_period: float


def _log(builder: DiagramBuilder, name: str, port: OutputPort, period: float
         ) -> VectorLogSink:
    sink = LogVectorOutput(port, builder, publish_period=period)
    sink.set_name(f"log_{name}")
    return sink


def AddSimulatedCell(builder: DiagramBuilder, scenario: Scenario, *,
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

    loggers: dict[str, VectorLogSink] = {}
    rates: dict[str, float] = {}
    s = scenario.sensors
    sensor_rates = {"motor_position": s.encoder.rate_hz, "motor_torque": s.torque.rate_hz,
                    "ee_accel": s.ee_accel.rate_hz, "link_gyro": s.link_imus.rate_hz,
                    "link_accel": s.link_imus.rate_hz}
    for name, port in sensors.ports.items():
        loggers[name] = _log(builder, name, port, h)
        rates[name] = sensor_rates[name]
    truth_logger = _log(builder, "truth_sample", robot.truth.GetOutputPort("sample"), h)
    for name in GROUND_TRUTH_PORTS:
        rates[name] = 1.0 / scenario.robot.time_step
    for name in ("q_desired", "v_desired", "a_desired"):
        loggers[name] = _log(builder, name, source.GetOutputPort(name), h)
        rates[name] = scenario.controller.rate_hz
    loggers["motor_torque_command"] = _log(builder, "motor_torque_command", torque, h)
    for name in ("q_motor_desired", "v_motor_desired", "a_motor_desired",
                 "motor_torque_command"):
        rates[name] = scenario.controller.rate_hz
    return SimulationHandles(
        scenario=scenario, rigid=rigid, trajectory=trajectory, robot=robot,
        trajectory_source=source, controller=controller, sensors=sensors, loggers=loggers,
        truth_logger=truth_logger, rates=rates, log_period=h)


def MakeSimulationDiagram(scenario: Scenario, **hooks) -> tuple[Diagram, SimulationHandles]:
    """Builds the closed-loop simulation of ``scenario`` (see :func:`AddSimulatedCell`, whose
    keyword-only ``hooks`` it passes on)."""
    builder = DiagramBuilder()
    handles = AddSimulatedCell(builder, scenario, **hooks)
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
    """The log sinks' data as a Log on the common sample times (the first ``num_samples``
    samples, or all)."""
    sinks = {**handles.loggers, "": handles.truth_logger}
    data = {name: sink.FindLog(context) for name, sink in sinks.items()}
    t = data[""].sample_times()
    T = t.size if num_samples is None else int(num_samples)
    if not 0 < T <= t.size:
        raise ValueError(f"num_samples = {num_samples!r} must lie in [1, {t.size}]")
    for name, log in data.items():
        if log.num_samples() != t.size or not np.array_equal(log.sample_times(), t):
            raise RuntimeError(f"log sink {name or 'truth_sample'!r} is not aligned with "
                               f"the others")
    channels = {name: log.data()[:, :T].T.copy() for name, log in data.items() if name}
    # The ground truth: the sampler's own output maps, applied to every logged sample.
    truth = handles.robot.truth.values(data[""].data()[:, :T].T)
    channels.update({name: truth[name] for name in GROUND_TRUTH_PORTS})
    # The controller's motor reference for each desired sample: the desired channel at t_k
    # holds trajectory sample min(k, last), and so does the controller's table (its
    # motor_reference state holds it one tick later): θ_d, N q̇_d, N q̈_d (q̈_md of eq. 3).
    n = handles.rigid.num_joints
    table = handles.controller.table.motor_reference
    k = np.minimum(np.rint(t[:T] / handles.log_period).astype(int), len(table) - 1)
    motor = table[k]
    channels["q_motor_desired"] = motor[:, :n].copy()
    channels["v_motor_desired"] = motor[:, n:2 * n].copy()
    channels["a_motor_desired"] = motor[:, 2 * n:].copy()
    scenario = handles.scenario
    units = {name: {**DEFAULT_UNITS, **EXTRA_UNITS}.get(name, "") for name in channels}
    meta = make_meta(units=units, rates=dict(handles.rates), model=scenario.robot.model,
                     config=dump_config(scenario), source="simulation",
                     control_rate_hz=scenario.controller.rate_hz,
                     plant_time_step=scenario.robot.time_step,
                     gear_ratio=list(handles.robot.drives.gear_ratio),
                     joints=[j.name() for j in handles.rigid.joints])
    return Log(t=t[:T].copy(), channels=channels, meta=meta)


def simulate(scenario: Scenario, *,
             progress: Optional[Callable[[float, float], None]] = None,
             trajectory: Optional[JointTrajectory] = None,
             reference_offset: Optional[np.ndarray] = None) -> Log:
    """Simulates ``scenario`` and returns its log (t strictly increasing, channels (T, w)).

    ``progress(t, t_end)`` is called about every 5 % of simulated time; ``trajectory`` and
    ``reference_offset``: see :func:`AddSimulatedCell`.
    """
    diagram, handles = MakeSimulationDiagram(scenario, trajectory=trajectory,
                                             reference_offset=reference_offset)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    SetInitialState(diagram, context, handles)
    simulator.Initialize()
    t_end = scenario.end_time
    # Finish on the last log tick, so every channel has its sample there.
    h = handles.log_period
    t_end = math.floor(t_end / h + 1e-9) * h
    chunks = 20 if progress is not None else 1
    for i in range(1, chunks + 1):
        simulator.AdvanceTo(t_end * i / chunks)
        if progress is not None:
            progress(context.get_time(), t_end)
    return collect_log(handles, context)


def print_progress(t: float, t_end: float) -> None:
    """A ``progress`` callback that draws a one-line bar on stderr."""
    frac = 0.0 if t_end <= 0 else min(1.0, t / t_end)
    bar = "#" * int(30 * frac)
    sys.stderr.write(f"\rsimulating {bar:<30} {t:6.3f} / {t_end:.3f} s")
    if frac >= 1.0:
        sys.stderr.write("\n")
    sys.stderr.flush()
