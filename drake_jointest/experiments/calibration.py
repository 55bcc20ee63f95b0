"""The calibration study: calibrate on a log, with the estimator the log is estimated with.

:func:`calibrate_from_log` completes the starting estimator config for the log, runs its rough
estimate (eq. 3, the causal stages without the online prefilter), calibrates
(:func:`drake_jointest.estimators.calibration.calibrate_log`) and returns the calibrated
estimator config (identified values only) beside the result.
"""

import dataclasses as dc
from typing import Callable, Optional

import numpy as np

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


#: What each fitted block is called in a summary, and how its elements are named.
_BLOCK_NAMES = {"rpy": ("the mount rotation", ("roll", "pitch", "yaw")),
                "xyz": ("the lever arm", ("x", "y", "z")),
                "bias": ("the bias", ("x", "y", "z")),
                "scale": ("the scale", ("x", "y", "z")),
                "delay": ("the delay", None),
                "kappa": ("K_J", "J"), "lambda": ("D_J", "J")}


def unidentified(result: CalibrationResult) -> list[str]:
    """What the log did not identify (each kept at its start in ``estimator.yaml``), one
    phrase per parameter block, e.g. "the lever arm (x, y, z)", "K_J of J4, J5, J6"."""
    out = []
    for block, (label, elements) in _BLOCK_NAMES.items():
        flags = np.asarray(result.identifiable[block], bool)
        missing = np.flatnonzero(~flags)
        if missing.size == 0:
            continue
        if elements is None:
            out.append(label)
        elif isinstance(elements, str):
            out.append(f"{label} of " + ", ".join(f"{elements}{i + 1}" for i in missing))
        else:
            out.append(f"{label} ({', '.join(elements[i] for i in missing)})")
    return out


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
    missing = unidentified(result)
    if missing:
        say("not identified by this log (the start is kept): " + "; ".join(missing))
    if not np.all(result.identifiable["xyz"]):
        say("the lever arm needs the tool to turn: calibrate on a log of a calibration move "
            "(simulate --calibration-move for a simulated robot; README, self-calibration)")
    return Calibration(start=start, config=calibrated_config(start, result), result=result)
