"""Compiled kernels with an on-disk cache that is safe across edits and versions.

:func:`kernel` is ``numba.njit`` with caching under one rule for the whole package: a cached
kernel is used only if *every* source file of the installed package is byte for byte the one
it was compiled from (the cache's stamp is the package version and a hash of all its ``.py``
files). Numba's own stamp is the modification time of the kernel's own file only, so a kernel
that calls kernels of other files could run against their stale compiled code after an edit;
with one stamp for the package, any edit recompiles everything once, and the next process
compiles nothing.

A cache that cannot be read (truncated or corrupt files) is treated as empty: the kernel is
compiled again and the cache rewritten, never a crash. A folder that cannot be written turns
caching off for the process. The folder is ``$DRAKE_JOINTEST_CACHE_DIR``, else
``$XDG_CACHE_HOME/drake_jointest`` (``~/.cache/drake_jointest``).

Importing this module also defers numpy's unused submodules (:func:`defer_numpy_submodules`):
numba's first kernel load checks for BLAS by importing ``scipy.linalg``, whose array-API layer
touches every attribute of numpy and so would execute ``numpy.f2py`` & co. in every command.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import sys
from pathlib import Path

import numba
import numpy
from numba.core import caching

from drake_jointest import __version__

#: numpy's lazily imported submodules that no kernel or command uses, but that
#: ``scipy._lib.array_api_compat.numpy`` executes by probing ``hasattr(numpy, name)`` for every
#: name of ``dir(numpy)`` (``numpy.f2py`` alone imports ~50-100 ms of modules,
#: charset_normalizer among them; ``numpy.testing`` imports unittest). Not ``numpy.ma``: numba's
#: typeof reads ``np.ma.MaskedArray`` for every array argument.
DEFERRED_NUMPY_SUBMODULES = ("f2py", "testing", "ctypeslib", "char")


def defer_numpy_submodules(names=DEFERRED_NUMPY_SUBMODULES) -> None:
    """Makes each ``numpy.<name>`` not yet imported a module that executes on its first
    attribute access (``importlib.util.LazyLoader``, the standard library's lazy import), so
    a ``hasattr`` probe costs nothing and a real use (``numpy.testing.assert_allclose``,
    ``import numpy.f2py``) works as before. Python 3.11's LazyLoader is not thread safe:
    call it (importing this module does) before threads that may use these modules start."""
    for name in names:
        full = f"numpy.{name}"
        if full in sys.modules:
            continue
        spec = importlib.util.find_spec(full)
        if spec is None or spec.loader is None:
            continue
        spec.loader = importlib.util.LazyLoader(spec.loader)
        module = importlib.util.module_from_spec(spec)
        sys.modules[full] = module
        spec.loader.exec_module(module)
        # What the import system does after loading a submodule: numpy's own __getattr__
        # (which would import it now) is no longer asked for the name.
        setattr(numpy, name, module)


# Before any kernel is loaded (numba's BLAS check happens at the first load, not at import).
defer_numpy_submodules()

PACKAGE_DIR = Path(__file__).resolve().parent


def cache_dir() -> Path:
    """Where compiled kernels are kept (module docstring)."""
    explicit = os.environ.get("DRAKE_JOINTEST_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "drake_jointest"


@functools.lru_cache(maxsize=4)
def source_stamp(package_dir: Path = PACKAGE_DIR) -> str:
    """The package version and the SHA-256 of every ``.py`` file under ``package_dir``."""
    digest = hashlib.sha256(__version__.encode())
    for path in sorted(package_dir.rglob("*.py")):
        digest.update(str(path.relative_to(package_dir)).encode())
        digest.update(path.read_bytes())
    return f"{__version__}-{digest.hexdigest()[:16]}"


class _PackageLocator(caching._CacheLocator):
    """Cache files of the package's kernels under :func:`cache_dir`, stamped with
    :func:`source_stamp`."""

    def __init__(self, py_func, py_file):
        self._lineno = py_func.__code__.co_firstlineno
        relative = Path(py_file).resolve().relative_to(PACKAGE_DIR)
        self._cache_path = str(cache_dir() / f"numba-{numba.__version__}" / source_stamp()
                               / relative.parent)

    def get_cache_path(self):
        return self._cache_path

    def get_source_stamp(self):
        return source_stamp()

    def get_disambiguator(self):
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func, py_file):
        try:
            Path(py_file).resolve().relative_to(PACKAGE_DIR)
        except ValueError:
            return None
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:
            return None
        return self


class _PackageCacheImpl(caching.CompileResultCacheImpl):
    _locator_classes = [_PackageLocator]


class _TolerantIndexDataCacheFile(caching.IndexDataCacheFile):
    """An unreadable index (a crash mid-write by another tool, a full disk, a truncated copy)
    is an empty one: the kernel is compiled and the index rewritten."""

    def _load_index(self):
        try:
            return super()._load_index()
        except Exception:  # noqa: BLE001 - any failure to read the index is a cache miss
            return {}


class _PackageFunctionCache(caching.FunctionCache):
    _impl_class = _PackageCacheImpl

    def __init__(self, py_func):
        super().__init__(py_func)
        self._cache_file = _TolerantIndexDataCacheFile(
            cache_path=self._cache_path, filename_base=self._impl.filename_base,
            source_stamp=self._impl.locator.get_source_stamp())

    def load_overload(self, sig, target_context):
        # An unreadable data file: not cached (compiled and overwritten).
        try:
            return super().load_overload(sig, target_context)
        except Exception:  # noqa: BLE001 - any failure to load is a cache miss
            return None


def kernel(function=None, **options):
    """``numba.njit(**options)`` with the package's safe on-disk cache; use as ``@kernel`` or
    ``@kernel(fastmath=True)``."""
    def decorate(py_func):
        dispatcher = numba.njit(cache=False, **options)(py_func)
        try:
            dispatcher._cache = _PackageFunctionCache(py_func)
        except RuntimeError:  # no writable cache folder: compile per process
            pass
        return dispatcher

    return decorate if function is None else decorate(function)
