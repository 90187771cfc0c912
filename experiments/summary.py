"""Does jaxpre reproduce the paper? One figure of every committed comparison at the GPU
scale: per task or game, the change in final return that pretraining brings (relative to
the baseline, so that tasks whose returns differ in scale share an axis) and the
simulation-efficiency factor, each with its 95% bootstrap interval over seeds.

    python experiments/summary.py [--out results/summary.png]

Rows (:data:`SOURCES`): Figure 2 at the paper's scale (``results/fig2``, DDPG, 1M
simulation steps) and Figure 3 at 2.5M and 5M frames (``results/fig3-2.5m``,
``results/fig3``, ACER); a folder or task not run yet is left out. The statistics are
those of the tables in docs/RESULTS.md (``jaxpre.stats``): a run's final return is the
mean over its last 10% of steps; the relative change is ``mean(pretrained) /
mean(baseline) - 1`` (``stats.relative_difference``, the seeds of each arm resampled
apart); a censored factor (the pretrained mean never reached the baseline's final return)
is an upper bound, drawn as an open marker. Prints the rows as a table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

_HERE = Path(__file__).resolve().parent
sys.path.append(str(_HERE))  # the sibling fig2.py and fig3.py, imported as modules
import fig2  # noqa: E402
import fig3  # noqa: E402

from jaxpre import report, stats  # noqa: E402

# (label, kind, results folder, tasks or games)
SOURCES = (
    ("DDPG, 1M steps", "fig2", "results/fig2", fig2.TASKS),
    ("ACER, 2.5M frames", "fig3", "results/fig3-2.5m", fig3.GAMES),
    ("ACER, 5M frames", "fig3", "results/fig3", fig3.GAMES),
)
COLORS = {"Holds": "tab:green", "Holds in part": "tab:olive", "Not shown": "tab:gray"}


def _load(kind: str, folder: Path):
    data = fig2.load_task(folder) if kind == "fig2" else fig3.load_game(folder)
    if data is None or not {"baseline", "pretrained"} <= set(data["curves"]):
        return None
    return data


def rows(sources=SOURCES) -> list[dict]:
    """One dict per task or game with runs of both arms: its source's label, name, seeds,
    the relative change in final return ``rel`` (and ``rel_lo``, ``rel_hi``), and the
    :func:`jaxpre.stats.compare` row (``compare``), with its verdict."""
    out = []
    for label, kind, root, names in sources:
        for name in names:
            data = _load(kind, Path(root) / name)
            if data is None:
                continue
            x, base, pre = data["steps"], data["curves"]["baseline"], data["curves"]["pretrained"]
            row = stats.compare(x, base, pre)
            rel = stats.relative_difference(
                stats.final_returns(x, base), stats.final_returns(x, pre)
            )
            out.append({
                "source": label, "name": name, "n_base": row["n_base"], "n_pre": row["n_pre"],
                "rel": rel[0], "rel_lo": rel[1], "rel_hi": rel[2], "compare": row,
                "verdict": report.verdict(row),
            })  # fmt: skip
    return out


def markdown(rs: list[dict]) -> str:
    lines = [
        "| comparison | task | seeds per arm | final return, pretrained / baseline - 1 [95% CI] "
        "| efficiency factor [95% CI] | the paper's claim |",
        "|---|---|---|---|---|---|",
    ]
    for r in rs:
        rel = f"{r['rel']:+.0%} [{r['rel_lo']:+.0%}, {r['rel_hi']:+.0%}]"
        lines.append(
            f"| {r['source']} | {r['name']} | {r['n_base']} / {r['n_pre']} | {rel} | "
            f"{report.factor(r['compare'])} | {r['verdict']} |"
        )
    return "\n".join(lines) + "\n"


def plot(rs: list[dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rs:
        raise SystemExit("summary: no comparison with runs of both arms to draw")
    y = np.arange(len(rs))[::-1]
    fig, (ax_r, ax_f) = plt.subplots(1, 2, figsize=(10.5, 0.45 * len(rs) + 1.8), sharey=True)
    for yi, r in zip(y, rs, strict=True):
        c = COLORS.get(r["verdict"], "tab:red")
        err = [[100 * (r["rel"] - r["rel_lo"])], [100 * (r["rel_hi"] - r["rel"])]]
        ax_r.errorbar(100 * r["rel"], yi, xerr=err, fmt="o", color=c, capsize=3)
        row = r["compare"]
        f, lo, hi = row["factor"], row["factor_lo"], row["factor_hi"]
        if np.isfinite(f) and f > 0:
            lo, hi = max(lo, 1e-3), min(hi, 1e3)
            ax_f.errorbar(
                f, yi, xerr=[[f - lo], [hi - f]], fmt="o", color=c, capsize=3,
                mfc="white" if row["factor_censored"] else c,
            )  # fmt: skip
    ax_r.axvline(0, color="black", lw=0.8)
    ax_f.axvline(1, color="black", lw=0.8)
    ax_f.set_xscale("log")
    ax_r.set_yticks(y, [f"{r['source']}: {r['name']} (n={r['n_pre']})" for r in rs])
    ax_r.set_xlabel("final return with pretraining, % change from the baseline")
    ax_f.set_xlabel("efficiency factor (x sooner; open: upper bound)")
    for ax in (ax_r, ax_f):
        ax.grid(alpha=0.3, axis="x")
    handles = [plt.Line2D([], [], marker="o", ls="", color=c, label=v) for v, c in COLORS.items()]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8)
    fig.suptitle(
        "Pretraining against the baseline, GPU runs: means over seeds, 95% bootstrap "
        "intervals (results/README.md names the cards)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.07, 1, 0.95))
    fig3.save_png(fig, out, dpi=110)
    plt.close(fig)
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="experiments/summary.py", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path("results/summary.png"))
    a = p.parse_args(argv)
    rs = rows()
    print(markdown(rs))
    print(plot(rs, a.out))


if __name__ == "__main__":
    main()
