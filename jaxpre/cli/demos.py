"""``jaxpre demos expert``, ``jaxpre demos collect`` and ``jaxpre demos atari``: train an
expert, and record demonstrations with a saved policy on Brax/MJX or Atari."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import jax
import tyro

from jaxpre.cli.args import check_args
from jaxpre.cli.train import TrainDDPG, ddpg_from_args
from jaxpre.demos import collect as demo_collect
from jaxpre.drivers.acer import load_acer_policy, make_policy_fn
from jaxpre.drivers.ddpg import last_eval_return, save_ddpg_policy, train_ddpg
from jaxpre.envs import atari
from jaxpre.envs.brax import make_env
from jaxpre.envs.physics import DEFAULT_PHYSICS, recorded_physics
from jaxpre.errors import NON_NEGATIVE, SIZE, ConfigError, UserError
from jaxpre.policies import load_policy


@dataclass
class DemosExpert:
    """Train an expert with the baseline algorithm (no demonstrations) and save its policy."""

    algo: Literal["ddpg"] = "ddpg"
    """Algorithm of the expert (ACER experts: `make demos-atari`)."""
    env: str = "halfcheetah"
    """Brax task."""
    backend: str = "mjx"
    """Brax backend (all but mjx with --physics brax)."""
    physics: Literal["brax", "fast", "warp"] = DEFAULT_PHYSICS
    """Physics setting (see `jaxpre train ddpg --help`)."""
    preset: Literal["paper", "gpu", "quickstart"] = "gpu"
    """Static preset of the training run (see `jaxpre train ddpg --help`)."""
    hyper_preset: Literal["tuned", "paper", "lillicrap"] = "tuned"
    """Hyperparameter preset (see `jaxpre train ddpg --help`)."""
    total_sim_steps: int = 300_000
    """A modest budget: the paper's experts are good but not optimal."""
    seed: int = 0
    """Random seed."""
    out: str | None = None
    """Policy folder to write (default data/experts/ENV)."""
    run_dir: str | None = None
    """Training logs and checkpoint (default runs/expert-ENV)."""
    resume: bool = True
    """Continue from run_dir's checkpoint if there is one (same settings only)."""
    keep: Literal["best", "last"] = "best"
    """Save the actor of the best evaluation (one every eval_every_steps, folded into
    training) or the last one. DDPG often collapses late on hopper and walker2d; 'best'
    keeps the policy before that."""
    eval_every_steps: int | None = None
    """Simulation steps between evaluations (default: the preset's, 10,000)."""
    set: tuple[str, ...] = ()
    """Overrides KEY=VALUE of DDPGConfig / DDPGHyper fields."""


def demos_expert_main(argv):
    a = tyro.cli(DemosExpert, args=argv, prog="jaxpre demos expert")
    t = TrainDDPG(
        env=a.env,
        backend=a.backend,
        physics=a.physics,
        preset=a.preset,
        hyper_preset=a.hyper_preset,
        total_sim_steps=a.total_sim_steps,
        eval_every_steps=a.eval_every_steps,
        seed=a.seed,
        set=a.set,
    )
    config, hyper = ddpg_from_args(t)
    if a.keep == "best" and not config.eval_slots:
        raise ConfigError("--keep best needs evaluations: --eval-every-steps > 0")
    out = a.out or f"data/experts/{a.env}"
    best: dict = {}
    evals: list = []
    state, rows = train_ddpg(
        config,
        hyper,
        seed=a.seed,
        run_dir=a.run_dir or f"runs/expert-{a.env}",
        resume=a.resume,
        best=best,
        evals=evals,
    )
    keep_best = a.keep == "best" and "actor" in best
    save_ddpg_policy(out, state, config, rows, best=best if keep_best else None, evals=evals)
    ret = best["eval_return"] if keep_best else last_eval_return(rows, evals)
    print(f"expert for {a.env} ({'best' if keep_best else 'last'}, eval return {ret}) -> {out}")


@dataclass
class DemosCollect:
    """Roll out a saved expert policy in vmapped envs and write a demonstration file."""

    policy: str = "data/experts/halfcheetah"
    """Policy folder written by `jaxpre demos expert`."""
    env: str | None = None
    """Brax task (default: the policy's own)."""
    backend: str | None = None
    """Brax backend (default: the policy's own)."""
    physics: Literal["brax", "fast", "warp"] | None = None
    """Physics setting of the rollouts (see `jaxpre train ddpg --help`; default: the one the
    policy was trained in, 'brax' for policies saved before the setting was recorded)."""
    episodes: int = 10
    """Number of complete episodes to record."""
    episode_length: int = 1000
    """Time limit of each episode."""
    noise_std: float = 0.0
    """Gaussian exploration noise on the expert's actions (off by default)."""
    seed: int = 0
    """Random seed."""
    out: str | None = None
    """Output .npz (default data/demos/ENV.npz)."""


def policy_physics(meta):
    """The physics setting a saved policy was trained in: its record, or 'brax' for one
    saved before policies recorded it (brax's own model files were then the only setting)."""
    return recorded_physics(meta.get("extra") or {})


def demos_collect_main(argv):
    a = tyro.cli(DemosCollect, args=argv, prog="jaxpre demos collect")
    check_args(
        {"episodes": a.episodes, "episode_length": a.episode_length, "noise_std": a.noise_std},
        {"episodes": SIZE, "episode_length": SIZE, "noise_std": NON_NEGATIVE},
    )
    actor_fn, params, meta = load_policy(a.policy)
    env_name = a.env or meta["env"]
    if env_name != meta["env"]:
        raise UserError(f"policy {a.policy} was trained on {meta['env']}, not {env_name}")
    physics = a.physics or policy_physics(meta)
    env = make_env(
        env_name,
        backend=a.backend or meta["backend"],
        num_envs=a.episodes,
        episode_length=a.episode_length,
        physics=physics,
    )
    d = demo_collect.collect(
        env,
        lambda obs: actor_fn(params, obs),
        jax.random.PRNGKey(a.seed),
        a.episodes,
        noise_std=a.noise_std,
        policy_source=str(a.policy),
        extra={"policy": meta, "physics": physics},
    )
    out = a.out or f"data/demos/{env_name}.npz"
    d.save(out)
    r = d.returns
    print(
        f"{d.num_episodes} episodes, {d.num_steps} steps, expert return "
        f"{r.mean():.1f} +- {r.std():.1f} -> {out}"
    )


@dataclasses.dataclass
class DemosAtariArgs:
    """Record Atari demonstrations with a saved ACER policy (`jaxpre train acer --save-policy`)."""

    policy: str = "data/experts/breakout"
    """Policy folder."""
    episodes: int = 10
    """Number of complete episodes to record."""
    num_envs: int = 4
    """Parallel envs while recording."""
    seed: int = 0
    """Random seed (env and action sampling)."""
    out: str | None = None
    """Output .npz (default data/demos/GAME.npz)."""
    compress: bool = True
    """Write a compressed .npz (LZMA members: the five games' frames shrank 67-340-fold;
    writing and loading are slower)."""


def demos_atari_main(argv):
    """``jaxpre demos atari ...``: the expert samples from its softmax policy."""
    a = tyro.cli(DemosAtariArgs, args=list(argv), prog="jaxpre demos atari")
    config, params, meta = load_acer_policy(a.policy)
    config = dataclasses.replace(config, num_envs=a.num_envs)
    env = atari.HostAtari(config.env_spec, seed=a.seed)
    policy = make_policy_fn(config, params, env.num_actions, seed=a.seed)
    d = demo_collect.collect_host(
        env,
        policy,
        a.episodes,
        policy_source=str(a.policy),
        env_id=config.game,
        extra={"policy": meta},
    )
    env.close()
    out = a.out or f"data/demos/{config.game}.npz"
    d.save(out, compress=a.compress)
    r = d.returns
    print(f"{d.num_episodes} episodes, {d.num_steps} steps, return {r.mean():.1f} -> {out}")
