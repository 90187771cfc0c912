"""`make bench-acer`: ACER's training throughput against the raw emulator speed.

In one process, for the chosen number of envs: the raw ALE vector throughput
(``AtariVectorEnv`` with the project's preprocessing, random actions, env steps/s), then
whole ACER iterations (paper network, 20-step rollouts, replay ratio 4) in three modes:
``fused`` (a chunk of iterations, acting through ALE's ``.xla()`` and every update, as one
jitted scan), ``xla-act`` (jitted acting, updates dispatched from the host) and ``host``
(host env loop). The ratio of each to the raw speed is
the figure of merit: the emulator is the physical limit. Writes results/bench/acer-<card>.json.
``--modes parts`` times an iteration's parts apart (``jaxpre.drivers.acer.bench_parts``:
acting, on-policy and replay updates, sampling) against the fused chunk, in ms per
iteration, next to raw ALE's time for the same env steps: where the chunk's time goes.

    python experiments/bench_acer.py [--num-envs 16,32] [--iterations 50] [--game breakout]
    python experiments/bench_acer.py --num-envs 16,32 --modes parts
    python experiments/bench_acer.py --processes 1,2,4,8 --num-envs 16 --modes raw,fused
    python experiments/bench_acer.py --processes 5 --env-threads 0,split,1 --modes raw,fused

``--processes``: the layout of several runs on one machine (ACER's emulators step on the
host, one batch at a time, so one run leaves most of a 16-core machine idle). For each
count P, P processes at once, each one env batch (raw ALE or one ACER run in a mode); they
start together and each times its own work (for ACER the chunk after the compiling one);
the aggregate env steps/s is the sum of theirs, next to P times the one-process raw ALE
rate, with how much the timed windows overlap (1: all side by side).
A GPU's memory is split between them (``XLA_PYTHON_CLIENT_MEM_FRACTION`` = 0.9 / P).
``--env-threads``: each emulator batch's worker threads (ALE's default starts one per env,
up to the cores, in every process: 5 processes of 16 envs on 16 cores run 80 threads);
each entry is one more row per count.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from jaxpre.drivers import acer as acer_driver
from jaxpre.envs import atari
from jaxpre.train import device_info, git_revision


def raw_ale(game: str, num_envs: int, steps: int, threads: int = 0) -> float:
    env = atari.make_vector_env(atari.AtariSpec(game=game, num_envs=num_envs, num_threads=threads))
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


def _worker(
    mode: str, num_envs: int, iterations: int, game: str, barrier: Path, n: int, threads: int
):  # fmt: skip
    """One process of a ``--processes`` layout: wait until all ``n`` have started, then
    measure (``raw_ale``, or ``acer_driver.bench``: a compiling chunk, then the timed one).
    Prints one JSON line: the rate and the timed window (its end, and its length from the
    rate)."""
    barrier.mkdir(parents=True, exist_ok=True)
    (barrier / f"ready-{os.getpid()}").touch()
    while len(list(barrier.glob("ready-*"))) < n:
        time.sleep(0.05)
    if mode == "raw":
        steps = 500 * num_envs
        rate = raw_ale(game, num_envs, 500, threads)
    else:
        r = acer_driver.bench(num_envs, iterations, mode=mode, env_threads=threads)
        steps = iterations * 20 * num_envs  # bench's rollouts are 20 steps
        rate = r["env_steps_per_s"]
    t1 = time.time()
    print(json.dumps({"env_steps_per_s": rate, "t0": t1 - steps / rate, "t1": t1}), flush=True)


def env_threads_for(value: str, procs: int) -> int:
    """One ``--env-threads`` entry for ``procs`` processes: an int (0: ALE's default, a
    thread per env up to the cores), or ``split``: the host's cores shared out,
    ``max(1, cores // procs)`` each."""
    if value == "split":
        return max(1, (os.cpu_count() or 1) // procs)
    try:
        n = int(value)
    except ValueError:
        n = -1
    if n < 0:
        raise SystemExit(f"--env-threads entries are ints >= 0 or 'split', got {value!r}")
    return n


def layout(
    mode: str, procs: int, num_envs: int, iterations: int, game: str, tmp: Path,
    threads: int = 0,
):  # fmt: skip
    """``procs`` workers at once (``threads`` emulator threads each); returns their summed
    rate and how much their timed windows overlap (the intersection over the longest
    window: 1 when they all ran side by side)."""
    barrier = tmp / f"barrier-{mode}-{procs}-{num_envs}-{time.time_ns()}"
    env = dict(os.environ, XLA_PYTHON_CLIENT_MEM_FRACTION=f"{0.9 / procs:.3f}")
    cmd = [sys.executable, __file__, "--worker", mode, "--num-envs", str(num_envs),
           "--iterations", str(iterations), "--game", game, "--barrier", str(barrier),
           "--processes", str(procs), "--env-threads", str(threads)]  # fmt: skip
    ps = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True) for _ in range(procs)]
    outs = [json.loads(pr.communicate()[0].strip().splitlines()[-1]) for pr in ps]
    if any(pr.returncode for pr in ps):
        raise RuntimeError(f"a {mode} worker failed: {[pr.returncode for pr in ps]}")
    rates = [o["env_steps_per_s"] for o in outs]
    inter = min(o["t1"] for o in outs) - max(o["t0"] for o in outs)
    longest = max(o["t1"] - o["t0"] for o in outs)
    return {"mode": mode, "processes": procs, "num_envs": num_envs, "env_threads": threads,
            "env_steps_per_s": sum(rates), "per_process": rates,
            "overlap": max(0.0, inter) / longest}  # fmt: skip


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--num-envs", default="16", help="comma-separated env counts")
    p.add_argument("--iterations", type=int, default=50, help="per timed chunk, as training")
    p.add_argument("--game", default="breakout")
    p.add_argument(
        "--modes", default="fused,xla-act,host",
        help="ACER modes (and 'raw'; 'parts': acting, updates and replay timed apart against "
        "the fused chunk, ms per iteration)",
    )  # fmt: skip
    p.add_argument("--processes", default=None, help="comma-separated process counts")
    p.add_argument(
        "--env-threads", default="0",
        help="comma-separated emulator threads per process: ints (0: ALE's default, one "
        "per env up to the cores) or 'split' (cores // processes); --processes only",
    )  # fmt: skip
    p.add_argument("--out", default=None)
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    p.add_argument("--barrier", type=Path, default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.worker:
        return _worker(a.worker, int(a.num_envs), a.iterations, a.game, a.barrier,
                       int(a.processes), int(a.env_threads))  # fmt: skip
    if a.processes:
        return main_layout(a)
    if a.env_threads != "0":
        raise SystemExit("--env-threads applies to --processes layouts only")
    dev = device_info()
    out = Path(a.out or f"results/bench/acer-{dev['kind'].replace(' ', '-')}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "device": dev,
        "git_revision": git_revision(),
        "command": "python experiments/bench_acer.py "
        + " ".join(f"--{k.replace('_', '-')} {v}" for k, v in vars(a).items() if v is not None),
        "game": a.game,
        "results": [],
    }
    for n in (int(x) for x in a.num_envs.split(",")):
        raw = raw_ale(a.game, n, 500)
        print(f"raw ALE {raw:,.0f} env steps/s ({n} envs, {a.game})", flush=True)
        for mode in a.modes.split(","):
            if mode == "parts":
                r = acer_driver.bench_parts(n, a.iterations)
                r["raw_ale_ms"] = r["rollout_len"] * n / raw * 1e3  # one rollout's env steps
                line = (
                    f"  ACER parts, ms per iteration: raw ALE {r['raw_ale_ms']:.1f}, acting "
                    f"{r['act_ms']:.1f}, on-policy update {r['on_policy_update_ms']:.2f}, "
                    f"{r['replay_updates_per_iteration']:.2f} replay updates x "
                    f"{r['replay_update_ms']:.2f} (sampling {r['replay_sample_ms']:.2f}); parts "
                    f"{r['parts_ms']:.1f} against the fused chunk's {r['chunk_ms']:.1f}"
                )
            else:
                r = acer_driver.bench(n, a.iterations, mode=mode)
                r["ratio_to_raw_ale"] = r["env_steps_per_s"] / raw
                line = (
                    f"  ACER {mode:8s}: {r['env_steps_per_s']:8,.0f} env steps/s "
                    f"({4 * r['env_steps_per_s']:9,.0f} frames/s), {r['updates_per_s']:6,.0f} "
                    f"updates/s, ratio to raw {r['ratio_to_raw_ale']:.2f}, first chunk "
                    f"{r['first_chunk_s']:.0f} s"
                )
            r["raw_ale_env_steps_per_s"] = raw
            report["results"].append(r)
            out.write_text(json.dumps(report, indent=2))  # a cut run keeps what it measured
            print(line, flush=True)
    print(f"wrote {out}")


def main_layout(a) -> None:
    import tempfile

    dev = device_info()
    out = Path(a.out or f"results/bench/acer-layout-{dev['kind'].replace(' ', '-')}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {"device": dev, "git_revision": git_revision(), "command": " ".join(sys.argv),
              "game": a.game, "results": []}  # fmt: skip
    procs = [int(x) for x in a.processes.split(",")]
    if min(procs) < 1:
        raise SystemExit(f"--processes must be >= 1, got {a.processes}")
    threads = a.env_threads.split(",")
    for t in threads:
        env_threads_for(t, 1)  # a bad entry fails before anything runs
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(x) for x in a.num_envs.split(",")):
            one_raw = raw_ale(a.game, n, 500)
            for mode in a.modes.split(","):
                for k in procs:
                    for t in dict.fromkeys(env_threads_for(x, k) for x in threads):
                        r = layout(mode, k, n, a.iterations, a.game, Path(tmp), t)
                        r["raw_ale_one_process"] = one_raw
                        r["ratio_to_k_raw"] = r["env_steps_per_s"] / (k * one_raw)
                        report["results"].append(r)
                        out.write_text(json.dumps(report, indent=2))  # a cut run keeps the rest
                        print(
                            f"{mode:8s} {k:2d} x {n} envs, {t or 'default':>7} threads: "
                            f"{r['env_steps_per_s']:9,.0f} env steps/s in all "
                            f"({4 * r['env_steps_per_s']:10,.0f} frames/s), "
                            f"{r['ratio_to_k_raw']:.2f} of {k} x one raw ALE process (default "
                            "threads), "
                            f"overlap {r['overlap']:.2f}",
                            flush=True,
                        )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
