"""experiments/gpu_ddpg.py's expert job on the physics-free 'toy' env: seeds vmapped, every
snapshot of every seed evaluated at the end, the best kept as the expert, and its
demonstrations recorded in the physics it was trained in."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from jaxpre.demos import format as demo_format
from jaxpre.envs.physics import DEFAULT_PHYSICS
from jaxpre.policies import load_policy

from tiny import TOY_DDPG, load_experiment


@pytest.fixture(scope="module")
def gd():
    return load_experiment("gpu_ddpg")


def test_experts_seeds_arguments(gd):
    argv = ["OUT", "walker2d", "--preset", "gpu", "--seeds", "8", "--steps", "1500000"]
    assert gd.experts_seeds_args([*argv, "--physics", "brax"]) == {
        "out": "OUT", "envs": ["walker2d"], "seeds": 8, "steps": 1_500_000, "preset": "gpu",
        "physics": "brax",
    }  # fmt: skip
    assert gd.experts_seeds_args(argv)["physics"] == DEFAULT_PHYSICS
    default = gd.experts_seeds_args(["OUT", "hopper", "walker2d"])
    assert (default["envs"], default["seeds"], default["steps"], default["preset"]) == (
        ["hopper", "walker2d"], 4, 1_000_000, "gpu-wide",
    )  # fmt: skip
    assert gd.EXPERT_PRESETS["gpu"].eval_every_steps == 0  # evaluated at the end, not folded
    assert gd.EXPERT_PRESETS["gpu"].num_envs == 128 and gd.EXPERT_PRESETS["gpu-wide"] is gd.WIDE
    for bad in (["OUT"], ["OUT", "hopper", "--preset", "tiny"], ["OUT", "hopper", "--seeds", "0"]):
        with pytest.raises(SystemExit):
            gd.experts_seeds_args(bad)


def test_experts_seeds_keeps_the_best_snapshot_and_records_its_physics(gd, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the job writes data/experts/ENV and data/demos/ENV.npz
    cfg = dataclasses.replace(TOY_DDPG, eval_envs=2, episode_length=30)  # physics: the call's
    monkeypatch.setitem(gd.EXPERT_PRESETS, "tiny", cfg)
    gd.experts_seeds(
        tmp_path / "out", ["toy"], 2, 300, snap_every=1, episodes=3, preset="tiny", physics="brax"
    )
    curves = json.loads((tmp_path / "out" / "toy" / "curves.json").read_text())
    rets = np.asarray(curves["eval_return"])  # [snapshot, seed]
    assert rets.shape == (len(curves["snapshot_sim_steps"]), 2) and rets.shape[0] >= 2
    k, s = curves["kept"]["snapshot"], curves["kept"]["seed"]
    assert curves["kept"]["eval_return"] == rets.max() == rets[k, s]
    assert curves["preset"] == "tiny" and curves["snapshot_sim_steps"][-1] == 300
    _, _, meta = load_policy("data/experts/toy")
    assert meta["extra"]["preset"] == "tiny" and meta["extra"]["physics"] == "brax"
    assert meta["extra"]["seed"] == s
    d = demo_format.load("data/demos/toy.npz")
    assert d.num_episodes == 3
    assert d.metadata["extra"]["physics"] == "brax"  # collected in the expert's physics
    assert (tmp_path / "out" / "toy" / "toy.npz").exists()
