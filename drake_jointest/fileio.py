"""Safe output: never overwrite silently, always write atomically, never load pickles.

Every writer in the project goes through :func:`atomic_output`, so an interrupted run (SIGINT,
an exception, a full disk) leaves either the old file or no file, never a half-written one.

One rule for missing folders, for output files and output folders alike: the folders above an
output that do not exist yet are created when the output is written, and removed again if the
write does not finish; the closest existing one must be a writable folder (checked before any
work, by :func:`check_output_file` and :func:`check_output_dir`).

Interrupts are never lost, so that the clean-up of half-written output always runs. Python
raises KeyboardInterrupt in the first Python code that runs after the signal. Inside a
long C++ call (Meshcat, the parser) that code can be a callback from C++, such as Drake's
log sink forwarding "Meshcat listening ..." to Python's ``logging``; the exception raised there
is swallowed on the C++ side and the run goes on as if no Ctrl-C had come (measured:
``render_animation_html`` interrupted 50 ms in completed the page). :class:`InterruptLatch`
makes SIGINT only set a flag, which the caller checks with :meth:`InterruptLatch.check` at
points where raising is safe; leaving the block raises KeyboardInterrupt if the flag is set.
A second Ctrl-C raises at once (an escape if a check point is never reached).

SIGTERM (``kill``, a batch scheduler's stop) is handled as Ctrl-C inside
:func:`terminate_as_interrupt`: it raises :class:`Terminated`, a KeyboardInterrupt, so every
clean-up path that removes half-written output runs for it too; the latch defers it alike.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import threading
from pathlib import Path
from types import FrameType
from typing import Any, Iterator, Sequence


class OutputExistsError(FileExistsError):
    """The output exists and the caller did not ask to overwrite it."""


def _create_beside(target: Path, *, suffix: str, folder: bool) -> Path:
    """Creates a new hidden file (or folder) beside ``target`` and returns its path.

    Made with mode 0666 (0777 for a folder) so that the umask decides what colleagues may
    read, as for any file the user makes; ``tempfile`` would force 0600 (0700).
    """
    parent = target.parent if str(target.parent) else Path(".")
    for _ in range(100):
        candidate = parent / f".{target.name}.{secrets.token_hex(4)}{suffix}"
        try:
            if folder:
                os.mkdir(candidate, 0o777)
            else:
                os.close(os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        except OSError as e:  # say the output the user named, not the hidden name
            raise type(e)(e.errno, e.strerror, str(target)) from None
        return candidate
    raise FileExistsError(f"no free temporary name beside {target}")


def _nearest_existing(path: Path) -> Path:
    """The closest ancestor of ``path`` that exists (``.`` for a bare name)."""
    parent = path.parent if str(path.parent) else Path(".")
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def _check_parent(path: Path) -> None:
    """The closest existing folder above ``path`` must be a writable folder (the missing
    ones below it are created when the output is written)."""
    parent = _nearest_existing(path)
    if not parent.is_dir():
        raise NotADirectoryError(f"{parent} is a file, so no folder can be made in it (for "
                                 f"output {path})")
    if not os.access(parent, os.W_OK):
        raise PermissionError(f"folder {parent} is not writable (for output {path})")


def _make_folders(folder: Path) -> list[Path]:
    """Creates ``folder`` and its missing ancestors; returns those it created, innermost
    first (for :func:`_remove_folders`)."""
    missing = []
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    for created in reversed(missing):
        os.mkdir(created, 0o777)
    return missing


def _remove_folders(created: list[Path]) -> None:
    """Removes the folders :func:`_make_folders` created, innermost first, while empty."""
    for folder in created:
        try:
            folder.rmdir()
        except OSError:
            return


def check_output_file(path: str | os.PathLike, *, force: bool) -> Path:
    """Checks that ``path`` may be written: it does not exist (or ``force``) and the closest
    existing folder above it is writable. Call it before any long computation, so a run
    fails early."""
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path} exists; pass --force to overwrite it")
    if path.exists() and path.is_dir():
        raise OutputExistsError(f"{path} is a folder, expected a file path")
    _check_parent(path)
    return path


def check_output_dir(path: str | os.PathLike, *, force: bool) -> Path:
    """Checks that the output folder ``path`` may be used: absent (it is created, with its
    missing parents), empty, or ``force``. Returns the path; creates the folder."""
    _create_output_dir(Path(path), force=force)
    return Path(path)


def _create_output_dir(path: Path, *, force: bool) -> list[Path]:
    """:func:`check_output_dir`; returns the folders it created, innermost first."""
    if path.exists():
        if not path.is_dir():
            raise OutputExistsError(f"{path} exists and is not a folder")
        if any(path.iterdir()) and not force:
            raise OutputExistsError(f"{path} exists and is not empty; pass --force to reuse it")
        if not os.access(path, os.W_OK):
            raise PermissionError(f"folder {path} is not writable")
        return []
    _check_parent(path)
    return _make_folders(path)


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, *, force: bool = False,
                  suffix: str = "") -> Iterator[Path]:
    """Yields a temporary path beside ``path``; on success it is renamed onto ``path``.

    On any exception (including KeyboardInterrupt) the temporary file is removed and ``path``
    is untouched. ``suffix`` is kept on the temporary name for writers that check it
    (``numpy.savez`` appends ``.npz`` otherwise). The file gets the mode the umask gives a new
    file (0644 under umask 022), also when it replaces an existing one.
    """
    path = check_output_file(path, force=force)
    created = _make_folders(path.parent if str(path.parent) else Path("."))
    try:
        tmp_path = _create_beside(path, suffix=f".tmp{suffix}", folder=False)
    except BaseException:
        _remove_folders(created)
        raise
    try:
        yield tmp_path
        if path.exists() and not force:
            raise OutputExistsError(f"{path} appeared while writing; not overwritten")
        os.replace(tmp_path, path)
    except BaseException:
        if tmp_path.exists():
            tmp_path.unlink()
        _remove_folders(created)
        raise
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text_atomic(path: str | os.PathLike, text: str, *, force: bool = False) -> Path:
    """Writes ``text`` to ``path`` atomically."""
    with atomic_output(path, force=force) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_bytes_atomic(path: str | os.PathLike, data: bytes, *, force: bool = False) -> Path:
    """Writes ``data`` to ``path`` atomically."""
    with atomic_output(path, force=force) as tmp:
        tmp.write_bytes(data)
    return Path(path)


@contextlib.contextmanager
def staged_output_dir(path: str | os.PathLike, *, force: bool = False,
                      stale: Sequence[str] = ()) -> Iterator[Path]:
    """Yields a hidden staging folder beside ``path``; on success its files move into
    ``path`` (each by an atomic rename), on any exception or interrupt the staging folder is
    removed — and so is ``path`` if this call created it — so a run that does not finish
    leaves nothing behind (nor the folders above ``path`` this call created). ``path`` is
    checked (and created) first, as by :func:`check_output_dir`; an existing file in
    ``path`` is replaced only with ``force``. With ``force``, the files of ``path`` matching
    a glob pattern of ``stale`` that this run did not write are removed once the new ones
    are in (what an earlier run of the same command left: a figure this run does not make).
    Folders and files get the modes the umask gives (0755 and 0644 under umask 022).
    """
    path = Path(path)
    created = _create_output_dir(path, force=force)
    try:
        stage = _create_beside(path, suffix=".partial", folder=True)
    except BaseException:
        _remove_folders(created)
        raise
    try:
        yield stage
        moved = []
        for item in sorted(stage.iterdir()):
            target = path / item.name
            if target.exists() and not force:
                raise OutputExistsError(f"{target} appeared while writing; not overwritten")
            if target.is_dir() and not item.is_dir():
                raise OutputExistsError(f"{target} is a folder; not replaced by a file")
            os.replace(item, target)
            moved.append(item.name)
        if force:
            for pattern in stale:
                for old in path.glob(pattern):
                    if old.is_file() and old.name not in moved:
                        old.unlink()
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        _remove_folders(created)
        raise
    finally:
        shutil.rmtree(stage, ignore_errors=True)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised as a KeyboardInterrupt (exit status 128 + 15 = 143)."""

    exit_status = 128 + signal.SIGTERM


def raise_terminated(signum: int, frame: FrameType | None) -> None:
    """The SIGTERM handler of :func:`terminate_as_interrupt`."""
    raise Terminated


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block SIGTERM raises :class:`Terminated` (main thread only, and only where
    SIGTERM has its default action; the previous handler is restored on leaving)."""
    if threading.current_thread() is not threading.main_thread() \
            or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return
    signal.signal(signal.SIGTERM, raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


#: signal -> (the handler that raises it, the exception) for the signals the latch defers.
_DEFERRED = {signal.SIGINT: (signal.default_int_handler, KeyboardInterrupt),
             signal.SIGTERM: (raise_terminated, Terminated)}


class InterruptLatch:
    """A context manager that defers SIGINT (and SIGTERM under :func:`terminate_as_interrupt`)
    to :meth:`check` calls (main thread only; a signal whose handler is not the one of
    :data:`_DEFERRED` is left alone)."""

    def __init__(self) -> None:
        self.tripped = False
        self._exception: type[KeyboardInterrupt] = KeyboardInterrupt
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        exception = _DEFERRED[signum][1]
        if self.tripped:
            raise exception
        self.tripped = True
        self._exception = exception

    def __enter__(self) -> "InterruptLatch":
        if threading.current_thread() is threading.main_thread():
            for signum, (handler, _) in _DEFERRED.items():
                previous = signal.getsignal(signum)
                if previous is handler:
                    self._previous[signum] = previous
                    signal.signal(signum, self._handler)
        return self

    def check(self) -> None:
        """Raises KeyboardInterrupt (Terminated for SIGTERM) if a signal came since the block
        started."""
        if self.tripped:
            raise self._exception

    def __exit__(self, exc_type, exc, tb) -> bool:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()
        if exc_type is None:
            self.check()
        return False
