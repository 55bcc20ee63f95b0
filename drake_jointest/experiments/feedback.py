"""Online feedback with the load-side estimate in the loop: active damping from KKF-Online.

:func:`run_feedback` compares the motor-side PD alone with the PD plus active damping
(:mod:`drake_jointest.control.feedback`) fed by KKF-Online running live next to the robot,
and measures the residual vibration of the true TCP after the stop.

:func:`design_damping_gains` is the rule behind :class:`ActiveDampingConfig`'s default gains,
run on the designer's (nominal) model: per joint group the largest gain at which the closed
loop stays stable (:func:`check_closed_loop`), then the largest stable common scale of those
per-group limits (the groups couple), then a gain margin (2: half of it).
``scripts/design_active_damping.py`` runs it on the ``ideal`` scenario.

A loop that diverges to NaN or inf is a result, not an error:
:func:`simulate_with_active_damping` raises :class:`LoopDiverged`, and both
:func:`run_feedback` and :func:`check_closed_loop` report it as unstable (no metrics; null in
the JSON).

No ``from __future__ import annotations`` here: FeedbackConfig is loaded by yaml_load_typed.
"""

import dataclasses as dc
import math
from collections.abc import Sequence
from typing import Callable, Optional

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.control.feedback import ActiveDampingConfig, AddActiveDamping
from drake_jointest.control.trajectory import JointTrajectory, MakeSquarePathTrajectory
from drake_jointest.estimators.load_side import AddLoadSideEstimator, EstimatorConfig
from drake_jointest.experiments import plotting
from drake_jointest.experiments.metrics import rms_mm, stop_time, tcp_positions
from drake_jointest.logs.format import Log
from drake_jointest.plant.rigid import MakeRigidRobot, RigidRobot
from drake_jointest.station.estimation_diagram import configure_for_scenario
from drake_jointest.station.scenario import Scenario
from drake_jointest.station.sim_cell import (
    AddSimulatedCell,
    SetInitialState,
    collect_log,
    sample_count,
    simulate,
)
from drake_jointest.validation import (
    ConfigError,
    DataError,
    require_nonnegative,
    require_positive,
)

#: Controllers compared by :func:`run_feedback` (the -Unc one uses 2x K̂_J, D̂_J, §V-E).
CONTROLLERS = ("motor_pd", "estimate_feedback", "estimate_feedback_unc")
#: The channels of a closed-loop run that must stay finite (a diverging loop reaches them
#: first: the link, the rotor, and the estimate that closes the loop).
FINITE_CHANNELS = ("q_load", "v_load", "motor_position")


class LoopDiverged(DataError):
    """The closed loop diverged to a non-finite value (the simulation stopped on a NaN, or a
    logged channel is not finite). ``time_s``: where the simulation stopped (None when it
    finished with non-finite samples)."""

    def __init__(self, message: str, *, time_s: Optional[float] = None):
        super().__init__(message)
        self.time_s = time_s


@dc.dataclass
class FeedbackConfig:
    """The feedback experiment: active-damping gains and the residual-vibration metrics."""

    damping: ActiveDampingConfig = dc.field(default_factory=ActiveDampingConfig)
    #: The end of the residual vibration: mean TCP error over this last part of the run [s].
    final_window_s: float = 0.1
    #: Settling band around that final value [mm].
    settling_band_mm: float = 0.02

    def validate(self, prefix: str = "feedback", num_joints: int | None = None) -> None:
        p = f"{prefix}." if prefix else ""
        self.damping.validate(f"{p}damping", num_joints=num_joints)
        require_positive(f"{p}final_window_s", self.final_window_s)
        require_positive(f"{p}settling_band_mm", self.settling_band_mm)


@dc.dataclass(frozen=True)
class VibrationMetrics:
    """Residual vibration after the stop and tracking error of one run."""

    residual_vibration_mm: float   #: max |e(t) − e_final| after the stop
    settling_time_s: float         #: from the stop until |e − e_final| stays in the band
    tracking_rms_mm: float         #: RMS |e(t)| over the run


def vibration_metrics(t: np.ndarray, e_WT: np.ndarray, *, t_stop: float,
                      config: FeedbackConfig) -> VibrationMetrics:
    """Metrics of the TCP error e_WT (T, 3) [m] (see :class:`VibrationMetrics`)."""
    after = t >= t_stop
    final = t >= t[-1] - config.final_window_s
    if not after.any() or final.sum() < 1 or t[-1] - t_stop <= config.final_window_s:
        raise DataError(f"the run ends {t[-1] - t_stop:.3f} s after the stop; the residual "
                        f"vibration needs more than feedback.final_window_s = "
                        f"{config.final_window_s} s")
    e_final = e_WT[final].mean(axis=0)
    dev_mm = 1e3 * np.linalg.norm(e_WT[after] - e_final, axis=1)
    outside = np.flatnonzero(dev_mm > config.settling_band_mm)
    t_after = t[after]
    settle = 0.0 if outside.size == 0 else float(t_after[min(outside[-1] + 1, t_after.size - 1)]
                                                 - t_stop)
    return VibrationMetrics(residual_vibration_mm=float(dev_mm.max()), settling_time_s=settle,
                            tracking_rms_mm=rms_mm(np.linalg.norm(e_WT, axis=1)))


def simulate_with_active_damping(scenario: Scenario, *, estimator: EstimatorConfig,
                                 damping: ActiveDampingConfig,
                                 trajectory: Optional[JointTrajectory] = None
                                 ) -> "ClosedLoopRun":
    """Simulates ``scenario`` with KKF-Online running live next to the robot and its
    ``v_estimate`` closing the active-damping loop into the controller's
    ``torque_correction``. Every system in the loop has state outputs, so the diagram has
    no algebraic loop. Returns the simulation log and the estimate for each sample; raises
    :class:`LoopDiverged` when the loop diverges to NaN or inf."""
    estimator = configure_for_scenario(estimator, scenario)
    builder = DiagramBuilder()
    cell = AddSimulatedCell(builder, scenario=scenario, trajectory=trajectory,
                            controller_torque_input=True)
    h = cell.log_period
    est = AddLoadSideEstimator(builder, config=estimator, time_step=h,
                               sensor_ports=cell.sensors.ports)
    damper = AddActiveDamping(builder, config=damping,
                              gear_ratio=np.asarray(scenario.nominal_drives.gear_ratio, float),
                              kd=cell.controller.gains.kd, time_step=h,
                              delay_ticks=est.latency_ticks["v_estimate"])
    builder.Connect(cell.sensors.ports["motor_position"], damper.GetInputPort("motor_position"))
    builder.Connect(est.ports["v_estimate"], damper.GetInputPort("v_estimate"))
    builder.Connect(damper.GetOutputPort("torque_correction"),
                    cell.controller.GetInputPort("torque_correction"))
    sink = LogVectorOutput(est.GetOutputPort("estimates"), builder, publish_period=h)
    sink.set_name("log_estimates")
    diagram = builder.Build()
    diagram.set_name("active_damping")
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    SetInitialState(diagram, context, cell)
    simulator.Initialize()
    # The estimator settles on the first sensor sample (the robot rests there, Remark 1).
    est.warm_start(context)
    num_samples = sample_count(scenario.end_time, period=h)
    try:
        simulator.AdvanceTo(est.run_time(num_samples))
    except RuntimeError as e:
        # Drake refuses a NaN force or state ("Detected NaN in ..."); anything else is a bug.
        if "NaN" not in str(e):
            raise
        t = context.get_time()
        raise LoopDiverged(f"the closed loop diverged: NaN at t = {t:.3f} s ({e})",
                           time_s=t) from None
    v_estimate = est.outputs_for_samples(sink.FindLog(context), num_samples=num_samples,
                                         names=["v_estimate"])["v_estimate"]
    log = collect_log(cell, context, num_samples=num_samples)
    for name, values in [(c, log.channel(c)) for c in FINITE_CHANNELS] + \
            [("v_estimate", v_estimate)]:
        bad = ~np.all(np.isfinite(values), axis=1)
        if bad.any():
            raise LoopDiverged(f"the closed loop diverged: non-finite {name} from t = "
                               f"{log.t[np.argmax(bad)]:.3f} s")
    return ClosedLoopRun(log=log, v_estimate=v_estimate)


@dc.dataclass
class ClosedLoopRun:
    log: Log
    #: q̂̇_l (T, n) for each sensor sample (shifted back by the estimator's latency).
    v_estimate: np.ndarray


@dc.dataclass
class FeedbackResult:
    #: Per controller that finished its run (a diverged one has none).
    metrics: dict[str, VibrationMetrics]
    logs: dict[str, Log]
    #: None when no controller finished.
    t_stop: Optional[float]
    #: Per controller run: why its closed loop is unstable ("" when stable; see
    #: :func:`instability_reason`).
    unstable: dict[str, str] = dc.field(default_factory=dict)

    def stable(self, name: str) -> bool:
        return not self.unstable.get(name, "")

    def as_json(self) -> dict:
        """feedback.json: {"residual_vibration_mm": {controller: x}, "settling_time_s": ...,
        "tracking_rms_mm": ..., "stable": {controller: bool}, "unstable_reason":
        {controller: why}}; a controller whose loop diverged has null metrics."""
        names = list(self.unstable)
        out: dict = {}
        for field in ("residual_vibration_mm", "settling_time_s", "tracking_rms_mm"):
            out[field] = {name: (getattr(self.metrics[name], field)
                                 if name in self.metrics else None) for name in names}
        base = self.metrics.get("motor_pd")
        if base is not None and base.residual_vibration_mm > 0:
            out["residual_vibration_reduction"] = {
                name: (1.0 - self.metrics[name].residual_vibration_mm
                       / base.residual_vibration_mm if name in self.metrics else None)
                for name in names if name != "motor_pd"}
        out["stable"] = {name: self.stable(name) for name in names}
        out["unstable_reason"] = {name: why for name, why in self.unstable.items() if why}
        out["stop_time_s"] = self.t_stop
        return out


def instability_reason(log: Log, metrics: VibrationMetrics, *, t_stop: float,
                       reference_peak: Optional[np.ndarray], config: FeedbackConfig,
                       blowup_ratio: float = 2.0) -> str:
    """Why a finished closed-loop run counts as unstable ("" when stable): some joint's peak
    velocity error above ``blowup_ratio`` times ``reference_peak`` (the PD alone's; skipped
    when None), which catches a loop that diverges while the robot moves and is caught again
    by the friction at rest; or the TCP not settled into ``config.settling_band_mm`` before
    the final window (a mode without damping left)."""
    if reference_peak is not None:
        peak = peak_velocity_error(log)
        ratio = peak / np.asarray(reference_peak, dtype=float)
        if np.any(ratio > blowup_ratio):
            j = int(np.argmax(ratio))
            return (f"joint {j + 1} peak velocity error {peak[j]:.3g} rad/s = "
                    f"{ratio[j]:.3g} x the PD's")
    if metrics.settling_time_s >= log.t[-1] - t_stop - config.final_window_s:
        return "not settled before the final window"
    return ""


def run_feedback(scenario: Scenario, *, config: FeedbackConfig,
                 estimator: Optional[EstimatorConfig] = None,
                 controllers: Sequence[str] = CONTROLLERS, blowup_ratio: float = 2.0,
                 progress: Optional[Callable[[str], None]] = None) -> FeedbackResult:
    """Runs the square path under each of ``controllers`` (:data:`CONTROLLERS`) and measures
    the true TCP error |FK(q_l) − FK(q_d)|. The estimator uses the controller's nominal
    drives; ``estimate_feedback_unc`` its "-Unc" variant. Each closed loop is judged as
    :func:`check_closed_loop` does (against the PD's peak velocity errors when ``motor_pd``
    runs first); a loop that diverges to NaN or inf is reported in ``unstable`` with no
    metrics, not raised."""
    scenario.validate()
    require_positive("blowup_ratio", blowup_ratio)
    unknown = [x for x in controllers if x not in CONTROLLERS]
    if unknown or not controllers:
        raise ConfigError(f"unknown controllers {unknown or list(controllers)}; choose from "
                          f"{list(CONTROLLERS)}")
    rigid = MakeRigidRobot(scenario.robot.model)
    config.validate("feedback", num_joints=rigid.num_joints)
    say = progress or (lambda message: None)
    h = 1.0 / scenario.controller.rate_hz
    trajectory = MakeSquarePathTrajectory(scenario.trajectory, robot=rigid, time_step=h)
    estimator = configure_for_scenario(
        EstimatorConfig() if estimator is None else estimator, scenario)
    logs: dict[str, Log] = {}
    metrics: dict[str, VibrationMetrics] = {}
    unstable: dict[str, str] = {}
    reference_peak = None
    t_stop = None
    for name in controllers:
        say(name)
        if name == "motor_pd":
            log = simulate(scenario, trajectory=trajectory)
        else:
            cfg = estimator.uncertain() if name.endswith("_unc") else estimator
            try:
                log = simulate_with_active_damping(scenario, estimator=cfg,
                                                   damping=config.damping,
                                                   trajectory=trajectory).log
            except LoopDiverged as e:
                unstable[name] = str(e)
                continue
        t_stop = stop_time(log) if t_stop is None else t_stop
        e_WT = tcp_positions(rigid, log.channel("q_load")) - \
            tcp_positions(rigid, log.channel("q_desired"))
        logs[name] = log
        metrics[name] = vibration_metrics(log.t, e_WT, t_stop=t_stop, config=config)
        if name == "motor_pd":
            reference_peak = peak_velocity_error(log)
            unstable[name] = ""
        else:
            unstable[name] = instability_reason(log, metrics[name], t_stop=t_stop,
                                                reference_peak=reference_peak, config=config,
                                                blowup_ratio=blowup_ratio)
    return FeedbackResult(metrics=metrics, logs=logs, t_stop=t_stop, unstable=unstable)


#: Joint groups of :func:`design_damping_gains` (six joints): J1, which makes the Y motion and
#: carries most of the residual vibration; J2 and J3, coupled through the off-diagonal
#: inertia; the wrist.
DESIGN_GROUPS = ((0,), (1, 2), (3, 4, 5))


@dc.dataclass(frozen=True)
class StabilityCheck:
    """One closed-loop run of :func:`check_closed_loop`."""

    gain: tuple[float, ...]
    stable: bool
    #: Why the run counts as unstable ("" when stable).
    reason: str
    #: None when the simulation stopped on a NaN.
    metrics: Optional[VibrationMetrics]
    #: max_t |q̇_l − q̇_d| per joint [rad/s] (None when the simulation stopped on a NaN).
    peak_velocity_error: Optional[tuple[float, ...]]


def peak_velocity_error(log: Log) -> np.ndarray:
    """max_t |q̇_l − q̇_d| per joint (n,) of a simulated log [rad/s]."""
    return np.max(np.abs(log.channel("v_load") - log.channel("v_desired")), axis=0)


def check_closed_loop(scenario: Scenario, *, gain: Sequence[float],
                      reference_peak: np.ndarray, config: FeedbackConfig,
                      estimator: EstimatorConfig, trajectory: JointTrajectory,
                      rigid: RigidRobot, blowup_ratio: float = 2.0) -> StabilityCheck:
    """Runs the whole path with active damping ``gain`` and KKF-Online in the loop and says
    whether the closed loop is stable. Unstable: the loop diverges to NaN or inf
    (:class:`LoopDiverged`), or :func:`instability_reason` finds a reason against
    ``reference_peak`` (the PD alone's peak velocity errors)."""
    require_positive("blowup_ratio", blowup_ratio)
    gain = tuple(float(x) for x in gain)
    try:
        log = simulate_with_active_damping(scenario, estimator=estimator,
                                           damping=ActiveDampingConfig(gain=list(gain)),
                                           trajectory=trajectory).log
    except LoopDiverged as e:
        return StabilityCheck(gain=gain, stable=False, reason=str(e), metrics=None,
                              peak_velocity_error=None)
    t_stop = stop_time(log)
    e_WT = tcp_positions(rigid, log.channel("q_load")) - \
        tcp_positions(rigid, log.channel("q_desired"))
    m = vibration_metrics(log.t, e_WT, t_stop=t_stop, config=config)
    reason = instability_reason(log, m, t_stop=t_stop, reference_peak=reference_peak,
                                config=config, blowup_ratio=blowup_ratio)
    return StabilityCheck(gain=gain, stable=not reason, reason=reason, metrics=m,
                          peak_velocity_error=tuple(float(x) for x in peak_velocity_error(log)))


def largest_stable(is_stable: Callable[[float], bool], *, step: float, limit: float) -> float:
    """The largest of step, 2 step, ... <= ``limit`` below the first value that
    ``is_stable`` refuses (0 when ``step`` itself is refused)."""
    require_positive("step", step)
    require_nonnegative("limit", limit)
    best = 0.0
    for k in range(1, int(math.floor(limit / step + 1e-9)) + 1):
        if not is_stable(k * step):
            break
        best = k * step
    return best


@dc.dataclass
class DampingDesign:
    """The result of :func:`design_damping_gains`."""

    #: The designed g per joint: margin⁻¹ × scale_limit × direction.
    gain: list[float]
    #: g_max per group (each scanned with the other joints at 0), as {"J1": x, "J2+J3": y}.
    group_limits: dict[str, float]
    #: g_max per joint from its group: the direction of the common-scale scan.
    direction: list[float]
    #: The largest stable common scale k of ``direction`` (<= 1).
    scale_limit: float
    gain_margin: float
    checks: list[StabilityCheck]

    def as_json(self) -> dict:
        return {"gain": self.gain, "group_limits": self.group_limits,
                "direction": self.direction, "scale_limit": self.scale_limit,
                "gain_margin": self.gain_margin,
                "checks": [{"gain": list(c.gain), "stable": c.stable, "reason": c.reason,
                            **({} if c.metrics is None else dc.asdict(c.metrics))}
                           for c in self.checks]}


def design_damping_gains(scenario: Scenario, *, groups: Sequence[Sequence[int]] = DESIGN_GROUPS,
                         step: float = 0.02, scale_step: float = 0.05,
                         gain_margin: float = 2.0, max_gain: float = 1.0,
                         blowup_ratio: float = 2.0, config: Optional[FeedbackConfig] = None,
                         estimator: Optional[EstimatorConfig] = None,
                         progress: Optional[Callable[[str], None]] = None) -> DampingDesign:
    """The active-damping gains by the rule of :mod:`drake_jointest.control.feedback`, on
    ``scenario`` (give it the nominal model, ``ideal``: the designer knows only that):

    1. per group G of ``groups``, with the other joints at 0: g_max,G, the largest multiple
       of ``step`` up to ``max_gain`` at which :func:`check_closed_loop` finds the loop
       stable;
    2. the groups couple (J1's torque excites the wrist), so along the direction
       d = (g_max,G per joint): k_max, the largest stable multiple of ``scale_step`` <= 1;
    3. g = k_max d / ``gain_margin`` (2: a 6 dB gain margin along d).

    Each check runs the whole path (about 1.5 s of computing each)."""
    scenario.validate()
    require_positive("gain_margin", gain_margin)
    if gain_margin < 1.0:
        raise ConfigError(f"gain_margin must be >= 1, got {gain_margin!r}")
    rigid = MakeRigidRobot(scenario.robot.model)
    n = rigid.num_joints
    joints = [int(j) for group in groups for j in group]
    if not groups or any(not group for group in groups) or sorted(joints) != \
            sorted(set(joints)) or any(not 0 <= j < n for j in joints):
        raise ConfigError(f"groups must be non-empty, disjoint lists of joint indices in "
                          f"0..{n - 1}, got {[list(g) for g in groups]}")
    config = FeedbackConfig() if config is None else config
    config.validate("feedback", num_joints=n)
    say = progress or (lambda message: None)
    h = 1.0 / scenario.controller.rate_hz
    trajectory = MakeSquarePathTrajectory(scenario.trajectory, robot=rigid, time_step=h)
    estimator = configure_for_scenario(
        EstimatorConfig() if estimator is None else estimator, scenario)
    reference_peak = peak_velocity_error(simulate(scenario, trajectory=trajectory))
    checks: list[StabilityCheck] = []

    def stable(gain: np.ndarray) -> bool:
        c = check_closed_loop(scenario, gain=gain, reference_peak=reference_peak,
                              config=config, estimator=estimator, trajectory=trajectory,
                              rigid=rigid, blowup_ratio=blowup_ratio)
        checks.append(c)
        say(f"g = {np.round(gain, 4).tolist()}: "
            f"{'stable' if c.stable else 'unstable (' + c.reason + ')'}")
        return c.stable

    direction = np.zeros(n)
    limits: dict[str, float] = {}
    for group in groups:
        index = list(group)

        def on_group(g: float) -> bool:
            gain = np.zeros(n)
            gain[index] = g
            return stable(gain)

        g_max = largest_stable(on_group, step=step, limit=max_gain)
        limits["+".join(f"J{j + 1}" for j in index)] = g_max
        direction[index] = g_max
    k_max = 0.0
    if np.any(direction > 0):
        k_max = largest_stable(lambda k: stable(k * direction), step=scale_step, limit=1.0)
    return DampingDesign(gain=(k_max / gain_margin * direction).tolist(), group_limits=limits,
                         direction=direction.tolist(), scale_limit=k_max,
                         gain_margin=gain_margin, checks=checks)


def plot_feedback(result: FeedbackResult, rigid: RigidRobot, *, before_s: float = 0.3,
                  after_s: float = 0.8):
    """Fig. 7 of paper 1 for both controllers: TCP Y and Z [mm] while coming to a stop (the
    runs that finished; an unstable one labelled so)."""
    if not result.logs:
        raise DataError("no controller's run finished: nothing to plot")
    first = next(iter(result.logs.values()))
    window = (first.t >= result.t_stop - before_s) & (first.t <= result.t_stop + after_s)
    positions = {"Reference": tcp_positions(rigid, first.channel("q_desired")[window])}
    for name, log in result.logs.items():
        label = name if result.stable(name) else f"{name} (unstable)"
        positions[label] = tcp_positions(rigid, log.channel("q_load")[window])
    return plotting.plot_tcp_axes(first.t[window], positions,
                                  title="TCP coming to a stop: motor-side PD vs. active "
                                        "damping with KKF-Online")
