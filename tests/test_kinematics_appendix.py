"""The printed appendix of Wang, Chen & Tomizuka (2013), transcribed term by term, against our
vector-form h and analytic H.

Finding: (A.1) agrees with our h exactly. (A.2) agrees with our H only after the chain rule to
the filter state [delta_theta, beta, theta_ddot]: columns 1 and 2 of the printed H are
-dh/dtheta and -dh/dtheta_dot, i.e. dh/d(delta_theta) and dh/d(beta), because
theta = integral(gyro) - delta_theta (eq. 12) and theta_dot = omega_i - omega_{i-1,z} - beta
(eq. 7-8). So the printed H is the filter-state Jacobian used in Table 1, not dh/d[theta,
theta_dot, theta_ddot] as the text around eq. (16) says; no individual term is misprinted.
"""

import numpy as np

from drake_jointest.estimators.imu_ekf import STATE_FROM_JOINT
from drake_jointest.kinematics import measurement, measurement_jacobian


def printed_h(w, al, p, th, td, tdd, d):
    wx, wy, wz = w; ax, ay, az = al; px, py, pz = p; dx, dy, dz = d
    ci, si = np.cos(th), np.sin(th)
    hx = (-az*dy + ay*ci*dz + ci*px - ax*dz*si + py*si - ci*dy*si*wx**2 - dx*si**2*wx**2
          + ci**2*dy*wx*wy + 2*ci*dx*si*wx*wy - dy*si**2*wx*wy - ci**2*dx*wy**2 + ci*dy*si*wy**2
          + ci*dz*wx*wz + dz*si*wy*wz - dx*wz**2 - dy*tdd - 2*dx*wz*td - dx*td**2)
    hy = (az*dx - ax*ci*dz + ci*py - ay*dz*si - px*si - ci**2*dy*wx**2 - ci*dx*si*wx**2
          + ci**2*dx*wx*wy - 2*ci*dy*si*wx*wy - dx*si**2*wx*wy + ci*dx*si*wy**2 - dy*si**2*wy**2
          - dz*si*wx*wz + ci*dz*wy*wz - dy*wz**2 + dx*tdd - 2*dy*wz*td - dy*td**2)
    hz = (-ay*ci*dx + ax*ci*dy + pz + ax*dx*si + ay*dy*si - ci**2*dz*wx**2 - dz*si**2*wx**2
          - ci**2*dz*wy**2 - dz*si**2*wy**2 + ci*dx*wx*wz - dy*si*wx*wz + ci*dy*wy*wz
          + dx*si*wy*wz + 2*ci*dx*wx*td - 2*dy*si*wx*td + 2*ci*dy*wy*td + 2*dx*si*wy*td)
    return np.array([hx, hy, hz])

def printed_H(w, al, p, th, td, tdd, d):
    wx, wy, wz = w; ax, ay, az = al; px, py, pz = p; dx, dy, dz = d
    ci, si = np.cos(th), np.sin(th)
    H = np.empty((3, 3))
    H[0, 0] = (ax*dz*ci - py*ci - dz*wy*wz*ci + dy*wx**2*ci**2 - 2*dx*wx*wy*ci**2 - dy*wy**2*ci**2
               + ay*dz*si + px*si + dz*wx*wz*si + 2*dx*wx**2*ci*si + 4*dy*wx*wy*ci*si
               - 2*dx*wy**2*ci*si - dy*wx**2*si**2 + 2*dx*wx*wy*si**2 + dy*wy**2*si**2)
    H[0, 1] = 2*dx*wz + 2*dx*td
    H[0, 2] = -dy
    H[1, 0] = (ay*dz*ci + px*ci + dz*wx*wz*ci + dx*wx**2*ci**2 + 2*dy*wx*wy*ci**2 - dx*wy**2*ci**2
               - ax*dz*si + py*si + dz*wy*wz*si - 2*dy*wx**2*ci*si + 4*dx*wx*wy*ci*si
               + 2*dy*wy**2*ci*si - dx*wx**2*si**2 - 2*dy*wx*wy*si**2 + dx*wy**2*si**2)
    H[1, 1] = 2*dy*wz + 2*dy*td
    H[1, 2] = dx
    H[2, 0] = (2*td*dy*wx*ci - ax*dx*ci - ay*dy*ci - 2*td*dx*wy*ci + dy*wx*wz*ci - dx*wy*wz*ci
               - ay*dx*si + ax*dy*si + 2*td*dx*wx*si + 2*td*dy*wy*si + dx*wx*wz*si + dy*wy*wz*si)
    H[2, 1] = -2*ci*dx*wx + 2*dy*si*wx - 2*ci*dy*wy - 2*dx*si*wy
    H[2, 2] = 0.0
    return H


def _random_points(count, seed):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        w, a, p, d = rng.normal(size=(4, 3))
        yield w * 1.5, a * 2.0, p * 8.0, rng.normal(size=3) * [2.0, 1.5, 3.0], d * 0.1


def test_printed_h_equals_vector_form():
    for w, a, p, x, d in _random_points(200, seed=5):
        np.testing.assert_allclose(printed_h(w, a, p, *x, d), measurement(w, a, p, *x, d),
                                   rtol=0, atol=1e-12)


def test_printed_H_is_the_filter_state_jacobian():
    for w, a, p, x, d in _random_points(200, seed=6):
        H = measurement_jacobian(w, a, p, *x, d)
        np.testing.assert_allclose(printed_H(w, a, p, *x, d), H * STATE_FROM_JOINT,
                                   rtol=0, atol=1e-12)


def test_printed_H_is_not_dh_dtheta():
    """The sign difference is real (guards the finding above against a vacuous pass)."""
    w, a, p, x, d = next(_random_points(1, seed=7))
    H = measurement_jacobian(w, a, p, *x, d)
    assert np.max(np.abs(printed_H(w, a, p, *x, d)[:, :2] - H[:, :2])) > 0.1
