"""Figures in the style of the papers' figures, written as PNG (atomically).

Every function takes plain arrays, so the same figures serve the demo, ``evaluate`` and the
scripts. Colours are fixed per method so that figures compare at a glance.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: the demo runs on machines without a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drake_jointest.fileio import atomic_output  # noqa: E402

METHOD_STYLE = {
    "Reference": dict(color="0.6", linestyle=":", linewidth=1.2),
    "True": dict(color="k", linestyle="-", linewidth=1.4),
    "Motor": dict(color="tab:red", linestyle="--", linewidth=1.1),
    "InvKine": dict(color="tab:orange", linestyle="-", linewidth=0.9, alpha=0.8),
    "KKF-Online": dict(color="tab:green", linestyle="-", linewidth=1.0),
    "KKF-Offline": dict(color="tab:blue", linestyle="-", linewidth=1.2),
    "EKF": dict(color="tab:blue", linestyle="-", linewidth=1.2),
    "UKF": dict(color="tab:purple", linestyle="-", linewidth=1.0),
    "GYRO": dict(color="tab:red", linestyle="--", linewidth=1.0),
    "EKF+Motor": dict(color="tab:purple", linestyle="-", linewidth=1.1),
    "EKF+Motor+EE": dict(color="tab:brown", linestyle=":", linewidth=1.1),
    "ACC": dict(color="tab:orange", linestyle="-", linewidth=0.8, alpha=0.8),
}


def style(method: str) -> dict:
    """Line style of a method; ``-Unc`` variants are dashed versions of their base method."""
    if method.endswith("-Unc"):
        s = dict(METHOD_STYLE.get(method[:-4], {}))
        s["linestyle"] = "-."
        return s
    return dict(METHOD_STYLE.get(method, {}))


def save_figure(fig: plt.Figure, path: str | os.PathLike, *, force: bool = False) -> Path:
    """Saves ``fig`` as PNG atomically and closes it."""
    with atomic_output(path, force=force, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format="png")
    plt.close(fig)
    return Path(path)


def plot_tcp_path_yz(paths: Mapping[str, np.ndarray], *, title: str = "") -> plt.Figure:
    """Fig. 4 of paper 1: TCP path in the base Y-Z plane, one (T, 3) array per curve [m]."""
    fig, ax = plt.subplots(figsize=(6, 6))
    for name, p in paths.items():
        ax.plot(1e3 * p[:, 1], 1e3 * p[:, 2], label=name, **style(name))
    ax.set_xlabel("Y [mm]")
    ax.set_ylabel("Z [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title or "TCP path in the Y-Z plane")
    return fig


def plot_joint_errors(t: np.ndarray, errors: Mapping[str, np.ndarray], *, ylabel: str,
                      joints: Sequence[int] | None = None, title: str = "",
                      scale: float = 1.0) -> plt.Figure:
    """Fig. 5/6 of paper 1: absolute joint errors versus time, one subplot per joint.

    ``errors[method]`` is (T, n); ``joints`` picks the (0-based) joints to show.
    """
    n = next(iter(errors.values())).shape[1]
    joints = list(range(n)) if joints is None else list(joints)
    cols = 2 if len(joints) > 1 else 1
    rows = int(np.ceil(len(joints) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 2.2 * rows), sharex=True,
                             squeeze=False)
    for ax, j in zip(axes.flat, joints):
        for name, e in errors.items():
            ax.plot(t, scale * np.abs(e[:, j]), label=name, **style(name))
        ax.set_title(f"Joint {j + 1}", fontsize=9)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.grid(True, alpha=0.3)
    for ax in axes.flat[len(joints):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    axes.flat[0].legend(fontsize=7, loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_tcp_axes(t: np.ndarray, positions: Mapping[str, np.ndarray], *,
                  axes_index: Sequence[int] = (1, 2), title: str = "") -> plt.Figure:
    """Fig. 7 of paper 1: TCP Y and Z versus time (e.g. while coming to a stop) [mm]."""
    labels = "XYZ"
    fig, axes = plt.subplots(len(axes_index), 1, figsize=(7, 2.6 * len(axes_index)),
                             sharex=True, squeeze=False)
    for ax, k in zip(axes[:, 0], axes_index):
        for name, p in positions.items():
            ax.plot(t, 1e3 * p[:, k], label=name, **style(name))
        ax.set_ylabel(f"{labels[k]} [mm]")
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_error_norms(t: np.ndarray, norms: Mapping[str, Mapping[str, np.ndarray]], *,
                     title: str = "") -> plt.Figure:
    """Fig. 8 of paper 1: TCP position/velocity/acceleration error norms versus time.

    ``norms[quantity][method]`` is (T,), quantity in ("pos_mm", "vel_mm_s", "acc_mm_s2").
    """
    ylabels = {"pos_mm": "position error [mm]", "vel_mm_s": "velocity error [mm/s]",
               "acc_mm_s2": "acceleration error [mm/s²]"}
    fig, axes = plt.subplots(len(norms), 1, figsize=(7, 2.4 * len(norms)), sharex=True,
                             squeeze=False)
    for ax, (quantity, per_method) in zip(axes[:, 0], norms.items()):
        for name, e in per_method.items():
            ax.plot(t, e, label=name, **style(name))
        ax.set_ylabel(ylabels.get(quantity, quantity), fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_series(t: np.ndarray, series: Mapping[str, np.ndarray], *, ylabel: str,
                title: str = "", logy: bool = False) -> plt.Figure:
    """A generic time-series figure (one array (T,) or (T, k) per label)."""
    fig, ax = plt.subplots(figsize=(7, 3))
    for name, y in series.items():
        ax.plot(t, y, label=name, **style(name))
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return fig
