"""Optimization-based inverse differential kinematics: Chen & Tomizuka (2014) eq. (4)-(16).

Symbols (the PDF text lost most dots of eq. (11)-(15); restored from the surrounding prose):
the rough velocity q̂̇_l° (Euler difference of eq. 3) is the integral of the unknown rough
acceleration, and the final acceleration estimates are integrated as

    q̂̇_l,k = Σ_{i≤k} q̂̈_l,i Δt                                                   # eq. (12)

(kept as discrete state, output ``v_integral``). With Δq̂_k = (q̂̇°_l,k − q̂̇_l,k−1)/Δt, each step
solves

    min ½ ‖q̂̈_k − Δq̂_k‖²   s.t.  A_k q̂̈_k = b_k                                     # eq. (13)
    A_k = J̄(q̂_l°),   b_k = p̈_e − J̄̇ q̇ (q̂_l°, q̂̇_l°)                                 # eq. (14)
    q̂̈_k = A_kᵀ(A_k A_kᵀ)⁻¹ b_k + (I − A_kᵀ(A_k A_kᵀ)⁻¹ A_k) Δq̂_k                     # eq. (15)
    p̈_e = R_WS f_a − g_s = R_WS f_a + g_W                                         # eq. (16)

with J̄ the translational Jacobian (w.r.t. v) of the accelerometer point S, J̄̇q̇ its bias
acceleration, R_WS the sensor orientation, f_a the specific force measured in S and g_W the
plant's gravity vector (g_s = −g_W = [0, 0, 9.81]). Eq. (15) is evaluated in the equivalent form
q̂̈ = Δq̂ + Aᵀ(AAᵀ)⁻¹(b − AΔq̂) (one 3×3 solve).

Kinematics. J̄, J̄̇q̇ and R_WS are not queried from the plant at run time: the constraint is
written in the frame J of the sensor's link, where eq. (14), (16) read R_JW J̄ q̈ = R_JS f_a −
h₀ with h₀ = R_JW (J̄̇q̇ − g_W) the specific force at S for q̈ = 0. Both sides come from the
compiled forward recursion of :mod:`drake_jointest.kinematics.recursion` (eq. 4-6 of Wang et
al. with the base accelerating at −g): it is affine in q̈, so h₀ is one pass at q̈ = 0 and
column j of R_JW J̄ one pass at q̈ = e_j minus h₀ (:class:`SensorChain`). Rotating both sides
of A q̈ = b by the same R_JW leaves eq. (15), σ_min and the residual unchanged (AAᵀ becomes
R AAᵀ Rᵀ), so the result is the plant's, to round-off (tests/test_idk.py compares the two).
A step costs a few µs instead of ~50 µs of plant calls and Python glue. The plant-based
queries remain in :class:`SensorKinematics` (tests, IDK variants).

Singularities. (AAᵀ)⁻¹ is replaced by the damped inverse (AAᵀ + λ²I)⁻¹ near singular
configurations, with the rule of Nakamura & Hanafusa (1986): σ_min the smallest singular value
of A, ε = ``singular_value_threshold`` [m/rad], λ_max = ``max_damping`` [m/rad],

    λ² = 0                              if σ_min ≥ ε
    λ² = λ_max² (1 − (σ_min/ε)²)        otherwise (flag ``singular`` = 1).

The constraint is then enforced only partly in the ill-conditioned direction, where the
estimate falls back on the encoder-based Δq̂; the gain 1/σ is bounded by 1/(2λ_max), and the
residual ‖Aq̂̈ − b‖ never exceeds ‖b − AΔq̂‖. Directions in which A is rank deficient for every
configuration (a planar arm has a zero row) are structural: they are detected once at
construction from Jacobians at seeded random configurations, dropped from the solve, and do
not raise the flag. Defaults ε = λ_max = 0.05 m/rad (the FANUC arm's σ_min is 0.2-0.6 m/rad in
its working range).

Note on wrist singularities: at J5 = 0 the FANUC J4 and J6 axes align and the full 6×6
Jacobian loses rank, but the 3-row translational Jacobian of the accelerometer point keeps
rank 3 (J1-J3 still move the point in 3-D), so eq. (15) is regular there; the flag responds to
translational singularities such as the stretched arm (tests/test_idk.py shows both).

Input defences (:mod:`drake_jointest.estimators.gating`, measured choices there): a
chi-square gate on the innovation ν = b − A q̂̈_{k−1} rejects readings inconsistent with the
last estimate (10 σ spikes); a rejected reading is replaced by its prediction A q̂̈_{k−1}
(output ``gated``). The rejection counter is stage state. An axis within one LSB of
±``accel_full_scale`` is flagged (output ``saturated``) and used as a bound: the prediction
when that lies beyond the rail, else the rail reading.
"""

import dataclasses as dc
import typing

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from drake_jointest.estimators.gating import (
    ADIS16400_ACCEL_FULL_SCALE,
    ADIS16400_ACCEL_LSB,
    ConstraintGateConfig,
    at_rail,
    finite,
    gate_step,
    rail_limit,
)
from drake_jointest.estimators.prefilter import lowpass_step
from drake_jointest.estimators.rough import declare_state_output_groups
from drake_jointest.jit import kernel
from drake_jointest.kinematics.recursion import (
    centripetal_term,
    joint_acceleration,
    joint_angular_velocity,
    point_acceleration,
    rotate_into_F,
)
from drake_jointest.plant.models import DEFAULT_MODEL
from drake_jointest.plant.rigid import RigidRobot, SharedRigidRobot
from drake_jointest.validation import (
    ConfigError,
    require_finite,
    require_length,
    require_nonnegative,
    require_positive,
)


@dc.dataclass
class SensorMount:
    """Where a sensor S sits on the robot: body B and the pose X_BS (xyz [m], rpy [rad]).

    ``body`` may also name a frame of the model (e.g. "tcp"); xyz/rpy are then relative to it.
    """

    body: str = ""
    xyz: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self, prefix: str = "mount") -> None:
        for name in ("xyz", "rpy"):
            require_length(f"{prefix}.{name}", getattr(self, name), 3, per="axis")
            require_finite(f"{prefix}.{name}", getattr(self, name))
        if not self.body:
            raise ConfigError(f"{prefix}.body must name a body or frame of the model")

    def as_meta(self) -> dict:
        """The mount as a log declares it in ``meta["accel_mount"]``: ``body``, ``xyz_m``,
        ``rpy_rad``."""
        return {"body": self.body, "xyz_m": [float(x) for x in self.xyz],
                "rpy_rad": [float(x) for x in self.rpy]}

    @staticmethod
    def from_meta(record: dict, *, where: str = "meta['accel_mount']") -> "SensorMount":
        """The inverse of :meth:`as_meta`; ConfigError naming a missing or bad key."""
        try:
            mount = SensorMount(body=str(record["body"]), xyz=list(record["xyz_m"]),
                                rpy=list(record["rpy_rad"]))
        except (KeyError, TypeError) as e:
            raise ConfigError(f"{where} must have 'body', 'xyz_m' and 'rpy_rad' ({e})") from None
        mount.validate(where)
        return mount

    def differs_from(self, other: "SensorMount", *, tol: float = 1e-12) -> bool:
        return (self.body != other.body
                or not np.allclose(self.xyz, other.xyz, rtol=0.0, atol=tol)
                or not np.allclose(self.rpy, other.rpy, rtol=0.0, atol=tol))

    def X_BS(self) -> RigidTransform:
        return RigidTransform(RollPitchYaw(np.asarray(self.rpy, float)),
                              np.asarray(self.xyz, float))


@dc.dataclass
class DampingConfig:
    """Damped least squares near singular configurations (rule in drake_jointest.estimators.idk)."""

    #: ε: smallest singular value of the constraint Jacobian below which damping starts.
    singular_value_threshold: float = 0.05
    #: λ_max: the damping reached at σ_min = 0.
    max_damping: float = 0.05

    def validate(self, prefix: str = "damping") -> None:
        require_positive(f"{prefix}.singular_value_threshold", self.singular_value_threshold)
        require_positive(f"{prefix}.max_damping", self.max_damping)


@dc.dataclass
class IdkConfig:
    """Configuration of :class:`InverseDifferentialKinematics`."""

    #: The end-effector accelerometer mounting (same fields as the sensor config's ee_accel).
    #: None: the mount the source declares (a log's ``meta["accel_mount"]``, a scenario's
    #: ``sensors.ee_accel``), filled in by ``drake_jointest.station.estimation_diagram``.
    accel: typing.Optional[SensorMount] = None
    damping: DampingConfig = dc.field(default_factory=DampingConfig)
    #: Chi-square innovation gate against accelerometer outliers (threshold 0 = off).
    gate: ConstraintGateConfig = dc.field(default_factory=ConstraintGateConfig)
    #: Accelerometer full scale [m/s²]: an axis within ``accel_lsb`` of it is saturated (flag,
    #: used as a bound, gating module doc); 0 = off. Default: the ±18 g of the sensor config.
    accel_full_scale: float = ADIS16400_ACCEL_FULL_SCALE
    #: Accelerometer resolution [m/s²] (one LSB).
    accel_lsb: float = ADIS16400_ACCEL_LSB
    #: A calibration of the reading (``drake-jointest calibrate``): f = (f_raw − bias) / scale,
    #: read ``accel_delay_s`` later (offline only: a causal estimator cannot look ahead).
    #: Applied to the log before the stages (estimators/calibration/correction.py).
    accel_bias: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    accel_scale: list[float] = dc.field(default_factory=lambda: [1.0, 1.0, 1.0])
    accel_delay_s: float = 0.0

    def validate(self, prefix: str = "idk") -> None:
        if self.accel is not None:
            self.accel.validate(f"{prefix}.accel")
        self.damping.validate(f"{prefix}.damping")
        self.gate.validate(f"{prefix}.gate")
        require_nonnegative(f"{prefix}.accel_full_scale", self.accel_full_scale)
        require_nonnegative(f"{prefix}.accel_lsb", self.accel_lsb)
        require_length(f"{prefix}.accel_bias", self.accel_bias, 3, per="axis")
        require_finite(f"{prefix}.accel_bias", self.accel_bias)
        require_length(f"{prefix}.accel_scale", self.accel_scale, 3, per="axis")
        require_positive(f"{prefix}.accel_scale", self.accel_scale)
        require_finite(f"{prefix}.accel_delay_s", self.accel_delay_s)
        if self.accel_full_scale > 0.0 and self.accel_lsb >= self.accel_full_scale:
            raise ConfigError(f"{prefix}.accel_lsb ({self.accel_lsb!r}) must be below "
                              f"{prefix}.accel_full_scale ({self.accel_full_scale!r})")

    def rail_limit(self) -> float:
        """|reading| from which a sample is saturated (0 = detection off)."""
        return rail_limit(self.accel_full_scale, self.accel_lsb)


@kernel
def _sym3_min_eigenvalue(M):
    """Smallest eigenvalue of a symmetric 3×3 matrix, closed form (Smith 1961). The entries of
    B = (M − qI)/p are formed one by one (no temporary matrices: this runs every IDK tick)."""
    p1 = M[0, 1] ** 2 + M[0, 2] ** 2 + M[1, 2] ** 2
    q = (M[0, 0] + M[1, 1] + M[2, 2]) / 3.0
    p2 = (M[0, 0] - q) ** 2 + (M[1, 1] - q) ** 2 + (M[2, 2] - q) ** 2 + 2.0 * p1
    if p2 <= 1e-300:
        return q
    p = np.sqrt(p2 / 6.0)
    b00, b11, b22 = (M[0, 0] - q) / p, (M[1, 1] - q) / p, (M[2, 2] - q) / p
    b01, b02, b10 = M[0, 1] / p, M[0, 2] / p, M[1, 0] / p
    b12, b20, b21 = M[1, 2] / p, M[2, 0] / p, M[2, 1] / p
    r = (b00 * (b11 * b22 - b12 * b21)
         - b01 * (b10 * b22 - b12 * b20)
         + b02 * (b10 * b21 - b11 * b20)) / 2.0
    phi = np.arccos(min(max(r, -1.0), 1.0)) / 3.0
    return q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)


@kernel
def _damping(s_min, eps2, lam2_max):
    """λ² of the damped inverse (AAᵀ + λ²I)⁻¹ for σ_min² = ``s_min`` (module doc, Nakamura &
    Hanafusa)."""
    return 0.0 if s_min >= eps2 else lam2_max * (1.0 - max(s_min, 0.0) / eps2)


@kernel
def _cholesky3(M, lam2):
    """The Cholesky factor (l00, l10, l20, l11, l21, l22) of M + lam2 I for a symmetric
    positive definite 3×3 M."""
    l00 = np.sqrt(M[0, 0] + lam2)
    l10 = M[1, 0] / l00
    l20 = M[2, 0] / l00
    l11 = np.sqrt(M[1, 1] + lam2 - l10 * l10)
    l21 = (M[2, 1] - l20 * l10) / l11
    l22 = np.sqrt(M[2, 2] + lam2 - l20 * l20 - l21 * l21)
    return l00, l10, l20, l11, l21, l22


@kernel
def _factor_solve(L, r0, r1, r2):
    """(LLᵀ)⁻¹ r for the factor ``L`` of :func:`_cholesky3` (3 scalars in and out)."""
    l00, l10, l20, l11, l21, l22 = L
    z0 = r0 / l00
    z1 = (r1 - l10 * z0) / l11
    z2 = (r2 - l20 * z0 - l21 * z1) / l22
    y2 = z2 / l22
    y1 = (z1 - l21 * y2) / l11
    y0 = (z0 - l10 * y1 - l20 * y2) / l00
    return y0, y1, y2


@kernel
def _residual3(A, x, b):
    """b − A x for a 3-row A (3 scalars). Loops rather than BLAS: at 3 × n a BLAS call
    through numba (argument checks, an output array, reference counts) costs ~0.2 µs, ten
    times the arithmetic, and its rounding depends on the CPU kernel OpenBLAS picks."""
    r0, r1, r2 = b[0], b[1], b[2]
    for k in range(A.shape[1]):
        r0 -= A[0, k] * x[k]
        r1 -= A[1, k] * x[k]
        r2 -= A[2, k] * x[k]
    return r0, r1, r2


@kernel
def _gram_factor(A, eps2, lam2_max):
    """(σ_min², the Cholesky factor of AAᵀ + λ²I) for a 3-row A, with the damping λ² of
    :func:`_damping`: computed once per tick and shared by every solve on that constraint."""
    M = np.zeros((3, 3))
    for i in range(3):
        for j in range(i + 1):
            for k in range(A.shape[1]):
                M[i, j] += A[i, k] * A[j, k]
            M[j, i] = M[i, j]
    s_min = _sym3_min_eigenvalue(M)
    return s_min, _cholesky3(M, _damping(s_min, eps2, lam2_max))


@kernel
def _factored_lsq(A, b, prior, L):
    """min ½‖x − prior‖² s.t. A x = b (eq. 15) for the factor ``L`` of AAᵀ + λ²I
    (:func:`_gram_factor`); returns (x, ‖Ax − b‖)."""
    r0, r1, r2 = _residual3(A, prior, b)
    y0, y1, y2 = _factor_solve(L, r0, r1, r2)
    x = np.empty(prior.shape[0])
    for k in range(x.shape[0]):
        x[k] = prior[k] + (A[0, k] * y0 + A[1, k] * y1 + A[2, k] * y2)
    e0, e1, e2 = _residual3(A, x, b)
    return x, np.sqrt(e0 * e0 + e1 * e1 + e2 * e2)


@kernel
def _damped_constrained_lsq(A, b, prior, eps2, lam2_max, drop):
    """min ½‖x − prior‖² s.t. A x = b, damped (module doc); returns (x, ‖Ax − b‖, σ_min²).

    Full-rank 3-row case: closed-form smallest eigenvalue of AAᵀ and a 3×3 Cholesky solve;
    with structural directions to drop: eigen-decomposition of AAᵀ."""
    if drop == 0 and A.shape[0] == 3:
        s_min, L = _gram_factor(A, eps2, lam2_max)
        x, residual = _factored_lsq(A, b, prior, L)
        return x, residual, s_min
    r = b - A @ prior
    M = A @ A.T
    w, V = np.linalg.eigh(M)  # ascending σ_i²
    s_min = w[drop]
    lam2 = _damping(s_min, eps2, lam2_max)
    z = V.T @ r
    for i in range(w.shape[0]):
        z[i] = 0.0 if i < drop else z[i] / (w[i] + lam2)
    y = V @ z
    x = prior + A.T @ y
    e = A @ x - b
    return x, np.sqrt(e @ e), s_min


@kernel
def _link_terms(R_JF, p_JF_J, link, d_J, q, v, T):
    """The q̈-independent part of the forward recursion of
    :mod:`~drake_jointest.kinematics.recursion` (eq. 4-6) for links 0..``link`` into the rows
    of ``T`` (link + 1, 17): cos θ_i, sin θ_i, ω of F_{i−1} (3), ω_J×(ω_J×r_i) (3), columns
    8-13 left for the α, p of the q̈ = 0 pass (:func:`_accel_pass`), and r_i (3), the offset
    of F_i (of S on the sensor's link, ``d_J``), chosen once here so that the passes read it
    from ``T`` (a helper choosing between the two arrays in each pass cost 17 % of the fused
    kernel, measured: numba's reference counts of arrays passed to a callee that branches
    stay in the loop). ω and the centripetal term do not depend on q̈, so the link + 2 passes
    of eq. (14) share them. Each step is one of the recursion's building blocks, the ones its
    propagate_link and measurement_into are made of, so the values are the recursion's to the
    bit (tests/test_load_side_fused.py)."""
    w = (0.0, 0.0, 0.0)
    for i in range(link + 1):
        c = np.cos(q[i])
        s = np.sin(q[i])
        T[i, 0], T[i, 1], T[i, 2], T[i, 3], T[i, 4] = c, s, w[0], w[1], w[2]
        wJ = joint_angular_velocity(c, s, w, v[i])                                 # eq. (4)
        if i < link:
            r = (p_JF_J[i, 0], p_JF_J[i, 1], p_JF_J[i, 2])
        else:
            r = (d_J[0], d_J[1], d_J[2])
        T[i, 14], T[i, 15], T[i, 16] = r
        T[i, 5], T[i, 6], T[i, 7] = centripetal_term(wJ, r)                        # eq. (6)
        if i < link:
            w = rotate_into_F(R_JF[i], wJ)


@kernel
def _accel_pass(T, R_JF, link, v, start, j, store):
    """The q̈-dependent part of the recursion (eq. 5-6 with the centripetal terms of
    :func:`_link_terms`) from link ``start`` (its F_{start−1} state α, p in
    ``T[start, 8:14]``) with q̈ = e_j (``j`` < 0: q̈ = 0) to the specific force at S (returned,
    3 scalars); ``store`` writes each link's α, p into ``T[i + 1, 8:14]``."""
    a = (T[start, 8], T[start, 9], T[start, 10])
    p = (T[start, 11], T[start, 12], T[start, 13])
    for i in range(start, link + 1):
        thdd = 1.0 if i == j else 0.0
        aJ, pJ = joint_acceleration(T[i, 0], T[i, 1], (T[i, 2], T[i, 3], T[i, 4]), a, p, v[i],
                                    thdd)                                          # eq. (5)
        y = point_acceleration(aJ, pJ, (T[i, 14], T[i, 15], T[i, 16]),
                               (T[i, 5], T[i, 6], T[i, 7]))                        # eq. (6)
        if i == link:
            return y
        a = rotate_into_F(R_JF[i], aJ)
        p = rotate_into_F(R_JF[i], y)
        if store:
            T[i + 1, 8], T[i + 1, 9], T[i + 1, 10] = a
            T[i + 1, 11], T[i + 1, 12], T[i + 1, 13] = p
    return 0.0, 0.0, 0.0


@kernel
def _chain_constraint(R_JF, p_JF_J, g_F0, link, d_J, R_JS, q, v, f_S):
    """A and b of eq. (14), (16) expressed in the frame J of the sensor's link (module doc
    "Kinematics"): the specific force model f_S = R_SJ (h₀ + A q̈) is affine in q̈, so
    h₀ = h(q, q̇, 0) and column j of A is h(q, q̇, e_j) − h₀; b = R_JS f_S − h₀.

    The passes share what does not depend on q̈ (:func:`_link_terms`: cos, sin, ω and the
    centripetal terms), and the pass of column j starts at link j from the q̈ = 0 pass's
    state there (the links before j see q̈ = 0 in both): the recursion's values at a fraction
    of its cost (measured: 0.5 µs a tick, against 4.7 of the 9.2 µs tick before)."""
    n = q.shape[0]
    T = np.empty((link + 1, 17))
    _link_terms(R_JF, p_JF_J, link, d_J, q, v, T)
    T[0, 8], T[0, 9], T[0, 10] = 0.0, 0.0, 0.0
    for k in range(3):
        T[0, 11 + k] = -g_F0[k]  # gravity folded into the base acceleration: specific force
    h0 = np.empty(3)
    h0[0], h0[1], h0[2] = _accel_pass(T, R_JF, link, v, 0, -1, True)
    A = np.zeros((3, n))
    for j in range(link + 1):
        h = _accel_pass(T, R_JF, link, v, j, j, False)
        for k in range(3):
            A[k, j] = h[k] - h0[k]                                                 # eq. (14)
    b = np.empty(3)
    for k in range(3):                                                      # eq. (14), (16)
        b[k] = R_JS[k, 0] * f_S[0] + R_JS[k, 1] * f_S[1] + R_JS[k, 2] * f_S[2] - h0[k]
    return A, b


@kernel
def _idk_solve(A, b, v, v_int_prev, inv_dt, eps2, lam2_max, drop):
    """Eq. (12)-(15) for the constraint (A, b); returns (q̂̈, ‖Aq̂̈ − b‖, σ_min²)."""
    dq = (v - v_int_prev) * inv_dt                                             # eq. (12)-(13)
    return _damped_constrained_lsq(A, b, dq, eps2, lam2_max, drop)             # eq. (15)


@kernel
def _idk_kernel(R_JF, p_JF_J, g_F0, link, d_J, R_JS, q, v, f_S, v_int_prev, inv_dt, eps2,
                lam2_max, drop):
    """Eq. (12)-(16) at the rough estimates; returns (q̂̈, ‖Aq̂̈ − b‖, σ_min²)."""
    A, b = _chain_constraint(R_JF, p_JF_J, g_F0, link, d_J, R_JS, q, v, f_S)
    return _idk_solve(A, b, v, v_int_prev, inv_dt, eps2, lam2_max, drop)


@kernel
def _started_gated_constraint(q, v, f_S, a_out, hidden, saturated, v_int, gated_out, R_JF,
                              p_JF_J, g_F0, link, d_J, R_JS, gate_threshold, gate_inv_sigma2,
                              gate_max_rejections, rail):
    """The gated constraint of a valid sample (:func:`_gated_constraint`, ``gated_out`` 1 when
    the gate replaced the reading); the first valid sample starts eq. (12) at q̂̇_l,−1 =
    q̂̇_l° (``v_int``) and passes the gate."""
    if hidden[0] == 0.0:
        v_int[:] = v
        hidden[0] = 1.0
        hidden[1] = gate_max_rejections
    A, b, accept, nu = _gated_constraint(q, v, f_S, a_out, hidden, saturated, R_JF, p_JF_J,
                                         g_F0, link, d_J, R_JS, gate_threshold,
                                         gate_inv_sigma2, gate_max_rejections, rail)
    if not accept:
        gated_out[0] = 1.0
    return A, b, accept, nu


@kernel
def idk_stage_step(q, v, f_S, inputs_ok, a_out, residual_out, singular_out, gated_out,
                   saturated_out, v_int, hidden, valid_out, R_JF, p_JF_J, g_F0, link, d_J,
                   R_JS, dt, eps2, lam2_max, drop, gate_threshold, gate_inv_sigma2,
                   gate_max_rejections, rail):
    """One tick of the IDK stage, in place on its state slices (``a_out`` (n),
    ``residual_out``, ``singular_out``, ``gated_out``, ``saturated_out``, ``valid_out`` (1
    each), ``v_int`` (n) = q̂̇_l,k of eq. 12, ``hidden`` (2) = [started, consecutive gate
    rejections]).

    A missing sample (``inputs_ok`` False or a non-finite input) only clears ``valid_out`` and
    makes the next sample pass the gate (the held estimate is stale); the first valid sample
    starts eq. (12) at q̂̇_l,−1 = q̂̇_l° and passes the gate. A reading the gate rejects (module
    :mod:`~drake_jointest.estimators.gating`) is replaced by its prediction A q̂̈_{k−1}
    (``gated_out`` 1, ``residual_out`` = ‖ν‖, the reading's distance from it). A reading with
    an axis at or beyond ``rail`` (> 0; ``saturated_out`` 1) bypasses the gate and uses the
    pinned axes as bounds."""
    saturated = at_rail(f_S, rail)
    saturated_out[0] = 1.0 if saturated else 0.0
    gated_out[0] = 0.0
    if not (inputs_ok and finite(q) and finite(v) and finite(f_S)):
        valid_out[0] = 0.0
        hidden[1] = gate_max_rejections
        return
    A, b, accept, nu = _started_gated_constraint(
        q, v, f_S, a_out, hidden, saturated, v_int, gated_out, R_JF, p_JF_J, g_F0, link, d_J,
        R_JS, gate_threshold, gate_inv_sigma2, gate_max_rejections, rail)
    a, residual, s2 = _idk_solve(A, b, v, v_int, 1.0 / dt, eps2, lam2_max, drop)
    a_out[:] = a
    residual_out[0] = residual if accept else np.sqrt(nu @ nu)
    singular_out[0] = 1.0 if s2 < eps2 else 0.0
    for i in range(v_int.shape[0]):
        v_int[i] += a_out[i] * dt                                                  # eq. (12)
    valid_out[0] = 1.0


@kernel
def _gated_constraint(q, v, f_S, a_prev, hidden, saturated, R_JF, p_JF_J, g_F0, link, d_J,
                      R_JS, gate_threshold, gate_inv_sigma2, gate_max_rejections, rail):
    """A, b of eq. (14), (16) after the input defences (:func:`idk_stage_step`); returns
    (A, b, accepted, ν). A rejected reading's b is its prediction A q̂̈_{k−1} (``a_prev``)."""
    A, b = _chain_constraint(R_JF, p_JF_J, g_F0, link, d_J, R_JS, q, v, f_S)  # eq. (14), (16)
    nu = b.copy()  # ν = b − A q̂̈_{k−1}: innovation against the last estimate (gating doc)
    for j in range(a_prev.shape[0]):
        for k in range(3):
            nu[k] -= A[k, j] * a_prev[j]
    if saturated:  # the pinned axes are bounds: |f_i| >= the rail (gating module doc)
        accept = True
        dn = R_JS.T @ nu  # f_S − its prediction, in S
        df = np.zeros(3)
        for i in range(3):
            if abs(f_S[i]) >= rail and -dn[i] * np.sign(f_S[i]) > 0.0:
                df[i] = -dn[i]  # the prediction lies beyond the rail: use it
        b = b + R_JS @ df
    else:
        accept, _ = gate_step(nu, hidden[1:2], gate_threshold, gate_inv_sigma2,
                              gate_max_rejections)
    if not accept:  # the reading is replaced by its prediction A q̂̈_{k−1}
        b = b - nu
    return A, b, accept, nu


@kernel
def _column_leverage(A, j, L):
    """a_jᵀ(LLᵀ)⁻¹a_j = ‖L⁻¹a_j‖² for column j of A and the factor L of
    :func:`_gram_factor`."""
    l00, l10, l20, l11, l21, l22 = L
    z0 = A[0, j] / l00
    z1 = (A[1, j] - l10 * z0) / l11
    z2 = (A[2, j] - l20 * z0 - l21 * z1) / l22
    return z0 * z0 + z1 * z1 + z2 * z2


@kernel
def constraint_leverage(A, eps2, lam2_max, drop, out):
    """Per joint j the leverage L_jj = [Aᵀ(AAᵀ + λ²I)⁻¹A]_jj in ``out`` (n), with the damping
    λ² of :func:`_damped_constrained_lsq`: the part of a change of joint j's prior that the
    constraint of eq. (15) takes out again (1: the accelerometer determines q̈_j alone; 0:
    q̈_j is its prior, the null space of A). One Cholesky factor for all joints (3 rows,
    nothing dropped); with structural directions dropped, the solve per joint."""
    n = A.shape[1]
    if drop != 0 or A.shape[0] != 3:
        e = np.zeros(A.shape[0])
        zero = np.zeros(n)
        for j in range(n):
            for k in range(A.shape[0]):
                e[k] = A[k, j]
            x, _, _ = _damped_constrained_lsq(A, e, zero, eps2, lam2_max, drop)
            out[j] = x[j]
        return
    _, L = _gram_factor(A, eps2, lam2_max)
    for j in range(n):
        out[j] = _column_leverage(A, j, L)


@kernel
def _factored_correction(A, b, x, L):
    """x + Aᵀ(AAᵀ + λ²I)⁻¹(b − Ax) in place on the prior ``x`` (eq. 15), for the Cholesky
    factor ``L`` of AAᵀ + λ²I (:func:`_gram_factor`)."""
    y0, y1, y2 = _factor_solve(L, *_residual3(A, x, b))
    for j in range(A.shape[1]):
        x[j] += A[0, j] * y0 + A[1, j] * y1 + A[2, j] * y2                         # eq. (15)


@kernel
def _motor_prior_solve(A, b, v_m, v_int_m, inv_dt, L, leverage):
    """Eq. (12)-(15) for the prior from ``v_m`` and the leverage (into ``leverage``) on the
    factor ``L`` of AAᵀ + λ²I (:func:`_gram_factor`: the damping rule of
    :func:`_damped_constrained_lsq`, one factor for both; 3 rows, nothing dropped): what
    :func:`_idk_solve` and :func:`constraint_leverage` give, to round-off. Returns q̂̈ from
    v_m."""
    x = (v_m - v_int_m) * inv_dt                                               # eq. (12)-(13)
    _factored_correction(A, b, x, L)                                           # eq. (15)
    for j in range(A.shape[1]):
        leverage[j] = _column_leverage(A, j, L)
    return x


@kernel
def _smoothed_prior_solve(A, b, prior, leverage, leverage_max, sos, zi, z, y, started, L, eps2,
                          lam2_max, drop):
    """Eq. (15) once more, for the KKF input of the joints the accelerometer constrains
    (L_jj ≥ ``leverage_max``), with the eq. (13) prior of the others passed through the
    online prefilter (``sos``, ``zi``; its state ``z``, ``y``, ``started``, n channels);
    ``L`` the factor of :func:`_gram_factor` (3 rows, nothing dropped; else unused).

    Why: the prior Δq̂ of eq. (13) on a low-leverage joint is δ̂ of eq. (3) differentiated
    twice; δ̂ comes from the 2nd-order 100 Hz prefilter, so its noise is flat above the cut-off
    after the two differences, and eq. (15) hands −P_jw Δq̂_w of it to every high-leverage
    joint j through the minimum-norm correction (P = Aᵀ(AAᵀ)⁻¹A). Measured on five drawn
    robots: this was J2's KKF input noise (100-500 Hz, 4.1 against 2.9 rad/s² RMS where J5's
    torque noise is 0.036 against 0.025 N m), and the source of its velocity excess over Motor
    at rest (docs/online_filter.md). The second pass of the filter makes that noise fall off
    above the cut-off; the high-leverage joints keep their own (unfiltered) prior."""
    lowpass_prior = prior.copy()
    lowpass_step(sos, zi, z, y, started, prior)
    for j in range(prior.shape[0]):
        if leverage[j] < leverage_max:
            lowpass_prior[j] = y[j]
    if drop == 0 and A.shape[0] == 3:
        _factored_correction(A, b, lowpass_prior, L)
        return lowpass_prior
    x, _, _ = _damped_constrained_lsq(A, b, lowpass_prior, eps2, lam2_max, drop)
    return x


@kernel
def idk_motor_prior_step(q, v, v_m, f_S, inputs_ok, reading_new, leverage_max, a_out,
                         residual_out, singular_out, gated_out, saturated_out, v_int, hidden,
                         valid_out, u_out, v_int_m, leverage, smooth_prior, prior_sos, prior_zi,
                         prior_z, prior_y, prior_started, R_JF, p_JF_J, g_F0, link, d_J, R_JS, dt,
                         eps2, lam2_max, drop, gate_threshold, gate_inv_sigma2,
                         gate_max_rejections, rail):
    """:func:`idk_stage_step` with a second prior for the joints the accelerometer hardly
    constrains (docs/online_filter.md, "the wrist velocity").

    Eq. (15) is solved twice on the same gated constraint: with the prior of eq. (13) from
    q̂̇_l° (``v``, integral ``v_int``; the solution a goes to ``a_out`` as in
    :func:`idk_stage_step`, and the innovation gate keeps using it), and with the prior from
    the motor side N⁻¹q̇_m (``v_m``, its own integral ``v_int_m``), which carries no
    deflection rate and so none of the torque signal's noise that δ̂ of eq. (3)
    differentiates. ``leverage`` (n, out) is L_jj of :func:`constraint_leverage`;
    ``u_out`` (n), the KKF's input, is a_m + L_jj² (a − a_m) on a joint with L_jj <
    ``leverage_max`` and a on the others. (``a_out`` stays the constraint solution: as an
    acceleration estimate the blend omits the wrist's deflection acceleration, which the
    TCP acceleration at the stop shows: docs/online_filter.md.) Why: with L_jj ≪ 1
    joint j's q̈ is its prior (the null space of eq. 15), so a carries the δ̂ noise twice
    differentiated; the motor-side prior omits the true deflection acceleration instead, and
    the small L² share of a (measured: 0 and L both fail, any 0.01-0.03 passes on the
    FANUC wrist, where L² = 0.0007/0.017/4e-6) keeps the KKF's static-period Q from
    trusting that omission. A joint with L_jj ≥ ``leverage_max`` keeps a (``smooth_prior``
    False) or takes a third solution, a with the low-leverage joints' prior through the
    prefilter once more (``smooth_prior`` True, :func:`_smoothed_prior_solve`; ``prior_sos``,
    ``prior_zi`` the prefilter, ``prior_z``, ``prior_y``, ``prior_started`` its state for the
    n priors): its q̈ is set by the accelerometer, and the motor-side solve would pass the
    wrist's omitted deflection acceleration on to it through the coupling of eq. (15), the δ̂
    solve the wrist's twice-differentiated torque noise.

    ``reading_new`` False (the raw accelerometer sample was missing and ``f_S`` is a held
    value) makes the motor-side solution its prior, and u_out = a_m on the low-leverage
    joints: a held reading of a moving arm biases the row-space part of both solutions, and
    the wrist's KKF, which trusts this input, would integrate that bias (measured: a 200 ms
    accelerometer burst took J4's velocity error to −55 mrad/s)."""
    saturated = at_rail(f_S, rail)
    saturated_out[0] = 1.0 if saturated else 0.0
    gated_out[0] = 0.0
    if not (inputs_ok and finite(q) and finite(v) and finite(v_m) and finite(f_S)):
        valid_out[0] = 0.0
        hidden[1] = gate_max_rejections
        return
    if hidden[0] == 0.0:
        v_int_m[:] = v_m
    A, b, accept, nu = _started_gated_constraint(
        q, v, f_S, a_out, hidden, saturated, v_int, gated_out, R_JF, p_JF_J, g_F0, link, d_J,
        R_JS, gate_threshold, gate_inv_sigma2, gate_max_rejections, rail)
    inv_dt = 1.0 / dt
    if drop == 0 and A.shape[0] == 3:
        # One factor of AAᵀ + λ²I for all solves of the tick; the q̂_l°-prior solution is
        # exactly what idk_stage_step computes (_idk_solve, published unchanged).
        s2, L = _gram_factor(A, eps2, lam2_max)
        a, residual = _factored_lsq(A, b, (v - v_int) * inv_dt, L)              # eq. (13)-(15)
        a_m = _motor_prior_solve(A, b, v_m, v_int_m, inv_dt, L, leverage)
    else:
        L = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)  # unused: the general solves factor on their own
        a, residual, s2 = _idk_solve(A, b, v, v_int, inv_dt, eps2, lam2_max, drop)
        a_m, _, _ = _idk_solve(A, b, v_m, v_int_m, inv_dt, eps2, lam2_max, drop)
        constraint_leverage(A, eps2, lam2_max, drop, leverage)
    # The third solution shares a's prior and integral (a_out, v_int stay a's): its filter
    # acts outside the loop of eq. (12)-(13), which with a filtered prior and its own integral
    # is unstable (the prior (q̂̇_l° − q̂̇_l,k−1)/Δt closes the velocity loop in one step).
    a_s = (_smoothed_prior_solve(A, b, (v - v_int) * inv_dt, leverage, leverage_max,   # (13)
                                 prior_sos, prior_zi, prior_z, prior_y, prior_started, L,
                                 eps2, lam2_max, drop)
           if smooth_prior else a)
    if not reading_new:
        a_m = (v_m - v_int_m) * inv_dt                                            # eq. (13)
    for i in range(a.shape[0]):
        a_out[i] = a[i]
        v_int[i] += a[i] * dt                                                      # eq. (12)
        v_int_m[i] += a_m[i] * dt
        L = leverage[i]
        if L >= leverage_max:
            u_out[i] = a_s[i]
        elif reading_new:
            u_out[i] = a_m[i] + L * L * (a[i] - a_m[i])
        else:
            u_out[i] = a_m[i]
    residual_out[0] = residual if accept else np.sqrt(nu @ nu)
    singular_out[0] = 1.0 if s2 < eps2 else 0.0
    valid_out[0] = 1.0


@kernel
def _finite3(a, b, c):
    return finite(a) and finite(b) and finite(c)


_NONE = np.zeros(0)


def all_finite(a: np.ndarray, b: np.ndarray, c: np.ndarray = _NONE) -> bool:
    """True when every entry of the (up to three) arrays is finite."""
    return _finite3(a, b, c)


class DampedLeastSquares:
    """The (damped) closed form of eq. (15), shared by the IDK stage and its variants.

    ``solve(A, b, prior)`` returns x minimizing ½‖x − prior‖² subject to A x = b, i.e.
    x = prior + Aᵀ(AAᵀ + λ²I)⁻¹(b − A prior), together with ‖Ax − b‖, σ_min and the singular flag.
    """

    def __init__(self, *, config: DampingConfig, num_rows: int, structural_rank: int):
        self._eps2 = config.singular_value_threshold ** 2
        self._lam2 = config.max_damping ** 2
        self._drop = num_rows - structural_rank
        self.structural_rank = structural_rank
        #: (ε², λ_max², number of structural directions dropped), for the compiled kernels.
        self.parameters = (self._eps2, self._lam2, self._drop)

    def is_singular(self, sigma_min_squared: float) -> bool:
        return sigma_min_squared < self._eps2

    def solve(self, A: np.ndarray, b: np.ndarray, prior: np.ndarray
              ) -> tuple[np.ndarray, float, float, bool]:
        x, residual, s2 = _damped_constrained_lsq(A, b, prior, self._eps2, self._lam2,
                                                  self._drop)
        return x, residual, float(np.sqrt(max(s2, 0.0))), self.is_singular(s2)


def generic_rank(jacobian, num_joints: int, *, seed: int = 0, samples: int = 8,
                    rtol: float = 1e-8) -> int:
    """The generic rank of ``jacobian(q)`` over seeded random q in [−π, π]ⁿ."""
    rng = np.random.default_rng(seed)
    rank = 0
    for _ in range(samples):
        s = np.linalg.svd(jacobian(rng.uniform(-np.pi, np.pi, num_joints)), compute_uv=False)
        rank = max(rank, int(np.sum(s > rtol * max(s[0], 1e-300))))
    return rank


class SensorKinematics:
    """A rigid plant, its own context and one sensor frame S on body B: the plant queries of
    eq. (14), (16), (26), (28). Call :meth:`set_state` first; queries reuse Drake's cache."""

    def __init__(self, *, robot: RigidRobot, mount: SensorMount, prefix: str):
        plant = robot.plant
        if plant.HasBodyNamed(mount.body):
            self.body = plant.GetBodyByName(mount.body)
            X_BS = mount.X_BS()
        elif plant.HasFrameNamed(mount.body):
            frame_F = plant.GetFrameByName(mount.body)
            self.body = frame_F.body()
            X_BS = frame_F.GetFixedPoseInBodyFrame() @ mount.X_BS()
        else:
            bodies = sorted(plant.get_body(BodyIndex(i)).name() for i in range(plant.num_bodies()))
            raise ConfigError(f"{prefix}.body = {mount.body!r} is neither a body nor a frame "
                              f"of the model (bodies: {bodies})")
        self.robot = robot
        self.plant = plant
        self.num_joints = robot.num_joints
        self.context = plant.CreateDefaultContext()
        self.frame_B = self.body.body_frame()
        self.frame_W = plant.world_frame()
        self.p_BS_B = X_BS.translation().reshape(3, 1)
        self.R_BS = X_BS.rotation().matrix()
        self._R_BS_is_identity = bool(np.array_equal(self.R_BS, np.eye(3)))
        self.g_W = plant.gravity_field().gravity_vector()
        self._kV = JacobianWrtVariable.kV

    def set_state(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        if v is None:
            self.plant.SetPositions(self.context, q)
        else:
            self.plant.SetPositionsAndVelocities(self.context, np.concatenate((q, v)))

    def Jv_v_WS(self) -> np.ndarray:
        """J̄: translational velocity Jacobian of S in W, w.r.t. v (3×n)."""
        return self.plant.CalcJacobianTranslationalVelocity(
            self.context, self._kV, self.frame_B, self.p_BS_B, self.frame_W, self.frame_W)

    def Jw_v_WS(self) -> np.ndarray:
        """J_ω: angular velocity Jacobian of S (of B) in W, w.r.t. v (3×n)."""
        return self.plant.CalcJacobianAngularVelocity(
            self.context, self._kV, self.frame_B, self.frame_W, self.frame_W)

    def abias_WS_W(self) -> np.ndarray:
        """J̄̇ v: translational bias acceleration of S in W (3,)."""
        return self.plant.CalcBiasTranslationalAcceleration(
            self.context, self._kV, self.frame_B, self.p_BS_B, self.frame_W,
            self.frame_W)[:, 0]

    def R_WS(self) -> np.ndarray:
        R_WB = self.plant.EvalBodyPoseInWorld(self.context, self.body).rotation().matrix()
        return R_WB if self._R_BS_is_identity else R_WB @ self.R_BS

    def p_WS(self) -> np.ndarray:
        return self.plant.CalcPointsPositions(self.context, self.frame_B, self.p_BS_B,
                                              self.frame_W)[:, 0]

    def structural_rank(self, jacobian) -> int:
        """Generic rank of ``jacobian()`` (a bound method of this object) over random q."""
        def at(q):
            self.set_state(q)
            return jacobian()
        return generic_rank(at, self.num_joints)


class SensorChain:
    """The sensor frame S on the rigid plant's serial chain, in the frames of
    :mod:`drake_jointest.kinematics.recursion`: the constant arguments of the compiled
    kernels (:attr:`arrays`), so a step needs no plant query (module doc "Kinematics")."""

    def __init__(self, *, kinematics: SensorKinematics, prefix: str):
        chain = kinematics.robot.chain  # ConfigError unless a serial chain
        plant, body = kinematics.plant, kinematics.body
        # The chain link that carries S: S's body itself or the link it is welded to.
        welded = {b.name() for b in plant.GetBodiesWeldedTo(body)} | {body.name()}
        links = [i for i, name in enumerate(chain.body_names) if name in welded]
        if not links:
            raise ConfigError(f"{prefix}.body = {body.name()!r} is not (welded to) the child "
                              f"body of one of the chain's joints {list(chain.body_names)}")
        #: Index of the joint whose child body carries S.
        self.link = links[0]
        link_body = plant.GetBodyByName(chain.body_names[self.link])
        X_LB = plant.CalcRelativeTransform(plant.CreateDefaultContext(),
                                           link_body.body_frame(), body.body_frame())
        X_LS = X_LB @ RigidTransform(RotationMatrix(kinematics.R_BS), kinematics.p_BS_B[:, 0])
        X_JS = chain.X_BJ[self.link].inverse() @ X_LS
        #: (R_JF, p_JF_J, g_F0, link, d_J = p_JS_J, R_JS): the chain and S in J_link.
        self.arrays = (np.ascontiguousarray(chain.R_JF), np.ascontiguousarray(chain.p_JF_J),
                       np.ascontiguousarray(chain.g_F0, dtype=float), self.link,
                       np.ascontiguousarray(X_JS.translation()),
                       np.ascontiguousarray(X_JS.rotation().matrix()))

    def constraint(self, q: np.ndarray, v: np.ndarray, f_S: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) of eq. (14), (16) in the frame J_link (A q̈ = b for the true q̈)."""
        return _chain_constraint(*self.arrays, np.asarray(q, float), np.asarray(v, float),
                                 np.asarray(f_S, float))


class KinematicStage(LeafSystem):
    """Common construction of the IDK stage and its variants: the model's shared rigid plant
    with a context of its own and a sensor frame, the damped solver of eq. (15) for
    ``jacobian`` (a SensorKinematics method name), and the sample period. A base class: its
    subclasses declare their ports and list them; the one it declares is optional.

    .. pydrake_system::

        name: KinematicStage
        input_ports:
        - rough_valid (optional, declared by the subclass)
    """

    def __init__(self, *, model: str, mount: SensorMount, damping: DampingConfig,
                 time_step: float, jacobian: str, prefix: str):
        super().__init__()
        require_positive(f"{prefix}.time_step", time_step)
        self._kin = SensorKinematics(robot=SharedRigidRobot(model), mount=mount,
                                     prefix=f"{prefix}.mount")
        self._n = self._kin.num_joints
        self._dt = float(time_step)
        self._inv_dt = 1.0 / self._dt
        self._dls = DampedLeastSquares(
            config=damping, num_rows=3,
            structural_rank=self._kin.structural_rank(getattr(self._kin, jacobian)))
        self._flags = (np.zeros(1), np.ones(1))
        self._rough_valid_port = None

    def _declare_rough_valid_port(self) -> None:
        """The optional input ``rough_valid`` (1): connect the rough estimator's
        ``sample_valid``; while it reads 0 (before the rough estimator's first sample, or on a
        held sample) the stage holds. Unconnected: every sample counts."""
        self._rough_valid_port = self.DeclareVectorInputPort("rough_valid", 1)

    def _inputs_valid(self, context, *arrays: np.ndarray) -> bool:
        port = self._rough_valid_port
        if port is not None and port.HasValue(context) and port.Eval(context)[0] < 0.5:
            return False
        return all_finite(*arrays) if arrays else True

    @property
    def num_joints(self) -> int:
        return self._n

    @property
    def kinematics(self) -> SensorKinematics:
        """The stage's own rigid plant, context and sensor frame."""
        return self._kin

    @property
    def structural_rank(self) -> int:
        """Generic rank of the constraint Jacobian (directions beyond it are dropped)."""
        return self._dls.structural_rank


class InverseDifferentialKinematics(KinematicStage):
    """Load-side joint accelerations from the rough estimates and an EE accelerometer
    (eq. 12-16).

    .. pydrake_system::

        name: InverseDifferentialKinematics
        input_ports:
        - q_rough
        - v_rough
        - ee_accel
        - rough_valid (optional)
        output_ports:
        - a_estimate
        - residual
        - singular
        - v_integral
        - sample_valid
        - gated
        - saturated

    ``q_rough``, ``v_rough``: q̂_l°, q̂̇_l° (n, the model's joint order); ``ee_accel``: f_a, the
    specific force a_WS − g in the sensor frame S (3); ``rough_valid`` (optional, 1): the rough
    estimator's ``sample_valid`` (see :func:`ConnectRoughEstimates`). ``a_estimate``: q̂̈_l (n);
    ``residual``: ‖A q̂̈ − b‖ [m/s²]; ``singular``: 1.0 while σ_min(J̄) < ε (damped);
    ``v_integral``: q̂̇_l,k of eq. (12) (n); ``sample_valid``: 0.0 when a non-finite or
    not-yet-valid or saturated input was held; ``gated``: 1.0 when the innovation gate
    rejected the sample (q̂̈_l held, module doc "Input defences"); ``saturated``: 1.0 when an
    axis of ``ee_accel`` was within ``accel_lsb`` of ±``accel_full_scale`` (the sample is then
    missing). All outputs are discrete state, updated every ``time_step`` seconds (offset 0).
    The first sample starts eq. (12) at q̂̇_l,−1 = q̂̇_l°, so there is no start-up kick.
    """

    def __init__(self, *, config: IdkConfig, time_step: float, model: str = DEFAULT_MODEL):
        config.validate("idk")
        if config.accel is None:
            raise ConfigError("idk.accel is not set: give the accelerometer mount (body, xyz, "
                              "rpy), or let the log or scenario declare it")
        super().__init__(model=model, mount=config.accel, damping=config.damping,
                         time_step=time_step, jacobian="Jv_v_WS", prefix="idk")
        n = self._n
        self._q_port = self.DeclareVectorInputPort("q_rough", n)
        self._v_port = self.DeclareVectorInputPort("v_rough", n)
        self._f_port = self.DeclareVectorInputPort("ee_accel", 3)
        self._declare_rough_valid_port()
        self._chain = SensorChain(kinematics=self._kin, prefix="idk.accel")
        self._groups = list(declare_state_output_groups(
            self, [("a_estimate", n), ("residual", 1), ("singular", 1), ("v_integral", n),
                   ("sample_valid", 1), ("gated", 1), ("saturated", 1)], [2]))
        # ..., then the hidden [started, consecutive gate rejections].
        self._groups = self._groups[0] + self._groups[1]
        self._gate_parameters = config.gate.kernel_parameters()
        self._rail = config.rail_limit()
        self._kernel_args = self.kernel_arguments()
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    @property
    def chain(self) -> SensorChain:
        """The compiled kinematics of the sensor point (the fused estimator reuses it)."""
        return self._chain

    def kernel_arguments(self, *, detect_saturation: bool = True) -> "IdkKernelArguments":
        """The constant trailing arguments of :func:`idk_stage_step`; ``detect_saturation``
        False passes rail 0 (for a caller that tested the raw reading already)."""
        return IdkKernelArguments(*self._chain.arrays, self._dt, *self._dls.parameters,
                                  *self._gate_parameters,
                                  self._rail if detect_saturation else 0.0)

    def solve(self, q: np.ndarray, v: np.ndarray, f_S: np.ndarray, v_integral_prev: np.ndarray
              ) -> tuple[np.ndarray, float, bool]:
        """One step of eq. (13)-(16) at the rough estimates (q, v) with the reading f_S.

        Returns (q̂̈, ‖A q̂̈ − b‖, singular)."""
        a, residual, s2 = _idk_kernel(*self._chain.arrays, np.asarray(q, float),  # eq. (12)-(16)
                                      np.asarray(v, float), np.asarray(f_S, float),
                                      np.asarray(v_integral_prev, float), self._inv_dt,
                                      *self._dls.parameters)
        return a, residual, self._dls.is_singular(s2)

    def _update(self, context, discrete_state) -> None:
        a, res, sing, v_int, valid, gated, sat, hidden = (discrete_state.get_mutable_value(i)
                                                          for i in self._groups)
        idk_stage_step(self._q_port.Eval(context), self._v_port.Eval(context),
                       self._f_port.Eval(context), self._inputs_valid(context), a, res, sing,
                       gated, sat, v_int, hidden, valid, *self._kernel_args)


class IdkKernelArguments(typing.NamedTuple):
    """The constant trailing arguments of :func:`idk_stage_step`, in its order."""

    R_JF: np.ndarray        #: the sensor chain's compiled kinematics (SensorChain.arrays)
    p_JF_J: np.ndarray
    g_F0: np.ndarray
    link: int
    d_J: np.ndarray
    R_JS: np.ndarray
    dt: float               #: the sample period [s]
    eps2: float             #: damped least squares: ε² and λ²_max of eq. (15)
    lam2_max: float
    drop: int               #: structural directions dropped
    gate_threshold: float   #: the innovation gate (gating.ConstraintGateConfig)
    gate_inv_sigma2: float
    gate_max_rejections: float
    rail: float             #: saturation limit |f| ≥ full scale − LSB (0 = off)


def AddInverseDifferentialKinematics(builder: DiagramBuilder, *, config: IdkConfig,
                                     time_step: float, model: str = DEFAULT_MODEL,
                                     name: str = "idk") -> InverseDifferentialKinematics:
    """Adds an :class:`InverseDifferentialKinematics` of ``model`` named ``name`` and
    returns it."""
    system = builder.AddSystem(InverseDifferentialKinematics(config=config,
                                                             time_step=time_step, model=model))
    system.set_name(name)
    return system


def ConnectRoughEstimates(builder: DiagramBuilder, rough: LeafSystem, stage: LeafSystem
                          ) -> None:
    """Connects a MotorSideRoughEstimator's ``q_rough``, ``v_rough`` (where the stage has it)
    and ``sample_valid`` to an IDK stage's ``q_rough``, ``v_rough`` and ``rough_valid``."""
    for source, target in (("q_rough", "q_rough"), ("v_rough", "v_rough"),
                           ("sample_valid", "rough_valid")):
        if stage.HasInputPort(target):
            builder.Connect(rough.GetOutputPort(source), stage.GetInputPort(target))
