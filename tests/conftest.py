"""Shared fixtures: the rigid FANUC robot and one simulated square-path run (and its
estimates) per test session."""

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
