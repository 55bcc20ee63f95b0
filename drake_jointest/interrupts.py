"""Ctrl-C that is never lost inside Drake's C++ code.

Python raises KeyboardInterrupt in the first Python code that runs after the signal. Inside a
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
import signal
import threading
from types import FrameType
from typing import Any, Iterator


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
