"""Return curves in the paper's style: raw curves faint, smoothed curves opaque, a dashed
vertical line where pretraining ends and a dashed horizontal line at the expert's return."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np


def read_log(run_dir) -> list[dict]:
    path = Path(run_dir) / "log.csv"
    if not path.exists():
        raise FileNotFoundError(f"{run_dir} has no log.csv")
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def curve(rows, x="sim_steps", y="eval_return"):
    pts = [(float(r[x]), float(r[y])) for r in rows if r.get(y) not in (None, "", "nan")]
    if not pts:
        return np.zeros(0), np.zeros(0)
    a = np.asarray(pts)
    return a[:, 0], a[:, 1]


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (the paper's "sliding windows"), same length as ``y``."""
    if window <= 1 or len(y) == 0:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    out = np.empty_like(y, dtype=float)
    for i in range(len(y)):
        lo = max(0, i + 1 - window)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def pretrain_end(rows, manifest: dict | None) -> float | None:
    """Simulation step at which pretraining stopped, if the run pretrained."""
    if not manifest or not manifest.get("demos"):
        return None
    n = float(manifest.get("hyper", {}).get("pretrain_updates", 0))
    for r in rows:
        if float(r.get("train_steps", 0)) >= n > 0:
            return float(r["sim_steps"])
    return None


def plot_runs(run_dirs, out, *, title: str = "", labels=None, window: int = 5):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    expert = None
    for i, d in enumerate(run_dirs):
        rows = read_log(d)
        mpath = Path(d) / "manifest.json"
        manifest = json.loads(mpath.read_text()) if mpath.exists() else {}
        x, y = curve(rows)
        label = labels[i] if labels else ("pretrained" if manifest.get("demos") else "baseline")
        color = f"C{i}"
        ax.plot(x, y, color=color, alpha=0.3)
        ax.plot(x, smooth(y, window), color=color, label=label)
        end = pretrain_end(rows, manifest)
        if end is not None:
            ax.axvline(end, color="black", linestyle="--", linewidth=1)
        ret = (manifest.get("demos") or {}).get("returns") or {}
        if "mean" in ret:
            expert = ret["mean"]
    if expert is not None:
        ax.axhline(expert, color="saddlebrown", linestyle="--", linewidth=1, label="expert")
    ax.set_xlabel("simulation steps")
    ax.set_ylabel("evaluation return")
    if title:
        ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
