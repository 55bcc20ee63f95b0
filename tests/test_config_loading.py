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
    with pytest.raises(config.ConfigError, match=r"'realistic20' is neither a shipped spec "
                                                 r"\(realistic_20\) nor a YAML file"):
        load_spec("realistic20")
