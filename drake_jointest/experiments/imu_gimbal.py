"""The gimbal experiment of Wang, Chen & Tomizuka (2013), §4, in simulation.

A 2-DOF gimbal (``models/gimbal_2dof``) rests, then is moved "by hand" along a smooth seeded
random motion (:func:`hand_motion`), tracked by an inverse-dynamics controller on a
MultibodyPlant; one IMU per gimbal (``drake_jointest.sensors``) feeds the cascade EKF, the UKF
variant and the GYRO / ACC baselines. The truth is the plant's exact joint angle (the paper's
5000-pulse encoders resolve 0.018 deg with x4 decoding, far below the errors compared).

Two scenarios (``ImuExperimentConfig.scenario``):

- ``realistic`` (default): the simulated IMUs are not the filter's model of them. The filter
  knows only the nominal mount (``sensor_offsets``, S_i = J_i) and the data-sheet noise
  (:func:`datasheet_ekf_config`), and starts from the sensors: the ACC angles of the mean
  specific force over the static window (the first ``static_window_s`` of the rest period)
  and the mean gyro reading there as the bias. Every method is scored from the end of that
  window. The true IMUs carry errors drawn per IMU from ``imu_errors`` (seeded,
  :func:`draw_imu_errors`), with these magnitudes and sources:

  * mount rotation: a random axis, angle uniform in [1, 2] deg. The ITG-3200's cross-axis
    sensitivity is +-2 % (an axis tilt of ~1.1 deg) and the sensor stick is mounted on the
    gimbal by hand, with no alignment feature.
  * lever arm: each axis of d_i off by N(0, (2 mm)^2). d_i is measured with a ruler to the
    chip on the stick (the accelerometer and the gyro are separate chips on the board).
  * gyro bias: N(0, (40/3 deg/s)^2), the ITG-3200's zero-rate output tolerance of +-40 deg/s
    taken as 3 sigma (no factory trim). The static window removes it; the bias random walk
    and the window's noise remain.
  * gyro scale factor: 1 + N(0, 0.02^2), the ITG-3200's initial sensitivity tolerance of
    +-6 % (14.375 LSB/(deg/s) nominal) taken as 3 sigma.
  * accelerometer bias: uniform in +-7.8 mg per axis, the residual of the ADXL345 data
    sheet's offset calibration, whose offset registers step by 15.6 mg/LSB (the paper
    assumes the bias "accounted for by the sensor calibration", §2.2).
  * noise densities (gyro angle and rate random walk, accelerometer): the data-sheet value
    times a factor uniform in [0.8, 1.5] each; the data sheets give typical values only.

  ``ImuConfig`` has no scale-factor or accelerometer-offset field, so those two are applied
  to the sampled signals: after the ADC's rounding instead of before it, which moves a
  sample by less than one LSB (0.07 deg/s, 3.9 mg). The rest is the simulated IMUs'
  ``ImuConfig`` (xyz, rpy, gyro_initial_bias, noise densities).
- ``ideal``: the estimator's twin, for derivation checks. The simulated IMUs have the nominal
  mount and the filter's own noise values, gyro biases ``gyro_initial_bias`` and no other
  error; the filter and GYRO start from the true angles at the end of the static window with
  a zero bias estimate.

GYRO integrates the gyros minus the filter's initial bias from the filter's initial angles,
so both get the same start; ACC reads each sample as gravity only (eq. 18-19).
"""

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_jointest.estimators.imu_baselines import acc_angles, gyro_integration
from drake_jointest.estimators.imu_ekf import (
    ImuEkfConfig,
    ImuEkfResult,
    imu_configs_for_chain,
    run_cascade_imu_ekf,
)
from drake_jointest.experiments import plotting
from drake_jointest.experiments.metrics import wrap_angle
from drake_jointest.kinematics.chain import SerialChain
from drake_jointest.plant.models import model_path
from drake_jointest.plant.rigid import SharedRigidRobot
from drake_jointest.sensors import G0, AddLinkImus, ImuConfig, LinkImusConfig
from drake_jointest.validation import (
    ConfigError,
    require_choice,
    require_finite,
    require_nonnegative,
    require_positive,
)

#: The gimbal's model name.
MODEL = "gimbal_2dof"

#: Scenarios of :class:`ImuExperimentConfig`.
SCENARIOS = ("realistic", "ideal")

#: Table 2 of Wang et al. (2013): METHOD -> rms and peak error (deg) of joints 1 and 2.
PAPER_TABLE2 = {
    "EKF": {"rms": [1.52, 1.66], "peak": [4.41, 6.93]},
    "GYRO": {"rms": [1.45, 3.14], "peak": [4.04, 9.21]},
    "ACC": {"rms": [1.88, 2.16], "peak": [19.45, 45.22]},
}

#: Stream of the drawn IMU errors (independent of the motion's and the sensor noise's).
_ERRORS_STREAM = 0x1A0E


@dc.dataclass
class HandMotionConfig:
    """A smooth random motion: per joint a sum of ``num_sines`` sines with random frequencies
    in [min_hz, max_hz] and phases, scaled to ``amplitude_deg`` peak and ``max_speed`` rad/s.

    ``rest_s`` > 0 holds the start pose that long, then eases into the motion over
    ``ramp_s`` (a time warp with a C1 speed profile, so the speed bound still holds);
    ``rest_s`` = 0 moves from t = 0."""

    amplitude_deg: list[float] = dc.field(default_factory=lambda: [40.0, 60.0])
    offset_deg: list[float] = dc.field(default_factory=lambda: [0.0, 0.0])
    max_speed: float = 1.5
    num_sines: int = 4
    min_hz: float = 0.05
    max_hz: float = 0.4
    rest_s: float = 0.0
    ramp_s: float = 1.0

    def validate(self, prefix: str = "") -> None:
        pre = f"{prefix}." if prefix else ""
        require_positive(f"{pre}amplitude_deg", self.amplitude_deg)
        require_positive(f"{pre}max_speed", self.max_speed)
        require_positive(f"{pre}min_hz", self.min_hz)
        require_positive(f"{pre}num_sines", self.num_sines)
        require_nonnegative(f"{pre}rest_s", self.rest_s)
        require_positive(f"{pre}ramp_s", self.ramp_s)
        if len(self.offset_deg) != len(self.amplitude_deg):
            raise ConfigError(f"{pre}offset_deg must have {len(self.amplitude_deg)} entries "
                              f"(one per joint), got {len(self.offset_deg)}")
        if not self.max_hz > self.min_hz:
            raise ConfigError(f"{pre}max_hz must exceed min_hz ({self.min_hz!r}), got "
                              f"{self.max_hz!r}")


def _rest_then_move(config: HandMotionConfig, t: np.ndarray):
    """The warped time tau(t) and its derivatives: 0 during the rest, then
    tau' = 3u^2 - 2u^3 (u = (t - rest) / ramp) up to 1 and tau = t - rest - ramp / 2 after."""
    if config.rest_s == 0.0:
        return t, np.ones_like(t), np.zeros_like(t)
    T = config.ramp_s
    u = np.clip((t - config.rest_s) / T, 0.0, 1.0)
    after = np.maximum(t - config.rest_s - T, 0.0)
    tau = T * (u ** 3 - 0.5 * u ** 4) + after
    tau_d = 3 * u ** 2 - 2 * u ** 3
    tau_dd = np.where((u > 0.0) & (u < 1.0), 6 * u * (1 - u) / T, 0.0)
    return tau, tau_d, tau_dd


def hand_motion(config: HandMotionConfig, *, seed: int, t: np.ndarray):
    """Joint angles, velocities and accelerations (each (len(t), n)) of the random motion."""
    config.validate("motion")
    rng = np.random.default_rng(seed)
    n, m = len(config.amplitude_deg), config.num_sines
    freq = 2 * np.pi * rng.uniform(config.min_hz, config.max_hz, (n, m))
    phase = rng.uniform(0, 2 * np.pi, (n, m))
    amp = rng.uniform(0.3, 1.0, (n, m))
    amp *= np.radians(config.amplitude_deg)[:, None] / amp.sum(axis=1, keepdims=True)
    # bound the peak speed: sum_k A_k w_k <= max_speed
    speed_bound = (amp * freq).sum(axis=1, keepdims=True)
    amp *= np.minimum(1.0, config.max_speed / speed_bound)
    tau, tau_d, tau_dd = _rest_then_move(config, np.asarray(t, dtype=float))
    arg = freq[None] * tau[:, None, None] + phase[None]
    q = np.radians(config.offset_deg) + (amp * np.sin(arg)).sum(axis=2)
    s_d = (amp * freq * np.cos(arg)).sum(axis=2)
    s_dd = -(amp * freq ** 2 * np.sin(arg)).sum(axis=2)
    # chain rule through the warp; |tau'| <= 1 keeps the speed bound
    qd = s_d * tau_d[:, None]
    qdd = s_dd * tau_d[:, None] ** 2 + s_d * tau_dd[:, None]
    return q, qd, qdd


def datasheet_ekf_config() -> ImuEkfConfig:
    """The filter's noise model from the IMU data sheets (the nominal values of §4's Sparkfun
    stick), written here so that no simulated sensor value reaches the filter: ITG-3200 rate
    noise density 0.03 deg/s/sqrt(Hz) as sigma_w; no rate random walk in its data sheet, so
    sigma_beta = 0.003 deg/s/sqrt(s) (consumer-MEMS bias-instability class); ADXL345 noise
    0.75 / 0.75 / 1.1 LSB rms at 100 Hz (3.9 mg/LSB), i.e. 0.29 / 0.29 / 0.43 mg/sqrt(Hz).
    sigma_gamma (eq. 13) is a tuning value for a gimbal moved by hand."""
    return ImuEkfConfig(rate_hz=75.0, sigma_w=[math.radians(0.03)],
                        sigma_beta=[math.radians(0.003)], sigma_gamma=[3.0],
                        sigma_a=[0.29e-3 * G0, 0.29e-3 * G0, 0.43e-3 * G0])


@dc.dataclass
class ImuErrorsConfig:
    """Magnitudes of the errors drawn per simulated IMU in the realistic scenario (sources in
    the module docstring): mount rotation angle range (deg), lever-arm std (mm), gyro bias
    std (deg/s), gyro scale-factor std (fraction), accelerometer bias half-width (mg, per
    axis, uniform), range of the noise-density factors."""

    misalignment_deg: list[float] = dc.field(default_factory=lambda: [1.0, 2.0])
    lever_arm_std_mm: float = 2.0
    gyro_bias_std_deg_s: float = 40.0 / 3.0
    gyro_scale_std: float = 0.02
    accel_bias_mg: float = 7.8
    noise_factor: list[float] = dc.field(default_factory=lambda: [0.8, 1.5])

    def validate(self, prefix: str = "") -> None:
        pre = f"{prefix}." if prefix else ""
        for name in ("misalignment_deg", "noise_factor"):
            value = getattr(self, name)
            if len(value) != 2:
                raise ConfigError(f"{pre}{name} must be a range [low, high], got {value!r}")
            require_nonnegative(f"{pre}{name}", value)
            if value[1] < value[0]:
                raise ConfigError(f"{pre}{name} must have low <= high, got {value!r}")
        for name in ("lever_arm_std_mm", "gyro_bias_std_deg_s", "gyro_scale_std",
                     "accel_bias_mg"):
            require_nonnegative(f"{pre}{name}", getattr(self, name))


@dc.dataclass
class ImuErrors:
    """The errors of one simulated IMU: mount rotation R_SS' as a rotation vector (rad) and
    lever-arm error (m, in S), gyro bias (rad/s) and scale factor error (fraction),
    accelerometer bias (m/s^2, in S) and the factors on the gyro angle random walk, gyro rate
    random walk and accelerometer noise densities."""

    rotation_vector_rad: list[float]
    lever_arm_m: list[float]
    gyro_bias: float
    gyro_scale_error: float
    accel_bias: list[float]
    noise_factors: list[float]

    def X_SS(self) -> RigidTransform:
        """Pose of the true sensor frame S' in the nominal one S."""
        r = np.asarray(self.rotation_vector_rad, dtype=float)
        angle = float(np.linalg.norm(r))
        R = (RotationMatrix(AngleAxis(angle, r / angle)) if angle > 0.0 else RotationMatrix())
        return RigidTransform(R, np.asarray(self.lever_arm_m, dtype=float))


def draw_imu_errors(errors: ImuErrorsConfig, *, num_imus: int, seed: int) -> list[ImuErrors]:
    """Draws the errors of ``num_imus`` IMUs (see :class:`ImuErrorsConfig`), seeded."""
    errors.validate("imu_errors")
    rng = np.random.default_rng(np.random.SeedSequence([seed, _ERRORS_STREAM]))
    out = []
    for _ in range(num_imus):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = math.radians(rng.uniform(*errors.misalignment_deg))
        out.append(ImuErrors(
            rotation_vector_rad=(angle * axis).tolist(),
            lever_arm_m=(1e-3 * errors.lever_arm_std_mm * rng.normal(size=3)).tolist(),
            gyro_bias=math.radians(errors.gyro_bias_std_deg_s) * float(rng.normal()),
            gyro_scale_error=errors.gyro_scale_std * float(rng.normal()),
            accel_bias=(1e-3 * G0 * rng.uniform(-errors.accel_bias_mg, errors.accel_bias_mg,
                                                size=3)).tolist(),
            noise_factors=rng.uniform(*errors.noise_factor, size=3).tolist()))
    return out


def perturbed_imu_config(nominal: ImuConfig, errors: ImuErrors) -> ImuConfig:
    """The true IMU: ``nominal`` mounted at X_BS' = X_BS X_SS' with its gyro bias and noise
    densities set from ``errors`` (the scale and accelerometer bias are applied to the samples,
    see :func:`apply_sample_errors`)."""
    X_BS = RigidTransform(RollPitchYaw(np.asarray(nominal.rpy, dtype=float)),
                          np.asarray(nominal.xyz, dtype=float))
    X_BS_true = X_BS @ errors.X_SS()
    f_w, f_b, f_a = errors.noise_factors
    return dc.replace(
        nominal, xyz=X_BS_true.translation().tolist(),
        rpy=RollPitchYaw(X_BS_true.rotation()).vector().tolist(),
        gyro_initial_bias=errors.gyro_bias,
        gyro_noise_density=f_w * nominal.gyro_noise_density,
        gyro_bias_random_walk=f_b * nominal.gyro_bias_random_walk,
        accel_noise_density=[f_a * s for s in nominal.accel_noise_density])


def apply_sample_errors(errors: list[ImuErrors], *, link_gyro: np.ndarray,
                        link_accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The gyro scale factors and accelerometer biases applied to sampled IMU signals."""
    scale = 1.0 + np.array([e.gyro_scale_error for e in errors])
    bias = np.concatenate([e.accel_bias for e in errors])
    return link_gyro * scale, link_accel + bias


@dc.dataclass
class ImuExperimentConfig:
    """The simulated gimbal experiment (§4). ``sensor_offsets`` are the nominal d_i (m, in
    S_i); IMU 2 is the one of §5 (d = [-0.029, 0.003, 0.051] m). ``ekf`` is the filter's
    data-sheet model (never changed by the truth); ``imu_errors`` the drawn errors of the
    realistic scenario, ``gyro_initial_bias`` the gyro biases of the ideal twin. The filter
    starts at ``static_window_s``, which must lie within the motion's rest."""

    motion: HandMotionConfig = dc.field(default_factory=lambda: HandMotionConfig(rest_s=3.0))
    ekf: ImuEkfConfig = dc.field(default_factory=datasheet_ekf_config)
    sensor_offsets: list[list[float]] = dc.field(
        default_factory=lambda: [[0.06, -0.02, 0.04], [-0.029, 0.003, 0.051]])
    scenario: str = "realistic"
    static_window_s: float = 2.0
    imu_errors: ImuErrorsConfig = dc.field(default_factory=ImuErrorsConfig)
    gyro_initial_bias: list[float] = dc.field(
        default_factory=lambda: [math.radians(0.1), math.radians(0.5)])
    duration_s: float = 60.0

    def validate(self, prefix: str = "") -> None:
        pre = f"{prefix}." if prefix else ""
        self.motion.validate(f"{pre}motion")
        self.ekf.validate(f"{pre}ekf")
        self.imu_errors.validate(f"{pre}imu_errors")
        require_choice(f"{pre}scenario", self.scenario, SCENARIOS)
        require_positive(f"{pre}duration_s", self.duration_s)
        require_positive(f"{pre}static_window_s", self.static_window_s)
        if self.static_window_s * self.ekf.rate_hz < 1.0:
            raise ConfigError(f"{pre}static_window_s must hold at least one IMU sample "
                              f"(1 / ekf.rate_hz = {1.0 / self.ekf.rate_hz!r} s), got "
                              f"{self.static_window_s!r}")
        if self.static_window_s > self.motion.rest_s:
            raise ConfigError(f"{pre}static_window_s must not exceed motion.rest_s "
                              f"({self.motion.rest_s!r} s, the gimbal rests only that long), "
                              f"got {self.static_window_s!r}")
        for field in ("sensor_offsets", "gyro_initial_bias"):
            if len(getattr(self, field)) != 2:
                raise ConfigError(f"{pre}{field} must have 2 entries (one per gimbal), got "
                                  f"{len(getattr(self, field))}")
        require_finite(f"{pre}gyro_initial_bias", self.gyro_initial_bias)


@dc.dataclass
class ImuExperimentResults:
    """Samples at the IMU rate from the filter's start (``t_start_s``, the end of the static
    window): ``t`` (N,), truth ``q``/``v`` (N, 2), the sensor signals, ``estimates`` METHOD ->
    angles (N, 2) for EKF, UKF, GYRO, ACC; the EKF's ``ekf`` result; Table 2 metrics. The
    static window's samples (``static_gyro``, ``static_accel``), the filter's configuration
    with its initial state (``filter_config``) and mount (``filter_offsets``) and the drawn
    ``imu_errors`` (realistic scenario; None for the twin) are kept for inspection."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    link_gyro: np.ndarray
    link_accel: np.ndarray
    estimates: dict[str, np.ndarray]
    ekf: ImuEkfResult
    joint_rms_deg: dict[str, list[float]]
    joint_peak_deg: dict[str, list[float]]
    scenario: str = "realistic"
    t_start_s: float = 0.0
    static_gyro: np.ndarray | None = None
    static_accel: np.ndarray | None = None
    filter_config: ImuEkfConfig | None = None
    filter_offsets: np.ndarray | None = None
    imu_errors: list[ImuErrors] | None = None

    def error_deg(self, method: str) -> np.ndarray:
        """Estimation error (N, 2) in degrees, wrapped to [-180, 180)."""
        return np.degrees(wrap_angle(self.estimates[method] - self.q))


def nominal_chain() -> SerialChain:
    """The filter's kinematic model: the gimbal description parsed on its own."""
    return SharedRigidRobot(MODEL).chain


def static_start(chain: SerialChain, *, ekf: ImuEkfConfig, link_gyro: np.ndarray,
                 link_accel: np.ndarray) -> ImuEkfConfig:
    """``ekf`` with its initial state from samples of the gimbal at rest: the ACC angles
    (eq. 19) of the mean specific force, the mean gyro reading as the bias (at rest
    omega_i = beta_i, eq. 7-8) and zero acceleration. The bias's initial std is the standard
    error of that mean under the filter's own sigma_w, sigma_w / sqrt(window length); the
    angle's and the acceleration's stay ``ekf.initial_std``'s."""
    gyro = np.atleast_2d(np.asarray(link_gyro, dtype=float))
    accel = np.atleast_2d(np.asarray(link_accel, dtype=float))
    n = chain.num_joints
    theta0 = acc_angles(chain, link_accel=accel.mean(axis=0, keepdims=True))[0]
    window_s = gyro.shape[0] / ekf.rate_hz
    std = np.array(np.broadcast_to(np.asarray(ekf.initial_std, dtype=float).reshape(-1, 3),
                                   (n, 3)))
    std[:, 1] = np.broadcast_to(np.asarray(ekf.sigma_w, dtype=float).ravel(), (n,)) \
        / math.sqrt(window_s)
    return dc.replace(ekf, initial_theta=theta0.tolist(),
                      initial_bias=gyro.mean(axis=0).tolist(),
                      initial_theta_ddot=[0.0] * n, initial_std=std.ravel().tolist())


def estimate_gimbal(chain: SerialChain, *, sensor_offsets: np.ndarray, ekf: ImuEkfConfig,
                    link_gyro: np.ndarray, link_accel: np.ndarray
                    ) -> tuple[dict[str, np.ndarray], ImuEkfResult]:
    """EKF, UKF, GYRO and ACC angles (N, n) from the IMU samples alone (offline, like the
    paper), all started from ``ekf``'s initial state; returns (estimates, the EKF result)."""
    D = np.asarray(sensor_offsets, dtype=float)
    runs = {}
    for name, approximation in (("EKF", "fol"), ("UKF", "ut")):
        runs[name] = run_cascade_imu_ekf(chain=chain, sensor_offsets=D,
                                         config=dc.replace(ekf, approximation=approximation),
                                         link_gyro=link_gyro, link_accel=link_accel)
    n = chain.num_joints
    b0 = np.broadcast_to(np.asarray(ekf.initial_bias, dtype=float), (n,))
    theta0 = np.broadcast_to(np.asarray(ekf.initial_theta, dtype=float), (n,))
    g_theta, _ = gyro_integration(chain, link_gyro=link_gyro - b0, rate_hz=ekf.rate_hz,
                                  initial_theta=theta0)
    estimates = {"EKF": runs["EKF"].theta, "GYRO": g_theta,
                 "ACC": acc_angles(chain, link_accel=link_accel), "UKF": runs["UKF"].theta}
    return estimates, runs["EKF"]


def _simulate_gimbal(config: ImuExperimentConfig, *, imus: list[ImuConfig], seed: int,
                     duration_s: float):
    """The gimbal moved along the hand motion (inverse dynamics on a continuous plant) with
    the IMUs ``imus`` (drake_jointest.sensors); returns t, q, v, link_gyro, link_accel
    sampled at the IMU rate (the sensors' sample k and the plant state at the same
    instant)."""
    rate = config.ekf.rate_hz
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.0))
    Parser(plant).AddModels(str(model_path(MODEL)))
    plant.Finalize()
    ports = AddLinkImus(builder, plant=plant, config=LinkImusConfig(imus=imus, rate_hz=rate),
                        seed=seed)
    # the motion, sampled finely and interpolated (cubic Hermite with exact derivatives)
    t_knots = np.arange(0.0, duration_s + 0.02, 0.01)
    q, qd, qdd = hand_motion(config.motion, seed=seed, t=t_knots)
    traj = PiecewisePolynomial.CubicHermite(t_knots, q.T, qd.T)
    acc = PiecewisePolynomial.FirstOrderHold(t_knots, qdd.T)
    ctrl = builder.AddSystem(InverseDynamicsController(plant, [400.0] * 2, [0.0] * 2,
                                                       [40.0] * 2, True))
    state = builder.AddSystem(TrajectorySource(traj, output_derivative_order=1))
    accel_src = builder.AddSystem(TrajectorySource(acc))
    builder.Connect(state.get_output_port(), ctrl.get_input_port_desired_state())
    builder.Connect(accel_src.get_output_port(), ctrl.get_input_port_desired_acceleration())
    builder.Connect(plant.get_state_output_port(), ctrl.get_input_port_estimated_state())
    builder.Connect(ctrl.get_output_port_control(), plant.get_actuation_input_port())
    logs = [LogVectorOutput(port, builder, publish_period=1.0 / rate)
            for port in (plant.get_state_output_port(), ports["link_gyro"],
                         ports["link_accel"])]
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant_ctx = plant.GetMyMutableContextFromRoot(ctx)
    plant.SetPositions(plant_ctx, q[0])
    plant.SetVelocities(plant_ctx, qd[0])
    sim.AdvanceTo(duration_s)
    data = [log.FindLog(ctx) for log in logs]
    N = min(d.sample_times().size for d in data)
    x, gyro, accel = (d.data()[:, :N].T for d in data)
    return data[0].sample_times()[:N], x[:, :2], x[:, 2:], gyro, accel


def simulated_imus(config: ImuExperimentConfig, *, chain: SerialChain, seed: int
                   ) -> tuple[list[ImuConfig], list[ImuErrors] | None]:
    """The simulated IMUs' configs and (realistic scenario) their drawn errors."""
    nominal = imu_configs_for_chain(chain, config.sensor_offsets)
    if config.scenario == "ideal":
        # the twin: the filter's own noise model, only the gyro biases to learn
        n = len(nominal)
        sw, sb = (np.broadcast_to(np.asarray(v, dtype=float).ravel(), (n,))
                  for v in (config.ekf.sigma_w, config.ekf.sigma_beta))
        sa = np.broadcast_to(np.asarray(config.ekf.sigma_a, dtype=float).reshape(-1, 3), (n, 3))
        imus = [dc.replace(m, gyro_noise_density=float(sw[i]),
                           gyro_bias_random_walk=float(sb[i]), accel_noise_density=sa[i].tolist(),
                           gyro_initial_bias=float(config.gyro_initial_bias[i]))
                for i, m in enumerate(nominal)]
        return imus, None
    errors = draw_imu_errors(config.imu_errors, num_imus=len(nominal), seed=seed)
    return [perturbed_imu_config(m, e) for m, e in zip(nominal, errors)], errors


def run_imu_experiment(config: ImuExperimentConfig, *, seed: int,
                       duration_s: float | None = None) -> ImuExperimentResults:
    """Simulates the gimbal experiment and runs EKF, UKF, GYRO and ACC on the same samples
    (offline, like the paper). Table 2 metrics on the wrapped error, over every sample from
    the end of the static window."""
    config.validate("config")
    duration = config.duration_s if duration_s is None else float(duration_s)
    require_positive("duration_s", duration)
    if not duration > config.static_window_s:
        raise ConfigError(f"duration_s must exceed static_window_s "
                          f"({config.static_window_s!r} s), got {duration!r}")
    chain = nominal_chain()
    imus, errors = simulated_imus(config, chain=chain, seed=seed)
    t, q, v, gyro, accel = _simulate_gimbal(config, imus=imus, seed=seed, duration_s=duration)
    if errors is not None:
        gyro, accel = apply_sample_errors(errors, link_gyro=gyro, link_accel=accel)
    k0 = int(round(config.static_window_s * config.ekf.rate_hz))
    if config.scenario == "ideal":
        ekf = dc.replace(config.ekf, initial_theta=q[k0].tolist())
    else:
        ekf = static_start(chain, ekf=config.ekf, link_gyro=gyro[:k0], link_accel=accel[:k0])
    D = np.asarray(config.sensor_offsets, dtype=float)
    estimates, ekf_result = estimate_gimbal(chain, sensor_offsets=D, ekf=ekf,
                                            link_gyro=gyro[k0:], link_accel=accel[k0:])
    rms, peak = {}, {}
    for name, est in estimates.items():
        err = np.degrees(wrap_angle(est - q[k0:]))
        rms[name] = np.sqrt(np.mean(err ** 2, axis=0)).tolist()
        peak[name] = np.max(np.abs(err), axis=0).tolist()
    return ImuExperimentResults(t=t[k0:], q=q[k0:], v=v[k0:], link_gyro=gyro[k0:],
                                link_accel=accel[k0:], estimates=estimates, ekf=ekf_result,
                                joint_rms_deg=rms, joint_peak_deg=peak,
                                scenario=config.scenario, t_start_s=float(t[k0]),
                                static_gyro=gyro[:k0], static_accel=accel[:k0],
                                filter_config=ekf, filter_offsets=D, imu_errors=errors)


def table2_markdown(results: ImuExperimentResults) -> str:
    """Table 2 (rms and peak error per joint, deg) of ``results`` beside the paper's."""
    def paper(method, key, j):
        row = PAPER_TABLE2.get(method)
        return f"{row[key][j]:.2f}" if row else "-"

    lines = [f"| Method | joint | rms [deg] ({results.scenario}) | rms [deg] (paper) | "
             f"peak [deg] ({results.scenario}) | peak [deg] (paper) |",
             "|---|---|---|---|---|---|"]
    for j in range(results.q.shape[1]):
        for method in ("EKF", "UKF", "GYRO", "ACC"):
            lines.append(f"| {method} | {j + 1} | {results.joint_rms_deg[method][j]:.2f} | "
                         f"{paper(method, 'rms', j)} | {results.joint_peak_deg[method][j]:.2f} "
                         f"| {paper(method, 'peak', j)} |")
    return "\n".join(lines) + "\n"


def imu_errors_report(errors: list[ImuErrors] | None) -> list[dict] | None:
    """The drawn IMU errors in report units (deg, mm, deg/s, %, mg)."""
    if errors is None:
        return None
    return [{"misalignment_deg": math.degrees(float(np.linalg.norm(e.rotation_vector_rad))),
             "rotation_vector_rad": list(e.rotation_vector_rad),
             "lever_arm_mm": [1e3 * x for x in e.lever_arm_m],
             "gyro_bias_deg_s": math.degrees(e.gyro_bias),
             "gyro_scale_error_percent": 100.0 * e.gyro_scale_error,
             "accel_bias_mg": [1e3 * b / G0 for b in e.accel_bias],
             "noise_factors_gyro_arw_rrw_accel": list(e.noise_factors)} for e in errors]


def _vec(values) -> str:
    return "[" + ", ".join(f"{x:.2f}" for x in values) + "]"


def report_markdown(results: ImuExperimentResults, *, seed: int, duration_s: float) -> str:
    """The imu-demo report: Table 2 beside the paper's and, for the realistic scenario, the
    drawn IMU errors."""
    what = {"realistic": "the filter knows the nominal mount and the data-sheet noise and "
                         "starts from the static window; the true IMUs carry drawn errors",
            "ideal": "the estimator's twin: nominal mounts, the filter's own noise values, "
                     "start from the true angles"}[results.scenario]
    text = [f"# Gimbal experiment (Wang, Chen & Tomizuka 2013, §4): scenario "
            f"`{results.scenario}`", "",
            f"Seed {seed}, {duration_s:g} s simulated at {1.0 / (results.t[1] - results.t[0]):g}"
            f" Hz; errors over t >= {results.t_start_s:g} s (the filter's start); {what}.",
            "", "## Table 2", "", table2_markdown(results)]
    drawn = imu_errors_report(results.imu_errors)
    if drawn:
        text += ["## Drawn IMU errors", "",
                 "| IMU | misalignment [deg] | lever arm [mm] | gyro bias [deg/s] | "
                 "gyro scale [%] | accel bias [mg] | noise factors (ARW, RRW, accel) |",
                 "|---|---|---|---|---|---|---|"]
        for i, e in enumerate(drawn):
            text.append(f"| {i + 1} | {e['misalignment_deg']:.2f} | {_vec(e['lever_arm_mm'])} | "
                        f"{e['gyro_bias_deg_s']:.2f} | {e['gyro_scale_error_percent']:.2f} | "
                        f"{_vec(e['accel_bias_mg'])} | "
                        f"{_vec(e['noise_factors_gyro_arw_rrw_accel'])} |")
        text.append("")
    return "\n".join(text)


def write_gimbal_figures(results: ImuExperimentResults, out: Path, *, force: bool = False
                         ) -> list[str]:
    """Fig. 3-6 of Wang et al. per joint (estimate and truth; every method's error) as PNG
    files in ``out``; returns their names."""
    plt = plotting.plt
    names = []
    t = results.t
    for j in range(results.q.shape[1]):
        fig, ax = plt.subplots(2, 1, sharex=True, figsize=(8, 5))   # Fig. 3 / 5
        ax[0].plot(t, np.degrees(results.q[:, j]), "k", label="truth")
        ax[0].plot(t, np.degrees(results.estimates["EKF"][:, j]), "r--", label="EKF")
        ax[0].set_ylabel(f"theta_{j + 1} [deg]")
        ax[0].legend()
        ax[1].plot(t, np.degrees(results.v[:, j]), "k")
        ax[1].plot(t, np.degrees(results.ekf.theta_dot[:, j]), "r--")
        ax[1].set_ylabel(f"theta_dot_{j + 1} [deg/s]")
        ax[1].set_xlabel("t [s]")
        names.append(plotting.save_figure(fig, out / f"joint{j + 1}_estimate.png", force=force).name)
        fig, ax = plt.subplots(figsize=(8, 4))                      # Fig. 4 / 6
        for method, style in (("ACC", ":"), ("GYRO", "-."), ("UKF", "--"), ("EKF", "-")):
            ax.plot(t, results.error_deg(method)[:, j], style,
                    label=f"{method} (rms {results.joint_rms_deg[method][j]:.2f} deg)")
        ax.set_ylim(-15, 15)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"joint {j + 1} error [deg]")
        ax.legend(loc="upper left")
        names.append(plotting.save_figure(fig, out / f"joint{j + 1}_errors.png", force=force).name)
    return names
