"""The simulated elastic-joint robot of eq. (1)-(2) (Chen & Tomizuka 2014) in MultibodyPlant.

Each revolute joint of the rigid description becomes, per DRAKE_NOTES.md:

    parent ──(motor joint θ, actuated, damping N²D_m)──▶ massless rotor body
           ──(elastic joint δ, damping D_J, RevoluteSpring K_J)──▶ link

with the two joints coaxial, so q_l = θ + δ and θ = N⁻¹ q_m (``coordinates.py``). The motor
joint's JointActuator carries gear ratio N and rotor inertia J_m, so Drake adds the reflected
inertia N² J_m to the mass-matrix diagonal of θ. Drake's actuation input is the *joint-side*
generalized force (measured: with N = 100 an actuation of 1 N m accelerates θ by 1/M_θθ, the
gear ratio does not scale it), so ``motor_torque`` (τ_m, at the motor) goes through a gain N.
Multiplying eq. (2) by N and writing it in θ gives exactly what the plant integrates:

    N² J_m θ̈ + N² D_m θ̇ + N F_mc sgn(q̇_m) = N τ_m − K_J(θ − q_l) − D_J(θ̇ − q̇_l)

i.e. J_m q̈_m + D_m q̇_m + F_mc sgn(q̇_m) = τ_m − N⁻¹[K_J(N⁻¹q_m − q_l) + D_J(N⁻¹q̇_m − q̇_l)],
which is eq. (2) with the reaction of the reducer that the text conversion of the paper lost
(it prints the right-hand side as τ_m alone; eq. (1) shows the reaction on the link side).

The rigid description's joint limits are not transferred (a limit on q_l = θ + δ is not a
joint limit in these coordinates); the rotor body has no mass (its inertia is J_m via the
actuator, its mass is part of the parent link in the URDF).

The true robot (``RobotConfig.errors``, see ``errors.py``) is this model with drawn errors: the
true drives (K_J, D_J, J_m, friction magnitudes scaled), the torque constant (a gain on the
actuation), kinematic errors (each joint's parent frame moved and turned before the joints are
re-added), a payload welded to the flange, the base on two revolute spring-dampers (an extra
vibration mode) and, where the friction law or the reducer differ from the nominal ones, one
``DriveForces`` system (Stribeck friction with ripple, dead band, soft zone, hysteresis)
instead of ``DriveFriction``. With the default (ideal) errors every system and number is the
nominal model's.
"""

import dataclasses as dc
from typing import Optional

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import DiscreteContactApproximation, MultibodyPlant
from pydrake.multibody.tree import (
    FixedOffsetFrame,
    RevoluteJoint,
    RevoluteSpring,
    RotationalInertia,
    SpatialInertia,
)
from pydrake.systems.framework import DiagramBuilder, InputPort, LeafSystem, OutputPort
from pydrake.systems.primitives import Gain, MatrixGain, Multiplexer

from drake_jointest.plant import modes
from drake_jointest.plant.coordinates import ElasticCoordinates
from drake_jointest.plant.drives import (
    DriveParameters,
    resolve_drives,
)
from drake_jointest.plant.elastic_systems import (
    DriveForces,
    DriveFriction,
    ElasticRobotTruth,
    TcpWrench,
)
from drake_jointest.plant.errors import PlantErrors, ReducerLaw
from drake_jointest.plant.models import model_path
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError, DataError, require_positive

#: Name of the TCP frame every shipped model defines.
TCP_FRAME = "tcp"
#: The tool flange frame a payload is welded to (the TCP frame where a model has none).
FLANGE_FRAME = "tool0"
#: Names of the base joints of a compliant base (rocking about world x, y).
BASE_JOINTS = ("base_tilt_x", "base_tilt_y")


@dc.dataclass
class RobotConfig:
    """The simulated robot: which model, its nominal drives, the true robot's errors, the
    step."""

    #: Model short name (drake_jointest.plant.models.KNOWN_MODELS) or path to a URDF/SDF file.
    model: str = "fanuc_m16ib20"
    #: The *nominal* drive parameters (the estimators' and the controller's model); None uses
    #: the model's shipped drives.yaml. The simulated robot's are :meth:`true_drives`.
    drives: Optional[DriveParameters] = None
    #: Plant discrete step h [s]. Springs are explicit: every elastic mode needs ω·h < 2.
    time_step: float = 1e-3
    #: v_s [rad/s, link side] of the smooth sign tanh(v/v_s) in both Coulomb laws (the motor
    #: side uses q̇_m/(N v_s)). 0.02 rad/s keeps the explicit friction slope F_c/v_s far inside
    #: the stability bound at 1 ms for the shipped models (see DriveFriction).
    friction_velocity_scale: float = 0.02
    #: How the true robot differs from the nominal model; the default is the ideal twin.
    errors: PlantErrors = dc.field(default_factory=PlantErrors)

    def validate(self, prefix: str = "robot") -> None:
        try:
            model_path(self.model)
        except FileNotFoundError as e:
            raise ConfigError(f"{prefix}.model: {e}") from None
        require_positive(f"{prefix}.time_step", self.time_step)
        require_positive(f"{prefix}.friction_velocity_scale", self.friction_velocity_scale)
        if self.drives is not None:
            self.drives.validate_given(f"{prefix}.drives")
        # Per-joint lengths need the joint count: known here with complete drives, else
        # checked by AddElasticRobot against the shipped drives.
        complete = self.drives is not None and self.drives.is_complete
        self.errors.validate(f"{prefix}.errors", self.drives.num_joints if complete else None)

    def resolved_drives(self) -> DriveParameters:
        """The nominal drives: the model's shipped drives.yaml, with the fields ``drives``
        gives in place of its own (:meth:`DriveParameters.over`)."""
        return resolve_drives(self.drives, self.model)

    def true_drives(self) -> DriveParameters:
        """The simulated robot's drives: the nominal ones with ``errors`` applied (K_J, D_J,
        J_m and the friction magnitudes; see PlantErrors.true_drives)."""
        nominal = self.resolved_drives()
        self.errors.validate("robot.errors", nominal.num_joints)
        return self.errors.true_drives(nominal)


@dc.dataclass
class ElasticRobot:
    """Handles to the elastic robot added to a builder by :func:`AddElasticRobot`."""

    plant: MultibodyPlant
    num_joints: int
    #: The drives the plant integrates (the true robot's: RobotConfig.true_drives()).
    drives: DriveParameters
    #: Motor-side joints (coordinate θ = N⁻¹ q_m), actuated.
    motor_joints: list[RevoluteJoint]
    #: Elastic joints (coordinate δ = q_l − θ, the deflection, *not* q_l), with spring K_J.
    link_joints: list[RevoluteJoint]
    #: τ_m (n), motor torque at the motor, before the gear.
    motor_torque_input: InputPort
    #: [torque (3); force (3)] in world on the TCP, at the TCP origin (unconnected: zero).
    f_ext_input: InputPort
    q_load: OutputPort
    v_load: OutputPort
    a_load: OutputPort
    q_motor: OutputPort
    v_motor: OutputPort
    tcp_pose: OutputPort
    tcp_velocity: OutputPort
    tcp_acceleration: OutputPort
    #: Where θ and δ sit in the plant's q and v.
    coordinates: ElasticCoordinates
    #: The ground truth (its outputs are the q_load ... tcp_acceleration ports).
    truth: ElasticRobotTruth
    #: The plant's [q; v; v̇] (3 nq), stacked by a C++ Multiplexer: the truth's input, and
    #: what a simulation logs (ElasticRobotTruth.values maps logged samples).
    truth_sample: OutputPort
    #: q_m = N θ of the plant's current state (n), stateless: what a sensor samples (the
    #: truth's ``q_motor`` is the same value, with the rest of the truth). Feed encoders from
    #: this port so that they sample the same plant state as Drake's accelerometers and
    #: gyroscopes.
    motor_angle: OutputPort
    #: The nominal drives (what estimators and the controller use).
    nominal_drives: Optional[DriveParameters] = None
    #: The errors this robot was built with.
    errors: PlantErrors = dc.field(default_factory=PlantErrors)
    #: The force-law system on the plant's applied generalized force: DriveFriction,
    #: DriveForces (a true friction law or reducer nonlinearity), or None (no friction).
    forces: Optional[LeafSystem] = None
    #: The base joints (rocking about world x, y) of a compliant base; empty: welded base.
    base_joints: list[RevoluteJoint] = dc.field(default_factory=list)
    #: Their spring stiffness k [N m/rad] and damping c [N m s/rad].
    base_stiffness: np.ndarray = dc.field(default_factory=lambda: np.zeros(0))
    base_damping: np.ndarray = dc.field(default_factory=lambda: np.zeros(0))
    #: The reducer's torque-deflection law of the true robot.
    reducer: Optional[ReducerLaw] = None
    #: k_τ,true / k_τ: the motor produces τ_m × this.
    torque_constant_scale: Optional[np.ndarray] = None
    #: The true friction laws (FrictionErrors.law plus ``smoothing_velocity``, link-side
    #: units) of the motor side (values at the motor) and of the load side.
    motor_friction_law: Optional[dict] = None
    load_friction_law: Optional[dict] = None

    def _check(self, name: str, value, *, optional: bool = False, size: int | None = None
               ) -> np.ndarray:
        size = self.num_joints if size is None else size
        if value is None and optional:
            return np.zeros(size)
        a = np.asarray(value, dtype=float).reshape(-1)
        if a.size != size or not np.all(np.isfinite(a)):
            raise DataError(f"{name} must be {size} finite values, got {value!r}")
        return a

    @property
    def _ideal(self) -> bool:
        return self.errors.is_ideal(self.num_joints)

    def static_equilibrium(self, q_load: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q_motor, tau_motor) that hold the arm at rest at ``q_load`` under gravity.

        At rest eq. (1) gives G(q_l) = K_J(N⁻¹q_m − q_l), with G = −τ_g (Drake's
        CalcGravityGeneralizedForces returns τ_g, the gravity force on the right-hand side),
        so q_m = N(q_l − K_J⁻¹ τ_g), and eq. (2) gives τ_m = N⁻¹ K_J(N⁻¹q_m − q_l) = −N⁻¹ τ_g.
        Coulomb terms vanish at zero velocity (smooth sign).

        For the true robot τ_g is the true one (kinematic errors, payload, the base tilted by
        its own static deflection), the deflection inverts the reducer's curve with the teeth
        in contact on the loaded side and the gear friction relaxed (δ = τ_s⁻¹(τ_g), z = 0;
        δ = 0, the middle of the dead band, where τ_g = 0), and ``tau_motor`` is the
        *command*: the motor produces it times the torque-constant scale.
        """
        q_l = self._check("q_load", q_load)
        p = self.drives.arrays()
        if self._ideal:
            context = self.plant.CreateDefaultContext()
            self.plant.SetPositions(context, self.coordinates.pack(q_l, p["gear_ratio"] * q_l))
            tau_g = self.plant.CalcGravityGeneralizedForces(context)[
                self.coordinates.elastic_index]
            q_m = p["gear_ratio"] * (q_l - tau_g / p["joint_stiffness"])  # eq. (1) at rest
            tau_m = -tau_g / p["gear_ratio"]  # eq. (2) at rest
            return q_m, tau_m
        q, tau_g = self._rest_positions(q_l)
        q_m = p["gear_ratio"] * q[self.coordinates.motor_index]
        tau_m = -tau_g / (p["gear_ratio"] * self.torque_constant_scale)
        return q_m, tau_m

    def _rest_positions(self, q_l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plant's q at rest at ``q_l`` and the gravity torque τ_g on the joints there."""
        c = self.coordinates
        context = self.plant.CreateDefaultContext()
        q = c.pack(q_l, c.gear_ratio * q_l)
        if self.base_joints:
            # Base tilt β = τ_g,β(β)/k: a contraction (gravity stiffness ≪ k), a few steps.
            for _ in range(20):
                self.plant.SetPositions(context, q)
                beta = self.plant.CalcGravityGeneralizedForces(context)[c.extra_index] \
                    / self.base_stiffness
                converged = np.allclose(beta, q[c.extra_index], rtol=0.0, atol=1e-16)
                q[c.extra_index] = beta
                if converged:
                    break
        self.plant.SetPositions(context, q)
        tau_g = self.plant.CalcGravityGeneralizedForces(context)[c.elastic_index]
        delta = self.reducer.deflection(tau_g)  # eq. (1) at rest, the true reducer
        q[c.motor_index] = q_l - delta
        q[c.elastic_index] = delta
        return q, tau_g

    def set_state(self, context_of_plant, *, q_load, q_motor, v_load=None,
                  v_motor=None, q_base=None, v_base=None) -> None:
        """Sets the plant state from load- and motor-side values (velocities default 0).

        With a compliant base, ``q_base`` (its tilt about x, y) defaults to the base's static
        deflection with the arm at rest at ``q_load``, ``v_base`` to zero."""
        c = self.coordinates
        q_l = self._check("q_load", q_load)
        q = c.pack(q_l, self._check("q_motor", q_motor))
        v = c.pack(self._check("v_load", v_load, optional=True),
                   self._check("v_motor", v_motor, optional=True))
        if self.base_joints:
            m = len(self.base_joints)
            q[c.extra_index] = (self._rest_positions(q_l)[0][c.extra_index] if q_base is None
                                else self._check("q_base", q_base, size=m))
            v[c.extra_index] = self._check("v_base", v_base, optional=True, size=m)
        self.plant.SetPositionsAndVelocities(context_of_plant, np.concatenate([q, v]))

    def linear_model(self, q_load: Optional[np.ndarray] = None, *,
                     include_hysteresis_stiffness: bool = False) -> modes.LinearElasticModel:
        """M ẍ + (D_implicit + D_explicit) ẋ + K x = 0 of the true plant in its own
        coordinates x = q (θ, δ and the base tilts), at rest at ``q_load`` (default 0),
        gravity stiffness and Coriolis terms neglected: M from the plant, K the springs
        (K_J of the reducer's stiff part, plus the hysteresis element's reversal stiffness
        when asked: the stiffest the explicit step sees), damping as in modes.linearize
        with the friction slopes at zero velocity at the largest ripple."""
        c = self.coordinates
        q_l = np.zeros(self.num_joints) if q_load is None else self._check("q_load", q_load)
        context = self.plant.CreateDefaultContext()
        self.plant.SetPositions(context, self._rest_positions(q_l)[0] if not self._ideal
                                else c.pack(q_l, c.gear_ratio * q_l))
        M = self.plant.CalcMassMatrix(context)
        nq = c.num_positions
        p = self.drives.arrays()
        N = p["gear_ratio"]
        K, D_imp = np.zeros(nq), np.zeros(nq)
        K[c.elastic_index] = p["joint_stiffness"]
        if include_hysteresis_stiffness and self.reducer is not None:
            K[c.elastic_index] += np.where(self.reducer.hysteresis_torque > 0.0,
                                           2.0 * self.reducer.hysteresis_stiffness, 0.0)
        D_imp[c.motor_index] = N**2 * p["motor_damping"]
        D_imp[c.elastic_index] = p["joint_damping"]
        if self.base_joints:
            K[c.extra_index] = self.base_stiffness
            D_imp[c.extra_index] = self.base_damping
        motor, load = self.motor_friction_law, self.load_friction_law
        slope_l = load["viscous"] + (1.0 + load["ripple"]) * load["static"] \
            / load["smoothing_velocity"]
        slope_m = N * (1.0 + motor["ripple"]) * motor["static"] / motor["smoothing_velocity"]
        T_l = c.load_motor_jacobian()[:self.num_joints]  # q_l = T_l q
        D_exp = T_l.T @ np.diag(slope_l) @ T_l
        D_exp[c.motor_index, c.motor_index] += slope_m
        return modes.LinearElasticModel(M=M, K=np.diag(K), D_implicit=np.diag(D_imp),
                                        D_explicit=D_exp)



def _friction_laws(errors: PlantErrors, nominal: DriveParameters, velocity_scale: float
                   ) -> tuple[dict, dict]:
    """(motor law, load law) of the true robot, each FrictionErrors.law with its
    ``smoothing_velocity``."""
    n, p = nominal.num_joints, nominal.arrays()
    laws = []
    for friction, coulomb, viscous in (
            (errors.motor_friction, p["motor_coulomb"], p["motor_damping"]),
            (errors.load_friction, p["load_coulomb"], p["load_damping"])):
        law = friction.law(n, coulomb=coulomb, viscous=viscous)
        law["smoothing_velocity"] = friction.smoothing_velocity(
            n, coulomb=coulomb, velocity_scale=velocity_scale)
        laws.append(law)
    return laws[0], laws[1]


def _add_elastic_joints(plant: MultibodyPlant, model: str, drives: DriveParameters,
                        errors: Optional[PlantErrors] = None,
                        base: Optional[tuple[np.ndarray, np.ndarray]] = None):
    """Replaces each revolute joint of the parsed description by motor joint → rotor →
    elastic joint (before Finalize). Returns (motor_joints, elastic_joints, base_joints) in
    the rigid model's joint order (position order needs a finalized plant: read it from the
    rigid one).

    ``errors`` moves each joint's parent frame (zero offset, link length) and welds the
    payload to the flange; ``base`` = (k, c, axes) replaces the weld of the model's base to
    the world by revolute spring-dampers about the world ``axes`` (0: x, 1: y), in order."""
    rigid = MakeRigidRobot(model)
    joints = [plant.GetJointByName(j.name(), plant.GetModelInstanceByName(
        rigid.plant.GetModelInstanceName(j.model_instance()))) for j in rigid.joints]
    if len(joints) != drives.num_joints:
        raise ConfigError(f"robot.drives has {drives.num_joints} joints but the model has "
                          f"{len(joints)} revolute joints")
    p = drives.arrays()
    # RemoveJoint refuses once a force element exists: remove all, then add the springs.
    specs = [(j.name(), j.model_instance(), j.frame_on_parent(), j.frame_on_child(),
              j.revolute_axis()) for j in joints]
    weld = _base_weld(plant) if base is not None else None
    weld_spec = None if weld is None else (weld.frame_on_parent(), weld.frame_on_child(),
                                           weld.X_FM(), weld.model_instance())
    for joint in joints:
        plant.RemoveJoint(joint)
    if weld is not None:
        plant.RemoveJoint(weld)
    dq, dp = ((np.zeros(len(specs)), np.zeros((len(specs), 3))) if errors is None
              else errors.joint_offsets(len(specs)))
    motor_joints, elastic_joints = [], []
    for i, (name, instance, F, M, axis) in enumerate(specs):
        if dq[i] != 0.0 or np.any(dp[i] != 0.0):
            # The true joint frame: the URDF origin moved by Δp (parent frame) and turned by
            # Δq_0 about the joint axis, so q on the true robot is q + Δq_0 on the nominal.
            X_PF = F.GetFixedPoseInBodyFrame()
            R = X_PF.rotation() @ RotationMatrix(AngleAxis(dq[i], axis / np.linalg.norm(axis)))
            F = plant.AddFrame(FixedOffsetFrame(
                f"{name}_true_parent", F.body().body_frame(),
                RigidTransform(R, X_PF.translation() + dp[i])))
        rotor = plant.AddRigidBody(f"{name}_rotor", instance, SpatialInertia.Zero())
        motor = plant.AddJoint(RevoluteJoint(f"{name}_motor", F, rotor.body_frame(), axis,
                                             damping=p["gear_ratio"][i]**2 * p["motor_damping"][i]))
        elastic = plant.AddJoint(RevoluteJoint(f"{name}_elastic", rotor.body_frame(), M, axis,
                                               damping=p["joint_damping"][i]))
        actuator = plant.AddJointActuator(f"{name}_motor", motor)
        actuator.set_default_gear_ratio(p["gear_ratio"][i])
        actuator.set_default_rotor_inertia(p["motor_inertia"][i])
        motor_joints.append(motor)
        elastic_joints.append(elastic)
    if errors is not None and errors.payload_mass_kg > 0.0:
        _add_payload(plant, errors)
    base_joints = []
    if weld_spec is not None:
        F, M, X_FM, instance = weld_spec
        if not X_FM.IsExactlyIdentity():
            F = plant.AddFrame(FixedOffsetFrame("base_tilt_parent", F, X_FM))
        k, c, axes = base
        # world ─(tilt about x)─▶ massless body ─(tilt about y)─▶ base, for the axes with a
        # mode; a rigid axis keeps the weld's part of the chain.
        frames = [F]
        for axis in axes[:-1]:
            frames.append(plant.AddRigidBody(f"{BASE_JOINTS[axis]}_body", instance,
                                             SpatialInertia.Zero()).body_frame())
        frames.append(M)
        for i, axis in enumerate(axes):
            base_joints.append(plant.AddJoint(RevoluteJoint(
                BASE_JOINTS[axis], frames[i], frames[i + 1], np.eye(3)[axis],
                damping=float(c[i]))))
    for elastic, K in zip(elastic_joints, p["joint_stiffness"]):
        plant.AddForceElement(RevoluteSpring(elastic, 0.0, K))
    for joint, k in zip(base_joints, base[0] if base is not None else ()):
        plant.AddForceElement(RevoluteSpring(joint, 0.0, float(k)))
    return motor_joints, elastic_joints, base_joints


def _base_weld(plant: MultibodyPlant):
    """The weld joint that fixes the model's base to the world."""
    welds = [plant.get_joint(j) for j in plant.GetJointIndices()
             if plant.get_joint(j).type_name() == "weld"
             and plant.get_joint(j).parent_body().index() == plant.world_body().index()]
    if len(welds) != 1:
        raise ConfigError(f"robot.errors.base_frequency_hz needs a model whose base is welded "
                          f"to the world by one joint, found {len(welds)}")
    return welds[0]


def _add_payload(plant: MultibodyPlant, errors: PlantErrors) -> None:
    """Welds the payload body to the flange frame (FLANGE_FRAME, else the TCP frame)."""
    flange = plant.GetFrameByName(FLANGE_FRAME if plant.HasFrameNamed(FLANGE_FRAME)
                                  else TCP_FRAME)
    I = errors.payload_inertia_kgm2 or [0.0, 0.0, 0.0]
    body = plant.AddRigidBody("payload", flange.body().model_instance(),
                              SpatialInertia.MakeFromCentralInertia(
                                  errors.payload_mass_kg, np.zeros(3),
                                  RotationalInertia(*I)))
    plant.WeldFrames(flange, body.body_frame(),
                     RigidTransform(np.asarray(errors.payload_com_m, dtype=float)))


def _populate(plant: MultibodyPlant, config: RobotConfig, drives: DriveParameters,
              errors: PlantErrors, base):
    """Parses the model into ``plant`` and makes it the (true) elastic robot."""
    Parser(plant).AddModels(str(model_path(config.model)))
    return _add_elastic_joints(plant, config.model, drives,
                               errors=None if errors.is_ideal(drives.num_joints) else errors,
                               base=base)


def _base_inertia(config: RobotConfig, drives: DriveParameters, errors: PlantErrors,
                  axes: list[int]) -> np.ndarray:
    """I_axis about the base axes of the true robot at home (q = 0), joints locked: the
    diagonal of the mass matrix at the base coordinates (the rotors' reflected inertia sits on
    the motor coordinates only), from a scratch plant."""
    scratch = MultibodyPlant(config.time_step)
    m = len(axes)
    _, _, base_joints = _populate(scratch, config, drives, errors,
                                  base=(np.ones(m), np.zeros(m), axes))
    scratch.Finalize()
    M = scratch.CalcMassMatrix(scratch.CreateDefaultContext())
    index = [j.velocity_start() for j in base_joints]
    I_axis = M[index, index]
    # The inertia a base axis has with every other coordinate free (its Schur complement):
    # a base axis (nearly) coaxial with a joint behind a massless base link has almost none,
    # a rocking mode of the base link alone, far above what the step can integrate.
    I_free = np.empty(len(index))
    for i, b in enumerate(index):
        o = [j for j in range(M.shape[0]) if j != b]
        I_free[i] = M[b, b] - M[b, o] @ np.linalg.pinv(M[np.ix_(o, o)]) @ M[o, b]
    bad = ~(I_axis > 1e-9) | ~(I_free > 1e-4 * I_axis)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ConfigError(
            f"robot.errors.base_frequency_hz = {errors.base_frequency_hz!r}: the base of "
            f"{config.model!r} has (almost) no inertia of its own about world "
            f"{'xy'[axes[i]]} ({I_free[i]:.3g} kg m^2 with the joints free, {I_axis[i]:.3g} "
            f"locked: a massless base link coaxial with a joint?); set that axis's frequency "
            f"to 0")
    return I_axis


def _check_step(plant: MultibodyPlant, coordinates: ElasticCoordinates, config: RobotConfig,
                drives: DriveParameters) -> None:
    """Refuses a time step at which the linearized discrete step at q_l = 0 is unstable."""
    context = plant.CreateDefaultContext()
    M = plant.CalcMassMatrix(context)
    # The link-side inertia seen by q_l with θ held: the δ-block of M (q_l = θ + δ).
    ie = coordinates.elastic_index
    M_l = M[np.ix_(ie, ie)]
    lin = modes.linearize(M_l, drives, friction_velocity_scale=config.friction_velocity_scale)
    rho = modes.discrete_step_spectral_radius(lin, config.time_step)
    if rho > 1.0 + 1e-6:
        f_max = modes.free_motor_frequencies(M_l, drives).max()
        raise ConfigError(
            f"robot.time_step = {config.time_step!r} is unstable for these drives (spectral "
            f"radius {rho:.6f} > 1; highest elastic mode {f_max:.1f} Hz, ω·h = "
            f"{2 * np.pi * f_max * config.time_step:.2f}, or the explicit friction slope "
            f"F_c/v_s with robot.friction_velocity_scale = {config.friction_velocity_scale!r})")


def _check_true_step(robot: ElasticRobot, config: RobotConfig) -> None:
    """The same check for the true robot, in the plant's own coordinates (base modes, the
    hysteresis element's reversal stiffness and the Stribeck peak included)."""
    lin = robot.linear_model(include_hysteresis_stiffness=True)
    rho = modes.discrete_step_spectral_radius(lin, config.time_step)
    if rho > 1.0 + 1e-6:
        f_max = modes.undamped_frequencies(lin).max()
        raise ConfigError(
            f"robot.time_step = {config.time_step!r} is unstable for the true robot of "
            f"robot.errors (spectral radius {rho:.6f} > 1; highest mode {f_max:.1f} Hz, "
            f"ω·h = {2 * np.pi * f_max * config.time_step:.2f}, or the explicit friction "
            f"slope F_s/v_s with robot.friction_velocity_scale = "
            f"{config.friction_velocity_scale!r})")


def AddElasticRobot(builder: DiagramBuilder, *, config: RobotConfig, scene_graph=None,
                    name: str = "robot") -> ElasticRobot:
    """Adds the elastic-joint robot of ``config`` to ``builder`` and returns its handles: the
    *true* robot, the nominal model with ``config.errors`` applied (module docstring).

    Adds the plant ``{name}_plant`` (discrete, SAP, gravity on), the gain ``{name}_gear``
    (τ_m → N k_τ,scale τ_m on the actuation port), ``{name}_motor_angle`` (MatrixGain,
    q_m = N θ of the plant state), ``{name}_friction`` (DriveFriction, only when some
    D_l, F_lc or F_mc is non-zero; DriveForces instead when the errors change the friction
    law or the reducer), ``{name}_tcp_wrench`` (TcpWrench), ``{name}_truth_sample``
    (Multiplexer of the plant's state and generalized acceleration) and ``{name}_truth``
    (ElasticRobotTruth). With ``scene_graph`` (already in ``builder``) the plant registers its
    geometry (the model's visuals) and is connected to it.
    """
    config.validate("robot")
    nominal = config.resolved_drives()
    nominal.validate("robot.drives")
    errors = config.errors
    n = nominal.num_joints
    errors.validate("robot.errors", n)
    ideal = errors.is_ideal(n)
    drives = nominal if ideal else errors.true_drives(nominal)
    base = None
    if errors.has_base_mode():
        axes = [i for i, f in enumerate(errors.base_frequency_hz) if f > 0.0]
        I_axis = _base_inertia(config, drives, errors, axes)
        k = (2.0 * np.pi * np.asarray(errors.base_frequency_hz)[axes]) ** 2 * I_axis
        zeta = np.asarray(errors.base_damping_ratio or [0.0, 0.0], dtype=float)[axes]
        base = (k, 2.0 * zeta * np.sqrt(k * I_axis), axes)
    plant = MultibodyPlant(config.time_step)
    plant.set_name(f"{name}_plant")
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kSap)
    builder.AddSystem(plant)
    if scene_graph is not None:
        plant.RegisterAsSourceForSceneGraph(scene_graph)
    motor_joints, elastic_joints, base_joints = _populate(plant, config, drives, errors, base)
    plant.Finalize()
    if scene_graph is not None:
        builder.Connect(plant.get_geometry_pose_output_port(),
                        scene_graph.get_source_pose_port(plant.get_source_id()))
        builder.Connect(scene_graph.get_query_output_port(),
                        plant.get_geometry_query_input_port())

    p = drives.arrays()
    coordinates = ElasticCoordinates(
        motor_index=np.array([j.position_start() for j in motor_joints]),
        elastic_index=np.array([j.position_start() for j in elastic_joints]),
        gear_ratio=p["gear_ratio"], num_positions=plant.num_positions(),
        extra_index=np.array([j.position_start() for j in base_joints], dtype=int))
    if ideal:
        _check_step(plant, coordinates, config, drives)

    k_tau = errors.torque_constant(n)
    # u = N τ_m: the joint-side actuation of the commanded motor torque; the true motor
    # produces k_τ,true/k_τ times the command (the current loop uses the nominal k_τ).
    gear = builder.AddNamedSystem(f"{name}_gear", Gain(
        p["gear_ratio"] if np.all(k_tau == 1.0) else p["gear_ratio"] * k_tau))
    builder.Connect(gear.get_output_port(), plant.get_actuation_input_port())
    reducer = errors.reducer(p["joint_stiffness"])
    motor_law, load_law = _friction_laws(errors, nominal, config.friction_velocity_scale)
    true_law = (not errors.motor_friction.is_nominal(n) or not errors.load_friction.is_nominal(n)
                or not reducer.is_linear or reducer.has_hysteresis)
    forces = None
    if true_law:
        forces = builder.AddNamedSystem(f"{name}_friction", DriveForces(
            coordinates=coordinates, motor_law=motor_law, load_law=load_law, reducer=reducer,
            period=config.time_step))
    elif np.any(p["load_damping"] > 0) or np.any(p["load_coulomb"] > 0) or np.any(
            p["motor_coulomb"] > 0):
        forces = builder.AddNamedSystem(f"{name}_friction", DriveFriction(
            coordinates=coordinates, drives=drives,
            friction_velocity_scale=config.friction_velocity_scale))
    if forces is not None:
        builder.Connect(plant.get_state_output_port(), forces.get_input_port())
        builder.Connect(forces.GetOutputPort("generalized_force"),
                        plant.get_applied_generalized_force_input_port())

    tcp = plant.GetFrameByName(TCP_FRAME)
    X_BT = tcp.GetFixedPoseInBodyFrame()
    wrench = builder.AddNamedSystem(f"{name}_tcp_wrench", TcpWrench(
        body_index=tcp.body().index(), p_BoTo_B=X_BT.translation()))
    builder.Connect(wrench.get_output_port(), plant.get_applied_spatial_force_input_port())

    # [q; v; v̇] of the plant, stacked in C++: what the simulation logs and the truth maps.
    nq = plant.num_positions()
    sample = builder.AddNamedSystem(f"{name}_truth_sample", Multiplexer([2 * nq, nq]))
    builder.Connect(plant.get_state_output_port(), sample.get_input_port(0))
    builder.Connect(plant.get_generalized_acceleration_output_port(), sample.get_input_port(1))
    truth = builder.AddNamedSystem(f"{name}_truth", ElasticRobotTruth(
        plant=plant, coordinates=coordinates, tcp_frame=tcp))
    builder.Connect(sample.get_output_port(), truth.GetInputPort("sample"))

    S = np.zeros((coordinates.num_joints, 2 * coordinates.num_positions))
    S[np.arange(coordinates.num_joints), coordinates.motor_index] = coordinates.gear_ratio
    motor_angle = builder.AddNamedSystem(f"{name}_motor_angle", MatrixGain(S))  # q_m = N θ
    builder.Connect(plant.get_state_output_port(), motor_angle.get_input_port())

    robot = ElasticRobot(
        plant=plant, num_joints=len(motor_joints), drives=drives, motor_joints=motor_joints,
        link_joints=elastic_joints, motor_torque_input=gear.get_input_port(),
        f_ext_input=wrench.get_input_port(),
        **{port: truth.GetOutputPort(port) for port in ElasticRobotTruth._NAMES},
        coordinates=coordinates, truth=truth, truth_sample=sample.get_output_port(),
        motor_angle=motor_angle.get_output_port(),
        nominal_drives=nominal, errors=errors, forces=forces, base_joints=base_joints,
        base_stiffness=np.zeros(0) if base is None else base[0],
        base_damping=np.zeros(0) if base is None else base[1], reducer=reducer,
        torque_constant_scale=k_tau, motor_friction_law=motor_law, load_friction_law=load_law)
    if not ideal:
        _check_true_step(robot, config)
    return robot
