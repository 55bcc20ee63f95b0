"""What a user waits for: the wall time of fresh ``drake-jointest`` processes and the peak memory
of ``estimate`` on a long log.

Each command runs once as a warm-up (it fills the compiled-kernel cache of this install, see
:mod:`drake_jointest.jit`), then ``repeats`` times timed (3; 1 with ``quick``): what every later
command of a user costs is the median (a single run moved by 0.3 s and more with what else the
machine ran; every run's time and the load average are in the result). ``estimate`` also runs
on a long log (120 s; 30 s with ``quick``) in a process that
reports its own peak resident memory, and on the 5.5 s log, so the growth per sample is the
difference over the extra samples. The peak is the process's own high-water mark (``VmHWM``):
``getrusage``'s ``ru_maxrss``, read before, survives ``exec`` on Linux and so reported the
bench process's own size (770 MB after the in-process benches, on every log length) instead.
Run: ``python -m drake_jointest.benchmarks.bench_cold [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Runs the CLI in this process and prints its peak resident memory (MB) on the last line:
#: the high-water mark of this process's own memory map (``ru_maxrss`` keeps the parent's
#: across ``exec``; elsewhere than Linux it is the only figure).
_WITH_PEAK_RSS = (
    "import resource, sys\n"
    "from drake_jointest.cli import main\n"
    "try:\n"
    "    code = main(sys.argv[1:])\n"
    "except SystemExit as e:\n"
    "    code = e.code or 0\n"
    "try:\n"
    "    with open('/proc/self/status') as f:\n"
    "        peak = next(float(l.split()[1]) for l in f if l.startswith('VmHWM:')) / 1024.0\n"
    "except (OSError, StopIteration):\n"
    "    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0\n"
    "print(peak)\n"
    "sys.exit(code)\n")


def _cli(*args: str, cwd: Path) -> tuple[float, float]:
    """(wall seconds, peak RSS in MB) of one fresh ``drake-jointest ARGS`` process."""
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _WITH_PEAK_RSS, *args], cwd=cwd, text=True,
                         capture_output=True, env={**os.environ, "MPLBACKEND": "Agg"})
    wall = time.perf_counter() - start
    if out.returncode != 0:
        raise RuntimeError(f"drake-jointest {' '.join(args)} failed: {out.stderr[-600:]}")
    return wall, float(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False, *, repeats: int | None = None) -> dict:
    long_s = 30.0 if quick else 120.0
    repeats = (1 if quick else 3) if repeats is None else int(repeats)
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats!r}")
    runs: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="jointest_bench_") as tmp:
        folder = Path(tmp)

        def timed(*args: str) -> tuple[float, float]:
            _cli(*args, "--force", cwd=folder)       # warm-up: fills the kernel cache
            results = [_cli(*args, "--force", cwd=folder) for _ in range(repeats)]
            runs[args[0]] = [wall for wall, _ in results]
            return statistics.median(runs[args[0]]), results[-1][1]

        load_before = os.getloadavg()
        simulate_s, _ = timed("simulate", "--out", "log.npz", "--quiet")
        estimate_s, short_mb = timed("estimate", "--log", "log.npz", "--out", "est.npz",
                                     "--quiet")
        demo_s, _ = timed("demo", "--out", "demo", "--quiet")
        load_after = os.getloadavg()
        _cli("simulate", "--out", "long.npz", "--duration", str(long_s), "--quiet",
             cwd=folder)
        _, long_mb = _cli("estimate", "--log", "long.npz", "--out", "long_est.npz", "--quiet",
                          cwd=folder)
    extra_samples = (long_s - 5.512) * 1000.0
    return {"cold_simulate_seconds": simulate_s, "cold_estimate_seconds": estimate_s,
            "cold_demo_seconds": demo_s, "cold_runs_seconds": runs,
            "cold_load_average_1min": [load_before[0], load_after[0]],
            "estimate_peak_rss_mb": long_mb,
            "estimate_peak_rss_mb_short_log": short_mb, "long_log_s": long_s,
            "estimate_rss_kb_per_sample": 1024.0 * (long_mb - short_mb) / extra_samples,
            "peak_rss_source": "VmHWM of the command's own process (before: ru_maxrss, which "
                               "reported the bench process's size)"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed runs per command, after the warm-up (default 3; 1 quick)")
    args = parser.parse_args()
    print(json.dumps(run(args.quick, repeats=args.repeats), indent=2))


if __name__ == "__main__":
    main()
