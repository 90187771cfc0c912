"""jaxpre.stats against examples computed by hand (the numbers in the comments), and the
bootstraps against slow loops that draw the same resamples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jaxpre import stats

STEPS = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
# baseline seeds: mean [0, 1, 3, 5, 7]; its final return (last 10% of 50 steps: the
# evaluation at 50) is 7, first reached by the mean at step 50
B1 = [0.0, 2.0, 4.0, 6.0, 8.0]
B2 = [0.0, 0.0, 2.0, 4.0, 6.0]
# pretrained seeds: mean [6, 7, 8, 8, 8], reaching 7 at step 20
P1 = [8.0, 8.0, 8.0, 8.0, 8.0]
P2 = [4.0, 6.0, 8.0, 8.0, 8.0]


def test_final_return_is_the_mean_over_the_last_tenth_of_the_steps():
    steps = np.arange(1, 11) * 10.0  # 10 .. 100
    ret = np.arange(10) * 10.0  # 0 .. 90
    # s >= 90: the evaluations at 90 and 100, returns 80 and 90
    assert stats.final_return(steps, ret) == 85.0
    # the last 25%: s >= 75, returns 70, 80, 90
    assert stats.final_return(steps, ret, fraction=0.25) == 80.0
    # not evaluated at 100: T = 90, s >= 81: only 80
    r2 = ret.copy()
    r2[-1] = np.nan
    assert stats.final_return(steps, r2) == 80.0
    assert stats.final_return(steps, ret, fraction=0.0) == 90.0  # the last one alone
    assert np.isnan(stats.final_return(steps, np.full(10, np.nan)))
    np.testing.assert_array_equal(stats.final_returns(STEPS, [B1, B2, P2]), [8.0, 6.0, 8.0])
    with pytest.raises(ValueError, match="fraction"):
        stats.final_return(steps, ret, fraction=1.5)


def test_area_under_curve_and_steps_to_target_by_hand():
    # trapezoids 10 * (0 + 10) / 2 + 20 * (10 + 10) / 2 = 250 over a span of 30
    assert stats.area_under_curve([0.0, 10.0, 30.0], [0.0, 10.0, 10.0]) == pytest.approx(250 / 30)
    # a NaN (not evaluated) point is skipped: 20 * (0 + 10) / 2 / 20 = 5
    assert stats.area_under_curve([0.0, 10.0, 20.0], [0.0, np.nan, 10.0]) == 5.0
    assert stats.area_under_curve([5.0], [3.0]) == 3.0
    assert np.isnan(stats.area_under_curve([5.0], [np.nan]))
    assert stats.steps_to_target(STEPS, B1, 4.0) == 30.0
    assert stats.steps_to_target(STEPS, B2, 7.0) == math.inf  # censored


def test_mean_ci_and_difference_by_enumeration():
    # [1, 3]: resampled means 1, 2, 3 with probabilities 1/4, 1/2, 1/4; each end has 25% mass
    assert stats.mean_ci([1.0, 3.0]) == (2.0, 1.0, 3.0)
    # b - a for a = [1, 3], b = [4, 8]: 6 - 2 = 4; resampled differences range over
    # 4 - 3 = 1 .. 8 - 1 = 7, each end with mass 1/16 > 2.5%
    assert stats.difference([1.0, 3.0], [4.0, 8.0]) == (4.0, 1.0, 7.0)
    # one seed per arm: every resample is the data itself
    assert stats.difference([2.0], [5.0]) == (3.0, 3.0, 3.0)
    assert all(math.isnan(v) for v in stats.difference([], [1.0]))


def test_relative_difference_by_enumeration_and_a_slow_loop():
    # b / a - 1 for a = [1, 3], b = [4, 8]: 6 / 2 - 1 = 2; resamples range over
    # 4 / 3 - 1 = 1/3 .. 8 / 1 - 1 = 7, each end with mass 1/16 > 2.5%
    m, lo, hi = stats.relative_difference([1.0, 3.0], [4.0, 8.0])
    assert (m, lo, hi) == (2.0, pytest.approx(1 / 3), 7.0)
    assert stats.relative_difference([2.0], [5.0]) == (1.5, 1.5, 1.5)
    # a slow reference: the same resamples drawn one at a time
    rng = np.random.default_rng(7)
    a, b = rng.normal(10, 2, 5), rng.normal(14, 3, 4)
    ref_rng = np.random.default_rng(stats.BOOT_SEED)
    ia = ref_rng.integers(0, 5, size=(stats.N_BOOT, 5))
    ib = ref_rng.integers(0, 4, size=(stats.N_BOOT, 4))
    ratios = [sum(b[j] for j in ib[k]) / 4 / (sum(a[i] for i in ia[k]) / 5) - 1
              for k in range(stats.N_BOOT)]  # fmt: skip
    got = stats.relative_difference(a, b)
    assert got[0] == pytest.approx(b.mean() / a.mean() - 1)
    assert got[1:] == pytest.approx(tuple(np.percentile(ratios, [2.5, 97.5])))
    # no ratio to a mean that is, or may be resampled to, zero or below
    for base in ([], [0.0, 0.0], [-1.0, 5.0]):
        assert all(math.isnan(v) for v in stats.relative_difference(base, [1.0]))


def test_efficiency_factor_by_hand():
    e = stats.efficiency_factor(STEPS, [B1, B2], [P1, P2])
    assert e["target"] == 7.0 and e["base_steps"] == 50.0 and e["pre_steps"] == 20.0
    assert e["factor"] == 2.5 and not e["censored"] and e["last_step"] == 50.0
    # a pretrained arm that never reaches the target: censored; the factor is the upper bound
    # base_steps / last_step. Baseline mean [0, 7, 7, 7, 7]: target 7 at step 20; 20 / 50
    flat = [0.0, 7.0, 7.0, 7.0, 7.0]
    c = stats.efficiency_factor(STEPS, [flat], [[1.0] * 5, [2.0] * 5])
    assert c["censored"] and c["pre_steps"] == math.inf and c["factor"] == 0.4
    # the same arms: a factor of exactly 1
    assert stats.efficiency_factor(STEPS, [B1, B2], [B1, B2])["factor"] == 1.0
    # curves evaluated at step 0 that are there before any training (the folded evaluation's
    # first snapshot): only the pretrained mean -> inf; both -> 1; never a division by zero
    x0 = [0, 10, 20]
    assert stats.efficiency_factor(x0, [[0.0, 1.0, 5.0]], [[6.0, 6.0, 6.0]])["factor"] == math.inf
    assert stats.efficiency_factor(x0, [[5.0, 1.0, 5.0]], [[6.0, 6.0, 6.0]])["factor"] == 1.0
    e0 = stats.efficiency(x0, [[0.0, 1.0, 5.0], [0.0, 2.0, 4.0]], [[6.0] * 3, [0.0, 0.0, 9.0]])
    assert e0["hi"] == math.inf and math.isfinite(e0["lo"]) and e0["lo"] >= 1.0


def test_baseline_reaches_its_own_target_when_its_window_is_constant():
    # np.mean([0.1, 0.1, 0.1]) is 0.1 plus one ulp: the target must not rise above the
    # values it is the mean of, or the baseline would never reach it (factor inf)
    steps = np.arange(1, 22) * 10.0
    base = np.r_[np.zeros(18), [0.1, 0.1, 0.1]][None]
    pre = np.r_[np.zeros(9), np.full(12, 0.1)][None]
    assert np.mean([0.1, 0.1, 0.1]) > 0.1
    r = stats.efficiency_factor(steps, base, pre)
    assert r["base_steps"] == 190.0 and r["pre_steps"] == 100.0 and not r["censored"]
    assert r["factor"] == 1.9


def test_efficiency_bootstrap_by_enumeration():
    """Two seeds per arm: each resampled arm is {s1, s1}, {s1, s2} or {s2, s2}. The baseline's
    mean then is B1 (target 8), [0, 1, 3, 5, 7] (target 7) or B2 (target 6), each reached at
    step 50; the pretrained mean P1, [6, 7, 8, 8, 8] or P2. Factors 50 / step:

        target 8: P1 -> 10 (5), mixed -> 30 (5/3), P2 -> 30 (5/3)
        target 7: P1 -> 10 (5), mixed -> 20 (2.5), P2 -> 30 (5/3)
        target 6: P1 -> 10 (5), mixed -> 10 (5),   P2 -> 20 (2.5)

    5/3 has probability 1/4 * 3/4 + 1/2 * 1/4 = 5/16 and 5 has 3/8: the 95% interval is
    [5/3, 5]. Single runs reaching 7: B1 only of the baseline, both pretrained runs."""
    e = stats.efficiency(STEPS, [B1, B2], [P1, P2])
    assert e["factor"] == 2.5
    assert e["lo"] == pytest.approx(5 / 3) and e["hi"] == 5.0
    assert e["boot_censored_frac"] == 0.0
    assert e["base_reached_frac"] == 0.5 and e["pre_reached_frac"] == 1.0
    # the enumeration's frequencies, from the same draws
    rng = np.random.default_rng(stats.BOOT_SEED)
    ib = rng.integers(0, 2, size=(stats.N_BOOT, 2))
    ip = rng.integers(0, 2, size=(stats.N_BOOT, 2))
    table = {  # (number of B1 drawn, number of P1 drawn) -> factor
        (2, 2): 5.0, (2, 1): 5 / 3, (2, 0): 5 / 3,
        (1, 2): 5.0, (1, 1): 2.5, (1, 0): 5 / 3,
        (0, 2): 5.0, (0, 1): 5.0, (0, 0): 2.5,
    }  # fmt: skip
    ref = [table[int((b == 0).sum()), int((p == 0).sum())] for b, p in zip(ib, ip, strict=True)]
    assert [e["lo"], e["hi"]] == pytest.approx(np.percentile(ref, [2.5, 97.5]))


def _slow_efficiency_ci(steps, base, pre, n_boot, seed):
    """The bootstrap by loops: mean curves, final return, first crossings."""
    rng = np.random.default_rng(seed)
    ib = rng.integers(0, len(base), size=(n_boot, len(base)))
    ip = rng.integers(0, len(pre), size=(n_boot, len(pre)))
    out = []
    for rb, rp in zip(ib, ip, strict=True):
        mb = [sum(base[i][j] for i in rb) / len(rb) for j in range(len(steps))]
        mp = [sum(pre[i][j] for i in rp) / len(rp) for j in range(len(steps))]
        window = [y for x, y in zip(steps, mb, strict=True) if x >= 0.9 * steps[-1]]
        target = sum(window) / len(window)
        t_b = next(x for x, y in zip(steps, mb, strict=True) if y >= target)
        t_p = next((x for x, y in zip(steps, mp, strict=True) if y >= target), None)
        out.append(t_b / (steps[-1] if t_p is None else t_p))
    return list(np.percentile(out, [2.5, 97.5]))


@pytest.mark.parametrize("seed", [0, 1])
def test_efficiency_bootstrap_matches_a_slow_loop_with_censoring(seed):
    rng = np.random.default_rng(seed)
    steps = np.arange(1, 21) * 1000.0
    base = (np.linspace(0, 1, 20)[None] * 100 + rng.normal(size=(5, 20)) * 20).tolist()
    # the pretrained arm: some seeds fast, one stuck low (so some resamples are censored)
    pre = np.minimum(np.linspace(0, 3, 20), 1.0)[None] * 100 + rng.normal(size=(4, 20)) * 20
    pre[0] = -50.0
    pre = pre.tolist()
    e = stats.efficiency(steps, base, pre, n_boot=300, seed=7)
    ref = _slow_efficiency_ci(steps.tolist(), base, pre, 300, 7)
    assert [e["lo"], e["hi"]] == pytest.approx(ref)
    assert 0.0 < e["boot_censored_frac"] < 1.0  # both kinds of resamples occur
    assert e["pre_reached_frac"] <= 0.75  # the stuck seed never reaches the target


def test_compare_collects_the_row():
    row = stats.compare(STEPS, [B1, B2], [P1, P2])
    assert row["n_base"] == 2 and row["n_pre"] == 2
    assert row["base_final_mean"] == 7.0 and row["pre_final_mean"] == 8.0
    assert (row["base_final_lo"], row["base_final_hi"]) == (6.0, 8.0)
    assert (row["diff_final"], row["diff_final_lo"], row["diff_final_hi"]) == (1.0, 0.0, 2.0)
    # AUC by hand: B1 -> (10 * (0+2) + 10 * (2+4) + 10 * (4+6) + 10 * (6+8)) / 2 / 40 = 4
    assert stats.area_under_curve(STEPS, B1) == 4.0
    auc_b = (4.0 + stats.area_under_curve(STEPS, B2)) / 2
    assert row["base_auc_mean"] == pytest.approx(auc_b)
    assert row["factor"] == 2.5 and not row["factor_censored"]
    assert row["factor_lo"] == pytest.approx(5 / 3) and row["factor_hi"] == 5.0
    assert row["target"] == 7.0 and row["pre_reached_frac"] == 1.0


def test_bad_shapes_raise_value_error():
    with pytest.raises(ValueError, match="steps must be a 1-D"):
        stats.efficiency(np.zeros((2, 2)), [[1.0, 2.0]], [[1.0, 2.0]])
    with pytest.raises(ValueError, match="strictly increasing"):
        stats.efficiency([2.0, 1.0], [[1.0, 2.0]], [[1.0, 2.0]])
    with pytest.raises(ValueError, match=r"pre must have shape \[n_seeds, 2\]"):
        stats.efficiency([1.0, 2.0], [[1.0, 2.0]], [[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match="base has no seeds"):
        stats.compare([1.0, 2.0], np.zeros((0, 2)), [[1.0, 2.0]])
    with pytest.raises(ValueError, match="must be 1-D of one length"):
        stats.final_return([1.0, 2.0], [1.0])


def test_report_numbers_show_inf_and_hide_nothing_else():
    from jaxpre import report

    assert report.fmt(1234.56, 1) == "1,234.6" and report.fmt(-2.0) == "-2"
    assert report.fmt(math.inf, 2) == "inf" and report.fmt(-math.inf) == "-inf"
    assert report.fmt(None) == "-" and report.fmt(math.nan) == "-"
    assert report.ci(1.5, 1.0, math.inf, 2) == "1.50 [1.00, inf]"
