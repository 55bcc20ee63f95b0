"""Monte-Carlo sweeps on Dask: Table I over randomized robots and a grid of settings.

:func:`run_sweep` expands a :class:`~drake_jointest.experiments.sweep_spec.SweepSpec` into
tasks (robots × grid points, :func:`~drake_jointest.experiments.sweep_spec.plan_tasks`),
submits those not yet on disk to ``dask.distributed`` — a ``LocalCluster`` of single-threaded
worker processes, or the scheduler at ``scheduler`` — and writes into ``out``:

* ``tasks/<key>.json``: each task's record, written atomically by the client as the task
  finishes (a killed worker leaves nothing half-written); the same call on the same ``out``
  resumes, skipping the tasks whose record is there without an error;
* ``results.csv``: one row per task and method (:data:`RESULT_COLUMNS` around the grid keys);
* ``summary.json``: per method and metric the median, quartiles and the fraction of tasks on
  which the method beats Motor (overall, and per grid point for a grid); tasks, failed, wall
  time;
* ``ratios_boxplot.png`` and, for a grid, ``ratio_vs_<key>.png`` per grid key.

A task that raises is recorded with its one-line error and the sweep goes on; it is run again
by the next call. A worker that dies during a task (the nanny restarts it) loses that task to
the scheduler, which runs it again elsewhere (up to ``distributed.scheduler.allowed-failures``
times, then the task is recorded as failed with ``KilledWorker``); each future yields one
result, so nothing is lost or duplicated.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import json
import logging
import os
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Optional

from drake_jointest.config import dump_config
from drake_jointest.experiments.report import to_json
from drake_jointest.experiments.sweep_results import (
    result_rows,
    results_csv,
    summarize,
    write_figures,
)
from drake_jointest.experiments.sweep_spec import SweepSpec, TaskSpec, plan_tasks
from drake_jointest.experiments.sweep_tasks import DEFAULT_TASK, execute, one_line_error
from drake_jointest.fileio import OutputExistsError, write_text_atomic
from drake_jointest.validation import ConfigError

#: The Dask key of a task is this prefix and the task's key.
DASK_KEY_PREFIX = "jointest-sweep-"


@dc.dataclass
class SweepOutcome:
    """What one call of :func:`run_sweep` did."""

    out: Path
    total: int
    #: Tasks whose record was already on disk (not run again).
    skipped: int
    #: Tasks run by this call.
    ran: int
    #: Tasks whose record is an error (after this call).
    failed: int
    wall_time_s: float
    summary: dict


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run_sweep(spec: SweepSpec, *, base_dir: str | os.PathLike, out: str | os.PathLike,
              workers: Optional[int] = None, scheduler: Optional[str] = None,
              retries: int = 1, say: Optional[Callable[[str], None]] = None,
              _task: str = DEFAULT_TASK) -> SweepOutcome:
    """Runs the tasks of ``spec`` not yet recorded in ``out`` and writes the outputs (module
    docstring). ``base_dir`` is the folder the spec's relative paths are in; ``workers``
    processes (default: one per core) unless ``scheduler`` (``tcp://host:8786``) names a
    running cluster; ``retries`` re-runs a task whose worker-side call raises outside the
    task itself. ``_task`` (``module:function``, importable on the workers) replaces the task
    function, for tests only."""
    say = say or (lambda message: None)
    start = time.perf_counter()
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers!r}")
    tasks = plan_tasks(spec, base_dir=Path(base_dir))
    out = _prepare_out(Path(out))
    tasks_dir = out / "tasks"
    write_text_atomic(out / "spec.yaml", dump_config(spec), force=True)
    todo = [t for t in tasks if not _finished(tasks_dir / f"{t.key}.json")]
    skipped = len(tasks) - len(todo)
    say(f"{len(tasks)} tasks ({spec.robots} robots x {len(tasks) // spec.robots} grid points)"
        + (f", {skipped} already done in {tasks_dir}" if skipped else ""))
    if todo:
        with _dask_client(workers=workers, scheduler=scheduler, say=say) as client:
            _run_tasks(client, todo, tasks_dir=tasks_dir, retries=retries, task_name=_task,
                       total=len(tasks), already=skipped, say=say)
    records = {t.key: json.loads((tasks_dir / f"{t.key}.json").read_text()) for t in tasks}
    wall = time.perf_counter() - start
    rows = result_rows(spec, tasks, records)
    write_text_atomic(out / "results.csv", results_csv(spec, rows), force=True)
    summary = summarize(spec, tasks, records, rows, wall_time_s=wall)
    write_text_atomic(out / "summary.json", to_json(summary), force=True)
    write_figures(out, spec, rows)
    failed = summary["failed"]
    say(f"done: {summary['finished']} of {len(tasks)} tasks finished, {failed} failed, "
        f"{wall:.1f} s; {out / 'summary.json'}")
    return SweepOutcome(out=out, total=len(tasks), skipped=skipped, ran=len(todo),
                        failed=failed, wall_time_s=wall, summary=summary)


def _prepare_out(out: Path) -> Path:
    """``out`` created, or an existing sweep folder (resumed); a non-empty folder that holds
    no sweep is refused."""
    if out.exists():
        if not out.is_dir():
            raise OutputExistsError(f"{out} exists and is not a folder")
        if any(out.iterdir()) and not (out / "tasks").is_dir():
            raise OutputExistsError(f"{out} is not empty and holds no sweep (no tasks/ "
                                    "folder); choose another --out")
    (out / "tasks").mkdir(parents=True, exist_ok=True)
    return out


def _finished(path: Path) -> bool:
    """Whether ``path`` holds a task record without an error (a failed task runs again)."""
    if not path.is_file():
        return False
    try:
        return "error" not in json.loads(path.read_text())
    except (OSError, ValueError):
        return False


@contextlib.contextmanager
def _dask_client(*, workers: Optional[int], scheduler: Optional[str],
                 say: Callable[[str], None]) -> Iterator:
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout="30s")
        except (OSError, TimeoutError) as e:
            raise ConfigError(f"--scheduler {scheduler!r}: cannot connect ({e})") from None
        with client:
            say(f"connected to {scheduler}: "
                f"{len(client.scheduler_info().get('workers', {}))} workers")
            yield client
        return
    n = workers or default_workers()
    say(f"starting a local Dask cluster: {n} worker processes, 1 thread each")
    with warnings.catch_warnings():
        # No dashboard; the scheduler's small HTTP server takes a free port when 8787 is
        # taken (by another cluster), which is no news to the user.
        warnings.filterwarnings("ignore", message="Port .* is already in use")
        # Errors only: a worker that outlives the 4 s close timeout is killed with a warning.
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
    with cluster, Client(cluster) as client:
        yield client


def _run_tasks(client, todo: Sequence[TaskSpec], *, tasks_dir: Path, retries: int,
               task_name: str, total: int, already: int, say: Callable[[str], None]) -> None:
    """Submits ``todo`` and writes each record as its future completes, with progress."""
    from dask.distributed import as_completed

    by_key = {DASK_KEY_PREFIX + t.key: t for t in todo}
    futures = [client.submit(execute, t.as_json(), task_name, key=DASK_KEY_PREFIX + t.key,
                             retries=retries) for t in todo]
    start = time.perf_counter()
    first = None  # when the first task finished: a new worker's start-up stays out of the ETA
    done = failed = 0
    for future in as_completed(futures):
        task = by_key[future.key]
        if future.status == "finished":
            record = future.result()
        else:  # lost by the cluster: killed its workers too often, or cancelled
            try:
                error = one_line_error(future.exception())
            except Exception as e:  # noqa: BLE001 - a cancelled future raises here
                error = one_line_error(e)
            record = {"error": error}
        future.release()
        record = {"key": task.key, "robot": task.robot, "seed": task.seed,
                  "params": task.params, **record, "task": task.as_json()}
        write_text_atomic(tasks_dir / f"{task.key}.json", to_json(record), force=True)
        done += 1
        if "error" in record:
            failed += 1
            say(f"task robot {task.robot} {task.params or ''} failed: {record['error']}")
        now = time.perf_counter()
        elapsed = now - start
        first = now if first is None else first
        per_task = (now - first) / (done - 1) if done > 1 else elapsed
        eta = per_task * (len(todo) - done)
        say(f"{already + done}/{total} tasks done, {failed} failed, elapsed "
            f"{_clock(elapsed)}, ETA {_clock(eta)}")


def _clock(seconds: float) -> str:
    seconds = round(seconds)
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"
