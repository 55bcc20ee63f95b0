"""What the IMU cascades share beyond the kinematics: the upstream joints' uncertainty in a
joint's measurement noise, and the noise a mount tolerance adds to a reading.

In the cascade of Wang, Chen & Tomizuka (2013) joint i's accelerometer is predicted from the
estimates of joints 1..i-1 (eq. 4-6), so their errors are errors of joint i's prediction.
Treating them as exact makes the cascade overconfident; :func:`add_upstream_noise` adds
J_j C_j J_j^T to joint i's measurement noise for every upstream joint j, with J_j the
sensitivity of the measurement to joint j's [theta, theta_dot, theta_ddot] (finite
differences of the forward recursion) and C_j their covariance. The cross-joint correlation
is neglected. Both :mod:`~drake_jointest.estimators.imu_ekf` (Wang's filter) and
:mod:`~drake_jointest.estimators.imu_fusion` (fused with the encoders) call it.

:func:`add_mount_noise` is the noise of an IMU whose lever arm is known to a stated
tolerance: a lever arm off by delta_d (std ``lever_std`` per axis) moves the reading by
(alpha x + omega x omega x) delta_d, which changes with the motion (no state can hold it).
"""

import numpy as np

from drake_jointest.jit import kernel
from drake_jointest.kinematics.recursion import (
    _joint_rates,
    measurement_into,
    propagate_link,
)

#: Finite-difference steps for the upstream sensitivities [rad, rad/s, rad/s^2].
FD_STEP = np.array([1e-6, 1e-6, 1e-4])


@kernel
def up_state(R_JF, p_JF_J, g0, theta, theta_dot, theta_ddot, i, w, a, p):
    """(w, a, p) of F_{i-1} from joints 0..i-1 of the given joint variables (eq. 4-6)."""
    w[:] = 0.0
    a[:] = 0.0
    p[:] = -g0
    for j in range(i):
        propagate_link(R_JF[j], p_JF_J[j], w, a, p, theta[j], theta_dot[j], theta_ddot[j],
                       w, a, p)


@kernel
def _perturb(th, thd, thdd, j, c, eps):
    if c == 0:
        th[j] += eps
    elif c == 1:
        thd[j] += eps
    else:
        thdd[j] += eps


@kernel
def add_upstream_noise(R_JF, p_JF_J, g0, th, thd, thdd, C_up, i, x_i, d_i, cp, sp, gyro_row,
                       velocity_from_gyro, s_axis, R):
    """R (m, m) += sum_{j < i} J_j C_up[j] J_j^T (module docstring).

    ``th``, ``thd``, ``thdd`` (n,): the joint variables whose entries j < i are the upstream
    estimates (perturbed and restored here); ``C_up`` (n, 3, 3): their covariances; ``x_i``
    (3,): joint i's [theta, theta_dot, theta_ddot]; ``d_i``: its lever arm. The rows of R:
    with ``gyro_row`` row 0 is the gyro's upstream part s.(Rz(theta_i)^T omega_{i-1}) / s_z
    (``s_axis``: the gyro's axis s in J_i; omega_{i-1,z} for s = z) and rows 1..3 the
    accelerometer, else rows 0..2 the accelerometer; the accelerometer rows are Rz(psi)^T h
    with ``cp``, ``sp`` = cos, sin psi (1, 0: none). ``velocity_from_gyro``: joint i's
    theta_dot is omega_i - omega_{i-1,z} - beta (Wang's filter, eq. 7-8), so an upstream
    change of omega_{i-1,z} changes it too."""
    m = R.shape[0]
    off = 1 if gyro_row else 0
    w = np.zeros(3)
    a = np.zeros(3)
    p = np.zeros(3)
    wp = np.zeros(3)
    ap = np.zeros(3)
    pp = np.zeros(3)
    y = np.empty(3)
    yp = np.empty(3)
    Jup = np.zeros((m, 3))
    ct = np.cos(x_i[0])
    st = np.sin(x_i[0])
    up_state(R_JF, p_JF_J, g0, th, thd, thdd, i, w, a, p)
    measurement_into(w, a, p, x_i[0], x_i[1], x_i[2], d_i, y)
    for j in range(i):
        for c in range(3):
            eps = FD_STEP[c]
            _perturb(th, thd, thdd, j, c, eps)
            up_state(R_JF, p_JF_J, g0, th, thd, thdd, i, wp, ap, pp)
            _perturb(th, thd, thdd, j, c, -eps)
            dwz = wp[2] - w[2]
            v_i = x_i[1] - dwz if velocity_from_gyro else x_i[1]
            measurement_into(wp, ap, pp, x_i[0], v_i, x_i[2], d_i, yp)
            if gyro_row:
                dw0 = wp[0] - w[0]
                dw1 = wp[1] - w[1]
                gx = ct * dw0 + st * dw1
                gy = -st * dw0 + ct * dw1
                Jup[0, c] = (s_axis[0] * gx + s_axis[1] * gy + s_axis[2] * dwz) \
                    / (s_axis[2] * eps)
            d0 = (yp[0] - y[0]) / eps
            d1 = (yp[1] - y[1]) / eps
            Jup[off, c] = cp * d0 + sp * d1
            Jup[off + 1, c] = -sp * d0 + cp * d1
            Jup[off + 2, c] = (yp[2] - y[2]) / eps
        R += Jup @ np.ascontiguousarray(C_up[j]) @ Jup.T


@kernel
def add_mount_noise(w, a, p, x_i, d_i, cp, sp, lever_var, off, R):
    """R[off:off+3, off:off+3] (the accelerometer rows Rz(psi)^T h) += the noise of a lever
    arm known to ``lever_var`` [m^2] per axis (module docstring), at joint i's state ``x_i`` =
    [theta, theta_dot, theta_ddot] with (w, a, p) of F_{i-1}: lever_var A A^T,
    A = [alpha]x + [omega]x [omega]x in the measurement frame."""
    wJ, aJ, _ = _joint_rates(w, a, p, x_i[0], x_i[1], x_i[2])
    # into the measurement frame Rz(psi)^T (the tolerance is isotropic)
    w0, w1, w2 = cp * wJ[0] + sp * wJ[1], -sp * wJ[0] + cp * wJ[1], wJ[2]
    a0, a1, a2 = cp * aJ[0] + sp * aJ[1], -sp * aJ[0] + cp * aJ[1], aJ[2]
    A = np.empty((3, 3))
    A[0, 0] = -(w1 * w1 + w2 * w2)
    A[1, 1] = -(w0 * w0 + w2 * w2)
    A[2, 2] = -(w0 * w0 + w1 * w1)
    A[0, 1] = -a2 + w0 * w1
    A[1, 0] = a2 + w0 * w1
    A[0, 2] = a1 + w0 * w2
    A[2, 0] = -a1 + w0 * w2
    A[1, 2] = -a0 + w1 * w2
    A[2, 1] = a0 + w1 * w2
    AAt = A @ A.T
    for r in range(3):
        for c in range(3):
            R[off + r, off + c] += lever_var * AAt[r, c]


@kernel
def add_tilt_noise(f, tilt_var, R):
    """R (3, 3) += tilt_var (|f|^2 I - f f^T): a reading f of an accelerometer whose mount is
    known to ``tilt_var`` [rad^2] about each of its three axes (sum over k of
    (e_k x f)(e_k x f)^T), for a sensor whose mount angles are not states."""
    f2 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2]
    for r in range(3):
        for c in range(3):
            R[r, c] -= tilt_var * f[r] * f[c]
        R[r, r] += tilt_var * f2
