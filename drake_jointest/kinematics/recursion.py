"""Compiled kernels of Wang, Chen & Tomizuka (2013): the forward recursion of eq. (4)-(6), the
accelerometer model h of eq. (10)/(A.1) and its Jacobian H of (A.2), all in vector form.

Frames (per joint i = 1..n, the paper's DH-like convention, generalised to any serial chain):

- ``F_{i-1}``: fixed to link i-1, origin on joint i's axis, z along that axis (F_0: the base).
- ``J_i``: fixed to link i, equal to ``F_{i-1}`` at theta_i = 0 and rotated by ``Rz(theta_i)``
  about their common z axis. It is the orientation of the sensor frame S_i (assumptions (2) and
  (4) of §2): ``R_{F_{i-1} J_i} = Rz(theta_i)``.
- ``F_i = J_i * X_JF_i`` with the constant ``R_JF_i`` and ``p_JF_J_i``. The paper's
  ``R_i^{i-1}`` is ``Rz(theta_i) R_JF_i`` and ``r^i_{i-1,i} = R_JF_i^T p_JF_J_i``.

A recursion state is (w, a, p): the angular velocity, angular acceleration and linear
acceleration *minus gravity* (the base starts at ``p = -g_0``, §2.1) of ``F_{i-1}``, all
expressed in ``F_{i-1}``. The accelerometer of joint i measures (eq. 9-10, with the paper's
"R_i^{i-1} = I" read as "the joint rotation only", because S_i rotates with link i):

    h = Rz^T p + (Rz^T a') x d + (Rz^T w') x ((Rz^T w') x d),
    w' = w + thd z,   a' = a + thdd z + thd w x z                      (eq. 4, 5 with r -> d_i)

Everything is written with scalars so one call costs well under a microsecond; the functions
are compiled (:func:`drake_jointest.jit.kernel`, cached on disk) and callable from Python.

A link's step is made of building blocks that take and return 3-tuples, split by what depends
on q̈: :func:`joint_angular_velocity` (eq. 4) and :func:`centripetal_term` do not,
:func:`joint_acceleration` (eq. 5) and :func:`point_acceleration` (eq. 6) do, and
:func:`rotate_into_F` expresses a result in F_i. :func:`propagate_link` and
:func:`measurement_into` are these blocks in sequence; the IDK's constraint
(:mod:`drake_jointest.estimators.idk`, eq. 14 of Chen & Tomizuka) computes the q̈-independent
ones once for all its Jacobian columns. One home for each formula: the two agree to the bit
because they run the same operations in the same order. The blocks are inlined where they are
called (LLVM; tuples pass by value), so they cost nothing over writing them out.
"""

from __future__ import annotations

import numpy as np

from drake_jointest.jit import kernel


@kernel
def rotate_z_transpose(c, s, v0, v1, v2):
    """Rz(theta)^T v with c = cos(theta), s = sin(theta)."""
    return c * v0 + s * v1, -s * v0 + c * v1, v2


@kernel
def cross3(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@kernel
def joint_angular_velocity(c, s, w, theta_dot):
    """ω_J = Rz^T (ω + θ̇ z) of eq. (4) in J_i, from ω (3-tuple) of F_{i-1} and c = cos θ,
    s = sin θ. It does not depend on q̈, so a caller that needs many q̈ for one (q, q̇) (the
    Jacobian columns of Chen & Tomizuka's eq. 14) computes it once."""
    return rotate_z_transpose(c, s, w[0], w[1], w[2] + theta_dot)                # eq. (4)


@kernel
def centripetal_term(wJ, r):
    """ω_J × (ω_J × r), the part of eq. (6) for a point r of link i (3-tuples, in J_i) that
    does not depend on q̈ (shared like :func:`joint_angular_velocity`)."""
    wxr = cross3(wJ[0], wJ[1], wJ[2], r[0], r[1], r[2])
    return cross3(wJ[0], wJ[1], wJ[2], wxr[0], wxr[1], wxr[2])


@kernel
def joint_acceleration(c, s, w, a, p, theta_dot, theta_ddot):
    """α_J and p_J in J_i: eq. (5), α' = α + θ̈ z + θ̇ ω × z with ω × z = (ω1, −ω0, 0), and the
    linear acceleration p of F_{i-1}'s origin rotated into J_i (ω, α, p: 3-tuples of F_{i-1}).
    The q̈-dependent half of a link's step; :func:`point_acceleration` finishes it."""
    aJ = rotate_z_transpose(c, s, a[0] + theta_dot * w[1], a[1] - theta_dot * w[0],
                            a[2] + theta_ddot)                                     # eq. (5)
    pJ = rotate_z_transpose(c, s, p[0], p[1], p[2])
    return aJ, pJ


@kernel
def point_acceleration(aJ, pJ, r, centripetal):
    """p_J + α_J × r + ω_J × (ω_J × r): eq. (6) for a point r of link i (in J_i), with the
    centripetal term precomputed (:func:`centripetal_term`); the sum in this order, which
    every caller's bits depend on."""
    axr = cross3(aJ[0], aJ[1], aJ[2], r[0], r[1], r[2])
    return (pJ[0] + axr[0] + centripetal[0], pJ[1] + axr[1] + centripetal[1],
            pJ[2] + axr[2] + centripetal[2])                                       # eq. (6)


@kernel
def rotate_into_F(R_JF, v):
    """R_JF^T v: a vector (3-tuple) of J_i expressed in F_i (R_JF (3, 3), the constant offset
    of the frame convention above)."""
    return (R_JF[0, 0] * v[0] + R_JF[1, 0] * v[1] + R_JF[2, 0] * v[2],
            R_JF[0, 1] * v[0] + R_JF[1, 1] * v[1] + R_JF[2, 1] * v[2],
            R_JF[0, 2] * v[0] + R_JF[1, 2] * v[1] + R_JF[2, 2] * v[2])


@kernel
def _joint_rates(w, a, p, theta, theta_dot, theta_ddot):
    """w_J, a_J, p_J of eq. (4)-(5) in J_i (before the constant offset of F_i), from the
    arrays (3,) w, a, p of F_{i-1}."""
    c = np.cos(theta)
    s = np.sin(theta)
    wJ = joint_angular_velocity(c, s, (w[0], w[1], w[2]), theta_dot)               # eq. (4)
    aJ, pJ = joint_acceleration(c, s, (w[0], w[1], w[2]), (a[0], a[1], a[2]),
                                (p[0], p[1], p[2]), theta_dot, theta_ddot)         # eq. (5)
    return wJ, aJ, pJ


@kernel
def _link_point(w, a, p, theta, theta_dot, theta_ddot, r):
    """w_J, a_J of :func:`_joint_rates` and the acceleration of the point r (3-tuple, in J_i)
    of link i: eq. (4)-(6)."""
    wJ, aJ, pJ = _joint_rates(w, a, p, theta, theta_dot, theta_ddot)
    return wJ, aJ, point_acceleration(aJ, pJ, r, centripetal_term(wJ, r))         # eq. (6)


@kernel
def propagate_link(R_JF, p_JF_J, w, a, p, theta, theta_dot, theta_ddot, w_out, a_out, p_out):
    """One step of the forward recursion, eq. (4)-(6): (w, a, p) of F_{i-1} -> of F_i.

    Writes into ``w_out``, ``a_out``, ``p_out`` (which may alias the inputs).
    """
    wJ, aJ, yJ = _link_point(w, a, p, theta, theta_dot, theta_ddot,
                             (p_JF_J[0], p_JF_J[1], p_JF_J[2]))                    # eq. (6)
    # Expressed in F_i, all three before the first write: the outputs may alias R_JF, so a
    # write in between makes the compiler load R_JF again (39 loads instead of 21), and
    # the larger step was not inlined into forward_recursion_into, whose row views W[i]...
    # then kept numba's reference counts (measured, 6 links: 0.60 -> 0.19 µs a row there,
    # imu_signals_batch 0.37 -> 0.30).
    wF, aF, pF = rotate_into_F(R_JF, wJ), rotate_into_F(R_JF, aJ), rotate_into_F(R_JF, yJ)
    w_out[0], w_out[1], w_out[2] = wF
    a_out[0], a_out[1], a_out[2] = aF
    p_out[0], p_out[1], p_out[2] = pF


@kernel
def measurement_into(w, a, p, theta, theta_dot, theta_ddot, d, out):
    """h of eq. (10)/(A.1) written into ``out`` (3,): specific force at S_i in S_i."""
    _, _, y = _link_point(w, a, p, theta, theta_dot, theta_ddot, (d[0], d[1], d[2]))
    out[0] = y[0]
    out[1] = y[1]
    out[2] = y[2]


@kernel
def measurement_jacobian_into(w, a, p, theta, theta_dot, theta_ddot, d, out):
    """H = dh/d[theta, theta_dot, theta_ddot] of (A.2), derived analytically, into ``out``
    (3, 3).

    With u(theta) = Rz^T v:  du/dtheta = -z x u = (u1, -u0, 0). Hence
      dh/dtheta  = dp_J + da_J x d + dw_J x (w_J x d) + w_J x (dw_J x d),
      dh/dthd    = (Rz^T (w x z)) x d + z x (w_J x d) + w_J x (z x d),
      dh/dthdd   = z x d = (-d1, d0, 0).
    (The appendix's printed H differs from this in places; see tests/test_kinematics_appendix.py.)
    """
    c = np.cos(theta)
    s = np.sin(theta)
    wJ, aJ, pJ = _joint_rates(w, a, p, theta, theta_dot, theta_ddot)
    d0, d1, d2 = d[0], d[1], d[2]
    wxd = cross3(wJ[0], wJ[1], wJ[2], d0, d1, d2)
    # d/dtheta
    dw = (wJ[1], -wJ[0], 0.0)
    da_x_d = cross3(aJ[1], -aJ[0], 0.0, d0, d1, d2)
    dw_x_wxd = cross3(dw[0], dw[1], dw[2], wxd[0], wxd[1], wxd[2])
    dwxd = cross3(dw[0], dw[1], dw[2], d0, d1, d2)
    w_x_dwxd = cross3(wJ[0], wJ[1], wJ[2], dwxd[0], dwxd[1], dwxd[2])
    col0 = (pJ[1] + da_x_d[0] + dw_x_wxd[0] + w_x_dwxd[0],
            -pJ[0] + da_x_d[1] + dw_x_wxd[1] + w_x_dwxd[1],
            da_x_d[2] + dw_x_wxd[2] + w_x_dwxd[2])
    # d/dtheta_dot: dw_J = z, da_J = Rz^T (w x z)
    daJ = rotate_z_transpose(c, s, w[1], -w[0], 0.0)
    t1 = cross3(daJ[0], daJ[1], daJ[2], d0, d1, d2)
    t2 = (-wxd[1], wxd[0], 0.0)                      # z x (w_J x d)
    t3 = cross3(wJ[0], wJ[1], wJ[2], -d1, d0, 0.0)   # w_J x (z x d)
    for k in range(3):
        out[k, 0] = col0[k]
        out[k, 1] = t1[k] + t2[k] + t3[k]
    out[0, 2] = -d1
    out[1, 2] = d0
    out[2, 2] = 0.0


@kernel
def measurement_batch(w, a, p, X, d):
    """h for each row [theta, theta_dot, theta_ddot] of X (N, 3); returns (N, 3)."""
    N = X.shape[0]
    Y = np.empty((N, 3))
    for k in range(N):
        measurement_into(w, a, p, X[k, 0], X[k, 1], X[k, 2], d, Y[k])
    return Y


@kernel
def forward_recursion_into(R_JF, p_JF_J, g0, theta, theta_dot, theta_ddot, W, A, P):
    """(w, a, p) of F_0 .. F_n into W, A, P (each (n+1, 3)); F_0 is the fixed base with
    p = -g_0 (§2.1: gravity folded into the base acceleration)."""
    n = theta.shape[0]
    for k in range(3):
        W[0, k] = 0.0
        A[0, k] = 0.0
        P[0, k] = -g0[k]
    for i in range(n):
        propagate_link(R_JF[i], p_JF_J[i], W[i], A[i], P[i], theta[i], theta_dot[i],
                       theta_ddot[i], W[i + 1], A[i + 1], P[i + 1])


def measurement(w, a, p, theta: float, theta_dot: float, theta_ddot: float, d) -> np.ndarray:
    """h of eq. (10): the noise-free accelerometer reading of joint i (3,), in S_i."""
    out = np.empty(3)
    measurement_into(_vec3(w), _vec3(a), _vec3(p), float(theta), float(theta_dot),
                     float(theta_ddot), _vec3(d), out)
    return out


def measurement_jacobian(w, a, p, theta: float, theta_dot: float, theta_ddot: float,
                         d) -> np.ndarray:
    """H of (A.2): dh/d[theta, theta_dot, theta_ddot] (3, 3)."""
    out = np.empty((3, 3))
    measurement_jacobian_into(_vec3(w), _vec3(a), _vec3(p), float(theta), float(theta_dot),
                              float(theta_ddot), _vec3(d), out)
    return out


def _vec3(v) -> np.ndarray:
    return np.ascontiguousarray(v, dtype=float).reshape(3)


@kernel
def imu_signals_batch(R_JF, p_JF_J, g0, D, theta, theta_dot, theta_ddot):
    """Noise-free gyro (N, n) (eq. 8) and accelerometer (N, 3n) (eq. 10) readings for joint
    trajectories sampled in the rows of theta, theta_dot, theta_ddot (N, n)."""
    N, n = theta.shape
    gyro = np.empty((N, n))
    accel = np.empty((N, 3 * n))
    w = np.empty(3)
    a = np.empty(3)
    p = np.empty(3)
    y = np.empty(3)
    for k in range(N):
        w[:] = 0.0
        a[:] = 0.0
        p[:] = -g0
        for i in range(n):
            gyro[k, i] = w[2] + theta_dot[k, i]                                    # eq. (8)
            measurement_into(w, a, p, theta[k, i], theta_dot[k, i], theta_ddot[k, i], D[i], y)
            accel[k, 3 * i:3 * i + 3] = y
            propagate_link(R_JF[i], p_JF_J[i], w, a, p, theta[k, i], theta_dot[k, i],
                           theta_ddot[k, i], w, a, p)
    return gyro, accel


@kernel
def chain_point_state(R_WF0, p_WF0, R_JF, p_JF_J, link, p_JP_J, q, v, a, R, RJ, J):
    """Position, velocity, acceleration (gravity not included), angular velocity and angular
    acceleration in the world of a point P fixed on link ``link`` (0-based: the child of joint
    ``link``; P at ``p_JP_J`` from J's origin, in J) at one state q, v, a (n,): the velocity and
    acceleration recursion of the chain in world axes, w_i = w_{i-1} + z_i q̇_i,
    α_i = α_{i-1} + z_i q̈_i + q̇_i w_{i-1} × z_i, and for a point r fixed on link i from a
    point o of it, v = v_o + w_i × r, a = a_o + α_i × r + w_i × (w_i × r): the J q̇ and
    J q̈ + J̇ q̇ of eq. (14) without forming J. Returns (p, v, a, w, α), 3-tuples each.

    ``R`` and ``RJ`` are (3, 3) scratch; on return ``RJ`` is R_WJ of link ``link``. If ``J`` has
    n columns it receives P's spatial-velocity Jacobian (6, n), rows [ω; v]: column i ≤ link is
    [z_i; z_i × (p − o_i)] with o_i on joint i's axis, the others 0; a (6, 0) ``J`` skips it.
    """
    jacobian = J.shape[1] > 0
    R[:, :] = R_WF0
    o0, o1, o2 = p_WF0[0], p_WF0[1], p_WF0[2]
    vo0 = vo1 = vo2 = 0.0
    ao0 = ao1 = ao2 = 0.0
    w0 = w1 = w2 = 0.0
    al0 = al1 = al2 = 0.0
    for i in range(link + 1):
        z0, z1, z2 = R[0, 2], R[1, 2], R[2, 2]                # joint i's axis (F_{i-1} z)
        if jacobian:                                          # o: F_{i-1}'s origin, on the axis
            J[0, i], J[1, i], J[2, i] = z0, z1, z2
            J[3, i], J[4, i], J[5, i] = o0, o1, o2
        th, thd, thdd = q[i], v[i], a[i]
        c0, c1, c2 = cross3(w0, w1, w2, z0, z1, z2)
        w0, w1, w2 = w0 + z0 * thd, w1 + z1 * thd, w2 + z2 * thd
        al0, al1, al2 = (al0 + z0 * thdd + thd * c0, al1 + z1 * thdd + thd * c1,
                         al2 + z2 * thdd + thd * c2)
        c = np.cos(th)
        s = np.sin(th)
        for r in range(3):                                    # R_WJ = R_WF Rz(theta)
            RJ[r, 0] = c * R[r, 0] + s * R[r, 1]
            RJ[r, 1] = -s * R[r, 0] + c * R[r, 1]
            RJ[r, 2] = R[r, 2]
        if i < link:
            x, y, zz = p_JF_J[i, 0], p_JF_J[i, 1], p_JF_J[i, 2]
        else:
            x, y, zz = p_JP_J[0], p_JP_J[1], p_JP_J[2]
        r0 = RJ[0, 0] * x + RJ[0, 1] * y + RJ[0, 2] * zz
        r1 = RJ[1, 0] * x + RJ[1, 1] * y + RJ[1, 2] * zz
        r2 = RJ[2, 0] * x + RJ[2, 1] * y + RJ[2, 2] * zz
        wr0, wr1, wr2 = cross3(w0, w1, w2, r0, r1, r2)
        ar0, ar1, ar2 = cross3(al0, al1, al2, r0, r1, r2)
        ww0, ww1, ww2 = cross3(w0, w1, w2, wr0, wr1, wr2)
        o0, o1, o2 = o0 + r0, o1 + r1, o2 + r2
        vo0, vo1, vo2 = vo0 + wr0, vo1 + wr1, vo2 + wr2
        ao0, ao1, ao2 = ao0 + ar0 + ww0, ao1 + ar1 + ww1, ao2 + ar2 + ww2
        if i < link:
            for r in range(3):                                # R_WF_i = R_WJ R_JF
                for col in range(3):
                    R[r, col] = (RJ[r, 0] * R_JF[i, 0, col] + RJ[r, 1] * R_JF[i, 1, col]
                                 + RJ[r, 2] * R_JF[i, 2, col])
    if jacobian:
        for i in range(J.shape[1]):
            if i > link:
                for r in range(6):
                    J[r, i] = 0.0
                continue
            J[3, i], J[4, i], J[5, i] = cross3(J[0, i], J[1, i], J[2, i], o0 - J[3, i],
                                               o1 - J[4, i], o2 - J[5, i])
    return (o0, o1, o2), (vo0, vo1, vo2), (ao0, ao1, ao2), (w0, w1, w2), (al0, al1, al2)


@kernel
def point_kinematics_batch(R_WF0, p_WF0, R_JF, p_JF_J, link, p_JP_J, q, v, a):
    """p_WP, v_WP, a_WP (each (T, 3); gravity not included) of a point P fixed on link
    ``link`` for joint trajectories q, v, a (T, n): :func:`chain_point_state` per sample."""
    T = q.shape[0]
    P = np.empty((T, 3))
    V = np.empty((T, 3))
    A = np.empty((T, 3))
    R = np.empty((3, 3))
    RJ = np.empty((3, 3))
    no_jacobian = np.empty((6, 0))
    for k in range(T):
        p, vp, ap, _, _ = chain_point_state(R_WF0, p_WF0, R_JF, p_JF_J, link, p_JP_J, q[k],
                                            v[k], a[k], R, RJ, no_jacobian)
        P[k, 0], P[k, 1], P[k, 2] = p
        V[k, 0], V[k, 1], V[k, 2] = vp
        A[k, 0], A[k, 1], A[k, 2] = ap
    return P, V, A


@kernel
def frame_kinematics_into(R_WF0, p_WF0, R_JF, p_JF_J, link, R_JT, p_JT_J, q, v, R_WT, p_WT,
                          J, bias):
    """For a frame T fixed on link ``link`` (pose ``R_JT``, ``p_JT_J`` in that link's J) at
    state q, v (n,): its pose R_WT (3, 3), p_WT (3,), its spatial-velocity Jacobian J (6, n),
    rows [ω_WT; v_WTo] (Drake's ``CalcJacobianSpatialVelocity`` with kV), and its bias
    acceleration J̇q̇ (6,), rows [α; a] at q̈ = 0 (``CalcBiasSpatialAcceleration``)."""
    R = np.empty((3, 3))
    RJ = np.empty((3, 3))
    p, _, ap, _, alp = chain_point_state(R_WF0, p_WF0, R_JF, p_JF_J, link, p_JT_J, q, v,
                                         np.zeros(q.shape[0]), R, RJ, J)
    for r in range(3):
        p_WT[r] = p[r]
        bias[r] = alp[r]
        bias[3 + r] = ap[r]
        for col in range(3):
            R_WT[r, col] = (RJ[r, 0] * R_JT[0, col] + RJ[r, 1] * R_JT[1, col]
                            + RJ[r, 2] * R_JT[2, col])


@kernel
def rotation_error_into(R_WD, R_WT, out):
    """The rotation vector (axis·angle, world frame) that takes R_WT onto R_WD, into ``out``
    (3,): the log map of R_err = R_WD R_WTᵀ, accurate near the identity, where Newton works."""
    E = np.empty((3, 3))
    for r in range(3):
        for col in range(3):
            E[r, col] = (R_WD[r, 0] * R_WT[col, 0] + R_WD[r, 1] * R_WT[col, 1]
                         + R_WD[r, 2] * R_WT[col, 2])
    cos_angle = min(1.0, max(-1.0, 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)))
    angle = np.arccos(cos_angle)
    scale = 0.5 if angle < 1e-8 else 0.5 * angle / np.sin(angle)
    out[0] = scale * (E[2, 1] - E[1, 2])
    out[1] = scale * (E[0, 2] - E[2, 0])
    out[2] = scale * (E[1, 0] - E[0, 1])


@kernel
def solve_frame_pose(R_WF0, p_WF0, R_JF, p_JF_J, link, R_JT, p_JT_J, R_WD, p_WD, q, tol,
                     max_iterations, damping):
    """Damped Newton on the 6-D pose error e = [log(R_WD R_WTᵀ); p_WD − p_WT] of the frame of
    :func:`frame_kinematics_into`, in place on q (the seed): the Levenberg-Marquardt step
    dq = Jᵀ(JJᵀ + λI)⁻¹e until max|e| < tol. Returns (converged, max|e| at the last q
    evaluated)."""
    n = q.shape[0]
    R_WT = np.empty((3, 3))
    p_WT = np.empty(3)
    J = np.empty((6, n))
    bias = np.empty(6)
    e = np.empty(6)
    zero = np.zeros(n)
    error = np.inf
    for _ in range(max_iterations):
        frame_kinematics_into(R_WF0, p_WF0, R_JF, p_JF_J, link, R_JT, p_JT_J, q, zero, R_WT,
                              p_WT, J, bias)
        rotation_error_into(R_WD, R_WT, e[:3])
        for r in range(3):
            e[3 + r] = p_WD[r] - p_WT[r]
        error = np.max(np.abs(e))
        if error < tol:
            return True, error
        M = J @ J.T
        for r in range(6):
            M[r, r] += damping
        # λ tiny: Newton away from singularities, bounded near them.
        q += J.T @ np.linalg.solve(M, e)
    return False, error


@kernel
def frame_joint_rates(R_WF0, p_WF0, R_JF, p_JF_J, link, R_JT, p_JT_J, q, V_WT, A_WT, v, a):
    """q̇ = J⁻¹V and q̈ = J⁻¹(A − J̇q̇) (square J; Chen & Tomizuka eq. (4)-(5) read backwards
    with the full 6-row Jacobian) of the frame of :func:`frame_kinematics_into` for its spatial
    velocity V and acceleration A, rows [ω; v] and [α; a], into v and a."""
    n = q.shape[0]
    R_WT = np.empty((3, 3))
    p_WT = np.empty(3)
    J = np.empty((6, n))
    bias = np.empty(6)
    frame_kinematics_into(R_WF0, p_WF0, R_JF, p_JF_J, link, R_JT, p_JT_J, q, np.zeros(n),
                          R_WT, p_WT, J, bias)
    v[:] = np.linalg.solve(J, V_WT)                                        # eq. (4)
    frame_kinematics_into(R_WF0, p_WF0, R_JF, p_JF_J, link, R_JT, p_JT_J, q, v, R_WT, p_WT,
                          J, bias)
    a[:] = np.linalg.solve(J, A_WT - bias)                                 # eq. (5)
