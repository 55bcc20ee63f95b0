"""Link IMUs fused with the motor encoders: the cascade of Wang, Chen & Tomizuka (2013) with
the motor-side angle of Chen & Tomizuka (2014) eq. (3) as an extra measurement per joint.

Per joint i the filter holds x = [theta, theta_dot, theta_ddot, beta, delta_m, psi, eps_x,
eps_y] (load-side angle, velocity, acceleration, gyro bias, error of the motor-side angle, the
IMU's mount error about the joint axis and its tilts about the joint frame's x and y axes) and
runs at the encoder rate, so the motor-side measurement is used on every tick and the IMU
samples at their own rate (75 Hz in the paper) on the tick where each was taken:

- prediction: constant acceleration driven by white jerk of density sigma_gamma (eq. 13's
  model, here with theta_dot in the state), random-walk gyro bias (eq. 11) and a random-walk
  motor-side error delta_m (the deflection model's error: stiffness, zero offset, hysteresis
  change slowly with the load, so they are not white at the encoder rate);
- motor-side measurement, every tick: z_m = q_l° = N^-1 q_m - delta (eq. 3) = theta + delta_m
  + encoder quantization;
- motor-side velocity, every tick where given: z_v = N^-1 (q_m,k - q_m,k-1) / dt (the
  encoder's backward difference) = theta_dot + the deflection rate. The deflection rate is
  not white (it rings at the joint's modes and follows the load), so its variance is
  measured as the filter runs rather than chosen: on each IMU sample the gyro gives
  theta_dot (its innovation added to the predicted rate) independently of z_v, and the
  running mean square of z_v minus that, the gyro's predicted noise taken off, is the
  deflection rate's variance s (:mod:`.velocity_noise`: fast when it rises, over
  ``velocity_noise_window_s`` when it falls, which holds it 1.7-1.9x above a Gaussian
  residual's variance); the measurement noise is
  ``velocity_noise_scale``^2 max(s, floor^2), the scale standing for the correlation that
  a white model ignores. Without it the filter coasted on its acceleration between two IMU
  samples (13 ms), and its velocity error on the wrist was 4x KKF-Online's (docs/imu_arm.md);
- psi: a hand-mounted IMU turned by psi about the joint axis reads gravity as if the joint
  were turned by psi, which no IMU-only filter can tell from theta; the motor-side angle can
  (delta_m's prior is far tighter than a mount's), so it is a state: the accelerometer rows
  are Rz(psi)^T h; the tilts likewise (a reading R(eps)^T f, the exact turn: to first order
  f - eps x f; a gyro along z + eps x z), with the mount tolerance as their prior;
- IMU sample of joint i (cascade order, eq. 4-6): gyro omega_i - omega_{i-1,z} = theta_dot +
  beta (eq. 7-8) and the three accelerometer rows h (eq. 10 / 15) rotated into J_i, where
  (omega, alpha, p) of F_{i-1} come from the *fused* a-posteriori estimates of joints 1..i-1.
  A gyro along any axis s of J_i up to :data:`FUSED_GYRO_AXIS_TOL` off the joint axis reads
  s . omega_i / s_z = theta_dot + beta + omega_{i-1,z} + (s_x omega_x + s_y omega_y) / s_z, the
  last part from the same upstream estimates;
- optionally (:class:`EndEffectorAccel`) an accelerometer on the last link at its own rate
  and mount as three more rows of the last joint's stage (:func:`ee_update`).

Honest covariances: the upstream joints' uncertainty enters joint i's measurement noise
(:func:`~drake_jointest.estimators.imu_upstream.add_upstream_noise`, shared with Wang's
filter), and so does the lever arm's tolerance (``add_mount_noise``).

Without the motor-side measurement (``use_motor=False``) the same kernel is an IMU-only
filter (gyro as a measurement rather than Wang's input); the Wang EKF/UKF themselves are
:mod:`drake_jointest.estimators.imu_ekf`.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import DiagramBuilder, LeafSystem, OutputPort

from drake_jointest.estimators.imu_upstream import (
    add_mount_noise,
    add_tilt_noise,
    add_upstream_noise,
    up_state,
)
from drake_jointest.estimators.velocity_noise import (
    track_velocity_noise,
    validate_velocity_noise,
    velocity_noise_variance,
    velocity_noise_weights,
)
from drake_jointest.jit import kernel
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.kinematics.recursion import (
    measurement_into,
    measurement_jacobian_into,
    propagate_link,
)
from drake_jointest.sensors.config import ImuConfig
from drake_jointest.validation import (
    ConfigError,
    DataError,
    per_joint,
    require_nonnegative,
    require_positive,
)

_Z_AXIS = np.array([0.0, 0.0, 1.0])

#: State size per joint: theta, theta_dot, theta_ddot, beta, delta_m, psi, and the mount's
#: tilts eps_x, eps_y about the sensor's x and y axes.
NX = 8
#: Largest angle between an IMU's z axis (its uniaxial gyro) and +-joint axis (rad) that the
#: IMU-only methods accept as "along the axis" (Wang's filter takes the gyro as the joint
#: rate); mount tolerances are far below it.
GYRO_AXIS_TOL = math.radians(5.0)
#: Largest angle the fused cascade accepts: a gyro along s (in J_i) reads s.omega_i =
#: s_z theta_dot + s.(omega_i - theta_dot z), the second part from the upstream estimates, so
#: it measures theta_dot with its noise scaled by 1 / |s_z| (<= 5.8 here); nearer the
#: perpendicular it says next to nothing about the joint.
FUSED_GYRO_AXIS_TOL = math.radians(80.0)
#: A joint axis or a lever arm within this angle of gravity is reported as unobservable.
GRAVITY_ALIGNED_TOL = math.radians(10.0)


# ------------------------------------------------------------------------------ mounts
@dc.dataclass(frozen=True)
class JointFrameMounts:
    """The IMUs expressed in the joint frames J_i: lever arm d_i = p_JS_J (n, 3), rotation
    R_JS (n, 3, 3) of the sensor frame, and the sign of the gyro axis along z_J (n,)."""

    offsets: np.ndarray
    R_JS: np.ndarray
    gyro_sign: np.ndarray

    @property
    def gyro_axis(self) -> np.ndarray:
        """s_i (n, 3): each gyro's axis (the sensor's z) in J_i."""
        return np.ascontiguousarray(self.R_JS[:, :, 2])

    def accel_in_joint_frames(self, link_accel: np.ndarray) -> np.ndarray:
        """``link_accel`` (N, 3n) in S_i rotated into J_i."""
        a = np.asarray(link_accel, dtype=float)
        n = self.offsets.shape[0]
        out = np.empty_like(a)
        for i in range(n):
            out[:, 3 * i:3 * i + 3] = a[:, 3 * i:3 * i + 3] @ self.R_JS[i].T
        return out

    def gyro_in_joint_frames(self, link_gyro: np.ndarray) -> np.ndarray:
        """``link_gyro`` (N, n) over s_z: in units of the joint rate (the sign for a gyro
        along -z; the fused cascade removes the part of the other axes)."""
        return np.asarray(link_gyro, dtype=float) / self.R_JS[:, 2, 2]


def joint_frame_mounts(chain: SerialChain, imus: list[ImuConfig], *,
                       axis_tol: float = GYRO_AXIS_TOL) -> JointFrameMounts:
    """The mounts of ``imus`` (one per joint, IMU i on link i) in the joint frames. Any
    rotation of the sensor about the joint axis, and a gyro pointing along -z, is accepted
    (the accelerometer is rotated into J_i), and a gyro up to ``axis_tol`` off the axis
    (:data:`GYRO_AXIS_TOL` for the IMU-only methods, :data:`FUSED_GYRO_AXIS_TOL` for the
    fused cascade); ConfigError names the joint when the IMU is on another body or its gyro
    axis is further off (a uniaxial gyro then does not measure the joint rate)."""
    n = chain.num_joints
    if len(imus) != n:
        raise ConfigError(f"link_imus.imus must have {n} entries (one per joint, in joint "
                          f"order), got {len(imus)}")
    D, R, sign = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty(n)
    for i, m in enumerate(imus):
        if chain.body_names and m.body != chain.body_names[i]:
            raise ConfigError(f"link_imus.imus[{i}].body must be {chain.body_names[i]!r} (the "
                              f"child of joint {i + 1}), got {m.body!r}")
        X_BS = RigidTransform(RollPitchYaw(np.asarray(m.rpy, dtype=float)),
                              np.asarray(m.xyz, dtype=float))
        X_JS = chain.X_BJ[i].inverse() @ X_BS
        R_JS = X_JS.rotation().matrix()
        cos_axis = float(R_JS[2, 2])            # z_S . z_J
        if abs(cos_axis) < math.cos(axis_tol):
            raise ConfigError(
                f"link_imus.imus[{i}] (joint {i + 1}): the gyro axis z of the IMU is "
                f"{math.degrees(math.acos(min(1.0, abs(cos_axis)))):.1f} deg from the joint "
                f"axis (at most {math.degrees(axis_tol):.0f} accepted here); mount it with z "
                f"nearer the axis (any rotation about it is accepted)")
        D[i] = X_JS.translation()
        R[i] = R_JS
        sign[i] = 1.0 if cos_axis > 0 else -1.0
    return JointFrameMounts(offsets=D, R_JS=R, gyro_sign=sign)


def observability_warnings(chain: SerialChain, offsets: np.ndarray, theta) -> list[str]:
    """One line per joint whose angle the accelerometer cannot see at the pose ``theta``:
    its axis along gravity (gravity does not turn with the joint: pure gyro integration,
    the caveat of Wang et al. §2), or its lever arm (the part normal to the axis) along
    gravity (the tangential acceleration then points where gravity's change with the angle
    does: angle and angular acceleration cannot be told apart)."""
    X = chain.link_poses(theta)
    g = chain.g_F0 / np.linalg.norm(chain.g_F0)
    out = []
    for i in range(chain.num_joints):
        # J_i = F_{i-1} rotated by theta_i about z: same z, lever arm rotated
        R_0F = X[i].rotation().matrix()
        z = R_0F[:, 2]
        c = abs(float(z @ g))
        if c > math.cos(GRAVITY_ALIGNED_TOL):
            out.append(f"joint {i + 1}: its axis is within {math.degrees(math.acos(min(c, 1))):.0f}"
                       f" deg of gravity: the accelerometer cannot see its angle (gyro "
                       f"integration only, or the motor-side angle)")
            continue
        ct, st = math.cos(float(theta[i])), math.sin(float(theta[i]))
        Rz = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
        d = R_0F @ Rz @ np.asarray(offsets[i], dtype=float)
        r = d - (d @ z) * z
        if np.linalg.norm(r) > 1e-9 and abs(float(r @ g)) / np.linalg.norm(r) \
                > math.cos(GRAVITY_ALIGNED_TOL):
            out.append(f"joint {i + 1}: the IMU's lever arm is along gravity: its angle and "
                       f"angular acceleration are hard to separate; mount it off the vertical")
    return out


# ------------------------------------------------------------------------------ configuration
@dc.dataclass
class ImuFusionConfig:
    """Noise model of :func:`run_imu_fusion` (per joint lists: one entry or one per joint).

    ``sigma_gamma`` None takes the rule of :func:`jerk_noise_from_trajectory`; the IMU values
    default to the data sheets of Wang et al.'s IMU (``ImuConfig``'s defaults)."""

    #: Gyro angle random walk density [rad/s/sqrt(Hz)] (eq. 11).
    sigma_w: list[float] = dc.field(default_factory=lambda: [ImuConfig().gyro_noise_density])
    #: Gyro bias random walk density [rad/s^2/sqrt(Hz)] (eq. 11).
    sigma_beta: list[float] = dc.field(default_factory=lambda: [ImuConfig().gyro_bias_random_walk])
    #: Accelerometer noise density per axis [m/s^2/sqrt(Hz)] (eq. 17).
    sigma_a: list[float] = dc.field(default_factory=lambda: list(ImuConfig().accel_noise_density))
    #: Jerk density [rad/s^3/sqrt(Hz)] (eq. 13); None: from the trajectory.
    sigma_gamma: list[float] | None = None
    #: White noise of the motor-side angle per tick [rad at the link]: the encoder's quantum
    #: over the gear (uniform, std quantum / sqrt(12)) is far below it; this also covers the
    #: eq. (3) lag's discretisation.
    sigma_motor: list[float] = dc.field(default_factory=lambda: [1e-4])
    #: Initial std of the motor-side error delta_m [rad]: joint zero offset (0.02 deg class)
    #: plus the stiffness error times the static deflection.
    motor_offset_std: list[float] = dc.field(default_factory=lambda: [5e-4])
    #: Random-walk density of delta_m [rad/sqrt(s)]: the deflection model's error changes with
    #: the load, slowly. Still a chosen value (no rule derived yet, docs/imu_arm.md); the
    #: results do not depend on it: 1e-8 and 3e-6 give the same RMS to 4 digits over 60 s.
    motor_offset_walk: list[float] = dc.field(default_factory=lambda: [3e-6])
    #: Tolerance (std) of each IMU's mount angles [rad], a documented value of the mounting
    #: (not the installed IMU's error): a bracket aligned by hand to the link's edges, 1 deg
    #: per axis as for the gimbal's IMUs (sensors.errors.draw_link_imu_errors' distribution).
    #: Rule: it is the prior std of the mount's tilts about the joint frame's x and y axes,
    #: states of the filter (a constant tilt is a bias, not white noise: as noise the filter
    #: would average it away over a hold), and of psi about the axis with
    #: ``mount_yaw_std`` null.
    mount_angle_std: float = math.radians(1.0)
    #: Tolerance (std) of each IMU's lever arm per axis [m] (2 mm: a bracket placed by hand).
    #: Rule: lever_std^2 A A^T on the accelerometer, A = [alpha]x + [omega]x [omega]x.
    mount_offset_std: float = 2e-3
    #: Prior std of each IMU's mount angle about its joint axis [rad]; null: the rule,
    #: ``mount_angle_std``. Default 0.1 rad, chosen on the realistic arm (docs/imu_arm.md):
    #: with the rule's 1 deg and the accelerometer noise below, J2 is 7 % worse than
    #: KKF-Online on the square path (the prior holds psi back while the motor-side angle
    #: finds it).
    mount_yaw_std: list[float] | None = dc.field(default_factory=lambda: [0.1])
    #: Extra accelerometer noise [m/s^2] per axis beyond the rule's (data sheet or the static
    #: start's measured variance, whichever is larger, plus the lever arm's tolerance). Still
    #: chosen on the realistic arm (docs/imu_arm.md), not derived: with 0 (the rule alone) the
    #: covariance is nearer calibrated and J2 is 40-78 % better, but the cascade, which
    #: neglects the correlation between joints and takes constant model errors as white,
    #: drifts during a 10-minute hold (J2 1.5x, J3 3.4x, J4 1.2x, J5 1.7x KKF-Online, NEES
    #: of J3 inside its band 83 % of the time). ``accel_correlated_std`` at the data sheet's
    #: cross-axis sensitivity (1 % of g) instead nearly replaces it (docs/imu_arm.md).
    accel_model_std: float = 0.5
    #: Extra gyro noise [rad/s] per sample beyond the rule's; 0: the tilt states carry what a
    #: gyro axis off the joint axis reads (the rule).
    gyro_model_std: float = 0.0
    #: Std per axis [m/s^2] of the accelerometer's correlated error: an error that stays put
    #: while the reading does (a hold), so that averaging more samples of it tells nothing
    #: more. A Schmidt "consider" parameter c (not estimated: the filter carries its
    #: cross-covariance with the state, :func:`_update_consider`), stationary with this std,
    #: the same while the predicted reading stays within one ``accel_resolution`` of where
    #: it was drawn, a new draw once it has moved further (in motion: white). 0: off
    #: (white noise only); None: the rule, the quantization std accel_resolution / sqrt(12)
    #: (a constant input sits at a constant place within its quantum).
    accel_correlated_std: float | None = 0.0
    #: The accelerometer's quantum [m/s^2] (ImuConfig's, the data sheet's LSB): the scale of
    #: the correlated error's decorrelation and, with ``accel_correlated_std`` null, its std.
    accel_resolution: float = ImuConfig().accel_resolution
    #: With the correlated error on: the upstream joints' angle part of the cascade's
    #: upstream noise (add_upstream_noise with the angle's column of their covariance) is
    #: part of it, not white (an upstream angle error stays put in a hold as the reading
    #: does); measured: no change to 3 digits on the realistic arm.
    consider_upstream_angles: bool = True
    #: Use the motor-side measurement (False: IMU only).
    use_motor: bool = True
    #: Use the encoder's velocity (``motor_velocity`` given to :func:`run_imu_fusion`, or the
    #: system's ``motor_velocity`` input connected) as a measurement of theta_dot (with
    #: use_motor).
    use_motor_velocity: bool = True
    #: The velocity measurement's noise std over the measured std of the deflection rate
    #: (module docstring): 2 stands for the correlation of a rate that rings at the joint's
    #: modes. Chosen over the realistic arm and 12 drawn ones (docs/imu_arm.md, measured
    #: against KKF-Online before kkf.r_floor): with a 0.3 s fall, 1.5 lets J4's angle follow
    #: the deflection (worse than KKF-Online on 7 of 13 arms against 5 with 2); 3 costs
    #: velocity (J6 1.06x KKF-Online against 0.89x with 2 on the first 3 arms, 1 s fall).
    velocity_noise_scale: float = 2.0
    #: Time [s] over which the deflection rate's measured variance falls when the rate calms
    #: (per IMU sample, 1 / (rate * window) of the way to the new square).
    velocity_noise_window_s: float = 0.5
    #: Time [s] over which it rises: short, so that the first swing of a move is not fused
    #: with the variance of the rest before it (with the rise as slow as the fall, J4 is
    #: worse than KKF-Online on 10 of 13 arms instead of 3, up to +25 %, as measured above).
    velocity_noise_attack_s: float = 0.13
    #: Least std of the velocity measurement's noise [rad/s] before the scale (at rest the
    #: deflection does not move and the measured variance is the gyro's noise less itself).
    velocity_noise_floor: float = 1e-3
    #: Initial std of the bias (None: sigma_w over the static window's length).
    initial_bias_std: list[float] | None = None
    #: Initial std of theta (without the motor-side angle), theta_dot, theta_ddot.
    initial_std: list[float] = dc.field(default_factory=lambda: [0.05, 0.01, 0.1])

    def validate(self, prefix: str = "") -> None:
        pre = f"{prefix}." if prefix else ""
        for name in ("sigma_w", "sigma_beta", "sigma_a", "sigma_motor", "motor_offset_std",
                     "motor_offset_walk", "initial_std"):
            value = getattr(self, name)
            if len(value) == 0:
                raise ConfigError(f"{pre}{name} must not be empty")
            require_positive(f"{pre}{name}", value)
        if len(self.initial_std) != 3:
            raise ConfigError(f"{pre}initial_std must have 3 entries (theta, theta_dot, "
                              f"theta_ddot), got {self.initial_std!r}")
        for name in ("sigma_gamma", "initial_bias_std", "mount_yaw_std"):
            value = getattr(self, name)
            if value is not None:
                if len(value) == 0:
                    raise ConfigError(f"{pre}{name} must not be empty (or null for the rule)")
                require_positive(f"{pre}{name}", value)
        require_nonnegative(f"{pre}mount_angle_std", self.mount_angle_std)
        require_nonnegative(f"{pre}mount_offset_std", self.mount_offset_std)
        require_nonnegative(f"{pre}accel_model_std", self.accel_model_std)
        require_nonnegative(f"{pre}gyro_model_std", self.gyro_model_std)
        if self.accel_correlated_std is not None:
            require_nonnegative(f"{pre}accel_correlated_std", self.accel_correlated_std)
        require_positive(f"{pre}accel_resolution", self.accel_resolution)
        validate_velocity_noise(self, pre)
        if not isinstance(self.use_motor, bool):
            raise ConfigError(f"{pre}use_motor must be true or false, got {self.use_motor!r}")



def jerk_noise_from_trajectory(a_desired: np.ndarray, *, dt: float,
                               rate_hz: float | np.ndarray) -> np.ndarray:
    """sigma_gamma per joint by rule: a white jerk of density q moves the acceleration by
    q sqrt(T) (1 sigma) in T; the trajectory's peak jerk J moves it by J T. Equal over one IMU
    period T = 1 / rate_hz (the interval the accelerometer must bridge): q = J sqrt(T). The
    jerk is the difference of the desired acceleration (``a_desired`` (T, n) on a grid of
    ``dt``), its largest over the joints is used for all. ``rate_hz``: one rate, or one per
    joint (IMUs on their own clocks: joint i's accelerometer bridges IMU i's period)."""
    a = np.asarray(a_desired, dtype=float)
    n = a.shape[1]
    rate = per_joint("rate_hz", rate_hz, n)[:, 0]
    require_positive("rate_hz", rate)
    jerk = np.abs(np.diff(a, axis=0)) / dt
    peak = np.nanmax(jerk, axis=0) if jerk.shape[0] else np.zeros(n)
    # every joint gets the largest: the elastic modes move the joints the path barely
    # commands (the wrist) as fast as the commanded ones
    q = float(np.max(peak, initial=0.0)) * np.sqrt(1.0 / rate)
    return np.maximum(q, 1e-3)


def static_noise_variances(link_gyro: np.ndarray, link_accel: np.ndarray, *,
                           own_clocks: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The variance of each gyro (n,) and accelerometer axis (3n,) over IMU samples taken at
    rest (the log's static start, sensor frames): at rest the reading is constant but for
    the sensor's own noise, so this measures what the data sheet states, quantization and
    any vibration at rest included. ``own_clocks``: the IMUs are on their own clocks and a
    NaN entry is another IMU's tick
    (:func:`~drake_jointest.logs.imu_samples.imu_clock_samples`): each column's variance
    is over its own samples. DataError for fewer than 3 samples."""
    g = np.asarray(link_gyro, dtype=float)
    a = np.asarray(link_accel, dtype=float)
    count = int(np.isfinite(g).sum(axis=0).min()) if own_clocks and g.size else g.shape[0]
    if count < 3 or a.shape[0] != g.shape[0]:
        raise DataError(f"the static start holds {count} IMU samples; its noise needs >= 3")
    var = np.nanvar if own_clocks else np.var
    return var(g, axis=0, ddof=1), var(a, axis=0, ddof=1)


# ------------------------------------------------------------------------------ kernels
@kernel
def _predict(P, Pxc, x, dt, Qj, sb2, sd2):
    """x <- F x, P <- F P F^T + Q for one joint (constant acceleration + random walks), and
    the cross-covariance with the accelerometer's correlated error Pxc <- F Pxc (the error
    itself does not move between samples)."""
    x[0] += dt * x[1] + 0.5 * dt * dt * x[2]
    x[1] += dt * x[2]
    F = np.eye(NX)
    F[0, 1] = dt
    F[0, 2] = 0.5 * dt * dt
    F[1, 2] = dt
    P[:, :] = F @ P @ F.T
    Pxc[:, :] = F @ Pxc
    for r in range(3):
        for c in range(3):
            P[r, c] += Qj[r, c]
    P[3, 3] += sb2 * dt
    P[4, 4] += sd2 * dt


@kernel
def _update(P, Pxc, x, H, innov, R, nis):
    """Kalman correction with the Joseph form for a measurement free of the accelerometer's
    correlated error (Pxc <- (I - K H) Pxc); returns the NIS innov^T S^-1 innov."""
    S = H @ P @ H.T + R
    Sinv = np.linalg.inv(S)
    K = P @ H.T @ Sinv
    x += K @ innov
    IKH = np.eye(NX) - K @ H
    P[:, :] = IKH @ P @ IKH.T + K @ R @ K.T
    P[:, :] = 0.5 * (P + P.T)
    Pxc[:, :] = IKH @ Pxc
    nis[0] = innov @ Sinv @ innov


@kernel
def _update_consider(P, Pxc, Pcc, x, H, innov, R, nis):
    """Schmidt-Kalman correction of the IMU sample z = H x + c + v, c (4,: the gyro and the
    accelerometer rows) the correlated error of covariance ``Pcc`` carried by ``Pxc`` (NX, 4):
    S = H P H^T + H Pxc + Pxc^T H^T + Pcc + R, K = (P H^T + Pxc) S^-1; c is considered, not
    estimated: P <- P - K S K^T, Pxc <- Pxc - K (H Pxc + Pcc). Writes the NIS."""
    HPxc = H @ Pxc
    S = H @ P @ H.T + HPxc + HPxc.T + Pcc + R
    Sinv = np.linalg.inv(S)
    K = (P @ H.T + Pxc) @ Sinv
    x += K @ innov
    P[:, :] = P - K @ S @ K.T
    P[:, :] = 0.5 * (P + P.T)
    Pxc[:, :] = Pxc - K @ (HPxc + Pcc)
    nis[0] = innov @ Sinv @ innov


@kernel
def _tilt_transpose(ex, ey, Rt):
    """Rt <- R(eps)^T = exp(-[eps]x) for the mount tilt eps = (ex, ey, 0) (Rodrigues)."""
    a2 = ex * ex + ey * ey
    if a2 < 1e-24:
        s = 1.0
        c1 = 0.5
    else:
        a = math.sqrt(a2)
        s = math.sin(a) / a
        c1 = (1.0 - math.cos(a)) / a2
    # R^T = I - s E + c1 E^2, E = [eps]x with eps_z = 0, E^2 = eps eps^T - |eps|^2 I
    Rt[0, 0] = 1.0 + c1 * (ex * ex - a2)
    Rt[1, 1] = 1.0 + c1 * (ey * ey - a2)
    Rt[2, 2] = 1.0 - c1 * a2
    Rt[0, 1] = Rt[1, 0] = c1 * ex * ey
    Rt[0, 2] = -s * ey
    Rt[2, 0] = s * ey
    Rt[1, 2] = s * ex
    Rt[2, 1] = -s * ex


@kernel
def fusion_tick(R_JF, p_JF_J, g0, D, dt, Qj, sb2, sd2, lever_var, S_ax, cc_var, lsb, cc_up, z_k,
                Rm_k, zv_k, sv, vpar, use_motor, predict, has_imu, gyro_m, accel_m, Rg, Ra, x,
                P, Pxc, y_prev, nis_imu_m, nis_motor_k):
    """One encoder tick of the fused cascade (module docstring), in place on ``x`` (n, NX) and
    ``P`` (n, NX, NX): prediction (when ``predict``), the motor-side angles ``z_k`` (n,; NaN:
    none) with variances ``Rm_k``, the encoder velocities ``zv_k`` (n,; NaN: none) with the
    noise of the deflection rate's running variance ``sv`` (n,, updated on each IMU sample;
    ``vpar`` (n, 5): :func:`.velocity_noise.velocity_noise_weights`'s; the gate, column 4,
    is the KKF's only), and with ``has_imu`` the IMU sample
    ``gyro_m`` (n),
    ``accel_m`` (3n) in the joint frames, per-sample noise ``Rg`` (n,), ``Ra`` (n, 3, 3), and
    ``lever_var`` (n,) the variance of the lever arm's tolerance per axis [m^2], ``S_ax``
    (n, 3) each gyro's axis s in J_i (``gyro_m`` is its reading over s_z). ``cc_var`` > 0:
    the IMU sample's correlated error (Schmidt consider, :func:`_update_consider`): the
    accelerometer's, ``cc_var`` per axis, drawn anew once the predicted reading has moved
    more than ``lsb`` from ``y_prev`` (n, 3; NaN: none yet), and with ``cc_up`` the upstream
    angles' part of the upstream noise; ``Pxc`` (n, NX, 4) its cross-covariance with the
    state (zero and unused with ``cc_var`` 0).
    Writes the NIS of each update into ``nis_imu_m`` (4 dof) and ``nis_motor_k`` (NaN where
    skipped)."""
    n = x.shape[0]
    w = np.zeros(3)
    a = np.zeros(3)
    p = np.zeros(3)
    y = np.empty(3)
    Hacc = np.empty((3, 3))
    H1 = np.zeros((1, NX))
    H1[0, 0] = 1.0
    H1[0, 4] = 1.0
    Hv = np.zeros((1, NX))
    Hv[0, 1] = 1.0
    H4 = np.zeros((4, NX))
    R1 = np.empty((1, 1))
    R4 = np.empty((4, 4))
    innov1 = np.empty(1)
    innov4 = np.empty(4)
    nis = np.empty(1)
    Rt = np.empty((3, 3))
    fs = np.empty(3)
    U = np.empty((4, 4))
    C_th = np.empty((n, 3, 3))
    th = np.empty(n)
    thd = np.empty(n)
    thdd = np.empty(n)
    C_up = np.empty((n, 3, 3))
    for i in range(n):
        if predict:
            _predict(P[i], Pxc[i], x[i], dt, Qj[i], sb2[i], sd2[i])
        nis_motor_k[i] = np.nan
        if use_motor and math.isfinite(z_k[i]):
            innov1[0] = z_k[i] - x[i, 0] - x[i, 4]
            R1[0, 0] = Rm_k[i]
            _update(P[i], Pxc[i], x[i], H1, innov1, R1, nis)
            nis_motor_k[i] = nis[0]
        if use_motor and math.isfinite(zv_k[i]):
            innov1[0] = zv_k[i] - x[i, 1]
            R1[0, 0] = velocity_noise_variance(sv[i], vpar[i])
            _update(P[i], Pxc[i], x[i], Hv, innov1, R1, nis)
    if has_imu:
        w[:] = 0.0
        a[:] = 0.0
        p[:] = -g0
        for i in range(n):
            th[i] = x[i, 0]
            thd[i] = x[i, 1]
            thdd[i] = x[i, 2]
        for i in range(n):
            ok = math.isfinite(gyro_m[i])
            for r in range(3):
                ok = ok and math.isfinite(accel_m[3 * i + r])
            nis_imu_m[i] = np.nan
            if ok:
                xi = x[i]
                measurement_into(w, a, p, xi[0], xi[1], xi[2], D[i], y)       # eq. (10)
                measurement_jacobian_into(w, a, p, xi[0], xi[1], xi[2], D[i], Hacc)
                cp = math.cos(xi[5])
                sp = math.sin(xi[5])
                ys0 = cp * y[0] + sp * y[1]                  # Rz(psi)^T h
                ys1 = -sp * y[0] + cp * y[1]
                H4[:, :] = 0.0
                H4[0, 1] = 1.0                                               # eq. (7-8)
                H4[0, 3] = 1.0
                for c in range(3):                                           # eq. (16)
                    H4[1, c] = cp * Hacc[0, c] + sp * Hacc[1, c]
                    H4[2, c] = -sp * Hacc[0, c] + cp * Hacc[1, c]
                    H4[3, c] = Hacc[2, c]
                H4[1, 5] = ys1
                H4[2, 5] = -ys0
                # mount tilt eps = (x[6], x[7]) about the (psi-turned) joint frame x, y: reading
                # f - eps x f, the gyro omega_z + eps_y omega_x - eps_x omega_y
                ex = xi[6]
                ey = xi[7]
                f2 = y[2]
                ct = math.cos(xi[0])
                st = math.sin(xi[0])
                wj0 = ct * w[0] + st * w[1]
                wj1 = -st * w[0] + ct * w[1]
                # the gyro along s reads s.omega_i over s_z: theta_dot + omega_{i-1,z} + the
                # other axes' part (upstream estimates) + the mount error delta . (s x omega)
                sx = S_ax[i, 0]
                sy = S_ax[i, 1]
                sz = S_ax[i, 2]
                cross = (sx * wj0 + sy * wj1) / sz
                H4[0, 0] = (sx * wj1 - sy * wj0) / sz
                om2 = w[2] + xi[1]
                v0 = sy * om2 - sz * wj1
                v1 = sz * wj0 - sx * om2
                v2 = sx * wj1 - sy * wj0
                vx = (cp * v0 + sp * v1) / sz
                vy = (-sp * v0 + cp * v1) / sz
                H4[0, 5] = v2 / sz
                H4[0, 6] = vx
                H4[0, 7] = vy
                # the accelerometer through the exact tilt, R(eps)^T Rz(psi)^T h (Rodrigues):
                # to first order f - eps x f, but a tilt of 1.4 deg (1.4 sigma of the
                # tolerance) leaves eps^2 |g| / 2 ~ 0.003 m/s^2 out of it, a constant error of
                # a hold (0.02 deg of angle) that the white noise would average into theta
                _tilt_transpose(ex, ey, Rt)
                for r in range(3):
                    fs[r] = Rt[r, 0] * ys0 + Rt[r, 1] * ys1 + Rt[r, 2] * f2
                for c in (0, 1, 2, 5):
                    h0 = H4[1, c]
                    h1 = H4[2, c]
                    h2 = H4[3, c]
                    for r in range(3):
                        H4[1 + r, c] = Rt[r, 0] * h0 + Rt[r, 1] * h1 + Rt[r, 2] * h2
                # d(R^T f)/d eps = [R^T f]x for a turn of the sensor by d eps
                H4[1, 7] = -fs[2]
                H4[2, 6] = fs[2]
                H4[3, 6] = -fs[1]
                H4[3, 7] = fs[0]
                innov4[0] = (gyro_m[i] - w[2] - xi[1] - xi[3] - cross - ex * vx - ey * vy
                             - xi[5] * v2 / sz)
                for r in range(3):
                    innov4[1 + r] = accel_m[3 * i + r] - fs[r]
                R4[:, :] = 0.0
                R4[0, 0] = Rg[i]
                for r in range(3):
                    for c in range(3):
                        R4[1 + r, 1 + c] = Ra[i, r, c]
                add_mount_noise(w, a, p, xi, D[i], cp, sp, lever_var[i], 1, R4)
                # upstream joints' uncertainty into this joint's measurement noise
                for j in range(i):
                    C_up[j] = P[j, :3, :3]
                add_upstream_noise(R_JF, p_JF_J, g0, th, thd, thdd, C_up, i, xi, D[i], cp, sp,
                                   True, False, S_ax[i], R4)
                if use_motor and math.isfinite(zv_k[i]):
                    # the gyro's theta_dot (prediction + innovation) does not contain z_v
                    # (but for this tick's z_v correction of the bias estimate, small)
                    track_velocity_noise(sv[i:i + 1], zv_k[i] - xi[1] - innov4[0], R4[0, 0],
                                          vpar[i])
                if cc_var > 0.0:
                    # the upstream angles' part is correlated too (their errors stay put in a
                    # hold: J2's is J3's, their axes parallel): out of the white noise, into
                    # c; with what of [theta_dot, theta_ddot] goes with the angle (C u u^T /
                    # C_00, u = C[:, 0]), so that the white rest (the Schur complement) stays
                    # positive semidefinite
                    U[:, :] = 0.0
                    if cc_up:
                        for j in range(i):
                            for r in range(3):
                                for c in range(3):
                                    C_th[j, r, c] = P[j, r, 0] * P[j, c, 0] / P[j, 0, 0]
                        add_upstream_noise(R_JF, p_JF_J, g0, th, thd, thdd, C_th, i, xi, D[i],
                                           cp, sp, True, False, S_ax[i], U)
                    for r in range(4):
                        for c in range(4):
                            R4[r, c] -= U[r, c]
                    for r in range(3):
                        U[1 + r, 1 + r] += cc_var
                    # the correlated error is the one of the last samples while the predicted
                    # reading stays within one quantum of where it was drawn (``y_prev``, the
                    # anchor; a distance, not a path: the estimate's jitter does not add up)
                    # and a new one once it has moved further
                    dy2 = 0.0
                    for r in range(3):
                        dy2 += (accel_m[3 * i + r] - innov4[1 + r] - y_prev[i, r]) ** 2
                    if not (dy2 <= lsb * lsb):
                        for r in range(3):
                            y_prev[i, r] = accel_m[3 * i + r] - innov4[1 + r]
                        Pxc[i, :, :] = 0.0
                    _update_consider(P[i], Pxc[i], U, xi, H4, innov4, R4, nis)
                else:
                    _update(P[i], Pxc[i], xi, H4, innov4, R4, nis)
                nis_imu_m[i] = nis[0]
            th[i] = x[i, 0]
            thd[i] = x[i, 1]
            thdd[i] = x[i, 2]
            # the fused estimate of joint i feeds joint i+1 (cascade, eq. 4-6)
            propagate_link(R_JF[i], p_JF_J[i], w, a, p, th[i], thd[i], thdd[i], w, a, p)


@kernel
def ee_update(R_JF, p_JF_J, g0, x, P, Pxc, f_m, d_ee, R_ee, tilt_var, lever_var, nis):
    """The end-effector accelerometer's sample ``f_m`` (3,; in the last joint's frame J_n,
    bias removed) as a measurement of the last joint's stage (eq. 10 with its own lever arm
    ``d_ee``), after the IMUs: (w, a, p) of F_{n-1} from the estimates of joints 1..n-1,
    whose uncertainty enters the noise as for an IMU, and so do the mount's tolerances
    (``tilt_var`` about each axis: its angles are not states; ``lever_var``). ``R_ee`` (3, 3):
    the white noise per sample. Writes the NIS (3 dof) into ``nis[0]``; a non-finite sample
    is skipped (NaN)."""
    n = x.shape[0]
    i = n - 1
    nis[0] = np.nan
    if not (math.isfinite(f_m[0]) and math.isfinite(f_m[1]) and math.isfinite(f_m[2])):
        return
    th = np.empty(n)
    thd = np.empty(n)
    thdd = np.empty(n)
    for j in range(n):
        th[j] = x[j, 0]
        thd[j] = x[j, 1]
        thdd[j] = x[j, 2]
    w = np.zeros(3)
    a = np.zeros(3)
    p = np.zeros(3)
    up_state(R_JF, p_JF_J, g0, th, thd, thdd, i, w, a, p)
    xi = x[i]
    y = np.empty(3)
    Hacc = np.empty((3, 3))
    measurement_into(w, a, p, xi[0], xi[1], xi[2], d_ee, y)                  # eq. (10)
    measurement_jacobian_into(w, a, p, xi[0], xi[1], xi[2], d_ee, Hacc)
    H3 = np.zeros((3, NX))
    H3[:, :3] = Hacc
    innov = np.empty(3)
    for r in range(3):
        innov[r] = f_m[r] - y[r]
    R3 = R_ee.copy()
    add_tilt_noise(y, tilt_var, R3)
    add_mount_noise(w, a, p, xi, d_ee, 1.0, 0.0, lever_var, 0, R3)
    C_up = np.empty((n, 3, 3))
    for j in range(i):
        C_up[j] = P[j, :3, :3]
    add_upstream_noise(R_JF, p_JF_J, g0, th, thd, thdd, C_up, i, xi, d_ee, 1.0, 0.0, False,
                       False, _Z_AXIS, R3)
    _update(P[i], Pxc[i], x[i], H3, innov, R3, nis)


@kernel
def fusion_run(R_JF, p_JF_J, g0, D, dt, Qj, sb2, sd2, lever_var, S_ax, cc_var, lsb, cc_up,
               z_motor, Rm, z_vel, sv, vpar, use_motor, imu_tick, gyro, accel, Rg, Ra, ee_tick,
               ee, d_ee, R_ee, ee_var, x, P, Pxc, y_prev, out_x, out_var, nis_imu, nis_motor,
               nis_ee):
    """:func:`fusion_tick` over T encoder ticks: ``z_motor``, ``Rm``, ``z_vel`` (T, n);
    ``imu_tick`` (T,) the index of the IMU sample taken at that tick or -1; ``gyro`` (M, n),
    ``accel`` (M, 3n);
    ``ee_tick`` (T,) likewise for the end-effector accelerometer's samples ``ee`` (E, 3)
    (:func:`ee_update` with ``d_ee``, ``R_ee`` and ``ee_var`` = [tilt, lever] variances).
    Writes out_x (T, n, NX), out_var (T, n, NX) (diagonal of P), nis_imu (M, n), nis_motor
    (T, n), nis_ee (E,)."""
    T, n = z_motor.shape
    scratch = np.full(n, np.nan)
    for k in range(T):
        m = imu_tick[k]
        if m >= 0:
            fusion_tick(R_JF, p_JF_J, g0, D, dt, Qj, sb2, sd2, lever_var, S_ax, cc_var, lsb, cc_up,
                        z_motor[k], Rm[k], z_vel[k], sv, vpar, use_motor, k > 0, True, gyro[m],
                        accel[m], Rg, Ra, x, P, Pxc, y_prev, nis_imu[m], nis_motor[k])
        else:
            fusion_tick(R_JF, p_JF_J, g0, D, dt, Qj, sb2, sd2, lever_var, S_ax, cc_var, lsb, cc_up,
                        z_motor[k], Rm[k], z_vel[k], sv, vpar, use_motor, k > 0, False, gyro[0],
                        accel[0], Rg, Ra, x, P, Pxc, y_prev, scratch, nis_motor[k])
        e = ee_tick[k]
        if e >= 0:
            ee_update(R_JF, p_JF_J, g0, x, P, Pxc, ee[e], d_ee, R_ee, ee_var[0], ee_var[1],
                      nis_ee[e:e + 1])
        for i in range(n):
            for s in range(NX):
                out_x[k, i, s] = x[i, s]
                out_var[k, i, s] = P[i, s, s]


def jerk_process_noise(dt: float, sigma_gamma: np.ndarray) -> np.ndarray:
    """Q (n, 3, 3) of [theta, theta_dot, theta_ddot] for white jerk of density sigma_gamma
    (the Van Loan integral of the triple integrator)."""
    q = np.asarray(sigma_gamma, dtype=float) ** 2
    B = np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                  [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                  [dt ** 3 / 6, dt ** 2 / 2, dt]])
    return q[:, None, None] * B[None]


# ------------------------------------------------------------------------------ batch form
@dc.dataclass
class ImuFusionResult:
    """Per encoder tick: ``theta``, ``theta_dot``, ``theta_ddot``, ``gyro_bias``,
    ``motor_offset``, ``mount_yaw`` (T, n) and their variances ``variance`` (T, n, NX) (the
    diagonal of P, tilts included); ``nis_imu`` (M, n) per IMU sample (4 dof) and
    ``nis_motor`` (T, n) (1 dof); the jerk density used."""

    theta: np.ndarray
    theta_dot: np.ndarray
    theta_ddot: np.ndarray
    gyro_bias: np.ndarray
    motor_offset: np.ndarray
    mount_yaw: np.ndarray
    variance: np.ndarray
    nis_imu: np.ndarray
    nis_motor: np.ndarray
    sigma_gamma: np.ndarray
    #: NIS of each end-effector accelerometer sample (3 dof; None: not used).
    nis_ee: np.ndarray | None = None

    def theta_std(self) -> np.ndarray:
        return np.sqrt(self.variance[:, :, 0])


@dc.dataclass(frozen=True)
class EndEffectorAccel:
    """The end-effector accelerometer as a measurement of the last joint's stage
    (:func:`ee_update`): ``rows`` (E,) the ticks of its samples ``samples`` (E, 3, sensor
    frame S), its nominal pose in the last joint's frame (``offset`` p_JS_J, ``R_JS``), the
    per-sample white-noise ``variance`` (3,, in S) and the ``bias`` (3,, in J_n) removed
    from each sample (:func:`end_effector_accel`)."""

    rows: np.ndarray
    samples: np.ndarray
    offset: np.ndarray
    R_JS: np.ndarray
    variance: np.ndarray
    bias: np.ndarray

    def in_joint_frame(self) -> np.ndarray:
        return np.asarray(self.samples, dtype=float) @ self.R_JS.T - self.bias


def end_effector_accel(*, chain: SerialChain, body: str, X_BS: RigidTransform,
                       rows: np.ndarray, samples: np.ndarray, rate_hz: float,
                       noise_density: float, static: np.ndarray,
                       initial_theta: np.ndarray) -> EndEffectorAccel:
    """The accelerometer mounted at ``X_BS`` on ``body`` (the last joint's child; any
    orientation) as :class:`EndEffectorAccel`, by rule: its white noise per sample is the
    larger of the data sheet's (``noise_density``^2 ``rate_hz``) and the variance of the
    samples ``static`` (a boolean mask of ``rows``: taken at rest); its bias is the mean
    reading at rest less the specific force the nominal chain predicts at ``initial_theta``
    (gravity only), i.e. the sensor's offset plus what its mount error shows at the start."""
    n = chain.num_joints
    if chain.body_names and body != chain.body_names[-1]:
        raise ConfigError(f"the end-effector accelerometer must be on {chain.body_names[-1]!r} "
                          f"(the child of joint {n}) to join the cascade, got {body!r}")
    X_JS = chain.X_BJ[n - 1].inverse() @ X_BS
    R_JS = X_JS.rotation().matrix()
    d = X_JS.translation()
    f = np.asarray(samples, dtype=float)
    static = np.asarray(static, dtype=bool)
    if static.sum() < 3:
        raise DataError(f"the static start holds {int(static.sum())} end-effector "
                        f"accelerometer samples; its noise and bias need >= 3")
    var = np.maximum(noise_density ** 2 * rate_hz, np.var(f[static], axis=0, ddof=1))
    D = np.zeros((n, 3))
    D[n - 1] = d
    zero = np.zeros((1, n))
    _, h = chain.imu_signals(np.asarray(initial_theta, dtype=float)[None], zero, zero, D)
    bias = (f[static] @ R_JS.T).mean(axis=0) - h[0, 3 * (n - 1):]
    return EndEffectorAccel(rows=np.asarray(rows, dtype=np.int64), samples=f,
                            offset=np.asarray(d, dtype=float), R_JS=R_JS,
                            variance=var, bias=bias)


@dc.dataclass(frozen=True)
class _FusionData:
    """Everything :func:`fusion_tick` needs besides the state and the samples."""

    args: tuple          # (R_JF, p_JF_J, g0, D, dt, Qj, sb2, sd2, lever_var, S_ax, cc_var,
    #                      lsb, cc_up)
    Rm: np.ndarray       # (n,) motor-side variance per tick
    vpar: np.ndarray     # (n, 5) the velocity noise's tracking (velocity_noise_weights)
    Rg: np.ndarray       # (n,)
    Ra: np.ndarray       # (n, 3, 3)
    x0: np.ndarray       # (n, NX)
    P0: np.ndarray       # (n, NX, NX)
    sigma_gamma: np.ndarray
    use_motor: bool
    use_velocity: bool

    @staticmethod
    def Make(*, chain: SerialChain, mounts: JointFrameMounts, config: ImuFusionConfig,
             dt: float, imu_rate_hz: float | np.ndarray, initial_theta, initial_bias,
             static_window_s: float | np.ndarray, sigma_gamma=None, static_gyro_var=None,
             static_accel_var=None) -> "_FusionData":
        config.validate("config")
        require_positive("dt", dt)
        n = chain.num_joints
        # one rate and static window for all the IMUs, or each its own (own clocks)
        rate = per_joint("imu_rate_hz", imu_rate_hz, n)[:, 0]
        require_positive("imu_rate_hz", rate)
        window = per_joint("static_window_s", static_window_s, n)[:, 0]
        sw = per_joint("config.sigma_w", config.sigma_w, n)[:, 0]
        sb = per_joint("config.sigma_beta", config.sigma_beta, n)[:, 0]
        sa = per_joint("config.sigma_a", config.sigma_a, n, 3)
        if sigma_gamma is None:
            if config.sigma_gamma is None:
                raise ConfigError("config.sigma_gamma is null (the rule) and no sigma_gamma "
                                  "was given: pass the trajectory's "
                                  "(jerk_noise_from_trajectory)")
            sigma_gamma = per_joint("config.sigma_gamma", config.sigma_gamma, n)[:, 0]
        sg = np.broadcast_to(np.asarray(sigma_gamma, dtype=float), (n,)).copy()
        sm = per_joint("config.sigma_motor", config.sigma_motor, n)[:, 0]
        s0 = per_joint("config.motor_offset_std", config.motor_offset_std, n)[:, 0]
        sd = per_joint("config.motor_offset_walk", config.motor_offset_walk, n)[:, 0]
        # per-sample noise of the IMU: density * sqrt(rate) (sensors.noise's convention), or
        # the static start's measured variance where larger (quantization, vibration at rest)
        Rg = sw ** 2 * rate
        va = sa ** 2 * rate[:, None]
        if static_gyro_var is not None:
            Rg = np.maximum(Rg, np.broadcast_to(np.asarray(static_gyro_var, float), (n,)))
        if static_accel_var is not None:
            va = np.maximum(va, np.reshape(np.asarray(static_accel_var, float), (n, 3)))
        # the reading over s_z (gyro_in_joint_frames) has its noise over s_z
        Rg = (Rg + config.gyro_model_std ** 2) / mounts.R_JS[:, 2, 2] ** 2
        Ra = np.zeros((n, 3, 3))
        for i in range(n):
            Ra[i] = mounts.R_JS[i] @ np.diag(va[i] + config.accel_model_std ** 2) \
                @ mounts.R_JS[i].T
        yaw_std = (per_joint("config.mount_yaw_std", config.mount_yaw_std, n)[:, 0]
                   if config.mount_yaw_std is not None
                   else np.full(n, max(config.mount_angle_std, 1e-6)))
        lever_var = np.full(n, config.mount_offset_std ** 2)
        std0 = np.asarray(config.initial_std, dtype=float)
        b_std = (np.asarray(config.initial_bias_std, dtype=float) if config.initial_bias_std
                 is not None else sw / np.sqrt(np.maximum(window, dt)))
        x = np.zeros((n, NX))
        x[:, 0] = np.asarray(initial_theta, dtype=float)
        x[:, 3] = np.asarray(initial_bias, dtype=float)
        P = np.zeros((n, NX, NX))
        P[:, 0, 0] = std0[0] ** 2 if not config.use_motor else s0 ** 2 + sm ** 2
        P[:, 1, 1] = std0[1] ** 2
        P[:, 2, 2] = std0[2] ** 2
        P[:, 3, 3] = np.broadcast_to(b_std, (n,)) ** 2
        P[:, 4, 4] = s0 ** 2
        P[:, 5, 5] = yaw_std ** 2
        P[:, 6, 6] = P[:, 7, 7] = config.mount_angle_std ** 2
        if config.use_motor:
            # theta starts at the motor-side angle, so its error and delta_m's are opposite
            P[:, 0, 4] = P[:, 4, 0] = -s0 ** 2
        lsb = float(config.accel_resolution)
        cc_std = (lsb / math.sqrt(12.0) if config.accel_correlated_std is None
                  else float(config.accel_correlated_std))
        args = (chain.R_JF, chain.p_JF_J, chain.g_F0, np.ascontiguousarray(mounts.offsets),
                float(dt), jerk_process_noise(dt, sg), sb ** 2, sd ** 2, lever_var,
                mounts.gyro_axis, cc_std ** 2, lsb, bool(config.consider_upstream_angles))
        # the running variance moves by 1 / (samples in the window) per IMU sample
        vpar = velocity_noise_weights(rate_hz=np.broadcast_to(rate, (n,)),
                                      window_s=config.velocity_noise_window_s,
                                      attack_s=config.velocity_noise_attack_s,
                                      scale=config.velocity_noise_scale,
                                      floor=config.velocity_noise_floor)
        return _FusionData(args=args, Rm=sm ** 2, vpar=vpar, Rg=Rg, Ra=Ra, x0=x, P0=P,
                           sigma_gamma=sg, use_motor=bool(config.use_motor),
                           use_velocity=bool(config.use_motor and config.use_motor_velocity))


def run_imu_fusion(*, chain: SerialChain, mounts: JointFrameMounts, config: ImuFusionConfig,
                   t: np.ndarray, imu_rows: np.ndarray, imu_rate_hz: float | np.ndarray,
                   link_gyro: np.ndarray, link_accel: np.ndarray,
                   motor_angle: np.ndarray | None, initial_theta: np.ndarray,
                   initial_bias: np.ndarray, static_window_s: float | np.ndarray,
                   sigma_gamma: np.ndarray | None = None,
                   static_gyro_var: np.ndarray | None = None,
                   static_accel_var: np.ndarray | None = None,
                   ee_accel: EndEffectorAccel | None = None,
                   motor_velocity: np.ndarray | None = None) -> ImuFusionResult:
    """The fused cascade over a log's encoder grid ``t`` (T,).

    ``imu_rows`` (M,): the tick at which IMU sample m is used; ``link_gyro`` (M, n),
    ``link_accel`` (M, 3n) those samples in the sensor frames (rotated here); an IMU whose
    entries are NaN has no sample on that tick (IMUs on their own clocks: rows m are every
    tick where any IMU has one, :func:`~drake_jointest.logs.imu_samples.imu_clock_samples`)
    and its joint's IMU update is skipped there, the upstream joints' states still taken
    from that tick. ``motor_angle``
    (T, n): q_l° of eq. (3) (None with ``config.use_motor`` False).
    ``imu_rate_hz``: the IMUs' rate for their per-sample noise (density^2 rate), one or one
    per IMU (own clocks: each its own); ``static_window_s``: the static start's length, one
    or one per IMU (its samples at rest over its rate), for the initial bias std.
    ``initial_theta``, ``initial_bias`` (n,): the static start; ``sigma_gamma`` overrides the
    config (the rule's value, see :func:`jerk_noise_from_trajectory`); ``static_gyro_var``
    (n,), ``static_accel_var`` (3n,, sensor frames): the IMU samples' variance over the static
    start (:func:`static_noise_variances`), a floor on the data sheet's white noise;
    ``ee_accel``: the end-effector accelerometer as a measurement of the last joint
    (:func:`end_effector_accel`; None: not used); ``motor_velocity`` (T, n): N^-1 q_m's
    backward difference (:func:`.velocity_noise.encoder_velocity`; None, or ``config.use_motor_velocity``
    False: not used; NaN: none on that tick). The same numbers as
    :class:`ImuEncoderFusion` fed the same samples on the same ticks."""
    n = chain.num_joints
    t = np.asarray(t, dtype=float)
    T = t.shape[0]
    if T < 2:
        raise DataError(f"the log has {T} samples; the fusion needs >= 2")
    dt = float(np.median(np.diff(t)))
    data = _FusionData.Make(chain=chain, mounts=mounts, config=config, dt=dt,
                            imu_rate_hz=imu_rate_hz, initial_theta=initial_theta,
                            initial_bias=initial_bias, static_window_s=static_window_s,
                            sigma_gamma=sigma_gamma, static_gyro_var=static_gyro_var,
                            static_accel_var=static_accel_var)
    gyro = np.ascontiguousarray(mounts.gyro_in_joint_frames(link_gyro))
    accel = np.ascontiguousarray(mounts.accel_in_joint_frames(link_accel))
    M = gyro.shape[0]
    if gyro.shape != (M, n) or accel.shape != (M, 3 * n) or np.shape(imu_rows) != (M,):
        raise DataError(f"link_gyro must be (M, {n}), link_accel (M, {3 * n}) and imu_rows "
                        f"(M,), got {gyro.shape}, {accel.shape}, {np.shape(imu_rows)}")
    imu_tick = np.full(T, -1, dtype=np.int64)
    rows = np.asarray(imu_rows, dtype=np.int64)
    if rows.size and (rows.min() < 0 or rows.max() >= T or np.any(np.diff(rows) <= 0)):
        raise DataError("imu_rows must be strictly increasing ticks of the log")
    imu_tick[rows] = np.arange(M)
    if config.use_motor:
        if motor_angle is None:
            raise ConfigError("config.use_motor needs the motor-side angle (motor_angle)")
        z = np.ascontiguousarray(motor_angle, dtype=float)
        if z.shape != (T, n):
            raise DataError(f"motor_angle must be ({T}, {n}), got {z.shape}")
    else:
        z = np.full((T, n), np.nan)
    Rm = np.ascontiguousarray(np.broadcast_to(data.Rm, (T, n)))
    zv = np.full((T, n), np.nan)
    if data.use_velocity and motor_velocity is not None:
        zv = np.ascontiguousarray(motor_velocity, dtype=float)
        if zv.shape != (T, n):
            raise DataError(f"motor_velocity must be ({T}, {n}), got {zv.shape}")
    sv = np.zeros(n)
    x, P = data.x0.copy(), data.P0.copy()
    sg, Rg, Ra = data.sigma_gamma, data.Rg, data.Ra
    out_x = np.empty((T, n, NX))
    out_var = np.empty((T, n, NX))
    nis_imu = np.full((M, n), np.nan)
    nis_motor = np.empty((T, n))
    ee_tick = np.full(T, -1, dtype=np.int64)
    if ee_accel is not None:
        ee = np.ascontiguousarray(ee_accel.in_joint_frame())
        E = ee.shape[0]
        er = np.asarray(ee_accel.rows, dtype=np.int64)
        if ee.shape != (E, 3) or er.shape != (E,) or (E and (er.min() < 0 or er.max() >= T
                                                             or np.any(np.diff(er) <= 0))):
            raise DataError("ee_accel: samples must be (E, 3) on strictly increasing ticks of "
                            "the log")
        ee_tick[er] = np.arange(E)
        d_ee, R_ee, tilt_var, lever_var = _ee_arguments(ee_accel, config)
        ee_var = np.array([tilt_var, lever_var])
    else:
        ee, d_ee, R_ee, ee_var = np.zeros((1, 3)), np.zeros(3), np.eye(3), np.zeros(2)
    nis_ee = np.full(ee.shape[0], np.nan)
    Pxc = np.zeros((n, NX, 4))
    y_prev = np.full((n, 3), np.nan)
    fusion_run(*data.args, z, Rm, zv, sv, data.vpar, data.use_motor, imu_tick, gyro, accel, Rg,
               Ra, ee_tick, ee, d_ee, R_ee, ee_var, x, P, Pxc, y_prev, out_x, out_var, nis_imu,
               nis_motor, nis_ee)
    return ImuFusionResult(theta=out_x[:, :, 0].copy(), theta_dot=out_x[:, :, 1].copy(),
                           theta_ddot=out_x[:, :, 2].copy(), gyro_bias=out_x[:, :, 3].copy(),
                           motor_offset=out_x[:, :, 4].copy(),
                           mount_yaw=out_x[:, :, 5].copy(), variance=out_var,
                           nis_imu=nis_imu, nis_motor=nis_motor, sigma_gamma=sg,
                           nis_ee=nis_ee if ee_accel is not None else None)


# ------------------------------------------------------------------------------ the system
class ImuEncoderFusion(LeafSystem):
    """The fused cascade (module docstring) as a Drake system at the encoder rate.

    .. pydrake_system::

        name: ImuEncoderFusion
        input_ports:
        - motor_angle
        - motor_velocity (optional)
        - link_gyro
        - link_accel
        - ee_accel (only with ``ee_accel=``)
        output_ports:
        - theta
        - theta_dot
        - theta_ddot
        - gyro_bias
        - variance

    - ``motor_angle`` (n): q_l° of eq. (3) (e.g. the rough estimator's ``q_rough``), radians
      at the link; a non-finite entry skips that joint's update.
    - ``motor_velocity`` (n): N^-1 q_m's backward difference (rad/s at the link):
      :func:`.velocity_noise.encoder_velocity`'s row for the same tick, as the batch run takes it (a
      ``DiscreteDerivative`` of the encoders over the gear ratios is a discrete system
      itself and gives the previous tick's); unconnected or non-finite: not used.
    - ``link_gyro`` (n), ``link_accel`` (3n): the IMUs as on the sensor bus (held between
      samples). A new IMU sample is taken on the first tick strictly after j / imu_rate_hz
      (the instant sample j was taken; at the same instant the held value may be the previous
      one), the rule of :meth:`drake_jointest.logs.format.Log.sample_rows`. With
      ``imu_clocks_hz`` (n rates: IMUs on their own clocks, each from t = 0) the rule is
      applied per IMU and joint i's IMU update happens on the ticks of IMU i's samples only,
      as :func:`run_imu_fusion` fed those rows and those rates: each IMU's clock is also its
      rate in the per-sample noise (the static window and ``sigma_gamma`` are the caller's).
    - ``ee_accel`` (3): with ``ee_accel`` (an :class:`EndEffectorAccel`: its mount, noise and
      bias; its batch ``rows``/``samples`` are not used) and ``ee_rate_hz``, the end-effector
      accelerometer as on the sensor bus, its samples taken by the same rule at
      ``ee_rate_hz`` and fused after the IMUs (:func:`ee_update`), as in
      :func:`run_imu_fusion`.
    - ``theta`` .. ``gyro_bias`` (n): the a-posteriori estimate of the last tick;
      ``variance`` (8n): per joint the diagonal of P over [theta, theta_dot, theta_ddot, beta,
      delta_m, psi, eps_x, eps_y].

    A periodic discrete update every ``time_step`` (first at t = 0); outputs are state.
    """

    def __init__(self, *, chain: SerialChain, mounts: JointFrameMounts,
                 config: ImuFusionConfig, time_step: float, imu_rate_hz: float,
                 initial_theta, initial_bias, static_window_s: float,
                 sigma_gamma=None, static_gyro_var=None, static_accel_var=None,
                 ee_accel: "EndEffectorAccel | None" = None,
                 ee_rate_hz: float | None = None,
                 imu_clocks_hz: "list[float] | None" = None) -> None:
        LeafSystem.__init__(self)
        if (ee_accel is None) != (ee_rate_hz is None):
            raise ConfigError("ImuEncoderFusion: give ee_accel and ee_rate_hz together")
        if ee_rate_hz is not None:
            require_positive("ee_rate_hz", ee_rate_hz)
        n = chain.num_joints
        # the clock of each IMU: the one of them all, or each its own (also its noise's rate)
        if imu_clocks_hz is None:
            self._rates = np.full(n, float(imu_rate_hz))
        else:
            self._rates = per_joint("imu_clocks_hz", imu_clocks_hz, n)[:, 0]
            require_positive("imu_clocks_hz", self._rates)
        self._data = data = _FusionData.Make(
            chain=chain, mounts=mounts, config=config, dt=time_step, imu_rate_hz=self._rates,
            initial_theta=initial_theta, initial_bias=initial_bias,
            static_window_s=static_window_s, sigma_gamma=sigma_gamma,
            static_gyro_var=static_gyro_var, static_accel_var=static_accel_var)
        self._mounts = mounts
        self._dt = float(time_step)
        self._n = n
        # Made once: the motor angle when it is not fused, and the NIS the system discards.
        self._no_motor = np.full(n, np.nan)
        self._nis = np.empty((2, n))
        self._motor = self.DeclareVectorInputPort("motor_angle", n)
        self._velocity = self.DeclareVectorInputPort("motor_velocity", n)
        self._gyro = self.DeclareVectorInputPort("link_gyro", n)
        self._accel = self.DeclareVectorInputPort("link_accel", 3 * n)
        self._ee = None
        if ee_accel is not None:
            self._ee = self.DeclareVectorInputPort("ee_accel", 3)
            self._ee_rate = float(ee_rate_hz)
            self._ee_mount = ee_accel
            self._ee_args = _ee_arguments(ee_accel, config)
            self._nis_ee = np.empty(1)
        self._x = self.DeclareDiscreteState(data.x0.ravel())
        self._P = self.DeclareDiscreteState(data.P0.ravel())
        # the accelerometer's correlated error: cross-covariance, last predicted readings
        self._Pxc = self.DeclareDiscreteState(np.zeros(n * NX * 4))
        self._y_prev = self.DeclareDiscreteState(np.full(3 * n, np.nan))
        # the deflection rate's running variance (the velocity measurement's noise)
        self._sv = self.DeclareDiscreteState(np.zeros(n))
        # ticks done, end-effector accelerometer and each IMU's samples taken so far
        self._count = self.DeclareDiscreteState(np.zeros(2 + n))
        for name, k in (("theta", 0), ("theta_dot", 1), ("theta_ddot", 2), ("gyro_bias", 3)):
            self.DeclareVectorOutputPort(
                name, n, lambda context, out, k=k: out.SetFromVector(
                    context.get_discrete_state(self._x).get_value().reshape(n, NX)[:, k]),
                prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "variance", NX * n, lambda context, out: out.SetFromVector(np.diagonal(
                context.get_discrete_state(self._P).get_value().reshape(n, NX, NX),
                axis1=1, axis2=2).ravel()),
            prerequisites_of_calc={self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(period_sec=time_step, offset_sec=0.0,
                                                update=self._update)

    def _update(self, context, discrete_state) -> None:
        n = self._n
        count = discrete_state.get_vector(self._count).get_value()
        k, taken_ee, taken = count[0], count[1], count[2:]
        t = k * self._dt
        visible = _visible_samples(k, t, self._rates)
        new = visible > taken
        has_imu = bool(new.any())
        x = discrete_state.get_mutable_vector(self._x).get_mutable_value().reshape(n, NX)
        P = discrete_state.get_mutable_vector(self._P).get_mutable_value().reshape(n, NX, NX)
        Pxc = discrete_state.get_mutable_vector(self._Pxc).get_mutable_value().reshape(n, NX, 4)
        y_prev = discrete_state.get_mutable_vector(self._y_prev).get_mutable_value().reshape(n, 3)
        d = self._data
        z = (np.ascontiguousarray(self._motor.Eval(context), dtype=float) if d.use_motor
             else self._no_motor)
        zv = (np.ascontiguousarray(self._velocity.Eval(context), dtype=float)
              if d.use_velocity and self._velocity.HasValue(context) else self._no_motor)
        sv = discrete_state.get_mutable_vector(self._sv).get_mutable_value()
        gyro = self._mounts.gyro_in_joint_frames(self._gyro.Eval(context)[None])[0]
        accel = self._mounts.accel_in_joint_frames(self._accel.Eval(context)[None])[0]
        if has_imu and not new.all():   # IMUs on their own clocks: the others hold no sample
            gyro = np.where(new, gyro, np.nan)
            accel = np.where(np.repeat(new, 3), accel, np.nan)
        fusion_tick(*d.args, z, d.Rm, zv, sv, d.vpar, d.use_motor, k > 0, has_imu,
                    np.ascontiguousarray(gyro), np.ascontiguousarray(accel), d.Rg, d.Ra, x, P,
                    Pxc, y_prev, self._nis[0], self._nis[1])
        if self._ee is not None:
            visible_ee = float(_visible_samples(k, t, self._ee_rate))
            if visible_ee > taken_ee:
                m = self._ee_mount
                f = np.asarray(self._ee.Eval(context), dtype=float) @ m.R_JS.T - m.bias
                ee_update(*d.args[:3], x, P, Pxc, f, *self._ee_args, self._nis_ee)
                taken_ee = visible_ee
        discrete_state.get_mutable_vector(self._count).SetFromVector(
            np.concatenate([[k + 1, taken_ee], np.where(new, visible, taken)]))


def _visible_samples(k: float, t: float, rate):
    """Samples of a sensor clocked from t = 0 at ``rate`` (one, or an array of clocks)
    visible at tick ``k`` (time ``t``): sample 0 at t = 0, sample j >= 1 once t > j / rate
    (Log.sample_rows' rule)."""
    if k <= 0:
        return np.ones_like(np.asarray(rate, dtype=float))
    return 1.0 + np.maximum(0.0, np.ceil(t * np.asarray(rate, dtype=float) - 1e-9) - 1.0)


def _ee_arguments(ee: "EndEffectorAccel", config: ImuFusionConfig) -> tuple:
    """:func:`ee_update`'s constant arguments after the sample: lever arm, white noise in
    J_n, and the mount's tilt and lever variances (shared by the batch run and the system)."""
    return (np.ascontiguousarray(ee.offset, dtype=float),
            np.ascontiguousarray(ee.R_JS @ np.diag(ee.variance) @ ee.R_JS.T),
            float(config.mount_angle_std ** 2), float(config.mount_offset_std ** 2))


def AddImuEncoderFusion(builder: DiagramBuilder, *, name: str = "imu_encoder_fusion",
                        motor_angle: OutputPort | None = None,
                        motor_velocity: OutputPort | None = None,
                        link_gyro: OutputPort | None = None,
                        link_accel: OutputPort | None = None,
                        ee_accel_port: OutputPort | None = None,
                        **kwargs) -> ImuEncoderFusion:
    """Adds an :class:`ImuEncoderFusion` (``kwargs``: its constructor's) named ``name`` and
    connects the given ports (``ee_accel_port`` to its ``ee_accel`` input, which exists when
    ``kwargs`` has ``ee_accel``); ConfigError for a port of the wrong size."""
    system = builder.AddNamedSystem(name, ImuEncoderFusion(**kwargs))
    pairs = [(system.GetInputPort("motor_angle"), motor_angle),
             (system.GetInputPort("motor_velocity"), motor_velocity),
             (system.GetInputPort("link_gyro"), link_gyro),
             (system.GetInputPort("link_accel"), link_accel)]
    if ee_accel_port is not None:
        if not system.HasInputPort("ee_accel"):
            raise ConfigError(f"{name}: ee_accel_port given but the system has no ee_accel "
                              "input (pass ee_accel= and ee_rate_hz=)")
        pairs.append((system.GetInputPort("ee_accel"), ee_accel_port))
    for port, source in pairs:
        if source is None:
            continue
        if source.size() != port.size():
            raise ConfigError(f"{name}: {port.get_name()} needs {port.size()} values, the "
                              f"connected port {source.get_name()!r} has {source.size()}")
        builder.Connect(source, port)
    return system
