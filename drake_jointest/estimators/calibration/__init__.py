"""Self-calibration of the accelerometer mount, bias, scale and delay and of the joint
stiffness and damping from an ordinary log (issue #15): :func:`calibrate_log`.

The names below load :mod:`.batch` (and SciPy's optimizer with it) on first use, so that a
command that only applies a calibration (``calibration.correction``, every ``estimate``) does
not pay for the fit's imports.
"""

import importlib

__all__ = ["CalibrationConfig", "CalibrationResult", "calibrate_log", "calibrated_config"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module("drake_jointest.estimators.calibration.batch"),
                       name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
