"""experiments/summary.py: one row per comparison with runs of both arms, its relative change
in final return and factor as jaxpre.stats computes them, the table and the figure."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_fig3 import BASE, PRE, _write_game

from tiny import load_experiment

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def summary():
    return load_experiment("summary")


def test_rows_of_a_fig3_folder_the_table_and_the_figure(summary, tmp_path):
    fig3 = summary.fig3
    root = tmp_path / "fig3"
    _write_game(fig3, root / "breakout", BASE, PRE)
    rs = summary.rows([("ACER", "fig3", str(root), ("breakout", "gopher"))])
    assert [r["name"] for r in rs] == ["breakout"]  # gopher has no runs: left out
    r = rs[0]
    # test_stats' hand-computed example: final returns 7 (baseline) and 8 (pretrained)
    assert r["rel"] == pytest.approx(8 / 7 - 1)
    assert r["rel_lo"] <= r["rel"] <= r["rel_hi"]
    assert r["compare"]["factor"] == 2.5 and r["verdict"] == "Holds in part"
    text = summary.markdown(rs)
    assert "| ACER | breakout | 2 / 2 | +14% [" in text and "| 2.50 [1.67, 5.00] |" in text
    out = summary.plot(rs, tmp_path / "s.png")
    assert out.stat().st_size > 10_000
    with pytest.raises(SystemExit, match="no comparison"):
        summary.plot([], tmp_path / "none.png")


def test_rows_of_the_committed_figure_2_agree_with_its_tables(summary, monkeypatch):
    monkeypatch.chdir(ROOT)
    rs = summary.rows([s for s in summary.SOURCES if s[1] == "fig2"])
    assert [r["name"] for r in rs] == list(summary.fig2.TASKS)
    for r in rs:
        c = r["compare"]
        assert r["n_base"] == r["n_pre"] == 8
        assert r["rel"] == pytest.approx(c["pre_final_mean"] / c["base_final_mean"] - 1)
        assert r["rel_lo"] < r["rel"] < r["rel_hi"]
