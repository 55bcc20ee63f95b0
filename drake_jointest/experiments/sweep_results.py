"""The results of a sweep: results.csv, summary.json, the figures (from the task records).

Every function here reads the task records (``tasks/<key>.json``, as
:func:`~drake_jointest.experiments.sweep.run_sweep` writes them) and nothing else, so the
outputs can be rebuilt from the records alone.
"""

from __future__ import annotations

import csv
import io
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from drake_jointest.experiments import plotting
from drake_jointest.experiments.sweep_spec import SweepSpec, TaskSpec

#: Table I's three quantities: (ratio column, absolute column, report.json key).
METRICS = (("tcp_pos_ratio", "tcp_pos_mm", "pos_mm"),
           ("tcp_vel_ratio", "tcp_vel_mm_s", "vel_mm_s"),
           ("tcp_acc_ratio", "tcp_acc_mm_s2", "acc_mm_s2"))
RATIO_COLUMNS = tuple(m[0] for m in METRICS)
ABSOLUTE_COLUMNS = tuple(m[1] for m in METRICS)
#: results.csv: these, with the grid keys (dotted paths) between ``method`` and the metrics.
RESULT_COLUMNS = ("robot", "seed", "method") + RATIO_COLUMNS + ABSOLUTE_COLUMNS

def result_rows(spec: SweepSpec, tasks: Sequence[TaskSpec], records: dict) -> list[dict]:
    """One row per finished task and method, in task order then ``spec.run_methods`` order;
    a metric a method lacks (or a diverged one) is None; ``_task`` is the task's key."""
    rows = []
    for task in tasks:
        record = records[task.key]
        if "error" in record:
            continue
        for method in spec.run_methods:
            rms = record["tcp_rms"].get(method, {})
            ratio = record["tcp_rms_ratio_to_motor"].get(method, {})
            row = {"_task": task.key, "robot": task.robot, "seed": task.seed, "method": method,
                   **task.params}
            for ratio_col, abs_col, key in METRICS:
                row[ratio_col] = ratio.get(key)
                row[abs_col] = rms.get(key)
            rows.append(row)
    return rows


def results_csv(spec: SweepSpec, rows: Sequence[dict]) -> str:
    """results.csv text: ``robot, seed, method``, the grid keys, the ratios, the absolute
    errors; numbers at full precision, a missing value empty."""
    columns = list(RESULT_COLUMNS[:3]) + list(spec.grid) + list(RESULT_COLUMNS[3:])
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({c: "" if row[c] is None else row[c] for c in columns})
    return buffer.getvalue()


def method_statistics(rows: Sequence[dict], methods: Sequence[str]) -> dict:
    """Per method and metric (the ratio and absolute columns): median, quartiles, min, max
    over the tasks with a finite value, and ``beats_motor_fraction``, the fraction of tasks
    on which the method's value is below Motor's in the same task (a diverged method does not
    beat Motor)."""
    motor = {r["_task"]: r for r in rows if r["method"] == "Motor"}
    stats = {}
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        stats[method] = {}
        for column in RATIO_COLUMNS + ABSOLUTE_COLUMNS:
            values = np.array([_number(r[column]) for r in mine], dtype=float)
            ref = np.array([_number(motor[r["_task"]][column]) for r in mine], dtype=float)
            finite = values[np.isfinite(values)]
            entry = {"n": int(values.size), "n_nonfinite": int(values.size - finite.size)}
            if finite.size:
                q1, median, q3 = np.percentile(finite, [25, 50, 75])
                entry.update(median=float(median), q1=float(q1), q3=float(q3),
                             min=float(finite.min()), max=float(finite.max()))
            if values.size:
                with np.errstate(invalid="ignore"):
                    beats = np.isfinite(values) & np.isfinite(ref) & (values < ref)
                entry["beats_motor_fraction"] = float(beats.mean())
            stats[method][column] = entry
    return stats


def _number(x) -> float:
    return math.nan if x is None else float(x)


def summarize(spec: SweepSpec, tasks: Sequence[TaskSpec], records: dict,
              rows: Sequence[dict], *, wall_time_s: float) -> dict:
    """summary.json content (module docstring)."""
    failures = [{"robot": t.robot, "seed": t.seed, "params": t.params, "key": t.key,
                 "error": records[t.key]["error"]} for t in tasks if "error" in records[t.key]]
    summary = {
        "scenario": spec.scenario, "robots": spec.robots, "seed": spec.seed,
        "methods": list(spec.run_methods), "grid": dict(spec.grid),
        "tasks": len(tasks), "finished": len(tasks) - len(failures), "failed": len(failures),
        "wall_time_s": wall_time_s,
        "compute_time_s": float(sum(records[t.key].get("compute_time_s", 0.0) for t in tasks)),
        "statistics": method_statistics(rows, spec.run_methods),
        "failures": failures,
    }
    if spec.grid:
        points = []
        seen = []
        for t in tasks:
            if t.params not in seen:
                seen.append(t.params)
        for params in seen:
            mine = [r for r in rows if all(r[k] == v for k, v in params.items())]
            points.append({"params": params,
                           "statistics": method_statistics(mine, spec.run_methods)})
        summary["grid_points"] = points
    return summary


def summary_markdown(summary: dict) -> str:
    """The overall statistics of the ratios as a Markdown table: median [q1, q3] and the
    fraction of tasks on which each method beats Motor."""
    lines = ["| method | pos. ratio | vel. ratio | acc. ratio | beats Motor (pos / vel / acc) |",
             "|---|---|---|---|---|"]
    for method, stats in summary["statistics"].items():
        if method == "Motor":
            continue
        cells = []
        for column in RATIO_COLUMNS:
            s = stats[column]
            cells.append(f"{s['median']:.2f} [{s['q1']:.2f}, {s['q3']:.2f}]" if "median" in s
                         else "—")
        beats = " / ".join(f"{100 * stats[c].get('beats_motor_fraction', 0.0):.0f} %"
                           for c in RATIO_COLUMNS)
        lines.append(f"| {method} | " + " | ".join(cells) + f" | {beats} |")
    return "\n".join(lines)


def write_figures(out: Path, spec: SweepSpec, rows: Sequence[dict]) -> list[str]:
    """The box plots of the ratios per method and, per grid key, the ratios against it;
    returns the file names."""
    methods = [m for m in spec.run_methods if m != "Motor"]
    if not rows or not methods:
        return []
    files = ["ratios_boxplot.png"]
    plotting.save_figure(plot_ratio_boxes(rows, methods), out / files[0], force=True)
    for key in spec.grid:
        name = "ratio_vs_" + re.sub(r"[^A-Za-z0-9_]+", "_", key).strip("_") + ".png"
        plotting.save_figure(plot_ratio_against(rows, methods, key=key), out / name, force=True)
        files.append(name)
    return files


def plot_ratio_boxes(rows: Sequence[dict], methods: Sequence[str]):
    """One panel per Table I quantity: a box per method of its ratio to Motor over the
    tasks (log scale; below the line at 1 the method beats Motor)."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(RATIO_COLUMNS), figsize=(4.2 * len(RATIO_COLUMNS), 4.2),
                             squeeze=False)
    for ax, column in zip(axes[0], RATIO_COLUMNS):
        data = [_finite([r[column] for r in rows if r["method"] == m]) for m in methods]
        ax.boxplot(data, whis=(5, 95), showfliers=True)
        ax.set_xticks(range(1, len(methods) + 1), methods, rotation=35, ha="right", fontsize=8)
        ax.axhline(1.0, color="tab:red", linestyle="--", linewidth=1.0)
        if all(d.size and (d > 0).all() for d in data):
            ax.set_yscale("log")
        ax.set_title(column.replace("_", " "), fontsize=9)
        ax.grid(True, alpha=0.3, which="both")
    axes[0, 0].set_ylabel("TCP RMS at the stop / Motor's")
    fig.suptitle(f"Ratios to Motor over {len({(r['robot'], r['seed']) for r in rows})} robots "
                 "(whiskers 5-95 %)")
    fig.tight_layout()
    return fig


def plot_ratio_against(rows: Sequence[dict], methods: Sequence[str], *, key: str):
    """One panel per quantity: each method's median ratio (and its quartiles as a band)
    against the values of grid key ``key``."""
    import matplotlib.pyplot as plt

    values = sorted({r[key] for r in rows})
    fig, axes = plt.subplots(1, len(RATIO_COLUMNS), figsize=(4.2 * len(RATIO_COLUMNS), 3.8),
                             squeeze=False)
    for ax, column in zip(axes[0], RATIO_COLUMNS):
        for method in methods:
            q = np.array([np.percentile(d, [25, 50, 75]) if d.size else [np.nan] * 3
                          for d in (_finite([r[column] for r in rows
                                             if r["method"] == method and r[key] == v])
                                    for v in values)])
            line, = ax.plot(values, q[:, 1], marker="o", label=method,
                            **{k: v for k, v in plotting.style(method).items()
                               if k in ("color", "linestyle")})
            ax.fill_between(values, q[:, 0], q[:, 2], color=line.get_color(), alpha=0.15)
        ax.axhline(1.0, color="k", linestyle=":", linewidth=0.8)
        ax.set_xlabel(key.rsplit(".", 1)[-1], fontsize=8)
        ax.set_title(column.replace("_", " "), fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("median ratio to Motor (band: quartiles)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(key, fontsize=9)
    fig.tight_layout()
    return fig


def _finite(values: Sequence) -> np.ndarray:
    x = np.array([_number(v) for v in values], dtype=float)
    return x[np.isfinite(x)]
