"""Continuous ACER on halfcheetah at quickstart scale, on a CPU, plus a random-policy
baseline measured the same way (the folded evaluation's start states, ``eval_envs``
episodes of ``episode_length`` steps, undiscounted return).

    python -m experiments.cacer_cpu [OUT] [TOTAL_SIM_STEPS]

Writes OUT/run/ (log.csv, evals.csv, manifest.json, checkpoint.npz; rerunning resumes),
OUT/baseline.json (uniform random actions in [-1, 1] and the initial Gaussian policy's
samples) and OUT/returns.png. Default OUT: results/acer-continuous/cpu.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp

from experiments.cacer_compare import SCALES
from jaxpre.agents.cacer import make_cacer
from jaxpre.drivers.cacer import train_cacer
from jaxpre.plotting import plot_runs

STEPS = 400_000  # the default TOTAL_SIM_STEPS
# the settings of cacer_compare's 'cpu' scale (the quickstart preset, longer, with Wang et
# al.'s replay ratio 4, 8 replay updates at most, and a narrower initial policy, std 0.6; a
# pilot with lr 3e-4, replay ratio 2 and std 1 had not moved the policy's mean after 40k
# steps), one seed, no demonstrations
HYPER = SCALES["cpu"].hyper
SEED = 0


def baseline_returns(agent, key, policy) -> float:
    """Mean return of ``policy(key, obs) -> action`` over the eval envs' episodes."""
    env = agent.eval_env

    def body(carry, k):
        s, ret, alive = carry
        s, out = env.step(s, jnp.clip(policy(k, s.obs), -1.0, 1.0))
        ret = ret + alive * out.reward
        alive = alive * (1.0 - jnp.maximum(out.terminated, out.truncated))
        return (s, ret, alive), None

    n = env.num_envs
    init = (env.reset(agent.eval_start_key(key)), jnp.zeros(n), jnp.ones(n))
    keys = jax.random.split(jax.random.fold_in(key, 7), env.episode_length)
    (_, ret, _), _ = jax.lax.scan(body, init, keys)
    return float(jnp.mean(ret))


def main(argv=None):
    p = argparse.ArgumentParser(
        prog="python -m experiments.cacer_cpu", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("out", nargs="?", type=Path, default=Path("results/acer-continuous/cpu"))
    p.add_argument("total_sim_steps", nargs="?", type=int, default=STEPS)
    a = p.parse_args(argv)
    if a.total_sim_steps < 1:
        p.error(f"TOTAL_SIM_STEPS must be >= 1, got {a.total_sim_steps}")
    out = a.out
    config = dataclasses.replace(SCALES["cpu"].config, total_sim_steps=a.total_sim_steps)
    evals: list = []
    state, rows = train_cacer(
        config, HYPER, seed=SEED, run_dir=out / "run", evals=evals, progress=False
    )
    wall = sum(float(r["wall_s"]) for r in rows)  # the chunks' wall time, compile included
    agent = make_cacer(config)
    k_init = jax.random.split(jax.random.PRNGKey(SEED))[0]
    state0 = jax.jit(agent.init)(k_init, HYPER.as_arrays())
    a_dim = agent.env.action_size

    def uniform(k, obs):
        return jax.random.uniform(k, (obs.shape[0], a_dim), minval=-1.0, maxval=1.0)

    def gaussian(params):
        def act(k, obs):
            mean, log_std = agent.policy_fn(params, obs)
            return mean + jnp.exp(log_std) * jax.random.normal(k, mean.shape)

        return jax.jit(act)

    def final_mean(k, obs):
        return agent.actor_fn(state.actor, obs)

    base = {
        "uniform_random": baseline_returns(agent, k_init, jax.jit(uniform)),
        "initial_gaussian_policy": baseline_returns(agent, k_init, gaussian(state0.actor)),
        "final_gaussian_policy": baseline_returns(agent, k_init, gaussian(state.actor)),
        "final_mean_policy": baseline_returns(agent, k_init, jax.jit(final_mean)),
        "episodes": config.eval_envs,
        "episode_length": config.episode_length,
        "train_wall_s": wall,
        "sim_steps": rows[-1]["sim_steps"],
        "train_steps": rows[-1]["train_steps"],
        "evals": [(r["sim_steps"], r["eval_return"]) for r in evals],
    }
    (out / "baseline.json").write_text(json.dumps(base, indent=1) + "\n")
    plot_runs([out / "run"], out / "returns.png", title="continuous ACER, halfcheetah (CPU)",
              labels=["continuous ACER"])  # fmt: skip
    print(json.dumps(base))


if __name__ == "__main__":
    main()
