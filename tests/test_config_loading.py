"""config.load_config merges the document libyaml parsed with pydrake's own merge step
(``config._load_typed``) instead of letting ``yaml_load_typed`` parse the text again: for
every shipped YAML file (scenarios, drive parameters, the sweep spec, the examples) the
config is equal to ``yaml_load_typed``'s."""

from pathlib import Path

import pytest
from pydrake.common.yaml import yaml_load_typed

from drake_jointest import config
from drake_jointest.config import load_config
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.sweep_spec import load_spec
from drake_jointest.plant.drives import load_drive_parameters
from drake_jointest.station.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def compared(monkeypatch):
    """Every load_config in the test also runs yaml_load_typed on the text and compares."""
    seen = []
    fast = config._load_typed

    def both(schema, *, document, text, defaults):
        result = fast(schema, document=document, text=text, defaults=defaults)
        kwargs = {} if defaults is None else {"defaults": defaults}
        reference = yaml_load_typed(data=text, schema=schema, **kwargs)
        assert result == reference, schema.__name__
        seen.append(schema.__name__)
        return result

    monkeypatch.setattr(config, "_load_typed", both)
    return seen


@pytest.mark.parametrize("path", sorted((ROOT / "drake_jointest/station/scenarios").glob("*.yaml")),
                         ids=lambda p: p.stem)
def test_shipped_scenarios_load_as_yaml_load_typed_does(compared, path):
    load_scenario(path)
    assert compared


@pytest.mark.parametrize("model", ["fanuc_m16ib20", "planar_2link", "single_joint"])
def test_drive_parameters_load_as_yaml_load_typed_does(compared, model):
    load_drive_parameters(model)
    assert compared


def test_sweep_spec_and_estimator_examples_load_as_yaml_load_typed_does(compared):
    load_spec(ROOT / "drake_jointest/experiments/specs/realistic_20.yaml")
    for path in sorted((ROOT / "docs/examples").glob("*.yaml")):
        try:
            load_config(EstimatorConfig, filename=path)
        except config.ConfigError:
            continue  # an example of another schema
    assert compared


def test_defaults_are_kept_where_the_document_is_silent(compared):
    base = load_config(EstimatorConfig, data="{}")
    changed = load_config(EstimatorConfig, data="kkf: {static_duration_s: 0.3}", defaults=base)
    assert changed.kkf.static_duration_s == 0.3
    assert changed.idk == base.idk


def test_a_shipped_sweep_spec_loads_by_name():
    by_name, base = load_spec("realistic_20")
    by_file, _ = load_spec(ROOT / "drake_jointest/experiments/specs/realistic_20.yaml")
    assert by_name == by_file and base == ROOT / "drake_jointest/experiments/specs"
    with pytest.raises(config.ConfigError, match=r"'realistic20' is neither a shipped sweep "
                                                 r"spec \(realistic_20\) nor a YAML file"):
        load_spec("realistic20")


def test_a_drive_override_keeps_the_fields_it_leaves_out(tmp_path, square_path_log):
    """rough.drives / robot.drives with one field: the rest is the model's drives.yaml (a
    log's declared drives for an estimator on a log), not a refusal naming a field the
    user never wrote."""
    import dataclasses as dc

    from drake_jointest.plant.drives import DriveParameters
    from drake_jointest.station.estimation_diagram import (
        configure_for_log,
        configure_for_scenario,
    )
    from drake_jointest.station.scenario import Scenario

    model = load_drive_parameters("fanuc_m16ib20")
    stiff = [2.0 * k for k in model.joint_stiffness]
    path = tmp_path / "est.yaml"
    path.write_text(f"rough: {{drives: {{joint_stiffness: {stiff}}}}}\n")
    cfg = load_config(EstimatorConfig, filename=path)
    cfg.validate("estimator")
    drives = cfg.nominal_drives()
    assert drives.joint_stiffness == stiff
    assert drives.gear_ratio == model.gear_ratio and drives.rated_torque == model.rated_torque
    # Over a scenario whose robot.drives change the gear ratio, the config's stiffness wins
    # and the gear ratio is the scenario's; the robot side merges the same way.
    (tmp_path / "sc.yaml").write_text("robot: {drives: {gear_ratio: [100, 100, 100, 50, 50, "
                                      "40]}}\n")
    scenario = load_config(Scenario, filename=tmp_path / "sc.yaml")
    assert scenario.nominal_drives.joint_stiffness == model.joint_stiffness
    assert scenario.nominal_drives.gear_ratio == [100, 100, 100, 50, 50, 40]
    merged = configure_for_scenario(cfg, scenario).nominal_drives()
    assert merged.joint_stiffness == stiff and merged.gear_ratio == [100, 100, 100, 50, 50, 40]
    # A wrong length is still named, by the field the user wrote.
    path.write_text("rough: {drives: {joint_stiffness: [1.0, 2.0]}}\n")
    with pytest.raises(config.ConfigError, match=r"rough.drives.joint_stiffness must have 6 "
                                                 r"entries \(one per joint\), got 2"):
        load_config(EstimatorConfig, filename=path).nominal_drives()
    path.write_text("rough: {drives: {joint_stiffness: [-1.0, 2.0]}}\n")
    with pytest.raises(config.ConfigError, match=r"rough.drives.joint_stiffness"):
        load_config(EstimatorConfig, filename=path).validate("estimator")
    # On a log that declares its robot's drives, the fields left out are the log's.
    declared = dc.replace(model, motor_inertia=[2.0 * j for j in model.motor_inertia])
    log = dc.replace(square_path_log, meta={**square_path_log.meta,
                                            "nominal_drives": dc.asdict(declared)})
    path.write_text(f"rough: {{drives: {{joint_stiffness: {stiff}}}}}\n")
    on_log, _ = configure_for_log(load_config(EstimatorConfig, filename=path), log)
    assert on_log.nominal_drives() == dc.replace(declared, joint_stiffness=stiff)
    assert isinstance(on_log.rough.drives, DriveParameters)
