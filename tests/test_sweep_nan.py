"""A sweep whose grid point diverges (NaN or inf): the point is reported and frozen at its
last good state, the other runs go on bit for bit, a resumed sweep keeps the mask, and the
command line exits 3 only when every run diverged.

A critic learning rate of 1e30 blows the critic up at its first updates; ``learning_starts``
= 120 (100 simulation steps per chunk) puts them in chunk 1, so that the bad run has one good
chunk first. On the physics-free 'toy' env, which compiles in a fraction of MJX's time."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json

import jax
import numpy as np
import pytest

from jaxpre import cli, sweep
from jaxpre.agents import ddpg_config

from tiny import TOY_DDPG, tiny_sets

CFG = dataclasses.replace(TOY_DDPG, learning_starts=120)
HYPER = ddpg_config.DDPGHyper(pretrain_updates=0.0)
BAD, GOOD = 1e30, 1e-4
MIXED = {"critic_lr": [BAD, GOOD]}
KW = dict(progress=False, keep_actors=True, final_eval=True, checkpoint_every=1)


@pytest.fixture(scope="module")
def prog():
    """One compiled program of 2 runs serves every sweep here (1 run is padded to 2)."""
    return sweep.make_program(CFG, None, batch=2)


def _sweep(prog, grid, seeds=1, **kw):
    """``(result, stderr)`` of a sweep through ``prog``."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        res = sweep.run_sweep(CFG, HYPER, grid, seeds, program=prog, **{**KW, **kw})
    return res, err.getvalue()


@pytest.fixture(scope="module")
def mixed(prog, tmp_path_factory):
    out = tmp_path_factory.mktemp("mixed")
    res, err = _sweep(prog, MIXED, out_dir=out, print_table=True)
    return res, err, out


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _assert_same(a, b, pa, pb):
    """Run ``pa`` (point, seed) of result ``a`` equals run ``pb`` of ``b`` bit for bit."""
    assert a.curves.keys() == b.curves.keys()
    for k in a.curves:
        np.testing.assert_array_equal(a.curves[k][pa], b.curves[k][pb], err_msg=k)
    for k in a.evals:
        np.testing.assert_array_equal(a.evals[k][pa], b.evals[k][pb], err_msg=k)
    np.testing.assert_array_equal(a.final_eval[pa], b.final_eval[pb])
    for x, y in zip(jax.tree.leaves(a.actors), jax.tree.leaves(b.actors), strict=True):
        np.testing.assert_array_equal(x[pa], y[pb])


def test_the_good_run_equals_a_sweep_of_its_point_alone(prog, mixed):
    """Exactly: the same compiled program (the lone run padded to 2), the run in another
    lane of the batch. (A program of another batch size rounds its matmuls differently.)"""
    res, _, _ = mixed
    alone, err = _sweep(prog, {"critic_lr": [GOOD]})
    assert err == "" and alone.diverged.tolist() == [[""]]
    assert np.isfinite(alone.curves["critic_loss"][0, 0, 1:]).all()
    _assert_same(res, alone, (1, 0), (0, 0))
    assert res.summary[1]["final_mean"] == alone.summary[0]["final_mean"]


def test_the_diverged_point_is_reported_and_masked(prog, mixed):
    res, err, out = mixed
    assert res.diverged.tolist() == [["chunk 1: critic_loss is nan"], [""]]
    warn = [ln for ln in err.splitlines() if ln.strip()]
    assert len(warn) == 1, err  # once per run
    assert warn[0].startswith(
        "jaxpre: warning: sweep point 0 (critic_lr=1e+30) seed 0 diverged in chunk 1: "
        "critic_loss is nan"
    ), warn
    # frozen: its actor is the last good one (chunk 0 did not learn: the initial actor)
    k_init, _ = sweep.run_keys([0])
    init = jax.jit(prog.agent.init)(k_init[0], HYPER.replace(critic_lr=BAD).as_arrays())
    for x, y in zip(jax.tree.leaves(res.actors), jax.tree.leaves(init.actor), strict=True):
        np.testing.assert_array_equal(x[0, 0], y)
    # its curves stop at the last good chunk, its evaluations at those completed by then
    assert not np.isfinite(res.curves["critic_loss"][0, 0, 1:]).any()
    curves = _rows(out / "curves.csv")
    assert [(r["point"], r["chunk"]) for r in curves if r["point"] == "0"] == [("0", "0")]
    assert len(curves) == 1 + CFG.num_chunks
    ev = [r for r in _rows(out / "evals.csv") if r["point"] == "0"]
    assert [(r["kind"], r["sim_steps"]) for r in ev] == [("folded", "0")]  # no final one
    assert np.isnan(res.final_eval[0, 0]) and np.isfinite(res.final_eval[1, 0])
    # the summary and the table mark it, its statistics are left out; the other goes on
    s = _rows(out / "summary.csv")
    assert [r["diverged"] for r in s] == ["1", "0"]
    assert s[0]["diverged_at"] == "seed 0 chunk 1: critic_loss is nan" and s[1]["diverged_at"] == ""
    assert np.isnan(res.summary[0]["final_mean"]) and np.isfinite(res.summary[1]["final_mean"])
    table = sweep.format_table(res.summary, ["critic_lr"]).splitlines()
    assert table[0].split()[-1] == "diverged"
    assert table[2].endswith("1/1 (seed 0 chunk 1: critic_loss is nan)")
    assert table[3].endswith(" -")
    assert res.sim_steps == 100 + 300
    man = json.loads((out / "manifest.json").read_text())
    assert man["complete"] and man["summary"][0]["diverged"] == 1
    assert not (out / sweep.CHECKPOINT).exists()


def test_a_resumed_sweep_keeps_the_mask(prog, mixed, tmp_path):
    res, _, _ = mixed

    class Cut(Exception):
        pass

    def cut(piece, c, metrics):
        if c == 1:  # after the chunk where point 0 diverged, and its checkpoint
            raise Cut

    with pytest.raises(Cut), contextlib.redirect_stderr(io.StringIO()):
        sweep.run_sweep(CFG, HYPER, MIXED, 1, program=prog, out_dir=tmp_path, progress_fn=cut,
                        **{**KW, "keep_actors": False})  # fmt: skip
    assert (tmp_path / sweep.CHECKPOINT).exists()
    again, _ = _sweep(prog, MIXED, out_dir=tmp_path, resume=True, keep_actors=False)
    assert again.diverged.tolist() == res.diverged.tolist()
    for p in range(2):
        for k in res.curves:
            np.testing.assert_array_equal(again.curves[k][p], res.curves[k][p], err_msg=k)
        for k in res.evals:
            np.testing.assert_array_equal(again.evals[k][p], res.evals[k][p], err_msg=k)
    np.testing.assert_array_equal(again.final_eval, res.final_eval)
    assert [r["diverged_at"] for r in again.summary] == [r["diverged_at"] for r in res.summary]


def test_a_sweep_of_diverging_runs_ends_normally(prog):
    res, err = _sweep(prog, {"critic_lr": [BAD]}, seeds=2)
    assert res.diverged.tolist() == [["chunk 1: critic_loss is nan"] * 2]
    assert len(err.splitlines()) == 2  # one warning per run
    assert res.summary[0]["diverged"] == 2 and np.isnan(res.summary[0]["final_mean"])


def _cli(argv, capsys):
    code = 0
    try:
        cli.main(argv)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    "grid, seeds, status", [("critic_lr=1e30,1e-4", "1", 0), ("critic_lr=1e30", "2", 3)]
)
def test_the_command_line_exits_3_only_when_every_run_diverged(
    grid, seeds, status, tmp_path, capsys
):
    """Both sweeps have 2 runs: the program compiled above, from the persistent cache."""
    argv = ["sweep", "ddpg", "--set", *tiny_sets(CFG), "--grid", grid, "--seeds", seeds,
            "--out", str(tmp_path), "--no-progress"]  # fmt: skip
    code, out, err = _cli(argv, capsys)
    assert code == status, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert all(ln.startswith("jaxpre: warning: sweep point 0 ") for ln in lines[:2]), err
    assert "Traceback" not in err and "diverged" in out
    if status == 3:
        assert len(lines) == 3, "\n".join(lines)
        assert lines[-1].startswith(
            "jaxpre: error: every run of the sweep diverged (2 runs; point 0 seed 0: chunk 1: "
            "critic_loss is nan)"
        ), lines[-1]
    else:
        assert len(lines) == 1, lines
    assert (tmp_path / "summary.csv").exists()
