"""`make bench-eval`: what evaluation costs a DDPG run, folded against separate against none.

One halfcheetah run (default: the 'gpu' preset, 128 envs and 64 updates per vectorised
step, 200k simulation steps) with an evaluation of the deterministic policy every 10k
simulation steps (``eval_envs`` = 10 episodes each), three ways, one after the other in
one process:

* ``folded``: ``eval_every_steps`` = 10k; the evaluation envs step in the training's own
  physics calls (``DDPG.chunk``), and ``DDPG.drain`` completes the last ones after the
  last chunk;
* ``separate``: no folded evaluation; ``DDPG.evaluate`` (10 envs x 1000 sequential steps,
  a ``while_loop``) at step 0 and after each chunk once per 10k boundary it crossed, so as
  many evaluations as the folded run makes;
* ``none``: training only.

Each program is compiled ahead of time (``jit(...).lower(...).compile()``, listed apart
as ``compile_s``); ``run_s`` is the steady-state wall time of the run itself, and
``ratio_to_none`` compares it to training alone. Writes results/bench/eval-<card>.json
after each mode (a cut run keeps what it measured) and prints a table. A file there from
the same device and settings is merged by mode, so the modes can run in separate calls
(on a GPU, ``separate`` alone takes about as long as 21 evaluations of 1000 sequential
steps: ``--modes folded,none`` in one call and ``--modes separate`` in another fit a
10-minute limit). Plain argparse, no tyro: it runs where only jax and brax are installed.

    python experiments/bench_eval.py [--preset gpu] [--total-sim-steps 200000]
        [--eval-every-steps 10000] [--modes folded,separate,none] [--physics fast]
        [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import jax

from jaxpre.agents import ddpg, ddpg_config, eval_slots
from jaxpre.envs.physics import PHYSICS
from jaxpre.train import device_info, git_revision


def _ready(x):
    jax.block_until_ready(x)
    return x


def bench_mode(mode: str, base: ddpg_config.DDPGConfig, every: int, seed: int = 0) -> dict:
    cfg = dataclasses.replace(base, eval_every_steps=every if mode == "folded" else 0)
    agent = ddpg.make_ddpg(cfg)
    h = ddpg_config.PRESETS["tuned"].as_arrays()
    k_init = jax.random.split(jax.random.PRNGKey(seed))[0]
    t = time.perf_counter()
    init = jax.jit(agent.init).lower(k_init, h).compile()
    state = _ready(init(k_init, h))
    chunk = jax.jit(agent.chunk).lower(state, h, None).compile()
    drain = evaluate = None
    if mode == "folded":
        drain = jax.jit(agent.drain).lower(state).compile()
    if mode == "separate":
        evaluate = jax.jit(agent.evaluate).lower(state.actor, k_init).compile()
    compile_s = time.perf_counter() - t
    eval_key = agent.eval_start_key(k_init)

    chunk_s = eval_s = 0.0
    n_evals = 0
    returns = []
    t_run = time.perf_counter()
    if evaluate is not None:  # the evaluation at step 0, as the folded run's snapshot 0
        t = time.perf_counter()
        returns.append(float(evaluate(state.actor, eval_key)))
        eval_s += time.perf_counter() - t
        n_evals += 1
    steps = 0
    for _ in range(cfg.num_chunks):
        t = time.perf_counter()
        state, m = chunk(state, h, None)
        m = jax.device_get(m)  # the host reads the metrics every chunk, as the drivers do
        chunk_s += time.perf_counter() - t
        if mode == "folded":
            rows = eval_slots.folded_rows({k: v for k, v in m.items() if k.startswith("folded_")})
            returns += [r["eval_return"] for r in rows]
            n_evals += len(rows)
        new = int(m["sim_steps"])
        if evaluate is not None:
            for _ in range(new // every - steps // every):
                t = time.perf_counter()
                returns.append(float(evaluate(state.actor, eval_key)))
                eval_s += time.perf_counter() - t
                n_evals += 1
        steps = new
    if drain is not None:
        t = time.perf_counter()
        state, rec = drain(state)
        rows = eval_slots.folded_rows(jax.device_get(rec))
        eval_s += time.perf_counter() - t
        returns += [r["eval_return"] for r in rows]
        n_evals += len(rows)
    _ready(state)
    run_s = time.perf_counter() - t_run
    return {
        "mode": mode,
        "sim_steps": steps,
        "train_steps": int(m["train_steps"]),
        "evaluations": n_evals,
        "eval_envs": cfg.eval_envs,
        "eval_slots": cfg.eval_slots,
        "envs_per_physics_step": cfg.num_envs + cfg.eval_slots * cfg.eval_envs,
        "compile_s": compile_s,
        "run_s": run_s,
        "chunks_s": chunk_s,
        "eval_s": eval_s,  # separate: the evaluate calls; folded: the drain
        "sim_steps_per_s": steps / run_s,
        "eval_returns": returns,
        "final_train_return": float(m["train_return"]),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="halfcheetah")
    p.add_argument("--preset", default="gpu", choices=sorted(ddpg_config.CONFIG_PRESETS))
    p.add_argument("--total-sim-steps", type=int, default=200_000)
    p.add_argument("--eval-every-steps", type=int, default=10_000)
    p.add_argument("--eval-envs", type=int, default=10)
    p.add_argument("--modes", default="folded,separate,none")
    p.add_argument("--physics", default=None, choices=PHYSICS, help="default: the preset's")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    base = dataclasses.replace(
        ddpg_config.CONFIG_PRESETS[a.preset],
        env=a.env,
        total_sim_steps=a.total_sim_steps,
        eval_envs=a.eval_envs,
        **({} if a.physics is None else {"physics": a.physics}),
    )
    dev = device_info()
    card = dev["kind"].replace(" ", "-")
    out = Path(a.out or f"results/bench/eval-{card}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "device": dev,
        "git_revision": git_revision(),
        "jax": jax.__version__,
        "command": "python experiments/bench_eval.py "
        + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(a).items() if v is not None),
        "config": json.loads(json.dumps(dataclasses.asdict(base))),  # as stored
        "eval_every_steps": a.eval_every_steps,
        "results": [],
    }
    modes = a.modes.split(",")
    if out.exists():  # keep the other modes measured with the same settings on this device
        old = json.loads(out.read_text())
        same = ("device", "config", "eval_every_steps")
        if all(old.get(k) == report[k] for k in same):
            report["results"] = [r for r in old["results"] if r["mode"] not in modes]
            report["earlier_git_revisions"] = old.get("git_revision")
    print(f"{dev['kind']}: {a.env}, preset {a.preset}, {base.num_envs} envs, "
          f"{base.updates_per_step} updates/step, {base.num_chunks} chunks "
          f"({base.num_chunks * base.sim_steps_per_chunk:,} simulation steps), evaluation "
          f"every {a.eval_every_steps:,} steps, {a.eval_envs} episodes", flush=True)  # fmt: skip
    for mode in modes:
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        r = bench_mode(mode, base, a.eval_every_steps)
        # other processes on the host slow a CPU run down: the 1-minute load before and after
        r["host_load_1min"] = [load, os.getloadavg()[0] if load is not None else None]
        report["results"].append(r)
        by = {x["mode"]: x for x in report["results"]}
        if "none" in by:
            for x in report["results"]:
                x["ratio_to_none"] = x["run_s"] / by["none"]["run_s"]
        out.write_text(json.dumps(report, indent=2))
        print(
            f"{mode:9s} run {r['run_s']:8.1f} s (chunks {r['chunks_s']:7.1f} s, eval "
            f"{r['eval_s']:7.1f} s), compile {r['compile_s']:6.1f} s, {r['evaluations']:3d} "
            f"evaluations, {r['envs_per_physics_step']} envs per physics step",
            flush=True,
        )
    for x in report["results"]:
        if "ratio_to_none" in x:
            print(f"{x['mode']:9s} {x['ratio_to_none']:.2f}x the wall time of no evaluation")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
