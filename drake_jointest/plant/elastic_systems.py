"""The small systems around the elastic plant: drive friction (nominal, or the true robot's
drive force law), TCP wrench, ground truth."""

import numpy as np
from pydrake.common.value import Value
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce, MultibodyPlant
from pydrake.multibody.tree import Frame, JacobianWrtVariable, RevoluteJoint
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_jointest.jit import kernel
from drake_jointest.plant.coordinates import ElasticCoordinates
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.plant.errors import ReducerLaw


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
        nq = c.num_positions
        # Index maps as slices where they are evenly spaced (views, no gather per step); the
        # coefficients carry their sign, -D_l and -N F_mc (the same products as -(D_l) v).
        self._v = slice(nq, 2 * nq)
        self._im, self._ie = _as_slice(c.motor_index), _as_slice(c.elastic_index)
        self._neg_D_l, self._F_lc = -p["load_damping"], p["load_coulomb"]
        self._neg_NF_mc = -(p["gear_ratio"] * p["motor_coulomb"])
        self._inv_v_s = 1.0 / friction_velocity_scale
        # Other coordinates (a compliant base) get no force; the output is not zeroed.
        self._extra = c.extra_index if c.extra_index.size else None
        self._state = self.DeclareVectorInputPort("plant_state", 2 * nq)
        self.DeclareVectorOutputPort("generalized_force", nq, self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        v = self._state.Eval(context)[self._v]
        theta_dot = v[self._im]
        v_l = theta_dot + v[self._ie]
        # eq. (1): D_l q̇_l + F_lc sgn(q̇_l) moved to the right-hand side, acting on q_l.
        tau_l = self._neg_D_l * v_l - self._F_lc * np.tanh(v_l * self._inv_v_s)
        # eq. (2) times N, in θ = q_m/N: the motor friction N F_mc sgn(q̇_m) acts on θ.
        tau_theta = self._neg_NF_mc * np.tanh(theta_dot * self._inv_v_s)
        f = output.get_mutable_value()
        f[self._im] = tau_l + tau_theta  # q_l = θ + δ: τ_l acts on θ and δ alike
        f[self._ie] = tau_l
        if self._extra is not None:
            f[self._extra] = 0.0


class DriveForces(LeafSystem):
    """The true robot's drive force law as generalized forces on the elastic plant, in one
    vectorized system (the plant's ``applied_generalized_force``): the friction of eq. (1)-(2)
    with the true Stribeck law and position ripple at both sides (see
    ``errors.FrictionErrors``), and the reducer's nonlinearity (``errors.ReducerLaw``: dead
    band, soft zone, Dahl hysteresis) as its difference to the plant's linear RevoluteSpring
    K_J δ. Viscous motor damping and D_J stay joint damping (implicit), as in DriveFriction.

    .. pydrake_system::

        name: DriveForces
        input_ports:
        - plant_state
        output_ports:
        - generalized_force
        - hysteresis_torque

    Per joint, with v_l = θ̇ + δ̇, q_l = θ + δ, q̇_m = N θ̇ (the law of one side:
    m(v, q) = (1 + a cos(q + φ)) [F_c + (F_s − F_c) exp(−(v/v_s)²)]):

        on q_l (θ and δ alike):  τ_l = −D_l v_l − m_l(v_l, q_l) tanh(v_l/v_ε,l)
        on θ:                    τ_θ = −N m_m(q̇_m, q_m) tanh(θ̇/v_ε,m)     (eq. 2 times N)
        on δ:                    τ_δ = K_J δ − τ_s(δ) − z

    with the smoothing velocities v_ε of each side's law (``smoothing_velocity``, link-side
    units; see errors.FrictionErrors).

    The output is discrete state, updated at the plant's step: within a tick the plant
    advances first and this update then reads the advanced state x[k+1] (DRAKE_NOTES.md,
    "Update order"), so the force the plant applies over step k+1 is the law at x[k+1], the
    start of that step: no delay, as with DriveFriction's feedthrough, and the hysteresis
    element z (its memory: z and the last δ) advances in the same update. An initialization
    event evaluates the law at the initial state with the gear friction relaxed (z = 0).
    ``hysteresis_torque`` is z (n).
    """

    def __init__(self, *, coordinates: ElasticCoordinates, motor_law: dict,
                 load_law: dict, reducer: ReducerLaw, period: float):
        super().__init__()
        c = coordinates
        n, nq = c.num_joints, c.num_positions
        self._nq, self._n = nq, n
        N = np.asarray(c.gear_ratio, dtype=float)

        def inverse(v):
            v = np.asarray(v, dtype=float)
            return np.where(np.isinf(v), 0.0, 1.0 / np.where(np.isinf(v), 1.0, v))

        H = reducer.hysteresis_torque
        rate = np.where(H > 0.0, reducer.hysteresis_stiffness / np.where(H > 0.0, H, 1.0), 0.0)
        # Rows of _DF_*: one coefficient per joint (see _drive_forces_kernel).
        self._P = np.ascontiguousarray(np.vstack([
            load_law["coulomb"], load_law["static"] - load_law["coulomb"],
            inverse(load_law["stribeck_velocity"]), load_law["ripple"],
            load_law["ripple_phase"], load_law["viscous"],
            N * motor_law["coulomb"], N * (motor_law["static"] - motor_law["coulomb"]),
            inverse(motor_law["stribeck_velocity"]), motor_law["ripple"],
            motor_law["ripple_phase"], N,
            reducer.stiffness, reducer.stiffness - reducer.soft_stiffness, reducer.backlash,
            reducer.soft_deflection, H, rate,
            1.0 / load_law["smoothing_velocity"], 1.0 / motor_law["smoothing_velocity"]]))
        self._im = np.ascontiguousarray(c.motor_index, dtype=np.int64)
        self._ie = np.ascontiguousarray(c.elastic_index, dtype=np.int64)
        self._state = self.DeclareVectorInputPort("plant_state", 2 * nq)
        self._force = self.DeclareDiscreteState(nq)
        self._memory = self.DeclareDiscreteState(2 * n)  # [z; δ at the last update]
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclareStateOutputPort("generalized_force", self._force)
        self.DeclareVectorOutputPort(
            "hysteresis_torque", n, lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._memory).value()[:n]),
            prerequisites_of_calc={self.xd_ticket()})

    def _evaluate(self, context, discrete_state, reset: bool) -> None:
        # The kernel writes the new values in place, into views of the update's state.
        _drive_forces_kernel(self._state.Eval(context), self._nq, self._im, self._ie, self._P,
                             discrete_state.get_mutable_value(self._memory),
                             discrete_state.get_mutable_value(self._force), reset)

    def _update(self, context, discrete_state) -> None:
        self._evaluate(context, discrete_state, False)

    def _initialize(self, context, discrete_state) -> None:
        self._evaluate(context, discrete_state, True)

    def law(self, x: np.ndarray, memory: np.ndarray, *, reset: bool = False):
        """(generalized force (nq), new memory (2n)) of the law at plant state ``x`` [q; v]
        from ``memory`` [z; δ_last] (the update's arithmetic, for tests and analysis)."""
        f = np.zeros(self._nq)
        memory = np.array(memory, dtype=float)
        _drive_forces_kernel(np.asarray(x, dtype=float), self._nq, self._im, self._ie, self._P,
                             memory, f, reset)
        return f, memory


@kernel
def _drive_forces_kernel(x, nq, im, ie, P, memory, f, reset):
    """DriveForces' law at plant state x = [q; v]: writes f (nq) and advances memory
    [z (n); δ_last (n)] in place (``reset``: z = 0 and δ_last = δ first). P rows per joint:
    load F_c, F_s − F_c, 1/v_s, a, φ, D_l; motor N F_c, N (F_s − F_c), 1/v_s (at the motor), a,
    φ, N; K_J, K_J − K_0, b, δ_t, H, σ/H; 1/v_ε load, 1/v_ε motor (link-side units)."""
    n = im.size
    f[:] = 0.0
    for i in range(n):
        theta, delta = x[im[i]], x[ie[i]]
        theta_dot = x[nq + im[i]]
        v_l = theta_dot + x[nq + ie[i]]
        # eq. (1): the load-side friction, moved to the right-hand side, acting on q_l.
        m_l = P[0, i] + P[1, i] * np.exp(-(v_l * P[2, i]) ** 2)
        m_l *= 1.0 + P[3, i] * np.cos(theta + delta + P[4, i])
        tau_l = -P[5, i] * v_l - m_l * np.tanh(v_l * P[18, i])
        # eq. (2) times N, in θ = q_m/N: the motor friction at q̇_m = N θ̇, q_m = N θ.
        N = P[11, i]
        m_m = P[6, i] + P[7, i] * np.exp(-(N * theta_dot * P[8, i]) ** 2)
        m_m *= 1.0 + P[9, i] * np.cos(N * theta + P[10, i])
        tau_theta = -m_m * np.tanh(theta_dot * P[19, i])
        # Reducer: K_J δ − τ_s(δ) = K_J clip(δ, ±b) + (K_J − K_0) clip(e, ±δ_t), e = δ − clip.
        b = P[14, i]
        clipped = min(max(delta, -b), b)
        excess = delta - clipped
        soft = min(max(excess, -P[15, i]), P[15, i])
        tau_delta = P[12, i] * clipped + P[13, i] * soft
        # Dahl hysteresis, exact over the deflection change since the last update.
        if reset:
            memory[i] = 0.0
            memory[n + i] = delta
        z = memory[i]
        change = delta - memory[n + i]
        H = P[16, i]
        if H > 0.0 and change != 0.0:
            s = 1.0 if change > 0.0 else -1.0
            z = s * H + (z - s * H) * np.exp(-P[17, i] * abs(change))
        memory[i] = z
        memory[n + i] = delta
        f[im[i]] = tau_l + tau_theta  # q_l = θ + δ: τ_l acts on θ and δ alike
        f[ie[i]] = tau_l + tau_delta - z


def _as_slice(index: np.ndarray):
    """``index`` as an equivalent slice when it is an arithmetic progression, else itself."""
    index = np.asarray(index, dtype=int)
    if index.size >= 2:
        step = int(index[1] - index[0])
        if step > 0 and np.array_equal(index, index[0] + step * np.arange(index.size)):
            return slice(int(index[0]), int(index[-1]) + 1, step)
    if index.size == 1:
        return slice(int(index[0]), int(index[0]) + 1)
    return index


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
        # Depends on the input only: with the input unconnected (the usual case) the list is
        # computed once, not at every plant step.
        self.DeclareAbstractOutputPort(
            "applied_spatial_force", lambda: Value[list[ExternallyAppliedSpatialForce]](),
            self._calc, prerequisites_of_calc={self._wrench.ticket()})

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
    """Ground truth of the simulated robot, from the plant's sample [q; v; v̇].

    .. pydrake_system::

        name: ElasticRobotTruth
        input_ports:
        - sample
        output_ports:
        - q_load
        - v_load
        - a_load
        - q_motor
        - v_motor
        - tcp_pose
        - tcp_velocity
        - tcp_acceleration

    ``sample`` is the plant's state and its ``generalized_acceleration`` stacked
    (:func:`~drake_jointest.plant.elastic.AddElasticRobot` wires them with a C++
    ``Multiplexer``, the robot's ``truth_sample`` port, which the simulation logs). The
    system has no state and no per-step work: the outputs are computed when evaluated (the
    plant's state changes only at its steps, so between steps an output holds the state the
    sensors sampled at the last one; after ``Initialize`` it holds the initial state), and
    :meth:`values` gives all of them for a whole array of logged samples (what
    :mod:`drake_jointest.station.sim_cell` does). No update per step: a Python event at
    every plant step costs its dispatch whether or not anything reads the truth.

    ``a_load`` comes from the plant's ``generalized_acceleration``, (v[n+1] − v[n]) / h of the
    last step (the plant's sampled output). ``tcp_pose`` is [p_WT (3); quaternion w, x, y, z
    of R_WT (4)], ``tcp_velocity`` [v_WT_W; w_WT_W], ``tcp_acceleration`` [a_WT_W;
    alpha_WT_W] (translation first, unlike Drake's spatial vectors), with V_WT = J_T v and
    A_WT = J_T v̇ + J̇_T v on a private context of the plant (:meth:`tcp_values`, about 20 µs
    per sample, shared by the three ports).
    """

    _NAMES = ("q_load", "v_load", "a_load", "q_motor", "v_motor",
              "tcp_pose", "tcp_velocity", "tcp_acceleration")
    JOINT_NAMES = _NAMES[:5]
    TCP_NAMES = _NAMES[5:]

    def __init__(self, *, plant: MultibodyPlant, coordinates: ElasticCoordinates,
                 tcp_frame: Frame):
        super().__init__()
        c = coordinates
        self._plant, self._tcp, self._world = plant, tcp_frame, plant.world_frame()
        self._plant_context = plant.CreateDefaultContext()
        self._nq = nq = c.num_positions
        n = c.num_joints
        self._sample = self.DeclareVectorInputPort("sample", 3 * nq)  # [q; v; v̇]
        ticket = {self._sample.ticket()}
        # Where in [q; v; v̇] q_l = θ + δ, v_l, a_l, q_m = N θ, q̇_m = N θ̇ are: (θ's index,
        # δ's index, gain on θ, gain on δ), the map of the ports and of values() alike.
        self._gathers = {}
        for name, block, gain_m, gain_e in (
                ("q_load", 0, 1.0, 1.0), ("v_load", 1, 1.0, 1.0), ("a_load", 2, 1.0, 1.0),
                ("q_motor", 0, c.gear_ratio, 0.0), ("v_motor", 1, c.gear_ratio, 0.0)):
            gather = (block * nq + c.motor_index, block * nq + c.elastic_index, gain_m, gain_e)
            self._gathers[name] = gather
            self.DeclareVectorOutputPort(
                name, n, lambda context, output, g=gather: output.SetFromVector(
                    _joint_map(self._sample.Eval(context), g)), prerequisites_of_calc=ticket)
        for k, (name, size) in enumerate(zip(self.TCP_NAMES, (7, 6, 6))):
            self.DeclareVectorOutputPort(
                name, size, lambda context, output, k=k: output.SetFromVector(
                    self._memo_tcp_values(context)[k]),
                prerequisites_of_calc=ticket)
        self._memo_key = None
        self._memo = None
        self._batch = _SerialChainTcp.FromPlant(plant, tcp_frame)
        if self._batch is not None and not self._batch.agrees_with(self.tcp_values):
            self._batch = None  # not a serial chain in position order: per-sample Drake

    def _memo_tcp_values(self, context):
        """:meth:`tcp_values` of the sample, memoized so the three TCP ports share one
        kinematics evaluation."""
        xd = self._sample.Eval(context)
        if self._memo_key is None or not np.array_equal(xd, self._memo_key):
            self._memo = self.tcp_values(xd)
            self._memo_key = xd.copy()
        return self._memo

    def tcp_values(self, sample: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tcp_pose, tcp_velocity, tcp_acceleration) of one plant sample [q; v; v̇]."""
        nq = self._nq
        plant, pc, T, W = self._plant, self._plant_context, self._tcp, self._world
        plant.SetPositionsAndVelocities(pc, sample[:2 * nq])
        X_WT = T.CalcPoseInWorld(pc)
        J_T = plant.CalcJacobianSpatialVelocity(pc, JacobianWrtVariable.kV, T, _ORIGIN, W, W)
        bias = plant.CalcBiasSpatialAcceleration(pc, JacobianWrtVariable.kV, T, _ORIGIN, W, W)
        V_WT = J_T @ sample[nq:2 * nq]                  # [w_WT_W; v_WT_W]
        A_WT = J_T @ sample[2 * nq:] + bias.get_coeffs()  # [alpha_WT_W; a_WT_W]
        return (np.concatenate([X_WT.translation(), X_WT.rotation().ToQuaternion().wxyz()]),
                V_WT[_SWAP], A_WT[_SWAP])

    def values(self, samples: np.ndarray) -> dict[str, np.ndarray]:
        """Every named output for (T, 3 nq) samples of the ``sample`` input: {name: (T, w)},
        the same numbers the ports give for each sample."""
        samples = np.atleast_2d(np.asarray(samples, dtype=float))
        out = {name: _joint_map(samples, g) for name, g in self._gathers.items()}
        if self._batch is not None:  # vectorized over the samples, equal to ~1e-15
            nq = self._nq
            tcp = self._batch.values(samples[:, :nq], samples[:, nq:2 * nq], samples[:, 2 * nq:])
        else:
            rows = [self.tcp_values(x) for x in samples]
            tcp = [np.array([row[k] for row in rows]).reshape(len(samples), -1)
                   for k in range(3)]
        out.update(zip(self.TCP_NAMES, tcp))
        return out


def _joint_map(x: np.ndarray, gather) -> np.ndarray:
    """θ + δ (gain on δ non-zero) or N θ of sample(s) x [..., 3 nq] (ElasticRobotTruth's
    ``gather``): two terms per joint, a gather rather than a matrix product (no BLAS call,
    whose threads made a (T, 36) product take 40 ms on a loaded machine)."""
    im, ie, gain_m, gain_e = gather
    theta = x[..., im]
    return theta + x[..., ie] if gain_e else gain_m * theta


def _skew(w: np.ndarray) -> np.ndarray:
    """[w]_x for w of shape (3,)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (T, 4) [w, x, y, z] of rotation matrices R (T, 3, 3), with w >= 0 like
    Drake's RotationMatrix.ToQuaternion (Shepperd's method: the largest of 4w², 4x², 4y², 4z²
    is taken from the diagonal, the rest from the off-diagonal sums, for accuracy)."""
    d0, d1, d2 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    squares = np.stack([1 + d0 + d1 + d2, 1 + d0 - d1 - d2, 1 - d0 + d1 - d2,
                        1 - d0 - d1 + d2], axis=1)          # 4w², 4x², 4y², 4z²
    pick = np.argmax(squares, axis=1)
    r = np.sqrt(np.maximum(squares[np.arange(len(R)), pick], 0.0))  # 2|component|
    s21, s12 = R[:, 2, 1] - R[:, 1, 2], R[:, 2, 1] + R[:, 1, 2]     # 4wx, 4yz
    s02, s20 = R[:, 0, 2] - R[:, 2, 0], R[:, 0, 2] + R[:, 2, 0]     # 4wy, 4xz
    s10, s01 = R[:, 1, 0] - R[:, 0, 1], R[:, 1, 0] + R[:, 0, 1]     # 4wz, 4xy
    candidates = np.stack([
        np.stack([r * r, s21, s02, s10], axis=1),
        np.stack([s21, r * r, s01, s20], axis=1),
        np.stack([s02, s01, r * r, s12], axis=1),
        np.stack([s10, s20, s12, r * r], axis=1)], axis=1)  # each row = 2 r * q
    q = candidates[np.arange(len(R)), pick] / (2.0 * r)[:, None]
    q /= np.linalg.norm(q, axis=1)[:, None]
    return np.where(q[:, :1] < 0.0, -q, q)


class _SerialChainTcp:
    """TCP pose, velocity and acceleration of a serial chain of revolute joints, vectorized
    over samples: the product of exponentials X_WT(q) = exp(ξ_1 q_1) ... exp(ξ_n q_n) X_WT(0)
    with the joint screws ξ_i (axis ω_i through the point p_i, in world at q = 0), and the
    outward velocity / acceleration recursion over the axis points o_i (all in world):

        w_i = w_(i−1) + ω'_i q̇_i,   α_i = α_(i−1) + ω'_i q̈_i + w_(i−1) × ω'_i q̇_i,
        v_o(i) = v_o(i−1) + w_(i−1) × d,  a_o(i) = a_o(i−1) + α_(i−1) × d + w_(i−1) × (w_(i−1) × d)

    with d = o_i − o_(i−1) and ω'_i, o_i the current axis and axis point of joint i (fixed in
    body i−1). Valid when every joint, in position order, carries all later ones and the TCP
    (checked against Drake at construction by the caller).
    """

    def __init__(self, axes_W, points_W, X_WT0):
        self._axes, self._points = axes_W, points_W
        self._K = [_skew(w) for w in axes_W]
        self._K2 = [K @ K for K in self._K]
        self._R_WT0, self._p_WT0 = X_WT0.rotation().matrix(), X_WT0.translation()

    @staticmethod
    def FromPlant(plant: MultibodyPlant, tcp_frame: Frame):
        """The chain of ``plant``'s joints in position order, or None if some joint is not a
        one-dof revolute joint."""
        joints = [plant.get_joint(i) for i in plant.GetJointIndices()
                  if plant.get_joint(i).num_positions() > 0]
        if sum(j.num_positions() for j in joints) != plant.num_positions() or any(
                not isinstance(j, RevoluteJoint) for j in joints):
            return None
        joints.sort(key=lambda j: j.position_start())
        context = plant.CreateDefaultContext()
        plant.SetPositions(context, np.zeros(plant.num_positions()))
        axes, points = [], []
        for j in joints:
            X_WF = j.frame_on_parent().CalcPoseInWorld(context)
            axes.append(X_WF.rotation() @ j.revolute_axis())
            points.append(X_WF.translation())
        return _SerialChainTcp(axes, points, tcp_frame.CalcPoseInWorld(context))

    def agrees_with(self, reference, tol: float = 1e-10) -> bool:
        """Compares with ``reference(sample)`` (per-sample Drake kinematics) on random
        samples."""
        rng = np.random.default_rng(0)
        nq = len(self._axes)
        x = rng.uniform(-1.0, 1.0, (3, 3 * nq))
        batch = self.values(x[:, :nq], x[:, nq:2 * nq], x[:, 2 * nq:])
        return all(np.allclose(b[k], r, rtol=0.0, atol=tol)
                   for k, row in enumerate(x) for b, r in zip(batch, reference(row)))

    def values(self, q: np.ndarray, v: np.ndarray, vdot: np.ndarray):
        """(tcp_pose (T, 7), tcp_velocity (T, 6), tcp_acceleration (T, 6)) for q, v, v̇ (T, nq),
        in ElasticRobotTruth's layouts."""
        T = q.shape[0]
        R = np.broadcast_to(np.eye(3), (T, 3, 3))  # rotation of exp(ξ_1 q_1) ... so far
        t = np.zeros((T, 3))
        w, alpha, v_o, a_o = (np.zeros((T, 3)) for _ in range(4))
        o_prev = None
        for i in range(len(self._axes)):
            axis = R @ self._axes[i]                          # ω'_i (T, 3)
            o = R @ self._points[i] + t                       # o_i
            if o_prev is not None:
                d = o - o_prev
                a_o = a_o + np.cross(alpha, d) + np.cross(w, np.cross(w, d))
                v_o = v_o + np.cross(w, d)
            alpha = alpha + axis * vdot[:, i:i + 1] + np.cross(w, axis) * v[:, i:i + 1]
            w = w + axis * v[:, i:i + 1]
            # exp(ξ_i q_i): x -> Rot (x − p_i) + p_i, Rot = I + sin q K + (1 − cos q) K².
            s, c = np.sin(q[:, i])[:, None, None], np.cos(q[:, i])[:, None, None]
            Rot = np.eye(3) + s * self._K[i] + (1.0 - c) * self._K2[i]
            t = np.einsum("tij,tj->ti", R, self._points[i] - Rot @ self._points[i]) + t
            R = R @ Rot
            o_prev = o
        R_WT = R @ self._R_WT0
        p_WT = R @ self._p_WT0 + t
        r = p_WT - o_prev
        v_T = v_o + np.cross(w, r)
        a_T = a_o + np.cross(alpha, r) + np.cross(w, np.cross(w, r))
        return (np.hstack([p_WT, _quaternion_wxyz(R_WT)]), np.hstack([v_T, w]),
                np.hstack([a_T, alpha]))


_ORIGIN = np.zeros(3)
_SWAP = np.array([3, 4, 5, 0, 1, 2])  # Drake's [rotational; translational] -> ours
