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
from pydrake.systems.primitives import LogVectorOutput, MatrixGain, VectorLogSink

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
    """What :func:`MakeSimulationDiagram` built (all systems belong to the diagram)."""

    scenario: Scenario
    rigid: RigidRobot
    trajectory: JointTrajectory
    robot: ElasticRobot
    trajectory_source: JointTrajectorySource
    controller: MotorSideController
    sensors: SensorBus
    #: channel name -> its log sink (one sample per ``log_period``).
    loggers: dict[str, VectorLogSink]
    #: channel name -> sampling rate of the underlying signal [Hz].
    rates: dict[str, float]
    log_period: float


def _log(builder: DiagramBuilder, loggers: dict, name: str, port: OutputPort,
         period: float) -> None:
    sink = LogVectorOutput(port, builder, publish_period=period)
    sink.set_name(f"log_{name}")
    loggers[name] = sink


def AddMotorAngles(builder: DiagramBuilder, *, robot: ElasticRobot,
                   name: str = "motor_angles") -> OutputPort:
    """q_m = N θ straight from the plant state (a stateless gain), for the encoders.

    ``robot.q_motor`` is the ground-truth sampler's output, one tick behind the plant output
    that Drake's accelerometer reads; encoders fed from it would lag the accelerometer by
    one sample. Through this gain every sensor samples the same plant state.
    """
    c = robot.coordinates
    S = np.zeros((c.num_joints, 2 * c.num_positions))
    S[np.arange(c.num_joints), c.motor_index] = c.gear_ratio
    gain = builder.AddNamedSystem(name, MatrixGain(S))
    builder.Connect(robot.plant.get_state_output_port(), gain.get_input_port())
    return gain.get_output_port()


def MakeSimulationDiagram(scenario: Scenario) -> tuple[Diagram, SimulationHandles]:
    """Builds the closed-loop simulation of ``scenario``.

    Raises ConfigError (naming the field) for invalid values, an unreachable path or a path
    outside the joint limits, before anything is simulated.
    """
    scenario.validate()
    rigid = MakeRigidRobot(scenario.robot.model)
    h = 1.0 / scenario.controller.rate_hz
    trajectory = MakeSquarePathTrajectory(scenario.trajectory, robot=rigid, time_step=h)

    builder = DiagramBuilder()
    robot = AddElasticRobot(builder, config=scenario.robot, name="robot")
    source = AddJointTrajectorySource(builder, trajectory=trajectory, name="trajectory")
    controller = AddMotorSideController(builder, robot=rigid, drives=scenario.nominal_drives,
                                        config=scenario.controller, q_nominal=trajectory.q[0],
                                        name="controller")
    torque = controller.GetOutputPort("motor_torque")
    sensors = AddSensors(builder, plant=robot.plant, config=scenario.sensors_seeded,
                         q_motor=AddMotorAngles(builder, robot=robot), motor_torque=torque)
    for name in ("q_desired", "v_desired", "a_desired"):
        builder.Connect(source.GetOutputPort(name), controller.GetInputPort(name))
    builder.Connect(sensors.ports["motor_position"], controller.GetInputPort("motor_position"))
    builder.Connect(torque, robot.motor_torque_input)

    loggers: dict[str, VectorLogSink] = {}
    rates: dict[str, float] = {}
    s = scenario.sensors
    sensor_rates = {"motor_position": s.encoder.rate_hz, "motor_torque": s.torque.rate_hz,
                    "ee_accel": s.ee_accel.rate_hz, "link_gyro": s.link_imus.rate_hz,
                    "link_accel": s.link_imus.rate_hz}
    for name, port in sensors.ports.items():
        _log(builder, loggers, name, port, h)
        rates[name] = sensor_rates[name]
    for name in GROUND_TRUTH_PORTS:
        _log(builder, loggers, name, getattr(robot, name), h)
        rates[name] = 1.0 / scenario.robot.time_step
    for name in ("q_desired", "v_desired", "a_desired"):
        _log(builder, loggers, name, source.GetOutputPort(name), h)
        rates[name] = scenario.controller.rate_hz
    _log(builder, loggers, "motor_torque_command", torque, h)
    for name in ("q_motor_desired", "v_motor_desired", "a_motor_desired",
                 "motor_torque_command"):
        rates[name] = scenario.controller.rate_hz

    diagram = builder.Build()
    diagram.set_name("simulation")
    handles = SimulationHandles(
        scenario=scenario, rigid=rigid, trajectory=trajectory, robot=robot,
        trajectory_source=source, controller=controller, sensors=sensors, loggers=loggers,
        rates=rates, log_period=h)
    return diagram, handles


def SetInitialState(diagram: Diagram, context: Context, handles: SimulationHandles) -> None:
    """Puts the robot at rest in static equilibrium at the trajectory's first sample."""
    robot = handles.robot
    q_l = handles.trajectory.q[0]
    q_m, _ = robot.static_equilibrium(q_l)
    robot.set_state(robot.plant.GetMyMutableContextFromRoot(context), q_load=q_l, q_motor=q_m)
    # The ground-truth sampler holds zeros until its first tick; sample it now so that the
    # sensors' initialization samples (and the controller's first read) see the true state.
    truth = robot.truth
    truth_context = truth.GetMyMutableContextFromRoot(context)
    truth_context.SetDiscreteState(truth.EvalUniquePeriodicDiscreteUpdate(truth_context))


def _collect(handles: SimulationHandles, context: Context) -> Log:
    """The log sinks' data as a Log on the common sample times."""
    data = {name: sink.FindLog(context) for name, sink in handles.loggers.items()}
    first = next(iter(data.values()))
    t = first.sample_times().copy()
    channels: dict[str, np.ndarray] = {}
    for name, log in data.items():
        if log.num_samples() != t.size or not np.array_equal(log.sample_times(), t):
            raise RuntimeError(f"log sink {name!r} is not aligned with the others")
        channels[name] = log.data().T.copy()
    # The controller's motor reference for each desired sample (its motor_reference state
    # holds it one tick later): θ_d, N q̇_d, N q̈_d (q̈_md of eq. 3).
    n = handles.rigid.num_joints
    controller = handles.controller
    motor = np.empty((t.size, 3 * n))
    for k, (q, v, a) in enumerate(zip(channels["q_desired"], channels["v_desired"],
                                      channels["a_desired"])):
        controller.reference(q, v, a)
        motor[k] = controller.last_reference()
    channels["q_motor_desired"] = motor[:, :n]
    channels["v_motor_desired"] = motor[:, n:2 * n]
    channels["a_motor_desired"] = motor[:, 2 * n:]
    scenario = handles.scenario
    units = {name: {**DEFAULT_UNITS, **EXTRA_UNITS}.get(name, "") for name in channels}
    meta = make_meta(units=units, rates=dict(handles.rates), model=scenario.robot.model,
                     config=dump_config(scenario), source="simulation",
                     control_rate_hz=scenario.controller.rate_hz,
                     plant_time_step=scenario.robot.time_step,
                     gear_ratio=list(handles.robot.drives.gear_ratio),
                     joints=[j.name() for j in handles.rigid.joints])
    return Log(t=t, channels=channels, meta=meta)


def simulate(scenario: Scenario, *,
             progress: Optional[Callable[[float, float], None]] = None) -> Log:
    """Simulates ``scenario`` and returns its log (t strictly increasing, channels (T, w)).

    ``progress(t, t_end)`` is called about every 5 % of simulated time.
    """
    diagram, handles = MakeSimulationDiagram(scenario)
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
    return _collect(handles, context)


def print_progress(t: float, t_end: float) -> None:
    """A ``progress`` callback that draws a one-line bar on stderr."""
    frac = 0.0 if t_end <= 0 else min(1.0, t / t_end)
    bar = "#" * int(30 * frac)
    sys.stderr.write(f"\rsimulating {bar:<30} {t:6.3f} / {t_end:.3f} s")
    if frac >= 1.0:
        sys.stderr.write("\n")
    sys.stderr.flush()
