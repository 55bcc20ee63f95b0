"""No truth value reaches an estimator: the estimator is built from the nominal model and the
sensor data only. Change any truth value of the scenario (its drawn plant and sensor errors)
or of a log (``meta["truth"]``): the estimator configuration and its outputs on the same
sensor data do not change."""

import ast
import dataclasses as dc
from pathlib import Path

import numpy as np
import pytest

import drake_jointest.estimators as estimators_package
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.methods import estimate_methods
from drake_jointest.logs.format import Log
from drake_jointest.station.estimation_diagram import (
    configure_for_log,
    configure_for_scenario,
)
from drake_jointest.station.scenario import load_scenario, randomized
from drake_jointest.station.sim_cell import simulate

SHORT = 1.2  # s: the static start and the first motion


@pytest.fixture(scope="module")
def realistic():
    return load_scenario("realistic")


@pytest.fixture(scope="module")
def realistic_log(realistic):
    return simulate(dc.replace(realistic, duration=SHORT))


def test_the_realistic_robot_is_not_the_twin(realistic):
    """The truth differs from the nominal model (else the next tests could not fail)."""
    ideal = load_scenario("ideal")
    truth, twin = realistic.truth_record(), ideal.truth_record()
    assert truth["stiffness_nm_rad"] != twin["stiffness_nm_rad"]
    assert truth["accel_mount"] != twin["accel_mount"]
    assert truth["accel_delay_s"] > 0.0


@pytest.mark.parametrize("robot_seed", [1, 2])
def test_the_estimator_config_ignores_the_truth_of_the_scenario(realistic, robot_seed):
    other = randomized(realistic, robot_seed=robot_seed)
    assert other.truth_record() != realistic.truth_record()
    assert (configure_for_scenario(EstimatorConfig(), other)
            == configure_for_scenario(EstimatorConfig(), realistic))


def test_the_estimates_ignore_the_truth_in_the_log(realistic, realistic_log):
    other = randomized(realistic, robot_seed=3)
    relabelled = Log(t=realistic_log.t, channels=dict(realistic_log.channels),
                     meta={**realistic_log.meta, "truth": other.truth_record()})
    assert (configure_for_log(EstimatorConfig(), relabelled)
            == configure_for_log(EstimatorConfig(), realistic_log))
    methods = ("Motor", "KKF-Online", "KKF-Offline")
    a = estimate_methods(realistic_log, methods=methods).estimates
    b = estimate_methods(relabelled, methods=methods).estimates
    for name in methods:
        for x, y in zip((a[name].q, a[name].v, a[name].a), (b[name].q, b[name].v, b[name].a)):
            np.testing.assert_array_equal(x, y)


def test_the_estimators_read_only_sensor_data_and_nominal_models():
    """No module of estimators/ imports the error models or the scenario, nor names a truth
    channel or ``meta["truth"]``."""
    forbidden_modules = ("drake_jointest.plant.errors", "drake_jointest.sensors.errors",
                         "drake_jointest.station", "drake_jointest.experiments")
    forbidden_names = {"truth", "q_load", "v_load", "a_load", "tcp_pose"}
    folder = Path(estimators_package.__file__).parent
    paths = sorted(folder.rglob("*.py"))
    assert folder / "calibration" / "batch.py" in paths   # subpackages are read too
    for path in paths:
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert not (node.module or "").startswith(forbidden_modules), (path, node.module)
            if isinstance(node, ast.Import):
                for alias in node.names:
                    assert not alias.name.startswith(forbidden_modules), (path, alias.name)
            if isinstance(node, ast.Constant) and isinstance(node.value, str):
                assert node.value not in forbidden_names, (path.name, node.value)
