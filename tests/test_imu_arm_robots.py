"""The IMU-arm study over drawn robots (experiments/imu_arm_robots.py)."""

import dataclasses as dc

import numpy as np
import pytest

from drake_jointest.experiments.imu_arm_robots import (
    ratio_summary,
    robot_imu_scenario,
    robots_markdown,
    robots_study,
)
from drake_jointest.station.scenario import load_scenario


def test_ratio_summary_is_the_per_joint_statistics():
    r = np.array([[0.9, 1.2], [1.1, 1.0], [1.0, 0.8]])
    s = ratio_summary(r)
    np.testing.assert_allclose(s["mean"], [1.0, 1.0])
    np.testing.assert_allclose(s["sd"], [0.1, 0.2])
    np.testing.assert_allclose(s["max"], [1.1, 1.2])
    np.testing.assert_allclose(s["fraction_at_most_1"], [2 / 3, 2 / 3])
    assert ratio_summary(r[:1])["sd"] == [0.0, 0.0]


def test_each_robot_has_its_own_plant_and_imu_errors():
    scenario = load_scenario("realistic")
    a, b = (robot_imu_scenario(scenario, robot_seed=s) for s in (0, 1))
    assert a.robot.errors != b.robot.errors
    assert a.sensors.errors.link_imus != b.sensors.errors.link_imus
    assert a.seed == b.seed == scenario.seed
    assert robot_imu_scenario(scenario, robot_seed=1) == b


@pytest.fixture(scope="module")
def study():
    scenario = dc.replace(load_scenario("realistic"), duration=1.5)
    return robots_study(scenario, robot_seeds=[0, 3])


def test_the_ratios_are_the_robots_own(study):
    robots = list(study["robots"].values())
    assert list(study["robots"]) == [0, 3]
    assert robots[0]["joints"]["Motor"]["rms_deg"] != robots[1]["joints"]["Motor"]["rms_deg"]
    ratio = np.array([np.divide(r["joints"]["EKF+Motor"]["rms_v_deg_s"],
                                r["joints"]["KKF-Online"]["rms_v_deg_s"]) for r in robots])
    s = study["ratios"]["EKF+Motor/KKF-Online"]["velocity"]
    np.testing.assert_allclose(s["mean"], ratio.mean(axis=0))
    np.testing.assert_allclose(s["max"], ratio.max(axis=0))
    np.testing.assert_allclose(study["nees_inside_95_min"], np.min(
        [r["ekf_motor_nees_inside_95"] for r in robots], axis=0))
    assert set(study["ratios"]) == {"EKF+Motor/KKF-Online", "KKF-Online/Motor"}
    text = robots_markdown(study)
    assert "EKF+Motor/KKF-Online over 2 robots" in text and text.count("| angle |") == 2
