"""What the tests share: the tiny DDPG setting (on halfcheetah for test_ddpg.py, on the
physics-free 'toy' env for the machinery tests), the tiny ACER setting, and the loader of the
scripts under experiments/."""

import dataclasses
import importlib.util
import sys
from pathlib import Path

from jaxpre.agents import ddpg_config
from jaxpre.demos.format import random_demonstrations

# 3 chunks of 25 iterations (100 simulation steps, 50 updates each). Folded evaluation: 2
# slots of 2 envs (20-step episodes), snapshots at 0, 52, 100, 152, 200, 252 and 300
# simulation steps (every 50, rounded up to whole iterations of 4 envs); those at 0, 100,
# 200 are of the actor at a chunk's start, 300 is evaluated after the last chunk, and the
# one at 52 is still running at the end of chunk 0.
TINY_DDPG = ddpg_config.DDPGConfig(
    env="halfcheetah",
    num_envs=4,
    updates_per_step=2,
    episode_length=20,
    hidden=(16, 16),
    batch_size=16,
    buffer_size=1_000,
    learning_starts=16,
    iterations_per_chunk=25,
    total_sim_steps=300,
    demo_segment_length=5,
    demo_batch_size=4,
    eval_envs=2,
    eval_every_steps=50,
)


# The same setting on the physics-free 'toy' env (jaxpre.envs.toy, halfcheetah's sizes): for
# the tests of the machinery around the agent (sweeps, evaluation, checkpoints, kills, the
# experiment scripts), where an MJX program's compile (tens of seconds each on a CPU) buys
# nothing. test_ddpg.py and test_physics.py keep the physics.
TOY_DDPG = dataclasses.replace(TINY_DDPG, env="toy")


def synthetic_demos(obs_size=17, act_size=6, episodes=3, length=12, seed=0):
    return random_demonstrations(obs_size, act_size, episodes=episodes, length=length, seed=seed)


def tiny_sets(cfg=TINY_DDPG) -> list[str]:
    """``--set`` items that turn the command line's default DDPG config into ``cfg``."""
    out = []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        out.append(f"{f.name}=" + (",".join(map(str, v)) if isinstance(v, tuple) else str(v)))
    return out


# The tiny ACER setting of test_acer.py, test_errors.py and test_fig3.py: 2 envs x 5-step
# rollouts (40 frames per iteration), small replay and head, episodes cut at 240 frames
# (truncations inside short runs), the host env loop (test_acer tests ALE's .xla() path
# apart).
TINY_ACER = dict(
    num_envs=2,
    rollout_len=5,
    replay_frames_per_env=24,
    replay_ratio=2.0,
    hidden=32,
    env_threads=1,
    max_episode_frames=240,
    fused_env=False,
)


def load_experiment(script: str, name: str | None = None):
    """The module of ``experiments/<script>.py``, registered in ``sys.modules`` under ``name``
    (default ``script``): dataclasses look their module up there."""
    name = name or script
    path = Path(__file__).resolve().parent.parent / "experiments" / f"{script}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod
