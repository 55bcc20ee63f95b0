"""Forward recursion, accelerometer model h and Jacobian H of Wang, Chen & Tomizuka (2013)."""

from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.kinematics.recursion import measurement, measurement_jacobian

__all__ = ["SerialChain", "measurement", "measurement_jacobian"]
