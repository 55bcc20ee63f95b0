"""Kinematic Kalman filter, RTS smoother and EM over logged arrays (Chen & Tomizuka 2014, §III).

Per joint the model is eq. (17)-(18)::

    x_{k+1} = A x_k + B u_k + w_k,   y_k = C x_k + v_k,   x = [q_l, q̇_l],
    A = [[1, Δt], [0, 1]],  B = [Δt²/2, Δt],  C = [1, 0],  w ~ N(0, Q),  v ~ N(0, R),

with u_k = q̂̈_l (inverse differential kinematics) and y_k = q̂_l° (rough estimate). The
problem decouples into n independent 2-state filters; every kernel here runs all joints at once
in one compiled (numba) loop. The scalar step helpers (`predict_step`, `update_step`, `cross_covariance`,
`adapt_step`) are shared with the online :class:`~drake_jointest.estimators.kkf.
KinematicKalmanFilterBank`, so the online and offline paths cannot drift apart.

Conventions
-----------
* Arrays given by callers: ``y``, ``u`` of shape (T, n); sample k of ``u`` drives the transition
  k → k+1 (eq. 18a), so ``u[T-1]`` is unused.
* Returned states ``(T, n, 2)``, covariances ``(T, n, 2, 2)``. Internally the kernels work on
  joint-major component arrays: states (n, T, 2), symmetric covariances (n, T, 3) holding
  [P11, P12, P22], cross covariances (n, T, 4) holding [C11, C12, C21, C22].
* ``x1, P1`` are the prior of the first sample *before* y_1 is seen (eq. 18: x_1 ~ N(x̂_1, P_1)).
* A masked or non-finite y_k makes step k a prediction only. A non-finite u_k is replaced by 0
  and the prediction covariance of step k+1 is inflated by B Bᵀ σ_u²
  (``input_missing_variance``); EM leaves that transition out of the Q sum (eq. 23b).
* Adaptive mode (24)-(25): R adapts on every step with a used y_k and a finite u_{k-1}; Q
  only when step k-1 was such a step too (:func:`adapt_q_allowed` derives why: (24a) right
  after a prediction-only step has an excess proportional to Q, which made Q grow without
  bound under missing measurements).
"""

import dataclasses as dc
import math

import numpy as np

from drake_jointest.estimators.velocity_noise import (
    kkf_velocity_step,
    velocity_noise_weights,
)
from drake_jointest.jit import kernel
from drake_jointest.validation import (
    ConfigError,
    DataError,
    require_nonnegative,
    require_positive,
)

#: Default eigenvalue floor for Q, R, P (rad², (rad/s)²): far below any physical noise level
#: of a joint-angle estimate, large enough to keep a 2×2 Cholesky / inverse finite.
DEFAULT_COVARIANCE_FLOOR = 1e-18
#: Default σ_u² [(rad/s²)²] added along B when the acceleration input is non-finite.
DEFAULT_INPUT_MISSING_VARIANCE = 1e2

_LOG_2PI = math.log(2.0 * math.pi)


# ----------------------------------------------------------------------------------------------
# Scalar helpers shared by the batch kernels and the online bank (one joint, one step).
# ----------------------------------------------------------------------------------------------
@kernel
def predict_step(xq, xv, p11, p12, p22, u, u_ok, dt, q11, q12, q22, u_var):
    """eq. (19a,b): x_{k|k-1} = A x_{k-1|k-1} + B u_{k-1}, P_{k|k-1} = A P Aᵀ + Q."""
    b1 = 0.5 * dt * dt
    if not u_ok:
        u = 0.0
    nq = xq + dt * xv + b1 * u                                          # eq. (19a)
    nv = xv + dt * u
    n11 = p11 + 2.0 * dt * p12 + dt * dt * p22 + q11                     # eq. (19b)
    n12 = p12 + dt * p22 + q12
    n22 = p22 + q22
    if not u_ok:  # unknown acceleration: inflate along B (documented in the module docstring)
        n11 += b1 * b1 * u_var
        n12 += b1 * dt * u_var
        n22 += dt * dt * u_var
    return nq, nv, n11, n12, n22


@kernel
def update_step(xq, xv, p11, p12, p22, y, y_ok, r, gate):
    """eq. (19c-e) with the covariance in Joseph form (PSD for any gain).

    Returns (xq, xv, f11, f12, f22, e, s, used, k1, k2); ``used`` is False for a missing
    measurement or one rejected by the chi-square gate (e²/s > gate, gate > 0).
    """
    e = y - xq if y_ok else 0.0
    s = p11 + r
    used = y_ok
    if used and gate > 0.0 and e * e / s > gate:
        used = False
    if not used:
        return xq, xv, p11, p12, p22, e, s, False, 0.0, 0.0
    k1 = p11 / s                                                       # eq. (19c)
    k2 = p12 / s
    # Joseph form (I-KC) P (I-KC)ᵀ + K R Kᵀ of eq. (19e), I-KC = [[1-k1, 0], [-k2, 1]].
    a = 1.0 - k1
    f11 = a * a * p11 + k1 * k1 * r
    f12 = a * (p12 - k2 * p11) + k1 * k2 * r
    f22 = p22 - 2.0 * k2 * p12 + k2 * k2 * (p11 + r)
    return xq + k1 * e, xv + k2 * e, f11, f12, f22, e, s, True, k1, k2  # eq. (19d)


@kernel
def cross_covariance(a11, a12, a22, k1, k2, dt):
    """eq. (19f): P_{(k,k-1)|k} = (I - K_k C) A P_{k-1|k-1}; returns (c11, c12, c21, c22)."""
    m11 = a11 + dt * a12
    m12 = a12 + dt * a22
    return (1.0 - k1) * m11, (1.0 - k1) * m12, a12 - k2 * m11, a22 - k2 * m12


@kernel
def floor_spd(a, b, c, floor):
    """Symmetric 2×2 [[a, b], [b, c]] with eigenvalues floored at ``floor``."""
    m = 0.5 * (a + c)
    d = math.sqrt(0.25 * (a - c) * (a - c) + b * b)
    lo = m - d
    if lo >= floor:
        return a, b, c
    hi = m + d
    if d == 0.0:
        v = max(m, floor)
        return v, 0.0, v
    # Unit eigenvector of the larger eigenvalue; pick the better-conditioned formula.
    if a >= c:
        v1, v2 = hi - c, b
    else:
        v1, v2 = b, hi - a
    nv = math.sqrt(v1 * v1 + v2 * v2)
    v1 /= nv
    v2 /= nv
    hi = max(hi, floor)
    return floor + (hi - floor) * v1 * v1, (hi - floor) * v1 * v2, floor + (hi - floor) * v2 * v2


@kernel
def adapt_step(q, r, xq, xv, f11, f12, f22, pq, pv, a11, a12, a22, c11, c12, c21, c22,
           u, y, dt, inv_nq, inv_nr, floor, r_min):
    """eq. (24a,b) + (25a,b) for one joint; q = (Q11, Q12, Q22) in/out array view, returns R
    (never below ``r_min``: :attr:`~drake_jointest.estimators.kkf.KkfConfig.r_floor`).

    x_{k|k} = (xq, xv), P_{k|k} = f, x_{k-1|k-1} = (pq, pv), P_{k-1|k-1} = a,
    P_{(k,k-1)|k} = c. ``inv_nq`` = 0 leaves Q as is, ``inv_nr`` = 0 leaves R (callers pass
    inv_nq = 0 unless step k-1 was a clean update too: see :func:`adapt_q_allowed`).
    """
    if inv_nq > 0.0:
        b1 = 0.5 * dt * dt
        r0 = xq - (pq + dt * pv + b1 * u)           # x_{k|k} - A x_{k-1|k-1} - B u_{k-1}
        r1 = xv - (pv + dt * u)
        # A P_{k-1|k-1} Aᵀ
        m11 = a11 + 2.0 * dt * a12 + dt * dt * a22
        m12 = a12 + dt * a22
        m22 = a22
        # A cᵀ + c Aᵀ (symmetric); (A cᵀ) = [[c11 + dt c12, c21 + dt c22], [c12, c22]].
        s11 = 2.0 * (c11 + dt * c12)
        s12 = c21 + dt * c22 + c12
        s22 = 2.0 * c22
        o11 = r0 * r0 + f11 - s11 + m11                                # eq. (24a)
        o12 = r0 * r1 + f12 - s12 + m12
        o22 = r1 * r1 + f22 - s22 + m22
        n11 = (1.0 - inv_nq) * q[0] + inv_nq * o11                    # eq. (25a)
        n12 = (1.0 - inv_nq) * q[1] + inv_nq * o12
        n22 = (1.0 - inv_nq) * q[2] + inv_nq * o22
        q[0], q[1], q[2] = floor_spd(n11, n12, n22, floor)
    if inv_nr > 0.0:
        e = y - xq
        r = max((1.0 - inv_nr) * r + inv_nr * (e * e + f11), floor, r_min)   # (24b), (25b)
    return r


@kernel
def adapt_q_allowed(prev_clean, inv_nq):
    """The Q window of step k: ``inv_nq`` if step k-1 was a clean update, else 0 (no Q step).

    "Clean" = y_{k-1} was used and u_{k-2} was finite, i.e. P_{k-1|k-1} is a measurement
    posterior. Why (per joint, C = [1 0], M = A P_{k-1|k-1} Aᵀ, s = C(M+Q)Cᵀ + R, e the
    innovation of y_k): eq. (24a) pairs x_{k|k} with the *filtered* x_{k-1|k-1}, P_{k-1|k-1}
    where E[w_{k-1} w_{k-1}ᵀ | Y_k] needs the one-step smoothed x_{k-1|k}, P_{k-1|k}. The
    exact conditional second moment is Q + (e²/s² − 1/s) Q Cᵀ C Q (mean Q over e); (24a)
    exceeds it by (tests/test_kkf_batch.py checks this against Gaussian conditioning)

        (e²/s²) [(M+Q) Cᵀ C (M+Q) − Q Cᵀ C Q] + M Cᵀ C M / s.

    After a measurement update the position row of P_{k-1|k-1} is held down by y_{k-1}
    (≤ R). After a prediction-only step (y_{k-1} missing or gated, or u_{k-2} missing and
    replaced by the B Bᵀ σ_u² inflation) P_{k-1|k-1} = A P_{k-2|k-2} Aᵀ + Q_{k-2} contains Q
    itself, unmeasured: M ⊇ A Q Aᵀ, the excess scales with Q (its 22 entry ≈ Q22 once
    Q ≫ R), and (25a) multiplies Q by ≈ 1 + 1/N_Q at each such step: exponential growth at
    about (dropout fraction)/N_Q per sample (5 % dropouts, N_Q = 500: ×e every 10 s measured,
    Q22 1e-4 → 1e8 in 300 s, NaN after ~56 min). Skipping Q on those steps leaves only
    adaptations on pairs of consecutive clean updates, as on data without gaps. A smaller
    remainder stays (P_{k-1|k-1}'s velocity still carries the gap's extra Q): measured over
    3 h at 5 % dropouts Q22 levels off at ~2.6e-3, the value the no-dropout run also reaches
    from a wide velocity prior (the paper's estimator drifts to that "follow y" point with R
    far below the true noise; a bias of (24a) itself, not of the gaps). R (24b) needs no
    guard: E[(y_k − q̂_{k|k})² + P_{k|k,11}] = R for any prior, gap or not.
    """
    return inv_nq if prev_clean else 0.0


# ----------------------------------------------------------------------------------------------
# Batch kernels (joint-major component arrays).
# ----------------------------------------------------------------------------------------------
@kernel
def _filter_kernel(y, y_ok, u, u_ok, dt, x1, P1, Q, R, gate, u_var, inv_nq, inv_nr, floor,
                   r_min, z_v, vpar, xp, Pp, xf, Pf, Pc, innov, svar, used, QR, loglik):
    """Forward recursion (19a-f) for all joints; adaptive (24)-(25) when inv_nq/inv_nr > 0,
    the adapted R of joint j never below ``r_min[j]``; with ``z_v`` (n, T) (shape (n, 0):
    none) the encoder velocity as a second measurement after each y update from k = 1
    (:func:`~drake_jointest.estimators.velocity_noise.kkf_velocity_step`, weights ``vpar``).

    Q (n, 3) and R (n,) are the (initial) noise covariances; QR (n, T, 4) receives the
    covariances used at each step when adapting (pass shape (n, 0, 4) otherwise).
    """
    n, T = y.shape
    adaptive = inv_nq > 0.0 or inv_nr > 0.0
    store_cross = Pc.shape[1] > 0  # EM passes (n, 0, 4): the smoother has its own lag-one form
    velocity = z_v.shape[1] > 0
    q = np.empty(3)
    sv = np.zeros(1)
    for j in range(n):
        q[0], q[1], q[2] = Q[j, 0], Q[j, 1], Q[j, 2]
        r = R[j]
        sv[0] = 0.0
        ll = 0.0
        clean = False  # step k-1 was a measurement update after a valid input (adapt_q_allowed)
        for k in range(T):
            if k == 0:
                aq, av = x1[j, 0], x1[j, 1]
                a11, a12, a22 = P1[j, 0], P1[j, 1], P1[j, 2]
                pq, pv, p11, p12, p22 = aq, av, a11, a12, a22
                uk, uok = 0.0, True
            else:
                aq, av = xf[j, k - 1, 0], xf[j, k - 1, 1]
                a11, a12, a22 = Pf[j, k - 1, 0], Pf[j, k - 1, 1], Pf[j, k - 1, 2]
                uk, uok = u[j, k - 1], u_ok[j, k - 1]
                pq, pv, p11, p12, p22 = predict_step(aq, av, a11, a12, a22, uk, uok, dt,
                                                 q[0], q[1], q[2], u_var)
            if adaptive:
                QR[j, k, 0], QR[j, k, 1], QR[j, k, 2], QR[j, k, 3] = q[0], q[1], q[2], r
            xp[j, k, 0], xp[j, k, 1] = pq, pv
            Pp[j, k, 0], Pp[j, k, 1], Pp[j, k, 2] = p11, p12, p22
            fq, fv, f11, f12, f22, e, s, ok, k1, k2 = update_step(pq, pv, p11, p12, p22,
                                                               y[j, k], y_ok[j, k], r, gate)
            innov[j, k], svar[j, k], used[j, k] = e, s, ok
            if ok:
                ll -= 0.5 * (_LOG_2PI + math.log(s) + e * e / s)
            if k > 0:
                c11, c12, c21, c22 = cross_covariance(a11, a12, a22, k1, k2, dt)
                if store_cross:
                    Pc[j, k, 0], Pc[j, k, 1], Pc[j, k, 2], Pc[j, k, 3] = c11, c12, c21, c22
                if adaptive and ok and uok:
                    r = adapt_step(q, r, fq, fv, f11, f12, f22, aq, av, a11, a12, a22,
                               c11, c12, c21, c22, uk, y[j, k], dt,
                               adapt_q_allowed(clean, inv_nq), inv_nr, floor, r_min[j])
            elif store_cross:
                Pc[j, k, 0], Pc[j, k, 1], Pc[j, k, 2], Pc[j, k, 3] = 0.0, 0.0, 0.0, 0.0
            if velocity and k > 0 and math.isfinite(z_v[j, k]):
                fq, fv, f11, f12, f22 = kkf_velocity_step(fq, fv, f11, f12, f22, z_v[j, k], sv,
                                                          vpar)
            xf[j, k, 0], xf[j, k, 1] = fq, fv
            Pf[j, k, 0], Pf[j, k, 1], Pf[j, k, 2] = f11, f12, f22
            clean = ok and uok
        loglik[j] = ll


@kernel
def _congruence(m11, m12, m21, m22, p11, p12, p22):
    """M P Mᵀ for a 2x2 M and a symmetric P = (p11, p12, p22); returns (11, 12, 22)."""
    t11 = m11 * p11 + m12 * p12
    t12 = m11 * p12 + m12 * p22
    t21 = m21 * p11 + m22 * p12
    t22 = m21 * p12 + m22 * p22
    return t11 * m11 + t12 * m12, t11 * m21 + t12 * m22, t21 * m21 + t22 * m22


@kernel
def _smoother_kernel(dt, xp, Pp, xf, Pf, xs, Ps, Cs, Q, u_ok, u_var):
    """Backward recursion (20a-d). Cs[j, k] = P_{(k,k-1)|T} (Cs[j, 0] = 0).

    eq. (20d) is printed as P_{k|T} P_{k|k}⁻¹ P_{(k,k-1)|k}; since P_{k|k}⁻¹ (I-K_kC) =
    P_{k|k-1}⁻¹, this equals P_{k|T} L_{k-1}ᵀ (Shumway & Stoffer's lag-one form), which we use:
    it needs no inverse of P_{k|k} and holds for prediction-only steps too.

    eq. (20c), P_{k|T} = P_{k|k} + L_k (P_{k+1|T} − P_{k+1|k}) L_kᵀ, is evaluated in the equal
    form (I − L_k A) P_{k|k} (I − L_k A)ᵀ + L_k Q_k L_kᵀ + L_k P_{k+1|T} L_kᵀ (expand it with
    L_k P_{k+1|k} = P_{k|k} Aᵀ): a sum of PSD terms, where the printed difference loses
    definiteness by cancellation when P_{k+1|k} is ill conditioned. Q_k is the process noise
    of step k → k+1: Q (n, 3), plus u_var B Bᵀ where the input u_k was missing (u_ok).
    """
    n, T, _ = xp.shape
    b1 = 0.5 * dt * dt
    for j in range(n):
        xs[j, T - 1, 0], xs[j, T - 1, 1] = xf[j, T - 1, 0], xf[j, T - 1, 1]
        Ps[j, T - 1, 0], Ps[j, T - 1, 1], Ps[j, T - 1, 2] = (Pf[j, T - 1, 0], Pf[j, T - 1, 1],
                                                            Pf[j, T - 1, 2])
        Cs[j, 0, 0], Cs[j, 0, 1], Cs[j, 0, 2], Cs[j, 0, 3] = 0.0, 0.0, 0.0, 0.0
        for k in range(T - 2, -1, -1):
            f11, f12, f22 = Pf[j, k, 0], Pf[j, k, 1], Pf[j, k, 2]
            n11, n12, n22 = Pp[j, k + 1, 0], Pp[j, k + 1, 1], Pp[j, k + 1, 2]
            # L_k = P_{k|k} Aᵀ P_{k+1|k}⁻¹                                   eq. (20a)
            g11, g12 = f11 + dt * f12, f12          # P_{k|k} Aᵀ
            g21, g22 = f12 + dt * f22, f22
            idet = 1.0 / (n11 * n22 - n12 * n12)
            i11, i12, i22 = n22 * idet, -n12 * idet, n11 * idet
            l11 = g11 * i11 + g12 * i12
            l12 = g11 * i12 + g12 * i22
            l21 = g21 * i11 + g22 * i12
            l22 = g21 * i12 + g22 * i22
            d0 = xs[j, k + 1, 0] - xp[j, k + 1, 0]
            d1 = xs[j, k + 1, 1] - xp[j, k + 1, 1]
            xs[j, k, 0] = xf[j, k, 0] + l11 * d0 + l12 * d1                 # eq. (20b)
            xs[j, k, 1] = xf[j, k, 1] + l21 * d0 + l22 * d1
            s11, s12, s22 = Ps[j, k + 1, 0], Ps[j, k + 1, 1], Ps[j, k + 1, 2]
            q11, q12, q22 = Q[j, 0], Q[j, 1], Q[j, 2]
            if not u_ok[j, k]:
                q11 += b1 * b1 * u_var
                q12 += b1 * dt * u_var
                q22 += dt * dt * u_var
            # (I − L A) P_{k|k} (I − L A)ᵀ + L Q_k Lᵀ + L P_{k+1|T} Lᵀ        eq. (20c)
            a11, a12, a22 = _congruence(1.0 - l11, -(l11 * dt + l12), -l21,
                                        1.0 - (l21 * dt + l22), f11, f12, f22)
            b11, b12, b22 = _congruence(l11, l12, l21, l22, q11 + s11, q12 + s12, q22 + s22)
            Ps[j, k, 0] = a11 + b11
            Ps[j, k, 1] = a12 + b12
            Ps[j, k, 2] = a22 + b22
            # P_{(k+1,k)|T} = P_{k+1|T} L_kᵀ                                eq. (20d)
            Cs[j, k + 1, 0] = s11 * l11 + s12 * l12
            Cs[j, k + 1, 1] = s11 * l21 + s12 * l22
            Cs[j, k + 1, 2] = s12 * l11 + s22 * l12
            Cs[j, k + 1, 3] = s12 * l21 + s22 * l22


@kernel
def _mstep_kernel(y, y_ok, u, u_ok, dt, xs, Ps, Cs, x1, P1, Q, R, diagonal_q, fix_q, fix_r,
                  floor):
    """M-step eq. (23a-c), in place on x1 (n,2), P1 (n,3), Q (n,3), R (n,).

    eq. (23b)'s P_{(k,k-1)|T} is the smoothed lag-one cross covariance
    Cov(x_k, x_{k-1} | Y) (Shumway & Stoffer's P^n_{k,k-1}), so that
    E[x_k x_{k-1}ᵀ | Y] = P_{(k,k-1)|T} + x̂_{k|T} x̂_{k-1|T}ᵀ, and the bracket of (23b) is
    E[(x_k - A x_{k-1} - B u_{k-1})(…)ᵀ | Y] with the input term the paper's Appendix adds.
    """
    n, T = y.shape
    b1 = 0.5 * dt * dt
    for j in range(n):
        x1[j, 0], x1[j, 1] = xs[j, 0, 0], xs[j, 0, 1]                      # eq. (23a)
        P1[j, 0], P1[j, 1], P1[j, 2] = Ps[j, 0, 0], Ps[j, 0, 1], Ps[j, 0, 2]
        if not fix_q:
            a11 = a12 = a22 = 0.0
            count = 0
            for k in range(1, T):
                if not u_ok[j, k - 1]:
                    continue
                uk = u[j, k - 1]
                pq, pv = xs[j, k - 1, 0], xs[j, k - 1, 1]
                r0 = xs[j, k, 0] - (pq + dt * pv + b1 * uk)
                r1 = xs[j, k, 1] - (pv + dt * uk)
                p11, p12, p22 = Ps[j, k - 1, 0], Ps[j, k - 1, 1], Ps[j, k - 1, 2]
                c11, c12, c21, c22 = Cs[j, k, 0], Cs[j, k, 1], Cs[j, k, 2], Cs[j, k, 3]
                a11 += (r0 * r0 + Ps[j, k, 0] - 2.0 * (c11 + dt * c12)       # eq. (23b)
                        + p11 + 2.0 * dt * p12 + dt * dt * p22)
                a12 += (r0 * r1 + Ps[j, k, 1] - (c21 + dt * c22) - c12
                        + p12 + dt * p22)
                a22 += r1 * r1 + Ps[j, k, 2] - 2.0 * c22 + p22
                count += 1
            if count > 0:
                if diagonal_q:
                    a12 = 0.0
                Q[j, 0], Q[j, 1], Q[j, 2] = floor_spd(a11 / count, a12 / count,
                                                       a22 / count, floor)
        if not fix_r:
            acc = 0.0
            count = 0
            for k in range(T):
                if y_ok[j, k]:
                    e = y[j, k] - xs[j, k, 0]
                    acc += e * e + Ps[j, k, 0]                                # eq. (23c)
                    count += 1
            if count > 0:
                R[j] = max(acc / count, floor)


# ----------------------------------------------------------------------------------------------
# Public API.
# ----------------------------------------------------------------------------------------------
@dc.dataclass
class FilterResult:
    """Forward pass (19). Shapes: states (T, n, 2), covariances (T, n, 2, 2).

    ``P_cross[k]`` = P_{(k,k-1)|k} of eq. (19f) (``P_cross[0]`` = 0, there is no k-1).
    ``noise_covariance`` (T, n, 4) = [Q11, Q12, Q22, R] used at each step (adaptive runs only,
    else None).
    """
    x_pred: np.ndarray
    P_pred: np.ndarray
    x_filt: np.ndarray
    P_filt: np.ndarray
    P_cross: np.ndarray
    innovation: np.ndarray           # (T, n); 0 where the measurement was not used
    innovation_variance: np.ndarray  # (T, n)
    measurement_used: np.ndarray     # (T, n) bool
    loglik: float                    # Σ over joints and used samples of log N(e; 0, s)
    loglik_per_joint: np.ndarray     # (n,)
    noise_covariance: np.ndarray | None = None


@dc.dataclass
class SmootherResult:
    """Backward pass (20). ``P_cross_smooth[k]`` = P_{(k,k-1)|T} (``[0]`` = 0)."""
    x_smooth: np.ndarray
    P_smooth: np.ndarray
    P_cross_smooth: np.ndarray
    filter: FilterResult


@dc.dataclass
class EmResult:
    """EM fit (23). ``loglik[i]`` is the log-likelihood of the parameters after i M-steps;
    the returned parameters and smoothed states belong to the last entry.

    ``status``: "converged" (increment < tolerance), "max_iterations", "likelihood_decreased"
    (stopped at the last good iterate: the increment was below -1e-9·|loglik|) or "non_finite"
    (an iterate produced non-finite values; the last finite one is returned).
    """
    x_smooth: np.ndarray        # (T, n, 2)
    P_smooth: np.ndarray | None  # (T, n, 2, 2); None: em_fit(smoothed_covariance=False)
    x1: np.ndarray              # (n, 2)
    P1: np.ndarray              # (n, 2, 2)
    Q: np.ndarray               # (n, 2, 2)
    R: np.ndarray               # (n,)
    loglik: np.ndarray          # (iterations + 1,)
    iterations: int
    converged: bool
    status: str
    num_masked: int             # y samples masked (non-finite or by the caller's mask)
    first_masked_index: int     # sample index of the first masked y (-1 if none)
    num_input_missing: int      # non-finite u samples (replaced by 0, see module docstring)


# --- packing between the public (T, n, 2, 2) layout and the kernel layout -------------------
def _sym_to_mat(P):
    """(n, T, 3) → (T, n, 2, 2)."""
    out = np.empty(P.shape[1::-1] + (2, 2))
    Pt = P.transpose(1, 0, 2)
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = (
        Pt[..., 0], Pt[..., 1], Pt[..., 1], Pt[..., 2])
    return out


def _cross_to_mat(C):
    """(n, T, 4) → (T, n, 2, 2)."""
    return np.ascontiguousarray(C.transpose(1, 0, 2)).reshape(C.shape[1], C.shape[0], 2, 2)


def _mat_to_sym(M):
    """(n, 2, 2) → (n, 3)."""
    return np.ascontiguousarray(np.stack([M[:, 0, 0], M[:, 0, 1], M[:, 1, 1]], axis=-1))


def _sym3_to_mat(S):
    """(n, 3) → (n, 2, 2)."""
    return np.stack([np.stack([S[:, 0], S[:, 1]], -1), np.stack([S[:, 1], S[:, 2]], -1)], -2)


def as_covariances(field, value, n, *, scalar):
    """Validates a per-joint covariance: (n, 2, 2) / (2, 2) broadcast, or (n,) / () if scalar."""
    a = np.asarray(value, dtype=float)
    if scalar:
        a = np.broadcast_to(a, (n,)) if a.ndim == 0 else a
        if a.shape != (n,):
            raise ConfigError(f"{field} must have shape ({n},), got {a.shape}")
        bad = np.flatnonzero(~(np.isfinite(a) & (a > 0)))
        if bad.size:
            raise ConfigError(f"{field}[{bad[0]}] must be positive and finite, got {a[bad[0]]!r}")
        return np.ascontiguousarray(a, dtype=float)
    if a.shape == (2, 2):
        a = np.broadcast_to(a, (n, 2, 2))
    if a.shape != (n, 2, 2):
        raise ConfigError(f"{field} must have shape ({n}, 2, 2) or (2, 2), got {a.shape}")
    for j in range(n):
        m = a[j]
        scale = abs(m[0, 0]) + abs(m[1, 1])
        if not np.all(np.isfinite(m)) or abs(m[0, 1] - m[1, 0]) > 1e-12 * scale:
            raise ConfigError(f"{field}[{j}] must be finite and symmetric, got {m.tolist()}")
        if not (m[0, 0] > 0 and m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0] > 0):
            raise ConfigError(f"{field}[{j}] must be positive definite, got {m.tolist()}")
    return _mat_to_sym(a)


def as_states(field, value, n):
    a = np.asarray(value, dtype=float)
    if a.shape == (2,):
        a = np.broadcast_to(a, (n, 2))
    if a.shape != (n, 2) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{field} must be finite with shape ({n}, 2), got {a.shape}")
    return np.ascontiguousarray(a, dtype=float)


def _prepare_data(y, u, dt, mask):
    """Validates and transposes the data; returns y, y_ok, u, u_ok as (n, T) arrays."""
    if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt must be positive and finite, got {dt!r}")
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if u.ndim == 1:
        u = u[:, None]
    if y.ndim != 2 or u.ndim != 2:
        raise DataError(f"y and u must have shape (T, n), got {y.shape} and {u.shape}")
    if y.shape != u.shape:
        raise DataError(f"y (rough estimate) has shape {y.shape} but u (acceleration) has "
                        f"shape {u.shape}; they must match (same samples, same joints)")
    if y.shape[0] < 2:
        raise DataError(f"need at least 2 samples, got {y.shape[0]}")
    y_ok = np.isfinite(y)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.ndim == 1:
            mask = np.broadcast_to(mask[:, None], y.shape)
        if mask.shape != y.shape:
            raise DataError(f"mask must have shape {y.shape} or ({y.shape[0]},), got "
                            f"{mask.shape}")
        y_ok &= ~mask
    u_ok = np.isfinite(u)
    y_t = np.ascontiguousarray(np.where(y_ok, y, 0.0).T)
    u_t = np.ascontiguousarray(np.where(u_ok, u, 0.0).T)
    return y_t, np.ascontiguousarray(y_ok.T), u_t, np.ascontiguousarray(u_ok.T)


def _run_filter(yt, yok, ut, uok, dt, x1s, P1s, Qs, Rs, gate, u_var, inv_nq=0.0, inv_nr=0.0,
                floor=DEFAULT_COVARIANCE_FLOOR, work=None, r_min=None, z_v=None, vpar=None):
    n, T = yt.shape
    z_v = np.zeros((n, 0)) if z_v is None else z_v
    vpar = np.zeros(5) if vpar is None else vpar
    if r_min is None:
        r_min = np.zeros(n)
    else:
        r_min = np.asarray(r_min, dtype=float).reshape(-1)
        if r_min.size not in (1, n) or not (np.isfinite(r_min).all() and (r_min >= 0).all()):
            raise ConfigError(f"r_floor must be one or {n} finite values >= 0, got "
                              f"{r_min.tolist()}")
        r_min = np.ascontiguousarray(np.broadcast_to(r_min, (n,)))
    if work is None:
        work = _alloc_work(n, T)
    xp, Pp, xf, Pf, Pc, innov, svar, used = work[:8]
    adaptive = inv_nq > 0 or inv_nr > 0
    QR = np.empty((n, T if adaptive else 0, 4))
    ll = np.empty(n)
    _filter_kernel(yt, yok, ut, uok, float(dt), x1s, P1s, Qs, Rs, float(gate), float(u_var),
                   float(inv_nq), float(inv_nr), float(floor), r_min, z_v, vpar, xp, Pp, xf, Pf,
                   Pc, innov, svar, used, QR, ll)
    return work, QR if adaptive else None, ll


def _alloc_work(n, T, *, filtered_cross=True):
    return (np.empty((n, T, 2)), np.empty((n, T, 3)), np.empty((n, T, 2)), np.empty((n, T, 3)),
            np.empty((n, T if filtered_cross else 0, 4)), np.empty((n, T)), np.empty((n, T)),
            np.empty((n, T), bool),
            np.empty((n, T, 2)), np.empty((n, T, 3)), np.empty((n, T, 4)))


def _filter_result(work, QR, ll):
    xp, Pp, xf, Pf, Pc, innov, svar, used = work[:8]
    return FilterResult(
        x_pred=xp.transpose(1, 0, 2).copy(), P_pred=_sym_to_mat(Pp),
        x_filt=xf.transpose(1, 0, 2).copy(), P_filt=_sym_to_mat(Pf), P_cross=_cross_to_mat(Pc),
        innovation=innov.T.copy(), innovation_variance=svar.T.copy(),
        measurement_used=used.T.copy(), loglik=float(ll.sum()), loglik_per_joint=ll.copy(),
        noise_covariance=None if QR is None else QR.transpose(1, 0, 2).copy())


def kalman_filter(y, u, dt, x1, P1, Q, R, mask=None, *, gate_chi2: float = 0.0,
                  input_missing_variance: float = DEFAULT_INPUT_MISSING_VARIANCE,
                  window_q: int = 0, window_r: int = 0,
                  covariance_floor: float = DEFAULT_COVARIANCE_FLOOR,
                  r_floor=None, motor_velocity=None, velocity_noise=None) -> FilterResult:
    """Forward pass (19a-f) over (T, n) arrays; all joints at once.

    x1 (n, 2) or (2,); P1, Q (n, 2, 2) or (2, 2); R (n,) or scalar. ``mask`` (T, n) or (T,)
    True marks a y sample to ignore. ``window_q``/``window_r`` > 0 adapt Q/R online by
    eq. (24)-(25) (the reference path of the online bank's adaptive mode); 0 keeps them fixed.
    ``r_floor`` (n,) or scalar: the adapted R never goes below it (the bank's ``r_floor:
    initial`` passes the initial R; None: no floor, the paper's rule).
    ``motor_velocity`` (T, n): the encoder velocity N⁻¹q̇_m (NaN: none that sample) taken as
    a second measurement of q̇_l after each y update from the second sample on, with
    ``velocity_noise`` = (scale, window_s, attack_s, floor, gate) of
    :func:`~drake_jointest.estimators.velocity_noise.velocity_noise_weights` (the bank's
    ``use_motor_velocity``); None: y alone. ``x_filt``, ``P_filt`` are then the posterior
    after both; ``innovation``, ``innovation_variance``, ``loglik`` and ``P_cross`` are the y
    update's (the adaptive rule (24) reads them as the bank does, with the previous posterior
    after its z update).
    """
    yt, yok, ut, uok = _prepare_data(y, u, dt, mask)
    n = yt.shape[0]
    x1s, P1s = as_states("x1", x1, n), as_covariances("P1", P1, n, scalar=False)
    Qs, Rs = as_covariances("Q", Q, n, scalar=False), as_covariances("R", R, n, scalar=True)
    if window_q < 0 or window_r < 0:
        raise ConfigError(f"window_q/window_r must be >= 0, got {window_q}, {window_r}")
    z_v = vpar = None
    if motor_velocity is not None:
        z_v = np.asarray(motor_velocity, dtype=float)
        z_v = z_v[:, None] if z_v.ndim == 1 else z_v
        if z_v.shape != (yt.shape[1], n):
            raise DataError(f"motor_velocity must have the shape of y, {(yt.shape[1], n)}, "
                            f"got {z_v.shape}")
        names = ("scale", "window_s", "attack_s", "floor", "gate")
        try:
            values = [float(v) for v in velocity_noise]
        except (TypeError, ValueError):
            values = []
        if len(values) != len(names):
            raise ConfigError("velocity_noise must be (scale, window_s, attack_s, floor, gate) "
                              f"with motor_velocity, got {velocity_noise!r}")
        for name, v in zip(names, values):
            (require_nonnegative if name == "gate" else require_positive)(
                f"velocity_noise[{name}]", v)
        scale, window_s, attack_s, floor, gate = values
        z_v = np.ascontiguousarray(z_v.T)
        vpar = velocity_noise_weights(rate_hz=1.0 / dt, window_s=window_s, attack_s=attack_s,
                                      scale=scale, floor=floor, gate=gate)
    elif velocity_noise is not None:
        raise ConfigError("velocity_noise is given without motor_velocity")
    work, QR, ll = _run_filter(yt, yok, ut, uok, dt, x1s, P1s, Qs, Rs, gate_chi2,
                               input_missing_variance, 1.0 / window_q if window_q else 0.0,
                               1.0 / window_r if window_r else 0.0, covariance_floor,
                               r_min=r_floor, z_v=z_v, vpar=vpar)
    return _filter_result(work, QR, ll)


def rts_smoother(y, u, dt, x1, P1, Q, R, mask=None, *,
                 input_missing_variance: float = DEFAULT_INPUT_MISSING_VARIANCE
                 ) -> SmootherResult:
    """Kalman filter (19) followed by the Rauch-Tung-Striebel backward pass (20a-d)."""
    yt, yok, ut, uok = _prepare_data(y, u, dt, mask)
    n = yt.shape[0]
    x1s, P1s = as_states("x1", x1, n), as_covariances("P1", P1, n, scalar=False)
    Qs, Rs = as_covariances("Q", Q, n, scalar=False), as_covariances("R", R, n, scalar=True)
    work, _, ll = _run_filter(yt, yok, ut, uok, dt, x1s, P1s, Qs, Rs, 0.0,
                              input_missing_variance)
    xs, Ps, Cs = work[8:]
    _smoother_kernel(float(dt), work[0], work[1], work[2], work[3], xs, Ps, Cs, Qs, uok,
                     float(input_missing_variance))
    return SmootherResult(x_smooth=xs.transpose(1, 0, 2).copy(), P_smooth=_sym_to_mat(Ps),
                          P_cross_smooth=_cross_to_mat(Cs), filter=_filter_result(work, None, ll))


def initial_conditions_from_static(y, u, dt, *, static_samples: int,
                                   floor: float = DEFAULT_COVARIANCE_FLOOR):
    """Remark 1: x̂_1, P_1, Q, R from an initial static period of ``static_samples`` samples.

    x̂_1 = [mean(y), 0] (robot at rest); R = var(y); Q = B Bᵀ var(u) (the acceleration input's
    noise drives the kinematic model through B, eq. 17a); P_1 = diag(var(y), Δt² var(u)),
    i.e. position known to the measurement noise, velocity to one step of input noise.
    Population variances; every covariance eigenvalue floored at ``floor`` (Q = B Bᵀσ² is rank
    one). Non-finite samples are ignored. Returns (x1 (n,2), P1 (n,2,2), Q (n,2,2), R (n,)).
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    y = y[:, None] if y.ndim == 1 else y
    u = u[:, None] if u.ndim == 1 else u
    if not (math.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt must be positive and finite, got {dt!r}")
    if not (isinstance(static_samples, (int, np.integer)) and static_samples >= 2):
        raise ConfigError(f"static_samples must be an integer >= 2, got {static_samples!r}")
    if y.shape != u.shape or y.ndim != 2:
        raise DataError(f"y and u must have the same shape (T, n), got {y.shape}, {u.shape}")
    if y.shape[0] < static_samples:
        raise DataError(f"static period of {static_samples} samples is longer than the data "
                        f"({y.shape[0]} samples)")
    ys, us = y[:static_samples], u[:static_samples]
    stats = np.empty((y.shape[1], 3))
    for j in range(y.shape[1]):
        yj, uj = ys[np.isfinite(ys[:, j]), j], us[np.isfinite(us[:, j]), j]
        if yj.size < 2 or uj.size < 2:
            raise DataError(f"joint {j}: fewer than 2 finite samples in the static period")
        stats[j] = _shifted_stats(yj)[:2] + (_shifted_stats(uj)[1],)
    return static_initial_conditions(stats[:, 0], stats[:, 1], stats[:, 2], dt, floor=floor)


def _shifted_stats(x):
    """Mean and population variance by sums shifted by the first sample (as the online bank)."""
    d = x - x[0]
    m = d.sum() / d.size
    return x[0] + m, max(float((d * d).sum() / d.size - m * m), 0.0)


def static_initial_conditions(mean_y, var_y, var_u, dt, *, floor=DEFAULT_COVARIANCE_FLOOR):
    """The formulas of :func:`initial_conditions_from_static` from per-joint statistics."""
    mean_y, var_y, var_u = (np.asarray(a, dtype=float) for a in (mean_y, var_y, var_u))
    n = mean_y.shape[0]
    b = np.array([0.5 * dt * dt, dt])
    x1 = np.stack([mean_y, np.zeros(n)], axis=-1)
    R = np.maximum(var_y, floor)
    Q = np.empty((n, 2, 2))
    P1 = np.zeros((n, 2, 2))
    for j in range(n):
        q = np.outer(b, b) * var_u[j]
        Q[j] = _sym3_to_mat(np.array([floor_spd(q[0, 0], q[0, 1], q[1, 1], floor)]))[0]
        P1[j] = np.diag([max(var_y[j], floor), max(dt * dt * var_u[j], floor)])
    return x1, P1, Q, R


def em_fit(y, u, dt, *, x1=None, P1=None, Q=None, R=None, max_iterations: int = 50,
           tolerance: float = 1e-6, diagonal_q: bool = False, fix_q: bool = False,
           fix_r: bool = False, mask=None, static_samples: int | None = None,
           input_missing_variance: float = DEFAULT_INPUT_MISSING_VARIANCE,
           covariance_floor: float = DEFAULT_COVARIANCE_FLOOR,
           smoothed_covariance: bool = True) -> EmResult:
    """EM for x̂_1, P_1, Q, R (§III-B, eq. 23): E-step = smoother (19)-(20), M-step (23a-c).

    Initial values not given come from :func:`initial_conditions_from_static` over the first
    ``static_samples`` samples (default: 5 % of the data, at least 10). Stops when the
    log-likelihood increment is below ``tolerance`` (absolute, nats; a negative tolerance
    never stops early) or after ``max_iterations`` M-steps.

    Identifiability: from y alone the four numbers (Q11, Q12, Q22, R) of a joint are not all
    identifiable — the second difference of y is an MA(2) process fixed by three
    autocovariances — so with a full Q, EM ends at one point of a ridge of equal likelihood
    that depends on the start (the paper's full-Q EM does the same). ``diagonal_q=True``
    leaves three identifiable parameters.

    ``smoothed_covariance=False`` leaves ``P_smooth`` None (4 values per joint and sample
    fewer for a caller that needs the smoothed states only).
    """
    yt, yok, ut, uok = _prepare_data(y, u, dt, mask)
    n, T = yt.shape
    if not (isinstance(max_iterations, (int, np.integer)) and max_iterations >= 0):
        raise ConfigError(f"max_iterations must be a non-negative integer, got "
                          f"{max_iterations!r}")
    if any(v is None for v in (x1, P1, Q, R)):
        ns = static_samples if static_samples is not None else max(10, T // 20)
        yy = np.where(yok, yt, np.nan).T
        uu = np.where(uok, ut, np.nan).T
        sx1, sP1, sQ, sR = initial_conditions_from_static(yy, uu, dt, static_samples=ns,
                                                          floor=covariance_floor)
        del yy, uu
        x1 = sx1 if x1 is None else x1
        P1 = sP1 if P1 is None else P1
        Q = sQ if Q is None else Q
        R = sR if R is None else R
    x1s, P1s = as_states("x1", x1, n), as_covariances("P1", P1, n, scalar=False)
    Qs, Rs = as_covariances("Q", Q, n, scalar=False), as_covariances("R", R, n, scalar=True)
    # The joints are independent (their Q, R, x1, P1 and their M-step), so each EM pass runs
    # joint by joint: filter, smoother, then that joint's M-step from its smoothed states, in
    # one joint's arrays. Only the output (the smoothed states of every joint, the last
    # pass's) grows with the number of joints; the numbers are those of filtering every
    # joint, then smoothing every joint, then the M-step of every joint.
    work = _alloc_work(1, T, filtered_cross=False)[:8]  # its smoothed arrays: not these
    # The smoother writes each joint's states straight into the output; its covariances and
    # cross covariances into one joint's arrays (every joint's when they are returned).
    xs = np.empty((n, T, 2))
    Ps = np.empty((n if smoothed_covariance else 1, T, 3))
    Cs1 = np.empty((1, T, 4))

    def em_pass(params, new):
        """E-step of ``params`` (log-likelihood, whether every smoothed state is finite; the
        smoothed states into xs, Ps) and, unless ``new`` is None, the M-step (23a-c) into
        ``new``, which holds copies of ``params``."""
        ll = np.empty(n)
        for j in range(n):
            one = slice(j, j + 1)
            xs1, Ps1 = xs[one], Ps[one] if smoothed_covariance else Ps
            _, _, ll[one] = _run_filter(yt[one], yok[one], ut[one], uok[one], dt,
                                        *(p[one] for p in params), 0.0,
                                        input_missing_variance, work=work)
            _smoother_kernel(float(dt), work[0], work[1], work[2], work[3], xs1, Ps1, Cs1,
                             params[2][one], uok[one], float(input_missing_variance))
            if new is not None:
                _mstep_kernel(yt[one], yok[one], ut[one], uok[one], float(dt), xs1, Ps1, Cs1,
                              *(p[one] for p in new), diagonal_q, fix_q, fix_r,
                              covariance_floor)
        return float(ll.sum()), bool(np.all(np.isfinite(xs)))

    def copies(params):
        return tuple(p.copy() for p in params)

    params = (x1s, P1s, Qs, Rs)
    new = copies(params) if max_iterations > 0 else None
    ll, _ = em_pass(params, new)
    lls = [ll]
    status = "max_iterations"
    good = params
    states_are_good = True  # xs holds the smoothed states of ``good``
    if not math.isfinite(lls[0]):
        raise DataError("the log-likelihood of the initial parameters is not finite; check "
                        "the data and the initial covariances")
    for iteration in range(max_iterations):
        if not all(np.all(np.isfinite(p)) for p in new):
            status = "non_finite"
            break
        # The next M-step in the same pass (not after the last iteration).
        following = copies(new) if iteration + 1 < max_iterations else None
        ll, finite = em_pass(new, following)
        states_are_good = False
        if not math.isfinite(ll) or not finite:
            status = "non_finite"
            break
        if ll < lls[-1] - 1e-9 * abs(lls[-1]):
            status = "likelihood_decreased"
            break
        lls.append(ll)
        good = new
        states_are_good = True
        if ll - lls[-2] < tolerance:
            status = "converged"
            break
        new = following
    if not states_are_good:
        em_pass(good, None)  # restore the smoothed states of the last good iterate
    x1s, P1s, Qs, Rs = good
    work = Cs1 = None
    y_masked = ~yok
    first = np.flatnonzero(y_masked.any(axis=0))
    return EmResult(
        x_smooth=xs.transpose(1, 0, 2).copy(),
        P_smooth=_sym_to_mat(Ps) if smoothed_covariance else None, x1=x1s.copy(),
        P1=_sym3_to_mat(P1s), Q=_sym3_to_mat(Qs), R=Rs.copy(), loglik=np.array(lls),
        iterations=len(lls) - 1, converged=status == "converged", status=status,
        num_masked=int(y_masked.sum()), first_masked_index=int(first[0]) if first.size else -1,
        num_input_missing=int((~uok).sum()))
