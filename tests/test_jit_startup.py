"""Start-up work a fresh command no longer does (issue 16), each checked in a fresh process:
numpy's unused submodules stay unexecuted through numba's first kernel load (which imports
scipy.linalg) yet work when used, and the CLI's process skips the final full collections."""

import json
import subprocess
import sys
import textwrap

import numpy

from drake_jointest import jit


def run_python(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_numba_first_kernel_load_executes_no_deferred_numpy_submodule():
    seen = run_python("""
        import json, sys
        from drake_jointest import jit
        from drake_jointest.kinematics.recursion import measurement
        measurement([0, 0, 0], [0, 0, 0], [0, 0, 9.81], 0.1, 0.2, 0.3, [0.1, 0, 0])
        import scipy.linalg   # what numba's BLAS check imports, done again on purpose
        print(json.dumps({
            "lazy": [n for n in jit.DEFERRED_NUMPY_SUBMODULES
                     if type(sys.modules["numpy." + n]).__name__ == "_LazyModule"],
            "heavy": [m for m in ("numpy.f2py.crackfortran", "charset_normalizer", "unittest",
                                  "numpy.testing._private.utils") if m in sys.modules]}))
        """)
    assert seen == {"lazy": list(jit.DEFERRED_NUMPY_SUBMODULES), "heavy": []}


def test_deferred_numpy_submodules_work_when_used():
    used = run_python("""
        import json
        import drake_jointest.jit
        import numpy as np
        np.testing.assert_allclose([1.0], [1.0])
        from numpy.testing import assert_array_equal
        assert_array_equal(np.arange(3), [0, 1, 2])
        import numpy.f2py
        import numpy.f2py.crackfortran as crackfortran
        buffer = (np.ctypeslib.ctypes.c_double * 3)(1.0, 2.0, 3.0)
        print(json.dumps({"char": np.char.upper("ab").item(),
                          "ctypeslib": np.ctypeslib.as_array(buffer).tolist(),
                          "f2py": numpy.f2py.crackfortran is crackfortran,
                          "f2py_main": callable(numpy.f2py.run_main)}))
        """)
    assert used == {"char": "AB", "ctypeslib": [1.0, 2.0, 3.0], "f2py": True, "f2py_main": True}


def test_deferring_leaves_an_imported_submodule_alone():
    before = sys.modules["numpy.testing"]   # pytest's process has imported it
    jit.defer_numpy_submodules(("testing",))
    assert sys.modules["numpy.testing"] is before and numpy.testing is before


def test_the_cli_process_freezes_the_collector_after_the_exit_handlers():
    # A handler registered before main() runs after the ones main() registers (LIFO).
    out = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import atexit, gc, sys
        atexit.register(lambda: print("frozen", gc.get_freeze_count() > 0, flush=True))
        from drake_jointest.cli import main
        try:
            main(["--version"])
        except SystemExit:
            pass
        print("frozen before exit", gc.get_freeze_count() > 0, flush=True)
        """)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-2:] == ["frozen before exit False", "frozen True"]
