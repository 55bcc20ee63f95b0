"""The accelerometer mount has one home: the source declares it (a simulated log records the
nominal mount of its scenario in ``meta["accel_mount"]``), the estimator takes it from there,
and an explicit estimator config overrides it with one line said."""

import dataclasses as dc

import numpy as np
import pytest

from drake_jointest.estimators.idk import SensorMount
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.methods import estimate_methods
from drake_jointest.experiments.report import evaluate_study
from drake_jointest.logs.format import Log
from drake_jointest.station.estimation_diagram import (
    configure_for_log,
    configure_for_scenario,
)
from drake_jointest.station.scenario import load_scenario
from drake_jointest.station.sim_cell import simulate
from drake_jointest.validation import ConfigError

#: A mount far from the package's usual one: another lever arm and a tilted sensor frame.
MOVED = SensorMount(body="link_6", xyz=[0.04, 0.06, 0.12], rpy=[0.3, -0.25, 0.6])


@pytest.fixture(scope="module")
def moved_log() -> Log:
    scenario = load_scenario("ideal")
    accel = dc.replace(scenario.sensors.ee_accel, xyz=list(MOVED.xyz), rpy=list(MOVED.rpy))
    return simulate(dc.replace(scenario, sensors=dc.replace(scenario.sensors, ee_accel=accel)))


def test_a_simulated_log_records_its_nominal_mount(moved_log):
    assert SensorMount.from_meta(moved_log.meta["accel_mount"]) == MOVED


def test_the_moved_mount_is_estimated_without_any_config(moved_log):
    """No --config: the estimator uses the log's mount, and KKF-Offline beats Motor on the
    TCP in position, velocity and acceleration."""
    notes = []
    result = estimate_methods(moved_log, methods=("Motor", "KKF-Offline"), progress=notes.append)
    assert result.config.idk.accel == MOVED
    assert not any("overrides" in n for n in notes)
    tcp = evaluate_study(moved_log, result.estimates)["tcp_rms"]
    for q in ("pos_mm", "vel_mm_s", "acc_mm_s2"):
        assert tcp["KKF-Offline"][q] < tcp["Motor"][q], (q, tcp)


def test_an_explicit_mount_overrides_the_log_and_says_so_in_one_line(moved_log):
    package_mount = load_scenario("ideal").nominal_accel_mount()
    config, notes = configure_for_log(EstimatorConfig().with_accel_mount(package_mount),
                                      moved_log)
    assert config.idk.accel == package_mount
    assert len(notes) == 1 and "overrides the log's" in notes[0] and "\n" not in notes[0]
    # The same mount as the log's: nothing to say.
    _, notes = configure_for_log(EstimatorConfig().with_accel_mount(MOVED), moved_log)
    assert notes == []


def test_a_log_without_a_mount_needs_one_in_the_config(moved_log):
    bare = Log(t=moved_log.t, channels=dict(moved_log.channels),
               meta={k: v for k, v in moved_log.meta.items() if k != "accel_mount"})
    with pytest.raises(ConfigError, match=r"meta\['accel_mount'\].*idk\.accel"):
        configure_for_log(EstimatorConfig(), bare)
    config, _ = configure_for_log(EstimatorConfig().with_accel_mount(MOVED), bare)
    assert config.idk.accel == MOVED


def test_the_model_is_taken_from_the_log_or_a_mismatch_is_refused(moved_log):
    other = Log(t=moved_log.t, channels=dict(moved_log.channels),
                meta={**moved_log.meta, "model": "planar_2link"})
    config, _ = configure_for_log(EstimatorConfig(), other)
    assert config.model == "planar_2link"
    with pytest.raises(ConfigError, match="planar_2link.*fanuc_m16ib20"):
        configure_for_log(EstimatorConfig(), other, adopt_model=False)


def test_the_scenario_mount_reaches_a_live_estimator():
    scenario = load_scenario("ideal")
    accel = dc.replace(scenario.sensors.ee_accel, xyz=list(MOVED.xyz), rpy=list(MOVED.rpy))
    moved = dc.replace(scenario, sensors=dc.replace(scenario.sensors, ee_accel=accel))
    assert configure_for_scenario(EstimatorConfig(), moved).idk.accel == MOVED
    # An explicit mount is kept.
    explicit = EstimatorConfig().with_accel_mount(scenario.nominal_accel_mount())
    assert np.allclose(configure_for_scenario(explicit, moved).idk.accel.xyz,
                       scenario.sensors.ee_accel.xyz)
