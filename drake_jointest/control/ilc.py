"""Iterative learning control in joint space: u_{j+1} = Q(u_j + L e_j).

The learned input u is a load-side joint offset Δq added to the controller's desired
trajectory (``MotorSideController(reference_offset=...)``): a reference update, the usual
way to add ILC to an industrial drive whose position loop cannot be opened. e_j is the
load-side joint error q_d − q̂_l of trial j as some sensor or estimator sees it (or the motor
error N⁻¹(θ_d − q_m) for a motor-side learner). Both operators act per joint in the
frequency domain over the whole trial (it is acausal in time, as ILC may be):

``Q``  zero-phase low-pass |B(jω)|² of a Butterworth of ``q_order`` at ``q_cutoff_hz``
       (what a forward-backward filter of B gives), the robustness filter that stops the
       learning above the band where the model can be trusted;
``L``  ``"model_inverse"``: γ T̂(jω)⁻¹, the inverse of the closed-loop response from the
       offset to the measured channel on a decoupled two-mass model per joint (the rigid
       inertia M_ii(q_nominal) on the joint spring K_J, D_J, the rotor N²J_m under the PD
       gains, plus the loop delay), or ``"p_type"``: γ e^{jω τ_lead}, a time-shifted P-type
       learner (the classic phase-lead choice).

The two-mass model, in link-side units (θ = N⁻¹q_m, s the Laplace variable):

    a = N²J_m s² + (N²D_m + N²K_d + D_J) s + N²K_p + K_J
    b = M_ii s² + (D_l + D_J) s + K_J,        c = D_J s + K_J
    a θ − c q_l = N²(K_p + K_d s) Δq,        −c θ + b q_l = 0      (eq. 1-2 linearised,
                                                                   the feed-forward
                                                                   cancelling the nominal)
    T̂_load = q_l/Δq = N²(K_p + K_d s) c / (ab − c²),   T̂_motor = θ/Δq = T̂_load b / c

so T̂(0) = 1 and T̂_load has the lightly damped locked-motor mode as a pole pair. With an exact
model and Q = 1 the error contracts by |1 − γ| per trial; the predicted contraction
sup_ω |Q (1 − L T̂)| is :meth:`JointIlc.predicted_contraction`.

The model inverse is the default: a P-type learner (even with its lead) only converges
monotonically where the phase of T̂ stays within ±90° of the lead, which the elastic mode near
the servo bandwidth breaks, so its Q must sit well below the mode; the inverse learns up to
the mode and through it. Edges: each trial starts and ends at rest, so u and e are extended
by holding their end values for ``pad_s`` before the (periodic) FFT.
"""

import dataclasses as dc

import numpy as np
from scipy import fft as sp_fft

from drake_jointest.control.controller import JointGains
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.plant.rigid import RigidRobot
from drake_jointest.validation import (
    ConfigError,
    DataError,
    require_choice,
    require_finite,
    require_nonnegative,
    require_positive,
)

LEARNING_LAWS = ("model_inverse", "p_type")
CHANNELS = ("load", "motor")


@dc.dataclass
class IlcConfig:
    """Learning law, gain and robustness filter of :class:`JointIlc`, and the trial loop."""

    #: "model_inverse" (γ T̂⁻¹ of the two-mass model) or "p_type" (γ, time-shifted).
    learning_law: str = "model_inverse"
    #: Learning gain γ; with the model inverse, 1 learns the modelled error in one trial.
    gain: float = 0.7
    #: P-type only: the time shift (phase lead) τ_lead of L [s].
    lead_s: float = 0.01
    #: Model inverse only: the loop delay from reference to torque at the plant [s] (one
    #: control tick for the state output, half a tick for the zero-order hold).
    loop_delay_s: float = 0.0015
    #: Q-filter: zero-phase Butterworth |B|² corner [Hz] and order of B.
    q_cutoff_hz: float = 15.0
    q_order: int = 2
    #: Hold extension of u and e at both ends before the FFT [s].
    pad_s: float = 0.5
    #: Number of trials (trial 0 runs without learned input).
    trials: int = 10
    #: Divergence: a learner stops when its own error RMS exceeds this factor times the
    #: smallest of its earlier trials (or is not finite).
    divergence_ratio: float = 1.5

    def validate(self, prefix: str = "ilc", sample_rate_hz: float | None = None) -> None:
        p = f"{prefix}." if prefix else ""
        require_choice(f"{p}learning_law", self.learning_law, LEARNING_LAWS)
        require_positive(f"{p}gain", self.gain)
        require_nonnegative(f"{p}lead_s", self.lead_s)
        require_nonnegative(f"{p}loop_delay_s", self.loop_delay_s)
        require_positive(f"{p}q_cutoff_hz", self.q_cutoff_hz)
        require_nonnegative(f"{p}pad_s", self.pad_s)
        if not (isinstance(self.q_order, int) and 1 <= self.q_order <= 8):
            raise ConfigError(f"{p}q_order must be an integer in 1..8, got {self.q_order!r}")
        if not (isinstance(self.trials, int) and self.trials >= 1):
            raise ConfigError(f"{p}trials must be an integer >= 1, got {self.trials!r}")
        require_positive(f"{p}divergence_ratio", self.divergence_ratio)
        if self.divergence_ratio <= 1.0:
            raise ConfigError(f"{p}divergence_ratio must be > 1, got "
                              f"{self.divergence_ratio!r}")
        if sample_rate_hz is not None and self.q_cutoff_hz >= 0.5 * sample_rate_hz:
            raise ConfigError(f"{p}q_cutoff_hz = {self.q_cutoff_hz!r} must lie below the "
                              f"Nyquist frequency {0.5 * sample_rate_hz:g} Hz")


def two_mass_response(s: np.ndarray, *, drives: DriveParameters, gains: JointGains,
                      link_inertia: np.ndarray, channel: str = "load") -> np.ndarray:
    """T̂(s) (F, n) from the load-side reference offset Δq to q_l ("load") or to N⁻¹q_m
    ("motor") of the decoupled two-mass model (module doc) at the complex frequencies s (F,)."""
    require_choice("channel", channel, CHANNELS)
    d = drives.arrays()
    N2 = d["gear_ratio"] ** 2
    K, D_J = d["joint_stiffness"], d["joint_damping"]
    s = np.asarray(s, dtype=complex)[:, None]
    a = N2 * d["motor_inertia"] * s**2 + (N2 * (d["motor_damping"] + gains.kd) + D_J) * s \
        + N2 * gains.kp + K
    b = link_inertia * s**2 + (d["load_damping"] + D_J) * s + K
    c = D_J * s + K
    drive = N2 * (gains.kp + gains.kd * s)
    return drive * (c if channel == "load" else b) / (a * b - c**2)


class JointIlc:
    """The learning update u_{j+1} = Q(u_j + L e_j) for (T, n) trials sampled at
    ``time_step`` (module doc). Everything per frequency is precomputed once per length."""

    def __init__(self, *, config: IlcConfig, robot: RigidRobot, drives: DriveParameters,
                 gains: JointGains, q_nominal: np.ndarray, time_step: float,
                 channel: str = "load"):
        require_positive("time_step", time_step)
        config.validate("ilc", sample_rate_hz=1.0 / time_step)
        require_choice("channel", channel, CHANNELS)
        n = robot.num_joints
        drives.validate("drives", num_joints=n)
        q_nominal = np.asarray(q_nominal, dtype=float)
        require_finite("q_nominal", q_nominal)
        context = robot.plant.CreateDefaultContext()
        robot.plant.SetPositions(context, q_nominal)
        self.config = config
        self.channel = channel
        self.time_step = float(time_step)
        self._n = n
        self._drives = drives
        self._gains = gains
        self._M = np.diag(robot.plant.CalcMassMatrix(context)).copy()   # M_ii(q_nominal)
        self._pad = int(round(config.pad_s / time_step))
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def frequencies(self, nfft: int) -> np.ndarray:
        """The FFT frequencies [Hz] of a padded trial of ``nfft`` samples."""
        return sp_fft.rfftfreq(nfft, self.time_step)

    def response(self, f_hz: np.ndarray) -> np.ndarray:
        """The model's T̂(j2πf) (F, n) for this learner's channel, with the loop delay."""
        s = 2j * np.pi * np.asarray(f_hz, dtype=float)
        T = two_mass_response(s, drives=self._drives, gains=self._gains,
                              link_inertia=self._M, channel=self.channel)
        return T * np.exp(-s * self.config.loop_delay_s)[:, None]

    def operators(self, f_hz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Q(f) (F,) and L(f) (F, n) at the frequencies ``f_hz``."""
        c = self.config
        f = np.asarray(f_hz, dtype=float)
        Q = 1.0 / (1.0 + (f / c.q_cutoff_hz) ** (2 * c.q_order))   # |B|² of a Butterworth
        if c.learning_law == "model_inverse":
            L = c.gain / self.response(f)
        else:
            L = np.repeat((c.gain * np.exp(2j * np.pi * f * c.lead_s))[:, None], self._n,
                          axis=1)
        return Q, L

    def predicted_contraction(self, num_samples: int) -> np.ndarray:
        """sup_f |Q (1 − L T̂)| per joint on the model (n,): < 1 means monotone convergence
        of the modelled error in the 2-norm (for the p_type law it tests the lead)."""
        f = self.frequencies(self._nfft(num_samples))
        Q, L = self.operators(f)
        return np.max(np.abs(Q[:, None] * (1.0 - L * self.response(f))), axis=0)

    def _nfft(self, num_samples: int) -> int:
        return sp_fft.next_fast_len(num_samples + 2 * self._pad, real=True)

    def _ops(self, nfft: int) -> tuple[np.ndarray, np.ndarray]:
        if nfft not in self._cache:
            self._cache[nfft] = self.operators(self.frequencies(nfft))
        return self._cache[nfft]

    def update(self, u: np.ndarray, e: np.ndarray) -> np.ndarray:
        """u_{j+1} = Q(u_j + L e_j) for (T, n) arrays u (learned offset) and e (error)."""
        u = np.asarray(u, dtype=float)
        e = np.asarray(e, dtype=float)
        if u.ndim != 2 or u.shape[1] != self._n or e.shape != u.shape:
            raise DataError(f"ILC update: u and e must be (T, {self._n}) arrays of one shape, "
                            f"got {u.shape} and {e.shape}")
        for name, x in (("u", u), ("e", e)):
            if not np.all(np.isfinite(x)):
                raise DataError(f"ILC update: {name} has a non-finite sample at "
                                f"{tuple(np.argwhere(~np.isfinite(x))[0])}")
        T = u.shape[0]
        P = self._pad
        nfft = self._nfft(T)
        Q, L = self._ops(nfft)
        pad = ((P, nfft - T - P), (0, 0))
        U = sp_fft.rfft(np.pad(u, pad, mode="edge"), axis=0)
        E = sp_fft.rfft(np.pad(e, pad, mode="edge"), axis=0)
        return sp_fft.irfft(Q[:, None] * (U + L * E), n=nfft, axis=0)[P:P + T]
