"""``drake-jointest bench``: speed figures against the papers and other libraries.

Runs the benchmark modules of :mod:`drake_jointest.benchmarks` (simulation, causal estimator
from logs, offline EM + smoother against pykalman and filterpy, the IMU EKF, stage-1 cost,
fresh commands and memory) in this process and writes one JSON file, plus a table on stdout
with each figure beside its target (:data:`TARGETS`) and a pass/fail mark; ``--check`` exits 1
when a figure misses its target.
Comparisons with optional libraries (the ``bench`` extra: pykalman, filterpy) are skipped with
a note when the library is missing.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import platform
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import ModuleType

from drake_jointest.commands.common import check_out_file, make_say
from drake_jointest.experiments.report import to_json
from drake_jointest.fileio import write_text_atomic

#: The package whose modules ``bench_*`` the command runs (shipped in the wheel).
BENCHMARKS_PACKAGE = "drake_jointest.benchmarks"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="FILE.json", help="output JSON file")
    parser.add_argument("--force", action="store_true", help="overwrite an existing --out")
    parser.add_argument("--check", action="store_true",
                        help="exit with status 1 when a figure misses its target")
    parser.add_argument("--quick", action="store_true",
                        help="fewer repeats and smaller sweeps (a smoke test, noisier figures)")


def _load(name: str) -> ModuleType:
    """The benchmark module ``name`` (imported on first use: each pulls in what it times)."""
    return importlib.import_module(f"{BENCHMARKS_PACKAGE}.{name}")


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {"python": platform.python_version()}
    for lib in ("drake", "numpy", "numba", "scipy", "pykalman", "filterpy"):
        try:
            versions[lib] = version(lib)
        except PackageNotFoundError:  # an optional library that is not installed
            versions[lib] = None
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "versions": versions}


#: (JSON key, label, unit, "min" (at least) or "max" (at most) or "range", target): the speed
#: targets live here, printed beside the measured figures and checked by ``--check``.
TARGETS = (
    ("simulation_realtime_factor", "simulation real-time factor (6-DOF, all sensors)", "x",
     "min", 25.0),
    ("estimator_realtime_factor", "causal estimator from logs, real-time factor", "x", "min",
     80.0),
    ("offline_em_seconds", "offline EM, 50 it, 6 joints x 5512 samples", "s", "max", 0.1),
    ("em_speedup_vs_pykalman", "EM speed-up vs pykalman", "x", "min", 1000.0),
    ("scaling_exponent_T", "EM cost exponent in the samples T", "", "range", [0.9, 1.1]),
    ("scaling_exponent_n", "EM cost exponent in the joints n", "", "range", [0.9, 1.1]),
    ("cold_simulate_seconds", "fresh `simulate` (5.5 s path), wall", "s", "max", 2.0),
    ("cold_estimate_seconds", "fresh `estimate` (5.5 s log), wall", "s", "max", 3.0),
    ("cold_demo_seconds", "fresh `demo`, wall", "s", "max", 10.0),
    ("estimate_peak_rss_mb", "`estimate` peak memory (own VmHWM), 120 s log (quick: 30 s)",
     "MB", "max", 600.0),
    ("estimate_rss_kb_per_sample", "`estimate` memory growth per sample", "KB", "max", 1.0),
    # A mapping (joint count → figure) passes when every entry does.
    ("imu_ekf_us_per_joint_step", "IMU EKF µs per joint-step", "µs", "max", 30.0),
)


def _meets(kind: str, value: float, target) -> bool:
    if kind == "min":
        return value >= target
    if kind == "max":
        return value <= target
    return target[0] <= value <= target[1]


def _target_text(kind: str, target, unit: str) -> str:
    if kind == "range":
        return f"{target[0]:g}..{target[1]:g}"
    return f"{'>=' if kind == 'min' else '<='} {target:g}{unit and ' ' + unit}"


def _value_text(value: float, unit: str) -> str:
    return f"{value:.3g}{unit and ' ' + unit}"


def _has(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def run(args: argparse.Namespace) -> int:
    check_out_file(args.out, force=args.force)
    quick = bool(args.quick)
    notes = []
    say = make_say("bench")

    say("simulation (full square path, all sensors) ...")
    sim = _load("bench_simulation").run(quick)
    say("causal estimator diagram on the logged square path ...")
    est = _load("bench_estimator").run(quick)
    say("offline EM + smoother (and pykalman / filterpy) ...")
    missing = [lib for lib in ("pykalman", "filterpy") if not _has(lib)]
    if missing:
        notes.append(f"skipped comparisons with {missing}: pip install -e '.[bench]'")
    em = _load("bench_kkf_em").run(quick, skip=tuple(missing))
    say("IMU cascade EKF ...")
    imu = _load("bench_imu_ekf").run(quick)
    say("stage-1 cost (rough + IDK) ...")
    stage1 = _load("bench_stage1").run(quick)
    say("fresh commands: simulate, estimate, demo; estimate's memory on a long log ...")
    cold = _load("bench_cold").run(quick)

    fanuc = {k: v for k, v in imu.items() if k.startswith("fanuc_6dof/fol/")}
    result = {
        "simulation_realtime_factor": sim["realtime_factor"],
        "estimator_realtime_factor": est["estimator_realtime_factor"],
        "estimator_us_per_step": est["estimator_us_per_step"],
        "offline_em_seconds": em["em_50it_6j_5512_s"],
        "pykalman_em_seconds_same_work": em.get("pykalman_em_50it_6j_5512_s_scaled"),
        "em_speedup_vs_pykalman": em.get("em_speedup_vs_pykalman"),
        "imu_ekf_us_per_joint_step": {k.split("/")[-1]: v["system_us_per_joint_step"]
                                      for k, v in fanuc.items()},
        "scaling_exponent_T": em["em_scaling_exponent_T"],
        "scaling_exponent_n": em["em_scaling_exponent_n"],
        "fused_kernel_us_per_step": est["fused_kernel_cpu_us_per_step"],
        **{key: cold[key] for key in ("cold_simulate_seconds", "cold_estimate_seconds",
                                      "cold_demo_seconds", "estimate_peak_rss_mb",
                                      "estimate_rss_kb_per_sample")},
        "machine": machine(),
        "quick": quick,
        "notes": notes + [em.get("pykalman_scaling_note", ""),
                          "estimate's peak memory: " + cold.get("peak_rss_source", ""),
                          "paper 1 (MATLAB, 2.53 GHz dual core): 1.787 s for 5.512 s of data "
                          "= 3.1x real time; EKF of [9], [11]: 4.9 s per second of data"],
        "details": {"simulation": sim, "estimator": est, "em": em, "imu_ekf": imu,
                    "stage1": stage1, "cold": cold},
    }
    write_text_atomic(args.out, to_json(result), force=args.force)
    result["targets"] = {}
    rows = []
    for key, label, unit, kind, target in TARGETS:
        value = result.get(key)
        if value is None:
            rows.append((label, "—", _target_text(kind, target, unit), "skipped"))
            continue
        values = value if isinstance(value, dict) else {None: value}
        ok = all(_meets(kind, v, target) for v in values.values())
        result["targets"][key] = {"target": target, "kind": kind, "pass": ok}
        text = ", ".join(_value_text(v, unit) if k is None else f"{k}: {_value_text(v, unit)}"
                         for k, v in values.items())
        rows.append((label, text, _target_text(kind, target, unit), "pass" if ok else "FAIL"))
    rows.append(("estimator µs per step in its diagram / fused kernel alone",
                 f"{result['estimator_us_per_step']:.1f} / "
                 f"{result['fused_kernel_us_per_step']:.1f}", "", ""))
    write_text_atomic(args.out, to_json(result), force=True)
    width = max(len(r[0]) for r in rows)
    for name, value, target, mark in rows:
        print(f"{name:<{width}}  {value:>16}  {target:<12} {mark}")
    failed = [r[0] for r in rows if r[3] == "FAIL"]
    print(f"wrote {args.out}; {len(failed)} figure(s) short of target")
    return 1 if args.check and failed else 0
