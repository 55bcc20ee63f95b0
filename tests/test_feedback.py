"""Active damping with KKF-Online in the loop: the block against its formula, the metrics on an
analytic decay, the controller hook as a no-op at zero gain, the gain design's search and
stability check, and short closed loops: on the nominal robot (``ideal``, the designer's
model) stable, nominal and -Unc, with less residual vibration than the PD alone and less
the more gain; the default gain at half the measured nominal stability limit; a loop that
diverges to NaN reported unstable, not raised; on the ``realistic`` robot stable and no worse
than the PD alone (the reduction itself mostly goes: -5 % against -17 % on ideal, see
drake_jointest.control.feedback)."""

import dataclasses as dc
import json

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_jointest.control.feedback import (
    DESIGN_DIRECTION,
    DESIGN_SCALE_LIMIT,
    DESIGN_SCALE_STEP,
    ActiveDampingConfig,
    AddActiveDamping,
    designed_gain,
)
from drake_jointest.control.trajectory import MakeSquarePathTrajectory, SquarePathConfig
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.feedback import (
    CONTROLLERS,
    FeedbackConfig,
    LoopDiverged,
    check_closed_loop,
    design_damping_gains,
    largest_stable,
    peak_velocity_error,
    run_feedback,
    simulate_with_active_damping,
    vibration_metrics,
)
from drake_jointest.experiments.report import to_json
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.scenario import (
    SCENARIOS_DIR,
    Scenario,
    load_scenario,
    randomized,
)
from drake_jointest.station.sim_cell import simulate
from drake_jointest.validation import ConfigError, DataError

H = 1e-3
N = np.array([150.0, 160.0, 120.0, 80.0, 80.0, 50.0])
KD = np.array([0.4, 0.5, 0.2, 0.05, 0.05, 0.02])
SHORT = Scenario(trajectory=SquarePathConfig(static_time=0.5, corner_dwell=0.3,
                                             final_hold=0.6))
# Long enough a hold for the slower decay with active damping (0.55 s into the 0.02 mm band
# on ideal) to settle before the final window.
SHORT_PATH = SquarePathConfig(static_time=0.5, corner_dwell=0.3, final_hold=1.0)


def realistic_scenario() -> Scenario:
    """The shipped realistic robot; until its file exists, the draw the file will hold."""
    if (SCENARIOS_DIR / "realistic.yaml").exists():
        return load_scenario("realistic")
    return randomized(load_scenario("ideal"), robot_seed=2026)


IDEAL_SHORT = dc.replace(load_scenario("ideal"), trajectory=SHORT_PATH)
REALISTIC_SHORT = dc.replace(realistic_scenario(), trajectory=SHORT_PATH)


@pytest.mark.parametrize("delay", [0, 3])
def test_active_damping_torque_is_g_kd_times_the_deflection_rate(delay):
    g = [0.3, 0.1, 0.1, 0.0, 0.2, 0.0]
    builder = DiagramBuilder()
    system = AddActiveDamping(builder, config=ActiveDampingConfig(gain=g), gear_ratio=N,
                              kd=KD, time_step=H, delay_ticks=delay)
    context = system.CreateDefaultContext()
    v_m = np.array([30.0, -20.0, 10.0, 5.0, 8.0, -4.0])   # motor velocity [rad/s]
    v_l = np.array([0.1, -0.2, 0.05, 0.02, 0.3, 0.0])     # estimated link velocity
    system.GetInputPort("v_estimate").FixValue(context, v_l)
    port = system.GetInputPort("motor_position")
    out = system.GetOutputPort("torque_correction")
    for k in range(delay + 4):
        port.FixValue(context, 1.0 + v_m * k * H)
        context.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(context))
        tau = out.Eval(context)
        if k < delay + 1:
            assert np.array_equal(tau, np.zeros(6))       # no delayed velocity yet
        else:
            expected = np.array(g) * KD * N * (v_m / N - v_l)   # g K_d N (N⁻¹q̇_m − q̂̇_l)
            assert np.allclose(tau, expected, rtol=1e-9, atol=1e-12)


def test_active_damping_config_is_validated():
    with pytest.raises(ConfigError, match="active_damping.gain"):
        ActiveDampingConfig(gain=[-0.1]).validate()
    with pytest.raises(ConfigError, match="active_damping.gain must have 1 or 6"):
        ActiveDampingConfig(gain=[0.1, 0.2]).validate(num_joints=6)


def test_vibration_metrics_of_an_analytic_decay():
    t = np.arange(0, 3.0, H)
    t_stop, A, sigma, f = 1.0, 1e-3, 8.0, 12.0
    tau = np.clip(t - t_stop, 0.0, None)
    e = np.zeros((t.size, 3))
    e[:, 1] = np.where(t >= t_stop, A * np.exp(-sigma * tau) * np.cos(2 * np.pi * f * tau), 0)
    e[:, 2] = 2e-4                                          # a static offset is not vibration
    config = FeedbackConfig(settling_band_mm=0.02)
    m = vibration_metrics(t, e, t_stop=t_stop, config=config)
    assert m.residual_vibration_mm == pytest.approx(1.0, rel=1e-6)
    # |e| stays in the band after the envelope drops to it (within one period).
    t_envelope = np.log(1.0 / 0.02) / sigma
    assert t_envelope - 1.0 / f <= m.settling_time_s <= t_envelope + H
    assert m.tracking_rms_mm == pytest.approx(
        1e3 * np.sqrt(np.mean(np.sum(e**2, axis=1))), rel=1e-9)


def test_zero_gain_leaves_the_pd_loop_unchanged():
    closed = simulate_with_active_damping(
        SHORT, estimator=EstimatorConfig(), damping=ActiveDampingConfig(gain=[0.0]))
    plain = simulate(SHORT)
    assert np.array_equal(closed.log.channel("q_load"), plain.channel("q_load"))
    # The estimate in the loop tracks the true link velocity.
    err = closed.v_estimate - plain.channel("v_load")
    assert np.sqrt(np.mean(err**2)) < 0.1 * np.sqrt(np.mean(plain.channel("v_load") ** 2))


def assert_stable(result, *, config: FeedbackConfig) -> None:
    """The closed-loop stability of check_closed_loop on run_feedback's logs: no joint's peak
    velocity error above twice the PD's, and settled into the band before the final window."""
    reference = peak_velocity_error(result.logs["motor_pd"])
    assert set(result.logs) == set(CONTROLLERS)
    assert not any(result.unstable.values()), result.unstable   # the study's own verdict
    for name, log in result.logs.items():
        assert np.all(peak_velocity_error(log) <= 2.0 * reference), name
        m = result.metrics[name]
        assert m.settling_time_s < log.t[-1] - result.t_stop - config.final_window_s, name


def test_closed_loop_with_the_estimate_is_stable_and_damps_better():
    config = FeedbackConfig()
    result = run_feedback(IDEAL_SHORT, config=config)
    assert_stable(result, config=config)
    m = result.metrics
    pd, fb, unc = m["motor_pd"], m["estimate_feedback"], m["estimate_feedback_unc"]
    assert fb.residual_vibration_mm < pd.residual_vibration_mm
    assert unc.residual_vibration_mm < pd.residual_vibration_mm       # stable, still damps
    # Less residual vibration the more gain (up to the margin): a systematic effect of the
    # loop, not of one run's noise.
    half = FeedbackConfig(damping=ActiveDampingConfig(
        gain=[0.5 * g for g in ActiveDampingConfig().gain]))
    fb_half = run_feedback(IDEAL_SHORT, config=half, controllers=("estimate_feedback",)
                           ).metrics["estimate_feedback"]
    assert fb.residual_vibration_mm < fb_half.residual_vibration_mm < pd.residual_vibration_mm
    report = result.as_json()
    assert set(report["residual_vibration_mm"]) == {"motor_pd", "estimate_feedback",
                                                    "estimate_feedback_unc"}


def test_the_nominal_design_is_stable_on_the_realistic_robot():
    """Designed on ideal, run on the realistic robot: stable (nominal and -Unc estimator) and
    no worse than the PD alone. It does not hold that it damps clearly better there."""
    config = FeedbackConfig()
    result = run_feedback(REALISTIC_SHORT, config=config)
    assert_stable(result, config=config)
    m = result.metrics
    for name in ("estimate_feedback", "estimate_feedback_unc"):
        assert m[name].residual_vibration_mm <= m["motor_pd"].residual_vibration_mm, name


@pytest.fixture(scope="module")
def ideal_design_setup():
    """The designer's whole path (ideal) and the PD's peak velocity errors on it."""
    scenario = load_scenario("ideal")
    rigid = MakeRigidRobot(scenario.robot.model)
    trajectory = MakeSquarePathTrajectory(scenario.trajectory, robot=rigid, time_step=H)
    reference = peak_velocity_error(simulate(scenario, trajectory=trajectory))
    return dict(scenario=scenario, rigid=rigid, trajectory=trajectory,
                reference_peak=reference, config=FeedbackConfig(),
                estimator=configure_for_scenario(EstimatorConfig(), scenario))


def test_the_default_gain_sits_at_half_the_nominal_stability_limit(ideal_design_setup):
    """The design rule against the loop as it is now (the default estimator in it), on the
    model it was designed on: the recorded common-scale limit k_max d is stable and the next
    grid point is not, so the recorded limit is the measured one; the default is half of it,
    rounded down to 0.01."""
    d = np.asarray(DESIGN_DIRECTION)
    at_limit = check_closed_loop(gain=DESIGN_SCALE_LIMIT * d, **ideal_design_setup)
    beyond = check_closed_loop(gain=(DESIGN_SCALE_LIMIT + DESIGN_SCALE_STEP) * d,
                               **ideal_design_setup)
    assert at_limit.stable, at_limit.reason
    assert not beyond.stable
    g = np.asarray(ActiveDampingConfig().gain)
    assert g.tolist() == designed_gain()
    half_limit = DESIGN_SCALE_LIMIT * d / 2.0
    assert np.all(g <= half_limit + 1e-12) and np.all(g > half_limit - 0.01)


def test_a_loop_that_diverges_while_moving_is_found_unstable(ideal_design_setup):
    """J1 alone one grid step beyond its limit (0.24): no NaN, the friction catches it at
    rest, but J4 is driven far past the PD's peak velocity error while J1 moves."""
    check = check_closed_loop(gain=[DESIGN_DIRECTION[0] + 0.02, 0, 0, 0, 0, 0],
                              **ideal_design_setup)
    assert check.metrics is not None                      # the run finished
    assert not check.stable and "peak velocity error" in check.reason
    zero = check_closed_loop(gain=[0.0], **ideal_design_setup)
    assert zero.stable, zero.reason


def test_the_design_halves_the_largest_stable_gain():
    """A coarse run of the rule: J1 alone on a 0.15 grid (0.15 stable, 0.30 past J1's limit
    of 0.24), the common scale on a grid of 1, then the margin of 2."""
    design = design_damping_gains(IDEAL_SHORT, groups=((0,),), step=0.15, max_gain=0.3,
                                  scale_step=1.0)
    assert [c.stable for c in design.checks] == [True, False, True]
    assert design.group_limits == {"J1": pytest.approx(0.15)}
    assert design.scale_limit == 1.0
    assert design.gain == pytest.approx([0.075, 0, 0, 0, 0, 0])
    with pytest.raises(ConfigError, match="groups"):
        design_damping_gains(IDEAL_SHORT, groups=((0, 1), (1,)))


@pytest.mark.parametrize("threshold", [0.0, 0.013, 0.37, 0.99, 5.0])
def test_largest_stable_is_the_last_grid_point_below_the_threshold(threshold):
    seen = []

    def is_stable(g):
        seen.append(g)
        return g < threshold

    got = largest_stable(is_stable, step=0.02, limit=1.0)
    # The grid points k 0.02 < threshold, k = 1..50 (limit 1.0).
    assert got == pytest.approx(0.02 * min(max(np.ceil(threshold / 0.02) - 1, 0), 50))
    assert all(x <= 1.0 + 1e-12 for x in seen)
    assert seen == sorted(seen)                           # stops at the first refusal
    assert sum(not (x < threshold) for x in seen) <= 1


def test_a_loop_that_diverges_to_nan_is_reported_unstable_not_raised():
    """J2 at 2 (4.5x its limit) diverges to NaN within a few tenths of a second: the study
    reports it unstable with null metrics in strict JSON; the PD's run is kept."""
    config = FeedbackConfig(damping=ActiveDampingConfig(gain=[0.0, 2.0, 0.0, 0.0, 0.0, 0.0]))
    result = run_feedback(SHORT, config=config,
                          controllers=("motor_pd", "estimate_feedback"))
    assert result.stable("motor_pd") and not result.stable("estimate_feedback")
    assert "NaN" in result.unstable["estimate_feedback"]
    assert set(result.metrics) == set(result.logs) == {"motor_pd"}
    report = json.loads(to_json(result.as_json()))      # strict: no NaN anywhere
    assert report["stable"] == {"motor_pd": True, "estimate_feedback": False}
    assert report["residual_vibration_mm"]["estimate_feedback"] is None
    assert report["residual_vibration_mm"]["motor_pd"] == pytest.approx(
        result.metrics["motor_pd"].residual_vibration_mm)
    assert list(report["unstable_reason"]) == ["estimate_feedback"]
    # The design's check says the same, without a run to measure.
    rigid = MakeRigidRobot(SHORT.robot.model)
    check = check_closed_loop(
        SHORT, gain=config.damping.gain, config=config, rigid=rigid,
        reference_peak=peak_velocity_error(result.logs["motor_pd"]),
        estimator=configure_for_scenario(EstimatorConfig(), SHORT),
        trajectory=MakeSquarePathTrajectory(SHORT.trajectory, robot=rigid, time_step=H))
    assert not check.stable and "NaN" in check.reason and check.metrics is None
    assert issubclass(LoopDiverged, DataError)          # the command line's refusal type


def test_the_command_writes_a_diverged_loop_as_unstable(tmp_path):
    """drake-jointest feedback with a gain that diverges to NaN: exit 0, strict JSON with the
    PD's metrics and null for the diverged loops, the figure of the PD's run."""
    from drake_jointest.cli import main

    config = tmp_path / "unstable.yaml"
    config.write_text("damping:\n  gain: [0.0, 2.0, 0.0, 0.0, 0.0, 0.0]\n")
    out = tmp_path / "out"
    assert main(["feedback", "--scenario", "ideal", "--config", str(config), "--out",
                 str(out), "--quiet"]) == 0
    report = json.loads((out / "feedback.json").read_text())
    assert report["stable"] == {"motor_pd": True, "estimate_feedback": False,
                                "estimate_feedback_unc": False}
    assert report["residual_vibration_mm"]["motor_pd"] > 0
    assert report["residual_vibration_mm"]["estimate_feedback"] is None
    assert all("NaN" in why for why in report["unstable_reason"].values())
    assert (out / "feedback_stop.png").stat().st_size > 0
