"""Return curves in the paper's style: raw curves faint, smoothed curves opaque, a dashed
vertical line where pretraining ends and a dashed horizontal line at the expert's return.

DDPG runs plot ``evals.csv`` (one row per evaluation, at the simulation step of the
evaluated actor; folded and separate evaluations, the final one as a marker); logs from
before it had their returns in ``log.csv``'s ``eval_return`` column, which is read then.
"""

from __future__ import annotations

import csv
import gzip
import json
import re
from pathlib import Path

import numpy as np

from jaxpre.errors import UserError


def save_png(fig, out, dpi: int = 110) -> Path:
    """Write ``fig`` to ``out`` as a 256-colour palette PNG: the line plots in results/ have
    a few dozen colours, and the palette file is about a third of matplotlib's RGBA one
    (anti-aliased edges lose a shade or two). Written aside and renamed, so an interrupted
    call leaves the earlier figure whole. A name that does not end in ``.png`` (``.pdf``,
    ``.svg``) is written by matplotlib as it is."""
    import io

    from PIL import Image

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() != ".png":
        fig.savefig(out, dpi=dpi)
        return out
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    buf.seek(0)
    with Image.open(buf) as im:
        pal = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    tmp = out.with_name(f".{out.name}.tmp")
    pal.save(tmp, format="PNG", optimize=True)
    tmp.replace(out)
    return out


def table(d, name: str) -> Path | None:
    """``d/name``, or its gzipped copy ``d/name.gz`` (how ``results/`` keeps the large
    ``curves.csv`` tables), or None when neither exists."""
    for path in (Path(d) / name, Path(d) / f"{name}.gz"):
        if path.exists():
            return path
    return None


def read_table(path) -> list[dict]:
    """The rows of a CSV file, gzipped (``.gz``) or not."""
    path = Path(path)
    with gzip.open(path, "rt", newline="") if path.suffix == ".gz" else open(path, newline="") as f:
        return list(csv.DictReader(f))


def read_log(run_dir) -> list[dict]:
    path = Path(run_dir) / "log.csv"
    if not path.exists():
        raise UserError(f"{run_dir} has no log.csv")
    return read_table(path)


def read_evals(run_dir) -> list[dict] | None:
    """The rows of ``RUN_DIR/evals.csv``, or None when the run has none."""
    path = Path(run_dir) / "evals.csv"
    if not path.exists():
        return None
    return read_table(path)


def eval_curve(evals: list[dict]) -> tuple[np.ndarray, np.ndarray, tuple | None]:
    """``(x, y, final)`` of ``evals.csv`` rows: the folded and separate evaluations sorted by
    simulation step, and the last ``final`` evaluation as ``(x, y)`` (None without one)."""
    curve_rows = [r for r in evals if r.get("kind") != "final"]
    x, y = curve(curve_rows)
    order = np.argsort(x, kind="stable")
    finals = [r for r in evals if r.get("kind") == "final"]
    final = (float(finals[-1]["sim_steps"]), float(finals[-1]["eval_return"])) if finals else None
    return x[order], y[order], final


def sweep_curves(
    sweep_dir, column: str = "eval_return"
) -> tuple[np.ndarray, dict[int, np.ndarray], dict[int, list]]:
    """The curves of a sweep folder (``jaxpre.sweep.run_sweep``'s outputs): ``(steps [E],
    {point: values [S, E]}, {point: seeds})``, NaN where a seed has no value at a step.

    ``eval_return``: ``evals.csv`` (``point``, ``seed``, ``kind``, ``sim_steps`` of the
    evaluated actor, ``eval_return``; the folded evaluations where there are any, else the
    separate ones, never ``final``), or, for a sweep that wrote none, ``curves.csv``'s
    column. Another ``column`` (``train_return``, a loss): ``curves.csv``, one value per
    chunk at the chunk's last simulation step."""
    d = Path(sweep_dir)
    path = table(d, "evals.csv") if column == "eval_return" else None
    path = path or table(d, "curves.csv")
    if path is None:
        raise UserError(f"{d} has neither evals.csv nor curves.csv (nor their .gz)")
    rows_in = read_table(path)
    kinds = {r.get("kind") for r in rows_in}
    kind = "folded" if "folded" in kinds else "separate" if "separate" in kinds else None
    rows = []
    for r in rows_in:
        v = r.get(column, "")
        if r.get("kind") != kind or v in ("", "nan") or not np.isfinite(float(v)):
            continue
        rows.append((int(r["point"]), int(r["seed"]), int(float(r["sim_steps"])), float(v)))
    steps = np.array(sorted({s for _, _, s, _ in rows}), np.float64)
    col = {s: i for i, s in enumerate(steps)}
    seeds: dict[int, list] = {}
    for p, s, _, _ in rows:
        seeds.setdefault(p, [])
        if s not in seeds[p]:
            seeds[p].append(s)
    curves = {p: np.full((len(ss), len(steps)), np.nan) for p, ss in seeds.items()}
    for p, s, st, v in rows:
        curves[p][seeds[p].index(s), col[st]] = v
    return steps, curves, seeds


def diverged_runs(sweep_dir) -> dict[int, list[int]]:
    """``{point: [seed, ...]}`` of the runs a sweep froze when they diverged (its
    ``summary.csv``'s ``diverged_at``: ``seed S chunk C: ...`` entries); empty without one."""
    path = Path(sweep_dir) / "summary.csv"
    if not path.exists():
        return {}
    out: dict[int, list[int]] = {}
    for r in read_table(path):
        at = r.get("diverged_at") or ""
        seeds = [int(m) for m in re.findall(r"(?:^|; )seed (\d+) chunk", at)]
        if seeds:
            out[int(r["point"])] = seeds
    return out


def sweep_arms(
    sweep_dir, arms, column: str = "eval_return", drop_diverged: bool = True
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(steps, {name: values [S, E]})`` of the named grid points of a sweep folder
    (``arms``: mappings with ``name`` and ``point``; ``sweep_curves`` reads the column), on
    the steps where every run of every arm has a value. Arms with no value at all are left
    out. ``drop_diverged``: runs the sweep froze when they diverged (:func:`diverged_runs`)
    are left out, as the sweep's summary leaves them out; their rows stop at their last good
    chunk, so keeping them would cut every arm's curve there."""
    steps, curves, seeds = sweep_curves(sweep_dir, column)
    if drop_diverged:
        for p, bad in diverged_runs(sweep_dir).items():
            if p in curves:
                keep = [i for i, s in enumerate(seeds[p]) if s not in bad]
                curves[p] = curves[p][keep]
    by_name = {a["name"]: curves[a["point"]] for a in arms if a["point"] in curves}
    by_name = {k: v for k, v in by_name.items() if v.shape[0]}
    if not by_name:
        return steps[:0], {}
    ok = np.all([np.isfinite(c).all(axis=0) for c in by_name.values()], axis=0)
    return steps[ok], {k: v[:, ok] for k, v in by_name.items()}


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


def axes_of(rows) -> tuple[str, str, str, str]:
    """(x column, y column, x label, y label) of a log: ACER logs count emulator frames and
    training episode returns, DDPG logs simulation steps and evaluation returns."""
    if rows and "frames" in rows[0]:
        return "frames", "episode_return", "emulator frames", "training episode return"
    return "sim_steps", "eval_return", "simulation steps", "evaluation return"


def pretrain_end(rows, manifest: dict | None) -> float | None:
    """Where pretraining stopped (on the log's x axis), if the run pretrained: the first row
    whose cumulative updates reach ``pretrain_updates`` (DDPG's ``train_steps``), or, for
    logs without that column (ACER), the first row where the ``pretraining`` flag's mean
    over the chunk drops below 1."""
    if not manifest or not manifest.get("demos"):
        return None
    x = axes_of(rows)[0]
    n = float(manifest.get("hyper", {}).get("pretrain_updates", 0))
    if n <= 0:
        return None
    for r in rows:
        if "train_steps" in r:
            if float(r["train_steps"]) >= n:
                return float(r[x])
        elif float(r.get("pretraining", 0)) < 1:
            return float(r[x])
    return None


def run_curve(run_dir, rows=None):
    """``(x, y, final, x label, y label)`` of one run folder: its ``evals.csv`` for a DDPG
    run that has one, else the columns of ``log.csv`` (``axes_of``); ``final`` is the last
    final evaluation ``(x, y)`` or None."""
    rows = read_log(run_dir) if rows is None else rows
    xc, yc, xlabel, ylabel = axes_of(rows)
    evals = read_evals(run_dir) if xc == "sim_steps" else None
    if evals:
        x, y, final = eval_curve(evals)
    else:
        (x, y), final = curve(rows, xc, yc), None
    return x, y, final, xlabel, ylabel


def plot_runs(run_dirs, out, *, title: str = "", labels=None, window: int = 5):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    expert = None
    xlabel = ylabel = None
    for i, d in enumerate(run_dirs):
        rows = read_log(d)
        mpath = Path(d) / "manifest.json"
        manifest = json.loads(mpath.read_text()) if mpath.exists() else {}
        x, y, final, xlabel, ylabel = run_curve(d, rows)
        label = labels[i] if labels else ("pretrained" if manifest.get("demos") else "baseline")
        color = f"C{i}"
        ax.plot(x, y, color=color, alpha=0.3)
        ax.plot(x, smooth(y, window), color=color, label=label)
        if final is not None:
            ax.plot(*final, marker="*", markersize=10, color=color, linestyle="none")
        end = pretrain_end(rows, manifest)
        if end is not None:
            ax.axvline(end, color="black", linestyle="--", linewidth=1)
        ret = (manifest.get("demos") or {}).get("returns") or {}
        if "mean" in ret:
            expert = ret["mean"]
    if expert is not None:
        ax.axhline(expert, color="saddlebrown", linestyle="--", linewidth=1, label="expert")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    save_png(fig, out, dpi=120)
    plt.close(fig)
    return out
