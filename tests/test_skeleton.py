"""Package-level contracts: models load, configs reject bad input, outputs are atomic."""

import os
import shutil

import numpy as np
import pytest

from drake_jointest.cli import main
from drake_jointest.config import load_config
from drake_jointest.fileio import OutputExistsError, atomic_output, write_text_atomic
from drake_jointest.plant.drives import DriveParameters
from drake_jointest.plant.models import model_path
from drake_jointest.plant.rigid import MakeRigidRobot, SharedRigidRobot
from drake_jointest.validation import ConfigError


def test_fanuc_rigid_model_kinematics():
    robot = MakeRigidRobot("fanuc_m16ib20")
    assert robot.num_joints == 6
    plant = robot.plant
    context = plant.CreateDefaultContext()
    X_WT = plant.CalcRelativeTransform(context, plant.world_frame(), plant.GetFrameByName("tcp"))
    # q = 0: J1 0.525 + J3 0.770 + J4 0.100 up; 0.150 + 0.740 + 0.100 + 0.2 (tool) forward.
    np.testing.assert_allclose(X_WT.translation(), [1.19, 0.0, 1.395], atol=1e-12)
    total_mass = sum(plant.get_body(b).default_mass() for b in plant.GetBodyIndices(
        robot.joints[0].model_instance()))
    assert 200.0 < total_mass < 240.0


def test_shared_rigid_robot_is_parsed_once_per_file_version(tmp_path):
    """Estimator stages share one parsed plant per model file; an edited file is parsed
    again (not a stale plant), and MakeRigidRobot still gives a plant of one's own."""
    shared = SharedRigidRobot("fanuc_m16ib20")
    assert SharedRigidRobot(str(model_path("fanuc_m16ib20"))) is shared
    assert MakeRigidRobot("fanuc_m16ib20").plant is not shared.plant
    assert shared.chain is shared.chain and shared.chain.num_joints == 6
    source = model_path("planar_2link")
    folder = tmp_path / "planar"
    shutil.copytree(source.parent, folder)
    copy = folder / source.name
    first = SharedRigidRobot(str(copy))
    assert first.num_joints == 2 and SharedRigidRobot(str(copy)) is first
    text = copy.read_text()
    copy.write_text(text.replace("</robot>", "<!-- edited -->\n</robot>"))
    os.utime(copy, ns=(copy.stat().st_atime_ns, copy.stat().st_mtime_ns + 10**9))
    assert SharedRigidRobot(str(copy)) is not first


def test_drive_parameters_reject_nonpositive_gear_ratio():
    yaml = """
gear_ratio: [100.0, 0.0]
motor_inertia: [1e-3, 1e-3]
motor_damping: [0, 0]
motor_coulomb: [0, 0]
joint_stiffness: [1e5, 1e5]
joint_damping: [10, 10]
load_damping: [0, 0]
load_coulomb: [0, 0]
"""
    with pytest.raises(ConfigError, match=r"gear_ratio\[1\].*0\.0"):
        load_config(DriveParameters, data=yaml)


def test_config_rejects_unknown_key():
    with pytest.raises(ConfigError, match="stiffnes"):
        load_config(DriveParameters, data="stiffnes: [1.0]\n")


def test_atomic_output_keeps_nothing_on_error(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError):
        with atomic_output(target) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("boom")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []
    write_text_atomic(target, "one")
    with pytest.raises(OutputExistsError):
        write_text_atomic(target, "two")
    assert target.read_text() == "one"
    write_text_atomic(target, "two", force=True)
    assert target.read_text() == "two"


def test_cli_help_lists_commands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for name in ("demo", "simulate", "estimate", "evaluate", "imu-demo", "bench"):
        assert name in out
