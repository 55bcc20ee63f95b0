"""The command line: the demo's outputs and contracts, refusals, and interrupts that leave
nothing half-written (issues 2, 6, 7, 10)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drake_jointest.cli import main
from drake_jointest.fileio import staged_output_dir

REPORT_METHODS = ("Motor", "InvKine", "KKF-Online", "KKF-Offline", "InvKine-Unc",
                  "KKF-Online-Unc", "KKF-Offline-Unc")


def test_demo_writes_the_report_figures_and_animation(tmp_path):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--quiet"]) == 0
    names = {p.name for p in out.iterdir()}
    for name in ("report.json", "report.md", "log.npz", "estimates.npz", "animation.html",
                 "fig4_tcp_path_yz.png", "fig5_joint_position_error.png",
                 "fig6a_joint_velocity_error.png", "fig6b_joint_acceleration_error.png",
                 "fig7_tcp_stop_yz.png", "fig8_tcp_stop_error.png"):
        assert name in names, name
    assert not [n for n in os.listdir(tmp_path) if n.endswith(".partial")]
    report = json.loads((out / "report.json").read_text())
    for method in REPORT_METHODS:
        assert set(report["tcp_rms"][method]) == {"pos_mm", "vel_mm_s", "acc_mm_s2"}
        joint = report["joint_rms"][method]
        for key in ("pos_rad", "vel_rad_s", "acc_rad_s2"):
            assert len(joint[key]) == 6 and np.isfinite(joint[key]).all()
    markdown = (out / "report.md").read_text()
    assert "KKF-Offline" in markdown and "0.737" in markdown  # ours beside the paper's
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_demo_refuses_an_output_under_a_file(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["demo", "--out", str(blocker / "sub"), "--quiet"]) == 2
    assert capsys.readouterr().err.strip()


def test_staged_output_keeps_nothing_when_interrupted(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        with staged_output_dir(out) as stage:
            (stage / "log.npz").write_bytes(b"complete but the run is not")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def _interrupt(args: list[str], *, when: str, cwd: Path) -> subprocess.CompletedProcess:
    """Runs the CLI and sends SIGINT as soon as its stderr shows ``when``."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "drake_jointest.cli", *args], cwd=cwd, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        # A background shell starts children with SIGINT ignored, and Python then keeps it
        # ignored: restore the default so the interpreter installs its KeyboardInterrupt.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    seen = b""
    deadline = time.monotonic() + 120
    while when.encode() not in seen and time.monotonic() < deadline:
        chunk = proc.stderr.read1(256)
        if not chunk:
            break
        seen += chunk
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out.decode(),
                                       (seen + err).decode(errors="replace"))


@pytest.mark.parametrize("command", ["simulate", "demo"])
def test_sigint_leaves_no_partial_output(tmp_path, command):
    """Interrupting a run (SIGINT) mid-way leaves no output and no temporary file: the
    simulation of `simulate`, the estimation of `demo` (after its log was written)."""
    if command == "simulate":
        args, when = ["simulate", "--out", "log.npz"], "simulating"
    else:
        args, when = ["demo", "--out", "demo"], "estimating"
    result = _interrupt(args, when=when, cwd=tmp_path)
    assert result.returncode == 130, result.stderr[-2000:]
    assert "interrupted" in result.stderr
    assert list(tmp_path.iterdir()) == []


def test_estimate_refuses_a_log_without_the_accelerometer(tmp_path, square_path_log, capsys):
    from drake_jointest.logs.format import Log, save_log

    channels = {k: v for k, v in square_path_log.channels.items() if k != "ee_accel"}
    save_log(tmp_path / "log.npz", Log(t=square_path_log.t, channels=channels,
                                       meta=dict(square_path_log.meta)))
    assert main(["estimate", "--log", str(tmp_path / "log.npz"), "--out",
                 str(tmp_path / "est.npz"), "--quiet"]) == 2
    assert "ee_accel" in capsys.readouterr().err
    assert not (tmp_path / "est.npz").exists()


def test_force_never_replaces_an_input(tmp_path, square_path_log, capsys):
    """``estimate --out`` naming its own log (by the same path, another spelling of it or a
    hard link) is refused even with --force, and the log is untouched."""
    import hashlib
    import os

    from drake_jointest.logs.format import save_log

    log = tmp_path / "log.npz"
    save_log(log, square_path_log)
    before = hashlib.sha256(log.read_bytes()).hexdigest()
    os.link(log, tmp_path / "alias.npz")
    for out in (log, tmp_path / "sub" / ".." / "log.npz", tmp_path / "alias.npz"):
        (tmp_path / "sub").mkdir(exist_ok=True)
        assert main(["estimate", "--log", str(log), "--out", str(out), "--force",
                     "--methods", "Motor", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "never replaces an input" in err and len(err.strip().splitlines()) == 1
    assert hashlib.sha256(log.read_bytes()).hexdigest() == before


def test_estimate_then_evaluate_round_trip(tmp_path, square_path_log):
    from drake_jointest.logs.estimates import load_estimates
    from drake_jointest.logs.format import save_log

    save_log(tmp_path / "log.npz", square_path_log)
    assert main(["estimate", "--log", str(tmp_path / "log.npz"), "--out",
                 str(tmp_path / "est.npz"), "--methods", "Motor,KKF-Offline", "--quiet"]) == 0
    estimates, meta = load_estimates(tmp_path / "est.npz")
    assert estimates.names == ["Motor", "KKF-Offline"]
    assert "joint_stiffness" in meta["config"] or "rough" in meta["config"]
    assert main(["evaluate", "--log", str(tmp_path / "log.npz"), "--estimates",
                 str(tmp_path / "est.npz"), "--out", str(tmp_path / "eval")]) == 0
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    assert report["tcp_rms"]["KKF-Offline"]["pos_mm"] < report["tcp_rms"]["Motor"]["pos_mm"]


def test_demo_refuses_a_non_empty_folder_before_its_simulate_runs(tmp_path, capsys, monkeypatch):
    """As above, with the name the demo calls: its module imports ``simulate`` at the top, so
    patching ``station.sim_cell`` alone would not see a call."""
    import drake_jointest.commands.demo as demo

    def no_simulation(*args, **kwargs):
        raise AssertionError("the demo simulated before checking its output folder")

    monkeypatch.setattr(demo, "simulate", no_simulation)
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("user data")
    assert main(["demo", "--out", str(out), "--quiet"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
