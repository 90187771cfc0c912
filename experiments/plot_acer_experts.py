"""The ACER experts behind ``data/demos/<game>.npz``: one panel per game, the training
episode return against emulator frames (raw faint, smoothed opaque) and the mean return
of the demonstration episodes recorded from the saved policy (dashed).

    python experiments/plot_acer_experts.py [--root results/acer/experts] [--demos data/demos]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from jaxpre.plotting import read_log, run_curve, save_png, smooth


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--root", type=Path, default=Path("results/acer/experts"))
    p.add_argument("--demos", type=Path, default=Path("data/demos"))
    p.add_argument("--out", type=Path, help="default: ROOT/experts.png")
    a = p.parse_args(argv)
    games = sorted(d.name for d in a.root.iterdir() if (d / "log.csv").exists())
    if not games:
        raise SystemExit(f"{a.root}: no expert runs (GAME/log.csv)")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxpre.demos import format as demo_format

    fig, axes = plt.subplots(1, len(games), figsize=(3.2 * len(games), 2.8), squeeze=False)
    for ax, g in zip(axes[0], games, strict=True):
        x, y = run_curve(a.root / g, read_log(a.root / g))[:2]
        ok = np.isfinite(y)
        ax.plot(x[ok], y[ok], color="tab:blue", alpha=0.3, lw=0.8)
        ax.plot(x[ok], smooth(y[ok], 9), color="tab:blue", lw=1.6)
        demo = a.demos / f"{g}.npz"
        if demo.exists():
            r = float(np.mean(demo_format.load(demo).returns))
            ax.axhline(r, color="tab:brown", ls="--", lw=1, label=f"demos {r:,.0f}")
            ax.legend(fontsize=7, loc="lower right")
        ax.set_title(g, fontsize=10)
        ax.set_xlabel("frames", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("training episode return", fontsize=8)
    fig.tight_layout()
    out = a.out or a.root / "experts.png"
    save_png(fig, out, dpi=90)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
