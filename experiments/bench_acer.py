"""`make bench-acer`: ACER's training throughput against the raw emulator speed.

In one process, for the chosen number of envs: the raw ALE vector throughput
(``AtariVectorEnv`` with the project's preprocessing, random actions, env steps/s), then
whole ACER iterations (paper network, 20-step rollouts, replay ratio 4) with acting through
ALE's ``.xla()`` inside jit and with the host loop. The ratio of each to the raw speed is
the figure of merit: the emulator is the physical limit. Writes results/bench/acer-<card>.json.

    python experiments/bench_acer.py [--num-envs 16] [--iterations 20] [--game breakout]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from jaxpre.agents import acer
from jaxpre.envs import atari
from jaxpre.train import device_info, git_revision


def raw_ale(game: str, num_envs: int, steps: int) -> float:
    env = atari.make_vector_env(atari.AtariSpec(game=game, num_envs=num_envs))
    env.reset(seed=0)
    n = env.single_action_space.n
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(rng.integers(0, n, num_envs))
    t = time.perf_counter()
    for _ in range(steps):
        env.step(rng.integers(0, n, num_envs))
    dt = time.perf_counter() - t
    env.close()
    return steps * num_envs / dt


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--iterations", type=int, default=20)
    p.add_argument("--game", default="breakout")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    dev = device_info()
    raw = raw_ale(a.game, a.num_envs, 500)
    runs = []
    for xla in (True, False):
        r = acer.bench(a.num_envs, a.iterations, xla_env=xla)
        r["ratio_to_raw_ale"] = r["env_steps_per_s"] / raw
        runs.append(r)
    report = {
        "device": dev,
        "git_revision": git_revision(),
        "command": "python experiments/bench_acer.py "
        + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(a).items() if v is not None),
        "game": a.game,
        "num_envs": a.num_envs,
        "raw_ale_env_steps_per_s": raw,
        "acer": runs,
    }
    out = Path(a.out or f"results/bench/acer-{dev['kind'].replace(' ', '-')}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(f"raw ALE {raw:,.0f} env steps/s ({a.num_envs} envs, {a.game})")
    for r in runs:
        print(
            f"ACER xla_env={r['xla_env']}: {r['env_steps_per_s']:,.0f} env steps/s, "
            f"{r['updates_per_iteration']:.1f} updates/iteration, "
            f"ratio to raw {r['ratio_to_raw_ale']:.2f}"
        )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
