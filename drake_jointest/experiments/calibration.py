"""The calibration study: calibrate on a log, with the estimator the log is estimated with.

:func:`calibrate_from_log` completes the starting estimator config for the log, runs its rough
estimate (eq. 3, the causal stages without the online prefilter), calibrates
(:func:`drake_jointest.estimators.calibration.calibrate_log`) and returns the calibrated
estimator config (identified values only) beside the result.
"""

import dataclasses as dc
from typing import Callable, Optional

from drake_jointest.estimators.calibration import (
    CalibrationConfig,
    CalibrationResult,
    calibrate_log,
    calibrated_config,
)
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.logs.format import Log
from drake_jointest.station.estimation_diagram import (
    configure_for_log,
    estimate_from_log,
)


@dc.dataclass
class Calibration:
    """A calibration and the estimator config it produced."""

    start: EstimatorConfig       # the starting config, completed for the log
    config: EstimatorConfig      # the calibrated config
    result: CalibrationResult


def calibrate_from_log(log: Log, config: EstimatorConfig, *, adopt_model: bool = True,
                       settings: Optional[CalibrationConfig] = None,
                       progress: Optional[Callable[[str], None]] = None) -> Calibration:
    """Calibrates ``config`` on ``log`` (module doc); ``settings``: the fit's settings."""
    say = progress or (lambda message: None)
    start, notes = configure_for_log(config, log, adopt_model=adopt_model)
    for note in notes:
        say(note)
    say("rough estimate (eq. 3) with the starting drives ...")
    raw = estimate_from_log(log, start, prefilter=False)
    result = calibrate_log(log, start, q_rough=raw.outputs["q_rough"], config=settings,
                           progress=say)
    return Calibration(start=start, config=calibrated_config(start, result), result=result)
