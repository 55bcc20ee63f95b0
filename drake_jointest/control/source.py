"""A trajectory source that plays a sampled joint trajectory at its own rate."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem

from drake_jointest.control.trajectory import JointTrajectory
from drake_jointest.validation import require_positive

#: Times within this fraction of a step before a tick t_k already give sample k: Drake's
#: periodic events fire at t_k = k·h exactly, where t_k / h may round to just below k.
TICK_TOLERANCE = 1e-6


class JointTrajectorySource(LeafSystem):
    """Outputs the desired load-side sample (q_d, q̇_d, q̈_d) k of a trajectory sampled at
    t_k = k·h, for t in [t_k, t_(k+1)) (the last sample after the end: at rest).

    .. pydrake_system::

        name: JointTrajectorySource
        output_ports:
        - q_desired
        - v_desired
        - a_desired

    A discrete system at the same rate and offset reads sample k at its tick t_k (what a
    periodic hold that loads row k + 1 at t_k holds before that tick's updates). The outputs
    depend on time only (no input, no state): the source may sit in any loop, and it costs
    nothing per step unless a port is evaluated (then one row lookup; Drake's cache keeps the
    value until the time changes). Drake's ``TrajectorySource`` of a zero-order-hold
    ``PiecewisePolynomial`` gives the same values but takes ~35 ms to build for the 5.5 s
    square path (one polynomial segment per sample), more than this system costs in a run.
    """

    def __init__(self, *, trajectory: JointTrajectory):
        super().__init__()
        h = trajectory.time_step
        require_positive("time_step", h)
        n = trajectory.num_joints
        self._h = h
        self._inv_h = 1.0 / h
        # Row k: sample k as [q, v, a].
        self._table = np.ascontiguousarray(
            np.hstack([trajectory.q, trajectory.v, trajectory.a]))
        self._last = len(self._table) - 1
        for i, name in enumerate(("q_desired", "v_desired", "a_desired")):
            block = slice(i * n, (i + 1) * n)
            self.DeclareVectorOutputPort(
                name, n, lambda context, output, block=block: output.SetFromVector(
                    self._row(context)[block]),
                prerequisites_of_calc={self.time_ticket()})

    @property
    def time_step(self) -> float:
        return self._h

    def sample_index(self, t: float) -> int:
        """The sample k the outputs hold at time t: floor(t / h) (with TICK_TOLERANCE),
        clamped to [0, last]."""
        k = math.floor(t * self._inv_h + TICK_TOLERANCE)
        return min(max(k, 0), self._last)

    def _row(self, context: Context) -> np.ndarray:
        return self._table[self.sample_index(context.get_time())]


def AddJointTrajectorySource(builder: DiagramBuilder, *, trajectory: JointTrajectory,
                             name: str = "trajectory") -> JointTrajectorySource:
    """Adds a :class:`JointTrajectorySource` named ``name`` and returns it."""
    source = builder.AddSystem(JointTrajectorySource(trajectory=trajectory))
    source.set_name(name)
    return source
