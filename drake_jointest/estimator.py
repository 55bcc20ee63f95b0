"""The causal load-side estimator of Chen & Tomizuka (2014) as one block in a user's diagram.

:func:`AddLoadSideEstimator` wires, from the sensor-bus ports of any source (the simulated
robot, a :class:`~drake_jointest.logs.playback.LogPlayback`, or a user's hardware interface):

    motor_position, motor_torque ─▶ [100 Hz low-pass] ─▶ MotorSideRoughEstimator (eq. 3)
                                                           │ q̂_l°, q̂̇_l°
    ee_accel ─▶ [100 Hz low-pass] ─▶ [1-tick delay] ─▶ InverseDifferentialKinematics (eq. 12-16)
                                                           │ q̂̈_l
                          q̂_l° ─▶ [1-tick delay] ─▶ KinematicKalmanFilterBank (eq. 19, 24-25)
                                                           │ q̂_l, q̂̇_l

§V-B of the paper applies the 100 Hz causal low-pass "to the raw signals"; filtering the raw
encoder and torque signals (rather than q̂_l°) also means every filter starts from a valid
sensor sample. Every stage is a discrete system whose outputs are state, so each adds one
sample period of latency; the two delays keep the signals that meet in a stage from the same
sensor sample (otherwise q̂̈_l would reach the KKF one sample later than q̂_l°, a velocity
error of q̈·Δt). :attr:`LoadSideEstimator.latency_ticks` says, per output, how many sample
periods after a sensor sample its estimate appears.

The estimator assumes the robot is at rest before its first sample (Remark 1: the data start
with a static period): :meth:`LoadSideEstimator.warm_start` settles every stage on the first
sample, so nothing rings up from zero initial state.
"""

import dataclasses as dc
import typing
from collections.abc import Mapping

import numpy as np
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort
from pydrake.systems.primitives import ZeroOrderHold

from drake_jointest.estimators.conditioning import (AddDiscreteLowPassFilter,
                                                     DiscreteLowPassFilter)
from drake_jointest.estimators.idk import (AddInverseDifferentialKinematics, IdkConfig,
                                           InverseDifferentialKinematics)
from drake_jointest.estimators.kkf import (AddKinematicKalmanFilterBank, KinematicKalmanFilterBank,
                                           KkfConfig)
from drake_jointest.estimators.rough import (AddMotorSideRoughEstimator, MotorSideRoughEstimator,
                                             RoughEstimatorConfig)
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.validation import ConfigError, require_nonnegative, require_positive


@dc.dataclass
class PrefilterConfig:
    """A Butterworth low-pass on the raw signals (§V-B); ``cutoff_hz`` 0 turns it off."""

    cutoff_hz: float = 100.0
    order: int = 2

    def validate(self, prefix: str = "prefilter") -> None:
        require_nonnegative(f"{prefix}.cutoff_hz", self.cutoff_hz)
        if not (isinstance(self.order, int) and 1 <= self.order <= 8):
            raise ConfigError(f"{prefix}.order must be an integer in 1..8, got {self.order!r}")


@dc.dataclass
class EmConfig:
    """Offline EM settings (§III-B-1, eq. 23)."""

    max_iterations: int = 50
    #: Stop when the log-likelihood increment is below this (absolute, nats).
    tolerance: float = 1e-3
    #: Diagonal Q: the full-Q EM of the paper is not identifiable from y alone (see em_fit).
    diagonal_q: bool = False

    def validate(self, prefix: str = "em") -> None:
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 0):
            raise ConfigError(f"{prefix}.max_iterations must be an integer >= 0, got "
                              f"{self.max_iterations!r}")
        require_nonnegative(f"{prefix}.tolerance", self.tolerance)


@dc.dataclass
class EstimatorConfig:
    """Every setting of the load-side estimator (paper 1, §V-B defaults)."""

    #: The robot model (short name or path); rough.model and idk.model must name it too.
    model: str = "fanuc_m16ib20"
    #: The nominal friction law has the robot model's form (tanh with v_s = 0.02 rad/s at
    #: the link, RobotConfig.friction_velocity_scale).
    rough: RoughEstimatorConfig = dc.field(
        default_factory=lambda: RoughEstimatorConfig(coulomb_link_velocity_scale=0.02))
    idk: IdkConfig = dc.field(default_factory=IdkConfig)
    #: The online filter bank: adaptive Q, R with N_Q = N_R = 500 (KKF-Online).
    kkf: KkfConfig = dc.field(default_factory=KkfConfig)
    #: Causal low-pass on the raw signals for the online estimator (100 Hz in the paper).
    online_prefilter: PrefilterConfig = dc.field(default_factory=PrefilterConfig)
    #: Zero-phase low-pass on f_a and q̂_l° for KKF-Offline (30 Hz in the paper).
    offline_prefilter: PrefilterConfig = dc.field(
        default_factory=lambda: PrefilterConfig(cutoff_hz=30.0))
    em: EmConfig = dc.field(default_factory=EmConfig)
    #: The "-Unc" variants use K̂_J and D̂_J scaled by these (2x in §V-E).
    uncertainty_stiffness_scale: float = 2.0
    uncertainty_damping_scale: float = 2.0

    def validate(self, prefix: str = "estimator") -> None:
        p = f"{prefix}." if prefix else ""
        for name in ("rough", "idk"):
            sub = getattr(self, name)
            if sub.model != self.model:
                raise ConfigError(f"{p}{name}.model ({sub.model!r}) must equal {p}model "
                                  f"({self.model!r})")
        self.rough.validate(f"{p}rough")
        self.idk.validate(f"{p}idk")
        self.kkf.validate(f"{p}kkf")
        self.online_prefilter.validate(f"{p}online_prefilter")
        self.offline_prefilter.validate(f"{p}offline_prefilter")
        self.em.validate(f"{p}em")
        require_positive(f"{p}uncertainty_stiffness_scale", self.uncertainty_stiffness_scale)
        require_positive(f"{p}uncertainty_damping_scale", self.uncertainty_damping_scale)

    def with_model(self, model: str) -> "EstimatorConfig":
        """A copy whose stages all use ``model``."""
        return dc.replace(self, model=model, rough=dc.replace(self.rough, model=model),
                          idk=dc.replace(self.idk, model=model))

    def with_drives(self, drives: DriveParameters) -> "EstimatorConfig":
        """A copy whose rough estimator uses ``drives`` as its nominal model."""
        return dc.replace(self, rough=dc.replace(self.rough, drives=drives))

    def uncertain(self) -> "EstimatorConfig":
        """The "-Unc" estimator of §V-E: K̂_J, D̂_J scaled (2x by default)."""
        drives = self.rough.nominal_drives().scaled(
            stiffness=self.uncertainty_stiffness_scale, damping=self.uncertainty_damping_scale)
        return self.with_drives(drives)


#: Sensor-bus ports the estimator reads (``motor_acceleration_desired`` only when
#: ``rough.use_desired_acceleration``).
REQUIRED_PORTS = ("motor_position", "motor_torque", "ee_accel")


@dc.dataclass
class LoadSideEstimator:
    """The systems :func:`AddLoadSideEstimator` added, and their output ports."""

    config: EstimatorConfig
    time_step: float
    rough: MotorSideRoughEstimator
    idk: InverseDifferentialKinematics
    kkf: KinematicKalmanFilterBank
    #: Prefilters on the raw signals, keyed by sensor port name (empty when off).
    prefilters: dict[str, DiscreteLowPassFilter]
    #: The one-sample alignment delays (ZeroOrderHolds: a state output like every stage;
    #: Drake's DiscreteTimeDelay(1 step) would add two), keyed "ee_accel" and "q_rough".
    delays: dict[str, ZeroOrderHold]
    #: Estimator outputs: q_rough, v_rough, a_estimate, q_estimate, v_estimate, and the
    #: diagnostics kkf_covariance, kkf_innovation, idk_residual, idk_singular, rough_valid,
    #: idk_valid, kkf_measurement_valid.
    ports: dict[str, OutputPort]
    #: Per output port: sample periods from a sensor sample to its estimate on that port.
    latency_ticks: dict[str, int]

    @property
    def num_joints(self) -> int:
        return self.rough.num_joints

    def stages(self) -> list[LeafSystem]:
        """Every stage in data-flow order (the order :meth:`warm_start` settles them)."""
        return [*self.prefilters.values(), self.rough, self.delays["ee_accel"], self.idk,
                self.delays["q_rough"], self.kkf]

    def warm_start(self, root_context: Context, sample: Mapping[str, np.ndarray]) -> None:
        """Settles the stages on the sensor ``sample`` (port name → value) as if the robot had
        rested there before t = 0. The KKF is left as is: it initialises itself from the
        static period (Remark 1) and must not count settling ticks as data."""
        values = {name: np.asarray(v, dtype=float) for name, v in sample.items()}
        outputs: dict[tuple[str, int], np.ndarray] = {}  # port_key(OutputPort) -> value

        for name, port in self._inputs.items():
            outputs[port_key(port)] = values[name]
        for stage in self.stages()[:-1]:
            inputs = {i: outputs[self._sources[(stage.get_name(), i)]]
                      for i in range(stage.num_input_ports())
                      if (stage.get_name(), i) in self._sources}
            settled = settle(stage, inputs, iterations=self._settle_iterations)
            stage.GetMyMutableContextFromRoot(root_context).SetDiscreteState(
                settled.get_discrete_state())
            for k in range(stage.num_output_ports()):
                port = stage.get_output_port(k)
                outputs[port_key(port)] = port.Eval(settled)

    # Wiring bookkeeping for warm_start: (stage name, input index) -> port_key(source).
    _sources: dict = dc.field(default_factory=dict, repr=False)
    _inputs: dict = dc.field(default_factory=dict, repr=False)
    _settle_iterations: int = 3


def port_key(port: OutputPort) -> tuple[str, int]:
    """A stable key of an output port (its system's name is unique in the diagram)."""
    return port.get_system().get_name(), int(port.get_index())


def settle(system: LeafSystem, inputs: Mapping[int, np.ndarray], *,
           iterations: int) -> Context:
    """A context of ``system`` after ``iterations`` periodic updates with constant inputs."""
    context = system.CreateDefaultContext()
    for index, value in inputs.items():
        system.get_input_port(index).FixValue(context, value)
    for _ in range(iterations):
        context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context))
    return context


def AddLoadSideEstimator(builder: DiagramBuilder, *, config: EstimatorConfig, time_step: float,
                         sensor_ports: Mapping[str, OutputPort], prefilter: bool = True,
                         name: str = "estimator") -> LoadSideEstimator:
    """Adds the causal load-side estimator, reading ``sensor_ports`` (sensor-bus names).

    ``prefilter`` False skips the online low-pass (used for the offline path, which filters
    with a zero-phase filter instead). Raises ConfigError naming a missing sensor port.
    """
    config.validate("estimator")
    require_positive("estimator.time_step", time_step)
    required = list(REQUIRED_PORTS)
    if config.rough.use_desired_acceleration:
        required.append("motor_acceleration_desired")
    missing = [p for p in required if p not in sensor_ports]
    if missing:
        raise ConfigError(f"the estimator needs sensor ports {missing}; the source has "
                          f"{sorted(sensor_ports)}")
    rate = 1.0 / time_step
    rough = AddMotorSideRoughEstimator(builder, config=config.rough, time_step=time_step,
                                       name=f"{name}_rough")
    n = rough.num_joints
    idk = AddInverseDifferentialKinematics(builder, config=config.idk, time_step=time_step,
                                           name=f"{name}_idk")
    kkf = AddKinematicKalmanFilterBank(builder, num_joints=n, time_step=time_step,
                                       config=config.kkf, name=f"{name}_kkf")
    sources: dict = {}

    def connect(src: OutputPort, dst_system: LeafSystem, dst_port: str) -> None:
        dst = dst_system.GetInputPort(dst_port)
        builder.Connect(src, dst)
        sources[(dst_system.get_name(), int(dst.get_index()))] = port_key(src)

    # Raw signals, optionally low-passed (§V-B); every filter adds one tick.
    raw = {p: sensor_ports[p] for p in required}
    prefilters: dict[str, DiscreteLowPassFilter] = {}
    cutoff = config.online_prefilter.cutoff_hz if prefilter else 0.0
    signals = dict(raw)
    if cutoff > 0.0:
        for port_name, port in raw.items():
            lowpass = AddDiscreteLowPassFilter(
                builder, width=port.size(), cutoff_hz=cutoff, sample_rate_hz=rate,
                order=config.online_prefilter.order, name=f"{name}_lowpass_{port_name}")
            connect(port, lowpass, "u")
            prefilters[port_name] = lowpass
            signals[port_name] = lowpass.get_output_port()
    filter_ticks = 1 if prefilters else 0

    connect(signals["motor_position"], rough, "motor_position")
    connect(signals["motor_torque"], rough, "motor_torque")
    if config.rough.use_desired_acceleration:
        connect(signals["motor_acceleration_desired"], rough, "motor_acceleration_desired")

    # f_a must meet q̂_l° from the same sample: the rough estimator adds one tick.
    accel_delay = builder.AddNamedSystem(f"{name}_delay_ee_accel",
                                         ZeroOrderHold(time_step, 3))
    connect(signals["ee_accel"], accel_delay, "u")
    connect(rough.GetOutputPort("q_rough"), idk, "q_rough")
    connect(rough.GetOutputPort("v_rough"), idk, "v_rough")
    connect(accel_delay.get_output_port(), idk, "ee_accel")
    if idk.HasInputPort("rough_valid"):
        connect(rough.GetOutputPort("sample_valid"), idk, "rough_valid")

    # y = q̂_l° must meet u = q̂̈_l from the same sample: the IDK adds one tick.
    y_delay = builder.AddNamedSystem(f"{name}_delay_q_rough", ZeroOrderHold(time_step, n))
    connect(rough.GetOutputPort("q_rough"), y_delay, "u")
    connect(y_delay.get_output_port(), kkf, "q_rough")
    connect(idk.GetOutputPort("a_estimate"), kkf, "a_estimate")

    ports = {
        "q_rough": rough.GetOutputPort("q_rough"),
        "v_rough": rough.GetOutputPort("v_rough"),
        "a_estimate": idk.GetOutputPort("a_estimate"),
        "q_estimate": kkf.GetOutputPort("q_estimate"),
        "v_estimate": kkf.GetOutputPort("v_estimate"),
        "kkf_covariance": kkf.GetOutputPort("covariance"),
        "kkf_innovation": kkf.GetOutputPort("innovation"),
        "kkf_measurement_valid": kkf.GetOutputPort("measurement_valid"),
        "idk_residual": idk.GetOutputPort("residual"),
        "idk_singular": idk.GetOutputPort("singular"),
        "idk_valid": idk.GetOutputPort("sample_valid"),
        "rough_valid": rough.GetOutputPort("sample_valid"),
    }
    rough_ticks = filter_ticks + 1
    latency = {"q_rough": rough_ticks, "v_rough": rough_ticks, "rough_valid": rough_ticks,
               "a_estimate": rough_ticks + 1, "idk_residual": rough_ticks + 1,
               "idk_singular": rough_ticks + 1, "idk_valid": rough_ticks + 1}
    for key in ("q_estimate", "v_estimate", "kkf_covariance", "kkf_innovation",
                "kkf_measurement_valid"):
        latency[key] = rough_ticks + 2
    return LoadSideEstimator(
        config=config, time_step=float(time_step), rough=rough, idk=idk, kkf=kkf,
        prefilters=prefilters, delays={"ee_accel": accel_delay, "q_rough": y_delay},
        ports=ports, latency_ticks=latency, _sources=sources,
        _inputs={p: sensor_ports[p] for p in required})
