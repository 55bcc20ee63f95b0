"""§5.1-5.2 of Wang, Chen & Tomizuka (2013): FOL versus unscented transform through h.

    python scripts/ut_study.py --out DIR [--force] [--seed N] [--samples 10000]

Writes DIR/ut_study.json (means, covariances, distances to the sample statistics, RMS of the
conditional-mean residuals per case) and PNG figures like Fig. 7-13.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from drake_jointest.cli import run_script
from drake_jointest.fileio import atomic_output, check_output_dir, write_text_atomic  # noqa: E402
from drake_jointest.kinematics.unscented import PAPER_CASES, ut_study  # noqa: E402


def _save(fig, path: Path, force: bool) -> None:
    with atomic_output(path, force=force, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def _ellipse(mean, cov, i, j):
    """The 2-D section (axes i, j) of the ellipsoid of eq. (24)."""
    c = cov[np.ix_([i, j], [i, j])]
    vals, vecs = np.linalg.eigh(c)
    s = np.linspace(0, 2 * np.pi, 200)
    pts = vecs @ (np.sqrt(np.maximum(vals, 0))[:, None] * np.vstack([np.cos(s), np.sin(s)]))
    return mean[i] + pts[0], mean[j] + pts[1]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--force", action="store_true")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--samples", type=int, default=10_000)
    args = parser.parse_args(argv)
    out = check_output_dir(args.out, force=args.force)
    base = ut_study(seed=args.seed, num_samples=args.samples)
    Y = base["Y"]
    report = {"samples": args.samples, "seed": args.seed, "posterior": {}, "cases": []}
    for name in ("sample", "FOL", "UT"):
        m = base[name]
        report["posterior"][name] = {"mean": m["mean"].tolist(), "cov": m["cov"].tolist()}
        if name != "sample":
            report["posterior"][name]["mean_error"] = float(
                np.linalg.norm(m["mean"] - base["sample"]["mean"]))
            report["posterior"][name]["cov_error_fro"] = float(
                np.linalg.norm(m["cov"] - base["sample"]["cov"]))
    labels = ["a_x", "a_y", "a_z"]
    for fig_no, (i, j) in ((7, (0, 2)), (9, (0, 1))):       # Fig. 7 (means), Fig. 9 (x-y)
        fig, ax = plt.subplots(figsize=(6, 5))
        ax.plot(Y[:, i], Y[:, j], ".", ms=1, color="0.6", label="samples of Y")
        for name, color in (("sample", "k"), ("FOL", "r"), ("UT", "b")):
            m = base[name]
            ax.plot(m["mean"][i], m["mean"][j], "o", color=color, label=f"{name} mean")
            ax.plot(*_ellipse(m["mean"], m["cov"], i, j), color=color)   # Fig. 8: eq. (24)
        ax.set_xlabel(labels[i])
        ax.set_ylabel(labels[j])
        ax.legend(fontsize=8)
        _save(fig, out / f"fig{fig_no}_posterior_{labels[i]}_{labels[j]}.png", args.force)
    for k, case in enumerate(PAPER_CASES):                   # Fig. 10-13
        r = ut_study(seed=args.seed, num_samples=args.samples, x_hat=case)
        entry = {"x_hat": list(case)}
        fig, ax = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
        for name, color in (("FOL", "r"), ("UT", "b")):
            res = r[name]["residuals"]
            entry[f"{name}_residual_rms"] = np.sqrt(np.mean(res ** 2, axis=0)).tolist()
            for d, lab in enumerate(("theta", "theta_dot", "theta_ddot")):
                ax[d].plot(res[:, d], ".", ms=1, color=color, label=name)
                ax[d].set_ylabel(lab)
        ax[0].legend()
        ax[-1].set_xlabel("sample")
        _save(fig, out / f"fig{10 + k}_conditional_mean_case{k + 1}.png", args.force)
        report["cases"].append(entry)
    write_text_atomic(out / "ut_study.json", json.dumps(report, indent=2) + "\n",
                      force=args.force)
    print(json.dumps(report["posterior"]["FOL"]["mean_error"]),
          json.dumps(report["posterior"]["UT"]["mean_error"]))
    return 0


if __name__ == "__main__":
    sys.exit(run_script("ut_study.py", main))
