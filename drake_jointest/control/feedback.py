"""Active damping of the joint elasticity from the load-side velocity estimate (KKF-Online).

A motor torque on the estimated deflection rate δ̂̇ = N⁻¹q̇_m − q̂̇_l, scaled per joint by the
position loop's own derivative gain K_d:

    τ_ad = g K_d N (N⁻¹q̇_m − q̂̇_l) = g K_d (q̇_m − N q̂̇_l)

Added to the PD's K_d (N q̇_d − q̇_m) it reads K_d (N q̇_d − [(1 − g) q̇_m + g N q̂̇_l]): the
derivative action acts on a blend of motor and (estimated) link velocity, g = 0 being the
motor-side PD and g = 1 a PD on the link velocity.

What it does to the FANUC (locked-motor modes 11.5, 22.9, 35.5, 54.9, 60.2, 107.0 Hz at the
square posture, `python -m drake_jointest.plant.modes fanuc_m16ib20`): the J1 link rings at
11.5 Hz against a rotor that the PD and its own inertia hold nearly still (N²J_m ≈ 108 kg m²
against M_11 ≈ 30 kg m², and N²K_p ≈ 3.4 K_J at the 10 Hz loop). Moving part of the
derivative action onto the link velocity (g > 0) stiffens that mode and takes damping from
it: on the nominal model (``ideal``) J1's ringing after the stop goes from 12.8 Hz, ζ ≈ 10 %
to 13.5 Hz, ζ ≈ 7.6 % (a damped cosine fitted by least squares to q̇_l1 over 0.6 s after the
stop), so the first excursion after the stop shrinks but the ringing lasts longer. With the
default gains, on the whole square path: residual vibration 2.26 → 1.90 mm (−16 %; −13 % with
the -Unc estimator), settling time 0.46 → 0.55 s, tracking RMS 0.69 → 0.64 mm; on the
``realistic`` robot (nominal + drawn errors, more friction and hysteresis) 2.28 → 2.20 mm
(−3.3 %; −4.7 % -Unc), settling 0.37 → 0.38 s, tracking RMS 0.97 → 0.94 mm. Too much gain loses
the collocation and, with the loop's latency (KKF-Online one tick, plus the prefilter's
~2.25 ms group delay on its deflection estimate, docs/online_filter.md; this block and the
controller one tick each), the loop goes unstable.

The default gains follow a stated rule on the nominal model only (the designer knows the
data sheet, not the robot's errors), :func:`drake_jointest.experiments.feedback.
design_damping_gains` on ``ideal`` with the default estimator in the loop
(``scripts/design_active_damping.py``; its result is recorded in ``DESIGN_DIRECTION`` and
``DESIGN_SCALE_LIMIT``, the default gains are computed from them):

1. per joint group, the others at 0, the largest g on a 0.02 grid at which the whole path
   stays stable (no NaN, no joint's peak velocity error above twice the PD's, settled before
   the end): J1 0.24 (at 0.26 J1's torque drives the 55 Hz J4 mode unstable while moving),
   J2+J3 0.44 (coupled through the off-diagonal inertia; NaN at 0.46), J4-J6 0.96 (J5's
   peak velocity error 2.05x the PD's at 0.98);
2. the groups couple, so along d = (0.24, 0.44, 0.44, 0.96, 0.96, 0.96) the largest stable
   common scale on a 0.05 grid: k_max = 0.80 (J5 2.23x the PD's at 0.85);
3. a gain margin of 2 (6 dB) along d: g = k_max d / 2, rounded down to 0.01.

Default: [0.09, 0.17, 0.17, 0.38, 0.38, 0.38]. The margin is the nominal model's: on the
realistic robot twice the default is not stable by the same test (the TCP has not settled
before the final window; with the -Unc estimator it has). Redo the design when the drives or
the estimator change (``tests/test_feedback.py`` checks the recorded limit against the loop).

q̇_m is the backward difference of the encoder; its sample is delayed by ``delay_ticks``
(the estimator's latency for ``v_estimate``), so that both velocities in δ̂̇ belong to the
same sensor sample. The output is state (one more tick), so the block closes a loop through
the controller's ``torque_correction`` input without an algebraic loop.
"""

import dataclasses as dc
from collections.abc import Sequence

import numpy as np
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem

from drake_jointest.validation import ConfigError, require_nonnegative, require_positive

#: The design behind the default gains (module doc; ``scripts/design_active_damping.py`` on
#: ``ideal`` with the default EstimatorConfig): the per-group limits g_max,G per joint (step
#: 1, on a 0.02 grid), the largest stable common scale of them (step 2, on a
#: ``DESIGN_SCALE_STEP`` grid) and the gain margin (step 3).
DESIGN_DIRECTION = (0.24, 0.44, 0.44, 0.96, 0.96, 0.96)
DESIGN_SCALE_LIMIT = 0.80
DESIGN_SCALE_STEP = 0.05
DESIGN_GAIN_MARGIN = 2.0


def designed_gain(*, direction: Sequence[float] = DESIGN_DIRECTION,
                  scale_limit: float = DESIGN_SCALE_LIMIT,
                  gain_margin: float = DESIGN_GAIN_MARGIN) -> list[float]:
    """Step 3 of the design: g = k_max d / margin, rounded down to 0.01 (rounding down keeps
    at least the margin)."""
    g = scale_limit * np.asarray(direction, dtype=float) / gain_margin
    return (np.floor(g * 100.0 + 1e-9) / 100.0).tolist()


@dc.dataclass
class ActiveDampingConfig:
    """Gains of :class:`ActiveDamping`. Per-joint lists: one entry per joint, or one for all."""

    #: g per joint: the fraction of the PD's K_d put on the estimated deflection rate
    #: (the default: the design rule of the module doc on the nominal model).
    gain: list[float] = dc.field(default_factory=designed_gain)
    #: Symmetric limit of τ_ad per joint [N m at the motor]; empty = none.
    torque_limit: list[float] = dc.field(default_factory=list)

    def validate(self, prefix: str = "active_damping", num_joints: int | None = None) -> None:
        p = f"{prefix}." if prefix else ""
        require_nonnegative(f"{p}gain", self.gain)
        if self.torque_limit:
            require_positive(f"{p}torque_limit", self.torque_limit)
        if num_joints is not None:
            for name in ("gain", "torque_limit"):
                value = getattr(self, name)
                if value and len(value) not in (1, num_joints):
                    raise ConfigError(f"{p}{name} must have 1 or {num_joints} entries, got "
                                      f"{len(value)}")
        if not self.gain:
            raise ConfigError(f"{p}gain must have 1 or one entry per joint, got none")


class ActiveDamping(LeafSystem):
    """τ_ad = g K_d (q̇_m − N q̂̇_l) at the motor (module doc).

    .. pydrake_system::

        name: ActiveDamping
        input_ports:
        - motor_position
        - v_estimate
        output_ports:
        - torque_correction

    ``motor_position`` q_m (n, at the motor), ``v_estimate`` q̂̇_l (n, load side, the
    estimate for the sensor sample ``delay_ticks`` ticks back). ``torque_correction`` (n, at
    the motor) is state, updated every ``time_step``; it is zero until the motor velocity
    of the delayed sample exists.
    """

    def __init__(self, *, config: ActiveDampingConfig, gear_ratio: np.ndarray,
                 kd: np.ndarray, time_step: float, delay_ticks: int = 0):
        super().__init__()
        N = np.asarray(gear_ratio, dtype=float)
        n = N.size
        config.validate("active_damping", num_joints=n)
        require_positive("time_step", time_step)
        require_positive("gear_ratio", N)
        require_positive("kd", kd)
        if np.size(kd) not in (1, n):
            raise ConfigError(f"kd must have 1 or {n} entries (one per joint), got "
                              f"{np.size(kd)}")
        if not (isinstance(delay_ticks, int) and delay_ticks >= 0):
            raise ConfigError(f"delay_ticks must be an integer >= 0, got {delay_ticks!r}")
        g = np.broadcast_to(np.asarray(config.gain, dtype=float), (n,))
        self._c = g * np.asarray(kd, dtype=float)            # g K_d
        self._cN = self._c * N                               # g K_d N
        self._limit = (np.broadcast_to(np.asarray(config.torque_limit, float), (n,)).copy()
                       if config.torque_limit else None)
        self._n = n
        self._depth = delay_ticks + 2                        # q_m samples k .. k-L-1
        self._inv_h = 1.0 / time_step
        self._q_m = self.DeclareVectorInputPort("motor_position", n)
        self._v_l = self.DeclareVectorInputPort("v_estimate", n)
        # State: the q_m history (newest first) and the number of samples seen (capped).
        self._hist_index = self.DeclareDiscreteState(self._depth * n + 1)
        self._tau_index = self.DeclareDiscreteState(n)
        self.DeclareStateOutputPort("torque_correction", self._tau_index)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)

    def _update(self, context: Context, discrete_state) -> None:
        n, depth = self._n, self._depth
        hist = discrete_state.get_mutable_vector(self._hist_index).get_mutable_value()
        hist[n:depth * n] = hist[:(depth - 1) * n].copy()    # shift: newest first
        hist[:n] = self._q_m.Eval(context)
        seen = min(hist[-1] + 1.0, depth)
        hist[-1] = seen
        if seen < depth:
            tau = np.zeros(n)
        else:
            v_m = (hist[(depth - 2) * n:(depth - 1) * n]
                   - hist[(depth - 1) * n:depth * n]) * self._inv_h
            tau = self._c * v_m - self._cN * self._v_l.Eval(context)   # g K_d (q̇_m − N q̂̇_l)
            if self._limit is not None:
                tau = np.clip(tau, -self._limit, self._limit)
        discrete_state.set_value(self._tau_index, tau)


def AddActiveDamping(builder: DiagramBuilder, *, config: ActiveDampingConfig,
                     gear_ratio: np.ndarray, kd: np.ndarray, time_step: float,
                     delay_ticks: int = 0, name: str = "active_damping") -> ActiveDamping:
    """Adds an :class:`ActiveDamping` named ``name`` and returns it."""
    system = builder.AddSystem(ActiveDamping(config=config, gear_ratio=gear_ratio, kd=kd,
                                             time_step=time_step, delay_ticks=delay_ticks))
    system.set_name(name)
    return system
