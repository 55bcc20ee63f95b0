"""The noise terms the IMU cascades share (estimators/imu_upstream.py) against finite
differences of the measurement, and the end-effector accelerometer's static rule against
Drake's gravity in the sensor frame."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_jointest.estimators.imu_fusion import end_effector_accel
from drake_jointest.estimators.imu_upstream import (
    add_mount_noise,
    add_tilt_noise,
    add_upstream_noise,
    up_state,
)
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.kinematics.recursion import measurement_into
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.validation import ConfigError, DataError


@pytest.fixture(scope="module")
def chain():
    return SerialChain.FromPlant(MakeRigidRobot("fanuc_m16ib20").plant)


def _state(chain, i, seed=0):
    rng = np.random.default_rng(seed)
    n = chain.num_joints
    th, thd, thdd = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-5, 5, n)
    w, a, p = np.zeros(3), np.zeros(3), np.zeros(3)
    up_state(chain.R_JF, chain.p_JF_J, chain.g_F0, th, thd, thdd, i, w, a, p)
    return th, thd, thdd, w, a, p


def test_lever_arm_noise_is_the_spread_of_h_over_the_lever_arm(chain):
    # lever_var J J^T with J = dh/dd by central differences of eq. (10), psi = 0.4 rad
    i = 3
    th, thd, thdd, w, a, p = _state(chain, i)
    x = np.array([th[i], thd[i], thdd[i]])
    d = np.array([0.1, 0.02, -0.03])
    psi = 0.4
    Rz = RotationMatrix.MakeZRotation(psi).matrix()
    J = np.empty((3, 3))
    y1, y2 = np.empty(3), np.empty(3)
    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-6
        measurement_into(w, a, p, x[0], x[1], x[2], d + e, y1)
        measurement_into(w, a, p, x[0], x[1], x[2], d - e, y2)
        J[:, k] = Rz.T @ (y1 - y2) / 2e-6
    R = np.zeros((4, 4))
    add_mount_noise(w, a, p, x, d, math.cos(psi), math.sin(psi), 4e-6, 1, R)
    np.testing.assert_allclose(R[1:, 1:], 4e-6 * J @ J.T, rtol=1e-6, atol=1e-12)
    assert np.all(R[0] == 0.0) and np.all(R[:, 0] == 0.0)


def test_tilt_noise_is_the_spread_of_a_turned_reading():
    # sum over three small turns of the reading, by finite differences of R(eps)^T f
    f = np.array([1.0, -3.0, 9.0])
    J = np.empty((3, 3))
    for k in range(3):
        rpy = np.zeros(3)
        rpy[k] = 1e-7
        J[:, k] = (RotationMatrix(RollPitchYaw(rpy)).matrix().T @ f - f) / 1e-7
    R = np.zeros((3, 3))
    add_tilt_noise(f, 1e-4, R)
    np.testing.assert_allclose(R, 1e-4 * J @ J.T, rtol=1e-5, atol=1e-12)


def test_upstream_noise_is_the_sensitivity_to_the_upstream_joints(chain):
    # the accelerometer rows against central differences through the whole chain, with one
    # upstream joint uncertain at a time
    i = 4
    th, thd, thdd, _, _, _ = _state(chain, i, seed=2)
    x = np.array([th[i], thd[i], thdd[i]])
    d = np.array([0.1, 0.0, 0.05])
    n = chain.num_joints

    def h(th_, thd_, thdd_):
        w, a, p = np.zeros(3), np.zeros(3), np.zeros(3)
        up_state(chain.R_JF, chain.p_JF_J, chain.g_F0, th_, thd_, thdd_, i, w, a, p)
        y = np.empty(3)
        measurement_into(w, a, p, x[0], x[1], x[2], d, y)
        return y

    for j in (0, 2):
        C = np.zeros((n, 3, 3))
        C[j] = np.diag([1e-6, 4e-6, 1e-4])
        J = np.empty((3, 3))
        for c, arr in enumerate((th, thd, thdd)):
            step = 1e-5
            arr[j] += step
            y1 = h(th, thd, thdd)
            arr[j] -= 2 * step
            y2 = h(th, thd, thdd)
            arr[j] += step
            J[:, c] = (y1 - y2) / (2 * step)
        R = np.zeros((3, 3))
        add_upstream_noise(chain.R_JF, chain.p_JF_J, chain.g_F0, th, thd, thdd, C, i, x, d,
                           1.0, 0.0, False, False, np.array([0.0, 0.0, 1.0]), R)
        np.testing.assert_allclose(R, J @ C[j] @ J.T, rtol=2e-3, atol=1e-12)


def test_end_effector_accel_bias_from_the_static_start(chain):
    # at rest the sensor reads gravity in its frame (Drake's plant) plus a bias plus noise:
    # the rule recovers the bias to its noise over the window, and the noise floor
    plant = MakeRigidRobot("fanuc_m16ib20").plant
    ctx = plant.CreateDefaultContext()
    q0 = np.array([0.1, 0.3, -0.2, 0.4, -1.0, 0.2])
    plant.SetPositions(ctx, q0)
    X_BS = RigidTransform(RollPitchYaw([0.3, -0.2, 1.0]), [0.1, 0.02, 0.05])
    body = plant.GetBodyByName(chain.body_names[-1])
    R_WS = body.EvalPoseInWorld(ctx).rotation().matrix() @ X_BS.rotation().matrix()
    g_W = plant.gravity_field().gravity_vector()
    bias_S = np.array([0.05, -0.02, 0.03])
    rng = np.random.default_rng(4)
    M, sigma = 400, 0.01
    f = (R_WS.T @ -g_W) + bias_S + rng.normal(0, sigma, (M, 3))
    ee = end_effector_accel(chain=chain, body=chain.body_names[-1], X_BS=X_BS,
                            rows=np.arange(M), samples=f, rate_hz=800.0, noise_density=1e-6,
                            static=np.ones(M, bool), initial_theta=q0)
    np.testing.assert_allclose(ee.R_JS.T @ ee.bias, bias_S, atol=4 * sigma / math.sqrt(M))
    np.testing.assert_allclose(ee.variance, sigma ** 2, rtol=0.25)
    # the bias-free reading in J_n is then the nominal gravity there
    np.testing.assert_allclose(ee.in_joint_frame().mean(axis=0) @ ee.R_JS,
                               R_WS.T @ -g_W, atol=4 * sigma / math.sqrt(M))
    with pytest.raises(ConfigError, match="link_6"):
        end_effector_accel(chain=chain, body="link_5", X_BS=X_BS, rows=np.arange(M),
                           samples=f, rate_hz=800.0, noise_density=1e-6,
                           static=np.ones(M, bool), initial_theta=q0)
    with pytest.raises(DataError, match="static start"):
        end_effector_accel(chain=chain, body=chain.body_names[-1], X_BS=X_BS,
                           rows=np.arange(M), samples=f, rate_hz=800.0, noise_density=1e-6,
                           static=np.arange(M) < 2, initial_theta=q0)
