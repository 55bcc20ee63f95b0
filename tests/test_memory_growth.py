"""Memory that grows gently with the log: the playback's heap per sample, counted by the C
allocator (glibc's mallinfo2: the bytes in use, which also sees Drake's C++ storage that
tracemalloc cannot), not RSS or wall time."""

import ctypes
import ctypes.util
import gc

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_jointest.logs.format import Log
from drake_jointest.logs.playback import LogPlayback, playback_bytes_per_sample

WIDTHS = {"motor_position": 6, "motor_torque": 6, "ee_accel": 3}  # the estimator's inputs


class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks",
        "fordblks", "keepcost")]


def _heap_function():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        function = libc.mallinfo2
    except (OSError, AttributeError):
        return None
    function.restype = _MallInfo2
    return function


_MALLINFO2 = _heap_function()
needs_mallinfo2 = pytest.mark.skipif(_MALLINFO2 is None, reason="needs glibc >= 2.33")


def heap_in_use() -> int:
    """Bytes the C allocator has handed out and not taken back (small blocks and mmaps)."""
    gc.collect()
    info = _MALLINFO2()
    return int(info.uordblks + info.hblkhd)


def make_log(num_samples: int) -> Log:
    rng = np.random.default_rng(num_samples)
    t = np.arange(num_samples) * 1e-3
    return Log(t=t, channels={name: rng.normal(size=(num_samples, w))
                              for name, w in WIDTHS.items()})


def playback_heap(num_samples: int) -> tuple[int, LogPlayback]:
    """(heap bytes a LogPlayback of ``num_samples`` holds after construction, the playback)."""
    log = make_log(num_samples)
    before = heap_in_use()
    playback = LogPlayback(log=log)
    return heap_in_use() - before, playback


@needs_mallinfo2
def test_playback_holds_about_its_samples_and_no_more():
    """The growth per sample between a short and a long log: at least the values themselves
    (so the count sees the C++ storage) and at most the documented per-sample cost with
    margin, well under the 1 KB per sample target (a PiecewisePolynomial ZOH held ~2.8 KB)."""
    width = sum(WIDTHS.values())
    playback_heap(100)  # one-off allocations of the first playback (Drake's, numpy's)
    short, p_short = playback_heap(2000)
    long, p_long = playback_heap(22000)
    per_sample = (long - short) / 20000
    assert 8 * width <= per_sample <= 1.5 * playback_bytes_per_sample(width)
    assert per_sample < 1024
    # Linear in the length: a third size lands on the same line.
    middle, p_middle = playback_heap(12000)
    assert abs((middle - short) / 10000 - per_sample) < 0.15 * per_sample
    del p_short, p_long, p_middle


def test_replayed_values_of_a_long_log_are_the_log():
    """The compact storage loses nothing: every sample of a 20 000-sample log comes back."""
    log = make_log(20000)
    builder = DiagramBuilder()
    playback = builder.AddSystem(LogPlayback(log=log, channels=["ee_accel"]))
    sink = LogVectorOutput(playback.GetOutputPort("ee_accel"), builder, 1e-3)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(playback.end_time)
    data = sink.FindLog(simulator.get_context()).data().T
    np.testing.assert_array_equal(data, log.channels["ee_accel"])


@needs_mallinfo2
def test_release_frees_the_samples_and_holds_the_last_one():
    """pydrake keeps a diagram holding Python systems for the whole process (drake #22515):
    ``release`` must give the samples back (at least their values, from the heap count) and
    leave every port at the last sample."""
    log = make_log(20000)
    width = sum(WIDTHS.values())
    builder = DiagramBuilder()
    playback = builder.AddSystem(LogPlayback(log=log))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    before = heap_in_use()
    playback.release()
    freed = before - heap_in_use()
    assert freed >= 8 * width * log.t.size, freed
    for time in (0.0, 0.5 * playback.end_time, 2.0 * playback.end_time):
        context.SetTime(time)
        sub = playback.GetMyContextFromRoot(context)
        for name in WIDTHS:
            np.testing.assert_array_equal(playback.GetOutputPort(name).Eval(sub),
                                          log.channels[name][-1], err_msg=name)
