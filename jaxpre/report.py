"""The text and bands of the result tables (``experiments/fig2.py``, ``experiments/fig3.py``):
numbers with their intervals, the verdict on the paper's claim from a ``jaxpre.stats.compare``
row, a mean curve's bootstrap band, and a generated block of a Markdown file between its
markers. Numpy and ``jaxpre.stats`` only."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from jaxpre import stats

STATS_NOTE = (
    "Statistics (`jaxpre.stats`): a run's final return is the mean of its evaluations over "
    "the last 10% of its steps; AUC is the area under its return curve divided by the step "
    "span (the curve's mean height); means over seeds with 95% percentile bootstrap "
    "intervals (2,000 resamples). The efficiency factor is the number of {unit} "
    "the baseline's seed-mean curve needs to reach its own final return (the target) "
    "divided by the number the pretrained arm's seed-mean curve needs to reach it, with a "
    "bootstrap that resamples the seeds of each arm; a mean curve that never gets there is "
    "censored and the factor is then an upper bound (marked <=). 'Reaching the target' "
    "counts the single runs that get there."
)


def fmt(x: float | None, nd: int = 0) -> str:
    """``x`` with thousands separators and ``nd`` decimals; ``inf`` / ``-inf`` for an
    infinite one (an efficiency factor whose pretrained mean meets the target at step 0),
    ``-`` for None or NaN (nothing to show)."""
    if x is None or math.isnan(x):
        return "-"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:,.{nd}f}"


def ci(m, lo, hi, nd: int = 0) -> str:
    return f"{fmt(m, nd)} [{fmt(lo, nd)}, {fmt(hi, nd)}]"


def row_ci(row: dict, key: str, nd: int = 0) -> str:
    """``key`` of a ``compare`` row with its interval: ``key_mean`` or ``key``, and
    ``key_lo``, ``key_hi``."""
    m = row[f"{key}_mean"] if f"{key}_mean" in row else row[key]
    return ci(m, row[f"{key}_lo"], row[f"{key}_hi"], nd)


def factor(row: dict) -> str:
    """The efficiency factor with its interval, ``<=`` when censored."""
    s = ("<= " if row["factor_censored"] else "") + row_ci(row, "factor", 2)
    if row["boot_censored_frac"] > 0:
        s += f" ({row['boot_censored_frac']:.0%} of resamples censored)"
    return s


def claim_sentence(row: dict, what: str = "pretraining", agent: str = "DDPG") -> str:
    """Whether the paper's claim (the pretrained agent learns faster and ends above the
    baseline) holds, from the intervals of the efficiency factor and of the final-return
    difference: 'Holds' (faster and higher), 'Holds in part' (faster, or higher, but not both,
    and not lower), 'Does not hold' (slower or lower), 'Not shown' (both intervals include no
    effect); 'Not judged' with fewer than two seeds in an arm (its interval is one point)."""
    f, flo, fhi = row["factor"], row["factor_lo"], row["factor_hi"]
    d, dlo, dhi = row["diff_final"], row["diff_final_lo"], row["diff_final_hi"]
    faster, slower = flo > 1.0, fhi < 1.0
    higher, lower = dlo > 0.0, dhi < 0.0
    speed = f"the efficiency factor is {f:.2f} [{flo:.2f}, {fhi:.2f}]"
    if row["factor_censored"]:
        speed += " (an upper bound: the pretrained mean never reached the target)"
    ends = f"final returns differ by {d:+,.0f} [{dlo:+,.0f}, {dhi:+,.0f}]"
    sooner = f"with {what} {agent} reaches the baseline's final return sooner ({speed})"
    if min(row["n_base"], row["n_pre"]) < 2:
        return (
            f"**Not judged**: {row['n_base']} and {row['n_pre']} seeds, no interval and no "
            f"ranking from one seed ({speed}, {ends})."
        )
    if faster and higher:
        return f"**Holds**: {sooner} and ends higher ({ends})."
    if faster and not lower:
        return f"**Holds in part**: {sooner}; it does not end clearly higher ({ends})."
    if faster and lower:
        return f"**Does not hold**: {sooner}, but it ends lower ({ends})."
    if slower or lower:
        return f"**Does not hold**: {speed}, and {ends}."
    if higher:
        return f"**Holds in part**: with {what} {agent} ends higher ({ends}), but {speed}."
    return f"**Not shown**: {speed} and {ends}; both intervals include no effect."


def verdict(row: dict) -> str:
    """The bold word(s) of :func:`claim_sentence`: 'Holds', 'Not shown', ..."""
    return claim_sentence(row).split("**")[1]


def band(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds (rows) and its 95% bootstrap interval, per column."""
    curves = np.asarray(curves, np.float64)
    m = curves.mean(axis=0)
    lohi = np.array([stats.bootstrap_ci(curves[:, j]) for j in range(curves.shape[1])])
    return m, lohi[:, 0], lohi[:, 1]


def figure_legend(fig, axes, ncol: int | None = None, **legend_kw) -> None:
    """One legend for a figure of panels: every label drawn in ``axes`` once, its seed
    count (`` (n=...)``, which may differ by panel) left out, in ``ncol`` columns (default:
    one row); none if nothing is labelled."""
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab.split(" (n=")[0], h)
    if handles:
        fig.legend(handles.values(), handles.keys(), ncol=ncol or len(handles), **legend_kw)


def replace_block(path: Path, begin: str, end: str, text: str, head: str = "") -> None:
    """Writes ``text`` (which starts with ``begin`` and ends with ``end``) in place of the
    block between those markers in ``path``, or appends it; a new file starts with
    ``head``. The rest of the file is kept as it is."""
    path = Path(path)
    old = path.read_text() if path.exists() else head
    text = text.rstrip("\n")
    if begin in old and end in old:
        i, j = old.index(begin), old.index(end) + len(end)
        new = old[:i] + text + old[j:]
    else:
        new = old.rstrip("\n") + "\n\n" + text + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(new)
