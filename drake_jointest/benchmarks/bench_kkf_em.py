"""Speed of the kinematic Kalman filter stage: batch EM/smoother (numba) and the online bank.

    python -m drake_jointest.benchmarks.bench_kkf_em [--quick]

``run(quick)`` returns the figures as a dict (the ``bench`` command reuses it). Targets from the
issue: EM 50 iterations, 6 joints × 5512 samples ≤ 0.1 s after JIT warm-up; online bank
≤ 25 µs per step for 6 joints. Reference libraries are timed on a smaller job and scaled
linearly (their cost is linear in samples, joints and iterations); the result says so.
"""

import argparse
import importlib.util
import json
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from drake_jointest.estimators.kkf import KinematicKalmanFilterBank, KkfConfig
from drake_jointest.estimators.kkf_batch import em_fit, rts_smoother

DT = 1e-3
PAPER_SAMPLES = 5512  # the 5.512 s trajectory of §IV-A at 1 kHz


def _data(T, n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    q = np.sin(2 * np.pi * 0.5 * t)[:, None] * np.linspace(0.2, 1.0, n)
    a = -(2 * np.pi * 0.5) ** 2 * q
    return q + rng.normal(scale=1e-4, size=q.shape), a + rng.normal(scale=0.3, size=q.shape)


def _best(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _em(y, u, iterations):
    return em_fit(y, u, DT, max_iterations=iterations, tolerance=-np.inf,
                  static_samples=min(200, len(y) // 2))


def _pykalman_em_seconds(y, u, iterations):
    """pykalman on one joint; returns seconds for that single joint."""
    from pykalman import (
        KalmanFilter,  # optional (the bench extra): imported only when present
    )
    A = np.array([[1.0, DT], [0.0, 1.0]])
    B = np.array([0.5 * DT * DT, DT])
    kf = KalmanFilter(transition_matrices=A, observation_matrices=np.array([[1.0, 0.0]]),
                      transition_covariance=np.diag([1e-12, 1e-7]),
                      observation_covariance=np.array([[1e-8]]),
                      transition_offsets=u[:-1, 0, None] * B, observation_offsets=np.zeros(1),
                      initial_state_mean=np.zeros(2), initial_state_covariance=np.eye(2),
                      em_vars=["transition_covariance", "observation_covariance",
                               "initial_state_mean", "initial_state_covariance"])
    t0 = time.perf_counter()
    kf.em(y[:, :1], n_iter=iterations)
    return time.perf_counter() - t0


def _filterpy_smoother_seconds(y, u):
    """filterpy batch_filter + rts_smoother on one joint (its RTS has no input term: timing
    only)."""
    from filterpy.kalman import KalmanFilter  # optional (the bench extra), as pykalman
    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    kf.F = np.array([[1.0, DT], [0.0, 1.0]])
    kf.B = np.array([[0.5 * DT * DT], [DT]])
    kf.H = np.array([[1.0, 0.0]])
    kf.Q, kf.R, kf.P = np.diag([1e-12, 1e-7]), np.array([[1e-8]]), np.eye(2)
    t0 = time.perf_counter()
    xs, Ps, _, _ = kf.batch_filter(y[:, :1], us=u[:, :1, None])
    kf.rts_smoother(xs, Ps)
    return time.perf_counter() - t0


def _bank_us_per_step(mode, n, steps):
    config = KkfConfig(mode=mode, initial="config", P1=[[1e-4, 0.0, 1e-2]] * n,
                       Q=[[1e-12, 0.0, 1e-7]] * n, R=[1e-8] * n)
    bank = KinematicKalmanFilterBank(num_joints=n, time_step=DT, config=config)
    simulator = Simulator(bank)
    context = simulator.get_mutable_context()
    bank.GetInputPort("q_rough").FixValue(context, np.full(n, 0.1))
    bank.GetInputPort("a_estimate").FixValue(context, np.full(n, 0.5))
    simulator.AdvanceTo(10 * DT)  # JIT warm-up
    t0 = time.perf_counter()
    simulator.AdvanceTo((10 + steps) * DT)
    return (time.perf_counter() - t0) / steps * 1e6


def _exponent(sizes, seconds):
    return float(np.polyfit(np.log(sizes), np.log(seconds), 1)[0])


def run(quick: bool = False, skip: tuple[str, ...] = ()) -> dict:
    """The figures; ``skip`` names optional libraries (pykalman, filterpy) not to compare
    against (missing ones are skipped too, with a note)."""
    out: dict = {}
    skip = set(skip) | {lib for lib in ("pykalman", "filterpy")
                        if importlib.util.find_spec(lib) is None}
    n, T = 6, PAPER_SAMPLES
    y, u = _data(T, n)

    t0 = time.perf_counter()
    _em(y[:50], u[:50], 1)  # first call: numba compile (or load from the on-disk cache)
    out["em_first_call_compile_s"] = time.perf_counter() - t0
    out["em_50it_6j_5512_s"] = _best(lambda: _em(y, u, 50), 2 if quick else 5)

    if "pykalman" in skip:
        out["pykalman_em_50it_6j_5512_s_scaled"] = out["em_speedup_vs_pykalman"] = None
        out["pykalman_scaling_note"] = "pykalman not installed: comparison skipped"
    else:
        pk_iters = 1 if quick else 3
        pk = _pykalman_em_seconds(y, u, pk_iters)
        out["pykalman_em_50it_6j_5512_s_scaled"] = pk * n * 50 / pk_iters
        out["pykalman_scaling_note"] = (f"pykalman timed on 1 joint x {pk_iters} "
                                        f"iteration(s), scaled linearly to {n} joints x 50 "
                                        f"iterations")
        out["em_speedup_vs_pykalman"] = (out["pykalman_em_50it_6j_5512_s_scaled"]
                                         / out["em_50it_6j_5512_s"])

    x1, P1 = np.zeros(2), np.eye(2)
    Q, R = np.diag([1e-12, 1e-7]), 1e-8
    rts_smoother(y[:20], u[:20], DT, x1, P1, Q, R)
    out["smoother_6j_5512_s"] = _best(lambda: rts_smoother(y, u, DT, x1, P1, Q, R), 5)
    if "filterpy" in skip:
        out["filterpy_smoother_6j_5512_s_scaled"] = out["smoother_speedup_vs_filterpy"] = None
        out["filterpy_scaling_note"] = "filterpy not installed: comparison skipped"
    else:
        out["filterpy_smoother_6j_5512_s_scaled"] = _filterpy_smoother_seconds(y, u) * n
        out["filterpy_scaling_note"] = "filterpy timed on 1 joint, scaled linearly to 6 joints"
        out["smoother_speedup_vs_filterpy"] = (out["filterpy_smoother_6j_5512_s_scaled"]
                                               / out["smoother_6j_5512_s"])

    steps = 2000 if quick else 20000
    out["kkf_bank_us_per_step_6j_adaptive"] = _bank_us_per_step("adaptive", n, steps)
    out["kkf_bank_us_per_step_6j_fixed"] = _bank_us_per_step("fixed", n, steps)

    iters = 10 if quick else 50
    lengths = [PAPER_SAMPLES, 10 * PAPER_SAMPLES] + ([] if quick else [100 * PAPER_SAMPLES])
    t_secs = []
    n_sweep = 2  # 550 s × 6 joints would need ~0.9 GB of work arrays; the cost is linear in n
    for L in lengths:
        yl, ul = _data(L, n_sweep, seed=1)
        t_secs.append(_best(lambda: _em(yl, ul, iters), 2 if L > 10 * PAPER_SAMPLES else 3))
    out["em_seconds_vs_duration"] = {f"{L * DT:.1f}s": s for L, s in zip(lengths, t_secs)}
    out["em_scaling_exponent_T"] = _exponent(lengths, t_secs)
    out["em_scaling_T_joints"] = n_sweep
    joints = [2, 6, 12]
    n_secs = []
    for nj in joints:
        yn, un = _data(PAPER_SAMPLES, nj, seed=2)
        n_secs.append(_best(lambda: _em(yn, un, iters), 3))
    out["em_seconds_vs_joints"] = {str(nj): s for nj, s in zip(joints, n_secs)}
    out["em_scaling_exponent_n"] = _exponent(joints, n_secs)
    out["em_scaling_iterations"] = iters
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and sizes")
    args = parser.parse_args()
    print(json.dumps(run(args.quick), indent=2))


if __name__ == "__main__":
    main()
