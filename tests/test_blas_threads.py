"""Issue 16: ``demo`` runs SciPy's own OpenBLAS on one thread (its calibration's SVDs spun
threads for ~4x the CPU), leaves NumPy's BLAS alone and yields to a user's thread setting.
Each case runs in a fresh interpreter, so this process's BLAS is untouched."""

import json
import os
import subprocess
import sys

import pytest

from drake_jointest.commands.blas_threads import THREAD_ENV, scipy_openblas_libraries

_PROBE = """
import json, numpy as np, scipy.linalg
from drake_jointest.commands import blas_threads as b
rng = np.random.default_rng(4)
a = rng.normal(size=(300, 120))
before = (b.scipy_blas_threads(), scipy.linalg.svd(a, compute_uv=False))
changed = b.limit_scipy_blas_threads()
after = (b.scipy_blas_threads(), scipy.linalg.svd(a, compute_uv=False))
print(json.dumps({"changed": changed, "before": before[0], "after": after[0],
                  "same_svd": bool((before[1] == after[1]).all())}))
"""


def probe(**env) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in THREAD_ENV}
    out = subprocess.run([sys.executable, "-c", _PROBE], env={**clean, **env}, text=True,
                         capture_output=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


needs_scipy_openblas = pytest.mark.skipif(
    not scipy_openblas_libraries(), reason="SciPy without its bundled OpenBLAS")


@needs_scipy_openblas
def test_one_thread_for_scipys_blas_unless_the_user_chose():
    result = probe()
    assert result["changed"] and result["after"] == [1] * len(result["before"])
    # The singular values a solver gets are the same bits either way on this host's BLAS.
    assert result["same_svd"]
    chosen = probe(OPENBLAS_NUM_THREADS="2")
    assert not chosen["changed"] and chosen["after"] == chosen["before"] == [2]


def test_numpys_blas_is_not_scipys():
    """The library set is SciPy's only: NumPy's OpenBLAS lives in numpy.libs."""
    assert all("scipy.libs" in str(p) and "numpy.libs" not in str(p)
               for p in scipy_openblas_libraries())
