"""`make bench-ddpg`: DDPG throughput on the GPU, one seed, per task and env batch.

For each task and each of 128 and 1024 envs (the 'gpu' preset's ratio: num_envs / 2
updates after each vectorised env step), in one process:

* env only: a jitted scan of env steps with random actions (simulation steps/s);
* DDPG chunks during pretraining and after it, timed with the *same* compiled program
  (the phase is a traced hyperparameter), giving simulation and training steps/s and the
  cost of pretraining as the ratio of the two times;
* compile time of the training chunk.

Where time goes: env share = (env-only time for the chunk's steps) / (chunk time); the
rest is the gradient updates (the host only dispatches one program per chunk).
Writes results/bench/ddpg-<card>.json (appending per config, so a cut run keeps what it
measured) and prints a table.

    python experiments/bench_ddpg.py [--envs halfcheetah,hopper] [--num-envs 128,1024]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

from jaxpre.agents import ddpg, ddpg_config
from jaxpre.demos.format import random_demonstrations
from jaxpre.envs.physics import DEFAULT_PHYSICS, PHYSICS
from jaxpre.train import device_info, git_revision


def timed(f, *a):
    t = time.perf_counter()
    out = f(*a)
    jax.block_until_ready(out)
    return out, time.perf_counter() - t


def bench_one(env_name: str, num_envs: int, iters: int, physics: str = DEFAULT_PHYSICS) -> dict:
    cfg = dataclasses.replace(
        ddpg_config.CONFIG_PRESETS["gpu"],
        env=env_name,
        num_envs=num_envs,
        updates_per_step=num_envs // 2,
        iterations_per_chunk=iters,
        buffer_size=1_000_000,
        eval_every_steps=0,  # training alone (experiments/bench_eval.py times evaluation)
        physics=physics,
    )
    agent0 = ddpg.make_ddpg(cfg)
    env = agent0.env
    demos = random_demonstrations(
        env.observation_size,
        env.action_size,
        episodes=4,
        length=100,
        env_id=env.name,
        backend=env.backend,
    )
    agent = ddpg.make_ddpg(cfg, demos)
    arrays = ddpg.demo_arrays(demos, cfg)

    # env only
    def env_scan(s, key):
        def body(s, k):
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            return env.step(s, a)[0], None

        return jax.lax.scan(body, s, jax.random.split(key, iters))[0]

    env_scan = jax.jit(env_scan)
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    s, t_env_compile = timed(env_scan, s, jax.random.PRNGKey(1))
    s, t_env = timed(env_scan, s, jax.random.PRNGKey(2))

    # full chunks, same program, two phases
    pre = ddpg_config.DDPGHyper(pretrain_updates=1e12).as_arrays()
    plain = ddpg_config.DDPGHyper(pretrain_updates=0.0).as_arrays()
    state = jax.jit(agent.init)(jax.random.PRNGKey(0), pre)
    chunk = jax.jit(lambda s, h, d: agent.chunk(s, h, d, agent.pretraining(s, h)))
    (state, _), t_compile = timed(chunk, state, pre, arrays)
    (state, _), t_pre = timed(chunk, state, pre, arrays)
    (state, _), t_plain = timed(chunk, state, plain, arrays)
    (state, m), t_plain2 = timed(chunk, state, plain, arrays)
    t_plain = min(t_plain, t_plain2)
    sim = num_envs * iters
    upd = cfg.updates_per_step * iters
    assert len(agent.trace_count) == 1
    return {
        "env": env_name,
        "num_envs": num_envs,
        "updates_per_step": cfg.updates_per_step,
        "iterations_timed": iters,
        "env_only_sim_steps_per_s": sim / t_env,
        "env_compile_s": t_env_compile - t_env,
        "plain_sim_steps_per_s": sim / t_plain,
        "plain_train_steps_per_s": upd / t_plain,
        "pretrain_sim_steps_per_s": sim / t_pre,
        "pretrain_train_steps_per_s": upd / t_pre,
        "pretrain_cost_ratio": t_pre / t_plain,
        "chunk_compile_s": t_compile - t_pre,
        "env_share_of_plain_chunk": t_env / t_plain,
        "final_critic_loss": float(m["critic_loss"]),
    }


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--envs", default="halfcheetah,hopper,walker2d")
    p.add_argument("--num-envs", default="128,1024")
    p.add_argument("--iters", type=int, default=20)
    # the committed results/bench/ddpg-*.json ran on 'brax', before 'fast' was the default
    p.add_argument("--physics", default=DEFAULT_PHYSICS, choices=PHYSICS)
    p.add_argument("--out", default=None)
    a = p.parse_args()
    dev = device_info()
    card = dev["kind"].replace(" ", "-")
    out = Path(a.out or f"results/bench/ddpg-{card}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "device": dev,
        "git_revision": git_revision(),
        "jax": jax.__version__,
        "command": "python experiments/bench_ddpg.py",
        "physics": a.physics,
        "results": [],
    }
    for e in a.envs.split(","):
        for n in (int(x) for x in a.num_envs.split(",")):
            r = bench_one(e, n, a.iters, a.physics)
            report["results"].append(r)
            out.write_text(json.dumps(report, indent=2))
            print(
                f"{e:12s} {n:5d} envs | env {r['env_only_sim_steps_per_s']:9.0f} sim/s | "
                f"ddpg {r['plain_sim_steps_per_s']:9.0f} sim/s "
                f"{r['plain_train_steps_per_s']:8.0f} upd/s | "
                f"pretrain x{r['pretrain_cost_ratio']:.2f}"
                f" | env share {r['env_share_of_plain_chunk']:.2f} | compile "
                f"{r['chunk_compile_s']:.0f} s",
                flush=True,
            )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
