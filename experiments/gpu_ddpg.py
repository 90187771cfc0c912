"""GPU jobs for the DDPG half: experts, demonstrations and the 1M-step baseline.

    python experiments/gpu_ddpg.py experts [ENV ...] [--no-eval]   # data/experts/ENV
    python experiments/gpu_ddpg.py demos ENV [EPISODES] [EPISODE_LENGTH]
    python experiments/gpu_ddpg.py baseline1m [LR_PRESET ...]
    python experiments/gpu_ddpg.py experts-seeds OUT ENV [ENV ...] [--preset gpu] [--seeds N]
        [--steps N] [--physics brax]                 # several seeds vmapped, best snapshot kept
    python experiments/gpu_ddpg.py fig2-deferred OUT ENV [SEEDS]      # Figure 2, one task

Each job writes its logs and manifests under results/ and prints one summary line per run.
`make demos ENV=...` calls the first two; the wide-batch settings are the 'gpu-wide' preset
below (1024 envs, 512 updates per step: the paper's ratio of two simulation steps per update).
``--no-eval`` skips the expert's evaluation episodes, to save device time; the
demonstrations' returns then measure the expert.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

import jax

from jaxpre.agents import ddpg, ddpg_config
from jaxpre.cli.demos import demos_collect_main
from jaxpre.demos import format as demo_format
from jaxpre.drivers import ddpg as ddpg_driver
from jaxpre.envs.brax import make_env
from jaxpre.envs.physics import DEFAULT_PHYSICS, PHYSICS

# these jobs evaluate on their own (separately, or all snapshots at the end): no folded
# evaluation, whose slots would add ~1,000 envs to every physics step at 1024 envs
WIDE = dataclasses.replace(
    ddpg_config.CONFIG_PRESETS["gpu"],
    num_envs=1024,
    updates_per_step=512,
    iterations_per_chunk=25,
    eval_every_steps=0,
)
EXPERT_STEPS = 300_000
# the experts' settings by name (``experts-seeds --preset``): the wide batch, or the 'gpu'
# preset of Figure 2 (128 envs, 64 updates per step), which learned walker2d better there
# (the baseline's mean 1,208 at 1M steps, against the wide batch's best snapshot, 980)
EXPERT_PRESETS = {
    "gpu-wide": WIDE,
    "gpu": dataclasses.replace(ddpg_config.CONFIG_PRESETS["gpu"], eval_every_steps=0),
}


def _keep(run_dir: str, dest: str):
    d = Path(dest)
    d.mkdir(parents=True, exist_ok=True)
    for f in ("log.csv", "manifest.json"):
        if (Path(run_dir) / f).exists():
            shutil.copy(Path(run_dir) / f, d / f)


def experts(envs, evaluate=True):
    for env in envs or ("halfcheetah", "hopper", "walker2d"):
        cfg = dataclasses.replace(WIDE, env=env, total_sim_steps=EXPERT_STEPS)
        hyper = ddpg_config.PRESETS["tuned"]
        t = time.time()
        best: dict = {}
        state, rows = ddpg_driver.train_ddpg(
            cfg,
            hyper,
            seed=0,
            run_dir=f"runs/expert-{env}",
            eval_every=4 if evaluate else 0,
            checkpoint_every=10**6,
            progress=False,
            best=best,
        )
        ddpg_driver.save_ddpg_policy(  # the best evaluation's actor, as `jaxpre demos expert`
            f"data/experts/{env}",
            state,
            cfg,
            rows,
            extra={"preset": "gpu-wide", "hyper_preset": "tuned"},
            best=best,
        )
        _keep(f"runs/expert-{env}", f"results/experts/{env}")
        ev = [r["eval_return"] for r in rows if "eval_return" in r]
        print(
            f"EXPERT {env}: {rows[-1]['sim_steps']} sim steps, {rows[-1]['train_steps']} "
            f"updates, eval returns {[round(x, 1) for x in ev]}, {time.time() - t:.0f} s"
        )


def experts_seeds(
    out,
    envs,
    seeds=4,
    steps=1_000_000,
    snap_every=None,
    episodes=10,
    preset="gpu-wide",
    physics=DEFAULT_PHYSICS,
):
    """Experts from ``seeds`` vmapped baseline runs per task (``EXPERT_PRESETS[preset]``),
    with no evaluation during training: the actor is copied to the host every
    ``snap_every`` chunks (default: every 51,200 simulation steps or so), and all the
    snapshots of all seeds are evaluated at the end in ONE vmapped evaluation (a batched
    MJX step costs about the same at 10 envs as at 1000, so this costs one evaluation's
    wall time). The best (snapshot, seed) is kept as data/experts/ENV and records
    ``episodes`` demonstration episodes. Everything lands in OUT/ENV/ as it comes."""
    import jax.numpy as jnp
    import numpy as np

    from jaxpre.sweep import run_keys

    for env in envs:
        t0 = time.time()
        o = Path(out) / env
        o.mkdir(parents=True, exist_ok=True)
        cfg = dataclasses.replace(
            EXPERT_PRESETS[preset], env=env, total_sim_steps=steps, physics=physics
        )
        every = snap_every or max(1, round(51_200 / cfg.sim_steps_per_chunk))
        hyper_p = ddpg_config.PRESETS["tuned"]
        agent = ddpg.make_ddpg(cfg)
        hyper = jax.tree.map(lambda *x: jnp.stack(x), *[hyper_p.as_arrays()] * seeds)
        k_init, _ = run_keys(range(seeds))
        state = jax.jit(jax.vmap(agent.init))(k_init, hyper)
        chunk = jax.jit(jax.vmap(agent.chunk, in_axes=(0, 0, None)), donate_argnums=0)
        rows, snaps = [], []
        for c in range(cfg.num_chunks):
            state, m = chunk(state, hyper, None)
            row = {k: np.asarray(v).tolist() for k, v in jax.device_get(m).items()}
            row["wall_s"] = time.time() - t0
            rows.append(row)
            if (c + 1) % every == 0 or c == cfg.num_chunks - 1:
                snaps.append((c, int(row["sim_steps"][0]), jax.device_get(state.actor)))
            (o / "train_rows.json").write_text(json.dumps(rows))
        t_train = time.time() - t0
        print(
            f"EXPERT {env}: trained {seeds} seeds x {rows[-1]['sim_steps'][0]} steps "
            f"in {t_train:.0f} s",
            flush=True,
        )
        K = len(snaps)
        actors = jax.tree.map(lambda *x: np.concatenate(x, 0), *[s[2] for s in snaps])  # [K*S]
        keys = jax.random.split(jax.random.PRNGKey(1), K * seeds)
        te = time.time()
        rets = np.asarray(jax.jit(jax.vmap(agent.evaluate))(actors, keys)).reshape(K, seeds)
        t_eval = time.time() - te
        k_best, s_best = np.unravel_index(int(np.argmax(rets)), rets.shape)
        best_actor = jax.tree.map(lambda x: x[k_best * seeds + s_best], actors)
        curves = {
            "env": env,
            "seeds": seeds,
            "config": dataclasses.asdict(cfg),
            "preset": preset,
            "hyper_preset": "tuned",
            "device": jax.devices()[0].device_kind,
            "snapshot_chunks": [s[0] for s in snaps],
            "snapshot_sim_steps": [s[1] for s in snaps],
            "eval_return": rets.tolist(),  # [snapshot, seed], 10 deterministic episodes each
            "kept": {
                "snapshot": int(k_best),
                "seed": int(s_best),
                "eval_return": float(rets[k_best, s_best]),
            },
            "train_s": t_train,
            "eval_s": t_eval,
        }
        (o / "curves.json").write_text(json.dumps(curves, indent=1))
        print(
            f"EXPERT {env}: eval of {K} snapshots x {seeds} seeds in {t_eval:.0f} s; best "
            f"{rets.max():.1f} (seed {s_best}, {snaps[k_best][1]} steps); final "
            f"{np.round(rets[-1], 1).tolist()}; max per seed {np.round(rets.max(0), 1).tolist()}",
            flush=True,
        )
        rows_best = [{"sim_steps": snaps[k_best][1], "eval_return": float(rets[k_best, s_best])}]
        ddpg_driver.save_ddpg_policy(
            f"data/experts/{env}",
            state.replace(actor=best_actor),
            cfg,
            rows_best,
            extra={
                "preset": preset,
                "hyper_preset": "tuned",
                "seed": int(s_best),
                "seeds_trained": seeds,
                "kept": "best of snapshots x seeds",
            },
        )
        collect(env, episodes)
        shutil.copytree(f"data/experts/{env}", o / "expert", dirs_exist_ok=True)
        shutil.copy(f"data/demos/{env}.npz", o / f"{env}.npz")
        print(f"EXPERT {env}: done in {time.time() - t0:.0f} s", flush=True)


def fig2_deferred(out, env, seeds=8, steps=1_000_000, pretrain=30_000, eval_block=40):
    """Figure 2 for one task: baseline and pretraining (lambda_Q = lambda_pi = 1, ``pretrain``
    updates), ``seeds`` each, 'gpu' preset, in one vmapped program. The actor is copied to
    the host after every chunk (12,800 simulation steps) and the snapshots are evaluated
    ``eval_block`` chunks at a time in one batched call (10 deterministic episodes each), so
    evaluation costs a few batched episodes in all. OUT/curves.json is rewritten after every
    block."""
    import numpy as np

    from jaxpre.sweep import batch_hyper, make_program, run_keys

    t0 = time.time()
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    # on 'brax', as results/fig2/halfcheetah-h100-partial ran (before 'fast' was the default)
    cfg = dataclasses.replace(
        ddpg_config.CONFIG_PRESETS["gpu"], env=env, total_sim_steps=steps, physics="brax"
    )
    d = demo_format.load(
        f"data/demos/{env}.npz",
        env=make_env(env, backend=cfg.backend, physics=cfg.physics),
        segment_length=cfg.demo_segment_length,
    )
    points = [{"pretrain_updates": 0.0}, {"pretrain_updates": float(pretrain)}]
    B = len(points) * seeds
    prog = make_program(cfg, d, batch=B)
    hyper = batch_hyper(ddpg_config.PRESETS["tuned"], [p for p in points for _ in range(seeds)])
    k_init, k_eval = run_keys(list(range(seeds)) * len(points))
    arrays = ddpg.demo_arrays(d, cfg)
    state = prog.init(k_init, hyper)
    rows, snaps, evals = [], [], []
    evaluate = jax.jit(jax.vmap(prog.agent.evaluate))

    def flush(final=False):
        nonlocal snaps
        if snaps:
            te = time.time()
            n = len(snaps)
            padded = snaps + [snaps[-1]] * (eval_block - n)  # one compiled shape for all blocks
            actors = jax.tree.map(lambda *x: np.concatenate(x, 0), *[s[2] for s in padded])
            keys = jax.random.split(
                jax.random.fold_in(jax.random.PRNGKey(7), len(evals)), eval_block * B
            )
            r = np.asarray(evaluate(actors, keys)).reshape(eval_block, B)[:n]
            for (c, st, _), rr in zip(snaps, r, strict=True):
                evals.append({"chunk": c, "sim_steps": st, "eval_return": rr.tolist()})
            print(
                f"  evaluated {len(snaps)} snapshots x {B} runs in {time.time() - te:.0f} s; "
                f"last: base {rr[:seeds].mean():.1f} pre {rr[seeds:].mean():.1f}",
                flush=True,
            )
            snaps = []
        (o / "curves.json").write_text(
            json.dumps(
                {
                    "env": env,
                    "points": points,
                    "seeds": seeds,
                    "config": dataclasses.asdict(cfg),
                    "hyper_preset": "tuned",
                    "device": jax.devices()[0].device_kind,
                    "demos": d.metadata,
                    "evals": evals,
                    "train_rows": rows,
                    "done": final,
                    "wall_s": time.time() - t0,
                }
            )
        )

    for c in range(cfg.num_chunks):
        state, m = prog.chunk(state, hyper, arrays)
        row = {k: np.asarray(v).tolist() for k, v in jax.device_get(m).items()}
        row["wall_s"] = time.time() - t0
        rows.append(row)
        snaps.append((c, int(row["sim_steps"][0]), jax.device_get(state.actor)))
        if c == 0 or (c + 1) % 10 == 0:
            print(
                f"  chunk {c + 1}/{cfg.num_chunks} {row['sim_steps'][0]} steps "
                f"{time.time() - t0:.0f} s",
                flush=True,
            )
        if len(snaps) == eval_block:
            flush()
    flush(final=True)
    print(f"FIG2 {env}: {B} runs x {steps} steps in {time.time() - t0:.0f} s", flush=True)


def collect(env_name, episodes=10, episode_length=1000):
    """Demonstrations of data/experts/ENV into data/demos/ENV.npz: `jaxpre demos collect`
    (in the physics the expert was trained in; 'brax' for one saved before policies recorded
    it), with seed 1."""
    t = time.time()
    demos_collect_main(
        ["--policy", f"data/experts/{env_name}", "--episodes", str(episodes),
         "--episode-length", str(episode_length), "--seed", "1"]
    )  # fmt: skip
    print(f"DEMOS {env_name}: {time.time() - t:.0f} s", flush=True)


def baseline1m(presets, seeds=1, eval_every=20):
    """1M-step halfcheetah baselines, learning-rate presets x seeds vmapped in one program."""
    import jax.numpy as jnp
    import numpy as np

    presets = presets or ["paper", "lillicrap", "tuned"]
    # on 'brax', as results/ddpg_halfcheetah_1m ran (before 'fast' was the default)
    cfg = dataclasses.replace(WIDE, env="halfcheetah", total_sim_steps=1_000_000, physics="brax")
    agent = ddpg.make_ddpg(cfg)
    hypers = [ddpg_config.PRESETS[p].as_arrays() for p in presets for _ in range(seeds)]
    hyper = jax.tree.map(lambda *x: jnp.stack(x), *hypers)
    keys = jax.random.split(jax.random.PRNGKey(0), len(hypers))
    t = time.time()
    state = jax.jit(jax.vmap(agent.init))(keys, hyper)
    chunk = jax.jit(jax.vmap(agent.chunk, in_axes=(0, 0, None)))
    evaluate = jax.jit(jax.vmap(agent.evaluate))
    rows = []
    for c in range(cfg.num_chunks):
        state, m = chunk(state, hyper, None)
        row = {k: np.asarray(v).tolist() for k, v in jax.device_get(m).items()}
        if (c + 1) % eval_every == 0 or c == cfg.num_chunks - 1:
            ek = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(1), c), len(hypers))
            row["eval_return"] = np.asarray(evaluate(state.actor, ek)).tolist()
            print(
                f"  {row['sim_steps'][0]:>8} steps  eval {np.round(row['eval_return'], 1)}  "
                f"train {np.round(row['train_return'], 1)}  {time.time() - t:.0f} s",
                flush=True,
            )
        row["wall_s"] = time.time() - t
        rows.append(row)
        _dump(rows, presets, seeds, cfg)  # after every chunk: a cut run keeps its curve
    print(f"BASELINE1M {presets}: final eval {rows[-1]['eval_return']}, {time.time() - t:.0f} s")


def _dump(rows, presets, seeds, cfg):
    out = Path("results/ddpg_halfcheetah_1m")
    out.mkdir(parents=True, exist_ok=True)
    labels = [f"{p}-s{i}" for p in presets for i in range(seeds)]
    with open(out / "curves.json", "w") as f:
        json.dump(
            {
                "labels": labels,
                "config": dataclasses.asdict(cfg),
                "device": jax.devices()[0].device_kind,
                "rows": rows,
            },
            f,
        )


def experts_seeds_args(args):
    """``OUT ENV [ENV ...] [--preset P] [--seeds N] [--steps N] [--physics P]`` ->
    experts_seeds' keyword arguments."""
    import argparse

    p = argparse.ArgumentParser(prog="gpu_ddpg.py experts-seeds")
    p.add_argument("out")
    p.add_argument("envs", nargs="+")
    p.add_argument("--preset", default="gpu-wide", choices=sorted(EXPERT_PRESETS))
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--steps", type=int, default=1_000_000)
    # the shipped experts (session 5) ran on 'brax', before 'fast' was the default
    p.add_argument("--physics", default=DEFAULT_PHYSICS, choices=PHYSICS)
    a = p.parse_args(args)
    if a.seeds < 1 or a.steps < 1:
        p.error(f"--seeds and --steps must be >= 1, got {a.seeds}, {a.steps}")
    return {"out": a.out, "envs": a.envs, "seeds": a.seeds, "steps": a.steps,
            "preset": a.preset, "physics": a.physics}  # fmt: skip


JOBS = ("experts", "demos", "experts-seeds", "fig2-deferred", "baseline1m")

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        raise SystemExit(0 if len(sys.argv) > 1 else 2)
    job, args = sys.argv[1], sys.argv[2:]
    if job not in JOBS:
        raise SystemExit(f"unknown job {job!r}: one of {', '.join(JOBS)} (--help lists them)")
    print(json.dumps({"device": str(jax.devices()[0].device_kind), "job": job, "args": args}))
    if job == "experts":
        experts([a for a in args if a != "--no-eval"], evaluate="--no-eval" not in args)
    elif job == "demos":
        collect(args[0], *(int(a) for a in args[1:]))
    elif job == "experts-seeds":  # OUT first: e.g. $JOB_OUT of gpu_job.sh
        experts_seeds(**experts_seeds_args(args))
    elif job == "fig2-deferred":
        fig2_deferred(args[0], args[1], *(int(a) for a in args[2:]))
    elif job == "baseline1m":
        baseline1m(args)
