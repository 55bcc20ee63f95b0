"""Shared fixtures: the rigid FANUC robot and one simulated square-path run (and its
estimates) per test session."""

import numpy as np
import pytest
from hypothesis import settings

# Property tests are seeded like every other random source: the same examples on every run
# (a failure is then reproducible, and CI cannot go red by chance).
settings.register_profile("derandomized", derandomize=True, print_blob=True)
settings.load_profile("derandomized")


@pytest.fixture(scope="session")
def robot():
    """The rigid FANUC M-16iB/20 (a finalized plant, for kinematics and dynamics queries),
    parsed once: its users (tests/test_ik.py, tests/test_trajectory.py) only query it, each
    query on a context of its own, and never add it to a diagram."""
    from drake_jointest.plant.rigid import MakeRigidRobot

    return MakeRigidRobot("fanuc_m16ib20")


@pytest.fixture(scope="session")
def square_path_log():
    """The default scenario (FANUC M-16iB/20, 10 cm square, 5.512 s) simulated once."""
    from drake_jointest.station.scenario import load_scenario
    from drake_jointest.station.sim_cell import simulate

    return simulate(load_scenario("ideal"))


@pytest.fixture(scope="session")
def square_path_estimates(square_path_log):
    """Every Table I method on the shared square-path log."""
    from drake_jointest.experiments.methods import METHODS, estimate_methods

    return estimate_methods(square_path_log, methods=METHODS)


@pytest.fixture(scope="session")
def square_path_report(square_path_log, square_path_estimates):
    """report.json content of the shared run."""
    from drake_jointest.experiments.report import evaluate_study

    return evaluate_study(square_path_log, square_path_estimates.estimates)


@pytest.fixture(scope="session")
def realistic_report():
    """(log, estimates, report.json content) of every Table I method on the realistic robot
    (the nominal model plus the errors frozen in scenarios/realistic.yaml)."""
    from drake_jointest.experiments.methods import METHODS, estimate_methods
    from drake_jointest.experiments.report import evaluate_study
    from drake_jointest.station.scenario import load_scenario
    from drake_jointest.station.sim_cell import simulate

    log = simulate(load_scenario("realistic"))
    estimates = estimate_methods(log, methods=METHODS).estimates
    return log, estimates, evaluate_study(log, estimates)


def _fusion_system_theta(log, signals, **kw):
    """theta of an ImuEncoderFusion in a diagram fed the log rows ``signals`` (port keyword of
    AddImuEncoderFusion -> rows) by zero-order holds; the sink publishes the state before
    each tick's update, so row k+1 holds tick k's result."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from drake_jointest.estimators.imu_fusion import AddImuEncoderFusion

    dt = 1e-3
    builder = DiagramBuilder()
    sources = {name: builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(
        np.append(log.t, log.t[-1] + dt), np.vstack([y, y[-1:]]).T)))
        for name, y in signals.items()}
    system = AddImuEncoderFusion(builder, time_step=dt, **kw,
                                 **{k: s.get_output_port() for k, s in sources.items()})
    sink = LogVectorOutput(system.GetOutputPort("theta"), builder, publish_period=dt)
    sim = Simulator(builder.Build())
    sim.AdvanceTo(log.t[-1])
    return sink.FindLog(sim.get_context()).data().T


@pytest.fixture(scope="session")
def fusion_system_theta():
    """:func:`_fusion_system_theta`, for the tests that compare the ImuEncoderFusion system
    with the batch run (test_imu_arm, test_imu_clocks)."""
    return _fusion_system_theta
