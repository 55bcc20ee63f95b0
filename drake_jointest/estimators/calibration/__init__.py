"""Self-calibration of the accelerometer mount, bias, scale and delay and of the joint
stiffness and damping from an ordinary log (issue #15): :func:`calibrate_log`."""

from drake_jointest.estimators.calibration.batch import (
                                                         CalibrationConfig,
                                                         CalibrationResult,
                                                         calibrate_log,
                                                         calibrated_config,
)

__all__ = ["CalibrationConfig", "CalibrationResult", "calibrate_log", "calibrated_config"]
