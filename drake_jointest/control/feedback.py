"""Active damping of the joint elasticity from the load-side velocity estimate (KKF-Online).

A motor torque on the estimated deflection rate δ̂̇ = N⁻¹q̇_m − q̂̇_l, scaled per joint by the
position loop's own derivative gain K_d:

    τ_ad = g K_d N (N⁻¹q̇_m − q̂̇_l) = g K_d (q̇_m − N q̂̇_l)

Added to the PD's K_d (N q̇_d − q̇_m) it reads K_d (N q̇_d − [(1 − g) q̇_m + g N q̂̇_l]): the
derivative action acts on a blend of motor and (estimated) link velocity, g = 0 being the
motor-side PD and g = 1 a PD on the link velocity. The sign, from the linearised two-mass
model of each joint (rotor N²J_m under the PD, link M_ii on K_J, D_J; see
drake_jointest.control.ilc): the collocated motor-velocity damping of the PD "locks" the rotor,
so the link rings on the spring against a nearly fixed rotor (the locked-motor mode, 11-19 Hz
for the FANUC on the square, near the 10 Hz position loop); moving part of the damping onto
the link velocity (g > 0) lets the rotor yield to the link and puts damping on the link
motion itself. Too much (g → 1) loses the collocation and, with the estimator's latency, the
loop goes unstable: the model's least-damped mode gains damping up to g ≈ 0.2-0.3 with
1 ms latency and loses it beyond 0.5, so the default is moderate and per joint. Measured on the
FANUC square path (KKF-Online latency 4 ticks + 2 ticks through this block and the
controller): J1, which makes the Y motion and most of the residual vibration, takes g = 0.4
(0.5 goes unstable); J2 and J3 go unstable at g = 0.3 alone (they couple through the
off-diagonal inertia), so they get 0.1; the wrist modes (50-110 Hz) are too fast for a loop
with ~6 ms latency and get 0. Default: [0.3, 0.1, 0.1, 0, 0, 0].

q̇_m is the backward difference of the encoder; its sample is delayed by ``delay_ticks``
(the estimator's latency for ``v_estimate``), so that both velocities in δ̂̇ belong to the
same sensor sample. The output is state (one more tick), so the block closes a loop through
the controller's ``torque_correction`` input without an algebraic loop.
"""

import dataclasses as dc

import numpy as np
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem

from drake_jointest.validation import (ConfigError, require_nonnegative, require_positive)


@dc.dataclass
class ActiveDampingConfig:
    """Gains of :class:`ActiveDamping`. Per-joint lists: one entry per joint, or one for all."""

    #: g per joint: the fraction of the PD's K_d put on the estimated deflection rate.
    gain: list[float] = dc.field(
        default_factory=lambda: [0.3, 0.1, 0.1, 0.0, 0.0, 0.0])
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
