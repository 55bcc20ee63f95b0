"""K_J and D_J from the residual vibration at the stops: a second estimate, independent of the
accelerometer fit of :mod:`.batch` (which uses the band below a few Hz only).

After each move of the path the link rings while the motors hold still. Per rest window
(:func:`rest_windows`, from the encoders alone) the accelerometer's vibration is decomposed into
damped modes by a multichannel matrix pencil (Hua & Sarkar 1990; :func:`damped_modes`): for each
mode a frequency ω, a decay α = ζω and an amplitude. The nominal rigid model predicts the modes
of the link with the motors locked (the servo holds the motor angle: on the realistic
simulated robot, J2's locked-motor mode at its drawn K_J is 20.0 Hz and the link rings at
20.5-21.6 Hz, where a free-motor mode would be at 25.4 Hz),

    (K − ω² M(q)) φ = 0,   K = diag(K_J),   φᵀ M φ = 1,                       # locked motor

at the window's posture q (the encoders' N⁻¹q_m; the sag is 1e-4 rad). With K_J = K̂_J e^κ,

    ln ω_i² = ln ω̂_i² + Σ_j E_ij κ_j,   E_ij = K̂_J,j φ_ij² / ω̂_i²              (modal strain
                                                                              energy fractions)

to first order (Σ_j E_ij = 1), and, for joint damping D = diag(D_J) and light damping,
2 ζ_i ω_i = Σ_j φ_ij² D_J,j. Each observed mode is matched to the nominal mode nearest in
frequency (a nominal mode takes one observed pole, the strongest). The equations of all windows
are solved by weighted least squares with the same weak prior as the batch fit; the weight of
each is the Cramér-Rao bound of the frequency (and decay) of one damped sinusoid in white noise
(Kay 1993, ch. 3) at the window's residual noise.

What it measures: the stiffness at the amplitude and load of the ringing. A reducer whose curve
is softer at low torque (a soft zone, lost motion) rings at the low-torque rate when the joint
carries no static load (J1, a vertical axis: 0.42 K_J on the realistic log), and at the stiff
rate K_J when gravity loads it (J2). A ringing mode the accelerometer does not see (the wrist
modes at 50-100 Hz, near the reading's noise) gives no equation.
"""

import dataclasses as dc
from typing import Optional

import numpy as np
import scipy.linalg as sla

from drake_jointest.plant.rigid import RigidRobot
from drake_jointest.sensors.butterworth import linear_detrend
from drake_jointest.validation import DataError


def rest_windows(*, motor_position: np.ndarray, gear_ratio: np.ndarray, sample_period: float,
                 min_duration_s: float = 0.3, max_link_motion_rad: float = 1e-3
                 ) -> list[tuple[int, int]]:
    """[start, stop) sample ranges where the motors rest after a motion, at least
    ``min_duration_s`` long: every joint slower at the link than ``max_link_motion_rad`` per
    ``min_duration_s`` (it moves less than the motion threshold of
    :func:`.stages.static_window` over the window). The static start (no motion before it)
    is not a window: nothing rings there."""
    q = np.asarray(motor_position, float) / np.asarray(gear_ratio, float)
    speed = np.abs(np.gradient(q, sample_period, axis=0)).max(axis=1)
    moving = speed > max_link_motion_rad / min_duration_s
    L = int(round(min_duration_s / sample_period))
    out, k, T = [], 0, q.shape[0]
    while k < T:
        if moving[k]:
            k += 1
            continue
        stop = k
        while stop < T and not moving[stop]:
            stop += 1
        if k > 0 and moving[:k].any() and stop - k >= L:
            out.append((k, stop))
        k = stop
    return out


@dc.dataclass
class DampedModes:
    """Damped modes of a multichannel ring-down: y_c(t_k) ≈ Σ_i Re(a_ci z_i^k)."""

    frequency_hz: np.ndarray    # (M,)
    decay_1_s: np.ndarray       # (M,) α = ζ ω
    amplitude: np.ndarray       # (M,) √Σ_c |a_ci|² (of the real signal, peak)
    noise_std: float            # per sample and channel, residual of the fit
    num_samples: int
    sample_period: float

    @property
    def damping_ratio(self) -> np.ndarray:
        w = 2.0 * np.pi * self.frequency_hz
        return self.decay_1_s / np.hypot(w, self.decay_1_s)

    def frequency_std_rad_s(self) -> np.ndarray:
        """Cramér-Rao bound of ω (equal to that of α) for each mode alone, a damped sinusoid
        of amplitude A in white noise σ over N samples: var = σ² / (A² h² (S₂ − S₁²/S₀)),
        S_p = Σ_k k^p e^(−2αhk) (Kay 1993: 12σ²/(A²h²N³) at α = 0)."""
        k = np.arange(self.num_samples, dtype=float)
        out = np.empty(self.frequency_hz.size)
        for i, (a, A) in enumerate(zip(self.decay_1_s, self.amplitude)):
            r = np.exp(-2.0 * max(a, 0.0) * self.sample_period * k)
            S0, S1, S2 = r.sum(), (k * r).sum(), (k * k * r).sum()
            info = A ** 2 * self.sample_period ** 2 * (S2 - S1 ** 2 / S0)
            out[i] = self.noise_std / np.sqrt(info) if info > 0.0 else np.inf
        return out


def damped_modes(y: np.ndarray, *, sample_period: float, order: int) -> DampedModes:
    """The ``order`` poles of the (L, m) signal ``y`` (linear trend removed) by the
    multichannel matrix pencil, and their amplitudes by least squares; only the poles of
    positive frequency that decay are returned (conjugates and trends dropped)."""
    y = linear_detrend(np.asarray(y, float))
    L, m = y.shape
    P = L // 3   # the pencil width of least variance in noise (Hua & Sarkar: L/3 to L/2)
    if P <= order + 1:
        raise DataError(f"a ring-down of {L} samples is too short for {order} poles")
    H = np.vstack([sla.hankel(y[:L - P, c], y[L - P - 1:, c]) for c in range(m)])
    # The signal subspace: the leading right singular vectors of H, from its (P+1)² Gram
    # matrix (measured: 6 s for the SVD of the 1900 x 310 H on this machine, 10 ms so).
    _, vectors = np.linalg.eigh(H.T @ H)
    V = vectors[:, ::-1][:, :order]                    # (P+1, order)
    z = np.linalg.eigvals(np.linalg.pinv(V[:-1]) @ V[1:])
    s = np.log(z.astype(complex)) / sample_period
    k = np.arange(L)
    Z = z[None, :] ** k[:, None]                       # Vandermonde (L, order)
    a, *_ = np.linalg.lstsq(Z, y.astype(complex), rcond=None)
    resid = y - np.real(Z @ a)
    keep = (s.imag > 0.0) & (s.real < 0.0)
    # A real mode is a conjugate pair: its peak amplitude is twice the complex one.
    amp = 2.0 * np.sqrt((np.abs(a[keep]) ** 2).sum(axis=1))
    return DampedModes(frequency_hz=s.imag[keep] / (2.0 * np.pi), decay_1_s=-s.real[keep],
                       amplitude=amp, noise_std=float(np.sqrt(np.mean(resid ** 2))),
                       num_samples=L, sample_period=sample_period)


def locked_modes(robot: RigidRobot, *, q: np.ndarray, stiffness: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ω² (n,), Φ (n, n) mass-normalised columns, E (n modes, n joints)) of the link with the
    motors locked at posture q (module doc); E_ij = K_j φ_ji² / ω_i² = ∂ ln ω_i² / ∂ ln K_j."""
    plant = robot.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.asarray(q, float))
    M = plant.CalcMassMatrix(context)
    K = np.diag(np.asarray(stiffness, float))
    w2, Phi = sla.eigh(K, M)
    E = (np.asarray(stiffness, float)[None, :] * Phi.T ** 2) / w2[:, None]
    return w2, Phi, E


@dc.dataclass
class RingingEstimate:
    """K_J = K̂_J e^κ and D_J = D̂_J e^λ from the ringing, with standard errors (of κ, λ)."""

    kappa: np.ndarray
    kappa_std: np.ndarray
    lam: np.ndarray
    lam_std: np.ndarray
    #: Per matched mode: window start [s], nominal and observed frequency [Hz], damping
    #: ratio, amplitude [m/s²], the joint with the largest energy fraction.
    modes: list[dict]

    def as_json(self, *, stiffness0: np.ndarray, damping0: np.ndarray) -> dict:
        K = np.asarray(stiffness0, float) * np.exp(self.kappa)
        D = np.asarray(damping0, float) * np.exp(self.lam)
        return {"stiffness_nm_rad": K.tolist(), "stiffness_std": (K * self.kappa_std).tolist(),
                "damping_nms_rad": D.tolist(), "damping_std": (D * self.lam_std).tolist(),
                "modes": self.modes}


def _solve(rows: list[np.ndarray], y: list[float], std: list[float], *, n: int,
           prior_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares of y ≈ A x with the prior x ~ N(0, prior_std²)."""
    if not rows:
        return np.zeros(n), np.full(n, prior_std)
    scale = 1.0
    for _ in range(2):
        A = np.asarray(rows) / (scale * np.asarray(std))[:, None]
        b = np.asarray(y) / (scale * np.asarray(std))
        cov = np.linalg.inv(A.T @ A + np.eye(n) / prior_std ** 2)
        x = cov @ (A.T @ b)
        # The bound counts the noise only; where the equations scatter more (other modes,
        # the reducer's nonlinearity), their errors are scaled by the Birge ratio √(χ²/dof).
        dof = A.shape[0] - np.trace(A @ cov @ A.T)
        if dof < 0.5 or scale > 1.0:
            break
        scale = max(1.0, float(np.sqrt(np.sum((A @ x - b) ** 2) / dof)))
    return x, np.sqrt(np.diag(cov))


def ringing_estimate(*, robot: RigidRobot, t: np.ndarray, accel: np.ndarray,
                     motor_position: np.ndarray, gear_ratio: np.ndarray,
                     stiffness0: np.ndarray, damping0: np.ndarray, prior_log_stiffness: float,
                     prior_log_damping: float, min_amplitude_snr: float = 3.0,
                     kappa_linearize: Optional[np.ndarray] = None,
                     windows: Optional[list[tuple[int, int]]] = None) -> RingingEstimate:
    """K_J and D_J from the ringing in the rest windows (module doc). ``accel``: the raw
    ee_accel reading (T, 3). A pole counts when its amplitude is ``min_amplitude_snr`` times
    the window's residual noise (a weaker one is not told apart from the noise's own poles).
    The modes are matched and linearised at K̂_J e^``kappa_linearize`` (default 0: the
    start; a better guess, e.g. the batch fit's, keeps a start off by 2x from matching a
    pole to the wrong mode); the prior stays centred at the start."""
    h = float(t[1] - t[0])
    K0, D0 = np.asarray(stiffness0, float), np.asarray(damping0, float)
    n = K0.size
    k_lin = np.zeros(n) if kappa_linearize is None else np.asarray(kappa_linearize, float)
    K_lin = K0 * np.exp(k_lin)
    if windows is None:
        windows = rest_windows(motor_position=motor_position, gear_ratio=gear_ratio,
                               sample_period=h)
    q_link = np.asarray(motor_position, float) / np.asarray(gear_ratio, float)
    rows_k, y_k, s_k, modes = [], [], [], []
    matched = []   # (Phi column, observed 2ζω, its std) for the damping
    for start, stop in windows:
        q = q_link[start:stop].mean(axis=0)
        w2, Phi, E = locked_modes(robot, q=q, stiffness=K_lin)
        # Two poles per mode, two for the servo's slow settling and two for the trend.
        found = damped_modes(accel[start:stop], sample_period=h, order=2 * n + 4)
        w_nom = np.sqrt(w2)
        best: dict[int, int] = {}
        for p in range(found.frequency_hz.size):
            if found.amplitude[p] < min_amplitude_snr * found.noise_std:
                continue
            w = 2.0 * np.pi * found.frequency_hz[p]
            i = int(np.argmin(np.abs(np.log(w / w_nom))))
            if i not in best or found.amplitude[p] > found.amplitude[best[i]]:
                best[i] = p
        sw = found.frequency_std_rad_s()
        for i, p in sorted(best.items()):
            w = 2.0 * np.pi * found.frequency_hz[p]
            rows_k.append(E[i])
            y_k.append(2.0 * np.log(w / w_nom[i]) + E[i] @ k_lin)
            s_k.append(2.0 * sw[p] / w)
            alpha = found.decay_1_s[p]
            matched.append((Phi[:, i] ** 2, 2.0 * alpha, 2.0 * sw[p]))
            modes.append({"t_s": float(t[start] - t[0]), "mode": i,
                          "nominal_hz": float(w_nom[i] / (2.0 * np.pi)),
                          "observed_hz": float(found.frequency_hz[p]),
                          "damping_ratio": float(found.damping_ratio[p]),
                          "amplitude_m_s2": float(found.amplitude[p]),
                          "noise_m_s2": found.noise_std,
                          "main_joint": int(np.argmax(E[i]))})
    kappa, kappa_std = _solve(rows_k, y_k, s_k, n=n, prior_std=prior_log_stiffness)
    # Damping: ln(2ζω) = ln Σ_j φ_j² D̂_j e^λ_j, Gauss-Newton from λ = 0 (a few steps: the
    # model is smooth and the prior keeps unexcited joints at 0).
    lam = np.zeros(n)
    lam_std = np.full(n, prior_log_damping)
    good = [(phi2, c, s) for phi2, c, s in matched if c > 0.0]
    for _ in range(5):
        if not good:
            break
        rows, y, std = [], [], []
        for phi2, c, s in good:
            terms = phi2 * D0 * np.exp(lam)
            model = terms.sum()
            rows.append(terms / model)
            y.append(np.log(c) - np.log(model) + rows[-1] @ lam)
            std.append(s / c)
        lam, lam_std = _solve(rows, y, std, n=n, prior_std=prior_log_damping)
    return RingingEstimate(kappa=kappa, kappa_std=kappa_std, lam=lam, lam_std=lam_std,
                           modes=modes)
