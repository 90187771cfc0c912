"""`make bench-gate`: what the sweep's pretraining gate saves, side by side in one process.

A run's pretraining update masks its expert terms off when its pretraining ends (under
``vmap`` a per-run cond would be a select computing both updates), so without a gate
every run of a sweep computes the expert terms at every update, before and after its
pretraining ends. The sweep's program puts the updates under a cond on
``jaxpre.sweep.any_pretraining`` (unbatched), whose other branch has the plain updates
alone. This times Figure 2's program (both arms x seeds of one task at one scale,
``experiments/fig2.py``) chunk by chunk, the rows interleaved:

* ``gated_past``: the program, no run pretraining (the cond's plain branch);
* ``select_past``: the same chunks without the gate (``vmap(DDPG.chunk)`` with no
  ``any_pretraining``: the masked pretraining updates; until the mask, a per-run select of
  both updates);
* ``gated_during``: the program while the pretrained arm pretrains (what every chunk cost
  before the gate);
* with ``--demo-batch-size N``, ``gated_during_demoN``: the same pretraining chunks from a
  program whose expert batch has N segments instead of the preset's (a static size, so its
  own compile), on the same state;
* with ``--bc-terms``, ``gated_during_bc_terms``: the same from a program with the static
  ``bc_terms`` flag on (the BC and Q-filter terms computed at weight 0, as every program
  did before the flag);
* with ``--separate-passes``, ``gated_during_separate_passes``: the same from a program
  with a network pass per expert term (``batched_passes=False``, as before the passes
  were batched).

Writes results/bench/gate-<card>.json after every repetition.

    python experiments/bench_gate.py [--task halfcheetah] [--scale cpu] [--seeds 2] [--reps 3]
        [--demo-batch-size 16] [--bc-terms] [--separate-passes]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

import jax

_HERE = Path(__file__).resolve().parent
sys.path.append(str(_HERE))  # the sibling fig2.py, imported as a module (in sys.modules)
import fig2  # noqa: E402


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(
        prog="experiments/bench_gate.py", description=__doc__.split("\n")[0]
    )
    p.add_argument("--task", default="halfcheetah", choices=fig2.TASKS)
    p.add_argument("--scale", default="cpu", choices=sorted(fig2.SCALES))
    p.add_argument("--seeds", type=int, default=2, help="seeds per arm (the program: 2 x seeds)")
    p.add_argument("--reps", type=int, default=3, help="timed chunks per row")
    p.add_argument("--iterations-per-chunk", type=int, default=None, help="default: the scale's")
    p.add_argument(
        "--demo-batch-size",
        type=int,
        default=None,
        help="also time pretraining chunks with this many expert segments per update",
    )
    p.add_argument(
        "--bc-terms",
        action="store_true",
        help="also time pretraining chunks with the BC terms in the program (at weight 0)",
    )
    p.add_argument(
        "--separate-passes",
        action="store_true",
        help="also time pretraining chunks with a network pass per expert term "
        "(batched_passes=False)",
    )
    p.add_argument("--physics", default=None, help="physics setting (default: the scale's)")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    if a.seeds < 1 or a.reps < 1:
        raise SystemExit("--seeds and --reps must be at least 1")
    if a.demo_batch_size is not None and a.demo_batch_size < 1:
        raise SystemExit(f"--demo-batch-size must be at least 1, got {a.demo_batch_size}")

    from jaxpre.agents.ddpg import demo_arrays
    from jaxpre.demos import format as demo_format
    from jaxpre.envs.brax import make_env
    from jaxpre.sweep import batch_hyper, make_program, run_keys
    from jaxpre.train import device_info, git_revision

    scale = fig2.SCALES[a.scale]
    config, hyper = fig2.build(a.task, scale, physics=a.physics)
    if a.iterations_per_chunk:
        config = dataclasses.replace(config, iterations_per_chunk=a.iterations_per_chunk)
    path = _HERE.parent / "data" / "demos" / f"{a.task}.npz"
    demos = demo_format.load(
        path,
        env=make_env(a.task, backend=config.backend),
        segment_length=config.demo_segment_length,
    )
    arrays = demo_arrays(demos, config)
    n = 2 * a.seeds
    prog = make_program(config, demos, n)
    seeds = [s for _ in fig2.ARMS for s in range(a.seeds)]
    past = prog.put(batch_hyper(hyper, [{"pretrain_updates": 0.0} for _ in seeds]))
    during = prog.put(
        batch_hyper(hyper, [arm["values"] for arm in fig2.ARMS for _ in range(a.seeds)])
    )
    select = jax.jit(
        lambda s, h, d: jax.vmap(prog.agent.chunk, in_axes=(0, 0, None))(s, h, d), donate_argnums=0
    )
    gated = prog.chunk
    # other pretraining programs, timed on the same state: {row name: chunk}
    extra_programs = {}
    if a.demo_batch_size is not None:
        cfg = dataclasses.replace(config, demo_batch_size=a.demo_batch_size)
        extra_programs[f"gated_during_demo{a.demo_batch_size}"] = make_program(cfg, demos, n).chunk
    if a.bc_terms:
        cfg = dataclasses.replace(config, bc_terms=True)
        extra_programs["gated_during_bc_terms"] = make_program(cfg, demos, n).chunk
    if a.separate_passes:
        cfg = dataclasses.replace(config, batched_passes=False)
        extra_programs["gated_during_separate_passes"] = make_program(cfg, demos, n).chunk
    k_init, _ = run_keys(seeds)
    state = prog.init(prog.put(k_init), during)

    def timed(fn, h):
        nonlocal state
        t = time.perf_counter()
        state, m = fn(state, h, arrays)
        jax.block_until_ready(m)
        return time.perf_counter() - t

    compile_s = {"gated": timed(gated, past), "select": timed(select, past)}
    for name, fn in extra_programs.items():
        compile_s[name] = timed(fn, during)
    dev = device_info()
    card = dev["kind"].replace(" ", "-")
    out = Path(a.out or f"results/bench/gate-{card}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = {"gated_past": [], "select_past": [], "gated_during": []}
    for name in extra_programs:
        rows[name] = []
    report = {
        "device": dev,
        "git_revision": git_revision(),
        "command": "python experiments/bench_gate.py " + " ".join(argv or sys.argv[1:]),
        "task": a.task,
        "scale": a.scale,
        "physics": config.physics,
        "runs": n,
        "sim_steps_per_chunk": config.sim_steps_per_chunk,
        "updates_per_chunk": config.iterations_per_chunk * config.updates_per_step,
        "demo_batch_size": config.demo_batch_size,
        "first_chunk_s": compile_s,
        "chunk_s": rows,
    }
    for r in range(a.reps):
        # 'during': the step count alone goes back to 0, so that the pretrained arm is
        # inside its 30k updates again while the replay stays as warm as in the other rows
        rows["gated_past"].append(timed(gated, past))
        rows["select_past"].append(timed(select, past))
        state = dataclasses.replace(state, train_steps=state.train_steps * 0)
        rows["gated_during"].append(timed(gated, during))
        extra = ""
        for name, fn in extra_programs.items():
            state = dataclasses.replace(state, train_steps=state.train_steps * 0)
            rows[name].append(timed(fn, during))
            extra += f", {name} {rows[name][-1]:.2f}"
        med = {k: statistics.median(v) for k, v in rows.items()}
        report.update(
            median_chunk_s=med,
            select_over_gated_past=med["select_past"] / med["gated_past"],
            during_over_gated_past=med["gated_during"] / med["gated_past"],
        )
        for name in extra_programs:
            report[f"{name}_over_gated_past"] = med[name] / med["gated_past"]
        out.write_text(json.dumps(report, indent=2))
        print(
            f"rep {r + 1}/{a.reps}: chunk s gated past {rows['gated_past'][-1]:.2f}, select "
            f"past {rows['select_past'][-1]:.2f}, gated during {rows['gated_during'][-1]:.2f}"
            + extra,
            flush=True,
        )
    print(
        f"{a.task} {a.scale}, {n} runs, {dev['kind']}: past pretraining the gate saves "
        f"{1 - 1 / report['select_over_gated_past']:.0%} of a chunk (select / gated "
        f"{report['select_over_gated_past']:.2f}x; a pretraining chunk "
        f"{report['during_over_gated_past']:.2f}x a plain one); wrote {out}"
    )
    return report


if __name__ == "__main__":
    main()
