"""The compiled kernels' on-disk cache (drake_jointest.jit): a second process compiles nothing,
a corrupt cache is rebuilt instead of crashing, and the cache is keyed on every source file.
Counts compilations (numba's cache hit/miss statistics), never wall time."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from drake_jointest import __version__, jit

#: Runs the estimator's fused kernel, the batch EM and the IMU cascade once, then prints the
#: cache hits and misses of every kernel of the package that ran.
PROBE = r"""
import json, sys, importlib, pkgutil
import numpy as np
import drake_jointest
from numba.core.registry import CPUDispatcher
from drake_jointest.estimators.kkf_batch import em_fit
from drake_jointest.kinematics.recursion import measurement_into
rng = np.random.default_rng(0)
y = np.cumsum(rng.normal(size=(400, 2)), axis=0) * 1e-3
u = rng.normal(size=(400, 2))
em_fit(y, u, 1e-3, max_iterations=3, static_samples=50)
hits = misses = 0
for info in pkgutil.walk_packages(drake_jointest.__path__, "drake_jointest."):
    if info.name.endswith(("__main__", "benchmarks")) or ".benchmarks." in info.name \
            or info.name.startswith("drake_jointest.commands"):
        continue
    module = sys.modules.get(info.name)
    for value in vars(module).values() if module else ():
        if isinstance(value, CPUDispatcher) and value.signatures:
            hits += sum(value.stats.cache_hits.values())
            misses += sum(value.stats.cache_misses.values())
from drake_jointest.jit import source_stamp
print(json.dumps({"hits": hits, "misses": misses, "stamp": source_stamp()}))
"""


def probe(cache: Path) -> dict:
    env = {**os.environ, "DRAKE_JOINTEST_CACHE_DIR": str(cache)}
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_second_process_compiles_nothing_and_a_corrupt_cache_is_rebuilt(tmp_path):
    first = probe(tmp_path)
    assert first["misses"] > 0 and first["hits"] == 0, first
    second = probe(tmp_path)
    assert second["stamp"] == first["stamp"], "the package's sources changed during the test"
    # Only the kernels called from Python count a hit; the ones they call come with them.
    assert second["misses"] == 0 and second["hits"] > 0, second
    # Corrupt every index and data file: the next process compiles again, no crash.
    files = [p for p in tmp_path.rglob("*") if p.suffix in (".nbi", ".nbc")]
    assert files
    for path in files:
        path.write_bytes(b"\x80not a cache" + path.read_bytes()[:7])
    third = probe(tmp_path)
    assert third["misses"] > 0, third
    assert probe(tmp_path)["misses"] == 0


def test_any_edit_of_any_source_file_changes_the_cache_stamp(tmp_path):
    """The stamp covers every module, not only a kernel's own file: an edit of a callee's file
    (here kkf_batch.py, whose kernels kkf.py's kernels call) makes every kernel recompile."""
    copy = tmp_path / "drake_jointest"
    shutil.copytree(jit.PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    original = jit.source_stamp(copy)
    assert original.startswith(__version__ + "-")
    callee = copy / "estimators" / "kkf_batch.py"
    text = callee.read_text()
    callee.write_text(text + "\n# an edit\n")
    jit.source_stamp.cache_clear()
    edited = jit.source_stamp(copy)
    callee.write_text(text)
    jit.source_stamp.cache_clear()
    assert edited != original and jit.source_stamp(copy) == original
    assert jit.source_stamp() == jit.source_stamp(jit.PACKAGE_DIR)


def test_an_unwritable_cache_folder_turns_caching_off(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    env = {**os.environ, "DRAKE_JOINTEST_CACHE_DIR": str(blocked / "cache")}
    out = subprocess.run([sys.executable, "-c", "from drake_jointest.estimators.kkf_batch "
                          "import em_fit; print('ok')"], env=env, capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
