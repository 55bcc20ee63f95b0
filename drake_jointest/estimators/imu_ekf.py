"""Cascade IMU EKF of Wang, Chen & Tomizuka (2013), §3 and Table 1, as a Drake LeafSystem.

For joint i = 1..n in order, a 3-state filter over x = [delta_theta_i, beta_i, theta_ddot_i]
(gyro-integration error, gyro bias, joint acceleration) uses the a-posteriori estimates of
joints 1..i-1 (through the forward recursion, eq. 4-6) to predict its accelerometer reading
(eq. 15) and corrects with it. "fol" linearises h to first order (EKF, eq. 16); "ut" uses the
unscented transform in the correction step instead (the UKF variant of §5), same prediction.

Reading Table 1 (the PDF dropped the dots): the line "theta^-(k) = omega_i - omega_{i-1,z} -
beta^-" is the *velocity* theta_dot^- (eq. 7-8), "theta_ddot^+ = omega_i - omega_{i-1,z} -
beta^+" is the velocity theta_dot^+, and the propagation "theta^-(k+1) = theta^+ +
theta_ddot^+ dt" integrates that velocity theta_dot^+. H of eq. (16) is the Jacobian w.r.t. the
filter state, i.e. dh/d[theta, theta_dot, theta_ddot] times diag(-1, -1, 1): the printed
appendix (A.2) is exactly that (tests/test_kinematics_appendix.py).

Honest covariances: joint i's accelerometer noise holds the upstream joints' uncertainty
(:func:`~drake_jointest.estimators.imu_upstream.add_upstream_noise`, the same function as the
fused filter's), their [theta, theta_dot, theta_ddot] covariance being the filter's
[delta_theta, beta, theta_ddot] block times ``STATE_FROM_JOINT`` plus the gyro's white noise on
the velocity.

The per-step work is one compiled call (:func:`cascade_step`) for all joints.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder, LeafSystem, OutputPort

from drake_jointest.estimators.imu_upstream import add_upstream_noise
from drake_jointest.jit import kernel
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.kinematics.recursion import (
    measurement_into,
    measurement_jacobian_into,
    propagate_link,
)
from drake_jointest.kinematics.unscented import unscented_weights
from drake_jointest.plant.rigid import SharedRigidRobot
from drake_jointest.sensors.config import ImuConfig
from drake_jointest.validation import (
    ConfigError,
    per_joint,
    require_choice,
    require_finite,
    require_nonnegative,
    require_positive,
)

#: d[theta, theta_dot, theta_ddot]/d[delta_theta, beta, theta_ddot] (diagonal): theta =
#: integral(omega_i - omega_{i-1,z}) - delta_theta (eq. 12), theta_dot = omega_i -
#: omega_{i-1,z} - beta (eq. 7-8). Multiply H's columns by it to get the filter-state Jacobian.
STATE_FROM_JOINT = np.array([-1.0, -1.0, 1.0])

#: The gyro axis of Wang's mount (assumption (2) of §2: z along the joint axis).
_Z_AXIS = np.array([0.0, 0.0, 1.0])

#: Number of sigma points of the 3-state unscented transform.
NUM_SIGMA = 7


@kernel
def _unpack(cov, i, P):
    k = 6 * i
    P[0, 0] = cov[k]
    P[0, 1] = P[1, 0] = cov[k + 1]
    P[0, 2] = P[2, 0] = cov[k + 2]
    P[1, 1] = cov[k + 3]
    P[1, 2] = P[2, 1] = cov[k + 4]
    P[2, 2] = cov[k + 5]


@kernel
def _pack(P, cov, i):
    """Stores the symmetric part of P (keeps the covariance exactly symmetric)."""
    k = 6 * i
    cov[k] = P[0, 0]
    cov[k + 1] = 0.5 * (P[0, 1] + P[1, 0])
    cov[k + 2] = 0.5 * (P[0, 2] + P[2, 0])
    cov[k + 3] = P[1, 1]
    cov[k + 4] = 0.5 * (P[1, 2] + P[2, 1])
    cov[k + 5] = P[2, 2]


@kernel
def _inv3(S, out):
    """Inverse of a 3x3 matrix by its adjugate (S is SPD here: H P H^T + R_d, R_d > 0)."""
    a, b, c = S[0, 0], S[0, 1], S[0, 2]
    d, e, f = S[1, 0], S[1, 1], S[1, 2]
    g, h, k = S[2, 0], S[2, 1], S[2, 2]
    A = e * k - f * h
    B = -(d * k - f * g)
    C = d * h - e * g
    det = a * A + b * B + c * C
    r = 1.0 / det
    out[0, 0] = A * r
    out[0, 1] = -(b * k - c * h) * r
    out[0, 2] = (b * f - c * e) * r
    out[1, 0] = B * r
    out[1, 1] = (a * k - c * g) * r
    out[1, 2] = -(a * f - c * d) * r
    out[2, 0] = C * r
    out[2, 1] = -(a * h - b * g) * r
    out[2, 2] = (a * e - b * d) * r


@kernel
def _chol3(P, L):
    """Lower Cholesky factor of a 3x3 SPD matrix (entries clipped at 0 to stay finite)."""
    L[:, :] = 0.0
    L[0, 0] = math.sqrt(max(P[0, 0], 0.0))
    if L[0, 0] > 0.0:
        L[1, 0] = P[1, 0] / L[0, 0]
        L[2, 0] = P[2, 0] / L[0, 0]
    L[1, 1] = math.sqrt(max(P[1, 1] - L[1, 0] ** 2, 0.0))
    if L[1, 1] > 0.0:
        L[2, 1] = (P[2, 1] - L[2, 0] * L[1, 0]) / L[1, 1]
    L[2, 2] = math.sqrt(max(P[2, 2] - L[2, 0] ** 2 - L[2, 1] ** 2, 0.0))


@kernel
def _propagate_covariance(P, dt, Q):
    """P <- F_d P F_d^T + Q_d with F_d = [[1, dt, 0], [0, 1, 0], [0, 0, 1]] (eq. 14).

    Table 1 prints G_d Q_d G_d^T; with eq. (14)'s Q_d, which is already the covariance of the
    discretised noise G_d v_d (the Van Loan integral of e^{Ft} G Sigma G^T e^{F^T t}), that
    would scale it by dt^2 a second time, so Q_d is added as is (tests check Q_d by expm).
    """
    p00 = P[0, 0] + 2.0 * dt * P[0, 1] + dt * dt * P[1, 1]
    p01 = P[0, 1] + dt * P[1, 1]
    p02 = P[0, 2] + dt * P[1, 2]
    P[0, 0] = p00 + Q[0, 0]
    P[0, 1] = P[1, 0] = p01 + Q[0, 1]
    P[0, 2] = P[2, 0] = p02 + Q[0, 2]
    P[1, 1] += Q[1, 1]
    P[1, 2] = P[2, 1] = P[1, 2] + Q[1, 2]
    P[2, 2] += Q[2, 2]


@kernel
def _fol_correction(P, Hx, innov, R, dx):
    """EKF correction (Table 1, "Filter gain" and "Correction") with the Joseph form; ``R``
    (3, 3): eq. (17)'s R_d = R / dt plus the upstream joints' part. Returns the innovation's
    normalized square ν^T S^-1 ν (NIS, 3 dof)."""
    PHt = P @ Hx.T
    S = Hx @ PHt + R
    Sinv = np.empty((3, 3))
    _inv3(S, Sinv)
    nis = innov @ (Sinv @ innov)
    K = PHt @ Sinv                                           # K = P H^T (H P H^T + R_d)^-1
    for r in range(3):
        dx[r] = K[r, 0] * innov[0] + K[r, 1] * innov[1] + K[r, 2] * innov[2]
    IKH = -K @ Hx
    for k in range(3):
        IKH[k, k] += 1.0
    P[:, :] = IKH @ P @ IKH.T + K @ R @ K.T                  # Joseph form of P+ = (I - KH) P-
    return nis


@kernel
def _ut_correction(P, w, a, p, theta, theta_dot, theta_ddot, d, meas, R, Wm, Wc, gamma, dx):
    """Correction with the unscented transform (Wan & van der Merwe 2000) in place of the
    first-order linearisation; the prediction is unchanged. Returns the NIS (3 dof)."""
    L = np.empty((3, 3))
    _chol3(P, L)
    E = np.zeros((NUM_SIGMA, 3))   # sigma-point deviations of [delta_theta, beta, theta_ddot]
    for j in range(3):
        for r in range(3):
            E[1 + j, r] = gamma * L[r, j]
            E[4 + j, r] = -gamma * L[r, j]
    Y = np.empty((NUM_SIGMA, 3))
    y_mean = np.zeros(3)
    for j in range(NUM_SIGMA):
        # joint variables of sigma point j (see STATE_FROM_JOINT)
        measurement_into(w, a, p, theta - E[j, 0], theta_dot - E[j, 1], theta_ddot + E[j, 2],
                         d, Y[j])
        for r in range(3):
            y_mean[r] += Wm[j] * Y[j, r]
    S = np.zeros((3, 3))
    Pxy = np.zeros((3, 3))
    for j in range(NUM_SIGMA):
        for r in range(3):
            dy_r = Y[j, r] - y_mean[r]
            for c in range(3):
                S[r, c] += Wc[j] * dy_r * (Y[j, c] - y_mean[c])
                Pxy[c, r] += Wc[j] * E[j, c] * dy_r
    S += R
    Sinv = np.empty((3, 3))
    _inv3(S, Sinv)
    K = Pxy @ Sinv
    nu = np.empty(3)
    for r in range(3):
        innov = meas[r] - y_mean[r]
        nu[r] = innov
        for c in range(3):
            dx[c] += K[c, r] * innov
    P[:, :] = P - K @ S @ K.T
    return nu @ (Sinv @ nu)


@kernel
def cascade_step(R_JF, p_JF_J, g0, D, dt, Qd, Rd, Rw, gyro, accel, propagate, trapezoid,
                 use_ut, Wm, Wc, gamma, theta, theta_dot, theta_ddot, beta, cov, skipped, nis):
    """One sample of Table 1 for all joints; updates the state arrays in place.

    ``theta`` .. ``cov`` hold the a-posteriori estimate of the previous sample on entry (or
    the initial a-priori one when ``propagate`` is False) and of this sample on return.
    ``skipped[i]`` is 1 when joint i's correction was skipped for a non-finite sample;
    ``nis[i]`` its innovation's NIS (3 dof; NaN when skipped).
    ``Rw`` (n,): the gyro's per-sample variance; with the upstream joints' covariances it
    enters joint i's accelerometer noise (estimators/imu_upstream.py add_upstream_noise).
    """
    n = theta.shape[0]
    w = np.zeros(3)
    a = np.zeros(3)
    p = -g0.copy()                                           # §2.1: p_0 = -g_0
    P = np.empty((3, 3))
    H = np.empty((3, 3))
    y = np.empty(3)
    innov = np.empty(3)
    dx = np.empty(3)
    R = np.empty((3, 3))
    x_i = np.empty(3)
    C_up = np.zeros((n, 3, 3))
    for i in range(n):
        _unpack(cov, i, P)
        th, thd_prev, thdd, b = theta[i], theta_dot[i], theta_ddot[i], beta[i]
        omega = gyro[i]
        gyro_ok = math.isfinite(omega)
        if gyro_ok:
            thd = omega - w[2] - b   # eq. (7)-(8); Table 1 prints "theta^-" for this velocity
        else:
            thd = thd_prev + thdd * dt
        if propagate:
            # Table 1: theta-(k+1) = theta+(k) + theta_dot+(k) dt (rectangle rule, lags the
            # truth by theta_dot dt / 2); "trapezoid" averages it with this sample's velocity.
            if trapezoid:
                th = th + 0.5 * (thd_prev + thd) * dt
            else:
                th = th + thd_prev * dt
            _propagate_covariance(P, dt, Qd[i])              # beta-, theta_ddot- unchanged
        meas = accel[3 * i:3 * i + 3]
        if gyro_ok and math.isfinite(meas[0]) and math.isfinite(meas[1]) \
                and math.isfinite(meas[2]):
            dx[:] = 0.0
            R[:, :] = 0.0
            for k in range(3):
                R[k, k] = Rd[i, k]                                   # eq. (17): R_d = R / dt
            x_i[0] = th
            x_i[1] = thd
            x_i[2] = thdd
            # the upstream estimates' uncertainty (their velocity is the gyro's, eq. 7-8)
            add_upstream_noise(R_JF, p_JF_J, g0, theta, theta_dot, theta_ddot, C_up, i, x_i,
                               D[i], 1.0, 0.0, False, True, _Z_AXIS, R)
            if use_ut:
                nis[i] = _ut_correction(P, w, a, p, th, thd, thdd, D[i], meas, R, Wm, Wc,
                                        gamma, dx)
            else:
                measurement_into(w, a, p, th, thd, thdd, D[i], y)          # eq. (15)
                measurement_jacobian_into(w, a, p, th, thd, thdd, D[i], H)  # eq. (16), (A.2)
                for c in range(3):
                    H[:, c] *= STATE_FROM_JOINT[c]
                for r in range(3):
                    innov[r] = meas[r] - y[r]
                nis[i] = _fol_correction(P, H, innov, R, dx)
            th = th - dx[0]          # theta+ = theta- + delta_theta- - delta_theta+  (Table 1)
            b = b + dx[1]
            thdd = thdd + dx[2]
            thd = omega - w[2] - b   # Table 1 prints "theta_ddot^+" for this velocity
            skipped[i] = 0.0
        else:
            skipped[i] = 1.0
            nis[i] = np.nan
        theta[i], theta_dot[i], theta_ddot[i], beta[i] = th, thd, thdd, b
        _pack(P, cov, i)
        # joint i's [theta, theta_dot, theta_ddot] covariance for the joints after it: the
        # filter's [delta_theta, beta, theta_ddot] times STATE_FROM_JOINT, plus the gyro's
        # white noise on the velocity omega_i - omega_{i-1,z} - beta
        for r in range(3):
            for c in range(3):
                C_up[i, r, c] = STATE_FROM_JOINT[r] * P[r, c] * STATE_FROM_JOINT[c]
        C_up[i, 1, 1] += Rw[i]
        # the a-posteriori estimate of joint i feeds joint i+1 (cascade, eq. 4-6)
        propagate_link(R_JF[i], p_JF_J[i], w, a, p, th, thd, thdd, w, a, p)


@kernel
def cascade_run(R_JF, p_JF_J, g0, D, dt, Qd, Rd, Rw, gyro, accel, trapezoid, use_ut, Wm, Wc,
                gamma, theta, theta_dot, theta_ddot, beta, cov, skipped, nis):
    """:func:`cascade_step` over the rows of ``gyro`` (N, n) and ``accel`` (N, 3n); the state
    arguments are (N, .) outputs whose row 0 holds the initial (a-priori) values on entry."""
    N = gyro.shape[0]
    for k in range(N):
        if k > 0:
            theta[k] = theta[k - 1]
            theta_dot[k] = theta_dot[k - 1]
            theta_ddot[k] = theta_ddot[k - 1]
            beta[k] = beta[k - 1]
            cov[k] = cov[k - 1]
        cascade_step(R_JF, p_JF_J, g0, D, dt, Qd, Rd, Rw, gyro[k], accel[k], k > 0, trapezoid,
                     use_ut, Wm, Wc, gamma, theta[k], theta_dot[k], theta_ddot[k], beta[k],
                     cov[k], skipped[k], nis[k])


# ------------------------------------------------------------------------------ configuration
# Defaults: the paper's IMU (Sparkfun 9-DOF stick, §4) with the datasheet-class values that
# drake_jointest.sensors.ImuConfig documents and simulates (ITG-3200 gyro: angle random walk
# 0.03 deg/s/sqrt(Hz), rate random walk 0.003 deg/s/sqrt(s); ADXL345: 0.29 / 0.29 / 0.43
# mg/sqrt(Hz) for x / y / z). sigma_gamma (the jerk of the random-walk acceleration model,
# eq. 13) is a tuning value for a gimbal moved by hand.
_IMU = ImuConfig()


@dc.dataclass
class ImuEkfConfig:
    """Settings of :class:`CascadeImuEkf`.

    Per-joint lists take either one entry (used for every joint) or one per joint;
    ``sigma_a`` and ``initial_std`` take 3 entries (every joint) or 3 per joint.
    """

    #: IMU sampling rate (75 Hz in the paper).
    rate_hz: float = 75.0
    #: sigma_w: gyro angle random walk density, rad/s/sqrt(Hz) (eq. 11).
    sigma_w: list[float] = dc.field(default_factory=lambda: [_IMU.gyro_noise_density])
    #: sigma_beta: gyro bias rate random walk density, rad/s^2/sqrt(Hz) (eq. 11).
    sigma_beta: list[float] = dc.field(default_factory=lambda: [_IMU.gyro_bias_random_walk])
    #: sigma_gamma: density of the fictitious jerk noise, rad/s^3/sqrt(Hz) (eq. 13).
    sigma_gamma: list[float] = dc.field(default_factory=lambda: [3.0])
    #: sigma_a per axis (x, y, z): accelerometer noise density, m/s^2/sqrt(Hz) (eq. 11, 17).
    sigma_a: list[float] = dc.field(default_factory=lambda: list(_IMU.accel_noise_density))
    #: theta_{i,o}, beta_{i,o}, theta_ddot_{i,o} of Table 1 (rad, rad/s, rad/s^2).
    initial_theta: list[float] = dc.field(default_factory=lambda: [0.0])
    initial_bias: list[float] = dc.field(default_factory=lambda: [0.0])
    initial_theta_ddot: list[float] = dc.field(default_factory=lambda: [0.0])
    #: sqrt(diag(P_{i,o})) for [delta_theta, beta, theta_ddot] (rad, rad/s, rad/s^2).
    initial_std: list[float] = dc.field(default_factory=lambda: [0.05, 0.02, 1.0])
    #: "fol" (EKF, first-order linearisation) or "ut" (unscented transform in the correction).
    approximation: str = "fol"
    #: Mean angle propagation: "rectangle" is Table 1 as printed (theta+ + theta_dot+ dt, a lag
    #: of theta_dot dt / 2, 0.5 deg at 1.5 rad/s and 75 Hz); "trapezoid" integrates the
    #: bias-corrected gyro with the trapezoidal rule (same covariance propagation).
    integration: str = "trapezoid"
    #: Unscented-transform parameters alpha, beta, kappa (Wan & van der Merwe 2000). The
    #: defaults (1, 2, 0) keep every covariance weight >= 0, so P stays positive definite.
    ut_alpha: float = 1.0
    ut_beta: float = 2.0
    ut_kappa: float = 0.0

    def validate(self, prefix: str = "") -> None:
        pre = f"{prefix}." if prefix else ""
        require_positive(f"{pre}rate_hz", self.rate_hz)
        for name in ("sigma_w", "sigma_beta", "sigma_gamma", "sigma_a", "initial_std"):
            value = getattr(self, name)
            if len(value) == 0:
                raise ConfigError(f"{pre}{name} must not be empty")
            require_positive(f"{pre}{name}", value)
        for name in ("initial_theta", "initial_bias", "initial_theta_ddot"):
            if len(getattr(self, name)) == 0:
                raise ConfigError(f"{pre}{name} must not be empty")
            require_finite(f"{pre}{name}", getattr(self, name))
        require_choice(f"{pre}approximation", self.approximation, ("fol", "ut"))
        require_choice(f"{pre}integration", self.integration, ("trapezoid", "rectangle"))
        require_positive(f"{pre}ut_alpha", self.ut_alpha)
        require_nonnegative(f"{pre}ut_beta", self.ut_beta)
        require_finite(f"{pre}ut_kappa", self.ut_kappa)
        if self.ut_alpha ** 2 * (3.0 + self.ut_kappa) <= 0.0:
            raise ConfigError(f"{pre}ut_kappa: need alpha^2 (3 + kappa) > 0, got kappa "
                              f"{self.ut_kappa!r}")



def discrete_process_noise(dt: float, sigma_w, sigma_beta, sigma_gamma) -> np.ndarray:
    """Q_d of eq. (14) for each joint, (n, 3, 3)."""
    sw2, sb2, sg2 = (np.asarray(s, dtype=float) ** 2 for s in (sigma_w, sigma_beta, sigma_gamma))
    Q = np.zeros((sw2.size, 3, 3))
    Q[:, 0, 0] = sw2 * dt + sb2 * dt ** 3 / 3.0               # eq. (14)
    Q[:, 0, 1] = Q[:, 1, 0] = 0.5 * sb2 * dt ** 2
    Q[:, 1, 1] = sb2 * dt
    Q[:, 2, 2] = sg2 * dt
    return Q


@dc.dataclass(frozen=True)
class _FilterData:
    """Everything :func:`cascade_step` needs besides the state, precomputed once."""

    chain: SerialChain
    D: np.ndarray
    dt: float
    Qd: np.ndarray
    Rd: np.ndarray
    Rw: np.ndarray      # (n,) gyro variance per sample
    trapezoid: bool
    use_ut: bool
    Wm: np.ndarray
    Wc: np.ndarray
    gamma: float
    x0: np.ndarray      # (4, n): theta, theta_dot, theta_ddot, beta initial values
    cov0: np.ndarray    # (6n,)

    @staticmethod
    def Make(chain: SerialChain, sensor_offsets, config: ImuEkfConfig) -> "_FilterData":
        config.validate("config")
        n = chain.num_joints
        D = chain.check_offsets(sensor_offsets)
        dt = 1.0 / config.rate_hz
        sw, sb, sg = (per_joint(f"config.{f}", getattr(config, f), n)[:, 0]
                      for f in ("sigma_w", "sigma_beta", "sigma_gamma"))
        sa = per_joint("config.sigma_a", config.sigma_a, n, 3)
        std0 = per_joint("config.initial_std", config.initial_std, n, 3)
        th0, b0, thdd0 = (per_joint(f"config.{f}", getattr(config, f), n)[:, 0]
                          for f in ("initial_theta", "initial_bias", "initial_theta_ddot"))
        cov0 = np.zeros((n, 6))
        cov0[:, [0, 3, 5]] = std0 ** 2                       # P_{i,o}, diagonal
        Wm, Wc, gamma = unscented_weights(config.ut_alpha, config.ut_beta, config.ut_kappa)
        return _FilterData(chain=chain, D=D, dt=dt, Qd=discrete_process_noise(dt, sw, sb, sg),
                           Rd=np.ascontiguousarray(sa ** 2 / dt),     # eq. (17)
                           Rw=np.ascontiguousarray(sw ** 2 / dt),
                           trapezoid=config.integration == "trapezoid",
                           use_ut=config.approximation == "ut", Wm=Wm, Wc=Wc, gamma=gamma,
                           x0=np.vstack([th0, np.zeros(n), thdd0, b0]), cov0=cov0.ravel())

    def kernel_args(self):
        c = self.chain
        return (c.R_JF, c.p_JF_J, c.g_F0, self.D, self.dt, self.Qd, self.Rd, self.Rw)


def sensor_offsets_from_imus(chain: SerialChain, imus: list[ImuConfig]) -> np.ndarray:
    """d_i (n, 3) of the IMUs of a ``LinkImusConfig`` (one per joint, in joint order, each on
    link i's body with S_i's orientation = J_i); ConfigError names the IMU otherwise."""
    poses = [RigidTransform(RollPitchYaw(np.asarray(m.rpy, dtype=float)),
                            np.asarray(m.xyz, dtype=float)) for m in imus]
    return chain.offsets_from_sensor_poses([m.body for m in imus], poses)


def imu_configs_for_chain(chain: SerialChain, offsets, **imu_fields) -> list[ImuConfig]:
    """ImuConfigs that mount IMU i on link i at offset d_i with the paper's orientation
    (assumptions (1)-(5) of §2); ``imu_fields`` set the noise fields of every IMU."""
    D = chain.check_offsets(offsets)
    out = []
    for i in range(chain.num_joints):
        X_BS = chain.sensor_pose_in_body(i, D[i])
        out.append(ImuConfig(body=chain.body_names[i], xyz=list(X_BS.translation()),
                             rpy=list(RollPitchYaw(X_BS.rotation()).vector()), **imu_fields))
    return out


# ------------------------------------------------------------------------------ the system
class CascadeImuEkf(LeafSystem):
    """Cascade EKF (or UKF) of Wang, Chen & Tomizuka (2013), Table 1, for an n-joint chain.

    .. pydrake_system::

        name: CascadeImuEkf
        input_ports:
        - link_gyro
        - link_accel
        output_ports:
        - theta
        - theta_dot
        - theta_ddot
        - gyro_bias
        - covariance
        - correction_skipped
        - nis

    - ``link_gyro`` (n): z-gyro of IMU i (rad/s); ``link_accel`` (3n): specific force of IMU i
      in its frame S_i (m/s^2), IMU i on link i with S_i's orientation = J_i (z along joint i).
    - ``theta``, ``theta_dot``, ``theta_ddot``, ``gyro_bias`` (n each): the a-posteriori
      estimate at the last sample (radians at the link).
    - ``covariance`` (6n): per joint the upper triangle [P00, P01, P02, P11, P12, P22] of the
      3x3 covariance of [delta_theta, beta, theta_ddot]; P00 is the variance of theta.
    - ``correction_skipped`` (n): 1 where the last sample of that joint was not finite, so the
      correction was skipped and the estimate only propagated (0 otherwise).
    - ``nis`` (n): the last sample's normalized innovation square ν^T S^-1 ν per joint (3
      dof; NaN where skipped), for consistency tests.

    A periodic discrete update at ``config.rate_hz`` (first sample at t = 0) runs Table 1 once;
    all outputs are state, so the filter may sit in a feedback loop.
    """

    def __init__(self, *, chain: SerialChain, sensor_offsets: np.ndarray,
                 config: ImuEkfConfig) -> None:
        LeafSystem.__init__(self)
        self._data = data = _FilterData.Make(chain, sensor_offsets, config)
        self._args = data.kernel_args()
        self._ut_args = (data.trapezoid, data.use_ut, data.Wm, data.Wc, data.gamma)
        n = chain.num_joints
        self._gyro = self.DeclareVectorInputPort("link_gyro", n)
        self._accel = self.DeclareVectorInputPort("link_accel", 3 * n)
        initial = {"theta": data.x0[0], "theta_dot": data.x0[1], "theta_ddot": data.x0[2],
                   "gyro_bias": data.x0[3], "covariance": data.cov0,
                   "correction_skipped": np.zeros(n), "nis": np.full(n, np.nan)}
        for name, value in initial.items():
            self.DeclareStateOutputPort(name, self.DeclareDiscreteState(value))
        self._started = self.DeclareDiscreteState(np.zeros(1))
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=data.dt, offset_sec=0.0,
                                                update=self._update)

    @property
    def chain(self) -> SerialChain:
        return self._data.chain

    def _update(self, context, discrete_state) -> None:
        # discrete_state arrives holding the current state; the kernel updates it in place.
        x = [discrete_state.get_mutable_vector(k).get_mutable_value() for k in range(8)]
        cascade_step(*self._args, self._gyro.Eval(context), self._accel.Eval(context),
                     x[7][0] > 0.0, *self._ut_args, *x[:7])  # (trapezoid, use_ut, Wm, Wc, gamma)
        x[7][0] = 1.0


def AddCascadeImuEkf(builder: DiagramBuilder, *, config: ImuEkfConfig,
                     sensor_offsets: np.ndarray, chain: SerialChain | None = None,
                     model: str | None = None, name: str = "imu_ekf",
                     link_gyro: OutputPort | None = None,
                     link_accel: OutputPort | None = None) -> CascadeImuEkf:
    """Adds a :class:`CascadeImuEkf` named ``name`` for ``chain`` (or the rigid ``model``) and
    connects ``link_gyro`` / ``link_accel`` when given; ConfigError for a port of the wrong
    size."""
    if (chain is None) == (model is None):
        raise ConfigError("AddCascadeImuEkf: give exactly one of chain= or model=")
    if chain is None:
        chain = SharedRigidRobot(model).chain
    ekf = builder.AddNamedSystem(name, CascadeImuEkf(chain=chain, sensor_offsets=sensor_offsets,
                                                     config=config))
    for port, source in ((ekf.get_input_port(0), link_gyro), (ekf.get_input_port(1), link_accel)):
        if source is None:
            continue
        if source.size() != port.size():
            raise ConfigError(f"{name}: {port.get_name()} needs {port.size()} values "
                              f"({chain.num_joints} joints), the connected port "
                              f"{source.get_name()!r} has {source.size()}")
        builder.Connect(source, port)
    return ekf


# ------------------------------------------------------------------------------ batch form
@dc.dataclass
class ImuEkfResult:
    """Estimates per sample: (N, n) arrays, ``covariance`` (N, 6n) as on the output port."""

    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray
    gyro_bias: np.ndarray
    covariance: np.ndarray
    correction_skipped: np.ndarray
    #: The innovation's NIS per joint (3 dof; NaN where the correction was skipped).
    nis: np.ndarray

    def theta_std(self) -> np.ndarray:
        """Standard deviation of theta (N, n)."""
        return np.sqrt(self.covariance[:, 0::6])


def run_cascade_imu_ekf(*, chain: SerialChain, sensor_offsets: np.ndarray,
                        config: ImuEkfConfig, link_gyro: np.ndarray,
                        link_accel: np.ndarray) -> ImuEkfResult:
    """The same filter as :class:`CascadeImuEkf` over logged samples (rows at ``rate_hz``,
    first row = the system's sample at t = 0); identical numbers, no Simulator."""
    data = _FilterData.Make(chain, sensor_offsets, config)
    n = chain.num_joints
    gyro = np.ascontiguousarray(link_gyro, dtype=float)
    accel = np.ascontiguousarray(link_accel, dtype=float)
    if gyro.ndim != 2 or gyro.shape[1] != n or accel.shape != (gyro.shape[0], 3 * n):
        raise ConfigError(f"link_gyro must be (N, {n}) and link_accel (N, {3 * n}), got "
                          f"{gyro.shape} and {accel.shape}")
    N = gyro.shape[0]
    out = [np.empty((N, n)) for _ in range(4)] + [np.empty((N, 6 * n)), np.empty((N, n)),
                                                  np.empty((N, n))]
    for k in range(4):
        out[k][0] = data.x0[k]
    out[4][0] = data.cov0
    cascade_run(*data.kernel_args(), gyro, accel, data.trapezoid, data.use_ut, data.Wm, data.Wc,
                data.gamma, *out)
    return ImuEkfResult(*out)
