"""Issue 18, case by case: each bad input of the issue is refused in one line that names the
file, the field or line and the value; the CLI's one path for expected, unexpected, disk and
interrupt errors; the resource budget; SIGINT inside Drake's C++ calls."""

import contextlib
import dataclasses as dc
import errno
import io
import os
import signal
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed

from drake_jointest import cli
from drake_jointest.config import load_config
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.fileio import InterruptLatch, atomic_output, staged_output_dir
from drake_jointest.station import budget
from drake_jointest.station.scenario import (
    SCENARIOS,
    SCENARIOS_DIR,
    Scenario,
    load_scenario,
)
from drake_jointest.validation import ConfigError, DataError


def run_cli(argv, cwd: Path | None = None) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.ExitStack() as stack:
        if cwd is not None:
            stack.enter_context(contextlib.chdir(cwd))
        stack.enter_context(contextlib.redirect_stderr(err))
        stack.enter_context(contextlib.redirect_stdout(io.StringIO()))
        try:
            status = cli.main(argv)
        except SystemExit as e:
            status = e.code
    return status, err.getvalue()


def one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    return lines[0]


# ---------------------------------------------------------------------------------------------
# YAML


def refusal(text: str, schema=Scenario) -> str:
    with pytest.raises(ConfigError) as e:
        load_config(schema, data=text)
    assert "\n" not in str(e.value)
    return str(e.value)


def test_yaml_syntax_error_names_the_line():
    # The unclosed bracket is noticed at the end; the message also names where it opened.
    assert "starts on line 3" in refusal("seed: 1\nrobot:\n  time_step: [0.001\n")
    assert "line 2, column 8" in refusal("seed: 1\nrobot: : 2\n")


def test_duplicate_key_names_both_lines():
    message = refusal("seed: 1\nduration: 2.0\nseed: 2\n")
    assert "'seed'" in message and "line 1" in message and "line 3" in message
    # Nested, too; and one value twice in two different mappings is fine.
    assert "line 2" in refusal("robot:\n  time_step: 0.001\n  time_step: 0.002\n")
    load_config(Scenario, data="robot: {time_step: 0.001}\ncontroller: {rate_hz: 1000.0}\n")


def test_python_tags_are_refused_and_never_run(tmp_path):
    marker = tmp_path / "ran"
    message = refusal(f'!!python/object/apply:os.system ["touch {marker}"]\n')
    assert "!!python/object/apply:os.system" in message and "line 1" in message
    assert not marker.exists()
    assert "tag" in refusal("seed: !!python/name:os.getcwd ''\n")


def test_empty_file_and_folder_are_refused_plainly(tmp_path):
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing here\n")
    with pytest.raises(ConfigError, match="empty"):
        load_config(Scenario, filename=empty)
    assert load_config(Scenario, data="{}\n") == Scenario()  # what "all defaults" is
    with pytest.raises(ConfigError, match="is a folder"):
        load_config(Scenario, filename=tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_config(Scenario, filename=tmp_path / "nope.yaml")


@pytest.mark.parametrize("text, schema, field, value", [
    ("robot:\n  time_step: abc\n", Scenario, "robot.time_step", "'abc'"),
    ("xyz: 3\n", Scenario, "xyz", "unknown"),
    ("kkf:\n  Q: [1, 2]\n", EstimatorConfig, "kkf.Q[0]", "1"),
    ("robot: 3\n", Scenario, "robot", "3"),
    ("seed: 1.5\n", Scenario, "seed", "1.5"),
    ("model: [a, b]\n", EstimatorConfig, "model", "['a', 'b']"),
    ("sensors:\n  ee_accel:\n    xyz: 0.1\n", Scenario, "sensors.ee_accel.xyz", "0.1"),
])
def test_wrong_types_name_the_dotted_field_and_the_value(text, schema, field, value):
    message = refusal(text, schema)
    assert field in message and value in message, message


@pytest.mark.parametrize("name", SCENARIOS)
def test_shipped_scenarios_load_as_drake_reads_them(name):
    """The pre-check changes nothing for a valid file: the result equals Drake's own
    yaml_load_typed of the same file."""
    path = SCENARIOS_DIR / f"{name}.yaml"
    assert load_config(Scenario, filename=path) == yaml_load_typed(schema=Scenario,
                                                                   filename=str(path))


def test_cli_names_the_file_for_a_bad_scenario(tmp_path):
    (tmp_path / "s.yaml").write_text("trajectory:\n  side: abc\n")
    status, err = run_cli(["simulate", "--scenario", "s.yaml", "--out", "o.npz"], tmp_path)
    assert status == 2
    assert one_line(err).startswith("drake-jointest simulate: s.yaml: trajectory.side")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.yaml"]


# ---------------------------------------------------------------------------------------------
# The CLI's one path


@pytest.fixture
def fake_command(monkeypatch):
    """A command ``fake`` whose run raises what the test puts in ``raised[0]``."""
    raised = [None]
    module = types.ModuleType("fake_command_for_tests")
    module.add_arguments = lambda parser: parser.add_argument("--x", type=int, default=0)

    def run(args):
        if raised[0] is not None:
            raise raised[0]
        return 0

    module.run = run
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(cli.COMMANDS, "fake", (module.__name__, "a test command"))
    monkeypatch.delenv(cli.TRACEBACK_ENV, raising=False)
    return raised


def test_unexpected_error_is_one_line_with_the_traceback_hint(fake_command, monkeypatch):
    fake_command[0] = ZeroDivisionError("float division by zero")
    status, err = run_cli(["fake"])
    assert status == 1
    line = one_line(err)
    assert "ZeroDivisionError" in line and "--traceback" in line and cli.TRACEBACK_ENV in line
    for argv, env in ((["fake", "--traceback"], None), (["--traceback", "fake"], None),
                      (["fake"], "1")):
        if env:
            monkeypatch.setenv(cli.TRACEBACK_ENV, env)
        status, err = run_cli(argv)
        assert status == 1 and "Traceback (most recent call last)" in err


def test_full_disk_is_one_line_exit_2(fake_command):
    fake_command[0] = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "out/log.npz")
    status, err = run_cli(["fake"])
    assert status == 2
    line = one_line(err)
    assert "out/log.npz" in line and "disk is full" in line


def test_interrupt_is_one_line_exit_130(fake_command):
    fake_command[0] = KeyboardInterrupt()
    status, err = run_cli(["fake"])
    assert status == 130 and "interrupted" in one_line(err)


def test_multi_line_refusal_is_joined_and_bad_options_are_one_line(fake_command):
    fake_command[0] = DataError("first\nsecond")
    status, err = run_cli(["fake"])
    assert status == 2 and one_line(err).endswith("first second")
    status, err = run_cli(["fake", "--x", "abc"])
    assert status == 2 and "--x" in one_line(err)
    status, err = run_cli(["fake", "--nope"])
    assert status == 2 and "--nope" in one_line(err)


def test_imu_demo_refuses_a_negative_seed_before_any_output(tmp_path):
    status, err = run_cli(["imu-demo", "--out", "out", "--seed", "-1"], tmp_path)
    assert status == 2 and "--seed" in one_line(err) and "-1" in err
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# Resources


def test_log_width_is_the_simulated_logs_width(square_path_log):
    """The budget's per-sample width against the channels of a real simulated log."""
    width = sum(1 if y.ndim == 1 else y.shape[1] for y in square_path_log.channels.values())
    assert budget.log_width(load_scenario("ideal")) == width


def test_budget_counts_samples_like_the_simulation(square_path_log):
    scenario = load_scenario("ideal")
    b = budget.run_budget(scenario)
    assert b.log_samples == square_path_log.num_samples
    longer = budget.run_budget(dc.replace(scenario, duration=2 * scenario.end_time))
    # Twice the duration: the log part of the memory and the step part of the time double.
    extra = longer.bytes - b.bytes
    assert extra == pytest.approx((longer.log_samples - b.log_samples) * 8
                                  * budget.log_width(scenario) * budget.LOG_COPIES)


@pytest.mark.parametrize("argv", [
    ["--duration", "1e9"],
    ["--scenario", "hold.yaml"],
    ["--scenario", "slow.yaml"],
    ["--scenario", "step.yaml"],
])
def test_runs_that_cannot_fit_are_refused_in_one_line(tmp_path, argv, monkeypatch):
    """The issue's four: final_hold 1e9, max_speed 1e-9, time_step 1e-9, --duration 1e9."""
    monkeypatch.delenv(budget.MEMORY_ENV, raising=False)
    monkeypatch.delenv(budget.HOURS_ENV, raising=False)
    (tmp_path / "hold.yaml").write_text("trajectory:\n  final_hold: 1.0e9\n")
    (tmp_path / "slow.yaml").write_text("trajectory:\n  max_speed: 1.0e-9\n")
    (tmp_path / "step.yaml").write_text("robot:\n  time_step: 1.0e-9\n")
    before = sorted(p.name for p in tmp_path.iterdir())
    status, err = run_cli(["simulate", *argv, "--out", "o.npz"], tmp_path)
    assert status == 2
    line = one_line(err)
    assert "limit" in line and ("GB" in line or " h" in line), line
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_estimate_refuses_a_log_too_large_for_the_limit(tmp_path, square_path_log):
    from drake_jointest.logs.format import save_log

    save_log(tmp_path / "log.npz", square_path_log)
    need = budget.estimation_budget(square_path_log.num_samples)
    status, err = run_cli(["estimate", "--log", "log.npz", "--out", "est.npz", "--methods",
                           "Motor", "--max-memory-gb", f"{0.99 * need.bytes / 1e9:.6f}"],
                          tmp_path)
    assert status == 2 and "--max-memory-gb" in one_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.npz"]


def test_the_limits_can_be_raised(monkeypatch):
    scenario = dc.replace(load_scenario("ideal"), duration=1e5)
    need = budget.run_budget(scenario)
    low = budget.ResourceLimits(max_memory_gb=need.bytes / 2e9, max_hours=1e6)
    with pytest.raises(ConfigError, match="--max-memory-gb"):
        budget.check_budget(need, low)
    high = budget.ResourceLimits(max_memory_gb=need.bytes / 0.5e9, max_hours=1e6)
    assert budget.check_budget(need, high) is need
    monkeypatch.setenv(budget.MEMORY_ENV, str(need.bytes / 0.5e9))
    monkeypatch.setenv(budget.HOURS_ENV, "1e6")
    assert budget.check_budget(need, budget.resource_limits()) is need
    monkeypatch.setenv(budget.MEMORY_ENV, "lots")
    with pytest.raises(ConfigError, match=budget.MEMORY_ENV):
        budget.resource_limits()


# ---------------------------------------------------------------------------------------------
# Estimates and estimator settings


def test_nan_estimates_are_refused_naming_method_and_sample():
    from drake_jointest.experiments.metrics import (
        JointEstimate,
        MethodEstimates,
        evaluate_methods,
    )
    from drake_jointest.plant.rigid import MakeRigidRobot

    t = np.arange(10) * 1e-3
    q = np.zeros((10, 6))
    estimates = MethodEstimates(t=t)
    estimates.add("Motor", q=q, v=q)
    bad = q.copy()
    bad[3, 2] = np.nan
    estimates.add("KKF-Online", q=q, v=bad)
    with pytest.raises(DataError, match=r"'KKF-Online': v\[3, 2\] = nan"):
        evaluate_methods(estimates, JointEstimate(q=q, v=q),
                         rigid_robot=MakeRigidRobot("fanuc_m16ib20"))


def test_a_motor_channel_of_the_wrong_width_names_the_channel(square_path_log):
    from drake_jointest.experiments.methods import estimate_methods

    channels = dict(square_path_log.channels)
    channels["motor_position"] = channels["motor_position"][:, :5]
    log = dc.replace(square_path_log, channels=channels)
    with pytest.raises(DataError, match="motor_position has 5 columns.* has 6 joints"):
        estimate_methods(log, methods=["Motor"])


def test_a_static_start_as_long_as_the_log_is_refused(square_path_log):
    from drake_jointest.experiments.methods import estimate_methods

    config = EstimatorConfig()
    config = dc.replace(config, kkf=dc.replace(config.kkf, static_duration_s=1e9))
    with pytest.raises(ConfigError, match=r"kkf.static_duration_s = 1000000000.0"):
        estimate_methods(square_path_log, config, methods=["KKF-Online"])


# ---------------------------------------------------------------------------------------------
# Outputs: one rule for missing folders


def test_missing_folders_are_made_for_a_file_and_removed_when_it_fails(tmp_path):
    target = tmp_path / "a" / "b" / "out.txt"
    with pytest.raises(RuntimeError):
        with atomic_output(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with atomic_output(target) as tmp:
        tmp.write_text("whole")
    assert target.read_text() == "whole"


def test_staged_folder_removes_the_folders_it_made_when_interrupted(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with staged_output_dir(tmp_path / "a" / "b" / "run") as stage:
            (stage / "report.md").write_text("x")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("")
    with pytest.raises(NotADirectoryError, match="is a file"):
        with staged_output_dir(tmp_path / "file" / "run"):
            pass


# ---------------------------------------------------------------------------------------------
# SIGINT


def test_interrupt_latch_defers_sigint_to_its_check_points():
    previous = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with InterruptLatch() as latch:
            signal.raise_signal(signal.SIGINT)  # would raise here without the latch
            reached = True
            with pytest.raises(KeyboardInterrupt):
                latch.check()
            # A second Ctrl-C is not deferred.
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(signal.SIGINT)
    assert reached
    assert signal.getsignal(signal.SIGINT) is previous
    with InterruptLatch() as latch:  # no signal: nothing raised
        latch.check()


def test_animation_honours_a_sigint_that_arrives_during_drake_calls(monkeypatch):
    """A SIGINT delivered while the scene is built is raised at the next check point (before
    any frame is recorded), and the handler is Python's again afterwards."""
    from drake_jointest.experiments import animation

    built = []
    original = animation.MakeAnimationScene

    def scene_then_sigint(**kwargs):
        scene = original(**kwargs)
        signal.raise_signal(signal.SIGINT)
        built.append(scene)
        return scene

    monkeypatch.setattr(animation, "MakeAnimationScene", scene_then_sigint)
    t = np.linspace(0.0, 0.2, 21)
    q = np.zeros((t.size, 6))
    with pytest.raises(KeyboardInterrupt):
        animation.render_animation_html(t=t, q_true=q, ghosts={"kkf": q})
    assert built
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_refusals_name_the_flag_the_axis_and_the_way_to_a_calibrated_method(square_path_log):
    """What the user can act on: the command-line flag (not only the Python keyword), an
    axis where an entry is per axis, and the commands that give a calibrated method."""
    from drake_jointest.estimators.idk import IdkConfig
    from drake_jointest.experiments.methods import estimate_methods
    from drake_jointest.logs.format import validate_log

    channels = dict(square_path_log.channels)
    channels["ee_accel"] = channels["ee_accel"].copy()
    channels["ee_accel"][7, 1] = np.nan
    with pytest.raises(DataError, match=r"sample 7 .*--allow-nonfinite, or "
                                        r"allow_nonfinite=True, accepts them"):
        validate_log(dc.replace(square_path_log, channels=channels))
    with pytest.raises(ConfigError, match=r"idk.accel_bias must have 3 entries \(one per axis\)"):
        IdkConfig(accel_bias=[0.1]).validate("idk")
    with pytest.raises(ConfigError, match=r"calibrate --log LOG --out DIR.*--config "
                                          r"DIR/estimator.yaml --methods KKF-Offline"):
        estimate_methods(square_path_log, methods=["KKF-Offline-Cal"])


def test_a_forced_staged_folder_drops_the_stale_files_of_an_earlier_run(tmp_path):
    out = tmp_path / "rep"
    with staged_output_dir(out) as stage:
        for name in ("report.json", "deflections.png", "tcp_path_yz.png"):
            (stage / name).write_text("old")
    (out / "notes.txt").write_text("mine")
    with staged_output_dir(out, force=True, stale=("report.*", "*.png")) as stage:
        for name in ("report.json", "fig4_tcp_path_yz.png"):
            (stage / name).write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["fig4_tcp_path_yz.png", "notes.txt",
                                                     "report.json"]
    assert (out / "report.json").read_text() == "new"
    # Without force a non-empty folder is refused, and an interrupted run removes nothing.
    with pytest.raises(OSError, match="not empty"):
        with staged_output_dir(out, stale=("*.png",)):
            pass
    with pytest.raises(KeyboardInterrupt):
        with staged_output_dir(out, force=True, stale=("*.png",)):
            raise KeyboardInterrupt
    assert (out / "fig4_tcp_path_yz.png").exists()


def test_a_missing_file_is_named_by_what_it_should_be(tmp_path):
    from drake_jointest.experiments.sweep_spec import base_configs, load_spec
    from drake_jointest.logs.csv_import import load_column_map

    with pytest.raises(FileNotFoundError, match=r"^scenario file .*nope.yaml does not exist"):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(FileNotFoundError, match=r"^column map file .*map.yaml does not exist"):
        load_column_map(tmp_path / "map.yaml")
    with pytest.raises(FileNotFoundError, match=r"^estimator config file "):
        load_config(EstimatorConfig, filename=tmp_path / "est.yaml")
    (tmp_path / "spec.yaml").write_text("scenario: nosuch.yaml\nrobots: 2\n")
    spec, base = load_spec(tmp_path / "spec.yaml")
    with pytest.raises(ConfigError, match=r"the sweep spec's scenario: scenario file "
                                          r".*nosuch.yaml does not exist"):
        base_configs(spec, base_dir=base)
    # The class attribute that names the kind is no field a YAML file may set.
    with pytest.raises(ConfigError, match=r"CONFIG_KIND: unknown field of Scenario"):
        load_config(Scenario, data="CONFIG_KIND: x\n")


def test_methods_and_a_csv_given_as_a_log_are_refused_plainly(tmp_path):
    from drake_jointest.experiments.methods import parse_methods
    from drake_jointest.logs.format import load_log

    assert parse_methods("Motor,,KKF-Offline") == ["Motor", "KKF-Offline"]
    with pytest.raises(ConfigError, match=r"^no methods given; choose from"):
        parse_methods(" , ")
    with pytest.raises(ConfigError, match=r"^unknown methods \['KKF'\]"):
        parse_methods("Motor,KKF")
    (tmp_path / "trace.csv").write_text("t;q\n0;1\n")
    with pytest.raises(DataError, match=r"trace.csv: not an .npz log; .*drake-jointest import"):
        load_log(tmp_path / "trace.csv")


def test_systems_name_a_wrong_length_and_a_cell_names_its_clashing_systems():
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from drake_jointest.control.feedback import ActiveDamping, ActiveDampingConfig
    from drake_jointest.estimators.prefilter import DiscreteLowPassFilter
    from drake_jointest.station.sim_cell import AddSimulatedCell

    with pytest.raises(ConfigError, match=r"kd must have 1 or 6 entries \(one per joint\), "
                                          r"got 5"):
        ActiveDamping(config=ActiveDampingConfig(), gear_ratio=np.ones(6), kd=np.ones(5),
                      time_step=1e-3)
    with pytest.raises(ConfigError, match=r"initial_value must have 1 or 3 entries"):
        DiscreteLowPassFilter(width=3, cutoff_hz=100, sample_rate_hz=1000,
                              initial_value=np.zeros(2))
    DiscreteLowPassFilter(width=3, cutoff_hz=100, sample_rate_hz=1000, initial_value=1.0)
    assert load_scenario("realistic_imu").sensors.link_imus.imus  # shipped, by name
    builder = DiagramBuilder()
    builder.AddNamedSystem("controller", ConstantVectorSource(np.zeros(1)))
    with pytest.raises(ConfigError, match=r"already has systems named \['controller'\]"):
        AddSimulatedCell(builder, scenario=load_scenario("ideal"))


def test_kkf_rows_of_the_wrong_joint_count_are_refused_with_the_config_prefix():
    config = EstimatorConfig()
    config = dc.replace(config, kkf=dc.replace(config.kkf, initial="config", R=[1e-8] * 5,
                                               Q=[[1e-8, 0.0, 1e-6]] * 5,
                                               P1=[[1e-8, 0.0, 1e-6]] * 5))
    with pytest.raises(ConfigError, match=r"^estimator.kkf.R must have 6 entries"):
        config.validate("estimator")


def test_kkf_values_that_a_static_start_ignores_are_said(square_path_log):
    from drake_jointest.station.estimation_diagram import configure_for_log

    config = EstimatorConfig()
    config = dc.replace(config, kkf=dc.replace(config.kkf, Q=[[1e-8, 0.0, 1e-6]] * 6))
    _, notes = configure_for_log(config, square_path_log)
    assert any(n.startswith("kkf.Q is not used: kkf.initial is 'static'") for n in notes)
    assert not any("kkf." in n for n in configure_for_log(EstimatorConfig(),
                                                          square_path_log)[1])
