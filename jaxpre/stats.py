"""Statistics of learning curves, for the sweep summary and the Figure 2 tables (numpy only).

Curves are plain arrays, independent of any file format: ``steps [n_evals]``, the
simulation steps at which the runs were evaluated (increasing), and ``returns [n_seeds,
n_evals]`` (or ``[n_evals]`` for one run), with NaN where a run was not evaluated. All
intervals are 95% percentile bootstraps over seeds, ``N_BOOT`` resamples drawn from
``np.random.default_rng(seed)``.

* ``final_return``      a run's final return: the mean of its evaluations in the last
                        ``fraction`` (10%) of its steps, ``s >= (1 - fraction) T`` with T the
                        run's last evaluated step (not the single last evaluation).
* ``area_under_curve``  the trapezoid of the return over the steps divided by the step span:
                        the curve's mean height, comparable across run lengths.
* ``steps_to_target``   the first evaluated step at which a curve reaches a return; ``inf``
                        if it never does (censored: the run would need more steps than it had).
* ``mean_ci``           a mean over seeds with its bootstrap interval (``bootstrap_ci``).
* ``difference``        ``mean(b) - mean(a)`` of two arms, the seeds of each arm resampled
                        independently.
* ``relative_difference``  ``mean(b) / mean(a) - 1``, resampled as ``difference``: a
                        change comparable across tasks whose returns differ in scale.
* ``efficiency``        the simulation-efficiency factor of the paper (Zhang and Ma call a
                        method *simulation efficient* when it needs fewer simulation steps):
                        the steps the baseline's seed-mean curve needs to reach its own final
                        return, divided by the steps the pretrained arm's seed-mean curve
                        needs to reach that return. Greater than 1: pretraining gets there
                        sooner; inf when only the pretrained mean is there at step 0 (a curve
                        evaluated before any training), 1 when both are. The bootstrap
                        resamples the seeds of each arm independently and recomputes the
                        mean curves, the target and both crossing steps.
                        Censoring: when the pretrained mean curve never reaches the target, the
                        factor is reported as its upper bound ``T_base / T_last`` (the arm
                        would need more than its last evaluated step ``T_last``), flagged
                        ``censored``; resamples that are censored enter the interval at that
                        bound, and ``boot_censored_frac`` says how many were. The baseline's
                        mean curve always reaches its own final return (a mean of its last
                        evaluations is at most their maximum). ``*_reached_frac`` count the
                        single runs of each arm that reach the target (none is dropped).
* ``compare``           every number of one row of the Figure 2 tables, for two arms.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "BOOT_SEED",
    "FINAL_FRACTION",
    "N_BOOT",
    "area_under_curve",
    "bootstrap_ci",
    "compare",
    "difference",
    "efficiency",
    "efficiency_factor",
    "final_return",
    "final_returns",
    "mean_ci",
    "mean_curve",
    "relative_difference",
    "steps_to_target",
]

N_BOOT = 2000
BOOT_SEED = 0
FINAL_FRACTION = 0.1


# --------------------------------------------------------------------------- checks


def _steps(steps) -> np.ndarray:
    x = np.asarray(steps, np.float64)
    if x.ndim != 1:
        raise ValueError(f"steps must be a 1-D array [n_evals], got shape {x.shape}")
    if x.size > 1 and np.any(np.diff(x) <= 0):
        raise ValueError("steps must be strictly increasing")
    return x


def _curves(steps, returns, name="returns") -> tuple[np.ndarray, np.ndarray]:
    """``(steps [E], returns [S, E])``; a single curve ``[E]`` becomes ``[1, E]``."""
    x = _steps(steps)
    y = np.asarray(returns, np.float64)
    if y.ndim == 1:
        y = y[None]
    if y.ndim != 2 or y.shape[1] != x.size:
        raise ValueError(
            f"{name} must have shape [n_seeds, {x.size}] (or [{x.size}]), got {np.shape(returns)}"
        )
    if y.shape[0] == 0:
        raise ValueError(f"{name} has no seeds")
    return x, y


def _evaluated(steps, ret) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(steps, np.float64)
    y = np.asarray(ret, np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(
            f"steps and returns of one run must be 1-D of one length, got {x.shape} and {y.shape}"
        )
    ok = np.isfinite(y)
    return x[ok], y[ok]


# ------------------------------------------------------------------------- bootstrap


def bootstrap_ci(values, n_boot: int = N_BOOT, seed: int = BOOT_SEED, alpha: float = 0.05):
    """Percentile bootstrap interval of the mean: ``(lo, hi)``; NaN for no values.

    The resamples are ``np.random.default_rng(seed).integers(0, n, size=(n_boot, n))``.
    """
    v = np.asarray(values, np.float64).ravel()
    if v.size == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(n_boot, v.size))
    means = v[idx].mean(axis=1)
    lo, hi = np.percentile(means, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


def mean_ci(values, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> tuple[float, float, float]:
    """``(mean, lo, hi)`` over the values (seeds), with ``bootstrap_ci``; NaNs for none."""
    v = np.asarray(values, np.float64).ravel()
    if v.size == 0:
        return float("nan"), float("nan"), float("nan")
    return (float(v.mean()), *bootstrap_ci(v, n_boot, seed))


def difference(a, b, n_boot: int = N_BOOT, seed: int = BOOT_SEED, alpha: float = 0.05):
    """``(mean(b) - mean(a), lo, hi)``: the difference of two arms' means over their seeds and
    its percentile bootstrap interval, each arm's seeds resampled independently
    (``rng.integers(0, len(a), (n_boot, len(a)))`` first, then the same for ``b``)."""
    a = np.asarray(a, np.float64).ravel()
    b = np.asarray(b, np.float64).ravel()
    if a.size == 0 or b.size == 0:
        return float("nan"), float("nan"), float("nan")
    ma, mb = _arm_means(a, b, n_boot, seed)
    lo, hi = np.percentile(mb - ma, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(b.mean() - a.mean()), float(lo), float(hi)


def _arm_means(a: np.ndarray, b: np.ndarray, n_boot: int, seed: int):
    """``n_boot`` bootstrap means of arm ``a`` and of arm ``b``, each arm's seeds resampled
    independently (``a``'s draws first): the resamples of :func:`difference` and
    :func:`relative_difference`."""
    rng = np.random.default_rng(seed)
    ia = rng.integers(0, a.size, size=(n_boot, a.size))
    ib = rng.integers(0, b.size, size=(n_boot, b.size))
    return a[ia].mean(axis=1), b[ib].mean(axis=1)


def relative_difference(a, b, n_boot: int = N_BOOT, seed: int = BOOT_SEED, alpha: float = 0.05):
    """``(mean(b) / mean(a) - 1, lo, hi)``: arm ``b``'s mean over arm ``a``'s, less one, with
    the percentile bootstrap of :func:`difference` (the same resamples). NaNs without
    values, or where ``a``'s mean or any resample of it is not above zero (a ratio to a
    return near or below zero says nothing)."""
    a = np.asarray(a, np.float64).ravel()
    b = np.asarray(b, np.float64).ravel()
    nan = (float("nan"),) * 3
    if a.size == 0 or b.size == 0:
        return nan
    den, num = _arm_means(a, b, n_boot, seed)
    if a.mean() <= 0 or np.any(den <= 0):
        return nan
    r = num / den - 1.0
    lo, hi = np.percentile(r, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(b.mean() / a.mean() - 1.0), float(lo), float(hi)


# --------------------------------------------------------------------- one curve


def area_under_curve(steps, ret) -> float:
    """Trapezoid of ``ret`` over ``steps`` (evaluated points only), divided by the step span:
    the curve's mean height. A single evaluation gives its value; none gives NaN."""
    x, y = _evaluated(steps, ret)
    if x.size == 0:
        return float("nan")
    if x.size == 1 or x[-1] == x[0]:
        return float(y[-1])
    return float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2) / (x[-1] - x[0]))


def steps_to_target(steps, ret, target: float) -> float:
    """Simulation steps at the first evaluation with return >= ``target``; inf if never."""
    x, y = _evaluated(steps, ret)
    hit = np.nonzero(y >= target)[0]
    return float(x[hit[0]]) if hit.size else float("inf")


def _final_window(steps, ret, fraction: float) -> np.ndarray:
    """The evaluations at steps ``s >= (1 - fraction) * T``, T the last evaluated step
    (none if never evaluated)."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must be in [0, 1], got {fraction}")
    x, y = _evaluated(steps, ret)
    return y[x >= (1.0 - fraction) * x[-1]] if x.size else y


def final_return(steps, ret, fraction: float = FINAL_FRACTION) -> float:
    """Mean of the evaluations at steps ``s >= (1 - fraction) * T``, T the last evaluated
    step: the return over the last ``fraction`` of the run. NaN if never evaluated."""
    window = _final_window(steps, ret, fraction)
    return float(np.mean(window)) if window.size else float("nan")


# -------------------------------------------------------------------- seed batches


def final_returns(steps, returns, fraction: float = FINAL_FRACTION) -> np.ndarray:
    """``final_return`` of each seed: ``[n_seeds]``."""
    x, y = _curves(steps, returns)
    return np.array([final_return(x, r, fraction) for r in y])


def mean_curve(returns) -> np.ndarray:
    """The seed-mean curve ``[n_evals]``; NaN at steps where any seed is not evaluated."""
    y = np.asarray(returns, np.float64)
    if y.ndim == 1:
        return y.copy()
    return y.mean(axis=0)


def _ratio(t_b: float, t_p: float) -> float:
    """``t_b / t_p``, where a curve evaluated at step 0 may reach the target there: inf if
    only the pretrained mean is there before any training, 1 if both are."""
    if t_p > 0:
        return t_b / t_p
    return 1.0 if t_b == 0 else math.inf


def _percentiles(values: np.ndarray, q) -> np.ndarray:
    """``np.percentile`` that keeps inf values (no inf - inf between two of them)."""
    big = np.finfo(np.float64).max
    out = np.percentile(np.minimum(values, big), q)
    return np.where(out > 1e300, math.inf, out)  # interpolated towards an inf: inf


def efficiency_factor(steps, base, pre, fraction: float = FINAL_FRACTION) -> dict:
    """The simulation-efficiency factor on the seed-mean curves (see the module doc).

    Returns ``factor``, ``censored`` (the pretrained mean never reached the target; the
    factor is then the upper bound ``base_steps / last_step``), ``target`` (the baseline
    mean curve's final return), ``base_steps``, ``pre_steps`` (inf if censored) and
    ``last_step``.
    """
    x, b = _curves(steps, base, "base")
    _, p = _curves(x, pre, "pre")
    mb, mp = mean_curve(b), mean_curve(p)
    window = _final_window(x, mb, fraction)  # the baseline mean's final return's evaluations
    if not window.size:
        raise ValueError("the baseline's mean curve has no evaluation where every seed has one")
    # a mean of equal floats can round above them (np.mean([0.1] * 3) > 0.1): capped at the
    # window's largest value, the target stays one the baseline's mean curve reaches
    target = min(float(np.mean(window)), float(window.max()))
    t_b = steps_to_target(x, mb, target)
    t_p = steps_to_target(x, mp, target)
    evaluated = x[np.isfinite(mp)]
    last = float(evaluated[-1]) if evaluated.size else float("nan")
    censored = not math.isfinite(t_p)
    factor = _ratio(t_b, last if censored else t_p)
    return {
        "factor": float(factor),
        "censored": bool(censored),
        "target": float(target),
        "base_steps": float(t_b),
        "pre_steps": float(t_p),
        "last_step": last,
    }


def efficiency(
    steps,
    base,
    pre,
    fraction: float = FINAL_FRACTION,
    n_boot: int = N_BOOT,
    seed: int = BOOT_SEED,
    alpha: float = 0.05,
) -> dict:
    """``efficiency_factor`` with its bootstrap interval ``lo``, ``hi`` over seeds.

    Each resample draws the baseline's seeds (``rng.integers(0, n_base, (n_boot, n_base))``)
    and then the pretrained arm's, independently, and recomputes the factor from the
    resampled mean curves (target included). Adds ``boot_censored_frac`` (resamples whose
    pretrained mean never reached their target; they enter at their upper bound) and
    ``base_reached_frac`` / ``pre_reached_frac``: the fraction of single runs of each arm
    whose own curve reaches ``target``.
    """
    x, b = _curves(steps, base, "base")
    _, p = _curves(x, pre, "pre")
    out = efficiency_factor(x, b, p, fraction)
    rng = np.random.default_rng(seed)
    ib = rng.integers(0, b.shape[0], size=(n_boot, b.shape[0]))
    ip = rng.integers(0, p.shape[0], size=(n_boot, p.shape[0]))
    factors = np.empty(n_boot)
    censored = np.empty(n_boot, bool)
    for i in range(n_boot):
        r = efficiency_factor(x, b[ib[i]], p[ip[i]], fraction)
        factors[i], censored[i] = r["factor"], r["censored"]
    lo, hi = _percentiles(factors, [100 * alpha / 2, 100 * (1 - alpha / 2)])

    def reach(y):
        return float(np.mean([math.isfinite(steps_to_target(x, r, out["target"])) for r in y]))

    out.update(
        lo=float(lo),
        hi=float(hi),
        boot_censored_frac=float(censored.mean()),
        base_reached_frac=reach(b),
        pre_reached_frac=reach(p),
    )
    return out


def compare(
    steps,
    base,
    pre,
    fraction: float = FINAL_FRACTION,
    n_boot: int = N_BOOT,
    seed: int = BOOT_SEED,
) -> dict:
    """All the numbers of a Figure 2 table row for a baseline and a pretrained arm.

    Keys: ``{base,pre}_final_{mean,lo,hi}`` (final returns, ``final_return`` per seed),
    ``{base,pre}_auc_{mean,lo,hi}`` (``area_under_curve`` per seed), ``diff_final`` and
    ``diff_auc`` with ``_lo``/``_hi`` (pretrained minus baseline, ``difference``), the
    ``efficiency`` result under ``factor``, ``factor_lo``, ``factor_hi``,
    ``factor_censored``, ``boot_censored_frac``, ``target``, ``base_steps``, ``pre_steps``,
    ``base_reached_frac``, ``pre_reached_frac``; and ``n_base``, ``n_pre``, ``last_step``.
    """
    x, b = _curves(steps, base, "base")
    _, p = _curves(x, pre, "pre")
    row: dict = {"n_base": int(b.shape[0]), "n_pre": int(p.shape[0])}
    per_arm = {}
    for arm, y in (("base", b), ("pre", p)):
        fin = final_returns(x, y, fraction)
        auc = np.array([area_under_curve(x, r) for r in y])
        per_arm[arm] = (fin, auc)
        for name, v in (("final", fin), ("auc", auc)):
            m, lo, hi = mean_ci(v, n_boot, seed)
            row[f"{arm}_{name}_mean"], row[f"{arm}_{name}_lo"], row[f"{arm}_{name}_hi"] = m, lo, hi
    for j, name in enumerate(("final", "auc")):
        d, lo, hi = difference(per_arm["base"][j], per_arm["pre"][j], n_boot, seed)
        row[f"diff_{name}"], row[f"diff_{name}_lo"], row[f"diff_{name}_hi"] = d, lo, hi
    e = efficiency(x, b, p, fraction, n_boot, seed)
    row.update(
        factor=e["factor"],
        factor_lo=e["lo"],
        factor_hi=e["hi"],
        factor_censored=e["censored"],
        boot_censored_frac=e["boot_censored_frac"],
        target=e["target"],
        base_steps=e["base_steps"],
        pre_steps=e["pre_steps"],
        last_step=e["last_step"],
        base_reached_frac=e["base_reached_frac"],
        pre_reached_frac=e["pre_reached_frac"],
    )
    return row
