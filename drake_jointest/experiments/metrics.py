"""Evaluation metrics: joint-space RMS errors and TCP errors by forward kinematics.

Chen & Tomizuka (2014) compare methods in joint space and in Cartesian space, where the
load-side joint estimates go through the rigid forward kinematics and the error is "the
Euclidean distance between the estimated position/velocity/acceleration and the actual ones"
(footnote 4), reported as RMS over a window such as the robot "coming to a stop" (Table I, in
mm, mm/s, mm/s^2). :func:`evaluate_methods` produces the ``tcp_rms`` and ``joint_rms`` blocks
of ``report.json`` (docs/ARCHITECTURE contracts).
"""

from __future__ import annotations

import dataclasses as dc
from typing import Iterator

import numpy as np

from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import RigidRobot
from drake_jointest.validation import ConfigError, DataError


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Angles (or angle errors) wrapped to [-pi, pi)."""
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def rms(x: np.ndarray, axis: int | None = None) -> np.ndarray | float:
    """Root mean square of ``x`` (over all entries, or along ``axis``)."""
    value = np.sqrt(np.mean(np.square(np.asarray(x, dtype=float)), axis=axis))
    return float(value) if axis is None else value


def rms_mm(x: np.ndarray) -> float:
    """:func:`rms` of a length in metres, in millimetres."""
    return 1e3 * rms(x)


def _as_samples(name: str, array: np.ndarray, width: int | None = None,
                num_samples: int | None = None) -> np.ndarray:
    """``array`` as a float (T, width) array; DataError naming ``name`` otherwise."""
    y = np.asarray(array, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or (width is not None and y.shape[1] != width) or \
            (num_samples is not None and y.shape[0] != num_samples):
        want = f"({'T' if num_samples is None else num_samples}, " \
               f"{'n' if width is None else width})"
        raise DataError(f"{name} must have shape {want}, got {np.shape(array)}")
    return y


def window_mask(t: np.ndarray, window: tuple[float, float] | None) -> np.ndarray:
    """The samples with window[0] <= t <= window[1] (all when ``window`` is None)."""
    t = np.asarray(t, dtype=float)
    if window is None:
        return np.ones(t.shape, dtype=bool)
    t_start, t_end = window
    mask = (t >= t_start) & (t <= t_end)
    if not mask.any():
        raise DataError(f"evaluation window [{t_start}, {t_end}] s holds no samples (t spans "
                        f"[{t[0]}, {t[-1]}] s)")
    return mask


def joint_rms(estimate: np.ndarray, truth: np.ndarray,
              mask: np.ndarray | None = None) -> np.ndarray:
    """Per-joint RMS of ``estimate - truth`` over the samples in ``mask``: shape (n,)."""
    truth = _as_samples("truth", truth)
    estimate = _as_samples("estimate", estimate, truth.shape[1], truth.shape[0])
    error = estimate - truth
    if mask is not None:
        error = error[mask]
    return rms(error, axis=0)


@dc.dataclass(frozen=True)
class TcpKinematics:
    """p_WP_W, v_WP_W, a_WP_W of a point P (the TCP) over T samples, each (T, 3), SI units."""

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray | None = None

    def __iter__(self) -> Iterator[np.ndarray | None]:
        return iter((self.p, self.v, self.a))


def tcp_kinematics(rigid_robot: RigidRobot, q: np.ndarray, v: np.ndarray,
                   a: np.ndarray | None = None, frame: str = "tcp",
                   p_FoP_F: np.ndarray | None = None) -> TcpKinematics:
    """Forward kinematics of load-side joint trajectories through the rigid plant.

    For each sample: p_WP from the frame's pose, v_WP = J̄(q) q̇ and a_WP = J̄(q) q̈ + J̄̇ q̇
    (Chen & Tomizuka eq. (14), J̄ the translational Jacobian of P), by the compiled
    velocity and acceleration recursion of the plant's serial chain
    (:meth:`SerialChain.point_kinematics`; tests/test_evaluation.py checks it against Drake's
    Jacobian and bias acceleration). P is the origin of ``frame`` shifted by ``p_FoP_F``
    (default zero). Returns p, v (and a if given), each (T, 3); a is None when ``a`` is None.
    """
    plant = rigid_robot.plant
    n = plant.num_positions()
    if plant.num_velocities() != n:
        raise DataError(f"tcp_kinematics needs q̇ = v (revolute joints only); the plant has "
                        f"{n} positions and {plant.num_velocities()} velocities")
    q = _as_samples("q", q, n)
    v = _as_samples("v", v, n, q.shape[0])
    if a is not None:
        a = _as_samples("a", a, n, q.shape[0])
    _require_finite_estimate("tcp_kinematics", JointEstimate(q=q, v=v, a=a))
    if not plant.HasFrameNamed(frame):
        raise DataError(f"tcp_kinematics: the model has no frame {frame!r}")
    frame_F = plant.GetFrameByName(frame)
    p_FoP_F = np.zeros(3) if p_FoP_F is None else np.asarray(p_FoP_F, dtype=float).reshape(3)
    try:
        chain = SerialChain.FromPlant(plant)
    except ConfigError as e:
        raise DataError(f"tcp_kinematics: {e}") from None
    on_link = chain.frame_on_link(plant, frame=frame)
    if on_link is None:  # on the base: fixed in the world
        p_WP = plant.CalcRelativeTransform(plant.CreateDefaultContext(), plant.world_frame(),
                                           frame_F) @ p_FoP_F
        zero = np.zeros((q.shape[0], 3))
        return TcpKinematics(p=np.tile(p_WP, (q.shape[0], 1)), v=zero,
                             a=None if a is None else zero.copy())
    link, X_JF = on_link
    p_WP, v_WP, a_WP = chain.point_kinematics(
        q, v, np.zeros_like(q) if a is None else a, link=link, p_JP_J=X_JF @ p_FoP_F)
    return TcpKinematics(p=p_WP, v=v_WP, a=None if a is None else a_WP)


def tcp_positions(rigid: RigidRobot, q: np.ndarray) -> np.ndarray:
    """p_WT (T, 3) of the rigid model's TCP for joint angles q (T, n)."""
    return tcp_kinematics(rigid, q, np.zeros_like(q)).p


def tcp_error_norm(rigid: RigidRobot, q: np.ndarray, q_desired: np.ndarray) -> np.ndarray:
    """|FK(q_k) − FK(q_d,k)| per sample [m] (T,)."""
    return np.linalg.norm(tcp_positions(rigid, q) - tcp_positions(rigid, q_desired), axis=1)


def commanded_motion(log: Log, *, threshold: float = 1e-6) -> np.ndarray:
    """Per sample: is the robot commanded to move (|q̇_d| > threshold)? Without ``v_desired``
    the true load-side speed decides, with a threshold 100x larger."""
    if "v_desired" in log.channels:
        speed = np.linalg.norm(log.channels["v_desired"], axis=1)
    else:
        speed = np.linalg.norm(log.channel("v_load"), axis=1)
        threshold *= 100.0
    moving = speed > threshold
    if not moving.any():
        raise DataError("the log has no commanded motion: no 'coming to a stop' to measure")
    return moving


def stop_time(log: Log, *, threshold: float = 1e-6) -> float:
    """The time of the last sample with commanded motion."""
    moving = commanded_motion(log, threshold=threshold)
    return float(log.t[int(np.flatnonzero(moving)[-1])])


def stop_window(log: Log, *, threshold: float = 1e-6) -> tuple[float, float]:
    """The "coming to a stop" window of Table I: from the start of the last commanded motion
    to the end of the log (the deceleration and the residual vibration)."""
    moving = commanded_motion(log, threshold=threshold)
    last = int(np.flatnonzero(moving)[-1])
    still_before = np.flatnonzero(~moving[:last])
    start = int(still_before[-1]) + 1 if still_before.size else 0
    return float(log.t[start]), float(log.t[-1])


def tcp_truth_from_log(log: Log) -> TcpKinematics:
    """The logged TCP ground truth (translation columns of ``tcp_pose``, ``tcp_velocity``,
    ``tcp_acceleration``; the last is optional)."""
    p = _as_samples("tcp_pose", log.channel("tcp_pose"))[:, :3]
    v = _as_samples("tcp_velocity", log.channel("tcp_velocity"))[:, :3]
    a = log.channels.get("tcp_acceleration")
    return TcpKinematics(p=p, v=v, a=None if a is None else _as_samples("tcp_acceleration",
                                                                         a)[:, :3])


def euclidean_errors(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-sample Euclidean distance |estimate_k - truth_k| (paper 1, footnote 4): (T,)."""
    truth = _as_samples("truth", truth, 3)
    estimate = _as_samples("estimate", estimate, 3, truth.shape[0])
    return np.linalg.norm(estimate - truth, axis=1)


@dc.dataclass(frozen=True)
class TcpErrors:
    """RMS of the Euclidean TCP errors (Table I units); None where a signal is missing."""

    pos_mm: float
    vel_mm_s: float
    acc_mm_s2: float | None

    def as_dict(self) -> dict[str, float | None]:
        return dc.asdict(self)


def tcp_errors(estimate: TcpKinematics, truth: TcpKinematics,
               mask: np.ndarray | None = None) -> TcpErrors:
    """RMS over ``mask`` of the Euclidean position/velocity/acceleration errors, in mm,
    mm/s, mm/s^2 (Chen & Tomizuka Table I, footnote 4)."""
    def error_mm(e, tr):
        d = euclidean_errors(e, tr)
        return rms_mm(d if mask is None else d[mask])

    acc = None
    if estimate.a is not None and truth.a is not None:
        acc = error_mm(estimate.a, truth.a)
    return TcpErrors(pos_mm=error_mm(estimate.p, truth.p),
                     vel_mm_s=error_mm(estimate.v, truth.v), acc_mm_s2=acc)


@dc.dataclass
class JointEstimate:
    """Load-side joint estimates (or ground truth) of one method, each (T, n)."""

    q: np.ndarray
    v: np.ndarray
    a: np.ndarray | None = None


@dc.dataclass
class MethodEstimates:
    """Joint estimates per method name ("Motor", "InvKine", "KKF-Online", ...), on common
    sample times ``t`` (T,)."""

    t: np.ndarray
    methods: dict[str, JointEstimate] = dc.field(default_factory=dict)

    def add(self, name: str, *, q: np.ndarray, v: np.ndarray,
            a: np.ndarray | None = None) -> JointEstimate:
        """Adds (or replaces) method ``name``; shapes must be (T, n) with a common n."""
        num_samples = np.shape(self.t)[0]
        n = next(iter(self.methods.values())).q.shape[1] if self.methods else None
        q = _as_samples(f"{name}.q", q, n, num_samples)
        estimate = JointEstimate(
            q=q, v=_as_samples(f"{name}.v", v, q.shape[1], num_samples),
            a=None if a is None else _as_samples(f"{name}.a", a, q.shape[1], num_samples))
        self.methods[name] = estimate
        return estimate

    def __getitem__(self, name: str) -> JointEstimate:
        try:
            return self.methods[name]
        except KeyError:
            raise DataError(f"no estimates for method {name!r}; methods: "
                            f"{list(self.methods)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.methods

    def __iter__(self) -> Iterator[str]:
        return iter(self.methods)

    @property
    def names(self) -> list[str]:
        return list(self.methods)


def _require_finite_estimate(name: str, estimate: JointEstimate) -> None:
    """DataError naming the method, the array and the first non-finite sample: Drake's
    kinematics asserts on a NaN position (a traceback, not a refusal)."""
    for field in ("q", "v", "a"):
        array = getattr(estimate, field)
        bad = np.argwhere(~np.isfinite(array)) if array is not None else ()
        if len(bad):
            k, j = (int(i) for i in bad[0])
            raise DataError(f"estimates of {name!r}: {field}[{k}, {j}] = "
                            f"{float(array[k, j])!r} is not finite ({len(bad)} such entries); "
                            "they cannot be evaluated")


def evaluate_methods(estimates: MethodEstimates, truth: JointEstimate, *,
                     rigid_robot: RigidRobot, frame: str = "tcp",
                     window: tuple[float, float] | None = None,
                     tcp_truth: TcpKinematics | None = None) -> dict:
    """The ``tcp_rms`` and ``joint_rms`` blocks of report.json, per method, over ``window``.

    TCP truth defaults to the forward kinematics of the joint truth (exact for a simulated
    elastic-joint robot, whose links are the rigid model's); pass ``tcp_truth`` to compare
    against measured or logged TCP signals instead.
    """
    num_samples = np.shape(estimates.t)[0]
    mask = window_mask(estimates.t, window)
    if tcp_truth is None:
        tcp_truth = tcp_kinematics(rigid_robot, truth.q, truth.v, truth.a, frame)
    report: dict = {"tcp_rms": {}, "joint_rms": {}}
    for name in estimates:
        estimate = estimates[name]
        _require_finite_estimate(name, estimate)
        joint = {"pos_rad": joint_rms(estimate.q, _as_samples("truth.q", truth.q, None,
                                                               num_samples), mask),
                 "vel_rad_s": joint_rms(estimate.v, truth.v, mask),
                 "acc_rad_s2": None}
        if estimate.a is not None and truth.a is not None:
            joint["acc_rad_s2"] = joint_rms(estimate.a, truth.a, mask)
        report["joint_rms"][name] = {k: None if x is None else [float(e) for e in x]
                                     for k, x in joint.items()}
        tcp = tcp_kinematics(rigid_robot, estimate.q, estimate.v, estimate.a, frame)
        report["tcp_rms"][name] = tcp_errors(tcp, tcp_truth, mask).as_dict()
    return report
