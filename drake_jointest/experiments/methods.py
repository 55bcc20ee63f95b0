"""Every estimator of Chen & Tomizuka (2014) §V-B on one sensor log.

``Motor``       N⁻¹ q_m, differentiated (no model, no accelerometer);
``InvKine``     the stage outputs q̂_l°, q̂̇_l°, q̂̈_l of the online (100 Hz pre-filtered) run;
``KKF-Online``  the causal diagram: adaptive KKF bank (eq. 19, 24-25) after the same stages;
``KKF-Online-Paper`` the same with §V-B's prefilter literally on every raw signal
                (``online_prefilter.mode: paper``; KKF-Online filters only the deflection path);
``KKF-Offline`` 30 Hz zero-phase pre-filter on f_a and q̂_l°, the IDK on the filtered signals,
                then the RTS smoother inside EM (eq. 19-23);
and the ``-Unc`` variants, whose estimator uses 2x the nominal K_J and D_J (§V-E).

The causal stages always run through the Drake diagram of :mod:`drake_jointest.station.estimation_diagram`, so
an estimate from a log equals the one computed live next to the simulated robot.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Sequence
from typing import Callable, Optional

import numpy as np

from drake_jointest.estimators.baselines import motor_baseline
from drake_jointest.estimators.calibration.correction import corrected_accel_log
from drake_jointest.estimators.load_side import SENSOR_PORTS, EstimatorConfig
from drake_jointest.estimators.offline import OfflineResult, kkf_offline
from drake_jointest.experiments.imu_arm import (
    IMU_METHODS,
    MOTOR_FUSED_METHODS,
    imu_estimates,
)
from drake_jointest.experiments.metrics import MethodEstimates
from drake_jointest.logs.format import Log
from drake_jointest.station.estimation_diagram import (
    EstimationRun,
    configure_for_log,
    estimate_from_log,
)
from drake_jointest.validation import ConfigError, DataError

#: The suffix of the §V-E variants, whose estimator uses K̂_J, D̂_J scaled (2x in the paper).
UNCERTAIN_SUFFIX = "-Unc"
#: Every method of Table I, in the paper's row order: the one list reports, the command line
#: and the studies read (with the -Cal methods below and the link-IMU methods of Wang et al.
#: 2013, ``IMU_METHODS`` of :mod:`drake_jointest.experiments.imu_arm`, which need link IMU
#: channels).
METHODS = ("Motor", "KKF-Offline", "KKF-Online", "KKF-Online-Paper", "InvKine",
           "KKF-Offline-Unc", "KKF-Online-Unc", "InvKine-Unc")
#: KKF-Online with the paper's literal prefilter (``online_prefilter.mode: paper``); its run
#: is ``EstimationResult.online[PAPER_SUFFIX]``.
PAPER_SUFFIX = "-Paper"
PAPER_PREFILTER_METHOD = "KKF-Online" + PAPER_SUFFIX
#: The methods built from the nominal model only, in their own settings (what ``estimate``
#: runs by default; the paper's literal KKF-Online, a reference for Table I, by name).
NOMINAL_METHODS = tuple(m for m in METHODS
                        if not m.endswith(UNCERTAIN_SUFFIX) and m != PAPER_PREFILTER_METHOD)
#: The suffix of the methods whose estimator was calibrated on the log itself (issue #15,
#: ``drake-jointest calibrate``): ``-Cal`` from the nominal config, ``-Unc-Cal`` from the -Unc
#: one; their configs come in ``estimate_methods(calibrated_config=...)``.
CALIBRATED_SUFFIX = "-Cal"
CALIBRATED_METHODS = ("KKF-Offline-Cal", "KKF-Online-Cal", "KKF-Offline-Unc-Cal",
                      "KKF-Online-Unc-Cal")
#: Every method a command can ask for, in report order: Table I's, the calibrated ones, the
#: link-IMU ones.
ALL_METHODS = METHODS + CALIBRATED_METHODS + IMU_METHODS
#: The methods that run the load-side estimator (all but Motor), without their suffix.
_ESTIMATOR_METHODS = ("InvKine", "KKF-Online", "KKF-Offline")
#: The outputs an online run keeps (``EstimationResult.online``): the stage outputs
#: (InvKine), the KKF's estimates and the diagnostics ``estimate`` writes. The causal run of
#: the offline path keeps only what :func:`kkf_offline` reads (7 of the 90 values/sample).
ONLINE_OUTPUTS = ("q_rough", "v_rough", "a_estimate", "q_estimate", "v_estimate",
                  "kkf_covariance", "kkf_innovation", "kkf_noise_covariance",
                  "kkf_measurement_valid", "rough_valid")
#: Of those, the diagnostics (covariances, innovations, flags) are kept in float32: they feed
#: normalized-innovation tests, for which 7 significant digits are plenty, and are 54 of the
#: online run's 85 values per sample. The estimates stay float64: float32 resolves 0.24 µrad
#: at 3 rad, and KKF-Offline's errors on the ideal robot are a few µrad.
KKF_DIAGNOSTICS = ("kkf_covariance", "kkf_innovation", "kkf_noise_covariance",
                   "kkf_measurement_valid")  # what `estimate` writes for evaluate's NIS
DIAGNOSTIC_OUTPUTS = KKF_DIAGNOSTICS + ("rough_valid",)
_OFFLINE_INPUTS = ("q_rough", "rough_valid")


@dc.dataclass
class EstimationResult:
    """Estimates per method on the log's sample times, plus the raw runs."""

    estimates: MethodEstimates
    #: The estimator configuration the methods ran with (after :func:`configure_for_log`).
    config: EstimatorConfig
    online: dict[str, EstimationRun] = dc.field(default_factory=dict)   # "", "-Unc", "-Paper"
    offline: dict[str, OfflineResult] = dc.field(default_factory=dict)  # "" or "-Unc"
    #: The link-IMU methods' run (None when none was asked for).
    imu: Optional[object] = None


def check_methods(methods: Sequence[str]) -> list[str]:
    """``methods`` as a list; ConfigError naming any that is not in :data:`ALL_METHODS`."""
    methods = list(methods)
    if not methods:
        raise ConfigError(f"no methods given; choose from {list(ALL_METHODS)}")
    unknown = [m for m in methods if m not in ALL_METHODS]
    if unknown:
        raise ConfigError(f"unknown methods {unknown}; choose from {list(ALL_METHODS)}")
    return methods


def method_groups(methods: Sequence[str]) -> list[list[str]]:
    """``methods`` split into the sets that share a run, in :func:`estimate_methods`' order:
    Motor; per estimator (nominal, -Unc, -Cal, -Unc-Cal) its InvKine and KKF-Online (one
    causal run), then its KKF-Offline (a run of its own); KKF-Online-Paper; the link-IMU
    methods, with the nominal online group when they fuse its rough estimate (eq. 3). One
    :func:`estimate_methods` call per group gives the estimates of one call for all, so a
    caller that writes each group's estimates before the next holds one group's arrays at a
    time (``estimate`` on a long log)."""
    methods = check_methods(methods)
    groups: list[list[str]] = []

    def take(names) -> list[str]:
        group = [m for m in names if m in methods]
        if group:
            groups.append(group)
        return group

    take(["Motor"])
    imu = [m for m in methods if m in IMU_METHODS]
    fused = [m for m in imu if m in MOTOR_FUSED_METHODS]
    for suffix in ("", UNCERTAIN_SUFFIX, CALIBRATED_SUFFIX,
                   UNCERTAIN_SUFFIX + CALIBRATED_SUFFIX):
        if take(["InvKine" + suffix, "KKF-Online" + suffix]) and not suffix and fused:
            groups[-1] += imu  # they reuse this run's rough estimate
            imu = []
        take(["KKF-Offline" + suffix])
    take([PAPER_PREFILTER_METHOD])
    take(imu)
    return groups


def parse_methods(text: str) -> list[str]:
    """Methods from a comma-separated list; ConfigError naming an unknown one."""
    return check_methods([m.strip() for m in text.split(",") if m.strip()])


def hold_nonfinite(x: np.ndarray) -> np.ndarray:
    """``x`` with every non-finite sample replaced by the last finite one before it (what a
    sampled sensor's hold shows); leading non-finite samples take the first finite one."""
    x = np.array(x, dtype=float)
    for j in range(x.shape[1]):
        col = x[:, j]
        ok = np.isfinite(col)
        if ok.all():
            continue
        if not ok.any():
            raise DataError(f"channel column {j} has no finite sample")
        idx = np.where(ok, np.arange(col.size), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.flatnonzero(ok)[0])
        idx[:first] = first
        x[:, j] = col[idx]
    return x


def estimate_methods(log: Log, config: EstimatorConfig | None = None, *,
                     methods: Sequence[str] = NOMINAL_METHODS, adopt_model: bool = True,
                     calibrated_config: Optional[dict[str, EstimatorConfig]] = None,
                     progress: Optional[Callable[[str], None]] = None) -> EstimationResult:
    """Runs ``methods`` (names of :data:`METHODS`) on ``log``; estimates on ``log.t``.

    The configuration is completed from the log first (:func:`configure_for_log`: the
    accelerometer mount the log records, its model when ``adopt_model``); what it says about
    that goes to ``progress``. ``calibrated_config``: the calibrated configs of the ``-Cal``
    methods, keyed "" (calibrated from ``config``) and "-Unc" (from its -Unc variant). A
    config's accelerometer correction (``idk.accel_bias``, ``accel_scale``; ``accel_delay_s``
    on the offline path only) is applied to the log first.
    """
    methods = check_methods(methods)
    say = progress or (lambda message: None)
    config, notes = configure_for_log(EstimatorConfig() if config is None else config, log,
                                      adopt_model=adopt_model)
    for note in notes:
        say(note)
    imu_methods = [m for m in methods if m in IMU_METHODS]
    if len(imu_methods) < len(methods) or set(imu_methods) & set(MOTOR_FUSED_METHODS):
        for name in SENSOR_PORTS:
            log.channel(name)
    if log.t.shape[0] < 3:
        raise DataError(f"the log has {log.t.shape[0]} samples; the estimators need >= 3")
    # A per-joint channel must match the model, else the first stage to notice names a drive.
    n = len(config.nominal_drives().gear_ratio)
    for name in ("motor_position", "motor_torque"):
        y = log.channels.get(name)
        if y is not None and np.ndim(y) == 2 and y.shape[1] != n:
            raise DataError(f"log channel {name} has {y.shape[1]} columns, but the model "
                            f"{config.model!r} has {n} joints")
    # A static start as long as the log would leave the KKF in it to the end (Remark 1).
    if (any("KKF" in m for m in methods) and config.kkf.initial == "static"
            and config.kkf.static_duration_s >= log.duration):
        raise ConfigError(f"kkf.static_duration_s = {config.kkf.static_duration_s!r} s must be "
                          f"shorter than the log ({log.duration:.6g} s): the KKF starts from "
                          f"that long a rest at the log's start; give --config a shorter one "
                          f"(kkf: {{static_duration_s: ...}}) for a log that rests less")
    estimates = MethodEstimates(t=log.t.copy())
    result = EstimationResult(estimates=estimates, config=config)

    def online(cfg: EstimatorConfig, key: str, label: str) -> dict[str, np.ndarray]:
        """The outputs of the causal diagram with ``cfg``, run once per ``key``."""
        if key not in result.online:
            say(label)
            result.online[key] = estimate_from_log(
                corrected_accel_log(log, cfg.idk, delay=False), cfg, prefilter=True,
                outputs=ONLINE_OUTPUTS, float32_outputs=DIAGNOSTIC_OUTPUTS)
        return result.online[key].outputs

    if "Motor" in methods:
        say("Motor")
        b = motor_baseline(t=log.t, motor_position=hold_nonfinite(log.channel("motor_position")),
                           gear_ratio=np.asarray(config.nominal_drives().gear_ratio, float))
        estimates.add("Motor", q=b.q, v=b.v, a=b.a)
    for suffix in ("", UNCERTAIN_SUFFIX, CALIBRATED_SUFFIX, UNCERTAIN_SUFFIX + CALIBRATED_SUFFIX):
        wanted = [m for m in _ESTIMATOR_METHODS if m + suffix in methods]
        if not wanted:
            continue
        if suffix.endswith(CALIBRATED_SUFFIX):
            start = suffix[:-len(CALIBRATED_SUFFIX)]
            if calibrated_config is None or start not in calibrated_config:
                raise ConfigError(f"{[m + suffix for m in wanted]} need the calibrated config "
                                  f"(calibrated_config[{start!r}]); on the command line: "
                                  f"`calibrate --log LOG --out DIR`, then `estimate --config "
                                  f"DIR/estimator.yaml --methods {','.join(wanted)}`")
            cfg = calibrated_config[start]
        else:
            cfg = config.uncertain() if suffix else config
        if "KKF-Offline" in wanted:
            # Before the online run: with both in one call (demo), EM's work arrays are best
            # held before the online outputs exist (the estimates are still added in row order).
            say(f"offline smoother + EM{suffix}")
            log_offline = corrected_accel_log(log, cfg.idk, delay=True)
            raw = estimate_from_log(log_offline, cfg, prefilter=False, outputs=_OFFLINE_INPUTS)
            offline = kkf_offline(log_offline, cfg, q_rough=raw.outputs["q_rough"],
                                  rough_valid=raw.outputs["rough_valid"], grid=raw.grid)
            del raw, log_offline  # a corrected copy of the log is not needed past this point
            result.offline[suffix] = offline
        if "InvKine" in wanted or "KKF-Online" in wanted:
            o = online(cfg, suffix, f"online estimator{suffix}")
            if "InvKine" in wanted:
                estimates.add("InvKine" + suffix, q=o["q_rough"], v=o["v_rough"],
                              a=o["a_estimate"])
            if "KKF-Online" in wanted:
                estimates.add("KKF-Online" + suffix, q=o["q_estimate"], v=o["v_estimate"],
                              a=o["a_estimate"])
        if "KKF-Offline" in wanted:
            offline = result.offline[suffix]
            xs = offline.em.x_smooth
            estimates.add("KKF-Offline" + suffix, q=xs[:, :, 0], v=xs[:, :, 1], a=offline.u)
    if PAPER_PREFILTER_METHOD in methods:
        paper = dc.replace(config, online_prefilter=dc.replace(config.online_prefilter,
                                                               mode="paper"))
        o = online(paper, PAPER_SUFFIX, "online estimator, §V-B prefilter on every raw signal")
        estimates.add(PAPER_PREFILTER_METHOD, q=o["q_estimate"], v=o["v_estimate"],
                      a=o["a_estimate"])
    if imu_methods:
        q_rough = None
        if set(imu_methods) & set(MOTOR_FUSED_METHODS):
            q_rough = online(config, "", "online estimator (eq. 3 for EKF+Motor)")["q_rough"]
        say(", ".join(imu_methods))
        imu = imu_estimates(log, methods=imu_methods, q_rough=q_rough, say=say,
                            gear_ratio=np.asarray(config.nominal_drives().gear_ratio, float))
        for name in imu_methods:
            a = imu.fusions[name].theta_ddot if name in imu.fusions else None
            estimates.add(name, q=imu.q[name], v=imu.v[name], a=a)
        result.imu = imu
    return result
