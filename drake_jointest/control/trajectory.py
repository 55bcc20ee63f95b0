"""The test trajectory of Chen & Tomizuka §V-B: a 10 cm x 10 cm square in the base Y-Z plane.

The tool centre point runs the square at a fixed tool orientation (tool pointing down, so the
J1 rotation that moves the TCP sideways is undone by J6 about the vertical tool axis, and J4
stays at 0 while all other joints move, as in the paper), with a peak TCP speed of 1 m/s.
Timeline (defaults): 0.5 s at rest (the KKF initialisation window of Remark 1), four sides
Z up, Y, Z down, Y back, each a minimum-jerk (quintic) profile from rest to rest with a dwell
at every corner, and a final hold that shows the residual vibration. The defaults give the
paper's 5.512 s.

Default square centre p_WC = (1.0, 0.0, 0.9) m: in front of the robot in the base X-Z plane,
the wrist centre 0.3 m above the TCP is ~1.09 m from J2, i.e. at 72 % of the 1.52 m reach of
the upper arm + forearm, so J3 is well bent (no elbow singularity), J5 is about -72 deg (away from
the J4/J6 wrist singularity at J5 = 0) and all joints are far from their limits.

The joint trajectory comes from inverse kinematics on the rigid plant at every control sample
(damped Newton, warm started), with q̇ = J⁻¹V and q̈ = J⁻¹(A − J̇q̇), all compiled on the plant's
serial chain (:class:`drake_jointest.control.ik.ToolKinematics`).
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from drake_jointest.control.ik import ToolKinematics
from drake_jointest.plant.rigid import RigidRobot
from drake_jointest.validation import (
    ConfigError,
    require_finite,
    require_length,
    require_nonnegative,
    require_positive,
)

#: The default calibration move of a 6-DOF arm (:class:`CalibrationMoveConfig`): offsets from
#: the path's last posture [deg], J1-J6. The wrist turns through ±90° (J4, J6) and ±30-40° (J5)
#: with J2, J3 ±10-15° and J1 ±20°: the tool's orientation to gravity changes by tens of degrees
#: (the mount rotation and scale against the bias), it turns at up to 5.9 rad/s and 22 rad/s²
#: (the lever arm: |ω|² and α times the arm), and the gravity torques on J2, J3 change (their
#: stiffness); the last posture is the path's own, so the move ends where it started.
CALIBRATION_POSTURES_DEG = (
    (0.0, 10.0, -10.0, 60.0, 30.0, 90.0),
    (20.0, -10.0, 10.0, -60.0, -30.0, -90.0),
    (0.0, 15.0, 15.0, 90.0, 40.0, 0.0),
    (-20.0, -15.0, -5.0, -90.0, -20.0, 90.0),
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
)


@dc.dataclass
class CalibrationMoveConfig:
    """Joint-space moves appended after the path, for calibration (``drake-jointest
    calibrate``): the square path holds the tool's orientation, so its log cannot separate
    the accelerometer's lever arm from its noise, nor tell its scale from the bias at other
    orientations (README, self-calibration). Each posture is reached by a rest-to-rest
    quintic in joint space of ``move_time`` and held ``hold_time`` (the ringing at the stop,
    the static gravity reading at a new orientation). Empty ``offsets_deg``: no move."""

    #: Postures, each an offset per joint from the path's last posture [deg] (the default
    #: move of a 6-DOF arm: :data:`CALIBRATION_POSTURES_DEG`).
    offsets_deg: list[list[float]] = dc.field(default_factory=list)
    #: Duration of each move [s].
    move_time: float = 1.0
    #: Rest at each posture [s].
    hold_time: float = 0.6

    def validate(self, prefix: str = "trajectory.calibration_move",
                 num_joints: int | None = None) -> None:
        p = f"{prefix}." if prefix else ""
        for i, offset in enumerate(self.offsets_deg):
            if num_joints is not None:
                require_length(f"{p}offsets_deg[{i}]", offset, num_joints)
            require_finite(f"{p}offsets_deg[{i}]", offset)
        require_positive(f"{p}move_time", self.move_time)
        require_nonnegative(f"{p}hold_time", self.hold_time)

    @property
    def duration(self) -> float:
        return len(self.offsets_deg) * (self.move_time + self.hold_time)

    @staticmethod
    def default() -> "CalibrationMoveConfig":
        """The default move of a 6-DOF arm."""
        return CalibrationMoveConfig(offsets_deg=[list(o) for o in CALIBRATION_POSTURES_DEG])


@dc.dataclass
class SquarePathConfig:
    """The square TCP path and its timing (SI units)."""

    #: p_WC, centre of the square in the base (world) frame [m].
    center: list[float] = dc.field(default_factory=lambda: [1.0, 0.0, 0.9])
    #: Side length [m] (paper: 10 cm).
    side: float = 0.1
    #: Peak TCP speed on every side [m/s] (paper: 1 m/s).
    max_speed: float = 1.0
    #: Rest before the motion [s] (KKF initialisation, Remark 1).
    static_time: float = 0.5
    #: Rest at each of the three intermediate corners [s].
    corner_dwell: float = 1.0
    #: Rest after the last side [s] (residual vibration); 0.5+4·0.1875+3·1.0+1.262 = 5.512 s.
    final_hold: float = 1.262
    #: Tool orientation R_WT as roll-pitch-yaw [deg]; pitch 90 points the tool (+x) down.
    tool_rpy_deg: list[float] = dc.field(default_factory=lambda: [0.0, 90.0, 0.0])
    #: The frame that follows the path.
    tool_frame: str = "tcp"
    #: IK seed (one angle per joint) selecting the arm configuration [rad].
    seed_q: list[float] = dc.field(
        default_factory=lambda: [0.0, 0.0, 0.0, 0.0, -math.pi / 2, 0.0])
    #: Joint-space moves after the path (none by default).
    calibration_move: CalibrationMoveConfig = dc.field(default_factory=CalibrationMoveConfig)

    def validate(self, prefix: str = "trajectory") -> None:
        p = f"{prefix}." if prefix else ""
        require_length(f"{p}center", self.center, 3, per="axis")
        require_finite(f"{p}center", self.center)
        require_length(f"{p}tool_rpy_deg", self.tool_rpy_deg, 3, per="angle")
        require_finite(f"{p}tool_rpy_deg", self.tool_rpy_deg)
        require_finite(f"{p}seed_q", self.seed_q)
        require_positive(f"{p}side", self.side)
        require_positive(f"{p}max_speed", self.max_speed)
        for name in ("static_time", "corner_dwell", "final_hold"):
            require_nonnegative(f"{p}{name}", getattr(self, name))
        self.calibration_move.validate(f"{p}calibration_move", len(self.seed_q))

    @property
    def side_duration(self) -> float:
        """T of one side: the quintic's peak speed is 1.875 L/T, so T = 1.875 L / v_max."""
        return MIN_JERK_PEAK_SPEED * self.side / self.max_speed

    @property
    def path_duration(self) -> float:
        """The square path's part of :attr:`duration` (without the calibration move)."""
        return (self.static_time + 4 * self.side_duration + 3 * self.corner_dwell
                + self.final_hold)

    @property
    def duration(self) -> float:
        return self.path_duration + self.calibration_move.duration


#: max ds/dτ of the minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (at τ = 1/2).
MIN_JERK_PEAK_SPEED = 1.875


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s, ds/dτ, d²s/dτ² of the rest-to-rest quintic on τ in [0, 1] (clipped outside)."""
    tau = np.clip(tau, 0.0, 1.0)
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    ds = 30.0 * tau**2 * (1.0 - tau)**2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


def square_corners(config: SquarePathConfig) -> np.ndarray:
    """The 5 corners visited (first = last), (5, 3): lower-left, Z up, +Y, Z down, −Y."""
    h = 0.5 * config.side
    yz = np.array([[-h, -h], [-h, h], [h, h], [h, -h], [-h, -h]])
    corners = np.tile(np.asarray(config.center, dtype=float), (5, 1))
    corners[:, 1:] += yz
    return corners


def square_path_cartesian(config: SquarePathConfig, time_step: float):
    """Samples the TCP path at t_k = k·h: returns t (T,), p_WT, v_WT, a_WT (T, 3 each)."""
    h = time_step
    num_samples = int(round(config.path_duration / h)) + 1
    t = np.arange(num_samples) * h
    corners = square_corners(config)
    T_side = config.side_duration
    p = np.repeat(corners[:1], num_samples, axis=0)
    v = np.zeros((num_samples, 3))
    a = np.zeros((num_samples, 3))
    for i in range(4):
        t0 = config.static_time + i * (T_side + config.corner_dwell)
        s, ds, dds = min_jerk((t - t0) / T_side)
        d = corners[i + 1] - corners[i]
        after = t >= t0
        p[after] = corners[i] + np.outer(s[after], d)
        v += np.outer(ds / T_side, d)
        a += np.outer(dds / T_side**2, d)
    return t, p, v, a


@dc.dataclass
class JointTrajectory:
    """A desired load-side joint trajectory sampled at t_k = k·time_step, with its TCP path."""

    time_step: float
    t: np.ndarray          #: (T,)
    q: np.ndarray          #: (T, n) load-side angles [rad]
    v: np.ndarray          #: (T, n) [rad/s]
    a: np.ndarray          #: (T, n) [rad/s²]
    p_WT: np.ndarray       #: (T, 3) desired TCP position [m]
    v_WT: np.ndarray       #: (T, 3) [m/s]
    a_WT: np.ndarray       #: (T, 3) [m/s²]
    X_WT: RigidTransform   #: desired TCP pose at t = 0 (the square path holds its rotation)

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def num_joints(self) -> int:
        return self.q.shape[1]


def check_joint_limits(kin: ToolKinematics, q: np.ndarray, t: np.ndarray,
                       field: str, *, v: np.ndarray | None = None) -> None:
    """ConfigError naming the joint, the value and the time if q leaves the model's
    position limits, or |v| (when given) its velocity limits."""
    checks = [("below", q < kin.lower, q, "rad", (kin.lower, kin.upper)),
              ("above", q > kin.upper, q, "rad", (kin.lower, kin.upper))]
    if v is not None:
        checks.append(("beyond", np.abs(v) > kin.speed_limit, v, "rad/s",
                       (-kin.speed_limit, kin.speed_limit)))
    for name, bad, x, unit, (lo, hi) in checks:
        rows, cols = np.nonzero(bad)
        if rows.size:
            k, j = int(rows[0]), int(cols[0])
            joint = kin.robot.joints[j]
            raise ConfigError(
                f"{field}: {joint.name()} reaches {x[k, j]:.4f} {unit} at t = {t[k]:.3f} s, "
                f"{name} its limit [{lo[j]:.4f}, {hi[j]:.4f}]")


def MakeSquarePathTrajectory(config: SquarePathConfig, *, robot: RigidRobot,
                             time_step: float, prefix: str = "trajectory") -> JointTrajectory:
    """Solves the square path into joint space at the control rate 1/time_step.

    Raises ConfigError (naming ``prefix`` fields) for an unreachable pose or joint limits.
    """
    config.validate(prefix)
    p = f"{prefix}." if prefix else ""
    require_positive("time_step", time_step)
    kin = ToolKinematics(robot, frame=config.tool_frame)
    require_length(f"{p}seed_q", config.seed_q, robot.num_joints)
    t, p_WT, v_WT, a_WT = square_path_cartesian(config, time_step)
    R_WT = RollPitchYaw(np.deg2rad(config.tool_rpy_deg)).ToRotationMatrix()
    n = robot.num_joints
    q = np.zeros((len(t), n))
    v = np.zeros_like(q)
    a = np.zeros_like(q)
    zero3 = np.zeros(3)
    moving = np.any(v_WT != 0.0, axis=1) | np.any(a_WT != 0.0, axis=1)
    # At rest on the previous sample's pose: nothing to solve (most samples: the dwells).
    held = np.zeros(len(t), dtype=bool)
    held[1:] = ~moving[1:] & np.all(p_WT[1:] == p_WT[:-1], axis=1)
    q_k = np.asarray(config.seed_q, dtype=float)
    try:
        for k, hold in enumerate(held.tolist()):
            if hold:
                q[k] = q[k - 1]
                continue
            q_guess = q_k if k == 0 else q[k - 1] + time_step * v[k - 1]
            q_k = kin.solve_pose(RigidTransform(R_WT, p_WT[k]), q_guess)
            q[k] = q_k
            if moving[k]:
                v[k], a[k] = kin.joint_rates(q_k, np.concatenate([zero3, v_WT[k]]),
                                             np.concatenate([zero3, a_WT[k]]))
    except ConfigError as e:
        raise ConfigError(f"{p}center = {list(config.center)}: {e}") from None
    check_joint_limits(kin, q, t, f"{p}center = {list(config.center)}", v=v)
    path = JointTrajectory(time_step=time_step, t=t, q=q, v=v, a=a, p_WT=p_WT, v_WT=v_WT,
                           a_WT=a_WT, X_WT=RigidTransform(R_WT, p_WT[0]))
    if not config.calibration_move.offsets_deg:
        return path
    return append_joint_moves(path, config.calibration_move, kin=kin,
                              prefix=f"{p}calibration_move")


def append_joint_moves(path: JointTrajectory, move: CalibrationMoveConfig, *,
                       kin: ToolKinematics, prefix: str = "calibration_move"
                       ) -> JointTrajectory:
    """``path`` followed by ``move``'s rest-to-rest quintics in joint space from its last
    posture (which must be at rest); the tool's path along them by forward kinematics:
    v_WT = J v, a_WT = J a + J̇ v. ConfigError (naming ``prefix``) where a move leaves the
    joint position or velocity limits."""
    h = path.time_step
    n = path.num_joints
    move.validate(prefix, n)
    if np.any(path.v[-1] != 0.0) or np.any(path.a[-1] != 0.0):
        raise ConfigError(f"{prefix}: the path before the move must end at rest")
    T_move, T_step = move.move_time, move.move_time + move.hold_time
    count = int(round(move.duration / h))
    t = path.t[-1] + h * np.arange(1, count + 1)
    tau = t - path.t[-1]                          # time into the move
    postures = path.q[-1] + np.deg2rad(np.asarray(move.offsets_deg, dtype=float))
    q = np.empty((count, n))
    v = np.empty((count, n))
    a = np.empty((count, n))
    # Move i owns the samples with tau in (i T_step, (i + 1) T_step] (the last one: the rest).
    bounds = np.searchsorted(tau, T_step * np.arange(1, len(postures)), side="right")
    starts = np.concatenate(([path.q[-1]], postures[:-1]))
    for i, rows in enumerate(np.split(np.arange(count), bounds)):
        s, ds, dds = min_jerk((tau[rows] - i * T_step) / T_move)   # held after T_move
        d = postures[i] - starts[i]
        q[rows] = starts[i] + np.outer(s, d)
        v[rows] = np.outer(ds / T_move, d)
        a[rows] = np.outer(dds / T_move**2, d)
    check_joint_limits(kin, q, t, prefix, v=v)
    p_WT, v_WT, a_WT = kin.tool_path(q, v, a)
    cat = np.concatenate
    return JointTrajectory(time_step=h, t=cat([path.t, t]), q=cat([path.q, q]),
                           v=cat([path.v, v]), a=cat([path.a, a]),
                           p_WT=cat([path.p_WT, p_WT]), v_WT=cat([path.v_WT, v_WT]),
                           a_WT=cat([path.a_WT, a_WT]), X_WT=path.X_WT)
