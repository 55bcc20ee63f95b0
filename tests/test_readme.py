"""The README's code runs as written (issue 6: the Add... snippet is a test)."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_snippet_runs_and_estimates_the_load_side(capsys):
    blocks = _python_blocks()
    assert blocks, "the README has no python example"
    namespace: dict = {}
    exec(compile(blocks[0], str(README), "exec"), namespace)  # noqa: S102 - our own README
    q_hat = namespace["q_hat"].FindLog(namespace["context"]).data()
    assert q_hat.shape[0] == 6 and q_hat.shape[1] >= 900
    assert np.isfinite(q_hat).all()
    # The estimate is close to the true load side at the end of the run (static period).
    robot = namespace["cell"].robot
    plant_context = robot.plant.GetMyContextFromRoot(namespace["context"])
    q_true = robot.coordinates.load(robot.plant.GetPositions(plant_context))
    # Within a few sample periods of motion (the KKF output is one tick old) and well below
    # the ~1 mrad deflection the motor side misses.
    np.testing.assert_allclose(q_hat[:, -1], q_true, atol=3e-4)
    assert capsys.readouterr().out.strip()
