"""MotorSideRoughEstimator (Chen & Tomizuka 2014 eq. 3): statics, dynamics, discretization,
quantization, bad data. Also hosts the small helpers the IDK tests share."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.multibody.tree import MultibodyForces
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_jointest.config import load_config
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.estimators.rough import (
    AddMotorSideRoughEstimator,
    MotorSideRoughEstimator,
    RoughEstimatorConfig,
    lag_discretization,
)
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError

DT = 1e-3
QUANTUM = 2 * math.pi / 1e6  # 1e6 counts/rev encoder


def fanuc_test_drives(**overrides) -> DriveParameters:
    """The brief's stand-in drive parameters for the 6-DOF arm."""
    values = dict(gear_ratio=[120.0, 120.0, 100.0, 80.0, 80.0, 50.0],
                  motor_inertia=[1e-3] * 6, motor_damping=[2e-3] * 6,
                  motor_coulomb=[0.05] * 6,
                  joint_stiffness=[2e5, 2e5, 1e5, 3e4, 2e4, 1e4],
                  joint_damping=[400.0, 400.0, 200.0, 30.0, 20.0, 8.0],
                  load_damping=[0.0] * 6, load_coulomb=[0.0] * 6)
    values.update(overrides)
    return DriveParameters(**values)


def step(system, context, inputs: dict, steps: int = 1) -> None:
    """Fixes ``inputs`` (port name -> value) and applies ``steps`` periodic updates."""
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float))
    for _ in range(steps):
        context.get_mutable_discrete_state().SetFrom(
            system.EvalUniquePeriodicDiscreteUpdate(context))


def outputs(system, context, *names):
    return [system.GetOutputPort(name).Eval(context).copy() for name in names]


def make_rough(drives=None, **config):
    system = MotorSideRoughEstimator(
        config=RoughEstimatorConfig(drives=drives or fanuc_test_drives(), **config),
        time_step=DT)
    return system, system.CreateDefaultContext()


def static_equilibrium(q_l: np.ndarray, drives: DriveParameters):
    """(q_m, τ_m) holding the rigid FANUC at rest at q_l: eq. (1)-(2) with q̇ = q̈ = 0."""
    plant = MakeRigidRobot("fanuc_m16ib20").plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q_l)
    tau_g = plant.CalcGravityGeneralizedForces(context)  # generalized force OF gravity
    spring = -tau_g  # eq. (1) at rest: G(q_l) = -tau_g = K_J (N⁻¹q_m − q_l)
    # Independent sign check: inverse dynamics at rest is the torque that holds the arm.
    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(context, forces)  # gravity is a force element
    np.testing.assert_allclose(plant.CalcInverseDynamics(context, np.zeros(6), forces),
                               spring, atol=1e-9)
    p = drives.arrays()
    N, K = p["gear_ratio"], p["joint_stiffness"]
    q_m = N * (q_l + spring / K)
    tau_m = spring / N  # eq. (2) at rest
    return q_m, tau_m


def test_static_equilibrium_recovers_load_position_in_a_diagram():
    drives = fanuc_test_drives()
    q_l = np.array([0.3, -0.4, 0.5, 0.2, -0.7, 1.1])
    q_m, tau_m = static_equilibrium(q_l, drives)
    builder = DiagramBuilder()
    rough = AddMotorSideRoughEstimator(builder, config=RoughEstimatorConfig(drives=drives),
                                       time_step=DT, name="rough")
    assert rough.get_name() == "rough"
    for port, value in (("motor_position", q_m), ("motor_torque", tau_m)):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        rough.GetInputPort(port))
    q_log = LogVectorOutput(rough.GetOutputPort("q_rough"), builder, publish_period=DT)
    v_log = LogVectorOutput(rough.GetOutputPort("v_rough"), builder, publish_period=DT)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.05)
    q_data = q_log.FindLog(simulator.get_context()).data()[:, 1:]  # after the first tick
    v_data = v_log.FindLog(simulator.get_context()).data()[:, 1:]
    deflection = np.abs(q_m / drives.arrays()["gear_ratio"] - q_l)
    assert deflection.max() > 1e-4  # the test is not trivial: N⁻¹q_m alone is wrong
    np.testing.assert_allclose(q_data, np.tile(q_l[:, None], q_data.shape[1]), atol=1e-9)
    np.testing.assert_allclose(v_data, 0.0, atol=1e-9)


def lag_response(t, amplitude, omega, tau):
    """Exact δ(t) of τ δ̇ + δ = amplitude sin(ωt), δ(0) = 0."""
    wt = omega * tau
    return amplitude / (1 + wt ** 2) * (np.sin(omega * t) - wt * np.cos(omega * t)
                                        + wt * np.exp(-t / tau))


@pytest.mark.parametrize("discretization", ["auto", "euler", "zoh"])
def test_tracks_continuous_time_eq3_on_a_smooth_motion(discretization):
    # D_m = F_mc = 0 and the exact q̈_md, so r = τ_m − J_m q̈_m is known exactly and the
    # reference is the exact solution of (D s + K) δ = N r. Joint damping raised so that
    # Euler forward is stable (a = dt K/D <= 0.5) for the "euler" case.
    drives = fanuc_test_drives(motor_damping=[0.0] * 6, motor_coulomb=[0.0] * 6,
                               joint_damping=[400.0, 400.0, 200.0, 60.0, 40.0, 20.0])
    rough, context = make_rough(drives, use_desired_acceleration=True,
                                discretization=discretization)
    p = drives.arrays()
    N, K, D, J_m = p["gear_ratio"], p["joint_stiffness"], p["joint_damping"], p["motor_inertia"]
    w_q, w_d, A = 2 * math.pi * 1.0, 2 * math.pi * 3.0, 1e-3
    err, v_err = [], []
    q_prev = None
    for k in range(300):
        t = k * DT
        qdd_m = -N * 0.3 * w_q ** 2 * np.sin(w_q * t)
        step(rough, context, {"motor_position": N * 0.3 * np.sin(w_q * t),
                              "motor_torque": K / N * A * np.sin(w_d * t) + J_m * qdd_m,
                              "motor_acceleration_desired": qdd_m})
        q, v = outputs(rough, context, "q_rough", "v_rough")
        q_true = 0.3 * np.sin(w_q * t) - lag_response(t, A, w_d, D / K)
        err.append(q - q_true)
        if q_prev is not None:
            v_err.append(v - (q - q_prev) / DT)  # v_rough is the Euler difference of q_rough
        q_prev = q
    # Held input (≤ dt max|d(Nr/K)/dt|) plus the lag value at t_k+1 published at t_k
    # (≤ dt max|δ̇|): both ≤ dt A ω.
    assert np.abs(err).max() <= 2 * DT * A * w_d
    np.testing.assert_allclose(v_err, 0.0, atol=1e-9)


def test_discretization_rule_per_joint():
    pole, methods = lag_discretization(time_step=DT, stiffness=[1e4, 1e4, 1e4],
                                       damping=[1e3, 10.0, 0.0])
    assert methods == ["euler", "zoh", "zoh"]  # a = 0.01, 1, inf
    np.testing.assert_allclose(pole, [1 - 0.01, math.exp(-1.0), 0.0], rtol=1e-15)
    with pytest.raises(ConfigError, match=r"joint 1.*2\.5"):
        lag_discretization(time_step=DT, stiffness=[1e4, 2.5e4], damping=[1e3, 10.0],
                           method="euler")
    # The default test drives have a = 0.5..1.25 at 1 kHz: Euler would be inaccurate
    # (a = 1.25 gives a negative, oscillating pole), so "auto" uses ZOH there.
    rough, _ = make_rough()
    assert rough.lag_methods == ["zoh"] * 6
    assert (rough.lag_poles > 0).all()


def test_zoh_is_exact_for_a_torque_step_and_euler_has_the_same_steady_state():
    drives = fanuc_test_drives(motor_coulomb=[0.0] * 6)
    N, K, D = (drives.arrays()[f] for f in ("gear_ratio", "joint_stiffness", "joint_damping"))
    a = DT * K / D
    tau1 = np.linspace(1.0, 3.0, 6)
    finals = {}
    for method in ("zoh", "euler"):
        rough, context = make_rough(drives, discretization=method)
        q_m = N * 0.1
        step(rough, context, {"motor_position": q_m, "motor_torque": np.zeros(6)})
        for k in range(1, 61):
            step(rough, context, {"motor_torque": tau1})
            delta = 0.1 - outputs(rough, context, "q_rough")[0]
            if method == "zoh" and k <= 5:  # δ(t_k+1) of the exact lag, step at t_1
                np.testing.assert_allclose(delta, N * tau1 / K * (1 - np.exp(-a * k)),
                                           rtol=1e-12, atol=1e-15)
            if method == "euler" and k <= 5:
                np.testing.assert_allclose(delta, N * tau1 / K * (1 - (1 - a) ** k),
                                           rtol=1e-12, atol=1e-15)
        finals[method] = delta
    np.testing.assert_allclose(finals["zoh"], N * tau1 / K, rtol=1e-10)
    np.testing.assert_allclose(finals["euler"], finals["zoh"], rtol=1e-10)


def run_quantized_ramp(cutoff_hz: float, steps: int = 400) -> np.ndarray:
    """q_rough − q_l on a constant-velocity ramp read by a 1e6 counts/rev encoder."""
    drives = fanuc_test_drives(motor_coulomb=[0.0] * 6)
    rough, context = make_rough(drives, velocity_filter_cutoff_hz=cutoff_hz)
    N = drives.arrays()["gear_ratio"]
    w_m = np.linspace(1.0, 3.0, 6)  # motor speed [rad/s]
    tau = drives.arrays()["motor_damping"] * w_m  # r = 0: no deflection, q_l = N⁻¹ q_m
    errors = []
    for k in range(steps):
        q_true = w_m * k * DT + 0.123
        step(rough, context, {"motor_position": np.floor(q_true / QUANTUM) * QUANTUM,
                              "motor_torque": tau})
        errors.append(outputs(rough, context, "q_rough")[0] - q_true / N)
    return np.asarray(errors)[50:]


def test_quantization_noise_is_bounded_and_reduced_by_the_velocity_filter():
    drives = fanuc_test_drives()
    N, K, J_m, D_m = (drives.arrays()[f] for f in ("gear_ratio", "joint_stiffness",
                                                   "motor_inertia", "motor_damping"))
    raw = run_quantized_ramp(0.0)
    filtered = run_quantized_ramp(100.0)
    # Raw differences: |q̈_m error| < 2 quanta/dt², |v_m error| < quantum/dt; the lag has unit
    # DC gain and a positive pole, and N⁻¹q_m carries < quantum/N.
    bound = QUANTUM / N + N / K * (J_m * 2 * QUANTUM / DT ** 2 + D_m * QUANTUM / DT)
    assert (np.abs(raw) <= bound).all()
    assert (np.abs(filtered) <= bound).all()
    # The 100 Hz first-order filter passes |H| = α/(2 − α) = 0.30 at Nyquist, where the
    # second difference of the quantization error lives.
    rms = lambda e: np.sqrt(np.mean(e ** 2, axis=0))  # noqa: E731
    assert (rms(filtered) < 0.5 * rms(raw)).all()


def test_non_finite_sample_is_held_and_flagged():
    drives = fanuc_test_drives(motor_coulomb=[0.0] * 6)
    rough, context = make_rough(drives, velocity_filter_cutoff_hz=0.0)
    N = drives.arrays()["gear_ratio"]
    w_m = np.linspace(1.0, 3.0, 6)
    tau = drives.arrays()["motor_damping"] * w_m
    for k in range(60):  # the start (v_m = 0 at the first sample) decays as 0.61^k
        step(rough, context, {"motor_position": w_m * k * DT, "motor_torque": tau})
    held = outputs(rough, context, "q_rough", "v_rough")
    bad = w_m * 60 * DT
    bad[2] = np.nan
    step(rough, context, {"motor_position": bad})
    q, v, valid = outputs(rough, context, "q_rough", "v_rough", "sample_valid")
    assert valid[0] == 0.0
    np.testing.assert_array_equal(q, held[0])
    np.testing.assert_array_equal(v, held[1])
    assert all(np.isfinite(context.get_discrete_state(i).get_value()).all()
               for i in range(context.num_discrete_state_groups()))
    step(rough, context, {"motor_position": w_m * 61 * DT, "motor_torque": tau})
    q, v, valid = outputs(rough, context, "q_rough", "v_rough", "sample_valid")
    assert valid[0] == 1.0
    np.testing.assert_allclose(q, w_m * 61 * DT / N, atol=1e-12)
    np.testing.assert_allclose(v, w_m / N, rtol=1e-9)  # differenced over the 2-sample gap


@pytest.mark.parametrize("change, match", [
    (dict(joint_stiffness=[2e5, 2e5, 0.0, 3e4, 2e4, 1e4]), r"joint_stiffness\[2\].*0\.0"),
    (dict(gear_ratio=[120.0, -1.0, 100.0, 80.0, 80.0, 50.0]), r"gear_ratio\[1\].*-1\.0"),
    (dict(motor_inertia=[1e-3] * 5), r"motor_inertia.*6 entries"),
])
def test_bad_nominal_drives_raise_config_error(change, match):
    with pytest.raises(ConfigError, match=match):
        make_rough(fanuc_test_drives(**change))


def test_drives_for_another_robot_and_bad_settings_raise_config_error():
    five = DriveParameters(**{f.name: getattr(fanuc_test_drives(), f.name)[:5]
                              for f in dc.fields(DriveParameters)})
    with pytest.raises(ConfigError, match="6 entries"):
        make_rough(five)
    with pytest.raises(ConfigError, match="discretization.*'tustin'"):
        make_rough(discretization="tustin")
    with pytest.raises(ConfigError, match="velocity_filter_cutoff_hz.*-1"):
        make_rough(velocity_filter_cutoff_hz=-1.0)
    with pytest.raises(ConfigError, match="time_step"):
        MotorSideRoughEstimator(config=RoughEstimatorConfig(drives=fanuc_test_drives()),
                                time_step=0.0)


def test_config_loads_from_yaml_with_nested_drives():
    """The model is named once, in the estimator config; the stage takes it from there."""
    config = load_config(EstimatorConfig, data="""
model: planar_2link
rough:
  use_desired_acceleration: true
  drives:
    gear_ratio: [100, 80]
    motor_inertia: [1e-3, 1e-3]
    motor_damping: [0, 0]
    motor_coulomb: [0, 0]
    joint_stiffness: [1e4, 1e4]
    joint_damping: [10, 10]
    load_damping: [0, 0]
    load_coulomb: [0, 0]
""")
    rough = MotorSideRoughEstimator(config=config.rough, time_step=DT, model=config.model)
    assert rough.num_joints == 2
    with pytest.raises(ConfigError, match="unknown"):
        load_config(EstimatorConfig, data="rough:\n  model: planar_2link\n")
    assert rough.HasInputPort("motor_acceleration_desired")
