"""The simulation scenario: robot, sensors, trajectory, controller, duration and seed.

A scenario describes the *true* robot as the nominal model plus errors: ``robot`` and
``sensors`` hold the nominal (data-sheet, CAD) values that the controller and every estimator
use, ``robot.errors`` and ``sensors.errors`` how the simulated truth differs from them, and
``distribution`` where a randomized robot's errors are drawn from (:func:`randomized`).

Two scenarios are shipped in ``scenarios/`` (Chen & Tomizuka 2014 §V-B: the FANUC M-16iB/20
on the 10 cm square at 1 m/s): ``ideal``, the estimator's twin (no errors; for derivation
checks and unit tests), and ``realistic``, one robot drawn from the distribution and frozen
in the file (the default of the commands). Loaded with :func:`load_scenario` (a name or a
file; unknown keys are refused) and validated field by field.

No ``from __future__ import annotations`` here: ``yaml_load_typed`` needs real annotations.
"""

import dataclasses as dc
import os
import typing
from pathlib import Path
from typing import Optional

import numpy as np

from drake_jointest.config import load_config, shipped_or_file
from drake_jointest.control.controller import ControllerConfig
from drake_jointest.control.trajectory import CalibrationMoveConfig, SquarePathConfig
from drake_jointest.estimators.idk import SensorMount
from drake_jointest.plant import errors as plant_errors
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.plant.elastic import RobotConfig
from drake_jointest.plant.errors import PlantErrorDistribution, draw_plant_errors
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.sensors import errors as sensor_errors
from drake_jointest.sensors.config import SensorsConfig
from drake_jointest.sensors.errors import SensorErrorDistribution, draw_sensor_errors
from drake_jointest.validation import ConfigError, require_positive

#: The folder of the shipped scenario files.
SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"
#: The shipped scenarios, by name (``scenarios/NAME.yaml``).
SCENARIOS = ("ideal", "realistic", "realistic_imu")
#: What the commands simulate when given no ``--scenario``.
DEFAULT_SCENARIO = "realistic"


@dc.dataclass
class ErrorDistribution:
    """Where a randomized robot's errors are drawn from (sources: docs/error_models_*.md)."""

    plant: PlantErrorDistribution = dc.field(default_factory=PlantErrorDistribution)
    sensors: SensorErrorDistribution = dc.field(default_factory=SensorErrorDistribution)

    def validate(self, prefix: str = "distribution") -> None:
        self.plant.validate(f"{prefix}.plant")
        self.sensors.validate(f"{prefix}.sensors")


@dc.dataclass
class Scenario:
    """One simulated run. ``seed`` seeds every random source (it is the sensors' seed; leave
    ``sensors.seed`` unset). ``duration`` None runs the whole trajectory."""

    #: What a file of this schema is called in messages (config.config_kind).
    CONFIG_KIND: typing.ClassVar[str] = "scenario"

    robot: RobotConfig = dc.field(default_factory=RobotConfig)
    sensors: SensorsConfig = dc.field(default_factory=SensorsConfig)
    trajectory: SquarePathConfig = dc.field(default_factory=SquarePathConfig)
    controller: ControllerConfig = dc.field(default_factory=ControllerConfig)
    #: The error distribution of a randomized robot of this scenario (:func:`randomized`).
    distribution: ErrorDistribution = dc.field(default_factory=ErrorDistribution)
    #: Simulated time [s]; None = the trajectory's duration.
    duration: Optional[float] = None
    seed: int = 0

    def validate(self, prefix: str = "") -> None:
        p = f"{prefix}." if prefix else ""
        self.robot.validate(f"{p}robot")
        n = MakeRigidRobot(self.robot.model).num_joints
        self.robot.resolved_drives().validate(f"{p}robot.drives", num_joints=n)
        self.robot.errors.validate(f"{p}robot.errors", n)
        self.distribution.validate(f"{p}distribution")
        self.sensors.validate(f"{p}sensors")
        self.trajectory.validate(f"{p}trajectory")
        self.controller.validate(f"{p}controller", num_joints=n)
        if self.duration is not None:
            require_positive(f"{p}duration", self.duration)
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError(f"{p}seed must be a non-negative integer, got {self.seed!r}")
        if self.sensors.seed not in (0, self.seed):
            raise ConfigError(f"{p}sensors.seed = {self.sensors.seed!r}: set the seed once, "
                              f"as {p}seed (= {self.seed!r})")
        # The controller samples the encoders; both run on the plant's clock.
        h_plant = self.robot.time_step
        for field, rate in ((f"{p}controller.rate_hz", self.controller.rate_hz),
                            (f"{p}sensors.encoder.rate_hz", self.sensors.encoder.rate_hz)):
            ratio = 1.0 / (rate * h_plant)
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ConfigError(f"{field} = {rate!r}: its period must be a whole multiple of "
                                  f"{p}robot.time_step = {h_plant!r}")
        if self.sensors.encoder.rate_hz != self.controller.rate_hz:
            raise ConfigError(f"{p}sensors.encoder.rate_hz = {self.sensors.encoder.rate_hz!r} "
                              f"must equal {p}controller.rate_hz = {self.controller.rate_hz!r} "
                              f"(the controller reads the encoders)")

    @property
    def num_joints(self) -> int:
        return MakeRigidRobot(self.robot.model).num_joints

    @property
    def nominal_drives(self) -> DriveParameters:
        """The drive model the controller and the estimators know (``robot.drives`` or the
        model's drives.yaml); the truth is :meth:`RobotConfig.true_drives`."""
        return self.robot.resolved_drives()

    def truth_record(self) -> dict:
        """How the simulated robot differs from the nominal one, as a simulated log records
        it in ``meta["truth"]`` (for checking only: no estimator reads it). Keys of
        :func:`drake_jointest.plant.errors.truth_record` and
        :func:`drake_jointest.sensors.errors.truth_record` (``accel_mount`` {``xyz_m``,
        ``rpy_rad``}, ``accel_delay_s``, ``accel_bias_m_s2``, ``accel_scale``,
        ``stiffness_nm_rad``, ``damping_nms_rad``, ...)."""
        return {**plant_errors.truth_record(self.nominal_drives, self.robot.errors),
                # The simulated accelerometer reads the discrete plant's acceleration of the
                # last step: one step behind the encoders (a simulation artefact, in the key).
                **sensor_errors.truth_record(self.sensors, self.sensors.errors,
                                             acceleration_lag_s=self.robot.time_step)}

    def nominal_accel_mount(self) -> SensorMount:
        """Where the integrator says the end-effector accelerometer is (``sensors.ee_accel``'s
        body and pose): what a log records and an estimator assumes."""
        a = self.sensors.ee_accel
        return SensorMount(body=a.body, xyz=list(a.xyz), rpy=list(a.rpy))

    @property
    def sensors_seeded(self) -> SensorsConfig:
        """``sensors`` with the scenario seed."""
        return dc.replace(self.sensors, seed=self.seed)

    def with_calibration_move(self, move: "CalibrationMoveConfig | None" = None) -> "Scenario":
        """This scenario with ``move`` (the default move of a 6-DOF arm when None) appended to
        its path (:class:`~drake_jointest.control.trajectory.CalibrationMoveConfig`): the same
        robot, sensors and noise seed, a log for ``calibrate``."""
        move = CalibrationMoveConfig.default() if move is None else move
        out = dc.replace(self, trajectory=dc.replace(self.trajectory, calibration_move=move))
        out.validate()
        return out

    @property
    def end_time(self) -> float:
        return self.trajectory.duration if self.duration is None else self.duration


def scenario_name(name_or_file: str | os.PathLike) -> str:
    """What a report calls the scenario: the shipped name, or the file's stem."""
    text = str(name_or_file)
    return text if text in SCENARIOS else Path(text).stem


def load_scenario(name_or_file: str | os.PathLike) -> Scenario:
    """Loads and validates a shipped scenario (by name: :data:`SCENARIOS`) or a scenario YAML
    file (ConfigError names the field and value)."""
    return load_config(Scenario, filename=shipped_or_file(
        name_or_file, folder=SCENARIOS_DIR, names=SCENARIOS, kind="scenario"))


def default_scenario() -> Scenario:
    """The shipped :data:`DEFAULT_SCENARIO` (``realistic``)."""
    return load_scenario(DEFAULT_SCENARIO)


def randomized(scenario: Scenario, *, robot_seed: int) -> Scenario:
    """``scenario`` with a robot drawn from ``scenario.distribution``: its plant and sensor
    errors replaced by a draw seeded by ``robot_seed`` (same seed, same robot). The nominal
    model, the trajectory, the controller and the noise ``seed`` are kept."""
    if not (isinstance(robot_seed, int) and robot_seed >= 0):
        raise ConfigError(f"robot_seed must be a non-negative integer, got {robot_seed!r}")
    n = scenario.num_joints
    # Independent streams for the plant and the sensors from the one robot seed.
    plant_seed, sensor_seed = (int(np.random.SeedSequence([robot_seed, k]).generate_state(1)[0])
                               for k in (0, 1))
    robot = dc.replace(scenario.robot, errors=draw_plant_errors(
        scenario.distribution.plant, num_joints=n, seed=plant_seed))
    # The torque errors scale with the motors' ratings: the distribution's own list, else
    # the model's drives (rated_torque of its drives.yaml).
    distribution = scenario.distribution.sensors
    rated = None
    if not distribution.rated_torque_nm:
        rated = scenario.nominal_drives.rated_torque
        if not rated:
            raise ConfigError(f"distribution.sensors.rated_torque_nm is [] and the drives of "
                              f"model {scenario.robot.model!r} give no rated_torque: list the "
                              f"motors' rated torques [N m] in one of them")
    sensors = dc.replace(scenario.sensors, errors=draw_sensor_errors(
        distribution, num_joints=n, seed=sensor_seed, rated_torque_nm=rated))
    return dc.replace(scenario, robot=robot, sensors=sensors)

