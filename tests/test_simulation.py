"""The closed-loop simulation, its log, the scenario validation and `drake-jointest simulate`."""

import dataclasses as dc

import numpy as np
import pytest

from drake_jointest.cli import main
from drake_jointest.config import load_config
from drake_jointest.control.trajectory import CalibrationMoveConfig, SquarePathConfig
from drake_jointest.logs.format import load_log
from drake_jointest.plant import modes
from drake_jointest.plant.drives import load_drive_parameters
from drake_jointest.plant.rigid import MakeRigidRobot
from drake_jointest.station.scenario import (
    DEFAULT_SCENARIO,
    SCENARIOS,
    SCENARIOS_DIR,
    Scenario,
    default_scenario,
    load_scenario,
)
from drake_jointest.station.sim_cell import simulate
from drake_jointest.validation import ConfigError

# The default run with shorter rests: 0.2 s static, 0.3 s dwells, 0.6 s final hold (2.45 s).
SHORT = dc.replace(load_scenario("ideal"), trajectory=SquarePathConfig(
    static_time=0.2, corner_dwell=0.3, final_hold=0.6))


@pytest.fixture(scope="module")
def log():
    return simulate(SHORT)


@pytest.fixture(scope="module")
def rigid():
    return MakeRigidRobot("fanuc_m16ib20")


def tcp_positions(rigid, q):
    plant = rigid.plant
    context = plant.CreateDefaultContext()
    frame = plant.GetFrameByName("tcp")
    out = np.empty((len(q), 3))
    for k, q_k in enumerate(q):
        plant.SetPositions(context, q_k)
        out[k] = plant.CalcRelativeTransform(context, plant.world_frame(), frame).translation()
    return out


def test_log_layout_and_metadata(log):
    T = log.num_samples
    assert np.all(np.diff(log.t) > 0) and log.t[0] == 0.0
    np.testing.assert_allclose(np.diff(log.t), 1e-3, rtol=1e-9)
    assert T == round(SHORT.end_time / 1e-3) + 1
    widths = {"motor_position": 6, "motor_torque": 6, "ee_accel": 3, "q_load": 6,
              "v_load": 6, "a_load": 6, "q_motor": 6, "v_motor": 6, "tcp_pose": 7,
              "tcp_velocity": 6, "tcp_acceleration": 6, "q_desired": 6, "v_desired": 6,
              "a_desired": 6, "motor_acceleration_desired": 6}
    for name, width in widths.items():
        assert log.channel(name).shape == (T, width), name
    assert log.meta["model"] == "fanuc_m16ib20"
    assert log.meta["rates"]["ee_accel"] == 1000.0
    # The metadata holds the scenario itself: loading it back gives the same scenario.
    assert load_config(Scenario, data=log.meta["config"]) == SHORT


def test_sensors_and_truth_refer_to_the_same_instants(log):
    # Encoders truncate to counts: 0 <= q_m − reading < 2π/10⁶ at lag 0 (a one-sample lag
    # would be off by q̇_m h, up to ~0.15 rad here).
    d = log.channel("q_motor") - log.channel("motor_position")
    assert d.min() >= -1e-9 and d.max() < 2 * np.pi / 1e6 + 1e-9
    # The starting state is the static equilibrium at the first desired sample.
    np.testing.assert_allclose(log.channel("q_load")[0], log.channel("q_desired")[0], atol=1e-9)
    static = log.t < SHORT.trajectory.static_time
    assert np.max(np.abs(np.diff(log.channel("q_load")[static], axis=0))) < 1e-7
    N = load_drive_parameters("fanuc_m16ib20").arrays()["gear_ratio"]
    np.testing.assert_allclose(log.channel("motor_acceleration_desired"), N * log.channel("a_desired"))


def test_motor_side_tracks_while_the_load_vibrates(log, rigid):
    N = load_drive_parameters("fanuc_m16ib20").arrays()["gear_ratio"]
    p_desired = tcp_positions(rigid, log.channel("q_desired"))
    p_motor = tcp_positions(rigid, log.channel("motor_position") / N)   # what encoders see
    p_load = log.channel("tcp_pose")[:, :3]                            # the true TCP
    # The motor side follows the square within a few mm (its FK includes the deflection
    # offset K⁻¹G that the reference adds on purpose).
    assert np.max(np.linalg.norm(p_motor - p_desired, axis=1)) < 5e-3
    # The load side differs from what the motor side shows: sag at rest, vibration in motion.
    gap = p_load - p_motor
    assert np.max(np.linalg.norm(gap, axis=1)) > 1e-3
    # After the final stop, the gap oscillates at the arm's elastic modes: its dominant
    # frequency lies between the lowest locked-motor mode and the highest free-motor mode of
    # the three main axes (closed-loop modes lie between the two limits).
    t_stop = log.t[-1] - SHORT.trajectory.final_hold
    after = (log.t > t_stop) & (log.t < t_stop + 0.3)
    final = gap[log.t > log.t[-1] - 0.2].mean(axis=0)      # settled offset (sag)
    y = gap[after, 1] - final[1]
    assert np.max(np.abs(y)) > 1e-4        # > 0.1 mm of residual vibration along Y
    spectrum = np.abs(np.fft.rfft(y, 8192))                # zero-padded: interpolated peak
    peak = np.fft.rfftfreq(8192, 1e-3)[np.argmax(spectrum)]
    M_l = modes.link_inertia("fanuc_m16ib20", log.channel("q_desired")[-1])
    drives = load_drive_parameters("fanuc_m16ib20")
    locked, _ = modes.locked_motor_modes(M_l, drives)
    free = modes.free_motor_frequencies(M_l, drives)
    assert np.min(locked) - 1.0 <= peak <= np.sort(free)[2] + 1.0, (peak, locked, free)
    # ... and it decays (damped modes): the end of the hold moves far less than its start.
    m = int(0.1 / 1e-3)
    y_hold = gap[log.t > t_stop, 1]
    assert np.ptp(y_hold[-m:]) < 0.1 * np.ptp(y_hold[:m])


def test_same_seed_same_noise_other_seed_other_noise():
    short = dc.replace(SHORT, duration=0.02)
    a = simulate(short).channel("ee_accel")
    b = simulate(short).channel("ee_accel")
    c = simulate(dc.replace(short, seed=7)).channel("ee_accel")
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-3


# ----------------------------------------------------------------------------------------
# Refused scenarios and the command line.

GOOD_DRIVES = """
    gear_ratio: [150.0, 160.0, 120.0, 80.0, 80.0, 50.0]
    motor_inertia: [1.2e-3, 1.2e-3, 5.3e-4, 2.6e-4, 2.6e-4, 2.6e-4]
    motor_damping: [0, 0, 0, 0, 0, 0]
    motor_coulomb: [0, 0, 0, 0, 0, 0]
    joint_stiffness: [2.0e5, 3.5e5, 9.0e4, 2.5e4, 2.5e4, 1.0e4]
    joint_damping: [220.0, 450.0, 95.0, 6.0, 7.5, 1.5]
    load_damping: [0, 0, 0, 0, 0, 0]
    load_coulomb: [0, 0, 0, 0, 0, 0]
"""


def drives_with(field, value):
    lines = GOOD_DRIVES.splitlines()
    return "\n".join(f"    {field}: {value}" if line.strip().startswith(field + ":") else line
                     for line in lines)


BAD_SCENARIOS = [
    ("robot:\n  modle: fanuc_m16ib20\n", r"modle"),
    ("robot:\n  model: /nonexistent/robot.urdf\n", r"robot\.model.*/nonexistent/robot\.urdf"),
    ("robot:\n  time_step: 0.0\n", r"robot\.time_step.*0\.0"),
    ("controller:\n  rate_hz: -1000.0\n", r"controller\.rate_hz.*-1000\.0"),
    ("sensors:\n  encoder:\n    rate_hz: 0.0\n", r"sensors\.encoder\.rate_hz.*0\.0"),
    ("robot:\n  drives:" + drives_with("joint_stiffness", "[2.0e5, 0.0, 9.0e4, 2.5e4, 2.5e4, 1.0e4]"),
     r"robot\.drives\.joint_stiffness\[1\].*0\.0"),
    ("robot:\n  drives:" + drives_with("gear_ratio", "[150.0, 160.0, -120.0, 80.0, 80.0, 50.0]"),
     r"robot\.drives\.gear_ratio\[2\].*-120\.0"),
    ("robot:\n  drives:" + drives_with("motor_inertia", "[1.2e-3, 1.2e-3, 5.3e-4, 0.0, 2.6e-4, 2.6e-4]"),
     r"robot\.drives\.motor_inertia\[3\].*0\.0"),
    ("duration: 0.0\n", r"duration.*0\.0"),
    ("trajectory:\n  max_speed: 0.0\n", r"trajectory\.max_speed.*0\.0"),
]


@pytest.mark.parametrize("yaml, message", BAD_SCENARIOS)
def test_bad_scenario_is_refused_naming_field_and_value(tmp_path, capsys, yaml, message):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml)
    with pytest.raises(ConfigError, match=message):
        load_config(Scenario, filename=path)
    out = tmp_path / "log.npz"
    assert main(["simulate", "--scenario", str(path), "--out", str(out), "--quiet"]) == 2
    assert not out.exists() and list(tmp_path.iterdir()) == [path]
    assert "simulate:" in capsys.readouterr().err


def test_path_outside_joint_limits_is_refused_before_simulating(tmp_path, capsys):
    path = tmp_path / "limits.yaml"
    path.write_text("trajectory:\n  seed_q: [0.0, 0.0, 0.0, 0.0, -1.57, 11.0]\n")
    out = tmp_path / "log.npz"
    assert main(["simulate", "--scenario", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "trajectory.center" in err and "joint_6 reaches 12." in err
    assert not out.exists()


def test_simulate_refuses_to_overwrite_and_force_overwrites(tmp_path, capsys):
    out = tmp_path / "log.npz"
    out.write_bytes(b"precious")
    args = ["simulate", "--out", str(out), "--duration", "0.02", "--quiet"]
    assert main(args) == 2
    assert out.read_bytes() == b"precious"
    assert "exists" in capsys.readouterr().err
    assert main(args + ["--force", "--seed", "3"]) == 0
    log = load_log(out)
    assert log.num_samples == 21 and "ee_accel" in log
    assert load_config(Scenario, data=log.meta["config"]).seed == 3


def test_simulate_appends_the_calibration_move_on_request(tmp_path):
    """--calibration-move: the log's config records the default move, and the log runs the
    path and the move (here cut by --duration just after the move starts: the tool turns)."""
    out = tmp_path / "move.npz"
    path_end = load_scenario("realistic").end_time
    assert main(["simulate", "--calibration-move", "--out", str(out), "--duration",
                 f"{path_end + 0.3:.3f}", "--quiet"]) == 0
    log = load_log(out)
    scenario = load_config(Scenario, data=log.meta["config"])
    assert scenario.trajectory.calibration_move == CalibrationMoveConfig.default()
    assert scenario.trajectory.duration == pytest.approx(path_end + 8.0)
    moving = log.t > path_end
    q_d = log.channel("q_desired")
    assert np.abs(q_d[moving, 5] - q_d[~moving, 5][-1]).max() > 0.05   # J6 turns
    assert np.abs(q_d[~moving][-1] - q_d[0]).max() < 1e-9          # after the closed path


def test_shipped_scenarios_load_by_name_and_the_default_is_realistic():
    for name in SCENARIOS:
        assert load_config(Scenario, filename=SCENARIOS_DIR / f"{name}.yaml") == \
            load_scenario(name)
        assert load_scenario(name).end_time == pytest.approx(5.512)
    assert DEFAULT_SCENARIO == "realistic" and default_scenario() == load_scenario("realistic")
    with pytest.raises(ConfigError, match="neither a shipped scenario"):
        load_scenario("realstic")


def test_collect_log_keeps_the_first_samples_of_the_cell():
    """AddSimulatedCell in a caller's builder + collect_log(num_samples) gives the first rows
    of the full log, and the full log equals simulate()'s."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from drake_jointest.station.sim_cell import (
        AddSimulatedCell,
        SetInitialState,
        collect_log,
    )

    short = dc.replace(SHORT, duration=0.03)
    builder = DiagramBuilder()
    handles = AddSimulatedCell(builder, scenario=short)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    SetInitialState(diagram, context, handles)
    simulator.Initialize()
    simulator.AdvanceTo(0.03)
    full, first = collect_log(handles, context), collect_log(handles, context, num_samples=12)
    reference = simulate(short)
    assert first.num_samples == 12 and full.num_samples == reference.num_samples == 31
    for name, values in reference.channels.items():
        np.testing.assert_array_equal(full.channel(name), values, err_msg=name)
        np.testing.assert_array_equal(first.channel(name), values[:12], err_msg=name)


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("cutoff_hz, rate_hz", [(60.0, 1000.0), (330.0, 819.2), (1.0, 1000.0),
                                                (45.0, 100.0)])
def test_butterworth_design_is_scipys_bit_for_bit(order, cutoff_hz, rate_hz):
    """The numpy design the sensors use (no scipy.signal import in a simulation) against
    scipy.signal.butter / tf2ss / group_delay themselves."""
    signal = pytest.importorskip("scipy.signal")
    from drake_jointest.sensors.butterworth import butter_lowpass_ba
    from drake_jointest.sensors.device import butterworth_state_space
    from drake_jointest.sensors.errors import filter_dc_delay

    b, a = signal.butter(order, cutoff_hz, btype="low", fs=rate_hz)
    ours = butter_lowpass_ba(order, cutoff_hz, rate_hz)
    np.testing.assert_array_equal(ours[0], b)
    np.testing.assert_array_equal(ours[1], a)
    A, B, C, D = signal.tf2ss(b, a)
    A2, B2, C2, D2 = butterworth_state_space(order, cutoff_hz, rate_hz)
    np.testing.assert_array_equal(A2, A)
    np.testing.assert_array_equal(B2, B.ravel())
    np.testing.assert_array_equal(C2, C.ravel())
    assert D2 == D.item()
    # The delay is the analytic one at 0 Hz; scipy evaluates the group delay near it.
    _, gd = signal.group_delay((b, a), w=[1e-9 * rate_hz], fs=rate_hz)
    assert filter_dc_delay(bandwidth_hz=cutoff_hz, order=order, rate_hz=rate_hz) == \
        pytest.approx(float(gd[0]) / rate_hz, rel=1e-9)


def test_a_simulation_does_not_import_scipy_signal():
    """scipy.signal costs about 1 s of a fresh process (it imports scipy.stats and more);
    building the realistic cell and its log's truth record must not need it."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from drake_jointest.station.scenario import default_scenario\n"
            "from drake_jointest.station.sim_cell import MakeSimulationDiagram\n"
            "scenario = default_scenario()\n"
            "MakeSimulationDiagram(scenario)  # the sensors' filters are designed here\n"
            "scenario.truth_record()  # the log's filter delays\n"
            "print(sorted(m for m in sys.modules if m.startswith('scipy.signal')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
