"""A discrete trajectory source that plays a sampled joint trajectory at its own rate."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem

from drake_jointest.control.trajectory import JointTrajectory
from drake_jointest.validation import require_positive


class JointTrajectorySource(LeafSystem):
    """Holds the desired load-side sample (q_d, q̇_d, q̈_d) of t_k = k·h as discrete state.

    .. pydrake_system::

        name: JointTrajectorySource
        output_ports:
        - q_desired
        - v_desired
        - a_desired

    The state at t = 0 is sample 0; the periodic update at t_k loads sample k + 1, so a
    discrete system at the same rate and offset reads sample k at its tick t_k (updates at one
    tick see the pre-update state). After the last sample it holds the last one (at rest).
    Outputs are state only, so the source may sit in any loop. Per step: one row copy.
    """

    def __init__(self, *, trajectory: JointTrajectory):
        super().__init__()
        h = trajectory.time_step
        require_positive("time_step", h)
        n = trajectory.num_joints
        self._h = h
        # One row per sample: [q, v, a]; an extra copy of the last row for t beyond the end.
        self._table = np.ascontiguousarray(
            np.hstack([trajectory.q, trajectory.v, trajectory.a]))
        self._last = len(self._table) - 1
        self._n = n
        self._q_index = self.DeclareDiscreteState(trajectory.q[0])
        self._v_index = self.DeclareDiscreteState(trajectory.v[0])
        self._a_index = self.DeclareDiscreteState(trajectory.a[0])
        self.DeclareStateOutputPort("q_desired", self._q_index)
        self.DeclareStateOutputPort("v_desired", self._v_index)
        self.DeclareStateOutputPort("a_desired", self._a_index)
        self.DeclarePeriodicDiscreteUpdateEvent(h, 0.0, self._update)

    @property
    def time_step(self) -> float:
        return self._h

    def _update(self, context: Context, discrete_state) -> None:
        k = min(int(round(context.get_time() / self._h)) + 1, self._last)
        row = self._table[k]
        n = self._n
        discrete_state.set_value(self._q_index, row[:n])
        discrete_state.set_value(self._v_index, row[n:2 * n])
        discrete_state.set_value(self._a_index, row[2 * n:])


def AddJointTrajectorySource(builder: DiagramBuilder, *, trajectory: JointTrajectory,
                             name: str = "trajectory") -> JointTrajectorySource:
    """Adds a :class:`JointTrajectorySource` named ``name`` and returns it."""
    source = builder.AddSystem(JointTrajectorySource(trajectory=trajectory))
    source.set_name(name)
    return source
