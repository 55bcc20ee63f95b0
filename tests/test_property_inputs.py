"""Property tests of issue 18: every bad input gets one line and loses nothing.

Random YAML documents (shaped like each config schema, with wrong types, unknown keys and odd
values), mutated copies of the shipped scenario, random bytes, and random combinations of CLI
arguments and paths (an output equal to an input, under a file, in a missing folder) with
truncated and mutated logs. Each asserts what the issue asks: exit status 0 or 2, at most one
line on stderr for a refusal, no output file after a refusal, every input's checksum
unchanged (and no temporary file left). Seeded (``derandomize=True``), small example counts.
"""

import contextlib
import dataclasses as dc
import hashlib
import io
import shutil
import tempfile
import typing
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drake_jointest import cli
from drake_jointest.config import load_config
from drake_jointest.control.ilc import IlcConfig
from drake_jointest.estimators.load_side import EstimatorConfig
from drake_jointest.experiments.imu_gimbal import ImuExperimentConfig
from drake_jointest.plant.elastic import RobotConfig
from drake_jointest.sensors.config import SensorsConfig
from drake_jointest.station.scenario import SCENARIOS_DIR, Scenario
from drake_jointest.validation import ConfigError

PROPERTY = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])

SCHEMAS = (Scenario, EstimatorConfig, SensorsConfig, RobotConfig, ImuExperimentConfig,
           IlcConfig)

# ---------------------------------------------------------------------------------------------
# Config documents


SCALARS = (st.none() | st.booleans() | st.integers(-10**9, 10**9)
           | st.floats(allow_nan=True, allow_infinity=True)
           | st.text(alphabet="abc019.-e_ :", max_size=6))
ANY = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=3)
                   | st.dictionaries(st.text(alphabet="abxyz_", min_size=1, max_size=5), inner,
                                     max_size=3), max_leaves=6)


@st.composite
def shaped_like(draw, schema, depth: int = 0):
    """A value shaped like ``schema`` most of the time (so the loader goes deep), anything
    else some of the time (so every level meets a wrong type)."""
    if depth > 4 or draw(st.integers(0, 5)) == 0:
        return draw(ANY)
    origin = typing.get_origin(schema)
    if origin is typing.Union:
        options = [o for o in typing.get_args(schema) if o is not type(None)]
        return None if draw(st.booleans()) else draw(shaped_like(options[0], depth))
    if dc.is_dataclass(schema):
        types = typing.get_type_hints(schema)
        names = draw(st.lists(st.sampled_from(sorted(types)), unique=True, max_size=4))
        doc = {name: draw(shaped_like(types[name], depth + 1)) for name in names}
        if draw(st.integers(0, 4)) == 0:
            doc["xyz"] = draw(SCALARS)
        return doc
    if origin is list or schema is np.ndarray:
        (item,) = typing.get_args(schema) or (float,)
        return draw(st.lists(shaped_like(item, depth + 1), max_size=4))
    if origin is dict:
        return draw(st.dictionaries(st.text(alphabet="abc", min_size=1, max_size=3),
                                    shaped_like(typing.get_args(schema)[1], depth + 1),
                                    max_size=2))
    if schema in (float, int):
        return draw(st.floats(allow_nan=True, allow_infinity=True) | st.integers(-5, 10**6)
                    | st.sampled_from(["abc", "1e9", "-1", "nan", "1e400", ""]))
    if schema is str:
        return draw(st.sampled_from(["fanuc_m16ib20", "planar_2link", "nope", "static",
                                     "adaptive", "", "tcp"]))
    if schema is bool:
        return draw(st.booleans())
    return draw(ANY)


def assert_loads_or_refuses(schema, **source) -> None:
    """``load_config`` returns a ``schema`` or raises ConfigError in one line (any other
    exception fails the test)."""
    try:
        config = load_config(schema, **source)
    except ConfigError as e:
        assert "\n" not in str(e) and str(e), repr(str(e))
        return
    assert isinstance(config, schema)


@pytest.mark.parametrize("schema", SCHEMAS, ids=lambda s: s.__name__)
@PROPERTY
@given(data=st.data())
def test_random_documents_of_every_schema_load_or_refuse_in_one_line(schema, data):
    document = data.draw(shaped_like(schema))
    assert_loads_or_refuses(schema, data=yaml.safe_dump(document))


REALISTIC = (SCENARIOS_DIR / "realistic.yaml").read_text()
LINES = REALISTIC.splitlines(keepends=True)


@st.composite
def mutated_scenario(draw) -> str:
    """The shipped realistic scenario with a line deleted, duplicated or swapped, or
    characters inserted or deleted."""
    kind = draw(st.sampled_from(["delete_line", "duplicate_line", "swap", "insert", "cut"]))
    i = draw(st.integers(0, len(LINES) - 1))
    j = draw(st.integers(0, len(LINES) - 1))
    lines = list(LINES)
    if kind == "delete_line":
        del lines[i]
    elif kind == "duplicate_line":
        lines.insert(i, lines[i])
    elif kind == "swap":
        lines[i], lines[j] = lines[j], lines[i]
    text = "".join(lines)
    k = draw(st.integers(0, len(text)))
    if kind == "insert":
        text = text[:k] + draw(st.text(alphabet=":-[]{}'\"!&*# \n\tab1.", min_size=1,
                                       max_size=4)) + text[k:]
    elif kind == "cut":
        text = text[:k] + text[k + draw(st.integers(1, 40)):]
    return text


@PROPERTY
@given(text=mutated_scenario())
def test_mutated_scenario_loads_or_refuses_in_one_line(text):
    assert_loads_or_refuses(Scenario, data=text)


@PROPERTY
@given(raw=st.binary(max_size=200) | st.binary(max_size=200).map(lambda b: b"\xef\xbb\xbf" + b))
def test_random_bytes_as_a_config_file_load_or_refuse_in_one_line(raw):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "config.yaml"
        path.write_bytes(raw)
        assert_loads_or_refuses(EstimatorConfig, filename=path)


# ---------------------------------------------------------------------------------------------
# The command line


def checksums(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, square_path_log) -> Path:
    """A folder of inputs: a 1 s log of the ideal robot, a truncated and a mutated copy, a
    good, a bad, an empty and a duplicate-key config, a folder named like a file."""
    from drake_jointest.logs.format import save_log

    folder = tmp_path_factory.mktemp("inputs")
    keep = square_path_log.t <= 1.0
    short = dc.replace(square_path_log, t=square_path_log.t[keep],
                       channels={k: v[keep] for k, v in square_path_log.channels.items()})
    raw = save_log(folder / "log.npz", short).read_bytes()
    (folder / "truncated.npz").write_bytes(raw[: len(raw) // 2])
    mutated = bytearray(raw)
    for k in range(100, len(mutated), len(mutated) // 7):
        mutated[k] ^= 0x5A
    (folder / "mutated.npz").write_bytes(bytes(mutated))
    (folder / "good.yaml").write_text("kkf:\n  static_duration_s: 0.3\n")
    (folder / "bad.yaml").write_text("kkf:\n  static_duration_s: abc\n")
    (folder / "empty.yaml").write_text("")
    (folder / "dup.yaml").write_text("model: fanuc_m16ib20\nmodel: planar_2link\n")
    (folder / "syntax.yaml").write_text("kkf: [\n")
    (folder / "scenario.yaml").write_text("duration: 0.01\n")
    (folder / "folder.yaml").mkdir()
    return folder


# Repeated entries weight the draws towards the inputs that get past the first check.
INPUT_LOGS = ["log.npz"] * 3 + ["truncated.npz", "mutated.npz"] * 2 + [
    "good.yaml", "missing.npz", "folder.yaml"]
CONFIGS = [None, None, "good.yaml", "good.yaml", "bad.yaml", "empty.yaml", "dup.yaml", "syntax.yaml",
           "folder.yaml", "missing.yaml", "log.npz"]
SCENARIO_ARGS = ["ideal", "scenario.yaml"] * 2 + [ "bad.yaml", "empty.yaml", "syntax.yaml",
                 "folder.yaml", "missing.yaml", "nonsense"]
#: --out: a new file, an input, under a file, in a missing folder, a folder, a wrong suffix.
OUTS = ["out.npz"] * 5 + ["new/sub/out.npz"] * 2 + ["log.npz", "good.yaml", "log.npz/x.npz", "new/sub/out.npz", "folder.yaml",
        "out.txt"]
NUMBERS = [None, "0.005", "0.005", "-1", "0", "nan", "inf", "1e9", "abc"]


@st.composite
def command_lines(draw) -> list[str]:
    command = draw(st.sampled_from(["simulate", "estimate", "imu-demo"]))
    out = draw(st.sampled_from(OUTS))
    if command == "simulate":
        argv = ["simulate", "--scenario", draw(st.sampled_from(SCENARIO_ARGS)), "--out", out,
                "--quiet"]
        duration = draw(st.sampled_from(NUMBERS))
        if duration is not None:
            argv += ["--duration", duration]
        seed = draw(st.sampled_from([None, "0", "-1", "3", "x"]))
        if seed is not None:
            argv += ["--seed", seed]
    elif command == "estimate":
        argv = ["estimate", "--log", draw(st.sampled_from(INPUT_LOGS)), "--out", out,
                "--methods", draw(st.sampled_from(["Motor", "Motor,Nope", "", "KKF-Online"])),
                "--quiet"]
        config = draw(st.sampled_from(CONFIGS))
        if config is not None:
            argv += ["--config", config]
    else:
        # Only refusals: a valid imu-demo runs for 20 s.
        argv = ["imu-demo", "--out", out.replace(".npz", ""),
                "--seed", draw(st.sampled_from(["-1", "0"])),
                "--duration", draw(st.sampled_from(["-1", "0", "nan", "1e9", "abc"]))]
    if draw(st.booleans()):
        argv.append("--force")
    return argv


def run_cli(argv: list[str], cwd: Path) -> tuple[int, str]:
    """(exit status, stderr) of ``cli.main(argv)`` run in ``cwd``."""
    err = io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stderr(err), \
            contextlib.redirect_stdout(io.StringIO()):
        try:
            status = cli.main(argv)
        except SystemExit as e:  # argparse
            status = e.code
    return status, err.getvalue()


@settings(PROPERTY, max_examples=40)
@given(argv=command_lines())
def test_random_command_lines_refuse_in_one_line_and_lose_nothing(inputs, argv):
    with tempfile.TemporaryDirectory() as scratch:
        work = Path(scratch) / "work"
        shutil.copytree(inputs, work)
        before = checksums(work)
        status, err = run_cli(argv, work)
        after = checksums(work)
        assert status in (0, 2), (argv, err)
        out = argv[argv.index("--out") + 1]
        if status == 2:
            lines = [line for line in err.splitlines() if line.strip()]
            assert len(lines) == 1, (argv, err)
        new = set(after) - set(before)
        # A refusal writes nothing; a success writes --out (and for a folder, its files).
        assert not new if status == 2 else all(n == out or n.startswith(out + "/")
                                               for n in new), (argv, sorted(new))
        # Every input is unchanged (an --out equal to an input is refused, even with --force).
        assert {k: after.get(k) for k in before} == before, argv
        # A refused run into a missing folder leaves no folder either.
        if status == 2:
            assert not (work / "new").exists(), argv
