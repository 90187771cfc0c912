"""Plot a `gpu_ddpg.py fig2-deferred` result (curves.json) and the expert curves of
`gpu_ddpg.py experts-seeds`, with the mean and a 95% bootstrap band over seeds.

    python experiments/plot_deferred.py fig2 results/fig2/halfcheetah-h100-partial
    python experiments/plot_deferred.py experts results/experts/halfcheetah-gpu ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxpre.plotting import save_png  # noqa: E402
from jaxpre.stats import bootstrap_ci  # noqa: E402


def band(ax, x, y, label):
    """Mean over seeds (rows of ``y``) and its 95% percentile-bootstrap interval."""
    m = y.mean(axis=0)
    ci = np.array([bootstrap_ci(y[:, j]) for j in range(y.shape[1])])
    (line,) = ax.plot(x, m, label=f"{label} (n={len(y)})")
    ax.fill_between(x, ci[:, 0], ci[:, 1], color=line.get_color(), alpha=0.2)


def fig2(folder):
    d = json.loads((Path(folder) / "curves.json").read_text())
    s = d["seeds"]
    x = np.array([e["sim_steps"] for e in d["evals"]])
    r = np.array([e["eval_return"] for e in d["evals"]])  # [evals, runs]
    fig, ax = plt.subplots(figsize=(6, 4))
    band(ax, x, r[:, :s].T, "baseline DDPG")
    pre = d["points"][1]["pretrain_updates"]
    band(ax, x, r[:, s:].T, f"pretrained ({pre:,.0f} updates)")
    c = d["config"]
    ax.axvline(pre * c["num_envs"] / c["updates_per_step"], color="gray", ls="--", lw=1)
    ax.axhline(d["demos"]["returns"]["mean"], color="k", ls=":", lw=1, label="demonstrations")
    ax.set_xlabel("simulation steps")
    ax.set_ylabel("evaluation return (10 episodes)")
    done = "" if d["done"] else f", cut at {x[-1]:,} steps"
    ax.set_title(f"{d['env']}, {d['device']}{done}", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_png(fig, Path(folder) / "curves.png", dpi=100)
    for e in d["evals"]:
        b, p = np.array(e["eval_return"][:s]), np.array(e["eval_return"][s:])
        lo, hi = bootstrap_diff(p, b)
        print(
            f"{e['sim_steps']:>8}  base {b.mean():7.1f}  pre {p.mean():7.1f}  "
            f"diff {p.mean() - b.mean():7.1f} [{lo:7.1f}, {hi:7.1f}]"
        )


def bootstrap_diff(a, b, n_boot=2000, seed=0):
    """95% percentile-bootstrap interval of mean(a) - mean(b), seeds resampled per arm."""
    rng = np.random.default_rng(seed)
    ia = rng.integers(0, len(a), (n_boot, len(a)))
    ib = rng.integers(0, len(b), (n_boot, len(b)))
    diffs = a[ia].mean(1) - b[ib].mean(1)
    return tuple(np.percentile(diffs, [2.5, 97.5]))


def experts(folders):
    fig, axes = plt.subplots(1, len(folders), figsize=(4 * len(folders), 3.4), squeeze=False)
    for ax, f in zip(axes[0], folders, strict=True):
        d = json.loads((Path(f) / "curves.json").read_text())
        x = np.array(d["snapshot_sim_steps"])
        r = np.array(d["eval_return"])  # [snapshot, seed]
        for s in range(r.shape[1]):
            ax.plot(x, r[:, s], lw=1, label=f"seed {s}")
        k = d["kept"]
        ax.plot(x[k["snapshot"]], k["eval_return"], "k*", ms=10, label="kept")
        ax.set_title(f"{d['env']} ({d['device']})", fontsize=9)
        ax.set_xlabel("simulation steps")
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("evaluation return (10 episodes)")
    fig.tight_layout()
    out = Path(folders[0]).parent / "gpu-experts.png"
    save_png(fig, out, dpi=100)
    print(out)


if __name__ == "__main__":
    argv = sys.argv[1:]
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        raise SystemExit(0 if argv else 2)
    if argv[0] not in ("fig2", "experts") or len(argv) < 2 or (argv[0] == "fig2" and len(argv) > 2):
        raise SystemExit("usage: plot_deferred.py fig2 FOLDER | experts FOLDER [FOLDER ...]")
    if argv[0] == "fig2":
        fig2(argv[1])
    else:
        experts(argv[1:])
