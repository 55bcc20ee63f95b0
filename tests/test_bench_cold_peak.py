"""Issue 16: the bench's peak memory of a fresh command is that command's own, not the bench
process's (Linux keeps ``ru_maxrss`` across ``exec``, so a child reported at least the size of
the process that started it)."""

import sys

import pytest

from drake_jointest.benchmarks import bench_cold


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is Linux's")
def test_fresh_command_peak_is_its_own(tmp_path):
    ballast = bytearray(300 << 20)
    for i in range(0, len(ballast), 4096):  # resident, not only reserved
        ballast[i] = 1
    _, child_mb = bench_cold._cli("--version", cwd=tmp_path)
    with open("/proc/self/status") as f:
        parent_mb = next(float(line.split()[1]) for line in f
                         if line.startswith("VmRSS:")) / 1024.0
    assert parent_mb > 300
    # What importing the CLI costs (numpy, the bottom layer): far below the parent's size.
    assert 5 < child_mb < parent_mb - 250, (child_mb, parent_mb)
    del ballast
