"""`make bench-sweep`: seeds-per-second scaling of vmapped DDPG runs on halfcheetah.

Runs 1, 8, 32 and 128 vmapped seeds of the same config (the 'gpu' preset: 128 envs and
64 updates per vectorised step for each seed) at a fixed budget of simulation steps per
seed, one after the other in one process, through the sweep's own compiled program
(``jaxpre.sweep.make_program``), and reports for each the compile time, the total
simulation steps/s over the timed chunks (after a warm-up chunk) and the wall time per seed.
From those it projects the wall time of a 1M-step run for 1 and for 32 seeds (the goal:
32 seeds in less than 4x the time of one). Writes results/bench/sweep-<card>.json.

    python experiments/bench_sweep.py [--seeds 1,8,32,128] [--chunks 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax

from jaxpre.agents import ddpg_config
from jaxpre.envs.physics import DEFAULT_PHYSICS, PHYSICS
from jaxpre.sweep import batch_hyper, make_program, run_keys
from jaxpre.train import device_info, git_revision


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", default="1,8,32,128")
    p.add_argument("--chunks", type=int, default=4)
    p.add_argument("--iterations-per-chunk", type=int, default=100)
    # the committed results/bench/sweep-*.json ran on 'brax', before 'fast' was the default
    p.add_argument("--physics", default=DEFAULT_PHYSICS, choices=PHYSICS)
    p.add_argument("--out", default=None)
    a = p.parse_args()
    base = ddpg_config.CONFIG_PRESETS["gpu"]
    cfg = dataclasses.replace(
        base,
        env="halfcheetah",
        physics=a.physics,
        iterations_per_chunk=a.iterations_per_chunk,
        eval_every_steps=0,  # training alone (experiments/bench_eval.py times evaluation)
    )
    dev = device_info()
    out = Path(a.out or f"results/bench/sweep-{dev['kind'].replace(' ', '-')}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "device": dev,
        "git_revision": git_revision(),
        "config": dataclasses.asdict(cfg),
        "command": "python experiments/bench_sweep.py",
        "results": [],
    }
    for n in (int(s) for s in a.seeds.split(",")):
        prog = make_program(cfg, None, n)
        hyper = prog.put(batch_hyper(ddpg_config.PRESETS["tuned"], [{}] * n))
        k_init, _ = run_keys(range(n))
        t = time.perf_counter()
        state = prog.init(prog.put(k_init), hyper)
        state, m = prog.chunk(state, hyper, None)
        jax.block_until_ready(m)
        compile_s = time.perf_counter() - t
        t = time.perf_counter()
        for _ in range(a.chunks):
            state, m = prog.chunk(state, hyper, None)
        jax.block_until_ready(m)
        dt = time.perf_counter() - t
        total = n * cfg.sim_steps_per_chunk * a.chunks / dt
        per_seed = total / n
        row = {
            "seeds": n,
            "compile_and_first_chunk_s": compile_s,
            "timed_chunks": a.chunks,
            "timed_s": dt,
            "total_sim_steps_per_s": total,
            "total_train_steps_per_s": total / cfg.num_envs * cfg.updates_per_step,
            "sim_steps_per_s_per_seed": per_seed,
            "wall_s_per_seed": dt / n,
            "projected_1M_step_wall_s": 1_000_000 / per_seed,
        }
        del state
        report["results"].append(row)
        out.write_text(json.dumps(report, indent=2))
        print(
            f"{n:4d} seeds: {total:10,.0f} sim steps/s total, {per_seed:8,.0f} per seed, "
            f"1M-step run ~{row['projected_1M_step_wall_s']:.0f} s, compile {compile_s:.0f} s",
            flush=True,
        )
    one = {r["seeds"]: r for r in report["results"]}
    if 1 in one and 32 in one:
        ratio = one[32]["projected_1M_step_wall_s"] / one[1]["projected_1M_step_wall_s"]
        report["wall_ratio_32_vs_1"] = ratio
        out.write_text(json.dumps(report, indent=2))
        print(f"32 seeds take {ratio:.2f}x the wall time of one (goal < 4x)")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
