"""What a sweep worker runs: one task (simulate → estimate → evaluate) from its JSON spec.

:func:`run_task` is the whole computation of one row group of ``results.csv``; it reads no
file (the scenario and the estimator configuration travel as YAML text in the task), so a
worker on another machine needs only the package installed. The chain is the one of
``drake-jointest demo`` (:func:`~drake_jointest.station.sim_cell.simulate`,
:func:`~drake_jointest.experiments.methods.estimate_methods`,
:func:`~drake_jointest.experiments.report.evaluate_study`): the Table I numbers have one home.
"""

from __future__ import annotations

import dataclasses as dc
import importlib
import platform
import time
import traceback
from collections.abc import Callable

from drake_jointest import __version__
from drake_jointest.config import load_config
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.calibration import calibrate_from_log
from drake_jointest.experiments.methods import (
    CALIBRATED_SUFFIX,
    UNCERTAIN_SUFFIX,
    estimate_methods,
)
from drake_jointest.experiments.report import evaluate_study
from drake_jointest.experiments.sweep_spec import apply_overrides
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.scenario import Scenario, randomized
from drake_jointest.station.sim_cell import simulate

#: The task function a sweep runs unless told otherwise (``module:function``).
DEFAULT_TASK = "drake_jointest.experiments.sweep_tasks:run_task"


def task_configs(task: dict) -> tuple[Scenario, EstimatorConfig]:
    """The simulated robot and the estimator configuration of ``task``: the base scenario
    with the grid point applied, then robot ``seed`` drawn from its distribution and ``seed``
    as the noise seed; the estimator from the nominal model only."""
    base = load_config(Scenario, data=task["scenario_yaml"])
    base = apply_overrides(base, task["params"], root="scenario")
    scenario = dc.replace(randomized(base, robot_seed=task["seed"]), seed=task["seed"])
    scenario.validate()
    estimator = load_config(EstimatorConfig, data=task["estimator_yaml"])
    estimator = apply_overrides(estimator, task["params"], root="estimator")
    return scenario, configure_for_scenario(estimator, scenario)


def run_task(task: dict) -> dict:
    """Runs ``task`` and returns its record: Table I at the stop (``tcp_rms`` per method,
    ``tcp_rms_ratio_to_motor``), with the robot's drawn errors (``truth``) for reference."""
    if task["version"] != __version__:
        raise RuntimeError(f"this worker has drake_jointest {__version__}, the task was "
                           f"planned with {task['version']}")
    scenario, config = task_configs(task)
    log = simulate(scenario)
    result = estimate_methods(log, config, methods=task["methods"],
                              calibrated_config=calibrated_configs(log, config, task["methods"]))
    report = evaluate_study(log, result.estimates, rigid=MakeRigidRobot(scenario.robot.model))
    return {"tcp_rms": report["tcp_rms"],
            "tcp_rms_ratio_to_motor": report["tcp_rms_ratio_to_motor"],
            "stop_window_s": report["stop_window_s"],
            "truth": scenario.truth_record()}


def calibrated_configs(log, config: EstimatorConfig,
                       methods: list[str]) -> dict[str, EstimatorConfig] | None:
    """The configs of the -Cal methods in ``methods``, each calibrated on ``log`` (keyed as
    :func:`~drake_jointest.experiments.methods.estimate_methods` wants them: "" from
    ``config``, "-Unc" from its -Unc variant); None when no -Cal method is asked for."""
    cal = [m[:-len(CALIBRATED_SUFFIX)] for m in methods if m.endswith(CALIBRATED_SUFFIX)]
    if not cal:
        return None
    starts = {"": config, UNCERTAIN_SUFFIX: config.uncertain()}
    wanted = {UNCERTAIN_SUFFIX if m.endswith(UNCERTAIN_SUFFIX) else "" for m in cal}
    return {k: calibrate_from_log(log, starts[k]).config for k in sorted(wanted)}


def resolve_task(name: str) -> Callable[[dict], dict]:
    """The function ``module:function`` names."""
    module, _, function = name.partition(":")
    return getattr(importlib.import_module(module), function)


def execute(task: dict, task_name: str = DEFAULT_TASK) -> dict:
    """What a worker calls: the record of ``task`` with its compute time and host, or
    ``{"error": "<one line>"}`` when it raises. A task's own error is recorded rather than
    raised, because it is deterministic: running it again gives the same error."""
    start = time.perf_counter()
    try:
        record = resolve_task(task_name)(task)
    except Exception as e:  # noqa: BLE001 - any failure of one run is that run's result
        record = {"error": one_line_error(e)}
    record["compute_time_s"] = time.perf_counter() - start
    record["host"] = platform.node()
    return record


def one_line_error(e: BaseException) -> str:
    """``Type: message (file:line)`` on one line: where it was raised, to find it again."""
    message = " ".join(str(e).split()) or "(no message)"
    frames = traceback.extract_tb(e.__traceback__)
    where = f" ({frames[-1].filename.rsplit('/', 1)[-1]}:{frames[-1].lineno})" if frames else ""
    return f"{type(e).__name__}: {message}{where}"
