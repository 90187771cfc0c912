"""Sweeps of continuous ACER (``jaxpre.sweep.run_sweep`` with a ``CACERConfig``): one vmapped
program equals the separate ``train_cacer`` runs, across the chunk where pretraining ends
and the chunks after it (where the batch's gate leaves the expert term out); its grid
checks and memory estimate are continuous ACER's. On the physics-free 'toy' env, as
test_cacer."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from jaxpre import sweep
from jaxpre.agents.cacer_config import CACERHyper
from jaxpre.agents.ddpg_config import DDPGHyper
from jaxpre.drivers.cacer import train_cacer
from jaxpre.errors import ConfigError
from tests.test_cacer import HYPER, TINY
from tests.tiny import synthetic_demos

CFG = dataclasses.replace(TINY, total_sim_steps=160)  # 4 chunks of 40 steps
GRID = {"pretrain_updates": [0.0, 8.0]}  # the baseline; pretraining ends in chunk 1 or 2
SEEDS = 2
KEYS = ("critic_loss", "policy_loss", "kl", "q", "v", "expert_x", "pretraining")


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos()


@pytest.fixture(scope="module")
def swept(demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep-cacer")
    res = sweep.run_sweep(
        CFG, HYPER, GRID, SEEDS, demos=demos, out_dir=out, progress=False, keep_actors=True
    )
    return res, out


@pytest.fixture(scope="module")
def separate(demos, tmp_path_factory):
    """The 4 runs one by one; point 0 (no pretraining) WITHOUT demonstrations."""
    root = tmp_path_factory.mktemp("separate-cacer")
    runs = {}
    for p, pu in enumerate(GRID["pretrain_updates"]):
        for s in range(SEEDS):
            evals: list = []
            _, rows = train_cacer(
                CFG, HYPER.replace(pretrain_updates=pu), seed=s,
                demos=demos if p else None, run_dir=root / f"{p}-{s}", progress=False,
                evals=evals,
            )  # fmt: skip
            runs[p, s] = rows, evals
    return runs


def test_vmapped_cacer_sweep_equals_separate_runs(swept, separate):
    res, _ = swept
    assert res.batch == 4 and res.curves["critic_loss"].shape == (2, SEEDS, CFG.num_chunks)
    for (p, s), (rows, evals) in separate.items():
        msg = f"point {p} seed {s}: "
        for k in ("sim_steps", "train_steps"):
            np.testing.assert_array_equal(
                res.curves[k][p, s], [r[k] for r in rows], err_msg=msg + k
            )
        for k in KEYS:
            np.testing.assert_allclose(
                res.curves[k][p, s], [r[k] for r in rows], rtol=2e-4, atol=2e-4, err_msg=msg + k
            )
        np.testing.assert_array_equal(
            res.evals["sim_steps"][p, s], [e["sim_steps"] for e in evals], err_msg=msg
        )
        np.testing.assert_allclose(
            res.evals["eval_return"][p, s], [e["eval_return"] for e in evals],
            rtol=1e-3, atol=1e-3, err_msg=msg,
        )  # fmt: skip
    pre = res.curves["pretraining"]
    assert (pre[0] == 0).all()  # the baseline never pretrains
    # point 1 pretrains first, then no run does: the last chunks ran under the closed gate
    assert (pre[1, :, 0] == 1).all() and (pre[1, :, -1] == 0).all()
    # the runs really differ (seeds and grid values reach the batch members)
    cl = res.curves["critic_loss"]
    assert not np.allclose(cl[0, 0], cl[0, 1]) and not np.allclose(cl[0, 0], cl[1, 0])


def test_cacer_sweep_outputs_name_the_agent(swept):
    import json

    res, out = swept
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["algo"] == "acer-continuous-sweep" and manifest["complete"]
    assert (out / "evals.csv").exists() and (out / "summary.csv").exists()
    assert res.memory["replay_setting"] == "replay_rollouts"
    # replay: (2 obs + 3 action-sized fields + reward, terminated, truncated) float32 per step
    o, a = 17, 6
    per_step = (2 * o + 3 * a + 3) * 4
    assert res.memory["replay_bytes_per_transition"] == per_step
    capacity = CFG.replay_rollouts * CFG.num_envs * CFG.rollout_len
    assert res.memory["replay_bytes"] == res.batch * capacity * per_step


@pytest.mark.parametrize(
    "grid, msg",
    [
        ({"rollout_len": [5, 10]}, "static CACERConfig field"),
        ({"method": ["none"]}, "names DDPG's methods"),
        ({"tau": [0.01]}, "unknown grid key 'tau'; sweepable \\(traced CACERHyper\\)"),
        ({"delta": [0.0]}, "delta"),
    ],
)
def test_cacer_grid_checks(grid, msg):
    with pytest.raises(ConfigError, match=msg):
        sweep.check_grid(grid, CACERHyper)


def test_cacer_grid_keys_and_hyper_class():
    assert sweep.check_grid({"c": [1, 5], "avg_decay": [0.99]}, CACERHyper) == {
        "c": [1.0, 5.0],
        "avg_decay": [0.99],
    }
    h = sweep.batch_hyper(HYPER, [{"c": 1.0}, {"c": 5.0}])
    assert isinstance(h, CACERHyper) and np.asarray(h.c).tolist() == [1.0, 5.0]
    assert np.asarray(h.delta).tolist() == [HYPER.delta] * 2
    with pytest.raises(ConfigError, match="sweeps CACERHyper values, got a DDPGHyper"):
        sweep.run_sweep(CFG, DDPGHyper(), None, 1, progress=False)


def test_the_sweep_acer_command_runs_the_same_sweep(swept, demos, tmp_path, capsys):
    """``jaxpre sweep acer`` with the tiny config as --set items builds the sweep of
    ``swept`` (same config, hyperparameters, grid, seeds and demonstrations) and writes
    the same curves."""
    import csv

    from jaxpre import cli
    from tests.tiny import tiny_sets

    demo_file = demos.save(tmp_path / "demos.npz")
    out = tmp_path / "cli"
    cli.main(
        ["sweep", "acer", "--env", "toy", "--set", *tiny_sets(CFG), "replay_ratio=1",
         "--grid", "pretrain_updates=0,8", "--seeds", str(SEEDS), "--demos", demo_file,
         "--out", str(out), "--no-progress", "--checkpoint-every", "0"]
    )  # fmt: skip
    assert "pretrain_updates" in capsys.readouterr().out  # the summary table

    def rows(path):
        with open(path, newline="") as f:
            return list(csv.DictReader(f))

    got, want = rows(out / "curves.csv"), rows(swept[1] / "curves.csv")
    assert len(got) == len(want) == 2 * SEEDS * CFG.num_chunks
    assert got[0].keys() == want[0].keys()
    for g, w in zip(got, want, strict=True):
        for k in ("pretrain_updates", "seed", "sim_steps", "train_steps", "pretraining"):
            assert g[k] == w[k], k
        for k in ("critic_loss", "policy_loss", "train_return"):
            np.testing.assert_allclose(float(g[k]), float(w[k]), rtol=1e-5, atol=1e-6)


INIT_OF_TEN = textwrap.dedent(
    """
    import dataclasses, os
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:2])  # a 2-core CPU's pool
    import jax, jax.numpy as jnp
    from jaxpre import sweep
    from tests.test_cacer import HYPER, TINY
    from tests.tiny import synthetic_demos
    cfg = dataclasses.replace(TINY, hidden=(64, 64))
    program = sweep.make_program(cfg, synthetic_demos(), batch=10)
    hyper = jax.tree.map(lambda x: jnp.full((10,), x), HYPER.as_arrays())
    jax.block_until_ready(program.init(jax.random.split(jax.random.PRNGKey(0), 10), hyper))
    print("init done")
    """
)


@pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="pins the subprocess to two cores (Linux); the hang needs a pool of two threads",
)
def test_the_init_of_ten_runs_does_not_wedge_a_two_core_cpu():
    """Ten runs' init on two cores ends. Under ``vmap`` the networks' orthogonal initialisers
    were batched QRs, and two of them at (64, 64) in one program, 10 runs each, hung XLA:CPU's
    intra-op pool for good (every worker inside jaxlib's ParallelBatchMap, waiting); the
    sweep's init now runs one run after another. In a subprocess: a hang cannot be undone."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root), "JAX_PLATFORMS": "cpu"}
    try:
        out = subprocess.run(
            [sys.executable, "-c", INIT_OF_TEN], cwd=root, env=env, capture_output=True,
            text=True, timeout=240,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        pytest.fail("the init of 10 continuous-ACER runs did not end in 240 s (wedged)")
    assert out.returncode == 0 and "init done" in out.stdout, out.stderr[-2000:]
