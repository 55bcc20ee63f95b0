"""``drake-jointest sweep``: spec validation, task keys and seeds, and tiny sweeps on Dask.

The sweeps run 2 robots x 2 grid points of 1 s each on a 2-process LocalCluster (module
fixture) and on a 1-process one started by the sweep itself. The test-only task functions
below (a task that fails, a task that ends its own worker process once) are imported by the
workers as ``test_sweep:...``: the fixture puts this folder on the workers' PYTHONPATH.
"""

import csv
import dataclasses as dc
import functools
import io
import json
import logging
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

from drake_jointest.config import load_config
from drake_jointest.experiments.sweep_spec import (
    SweepSpec,
    load_spec,
    plan_tasks,
    robot_seed,
)
from drake_jointest.experiments.sweep_tasks import run_task, task_configs
from drake_jointest.validation import ConfigError

TESTS_DIR = Path(__file__).resolve().parent
REPO_DIR = TESTS_DIR.parent
MARKER_ENV = "DRAKE_JOINTEST_TEST_SWEEP_MARKER"
STIFFNESS_KEY = "scenario.distribution.plant.stiffness_log_std"
TINY = f"""
scenario: realistic
robots: 2
seed: 7
methods: [KKF-Online, KKF-Offline]
duration_s: 1.0
grid:
  {STIFFNESS_KEY}: [0.0, 0.3]
"""


# --- test-only task functions, run on the workers ---------------------------------------

def failing_task(task: dict) -> dict:
    """Raises (a two-line message) for robot 1, runs normally otherwise."""
    if task["robot"] == 1:
        raise ValueError("deliberate failure\nof robot 1")
    return run_task(task)


def dying_task(task: dict) -> dict:
    """The first call anywhere (the marker file does not exist yet) ends its worker process;
    every later call runs normally."""
    try:
        os.close(os.open(os.environ[MARKER_ENV], os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return run_task(task)
    os._exit(3)


# --- spec and tasks, no cluster ------------------------------------------------------------

def tiny_spec(**changes) -> SweepSpec:
    return dc.replace(load_config(SweepSpec, data=TINY), **changes)


def test_shipped_spec_runs_the_table_i_methods():
    from drake_jointest.experiments.report import PAPER_TABLE_I
    from drake_jointest.experiments.sweep_spec import __file__ as spec_module

    spec, base = load_spec(Path(spec_module).parent / "specs" / "realistic_20.yaml")
    assert (spec.robots, spec.scenario, spec.grid) == (20, "realistic", {})
    assert spec.run_methods == list(PAPER_TABLE_I)
    assert len(plan_tasks(spec, base_dir=base)) == 20


@pytest.mark.parametrize("text, message", [
    ("robots: 2\nrobot_count: 3\n", "robot_count"),
    ("robots: 0\n", "robots"),
    ("methods: [Motor, KKF]\n", "KKF"),
    ("grid: {scenario.distribution.plant.stiffnes_log_std: [0.1]}\n", "stiffnes_log_std"),
    ("grid: {plant.stiffness_log_std: [0.1]}\n", "plant.stiffness_log_std"),
    ("grid: {scenario.trajectory.center: [0.1]}\n", "scenario.trajectory.center"),
    ("grid: {scenario.robot.errors.payload_mass_kg: [1.0]}\n", "scenario.distribution"),
    ("grid: {scenario.seed: [1]}\n", "scenario.seed"),
    ("grid: {estimator.online_prefilter.order: [2.5]}\n", "[0]"),
    ("grid: {estimator.online_prefilter.cutoff_hz: [50, 50]}\n", "twice"),
    ("grid: {estimator.online_prefilter.cutoff_hz: []}\n", "no values"),
])
def test_spec_refuses_naming_the_field(text, message):
    with pytest.raises(ConfigError, match=None) as info:
        load_config(SweepSpec, data=text)
    assert message in str(info.value)


def test_grid_value_checked_against_the_scenario_before_any_task():
    spec = tiny_spec(grid={STIFFNESS_KEY: [0.1, -0.2]})
    with pytest.raises(ConfigError) as info:
        plan_tasks(spec, base_dir=REPO_DIR)
    assert f"grid[{STIFFNESS_KEY!r}][1] = -0.2" in str(info.value)
    assert "stiffness_log_std" in str(info.value).split("=", 1)[1]


def test_tasks_seeds_and_keys():
    tasks = plan_tasks(tiny_spec(), base_dir=REPO_DIR)
    assert [(t.robot, t.params[STIFFNESS_KEY]) for t in tasks] == [
        (0, 0.0), (0, 0.3), (1, 0.0), (1, 0.3)]
    # A robot keeps its seed at every grid point and in a larger sweep; robots differ.
    assert tasks[0].seed == tasks[1].seed != tasks[2].seed == tasks[3].seed
    more = plan_tasks(tiny_spec(robots=5, grid={}), base_dir=REPO_DIR)
    assert [t.seed for t in more[:2]] == [tasks[0].seed, tasks[2].seed]
    assert len({t.seed for t in more}) == 5
    assert robot_seed(7, 1) != robot_seed(8, 1)
    # The key is a content hash: equal for the same task, different when anything differs.
    keys = [t.key for t in tasks]
    assert len(set(keys)) == 4 and all(len(k) == 64 for k in keys)
    assert keys == [t.key for t in plan_tasks(tiny_spec(), base_dir=REPO_DIR)]
    for changed in (tiny_spec(duration_s=1.5), tiny_spec(seed=8),
                    tiny_spec(methods=["KKF-Online"])):
        assert not set(keys) & {t.key for t in plan_tasks(changed, base_dir=REPO_DIR)}


def test_calibrate_adds_the_calibrated_methods():
    from drake_jointest.experiments.methods import CALIBRATED_METHODS
    from drake_jointest.experiments.sweep_tasks import calibrated_configs

    spec = tiny_spec(calibrate=True, methods=["KKF-Offline", "KKF-Online-Cal"])
    assert spec.run_methods == ["Motor", "KKF-Offline", "KKF-Online-Cal"] + [
        m for m in CALIBRATED_METHODS if m != "KKF-Online-Cal"]
    assert not ({t.key for t in plan_tasks(spec, base_dir=REPO_DIR)}
                & {t.key for t in plan_tasks(tiny_spec(methods=["KKF-Offline"]),
                                             base_dir=REPO_DIR)})
    assert calibrated_configs(None, None, ["Motor", "KKF-Offline"]) is None


def test_task_configs_apply_the_grid_then_draw_the_robot():
    spec = tiny_spec(grid={STIFFNESS_KEY: [0.0, 0.3], "estimator.online_prefilter.order": [3],
                           "scenario.distribution.sensors.accel_latency_range_s[1]": [0.004]})
    tasks = plan_tasks(spec, base_dir=REPO_DIR)
    (s0, e0), (s1, _) = (task_configs(t.as_json()) for t in tasks[:2])
    # sigma 0 draws no stiffness error (true K_J = nominal); sigma 0.3 draws one per joint.
    nominal_k = s0.nominal_drives.joint_stiffness
    assert s0.robot.errors.stiffness_scale == []
    assert s0.robot.true_drives().joint_stiffness == nominal_k
    assert len(s1.robot.errors.stiffness_scale) == 6
    assert all(abs(k / k0 - 1.0) > 1e-6
               for k, k0 in zip(s1.robot.true_drives().joint_stiffness, nominal_k))
    assert s0.seed == s1.seed == tasks[0].seed
    assert s0.robot.errors.damping_scale == s1.robot.errors.damping_scale
    assert s0.distribution.sensors.accel_latency_range_s == [0.001, 0.004]
    assert 0.001 <= s0.sensors.errors.ee_accel.latency_s <= 0.004
    assert e0.online_prefilter.order == 3 and isinstance(e0.online_prefilter.order, int)
    # The estimator knows the nominal model only.
    from drake_jointest.station.scenario import load_scenario
    nominal = load_scenario("realistic")
    assert e0.nominal_drives() == nominal.nominal_drives
    assert e0.idk.accel == nominal.nominal_accel_mount()


# --- sweeps on Dask ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def reference_task():
    """Robot 1 at stiffness sigma 0.3 computed here, without the sweep's code: the
    independent value of one results.csv row group. (It also compiles the kernels once,
    into the cache the workers read.)"""
    from drake_jointest.estimators.load_side import EstimatorConfig
    from drake_jointest.experiments.methods import estimate_methods
    from drake_jointest.experiments.report import evaluate_study
    from drake_jointest.station.estimation_diagram import configure_for_scenario
    from drake_jointest.station.scenario import load_scenario, randomized
    from drake_jointest.station.sim_cell import simulate

    seed = int(np.random.SeedSequence([7, 1]).generate_state(1)[0])
    base = load_scenario("realistic")
    base = dc.replace(base, duration=1.0, distribution=dc.replace(
        base.distribution, plant=dc.replace(base.distribution.plant, stiffness_log_std=0.3)))
    scenario = dc.replace(randomized(base, robot_seed=seed), seed=seed)
    log = simulate(scenario)
    config = configure_for_scenario(EstimatorConfig(), scenario)
    estimates = estimate_methods(log, config, methods=["Motor", "KKF-Online", "KKF-Offline"])
    return seed, evaluate_study(log, estimates.estimates)


@pytest.fixture(scope="module")
def cluster(reference_task, tmp_path_factory):
    """A 2-process LocalCluster whose workers import this file (and the package from this
    tree); ``MARKER_ENV`` names the marker file of :func:`dying_task`."""
    from dask.distributed import LocalCluster

    marker = tmp_path_factory.mktemp("marker") / "died"
    path = os.pathsep.join([str(TESTS_DIR), str(REPO_DIR), os.environ.get("PYTHONPATH", "")])
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PYTHONPATH", path)
        mp.setenv(MARKER_ENV, str(marker))
        with warnings.catch_warnings():
            # Another cluster on this machine may hold port 8787; a free one is taken.
            warnings.filterwarnings("ignore", message="Port .* is already in use")
            c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                             dashboard_address=None, silence_logs=logging.ERROR)
        with c:
            yield c.scheduler_address, marker


@pytest.fixture(scope="module")
def first_sweep(cluster, tmp_path_factory):
    from drake_jointest.experiments.sweep import run_sweep

    out = tmp_path_factory.mktemp("sweep") / "two_workers"
    outcome = run_sweep(tiny_spec(), base_dir=REPO_DIR, out=out, scheduler=cluster[0])
    return out, outcome


def read_rows(out: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO((out / "results.csv").read_text())))


def test_two_workers_equal_one_worker_and_the_direct_run(first_sweep, reference_task,
                                                         tmp_path):
    from drake_jointest.experiments.sweep import run_sweep

    out, outcome = first_sweep
    assert (outcome.total, outcome.ran, outcome.failed) == (4, 4, 0)
    one = run_sweep(tiny_spec(), base_dir=REPO_DIR, out=tmp_path / "one_worker", workers=1)
    assert one.failed == 0
    assert (tmp_path / "one_worker" / "results.csv").read_text() == \
        (out / "results.csv").read_text()

    rows = read_rows(out)
    assert list(rows[0]) == ["robot", "seed", "method", STIFFNESS_KEY, "tcp_pos_ratio",
                             "tcp_vel_ratio", "tcp_acc_ratio", "tcp_pos_mm", "tcp_vel_mm_s",
                             "tcp_acc_mm_s2"]
    assert len(rows) == 4 * 3
    seed, report = reference_task
    mine = {r["method"]: r for r in rows if r["robot"] == "1" and float(r[STIFFNESS_KEY]) == 0.3}
    assert set(mine) == {"Motor", "KKF-Online", "KKF-Offline"}
    for method, row in mine.items():
        assert int(row["seed"]) == seed
        for column, key in (("tcp_pos", "pos_mm"), ("tcp_vel", "vel_mm_s"),
                            ("tcp_acc", "acc_mm_s2")):
            unit = key.split("_", 1)[1]
            assert float(row[f"{column}_{unit}"]) == pytest.approx(
                report["tcp_rms"][method][key], rel=1e-12)
            assert float(row[f"{column}_ratio"]) == pytest.approx(
                report["tcp_rms_ratio_to_motor"][method][key], rel=1e-12)

    # summary.json against the CSV read back independently.
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["tasks"], summary["finished"], summary["failed"]) == (4, 4, 0)
    for method in ("KKF-Online", "KKF-Offline"):
        ratios = np.array([float(r["tcp_vel_ratio"]) for r in rows if r["method"] == method])
        s = summary["statistics"][method]["tcp_vel_ratio"]
        assert s["median"] == pytest.approx(np.median(ratios), rel=1e-12)
        assert s["q1"] <= s["median"] <= s["q3"]
        assert s["beats_motor_fraction"] == np.mean(ratios < 1.0)
    point = summary["grid_points"][1]
    assert point["params"] == {STIFFNESS_KEY: 0.3}
    assert point["statistics"]["KKF-Offline"]["tcp_pos_ratio"]["n"] == 2
    assert {"ratios_boxplot.png", "ratio_vs_scenario_distribution_plant_stiffness_log_std.png",
            "spec.yaml"} <= {p.name for p in out.iterdir()}


def test_rerun_resumes(first_sweep, cluster):
    from drake_jointest.experiments.sweep import run_sweep

    out, _ = first_sweep
    before = (out / "results.csv").read_text()
    files = sorted((out / "tasks").iterdir())
    stamps = {p.name: p.stat().st_mtime_ns for p in files}
    again = run_sweep(tiny_spec(), base_dir=REPO_DIR, out=out, scheduler=cluster[0])
    assert (again.skipped, again.ran) == (4, 0)
    files[2].unlink()
    again = run_sweep(tiny_spec(), base_dir=REPO_DIR, out=out, scheduler=cluster[0])
    assert (again.skipped, again.ran, again.failed) == (3, 1, 0)
    assert (out / "results.csv").read_text() == before
    assert {p.name: p.stat().st_mtime_ns for p in (out / "tasks").iterdir()
            if p.name != files[2].name} == {k: v for k, v in stamps.items()
                                            if k != files[2].name}


def test_failing_task_is_recorded_and_the_others_finish(first_sweep, cluster, tmp_path,
                                                        monkeypatch, capsys):
    from drake_jointest import cli
    from drake_jointest.commands import sweep as command
    from drake_jointest.experiments.sweep import run_sweep

    out = tmp_path / "failing"
    spec_file = tmp_path / "tiny.yaml"
    spec_file.write_text(TINY)
    monkeypatch.setattr(command, "run_sweep",
                        functools.partial(run_sweep, _task="test_sweep:failing_task"))
    assert cli.main(["sweep", "--spec", str(spec_file), "--out", str(out),
                     "--scheduler", cluster[0]]) == 1
    assert "2 of 4 tasks failed" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["finished"], summary["failed"]) == (2, 2)
    for failure in summary["failures"]:
        assert failure["robot"] == 1
        assert failure["error"].startswith("ValueError: deliberate failure of robot 1 (")
        record = json.loads((out / "tasks" / f"{failure['key']}.json").read_text())
        assert record["error"] == failure["error"] and "\n" not in record["error"]
    good = [r for r in read_rows(first_sweep[0]) if r["robot"] == "0"]
    assert read_rows(out) == good

    # The same command without the failure runs the two failed tasks only.
    monkeypatch.undo()
    assert cli.main(["sweep", "--spec", str(spec_file), "--out", str(out), "--quiet",
                     "--scheduler", cluster[0]]) == 0
    assert (out / "results.csv").read_text() == (first_sweep[0] / "results.csv").read_text()


def test_worker_killed_during_a_task_is_retried(first_sweep, cluster, tmp_path):
    from drake_jointest.experiments.sweep import run_sweep

    address, marker = cluster
    out = tmp_path / "killed"
    outcome = run_sweep(tiny_spec(robots=1), base_dir=REPO_DIR, out=out, scheduler=address,
                        _task="test_sweep:dying_task")
    assert marker.exists(), "no worker ended itself: the test did not test anything"
    assert (outcome.ran, outcome.failed) == (2, 0)
    assert len(list((out / "tasks").iterdir())) == 2
    assert not [p for p in out.rglob(".*")], "a temporary file was left behind"
    # Robot 0 of the first sweep, each row once.
    assert read_rows(out) == [r for r in read_rows(first_sweep[0]) if r["robot"] == "0"]


def test_cli_refuses_a_bad_spec_in_one_line(tmp_path, capsys):
    from drake_jointest import cli

    spec_file = tmp_path / "bad.yaml"
    spec_file.write_text("grid: {estimator.online_prefilter.cutof_hz: [50]}\n")
    assert cli.main(["sweep", "--spec", str(spec_file), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cutof_hz" in err
    assert not (tmp_path / "o").exists()
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("mine")
    spec_file.write_text("robots: 1\n")
    assert cli.main(["sweep", "--spec", str(spec_file), "--out", str(tmp_path / "full")]) == 2
    assert "holds no sweep" in capsys.readouterr().err
