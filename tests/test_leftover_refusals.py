"""Leftovers of issues 18 and 19: SIGTERM and what an interrupted command keeps, the hint for
a model named below the top level, the ILC budget per trial, the rated torques of a
randomized robot from its own model, and the accelerometer's real rate in a simulated log."""

import dataclasses as dc
import math
import signal
import sys
import types

import numpy as np
import pytest

from drake_jointest import cli
from drake_jointest.config import load_config
from drake_jointest.fileio import (
    InterruptLatch,
    Terminated,
    atomic_output,
    raise_terminated,
)
from drake_jointest.validation import ConfigError

# ---------------------------------------------------------------------------------------------
# SIGTERM, and what a stopped command says it keeps


def fake_command(monkeypatch, run, **attributes):
    """Registers the command ``fake`` (a module in sys.modules) whose run is ``run``."""
    module = types.ModuleType("fake_jointest_command")
    module.add_arguments = lambda parser: parser.add_argument("--out", default="x")
    module.run = run
    for name, value in attributes.items():
        setattr(module, name, value)
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(cli.COMMANDS, "fake", (module.__name__, "a test command"))


def sigterm_during_write(target):
    def run(args):
        # Only ever raise SIGTERM under the CLI's handler: the default action would end pytest.
        assert signal.getsignal(signal.SIGTERM) is raise_terminated
        with atomic_output(target) as tmp:
            tmp.write_text("half")
            signal.raise_signal(signal.SIGTERM)
        return 0
    return run


@pytest.mark.skipif(signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL,
                    reason="SIGTERM already has a handler in this process")
def test_sigterm_exits_143_in_one_line_and_keeps_nothing(tmp_path, monkeypatch, capsys):
    target = tmp_path / "out.txt"
    fake_command(monkeypatch, sigterm_during_write(target))
    assert cli.main(["fake", "--out", str(target)]) == 143
    err = capsys.readouterr().err.splitlines()
    assert err == ["drake-jointest fake: terminated (SIGTERM); no partial output was kept"]
    assert list(tmp_path.iterdir()) == []
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # restored


def test_an_interrupted_command_says_what_it_keeps(tmp_path, monkeypatch, capsys):
    def run(args):
        raise KeyboardInterrupt

    fake_command(monkeypatch, run, ON_INTERRUPT="the records under {out}/tasks were kept")
    assert cli.main(["fake", "--out", str(tmp_path)]) == 130
    assert capsys.readouterr().err.splitlines() == [
        f"drake-jointest fake: interrupted; the records under {tmp_path}/tasks were kept"]
    # The sweep says so, with its folder.
    from drake_jointest.commands import sweep

    args = types.SimpleNamespace(out="runs/s1", _on_interrupt=sweep.ON_INTERRUPT)
    assert "runs/s1/tasks were kept" in cli.kept_output(args)
    assert cli.kept_output(None) == cli.NOTHING_KEPT


@pytest.mark.skipif(signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL,
                    reason="SIGTERM already has a handler in this process")
def test_latch_defers_sigterm_like_sigint():
    from drake_jointest.fileio import terminate_as_interrupt

    with terminate_as_interrupt():
        with pytest.raises(Terminated):
            with InterruptLatch() as latch:
                signal.raise_signal(signal.SIGTERM)  # would raise here without the latch
                reached = True
        assert reached
        assert signal.getsignal(signal.SIGTERM) is raise_terminated
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    del latch


# ---------------------------------------------------------------------------------------------
# A model named in a stage's section


def test_model_named_in_a_section_points_to_the_top_level_field(tmp_path):
    from drake_jointest.estimators.load_side import EstimatorConfig

    path = tmp_path / "estimator.yaml"
    path.write_text("rough:\n  model: planar_2link\n")
    with pytest.raises(ConfigError, match=r"rough\.model: unknown field of "
                                          r"RoughEstimatorConfig .*; the model is named once, "
                                          r"in the top-level 'model' field \(model: "
                                          r"planar_2link\)$"):
        load_config(EstimatorConfig, filename=path)
    # A schema without a top-level field of that name gets no such hint.
    from drake_jointest.station.scenario import Scenario

    with pytest.raises(ConfigError) as e:
        load_config(Scenario, data="controller:\n  model: planar_2link\n")
    assert "top-level" not in str(e.value)


# ---------------------------------------------------------------------------------------------
# The ILC budget


def test_ilc_budget_counts_every_trial():
    from drake_jointest.station.budget import (
        ESTIMATION_SECONDS_PER_SAMPLE,
        ilc_budget,
        run_budget,
    )
    from drake_jointest.station.scenario import load_scenario

    scenario = load_scenario("realistic")
    one = run_budget(scenario, simulations=1)
    budget = ilc_budget(scenario, trials=10, learners=["motor", "estimate", "oracle"])
    # Trial 0 once, shared, then 9 more per learner; 10 estimates for the estimate learner.
    assert budget.simulations == 1 + 3 * 9
    simulation_s = one.seconds  # one simulation's CPU time, without estimation
    assert budget.seconds == pytest.approx(
        28 * simulation_s + 10 * one.log_samples * ESTIMATION_SECONDS_PER_SAMPLE, rel=1e-12)
    assert "28 simulations of" in budget.counts()
    # One trial and no estimate learner: one simulation.
    assert ilc_budget(scenario, trials=1, learners=["motor"]).seconds == pytest.approx(
        simulation_s, rel=1e-12)


def test_ilc_command_refuses_what_its_trials_cannot_fit(tmp_path, capsys):
    out = tmp_path / "ilc"
    # 1e5 trials of a 5.5 s run: far above the limit, refused before any simulation.
    assert cli.main(["ilc", "--trials", "100000", "--out", str(out), "--max-hours", "12"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3e+05 simulations of" in err[0] and "limit of 12 h" in err[0]
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# Rated torques of a randomized robot


def test_randomized_planar_robot_takes_its_models_rated_torques():
    from drake_jointest.plant.drives import load_drive_parameters
    from drake_jointest.station.scenario import load_scenario, randomized

    realistic = load_scenario("realistic")
    planar = dc.replace(realistic, robot=dc.replace(realistic.robot, model="planar_2link",
                                                    drives=None))
    rated = np.asarray(load_drive_parameters("planar_2link").rated_torque)
    assert rated.shape == (2,)
    fractions = realistic.distribution.sensors.torque_noise_fraction_range
    for seed in range(5):
        torque = randomized(planar, robot_seed=seed).sensors.errors.torque
        noise = np.asarray(torque.noise_std_nm) / rated
        assert np.all((fractions[0] <= noise) & (noise <= fractions[1])), noise
        np.testing.assert_allclose(np.asarray(torque.quantum_nm) / rated,
                                   realistic.distribution.sensors.torque_quantum_fraction)
    # A model whose drives give none, with none in the distribution: named.
    single = dc.replace(realistic, robot=dc.replace(realistic.robot, model="single_joint",
                                                    drives=None))
    with pytest.raises(ConfigError, match=r"rated_torque_nm is \[\] and the drives of model "
                                          r"'single_joint' give no rated_torque"):
        randomized(single, robot_seed=0)


# ---------------------------------------------------------------------------------------------
# The accelerometer's rate in a simulated log


def test_simulated_log_records_the_accelerometers_own_rate():
    from drake_jointest.sensors.errors import ADIS16400_SAMPLE_RATE_HZ
    from drake_jointest.station.scenario import load_scenario
    from drake_jointest.station.sim_cell import MakeSimulationDiagram

    scenario = load_scenario("realistic")
    assert scenario.sensors.ee_accel.rate_hz == 1000.0  # the bus reads it at 1 kHz
    _, handles = MakeSimulationDiagram(scenario)
    assert handles.rates["ee_accel"] == ADIS16400_SAMPLE_RATE_HZ == 819.2
    assert handles.rates["motor_position"] == 1000.0
    assert not math.isclose(handles.rates["ee_accel"], scenario.sensors.ee_accel.rate_hz)


def test_a_study_script_refuses_in_one_line(tmp_path, capsys):
    """scripts/*.py run under cli.run_script: refused input is one line and status 2, before
    the study runs (an existing output), and a script's own status passes through."""
    from drake_jointest.cli import run_script
    from drake_jointest.fileio import check_output_file
    from drake_jointest.validation import DataError

    existing = tmp_path / "study.json"
    existing.write_text("{}")
    ran = []

    def study():
        check_output_file(existing, force=False)
        ran.append(True)

    assert run_script("study.py", study) == 2
    assert not ran and existing.read_text() == "{}"
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("study.py: ") and "--force" in err

    def bad_log():
        raise DataError("log.npz: channel 'ee_accel' is missing")

    assert run_script("study.py", bad_log) == 2
    assert "channel 'ee_accel'" in capsys.readouterr().err
    assert run_script("study.py", lambda: 3) == 3
    assert run_script("study.py", lambda: None) == 0
    with pytest.raises(ZeroDivisionError):   # a bug is a traceback: scripts are dev tools
        run_script("study.py", lambda: 1 / 0)
