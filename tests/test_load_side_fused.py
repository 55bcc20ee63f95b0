"""Issue 16: the fused estimator update is its stages' kernels in sequence, to the bit, and
the IDK's run-time kinematics are the forward recursion's passes, to the bit (the fast paths
of the per-tick kernel reorder no arithmetic)."""

import dataclasses as dc
import math

import numpy as np
import pytest
from test_estimate_memory import smooth_log
from test_idk import MOUNT, PLANAR_TIP, make_idk, random_state, run_core

from drake_jointest.estimators.idk import SensorMount, idk_stage_step
from drake_jointest.estimators.kkf import bank_step, install_static_conditions
from drake_jointest.estimators.load_side import (
    EstimatorConfig,
    LoadSideEstimatorCore,
    PrefilterConfig,
)
from drake_jointest.estimators.prefilter import lowpass_step
from drake_jointest.estimators.rough import rough_stage_step
from drake_jointest.kinematics.recursion import measurement_into, propagate_link
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.scenario import load_scenario

DT = 1e-3


def kernel_link(R_JF, r, w, a, p, theta, theta_dot, theta_ddot):
    """One link of the recursion by its kernels: propagate_link to F_i's (w, a, p) with
    ``R_JF``, measurement_into to the specific force at r when ``R_JF`` is None."""
    if R_JF is None:
        out = np.empty(3)
        measurement_into(w, a, p, theta, theta_dot, theta_ddot, r, out)
        return out
    w2, a2, p2 = np.empty(3), np.empty(3), np.empty(3)
    propagate_link(R_JF, r, w, a, p, theta, theta_dot, theta_ddot, w2, a2, p2)
    return w2, a2, p2


def python_link(R_JF, r, w, a, p, theta, theta_dot, theta_ddot):
    """:func:`kernel_link` in plain Python floats: eq. (4)-(6) in the operation order the
    kernels have always had, written out here once more so that a change of the order in
    recursion's building blocks (shared by propagate_link, measurement_into and the IDK's
    passes, which then still agree with each other) changes bits against it. math.cos and
    math.sin are the C library's, as numba's are."""
    r, w, a, p = (np.asarray(x, float).tolist() for x in (r, w, a, p))
    c, s = math.cos(theta), math.sin(theta)

    def rz_t(v0, v1, v2):
        return c * v0 + s * v1, -s * v0 + c * v1, v2

    def cross(x, y):
        return x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]

    wJ = rz_t(w[0], w[1], w[2] + theta_dot)                                        # eq. (4)
    aJ = rz_t(a[0] + theta_dot * w[1], a[1] - theta_dot * w[0], a[2] + theta_ddot)  # eq. (5)
    pJ = rz_t(p[0], p[1], p[2])
    axr, wwr = cross(aJ, r), cross(wJ, cross(wJ, r))
    y = np.array([pJ[k] + axr[k] + wwr[k] for k in range(3)])                      # eq. (6)
    if R_JF is None:
        return y
    R = np.asarray(R_JF, float).tolist()
    return tuple(np.array([R[0][k] * x[0] + R[1][k] * x[1] + R[2][k] * x[2] for k in range(3)])
                 for x in (wJ, aJ, y))


def recursion_constraint(arrays, q, v, f_S, link_step=kernel_link):
    """A, b of eq. (14), (16) by link + 2 full passes of the recursion (q̈ = 0, then
    q̈ = e_j), one ``link_step`` (:func:`kernel_link`, :func:`python_link`) a link."""
    R_JF, p_JF_J, g_F0, link, d_J, R_JS = arrays

    def h(qdd):
        w, a, p = np.zeros(3), np.zeros(3), -np.asarray(g_F0, float)
        for i in range(link):
            w, a, p = link_step(R_JF[i], p_JF_J[i], w, a, p, q[i], v[i], qdd[i])
        return link_step(None, d_J, w, a, p, q[link], v[link], qdd[link])

    n = q.shape[0]
    h0 = h(np.zeros(n))
    A = np.zeros((3, n))
    for j in range(link + 1):
        A[:, j] = h(np.eye(n)[j]) - h0
    b = np.array([R_JS[k, 0] * f_S[0] + R_JS[k, 1] * f_S[1] + R_JS[k, 2] * f_S[2] - h0[k]
                  for k in range(3)])
    return A, b


@pytest.mark.parametrize("model, mount, seed", [("fanuc_m16ib20", MOUNT, 1),
                                                ("fanuc_m16ib20", SensorMount(body="tcp"), 2),
                                                ("fanuc_m16ib20",
                                                 SensorMount(body="link_3", xyz=[0.2, 0, 0]), 3),
                                                ("planar_2link", PLANAR_TIP, 4)])
def test_chain_constraint_is_the_recursions_passes_bit_for_bit(model, mount, seed):
    """The IDK's passes (the q̈-independent terms once, each column from its own link) equal
    full passes of the recursion's kernels, and both equal eq. (4)-(6) written out in
    Python: the shared building blocks of kinematics/recursion.py changed no bit."""
    idk, _ = make_idk(model=model, mount=mount)
    n = idk.num_joints
    for k in range(5):
        q, v, _ = random_state(seed * 10 + k, n)
        f_S = np.random.default_rng(seed * 10 + k).normal(0.0, 5.0, 3)
        A, b = idk.chain.constraint(q, v, f_S)
        for link_step in (kernel_link, python_link):
            A_ref, b_ref = recursion_constraint(idk.chain.arrays, q, v, f_S, link_step)
            np.testing.assert_array_equal(A, A_ref, err_msg=link_step.__name__)
            np.testing.assert_array_equal(b, b_ref, err_msg=link_step.__name__)


def test_recursion_kernels_are_eq_4_6_in_their_operation_order():
    """propagate_link and measurement_into equal :func:`python_link` to the bit on random
    links and states (the IDK test above covers only the mounts' chains)."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        R_JF = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        r, w, a, p = rng.normal(0.0, 3.0, (4, 3))
        x = tuple(rng.normal(0.0, 4.0, 3))
        for R in (R_JF, None):
            for got, want in zip(np.atleast_2d(kernel_link(R, r, w, a, p, *x)),
                                 np.atleast_2d(python_link(R, r, w, a, p, *x))):
                np.testing.assert_array_equal(got, want)


def stages_in_sequence(channels: dict, *, config: EstimatorConfig) -> dict:
    """The fused core's outputs rebuilt from the stage systems' own step kernels and initial
    states (prefilter → rough → IDK → KKF bank, all on the same sample), after the same warm
    start as run_core (three ticks on the first sample without the KKF)."""
    core = LoadSideEstimatorCore(config=config, time_step=DT)
    n = core.num_joints
    lp, rough, idk, kkf = core.prefilter, core.rough, core.idk, core.kkf

    def state(system):
        ctx = system.CreateDefaultContext()
        return [ctx.get_discrete_state(i).get_value().copy()
                for i in range(ctx.num_discrete_state_groups())]

    z, yf, started = state(lp)
    rq, rv, rvalid, rx = state(rough)
    a, res, sing, v_int, ivalid, gated, sat, hidden = state(idk)
    kq, kv, kP, kE, kN, kM, kI = state(kkf)
    rough_args = rough.kernel_arguments()
    # The prefiltered IDK reads no raw rail (the fused core flags the raw reading itself).
    idk_args = idk.kernel_arguments(detect_saturation=False)
    kkf_params, floor = kkf.kernel_arguments()
    no_qdd = np.zeros(0)
    last_q_m = []

    def encoder_velocity(q_m):
        """N⁻¹q̇_m: the raw encoder's Euler difference (0 on the first sample)."""
        v = (q_m - last_q_m[0]) * rough_args.inv_N / DT if last_q_m else np.zeros(n)
        last_q_m[:] = [q_m.copy()]
        return v

    def tick(u, run_kkf):
        z_v = encoder_velocity(u[:n])
        lowpass_step(lp.sos, lp.zi, z, yf, started, u)
        rough_stage_step(yf[:n], yf[n:2 * n], no_qdd, rx, rq, rv, rvalid, *rough_args)
        idk_stage_step(rq, rv, yf[2 * n:2 * n + 3], rvalid[0] > 0.5, a, res, sing, gated, sat,
                       v_int, hidden, ivalid, *idk_args)
        if run_kkf:
            y = rq.copy() if rvalid[0] > 0.5 else np.full(n, np.nan)
            if bank_step(kq, kv, kP, kE, kN, kM, kI, y, a, z_v, kkf_params):
                install_static_conditions(kq, kv, kP, kE, kN, kM, kI, dt=DT, floor=floor)

    U = np.hstack([channels[name] for name in core.input_sizes])
    for _ in range(3):
        tick(U[0].copy(), False)
    rows = {name: [] for name in ("q_rough", "v_rough", "rough_valid", "a_estimate",
                                  "idk_residual", "idk_singular", "idk_valid", "q_estimate",
                                  "v_estimate", "kkf_covariance", "kkf_innovation",
                                  "kkf_noise_covariance", "kkf_measurement_valid")}
    for k in range(U.shape[0]):
        tick(U[k].copy(), True)
        for name, value in zip(rows, (rq, rv, rvalid, a, res, sing, ivalid, kq, kv, kP, kE, kN,
                                      kM)):
            rows[name].append(value.copy())
    return {name: np.array(r) for name, r in rows.items()}


@pytest.mark.parametrize("r_floor, velocity", [("initial", True), ("none", True),
                                               ("initial", False)])
def test_fused_update_is_the_stage_kernels_in_sequence(r_floor, velocity):
    """The path every stage system exists for (paper prefilter mode, no motor-side prior):
    every output of the fused core, stepped over a moving log whose KKF static period ends
    inside it, equals the stage kernels run one after the other on each sample, with the
    KKF's R floor on and off and the encoder velocity (the raw encoder's Euler difference)
    taken or not (the flags reach the fused core through the bank's parameters)."""
    config = configure_for_scenario(EstimatorConfig(), load_scenario("ideal"))
    config = dc.replace(config, online_prefilter=PrefilterConfig(
        mode="paper", motor_side_prior_leverage=0.0),
        kkf=dc.replace(config.kkf, r_floor=r_floor, use_motor_velocity=velocity))
    channels = smooth_log(1200, seed=11).channels
    fused = run_core(channels, config=config, prefilter=True)
    stages = stages_in_sequence(channels, config=config)
    assert stages["kkf_measurement_valid"][-1].all()  # the KKF runs past its static period
    for name, value in stages.items():
        np.testing.assert_array_equal(fused[name], value, err_msg=name)
    params, _ = LoadSideEstimatorCore(config=config, time_step=DT).kkf.kernel_arguments()
    assert params[8] == (1.0 if r_floor == "initial" else 0.0)
    assert params[9] == (1.0 if velocity else 0.0)
    if velocity:  # ... and taking it changes the estimate
        off = dc.replace(config, kkf=dc.replace(config.kkf, use_motor_velocity=False))
        without = run_core(channels, config=off, prefilter=True)
        assert np.abs(without["v_estimate"] - fused["v_estimate"]).max() > 1e-4


def test_motor_side_prior_publishes_the_stage_acceleration_bit_for_bit():
    """The default path (the IDK's shared-factor solves with the motor-side prior) publishes
    the same q̂̈_l, residual and flags as the general solve of idk_stage_step (prior off)."""
    config = configure_for_scenario(EstimatorConfig(), load_scenario("ideal"))
    off = dc.replace(config, online_prefilter=PrefilterConfig(motor_side_prior_leverage=0.0))
    channels = smooth_log(1200, seed=12).channels
    on_out = run_core(channels, config=config, prefilter=True)
    off_out = run_core(channels, config=off, prefilter=True)
    for name in ("q_rough", "v_rough", "a_estimate", "idk_residual", "idk_singular",
                 "idk_valid", "idk_gated"):
        np.testing.assert_array_equal(on_out[name], off_out[name], err_msg=name)
    assert not np.array_equal(on_out["v_estimate"], off_out["v_estimate"])  # the KKF input


def test_fused_step_frees_what_it_allocates():
    """The step re-views its arrays without numba's reference count (load_side._borrowed):
    numba's allocator still frees every block the step allocates (a view freed early, or one
    kept, would unbalance the counts)."""
    from numba.core.runtime import _nrt_python, rtsys

    config = configure_for_scenario(EstimatorConfig(), load_scenario("ideal"))
    core = LoadSideEstimatorCore(config=config, time_step=DT)
    channels = smooth_log(700, seed=13).channels
    U = np.ascontiguousarray(np.hstack([channels[name] for name in core.input_sizes]))
    context = core.CreateDefaultContext()
    Y = context.get_discrete_state(0).get_value().copy()
    X = context.get_discrete_state(1).get_value().copy()
    core._step(Y, X, U[0], True)  # compiled before counting
    _nrt_python.memsys_enable_stats()
    try:
        before = rtsys.get_allocation_stats()
        for k in range(1, U.shape[0]):
            core._step(Y, X, U[k], True)
        after = rtsys.get_allocation_stats()
    finally:
        _nrt_python.memsys_disable_stats()
    allocated = after.alloc - before.alloc
    assert allocated > 0  # the step's temporaries are counted
    assert after.free - before.free == allocated
    assert after.mi_free - before.mi_free == after.mi_alloc - before.mi_alloc


def test_a_source_without_a_needed_sensor_port_is_refused_naming_it():
    """A source that lacks a port the estimator reads is refused naming it (the rule the
    named-port wiring and the stacked core behind a simulated source share)."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_jointest.estimators.load_side import (
        AddLoadSideEstimator,
        EstimatorConfig,
    )
    from drake_jointest.validation import ConfigError

    builder = DiagramBuilder()
    ports = {name: builder.AddSystem(ConstantVectorSource(np.zeros(size))).get_output_port()
             for name, size in (("motor_position", 6), ("ee_accel", 3))}
    with pytest.raises(ConfigError, match=r"needs sensor ports \['motor_torque'\]"):
        AddLoadSideEstimator(builder, config=EstimatorConfig(), time_step=1e-3,
                             sensor_ports=ports)
