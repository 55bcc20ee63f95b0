"""One BLAS thread for SciPy's own OpenBLAS, in the commands that calibrate (``demo``).

Measured on the 2-core development host (issue #16, ``demo``'s two calibrations on the 5.5 s
square path): the calibration's SVDs and least-squares steps run on the OpenBLAS that SciPy's
wheel bundles (``scipy.libs/libscipy_openblas*``), whose threads spin against each other and
against every other process: 7.7 s of CPU and 14.5 s wall with the default threads, 2.0 s and
1.9 s with one, with bit-identical results. NumPy's OpenBLAS (a separate library) is left
alone: with one thread there, the calibration's eigen-decompositions change in the 14th digit.

The user decides when the environment says so: with ``OPENBLAS_NUM_THREADS`` or
``OMP_NUM_THREADS`` set nothing is changed. A SciPy built against another BLAS, a library
without the setter or a platform without ``/proc/self/maps`` leaves the threads as they are.
"""

import ctypes
import os
from pathlib import Path

#: Environment variables through which a user chooses the BLAS threads (they win).
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
#: The thread setters of OpenBLAS builds (SciPy's wheels prefix theirs with ``scipy_``).
_SETTERS = ("scipy_openblas_set_num_threads", "scipy_openblas_set_num_threads64_",
            "openblas_set_num_threads", "openblas_set_num_threads64_")
_GETTERS = ("scipy_openblas_get_num_threads", "scipy_openblas_get_num_threads64_",
            "openblas_get_num_threads", "openblas_get_num_threads64_")


def scipy_openblas_libraries() -> list[Path]:
    """The OpenBLAS libraries of SciPy's wheel loaded in this process (none elsewhere)."""
    import scipy
    import scipy.linalg  # noqa: F401 - loads SciPy's BLAS

    root = Path(scipy.__file__).resolve().parent.parent / "scipy.libs"
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    found = {Path(line.split(maxsplit=5)[-1]) for line in maps.splitlines()
             if "openblas" in line and str(root) in line}
    return sorted(found)


def _function(path: Path, names: tuple[str, ...]):
    try:
        library = ctypes.CDLL(str(path))  # the loaded library (dlopen counts references)
    except OSError:
        return None
    for name in names:
        function = getattr(library, name, None)
        if function is not None:
            return function
    return None


def scipy_blas_threads() -> list[int]:
    """The thread count of each of :func:`scipy_openblas_libraries`."""
    counts = []
    for path in scipy_openblas_libraries():
        getter = _function(path, _GETTERS)
        if getter is not None:
            getter.restype = ctypes.c_int
            counts.append(int(getter()))
    return counts


def limit_scipy_blas_threads(*, threads: int = 1) -> bool:
    """Sets SciPy's OpenBLAS to ``threads`` threads unless the environment chooses them
    (module docstring); True when a library was set."""
    if any(os.environ.get(name, "").strip() for name in THREAD_ENV):
        return False
    done = False
    for path in scipy_openblas_libraries():
        setter = _function(path, _SETTERS)
        if setter is not None:
            setter.argtypes = [ctypes.c_int]
            setter(int(threads))
            done = True
    return done
