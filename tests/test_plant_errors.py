"""Plant-side errors: the true robot is the nominal model plus drawn errors.

Each test compares the simulated true plant with something computed another way: analytic
statics and vibration, an independently edited URDF, an independent implementation of the
force law, the reference trajectories of the plant before the errors existed
(tests/data/plant_reference.npz, made by ``python tests/test_plant_errors.py OUT.npz`` from
the plant without errors).
"""

import dataclasses as dc
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Sine

from drake_jointest.config import dump_config, load_config
from drake_jointest.plant import modes
from drake_jointest.plant.drives import DriveParameters, load_drive_parameters
from drake_jointest.plant.elastic import AddElasticRobot, RobotConfig
from drake_jointest.plant.elastic_systems import DriveForces, DriveFriction
from drake_jointest.plant.errors import (
    ARCMIN,
    FrictionErrors,
    PlantErrorDistribution,
    PlantErrors,
    draw_plant_errors,
    realistic_plant_errors,
    truth_record,
)
from drake_jointest.plant.models import MODELS_DIR, model_path
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError

REFERENCE = Path(__file__).parent / "data" / "plant_reference.npz"
SINGLE_JOINT = str(MODELS_DIR / "single_joint" / "single_joint.urdf")
SQUARE_POSTURE = np.array([0.0, 0.3, -0.3, 0.0, -1.27, 0.0])
#: The reference runs: model -> (q_l at rest, torque step added to the holding torque).
REFERENCE_CASES = {
    "fanuc_m16ib20": (np.array([0.2, 0.3, -0.3, 0.4, -1.27, 0.5]),
                      np.array([2.0, -3.0, 1.5, 0.2, -0.3, 0.1])),
    "planar_2link": (np.array([0.4, -0.7]), np.array([0.3, -0.2])),
}


def build(config, tau=None, wrench_source=None, torque_source=None):
    """Robot + constant motor torque (or ``torque_source``) (+ a TCP wrench source); returns
    robot, simulator, plant context."""
    builder = DiagramBuilder()
    robot = AddElasticRobot(builder, config=config)
    if torque_source is None:
        tau = np.zeros(robot.num_joints) if tau is None else tau
        torque_source = ConstantVectorSource(np.asarray(tau, dtype=float))
    builder.Connect(builder.AddSystem(torque_source).get_output_port(0),
                    robot.motor_torque_input)
    if wrench_source is not None:
        builder.Connect(builder.AddSystem(wrench_source).get_output_port(0), robot.f_ext_input)
    simulator = Simulator(builder.Build())
    return robot, simulator, robot.plant.GetMyContextFromRoot(simulator.get_mutable_context())


def reference_drives(model):
    """The nominal drives the reference was made with (stored beside it, so that a change of
    the shipped drives.yaml does not change the reference)."""
    return DriveParameters(**json.loads(str(np.load(REFERENCE)["drives"]))[model])


def reference_trajectory(model, config=None, steps=200):
    """Plant state and TCP pose per step after a torque step from rest (the reference run)."""
    q_l, dtau = REFERENCE_CASES[model]
    config = RobotConfig(model=model, drives=reference_drives(model)) if config is None \
        else config
    builder = DiagramBuilder()
    robot = AddElasticRobot(builder, config=config)
    q_m, tau_m = robot.static_equilibrium(q_l)
    source = builder.AddSystem(ConstantVectorSource(tau_m + dtau))
    builder.Connect(source.get_output_port(), robot.motor_torque_input)
    simulator = Simulator(builder.Build())
    context = robot.plant.GetMyContextFromRoot(simulator.get_mutable_context())
    robot.set_state(context, q_load=q_l, q_motor=q_m, v_load=0.1 * np.ones_like(q_l),
                    v_motor=np.zeros_like(q_l))
    simulator.Initialize()
    truth_context = robot.truth.GetMyContextFromRoot(simulator.get_context())
    rows = []
    for k in range(1, steps + 1):
        simulator.AdvanceTo(k * 1e-3)
        rows.append(np.concatenate([robot.plant.GetPositionsAndVelocities(context),
                                    robot.tcp_pose.Eval(truth_context)]))
    return np.array(rows)


def rigid_gravity(model, q_l):
    rigid = MakeRigidRobot(model)
    context = rigid.plant.CreateDefaultContext()
    rigid.plant.SetPositions(context, q_l)
    return rigid.plant.CalcGravityGeneralizedForces(context)


# -- the ideal twin ------------------------------------------------------------------------

@pytest.mark.parametrize("model", sorted(REFERENCE_CASES))
def test_default_errors_reproduce_the_plant_before_errors_bit_for_bit(model):
    """PlantErrors() (and explicit unit scales) builds today's systems and trajectories."""
    reference = np.load(REFERENCE)[model]
    n = len(REFERENCE_CASES[model][0])
    np.testing.assert_array_equal(reference_trajectory(model), reference)
    explicit = PlantErrors(stiffness_scale=[1.0] * n, torque_constant_scale=[1.0] * n,
                           backlash_rad=[0.0] * n,
                           load_friction=FrictionErrors(coulomb_scale=[1.0] * n))
    assert explicit.is_ideal(n)
    np.testing.assert_array_equal(reference_trajectory(model, RobotConfig(
        model=model, drives=reference_drives(model), errors=explicit)), reference)
    robot = AddElasticRobot(DiagramBuilder(), config=RobotConfig(model=model))
    assert isinstance(robot.forces, DriveFriction)
    assert robot.plant.num_positions() == 2 * n and not robot.base_joints


# -- drives --------------------------------------------------------------------------------

def ring_down(config, *, q_load, q_motor, seconds=1.0, coordinate=None, q_base=None):
    """(t, signal) after release from rest; the signal is the deflection δ of joint 1, or
    the plant coordinate ``coordinate``."""
    robot, simulator, context = build(config)
    robot.set_state(context, q_load=q_load, q_motor=q_motor, q_base=q_base)
    simulator.Initialize()
    h = robot.plant.time_step()
    t = np.arange(1, int(round(seconds / h)) + 1) * h
    out = np.empty(t.size)
    for k, tk in enumerate(t):
        simulator.AdvanceTo(tk)
        q = robot.plant.GetPositions(context)
        out[k] = q[robot.coordinates.elastic_index[0]] if coordinate is None else q[coordinate]
    return robot, t, out


def frequency_and_decay(t, x):
    """(undamped ω, decay rate σ) of a decaying oscillation: damped ω_d from the zero
    crossings, σ from the envelope of the peaks, ω = √(ω_d² + σ²)."""
    h = t[1] - t[0]
    s = np.flatnonzero(np.sign(x[:-1]) != np.sign(x[1:]))
    crossings = t[s] - x[s] * h / (x[s + 1] - x[s])
    omega_d = np.pi / np.mean(np.diff(crossings))
    peaks = [k for k in range(1, t.size - 1)
             if abs(x[k]) >= abs(x[k - 1]) and abs(x[k]) >= abs(x[k + 1])]
    sigma = -np.polyfit(t[peaks], np.log(np.abs(x[peaks])), 1)[0]
    return np.sqrt(omega_d**2 + sigma**2), sigma


def test_drive_scales_set_resonance_and_decay_of_the_two_mass_mode():
    """single_joint: ω = √(s_K K_J (1/J_l + 1/(N² s_J J_m))), σ = s_D D_J (1/J_l + ...)/2;
    with only the stiffness scaled the frequency scales by √s_K."""
    d = load_drive_parameters(SINGLE_JOINT).arrays()
    J_l = 10.0 * 0.6**2 / 3.0  # the URDF's uniform rod about its end
    omega = {}
    for s_K, s_D, s_J in ((1.0, 1.0, 1.0), (2.0, 1.0, 1.0), (2.0, 1.5, 0.5)):
        errors = PlantErrors(stiffness_scale=[s_K], damping_scale=[s_D],
                             motor_inertia_scale=[s_J])
        inv_mass = 1.0 / J_l + 1.0 / (d["gear_ratio"][0]**2 * s_J * d["motor_inertia"][0])
        _, t, delta = ring_down(RobotConfig(model=SINGLE_JOINT, errors=errors),
                                q_load=[0.01], q_motor=[0.0])
        omega[s_K, s_D, s_J], sigma = frequency_and_decay(t, delta)
        assert omega[s_K, s_D, s_J] == pytest.approx(
            np.sqrt(s_K * d["joint_stiffness"][0] * inv_mass), rel=0.01)
        assert sigma == pytest.approx(0.5 * s_D * d["joint_damping"][0] * inv_mass, rel=0.05)
    assert omega[2.0, 1.0, 1.0] / omega[1.0, 1.0, 1.0] == pytest.approx(np.sqrt(2.0), rel=0.005)


def test_stiffness_and_torque_constant_set_the_static_deflection_and_holding_torque():
    """planar_2link at rest: δ = τ_g/(s_K K_J) and τ_cmd = −τ_g/(N s_τ), with τ_g of the
    rigid model; the simulated true robot stays at rest with that command."""
    q_l = np.array([0.4, -0.7])
    s_K, s_tau = np.array([0.6, 1.7]), np.array([0.9, 1.08])
    config = RobotConfig(model="planar_2link", errors=PlantErrors(
        stiffness_scale=s_K.tolist(), torque_constant_scale=s_tau.tolist()))
    robot = AddElasticRobot(DiagramBuilder(), config=config)
    q_m, tau = robot.static_equilibrium(q_l)
    d = load_drive_parameters("planar_2link").arrays()
    tau_g = rigid_gravity("planar_2link", q_l)
    np.testing.assert_allclose(q_l - q_m / d["gear_ratio"], tau_g / (s_K * d["joint_stiffness"]),
                               rtol=1e-9)
    np.testing.assert_allclose(tau, -tau_g / (d["gear_ratio"] * s_tau), rtol=1e-9)
    robot, simulator, context = build(config, tau=tau)
    robot.set_state(context, q_load=q_l, q_motor=q_m)
    simulator.AdvanceTo(0.3)
    c = robot.coordinates
    np.testing.assert_allclose(c.load(robot.plant.GetPositions(context)), q_l, atol=1e-9)
    # The nominal holding torque does not hold the true robot (the test can fail).
    robot, simulator, context = build(config, tau=-tau_g / d["gear_ratio"])
    robot.set_state(context, q_load=q_l, q_motor=q_m)
    simulator.AdvanceTo(0.3)
    assert np.max(np.abs(c.load(robot.plant.GetPositions(context)) - q_l)) > 1e-4


# -- reducer: quasi-static torque sweeps ---------------------------------------------------

def torque_sweep(errors, *, amplitude=15.0, frequency=0.1, seconds=8.0):
    """single_joint with a load torque τ = −A cos(ωt) on the link (at the TCP) and the motor
    torque −τ/N that balances it, from rest at the deflection of τ = −A (gear friction
    relaxed): the gear carries τ quasi-statically (ω is 1/200 of the mode's), τ_s(δ) + z = τ.
    Returns (τ, δ) per step and the robot."""
    N = load_drive_parameters(SINGLE_JOINT).gear_ratio[0]
    omega = 2 * np.pi * frequency
    motor = Sine(np.array([amplitude / N]), np.array([omega]), np.array([np.pi / 2]))
    wrench_amplitude = np.zeros(6)
    wrench_amplitude[2] = -amplitude  # torque about world z, the joint axis
    link = Sine(wrench_amplitude, np.full(6, omega), np.full(6, np.pi / 2))
    robot, simulator, context = build(RobotConfig(model=SINGLE_JOINT, errors=errors),
                                      torque_source=motor, wrench_source=link)
    delta0 = float(robot.reducer.deflection(np.array([-amplitude]))[0])
    robot.set_state(context, q_load=[delta0], q_motor=[0.0])
    simulator.Initialize()
    h = robot.plant.time_step()
    t = np.arange(1, int(round(seconds / h)) + 1) * h
    delta = np.empty(t.size)
    for k, tk in enumerate(t):
        simulator.AdvanceTo(tk)
        delta[k] = robot.plant.GetPositions(context)[robot.coordinates.elastic_index[0]]
    # The explicit spring and gear forces of the step from t_k are those of the state at t_k,
    # as is the applied torque: pair δ(t_k) with τ(t_k).
    return -amplitude * np.cos(omega * t), delta, robot


def branch_crossings(tau, delta):
    """δ where τ crosses zero falling, and rising (linear interpolation)."""
    s = np.flatnonzero(np.sign(tau[:-1]) != np.sign(tau[1:]))
    out = {}
    for k in s:
        w = tau[k] / (tau[k] - tau[k + 1])
        out["falling" if tau[k] > 0 else "rising"] = delta[k] + w * (delta[k + 1] - delta[k])
    return out["falling"], out["rising"]


def test_backlash_shows_a_dead_band_of_2b_in_the_torque_deflection_curve():
    b = 1.0 * ARCMIN
    tau, delta, robot = torque_sweep(PlantErrors(backlash_rad=[b]))
    assert isinstance(robot.forces, DriveForces)
    K = robot.drives.joint_stiffness[0]
    fits = {}
    for sign in (1.0, -1.0):
        band = (sign * tau > 8.0)  # well past the dead band and its contact transient
        slope, intercept = np.polyfit(tau[band], delta[band], 1)
        fits[sign] = intercept
        assert slope == pytest.approx(1.0 / K, rel=0.01)
    assert fits[1.0] - fits[-1.0] == pytest.approx(2 * b, rel=0.02)


def test_soft_zone_has_stiffness_K0_up_to_the_transition_torque():
    r, delta_t = 0.4, 5e-4
    tau, delta, robot = torque_sweep(PlantErrors(softening_ratio=[r],
                                                 softening_deflection_rad=[delta_t]))
    K = robot.drives.joint_stiffness[0]
    T_t = r * K * delta_t  # 2 N m
    soft = np.abs(tau) < 0.8 * T_t
    assert np.polyfit(tau[soft], delta[soft], 1)[0] == pytest.approx(1.0 / (r * K), rel=0.02)
    stiff = tau > 1.2 * T_t
    slope, intercept = np.polyfit(tau[stiff], delta[stiff], 1)
    assert slope == pytest.approx(1.0 / K, rel=0.01)
    # e = (τ + (K − K_0) δ_t)/K beyond the transition: intercept (1 − r) δ_t.
    assert intercept == pytest.approx((1.0 - r) * delta_t, rel=0.02)


def test_hysteresis_loop_has_the_configured_width():
    """The loading and unloading branches differ by w = 2H/K in deflection at zero torque
    (the catalogue's hysteresis loss) and by 2H in torque at zero deflection, plus the
    sweep's viscous loop: D_J δ̇ with δ̇ = ωA/K at the crossings widens each branch."""
    w, A, f = 1.0 * ARCMIN, 40.0, 0.1
    # A/K = 14 w: the Dahl element saturates (to e^(−14)) before each zero crossing.
    tau, delta, robot = torque_sweep(PlantErrors(hysteresis_rad=[w]), amplitude=A,
                                     frequency=f)
    K, D_J = robot.drives.joint_stiffness[0], robot.drives.joint_damping[0]
    assert robot.reducer.hysteresis_torque[0] == pytest.approx(0.5 * K * w)
    viscous = 2.0 * D_J * (2 * np.pi * f * A / K)  # torque width of the damper's loop
    falling, rising = branch_crossings(tau, delta)
    assert falling - rising == pytest.approx(w + viscous / K, rel=2e-3)
    falling_t, rising_t = branch_crossings(delta, tau)  # τ where δ crosses 0
    assert rising_t - falling_t == pytest.approx(K * w + viscous, rel=2e-3)  # 2H


# -- the force law: every step, against an independent implementation ----------------------

def stribeck(v, q, F_c, F_s, v_s, a, phi, v_e):
    """(1 + a cos(q + φ)) [F_c + (F_s − F_c) e^{−(v/v_s)²}] tanh(v/v_e), written again."""
    return (1 + a * np.cos(q + phi)) * (F_c + (F_s - F_c) * np.exp(-(v / v_s)**2)) \
        * np.tanh(v / v_e)


def test_each_step_obeys_eq1_and_eq2_with_the_true_friction_and_reducer():
    """As test_plant_elastic.test_each_step_satisfies_eq1_and_eq2, with every drive and
    reducer error: the plant applies the true law at the state of the step's start (no
    delay from DriveForces' discrete state)."""
    n = 2
    errors = PlantErrors(
        stiffness_scale=[1.2, 0.8], damping_scale=[0.7, 1.3], motor_inertia_scale=[1.1, 0.9],
        torque_constant_scale=[0.95, 1.04],
        motor_friction=FrictionErrors(coulomb_scale=[1.3, 0.8], static_ratio=[1.4, 1.2],
                                      stribeck_velocity=[10.0, 20.0], viscous_scale=[2.0, 0.5],
                                      ripple=[0.1, 0.05], ripple_phase=[0.3, 1.0]),
        load_friction=FrictionErrors(coulomb_scale=[0.9, 1.2], static_ratio=[1.3, 1.5],
                                     stribeck_velocity=[0.1, 0.05], viscous_scale=[1.5, 0.8],
                                     ripple=[0.05, 0.02], ripple_phase=[2.0, -1.0]),
        backlash_rad=[2e-4, 3e-4], softening_ratio=[0.5, 0.4],
        softening_deflection_rad=[3e-4, 2e-4], hysteresis_rad=[2e-4, 3e-4])
    config = RobotConfig(model="planar_2link", errors=errors)
    tau_cmd = np.array([0.3, -0.2])
    robot, simulator, context = build(config, tau=tau_cmd)
    # Slow link-side motion, so that the Stribeck region and the dead band are visited.
    robot.set_state(context, q_load=[0.2, -0.3], q_motor=[20.0, -30.0], v_load=[0.05, -0.1],
                    v_motor=[8.0, -12.0])
    simulator.Initialize()
    nom = load_drive_parameters("planar_2link").arrays()
    N, h, v_e = nom["gear_ratio"], config.time_step, config.friction_velocity_scale
    # The true laws keep the nominal slope at zero: v_ε = v_ε max(1, (1 + a) F_s / F_c,nom).
    v_em = v_e * np.maximum(1.0, np.array([1.1 * 1.4 * 1.3, 1.05 * 1.2 * 0.8]))
    v_el = v_e * np.maximum(1.0, np.array([1.05 * 1.3 * 0.9, 1.02 * 1.5 * 1.2]))
    K = nom["joint_stiffness"] * [1.2, 0.8]
    D_J = nom["joint_damping"] * [0.7, 1.3]
    J_m = nom["motor_inertia"] * [1.1, 0.9]
    D_m = nom["motor_damping"] * [2.0, 0.5]
    D_l = nom["load_damping"] * [1.5, 0.8]
    F_cm, F_cl = nom["motor_coulomb"] * [1.3, 0.8], nom["load_coulomb"] * [0.9, 1.2]
    b, K0, d_t = np.array([2e-4, 3e-4]), K * [0.5, 0.4], np.array([3e-4, 2e-4])
    H, sigma = 0.5 * K * [2e-4, 3e-4], 0.5 * K

    def spring(delta):  # the dead band and the soft zone, piecewise, written again
        e = np.where(np.abs(delta) > b, delta - np.sign(delta) * b, 0.0)
        return np.where(np.abs(e) <= d_t, K0 * e,
                        np.sign(e) * (K0 * d_t + K * (np.abs(e) - d_t)))

    rigid = MakeRigidRobot("planar_2link")
    rc = rigid.plant.CreateDefaultContext()
    c = robot.coordinates
    history, z_port = [], []
    forces_context = robot.forces.GetMyContextFromRoot(simulator.get_context())
    for k in range(60):
        if k:
            simulator.AdvanceTo(k * h)
        x = robot.plant.GetPositionsAndVelocities(context)
        q, v = x[:4], x[4:]
        history.append((c.load(q), c.motor(q), c.load(v), c.motor(v), q[c.elastic_index]))
        z_port.append(robot.forces.GetOutputPort("hysteresis_torque").Eval(forces_context))
    z = np.zeros(n)
    visited_band = False
    for k, ((ql0, qm0, vl0, vm0, d0), (_, _, vl1, vm1, d1)) in enumerate(
            zip(history[:-1], history[1:])):
        if k:  # Dahl over the change since the last step, exact
            change = d0 - history[k - 1][4]
            s = np.sign(change)
            z = s * H + (z - s * H) * np.exp(-sigma / H * np.abs(change))
        np.testing.assert_allclose(z_port[k], z, rtol=1e-12, atol=1e-12)
        visited_band |= bool(np.any(np.abs(d0) < b))
        reducer = -spring(d0) - z + D_J * (vm1 / N - vl1)
        lhs2 = (J_m * (vm1 - vm0) / h + D_m * vm1 + stribeck(
            vm0, qm0, F_cm, errors.motor_friction.static_ratio * F_cm, np.array([10.0, 20.0]),
            np.array([0.1, 0.05]), np.array([0.3, 1.0]), N * v_em))
        np.testing.assert_allclose(lhs2, tau_cmd * [0.95, 1.04] - reducer / N, rtol=1e-8,
                                   atol=1e-9)  # eq. (2)
        rigid.plant.SetPositions(rc, ql0)
        rigid.plant.SetVelocities(rc, vl0)
        forces = MultibodyForces(rigid.plant)
        rigid.plant.CalcForceElementsContribution(rc, forces)
        lhs1 = (rigid.plant.CalcInverseDynamics(rc, (vl1 - vl0) / h, forces) + D_l * vl0
                + stribeck(vl0, ql0, F_cl, errors.load_friction.static_ratio * F_cl,
                           np.array([0.1, 0.05]), np.array([0.05, 0.02]),
                           np.array([2.0, -1.0]), v_el))
        np.testing.assert_allclose(lhs1, reducer, rtol=1e-7, atol=1e-7)  # eq. (1)
    assert visited_band and np.any(np.abs(z) > 0.1 * H)  # the nonlinear parts took part


# -- kinematics and payload ------------------------------------------------------------------

def perturbed_urdf(model, dq, dp):
    """The model's URDF text with each revolute joint's origin moved by dp (parent frame) and
    turned by dq about its axis: the independent construction of the true kinematics."""
    tree = ET.parse(model_path(model))
    names = [j.name() for j in MakeRigidRobot(model).joints]
    joints = {j.get("name"): j for j in tree.getroot().iter("joint")}
    for i, name in enumerate(names):
        joint = joints[name]
        origin = joint.find("origin")
        if origin is None:
            origin = ET.SubElement(joint, "origin")
        xyz = np.array([float(s) for s in origin.get("xyz", "0 0 0").split()]) + dp[i]
        rpy = np.array([float(s) for s in origin.get("rpy", "0 0 0").split()])
        axis = np.array([float(s) for s in joint.find("axis").get("xyz").split()])
        R = RollPitchYaw(rpy).ToRotationMatrix() @ RotationMatrix(
            AngleAxis(dq[i], axis / np.linalg.norm(axis)))
        origin.set("xyz", " ".join(repr(float(x)) for x in xyz))
        origin.set("rpy", " ".join(repr(float(x)) for x in RollPitchYaw(R).vector()))
    return ET.tostring(tree.getroot(), encoding="unicode")


def test_zero_offsets_and_link_lengths_move_the_true_tcp_like_an_edited_urdf():
    rng = np.random.default_rng(7)
    dq = np.radians(0.05) * rng.standard_normal(6)
    dp = 5e-4 * rng.standard_normal((6, 3))
    config = RobotConfig(errors=PlantErrors(joint_zero_offset_rad=dq.tolist(),
                                            link_length_error_m=dp.tolist()))
    robot, simulator, context = build(config)
    q_m, tau = robot.static_equilibrium(SQUARE_POSTURE)
    robot, simulator, context = build(config, tau=tau)
    robot.set_state(context, q_load=SQUARE_POSTURE, q_motor=q_m)
    simulator.Initialize()
    truth_context = robot.truth.GetMyContextFromRoot(simulator.get_context())
    q_l = robot.q_load.Eval(truth_context)
    pose = robot.tcp_pose.Eval(truth_context)
    # Independent: the edited URDF's forward kinematics at the same joint coordinates.
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(perturbed_urdf("fanuc_m16ib20", dq, dp), "urdf")
    plant.Finalize()
    pc = plant.CreateDefaultContext()
    plant.SetPositions(pc, q_l)
    X_WT = plant.GetFrameByName("tcp").CalcPoseInWorld(pc)
    np.testing.assert_allclose(pose[:3], X_WT.translation(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(pose[3:], X_WT.rotation().ToQuaternion().wxyz(), atol=1e-12)
    # Against the nominal FK: first order, J_v Δq_0 + Σ R_WP_i Δp_i.
    rigid = MakeRigidRobot("fanuc_m16ib20")
    rc = rigid.plant.CreateDefaultContext()
    rigid.plant.SetPositions(rc, q_l)
    W, T = rigid.plant.world_frame(), rigid.plant.GetFrameByName("tcp")
    J = rigid.plant.CalcJacobianTranslationalVelocity(rc, JacobianWrtVariable.kV, T,
                                                       np.zeros(3), W, W)
    predicted = J @ dq + sum(
        j.frame_on_parent().body().body_frame().CalcPoseInWorld(rc).rotation() @ dp[i]
        for i, j in enumerate(rigid.joints))
    actual = pose[:3] - T.CalcPoseInWorld(rc).translation()
    assert np.linalg.norm(actual) > 5e-4  # a calibrated robot's millimetre
    np.testing.assert_allclose(actual, predicted, atol=0.02 * np.linalg.norm(predicted))


def test_payload_changes_the_static_torques_by_m_g_lever():
    """planar_2link at q = 0 (both links along +x, axes along +y): a mass m at x_c in the
    flange frame adds m g (0.9 + x_c) to joint 1's gravity torque and m g (0.4 + x_c) to
    joint 2's (the z offset of the centre of mass has no lever); the holding command changes
    by −m g lever / N and holds the true robot."""
    m, com = 2.5, [0.07, 0.0, 0.03]
    q_l = np.zeros(2)
    nominal = AddElasticRobot(DiagramBuilder(), config=RobotConfig(model="planar_2link"))
    config = RobotConfig(model="planar_2link",
                         errors=PlantErrors(payload_mass_kg=m, payload_com_m=com,
                                            payload_inertia_kgm2=[1e-3, 2e-3, 2e-3]))
    robot = AddElasticRobot(DiagramBuilder(), config=config)
    _, tau0 = nominal.static_equilibrium(q_l)
    q_m, tau = robot.static_equilibrium(q_l)
    N = np.asarray(robot.drives.gear_ratio)
    g = 9.81
    lever = np.array([0.9, 0.4]) + com[0]
    np.testing.assert_allclose(tau - tau0, -m * g * lever / N, rtol=1e-12)
    robot, simulator, context = build(config, tau=tau)
    robot.set_state(context, q_load=q_l, q_motor=q_m)
    simulator.AdvanceTo(0.3)
    np.testing.assert_allclose(robot.coordinates.load(robot.plant.GetPositions(context)), q_l,
                               atol=1e-9)


# -- the extra vibration mode ----------------------------------------------------------------

def test_base_rocking_mode_rings_at_sqrt_k_over_I():
    """planar_2link rolls about world x as one body (the arm along x has no product of
    inertia with its y axes at q = 0, so the roll decouples from the joints): its inertia
    about x is the links' ixx, 0.0025 + 0.0015 kg m² (URDF), so the configured 40 Hz needs
    k = (2π 40)² 0.004 and the roll rings at √(k/I) with σ = ζ ω."""
    f, zeta = 40.0, 0.03
    # Rigid about y: that axis is coaxial with joint 1 behind a massless base link.
    config = RobotConfig(model="planar_2link", errors=PlantErrors(
        base_frequency_hz=[f, 0.0], base_damping_ratio=[zeta, 0.0]))
    robot = AddElasticRobot(DiagramBuilder(), config=config)
    I_x = 0.0025 + 0.0015
    assert robot.base_stiffness[0] == pytest.approx((2 * np.pi * f)**2 * I_x, rel=1e-9)
    q_l = np.zeros(2)
    q_m, tau = robot.static_equilibrium(q_l)
    robot, simulator, context = build(config, tau=tau)
    robot.set_state(context, q_load=q_l, q_motor=q_m)
    index = robot.coordinates.extra_index[0]
    assert robot.plant.GetPositions(context)[index] == 0.0  # no gravity moment about x
    robot.set_state(context, q_load=q_l, q_motor=q_m, q_base=[1e-4])
    simulator.Initialize()
    h = robot.plant.time_step()
    t = np.arange(1, 301) * h
    roll = np.empty(t.size)
    for k, tk in enumerate(t):
        simulator.AdvanceTo(tk)
        roll[k] = robot.plant.GetPositions(context)[index]
    omega, sigma = frequency_and_decay(t, roll)
    k_x = robot.base_stiffness[0]
    assert omega == pytest.approx(np.sqrt(k_x / I_x), rel=0.01)
    assert sigma == pytest.approx(zeta * np.sqrt(k_x / I_x), rel=0.05)


def test_fanuc_true_robot_has_two_more_modes_and_rests_with_every_error():
    """The FANUC with a drawn error of every kind: the modal analysis of the true plant has
    the n elastic modes plus the two base modes, and the robot held at the static
    equilibrium (backlash, soft zone, payload, base deflection, torque constant) stays at
    rest."""
    errors = realistic_plant_errors(num_joints=6, seed=3)
    config = RobotConfig(errors=errors)
    robot = AddElasticRobot(DiagramBuilder(), config=config)
    nominal = AddElasticRobot(DiagramBuilder(), config=RobotConfig())
    f_true = modes.undamped_frequencies(robot.linear_model(SQUARE_POSTURE))
    f_nominal = modes.undamped_frequencies(nominal.linear_model(SQUARE_POSTURE))
    assert f_true.size == 8 and f_nominal.size == 6
    q_m, tau = robot.static_equilibrium(SQUARE_POSTURE)
    robot, simulator, context = build(config, tau=tau)
    robot.set_state(context, q_load=SQUARE_POSTURE, q_motor=q_m)
    q0 = robot.plant.GetPositions(context).copy()
    assert np.all(q0[robot.coordinates.extra_index] != 0.0)  # the base deflects under load
    simulator.AdvanceTo(0.2)
    np.testing.assert_allclose(robot.plant.GetPositions(context), q0, rtol=0, atol=1e-12)


def test_truth_values_of_the_true_robot_equal_its_ports():
    """The vectorized ground truth (what collect_log applies) covers the base joints."""
    config = RobotConfig(errors=realistic_plant_errors(num_joints=6, seed=5))
    robot = AddElasticRobot(DiagramBuilder(), config=config)
    truth = robot.truth
    assert truth._batch is not None  # the serial-chain fast path accepted the base joints
    context = truth.CreateDefaultContext()
    nq = robot.plant.num_positions()
    samples = np.random.default_rng(4).uniform(-1.0, 1.0, (10, 3 * nq))
    batch = truth.values(samples)
    for k, x in enumerate(samples):
        truth.GetInputPort("sample").FixValue(context, x)
        for name in truth._NAMES:
            np.testing.assert_allclose(batch[name][k], truth.GetOutputPort(name).Eval(context),
                                       rtol=0, atol=1e-11, err_msg=name)


def test_time_step_check_includes_the_hysteresis_stiffness():
    """The J6 wrist mode (~155 Hz at home, ω h ≈ 0.98): a hysteresis element whose reversal
    stiffness is 4 K_J raises it by √5 past ω h = 2 and is refused; the default (K_J) is
    accepted."""
    n = 6
    AddElasticRobot(DiagramBuilder(), config=RobotConfig(errors=PlantErrors(
        hysteresis_rad=[ARCMIN] * n)))
    with pytest.raises(ConfigError, match="time_step.*unstable"):
        AddElasticRobot(DiagramBuilder(), config=RobotConfig(errors=PlantErrors(
            hysteresis_rad=[ARCMIN] * n, hysteresis_reversal_stiffness=4.0)))


# -- the distribution and the record ---------------------------------------------------------

def test_draw_is_deterministic_per_seed_and_matches_the_distribution():
    d = PlantErrorDistribution()
    assert draw_plant_errors(d, num_joints=6, seed=11) == draw_plant_errors(d, num_joints=6,
                                                                             seed=11)
    assert draw_plant_errors(d, num_joints=6, seed=11) != draw_plant_errors(d, num_joints=6,
                                                                             seed=12)
    draws = [draw_plant_errors(d, num_joints=6, seed=s) for s in range(600)]
    N = 600 * 6

    def check_log_normal(values, sigma):
        x = np.log(np.concatenate(values))
        assert x.size == N
        # Sample mean within 4 standard errors; sample std within 4 of its standard errors.
        assert abs(x.mean()) < 4 * sigma / np.sqrt(N)
        assert x.std(ddof=1) == pytest.approx(sigma, abs=4 * sigma / np.sqrt(2 * N))

    def check_uniform(values, bounds):
        x = np.concatenate(values)
        lo, hi = bounds
        assert x.min() >= lo and x.max() <= hi
        sd = (hi - lo) / np.sqrt(12)
        assert x.mean() == pytest.approx((lo + hi) / 2, abs=4 * sd / np.sqrt(x.size))
        assert x.std(ddof=1) == pytest.approx(sd, rel=0.05)

    def check_normal(values, mean, sigma):
        x = np.concatenate([np.ravel(v) for v in values])
        assert abs(x.mean() - mean) < 4 * sigma / np.sqrt(x.size)
        assert x.std(ddof=1) == pytest.approx(sigma, abs=4 * sigma / np.sqrt(2 * x.size))

    check_log_normal([e.stiffness_scale for e in draws], d.stiffness_log_std)
    check_log_normal([e.damping_scale for e in draws], d.damping_log_std)
    check_log_normal([e.torque_constant_scale for e in draws], d.torque_constant_log_std)
    check_log_normal([e.motor_friction.coulomb_scale for e in draws], d.coulomb_log_std)
    check_uniform([e.backlash_rad for e in draws], d.backlash_range_rad)
    check_uniform([e.hysteresis_rad for e in draws], d.hysteresis_range_rad)
    check_uniform([e.softening_ratio for e in draws], d.softening_ratio_range)
    check_uniform([e.load_friction.static_ratio for e in draws], d.static_ratio_range)
    check_uniform([e.base_frequency_hz for e in draws], d.base_frequency_range_hz)
    check_uniform([[e.payload_mass_kg] for e in draws], d.payload_mass_range_kg)
    check_normal([e.joint_zero_offset_rad for e in draws], 0.0, d.joint_zero_offset_std_rad)
    check_normal([e.link_length_error_m for e in draws], 0.0, d.link_length_std_m)
    check_normal([[e.payload_com_m[0]] for e in draws], d.payload_com_mean_m[0],
                 d.payload_com_std_m)
    # Zero spreads draw the ideal twin.
    assert draw_plant_errors(PlantErrorDistribution.none(), num_joints=6, seed=1).is_ideal(6)


def test_truth_record_is_json_and_holds_the_true_values():
    nominal = load_drive_parameters("fanuc_m16ib20")
    errors = realistic_plant_errors(num_joints=6, seed=2)
    record = json.loads(json.dumps(truth_record(nominal, errors)))
    np.testing.assert_allclose(record["stiffness_nm_rad"],
                               np.multiply(nominal.joint_stiffness, errors.stiffness_scale))
    np.testing.assert_allclose(record["damping_nms_rad"],
                               np.multiply(nominal.joint_damping, errors.damping_scale))
    np.testing.assert_allclose(record["hysteresis_torque_nm"],
                               0.5 * np.array(record["stiffness_nm_rad"])
                               * errors.hysteresis_rad)
    np.testing.assert_allclose(record["motor_static_nm"],
                               np.multiply(record["motor_coulomb_nm"],
                                           errors.motor_friction.static_ratio))
    assert record["base_frequency_hz"] == errors.base_frequency_hz
    assert len(record["link_length_error_m"]) == 6
    ideal = truth_record(nominal, PlantErrors())
    assert ideal["stiffness_nm_rad"] == nominal.joint_stiffness
    assert ideal["backlash_rad"] == [0.0] * 6 and ideal["base_frequency_hz"] == []
    config = RobotConfig(errors=errors)
    assert config.true_drives().joint_stiffness == record["stiffness_nm_rad"]
    assert config.resolved_drives() == nominal  # the config's drives stay nominal


def test_errors_load_from_yaml_and_bad_values_are_named():
    config = load_config(RobotConfig, data="""
model: planar_2link
errors:
  stiffness_scale: [0.9, 1.1]
  motor_friction: {static_ratio: [1.2, 1.3], stribeck_velocity: [10.0, 10.0]}
  backlash_rad: [1.0e-4, 2.0e-4]
  link_length_error_m: [[0.0, 0.0, 1.0e-4], [1.0e-4, 0.0, 0.0]]
  payload_mass_kg: 1.0
  base_frequency_hz: [30.0, 0.0]
""")
    assert config.errors.link_length_error_m[0] == [0.0, 0.0, 1e-4]
    assert load_config(RobotConfig, data=dump_config(config)) == config
    robot = AddElasticRobot(DiagramBuilder(), config=config)
    assert len(robot.base_joints) == 1 and isinstance(robot.forces, DriveForces)
    with pytest.raises(ConfigError, match="no inertia.*world y"):  # coaxial with joint 1
        AddElasticRobot(DiagramBuilder(), config=RobotConfig(
            model="planar_2link", errors=PlantErrors(base_frequency_hz=[30.0, 40.0])))
    with pytest.raises(ConfigError, match="unknown|backlash"):
        load_config(RobotConfig, data="errors: {backlash: [1.0]}\n")
    with pytest.raises(ConfigError, match=r"softening_ratio\[0\].*1\.5"):
        load_config(RobotConfig, data="errors: {softening_ratio: [1.5], "
                                      "softening_deflection_rad: [1e-4]}\n")
    with pytest.raises(ConfigError, match=r"errors\.backlash_rad must have 2 entries"):
        AddElasticRobot(DiagramBuilder(), config=RobotConfig(
            model="planar_2link", errors=PlantErrors(backlash_rad=[1e-4])))
    with pytest.raises(ConfigError, match="stribeck_velocity"):
        PlantErrors(load_friction=FrictionErrors(static_ratio=[1.2])).validate("errors", 1)
    with pytest.raises(ConfigError, match="no inertia.*world x"):  # a rod along x
        AddElasticRobot(DiagramBuilder(), config=RobotConfig(
            model=SINGLE_JOINT, errors=PlantErrors(base_frequency_hz=[30.0, 30.0])))
    with pytest.raises(ConfigError, match="base_axes"):
        draw_plant_errors(PlantErrorDistribution(base_axes=["z"]), num_joints=1, seed=0)


if __name__ == "__main__":  # regenerate the reference (only with a plant of today's numbers)
    drives = {m: load_drive_parameters(m) for m in REFERENCE_CASES}
    np.savez_compressed(sys.argv[1], drives=np.array(json.dumps(
        {m: dc.asdict(d) for m, d in drives.items()})), **{m: reference_trajectory(
            m, RobotConfig(model=m, drives=drives[m])) for m in REFERENCE_CASES})
