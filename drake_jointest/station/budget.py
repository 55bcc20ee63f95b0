"""What a run will need, estimated before it starts, and the refusal of what cannot fit.

A scenario such as ``final_hold: 1e9``, ``max_speed: 1e-9``, ``time_step: 1e-9`` or
``--duration 1e9`` is valid field by field but asks for terabytes or years; without this check
it ends in an allocation traceback, or in a progress bar that never moves. :func:`run_budget`
turns the scenario into sample counts and those into bytes and seconds with the costs below;
:func:`check_budget` refuses, in one line with the numbers and the limit, a run above
:class:`ResourceLimits` (raisable with ``--max-memory-gb`` / ``DRAKE_JOINTEST_MAX_MEMORY_GB``
and ``--max-hours`` / ``DRAKE_JOINTEST_MAX_HOURS``).

The costs were measured on the realistic FANUC scenario (6 joints, 1 kHz, 106 logged doubles
per sample), peak RSS and CPU time of ``simulate`` in a fresh process, differences between
runs so that the fixed cost of the process drops out (the machine was shared, so CPU time,
not wall time; the figures are rounded up):

* log: 1.54 KB per sample for 106 doubles (848 B): the sink's copy plus the collected log,
  :data:`LOG_COPIES` = 2 copies of ``8 * width`` bytes;
* trajectory: 882 B per sample of the joint trajectory (sampled on the control clock over
  the whole path, whatever ``duration`` is), 13 µs of CPU per sample (inverse kinematics);
* simulation: 0.11 ms of CPU per plant step;
* estimation (``estimate`` of the nominal methods on 5.5, 30 and 120 s logs: peak RSS 326,
  372 and 520-563 MB, CPU 2.5, 5.4 and 12.9 s): 1.7-1.9 KB and 0.09 ms per sample, rounded up
  to 2 KB and 0.1 ms; ``demo`` runs them twice (with the -Unc variants). ``estimate`` itself
  now grows 0.80 KB per sample (bench) (it writes one group of methods at a time, EM runs joint by
  joint, its diagnostics are float32); 2 KB stays the bound for ``demo``, ``ilc`` and the
  sweep, which hold every method's estimates at once.
* ``imu-demo`` (the 2-DOF gimbal, :func:`imu_run_budget`): 10 s against 60 s simulated, peak
  RSS 473 and 486 MB, CPU 18.8 and 19.9 s: 0.26 MB and 22 ms per simulated second.
"""

import dataclasses as dc
import math
import os
from typing import Optional, Sequence

from drake_jointest.station.scenario import Scenario
from drake_jointest.validation import ConfigError

#: Memory of the Python process with pydrake and the models loaded, before any run [bytes].
BASE_BYTES = 350e6
#: Copies of each logged sample held at the peak (the sink's buffer and the collected log).
LOG_COPIES = 2
#: Bytes per joint-trajectory sample per double it holds (measured 882 B for 28 doubles).
TRAJECTORY_BYTES_PER_DOUBLE = 32.0
#: CPU seconds per joint-trajectory sample (inverse kinematics of the path).
TRAJECTORY_SECONDS_PER_SAMPLE = 13e-6
#: CPU seconds per plant step of the simulated cell (all sensors, the controller).
SIMULATION_SECONDS_PER_STEP = 0.11e-3
#: Bytes and CPU seconds per log sample of one pass of the nominal estimation methods.
ESTIMATION_BYTES_PER_SAMPLE = 2.0e3
ESTIMATION_SECONDS_PER_SAMPLE = 0.1e-3

#: Bytes and CPU seconds per simulated second of the gimbal experiment (``imu-demo``), and
#: its fixed memory.
IMU_BYTES_PER_SECOND = 0.3e6
IMU_SECONDS_PER_SECOND = 25e-3
IMU_BASE_BYTES = 480e6

#: The environment variables that raise (or lower) the limits.
MEMORY_ENV = "DRAKE_JOINTEST_MAX_MEMORY_GB"
HOURS_ENV = "DRAKE_JOINTEST_MAX_HOURS"
#: Default run-time limit [h]: a run estimated longer is refused unless the user raises it.
DEFAULT_MAX_HOURS = 12.0
#: Default memory limit: this fraction of the machine's physical memory.
DEFAULT_MEMORY_FRACTION = 0.8


def physical_memory_bytes() -> Optional[float]:
    """The machine's physical memory, or None where the OS does not say."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


@dc.dataclass(frozen=True)
class ResourceLimits:
    """The largest run accepted: bytes of memory and hours of CPU."""

    max_memory_gb: float
    max_hours: float

    def validate(self, prefix: str = "") -> None:
        for name, value in (("max_memory_gb", self.max_memory_gb),
                            ("max_hours", self.max_hours)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{prefix}{name} must be positive and finite, got {value!r}")


def _from_env(name: str, default: float) -> float:
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{name}={text!r} must be a number") from None
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name}={text!r} must be positive and finite")
    return value


def resource_limits(*, max_memory_gb: Optional[float] = None,
                    max_hours: Optional[float] = None) -> ResourceLimits:
    """The limits: the arguments where given, else the environment variables, else the
    defaults (:data:`DEFAULT_MEMORY_FRACTION` of physical memory, :data:`DEFAULT_MAX_HOURS`)."""
    physical = physical_memory_bytes()
    default_gb = DEFAULT_MEMORY_FRACTION * physical / 1e9 if physical else 16.0
    limits = ResourceLimits(
        max_memory_gb=max_memory_gb if max_memory_gb is not None
        else _from_env(MEMORY_ENV, default_gb),
        max_hours=max_hours if max_hours is not None else _from_env(HOURS_ENV,
                                                                    DEFAULT_MAX_HOURS))
    limits.validate("--")
    return limits


def log_width(scenario: Scenario) -> int:
    """Doubles per logged sample of the simulated cell: per joint the encoder and torque
    readings, the desired q, v, a, the torque command, the truth q, v, a, q_m, v_m and the
    motor reference q, v, a (14 per joint); the accelerometer (3), the TCP pose (7), velocity
    and acceleration (6 + 6); and accelerometer and gyro (6) per link IMU."""
    n = scenario.num_joints
    return 14 * n + 3 + 7 + 6 + 6 + 6 * len(scenario.sensors.link_imus.imus)


@dc.dataclass(frozen=True)
class RunBudget:
    """What a run needs: samples and the resulting bytes (peak) and CPU seconds."""

    log_samples: float
    trajectory_samples: float
    plant_steps: float
    bytes: float
    seconds: float
    #: Simulations run one after the other (the counts above are per simulation).
    simulations: float = 1.0

    def summary(self) -> str:
        return f"{self.counts()}: about {_gb(self.bytes)} of memory and " \
               f"{_duration(self.seconds)} of CPU"

    def counts(self) -> str:
        runs = f"{self.simulations:.3g} simulations of " if self.simulations != 1 else ""
        return (f"{runs}{self.log_samples:.3g} log samples, {self.trajectory_samples:.3g} "
                f"trajectory samples, {self.plant_steps:.3g} plant steps")


def _gb(value: float) -> str:
    return f"{value / 1e9:.3g} GB"


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.3g} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.3g} min"
    if seconds < 2 * 86400 * 365:
        return f"{seconds / 3600:.3g} h"
    return f"{seconds / (86400 * 365):.3g} years"


def run_budget(scenario: Scenario, *, simulations: int = 1,
               estimation_passes: int = 0) -> RunBudget:
    """The memory and CPU time that ``simulations`` runs of ``scenario`` (one at a time)
    need, then ``estimation_passes`` passes of the nominal estimation methods over a log
    (floats: a request of 1e15 samples is estimated, not allocated)."""
    h = float(scenario.robot.time_step)
    log_period = 1.0 / float(scenario.controller.rate_hz)
    log_samples = math.floor(scenario.end_time / log_period + 1e-9) + 1.0
    # The joint trajectory is sampled on the control clock over the whole path (sim_cell.py).
    trajectory_samples = scenario.trajectory.duration / log_period + 1.0
    plant_steps = scenario.end_time / h
    n = scenario.num_joints
    width = log_width(scenario)
    nbytes = (BASE_BYTES + log_samples * 8.0 * width * LOG_COPIES
              + trajectory_samples * TRAJECTORY_BYTES_PER_DOUBLE * (10 + 3 * n)
              + estimation_passes * log_samples * ESTIMATION_BYTES_PER_SAMPLE)
    seconds = (simulations * (trajectory_samples * TRAJECTORY_SECONDS_PER_SAMPLE
                              + plant_steps * SIMULATION_SECONDS_PER_STEP)
               + estimation_passes * log_samples * ESTIMATION_SECONDS_PER_SAMPLE)
    return RunBudget(log_samples=log_samples, trajectory_samples=trajectory_samples,
                     plant_steps=plant_steps, bytes=nbytes, seconds=seconds,
                     simulations=float(simulations))


def ilc_budget(scenario: Scenario, *, trials: int, learners: Sequence[str]) -> RunBudget:
    """The memory and CPU time of ``ilc``: trial 0 is simulated once and shared by the
    learners, then each learner simulates trials 1 .. trials-1; the ``estimate`` learner
    estimates every trial's log (one pass each, one at a time), and trial 0's log is held
    beside the current trial's."""
    learners = list(learners)
    simulations = 1 + len(learners) * max(int(trials) - 1, 0)
    passes = int(trials) if "estimate" in learners else 0
    one = run_budget(scenario, simulations=simulations, estimation_passes=min(passes, 1))
    held_log = one.log_samples * 8.0 * log_width(scenario)
    extra_seconds = (passes - min(passes, 1)) * one.log_samples * ESTIMATION_SECONDS_PER_SAMPLE
    return dc.replace(one, bytes=one.bytes + held_log, seconds=one.seconds + extra_seconds)


def estimation_budget(num_samples: float, *, passes: int = 1) -> RunBudget:
    """The memory and CPU time of ``passes`` passes of the nominal estimation methods over
    a log of ``num_samples`` samples (the log itself already loaded)."""
    return RunBudget(log_samples=num_samples, trajectory_samples=0.0, plant_steps=0.0,
                     bytes=BASE_BYTES + passes * num_samples * ESTIMATION_BYTES_PER_SAMPLE,
                     seconds=passes * num_samples * ESTIMATION_SECONDS_PER_SAMPLE)


def imu_run_budget(duration_s: float, *, rate_hz: float = 75.0) -> RunBudget:
    """The memory and CPU time of the gimbal experiment over ``duration_s`` simulated
    seconds (sensors at ``rate_hz``)."""
    samples = duration_s * rate_hz + 1.0
    return RunBudget(log_samples=samples, trajectory_samples=duration_s * 100.0 + 1.0,
                     plant_steps=samples,
                     bytes=IMU_BASE_BYTES + duration_s * IMU_BYTES_PER_SECOND,
                     seconds=duration_s * IMU_SECONDS_PER_SECOND)


#: What a refusal suggests for a scenario run.
SCENARIO_HINT = "--duration, trajectory.final_hold, a larger robot.time_step"


def check_budget(budget: RunBudget, limits: ResourceLimits, *,
                 shorten: str = SCENARIO_HINT) -> RunBudget:
    """Returns ``budget`` if it fits ``limits``; else ConfigError in one line with the
    numbers, the limit, what to shorten and how to raise the limit."""
    if budget.bytes > limits.max_memory_gb * 1e9:
        raise ConfigError(
            f"this run needs about {_gb(budget.bytes)} of memory ({budget.counts()}), more "
            f"than the limit of {limits.max_memory_gb:.3g} GB: shorten it ({shorten}) or raise "
            f"the limit with --max-memory-gb or {MEMORY_ENV}")
    if budget.seconds > limits.max_hours * 3600.0:
        raise ConfigError(
            f"this run needs about {_duration(budget.seconds)} of CPU ({budget.counts()}), "
            f"more than the limit of {limits.max_hours:.3g} h: shorten it ({shorten}) or raise "
            f"the limit with --max-hours or {HOURS_ENV}")
    return budget
