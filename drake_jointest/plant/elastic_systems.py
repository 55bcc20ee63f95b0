"""The small systems around the elastic plant: drive friction, TCP wrench, ground truth."""

import numpy as np
from pydrake.common.value import Value
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_jointest.plant.coordinates import ElasticCoordinates
from drake_jointest.plant.drives import DriveParameters


class DriveFriction(LeafSystem):
    """Load-side viscous damping and both Coulomb frictions of eq. (1)-(2) as generalized
    forces on the elastic plant (motor viscous damping and D_J are joint damping instead,
    which Drake's discrete solver treats implicitly).

    .. pydrake_system::

        name: DriveFriction
        input_ports:
        - plant_state
        output_ports:
        - generalized_force

    sgn(·) is smoothed as tanh(·/v_s) with v_s = ``friction_velocity_scale`` a *link-side*
    velocity: the load side uses tanh(q̇_l/v_s), the motor side tanh(q̇_m/(N v_s)) =
    tanh(θ̇/v_s). The forces are explicit (evaluated at the step's start state), so the slope
    at zero, F_c/v_s, acts like an explicit damper; ``modes.discrete_step_spectral_radius``
    checks it. The output feeds through from ``plant_state`` on purpose: it is a force law
    of the plant (the plant's state output does not depend on its force inputs), not an
    estimator stage, and a state output would delay the friction by one step.
    """

    def __init__(self, *, coordinates: ElasticCoordinates, drives: DriveParameters,
                 friction_velocity_scale: float):
        super().__init__()
        c, p = coordinates, drives.arrays()
        self._nq, self._im, self._ie = c.num_positions, c.motor_index, c.elastic_index
        self._D_l, self._F_lc = p["load_damping"], p["load_coulomb"]
        self._NF_mc = p["gear_ratio"] * p["motor_coulomb"]
        self._inv_v_s = 1.0 / friction_velocity_scale
        self._state = self.DeclareVectorInputPort("plant_state", 2 * c.num_positions)
        self.DeclareVectorOutputPort("generalized_force", c.num_positions, self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        v = self._state.Eval(context)[self._nq:]
        theta_dot = v[self._im]
        v_l = theta_dot + v[self._ie]
        # eq. (1): D_l q̇_l + F_lc sgn(q̇_l) moved to the right-hand side, acting on q_l.
        tau_l = -self._D_l * v_l - self._F_lc * np.tanh(v_l * self._inv_v_s)
        # eq. (2) times N, in θ = q_m/N: the motor friction N F_mc sgn(q̇_m) acts on θ.
        tau_theta = -self._NF_mc * np.tanh(theta_dot * self._inv_v_s)
        f = output.get_mutable_value()
        f[self._im] = tau_l + tau_theta  # q_l = θ + δ: τ_l acts on θ and δ alike
        f[self._ie] = tau_l


class TcpWrench(LeafSystem):
    """Turns F_T_W = [torque (3); force (3)] in world, applied at the TCP frame's origin,
    into the plant's ``applied_spatial_force`` list (the f_ext of eq. 1). An unconnected
    input means no force.

    .. pydrake_system::

        name: TcpWrench
        input_ports:
        - F_T_W
        output_ports:
        - applied_spatial_force
    """

    def __init__(self, *, body_index, p_BoTo_B: np.ndarray):
        super().__init__()
        self._body_index = body_index
        self._p_BoTo_B = np.asarray(p_BoTo_B, dtype=float).copy()
        self._wrench = self.DeclareVectorInputPort("F_T_W", 6)
        self.DeclareAbstractOutputPort(
            "applied_spatial_force", lambda: Value[list[ExternallyAppliedSpatialForce]](),
            self._calc)

    def _calc(self, context, output) -> None:
        if not self._wrench.HasValue(context):
            output.set_value([])
            return
        F = self._wrench.Eval(context)
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._body_index
        force.p_BoBq_B = self._p_BoTo_B
        force.F_Bq_W = SpatialForce(tau=F[:3], f=F[3:])
        output.set_value([force])


class ElasticRobotTruth(LeafSystem):
    """Ground truth of the simulated robot, sampled once per plant step.

    .. pydrake_system::

        name: ElasticRobotTruth
        input_ports:
        - plant_state
        - generalized_acceleration
        output_ports:
        - q_load
        - v_load
        - a_load
        - q_motor
        - v_motor
        - tcp_pose
        - tcp_velocity
        - tcp_acceleration

    A periodic update at the plant's step with zero offset (the clock of a sensor
    ZeroOrderHold at the plant rate) samples the plant's [q; v; v̇] into the discrete state;
    every output is computed from that state only (no feedthrough), so an output at time t
    holds the plant values a sensor sampled at the last tick. ``a_load`` comes from the plant's
    ``generalized_acceleration``, (v[n+1] − v[n]) / h of the step. ``tcp_pose`` is
    [p_WT (3); quaternion w, x, y, z of R_WT (4)], ``tcp_velocity`` [v_WT_W; w_WT_W],
    ``tcp_acceleration`` [a_WT_W; alpha_WT_W] (translation first, unlike Drake's spatial
    vectors), with V_WT = J_T v and A_WT = J_T v̇ + J̇_T v on a private context of the plant.
    The TCP kinematics are computed only when a TCP port is evaluated (about 15 µs, shared by
    the three ports); the per-step update itself is a copy.
    """

    _NAMES = ("q_load", "v_load", "a_load", "q_motor", "v_motor",
              "tcp_pose", "tcp_velocity", "tcp_acceleration")

    def __init__(self, *, plant: MultibodyPlant, coordinates: ElasticCoordinates,
                 tcp_frame: Frame, period: float):
        super().__init__()
        c = coordinates
        self._plant, self._tcp, self._world = plant, tcp_frame, plant.world_frame()
        self._plant_context = plant.CreateDefaultContext()
        self._nq = nq = c.num_positions
        n = c.num_joints
        self._state = self.DeclareVectorInputPort("plant_state", 2 * nq)
        self._vdot = self.DeclareVectorInputPort("generalized_acceleration", nq)
        self._xd = self.DeclareDiscreteState(3 * nq)  # [q; v; v̇] of the plant
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        # Rows of [q; v; v̇] giving q_l = θ + δ, v_l, a_l, q_m = N θ, q̇_m = N θ̇.
        rows = np.arange(n)
        for k, (name, block, gain_m, gain_e) in enumerate((
                ("q_load", 0, 1.0, 1.0), ("v_load", 1, 1.0, 1.0), ("a_load", 2, 1.0, 1.0),
                ("q_motor", 0, c.gear_ratio, 0.0), ("v_motor", 1, c.gear_ratio, 0.0))):
            S = np.zeros((n, 3 * nq))
            S[rows, block * nq + c.motor_index] = gain_m
            S[rows, block * nq + c.elastic_index] += gain_e
            # Like DeclareStateOutputPort: state only, no feedthrough.
            self.DeclareVectorOutputPort(
                name, n, lambda context, output, S=S: output.SetFromVector(
                    S @ context.get_discrete_state(self._xd).value()),
                prerequisites_of_calc={self.xd_ticket()})
        for k, (name, size) in enumerate((("tcp_pose", 7), ("tcp_velocity", 6),
                                          ("tcp_acceleration", 6))):
            self.DeclareVectorOutputPort(
                name, size, lambda context, output, k=k: output.SetFromVector(
                    self._tcp_values(context)[k]),
                prerequisites_of_calc={self.xd_ticket()})
        self._memo_key = None
        self._memo = None

    def _update(self, context, discrete_state) -> None:
        discrete_state.set_value(self._xd, np.concatenate([self._state.Eval(context),
                                                           self._vdot.Eval(context)]))

    def _tcp_values(self, context):
        """(tcp_pose, tcp_velocity, tcp_acceleration) of the sampled state, memoized so the
        three ports share one kinematics evaluation."""
        xd = context.get_discrete_state(self._xd).value()
        if self._memo_key is not None and np.array_equal(xd, self._memo_key):
            return self._memo
        nq = self._nq
        plant, pc, T, W = self._plant, self._plant_context, self._tcp, self._world
        plant.SetPositionsAndVelocities(pc, xd[:2 * nq])
        X_WT = T.CalcPoseInWorld(pc)
        J_T = plant.CalcJacobianSpatialVelocity(pc, JacobianWrtVariable.kV, T, _ORIGIN, W, W)
        bias = plant.CalcBiasSpatialAcceleration(pc, JacobianWrtVariable.kV, T, _ORIGIN, W, W)
        V_WT = J_T @ xd[nq:2 * nq]                  # [w_WT_W; v_WT_W]
        A_WT = J_T @ xd[2 * nq:] + bias.get_coeffs()  # [alpha_WT_W; a_WT_W]
        self._memo_key = xd.copy()
        self._memo = (
            np.concatenate([X_WT.translation(), X_WT.rotation().ToQuaternion().wxyz()]),
            V_WT[_SWAP], A_WT[_SWAP])
        return self._memo


_ORIGIN = np.zeros(3)
_SWAP = np.array([3, 4, 5, 0, 1, 2])  # Drake's [rotational; translational] -> ours
