"""Per-step cost of the first estimation stage at 1 kHz on the 6-DOF arm: the motor-side rough
estimator (eq. 3) and the inverse differential kinematics (eq. 12-16), alone and chained.

Each figure is the simulated wall time per 1 kHz tick of a diagram with that stage fed by
constant sources, minus the same diagram without the stage (simulator and source overhead).
Best of ``repeats`` runs. ``python -m drake_jointest.benchmarks.bench_stage1 [--quick]``.
"""

import argparse
import json
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, ZeroOrderHold

from drake_jointest.estimators.idk import (
    AddInverseDifferentialKinematics,
    ConnectRoughEstimates,
    IdkConfig,
)
from drake_jointest.estimators.rough import (
    AddMotorSideRoughEstimator,
    RoughEstimatorConfig,
)
from drake_jointest.station.scenario import default_scenario

DT = 1e-3


def _diagram(stages: str):
    builder = DiagramBuilder()
    sources = {name: builder.AddSystem(ConstantVectorSource(value)) for name, value in (
        ("motor_position", np.linspace(10.0, 40.0, 6)), ("motor_torque", np.linspace(1, 2, 6)),
        ("q", np.linspace(0.1, 0.6, 6)), ("v", np.linspace(0.1, 0.3, 6)),
        ("ee_accel", np.array([0.3, -0.2, 9.81])))}
    rough = idk = None
    if "rough" in stages:  # nominal drives: the FANUC's shipped drives.yaml
        rough = AddMotorSideRoughEstimator(builder, config=RoughEstimatorConfig(),
                                           time_step=DT)
        for port in ("motor_position", "motor_torque"):
            builder.Connect(sources[port].get_output_port(), rough.GetInputPort(port))
    if "idk" in stages:
        idk = AddInverseDifferentialKinematics(builder, config=IdkConfig(
            accel=default_scenario().nominal_accel_mount()), time_step=DT)
        builder.Connect(sources["ee_accel"].get_output_port(), idk.GetInputPort("ee_accel"))
        if rough is not None:
            ConnectRoughEstimates(builder, rough, idk)
        else:
            builder.Connect(sources["q"].get_output_port(), idk.GetInputPort("q_rough"))
            builder.Connect(sources["v"].get_output_port(), idk.GetInputPort("v_rough"))
    if rough is None and idk is None:  # overhead: a 1 kHz periodic system doing nothing
        zoh = builder.AddSystem(ZeroOrderHold(DT, 6))
        builder.Connect(sources["q"].get_output_port(), zoh.get_input_port())
    return builder.Build()


def _us_per_step(stages: str, steps: int, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        simulator = Simulator(_diagram(stages))
        simulator.AdvanceTo(10 * DT)  # warm-up: caches, numba
        start = time.process_time()
        simulator.AdvanceTo(10 * DT + steps * DT)
        best = min(best, (time.process_time() - start) / steps * 1e6)
    return best


def run(quick: bool = False) -> dict:
    """Returns {"rough_us_per_step", "idk_us_per_step", "stage1_us_per_step",
    "overhead_us_per_step", "target_us_per_step"}."""
    steps, repeats = (500, 3) if quick else (5000, 5)
    overhead = _us_per_step("", steps, repeats)
    result = {
        "overhead_us_per_step": overhead,
        "rough_us_per_step": _us_per_step("rough", steps, repeats) - overhead,
        "idk_us_per_step": _us_per_step("idk", steps, repeats) - overhead,
        "stage1_us_per_step": _us_per_step("rough+idk", steps, repeats) - overhead,
        "target_us_per_step": 50.0,
        "steps": steps,
    }
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short runs (smoke test)")
    print(json.dumps(run(parser.parse_args().quick), indent=2))
