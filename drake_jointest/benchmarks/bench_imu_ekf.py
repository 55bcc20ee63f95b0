"""Speed of the cascade IMU EKF (Wang, Chen & Tomizuka 2013): cost per filter step of the
Drake system in a Simulator and of the compiled kernel alone, for the 2-joint gimbal and the
6-joint FANUC chain, at 75 Hz and 1 kHz. Target: <= 30 us per joint-step.

    python -m drake_jointest.benchmarks.bench_imu_ekf [--quick]
"""

from __future__ import annotations

import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_jointest.estimators.imu_ekf import (
    AddCascadeImuEkf,
    ImuEkfConfig,
    run_cascade_imu_ekf,
)
from drake_jointest.kinematics import SerialChain
from drake_jointest.plant.rigid import SharedRigidRobot


def _inputs(chain: SerialChain, offsets: np.ndarray, steps: int):
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, (steps, chain.num_joints))
    return chain.imu_signals(q, 0.5 * q, 0.1 * q, offsets)


def _system_us_per_step(chain, offsets, config, seconds: float) -> float:
    gyro, accel = _inputs(chain, offsets, 1)
    builder = DiagramBuilder()
    AddCascadeImuEkf(builder, chain=chain, sensor_offsets=offsets, config=config,
                     link_gyro=builder.AddSystem(ConstantVectorSource(gyro[0])).get_output_port(),
                     link_accel=builder.AddSystem(ConstantVectorSource(accel[0])).get_output_port())
    sim = Simulator(builder.Build())
    sim.AdvanceTo(10.0 / config.rate_hz)   # warm up (numba dispatch, allocations)
    steps = int(round(seconds * config.rate_hz))
    start = time.perf_counter()
    sim.AdvanceTo(sim.get_context().get_time() + seconds)
    return (time.perf_counter() - start) / steps * 1e6


def _kernel_us_per_step(chain, offsets, config, steps: int) -> float:
    gyro, accel = _inputs(chain, offsets, steps)
    kw = dict(chain=chain, sensor_offsets=offsets, config=config)
    run_cascade_imu_ekf(**kw, link_gyro=gyro[:10], link_accel=accel[:10])
    start = time.perf_counter()
    run_cascade_imu_ekf(**kw, link_gyro=gyro, link_accel=accel)
    return (time.perf_counter() - start) / steps * 1e6


def run(quick: bool = False) -> dict:
    chains = {
        "gimbal_2dof": SharedRigidRobot("gimbal_2dof").chain,
        "fanuc_6dof": SharedRigidRobot("fanuc_m16ib20").chain,
    }
    seconds = 2.0 if quick else 10.0
    results = {}
    for name, chain in chains.items():
        offsets = np.tile([0.05, 0.02, 0.03], (chain.num_joints, 1))
        for approximation in ("fol", "ut"):
            for rate in (75.0, 1000.0):
                config = ImuEkfConfig(rate_hz=rate, approximation=approximation)
                sim_us = _system_us_per_step(chain, offsets, config, seconds * 75.0 / rate * 4)
                ker_us = _kernel_us_per_step(chain, offsets, config, 20_000 if quick else 100_000)
                key = f"{name}/{approximation}/{int(rate)}Hz"
                results[key] = {
                    "joints": chain.num_joints,
                    "system_us_per_step": round(sim_us, 2),
                    "system_us_per_joint_step": round(sim_us / chain.num_joints, 2),
                    "kernel_us_per_step": round(ker_us, 3),
                }
    return results


if __name__ == "__main__":
    for key, r in run(quick="--quick" in sys.argv[1:]).items():
        print(f"{key:28s} system {r['system_us_per_step']:7.2f} us/step "
              f"({r['system_us_per_joint_step']:6.2f} us/joint-step)  kernel "
              f"{r['kernel_us_per_step']:6.3f} us/step")
