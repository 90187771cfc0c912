"""The paper's Figure 2: DDPG with and without expert pretraining on HalfCheetah, Hopper and
Walker2d, each task one vmapped sweep (``jaxpre.sweep.run_sweep``), with its tables.

    python experiments/fig2.py run  --scale gpu [--tasks halfcheetah,hopper,walker2d]
    python experiments/fig2.py run  --scale gpu --ablations          # halfcheetah ablations
    python experiments/fig2.py run  --scale cpu --ablations --arms paper,mean_x  # a subset
    python experiments/fig2.py run  --scale cpu --ablations --arms hinge_only \
        --ablation-dir ablations-terms                  # another subset: its own folder
    python experiments/fig2.py run  --scale cpu --ablations --tasks hopper --arms paper \
        --ablation-dir ablations-hopper                 # another task's grid: its own folder
    python experiments/fig2.py run  --scale cpu --tasks halfcheetah  # the CPU version
    python experiments/fig2.py run  --scale cpu-300k --tasks hopper  # 300k steps, fast physics
    python experiments/fig2.py plot --root results/fig2              # figure + docs/RESULTS.md
    python experiments/fig2.py time --scale cpu --task halfcheetah   # project the run time

Scales (``SCALES``): ``gpu`` is the paper's experiment ('gpu' preset: 128 envs, 64 updates
per env step, the paper's two simulation steps per update; (400, 300) networks; 1M
simulation steps; an evaluation of 10 deterministic episodes every 10,000 steps, folded
into training: see the README's "How evaluation works"); ``cpu`` is the version a 2-core
CPU can rerun ('quickstart' preset: 16 envs, 8 updates per step, (64, 64) networks; 120k
simulation steps; 4 evaluation episodes every 10k steps, evaluated apart from training,
which is cheaper on a CPU, where every evaluation env costs its physics; the 'brax' physics,
as its results ran before 'fast' became the default; ``gpu`` takes the default). Both use
the 'tuned' hyperparameters, lambda_Q = lambda_pi = 1 and the paper's 30,000 pretraining
updates (60,000 simulation steps), 8 seeds per arm, and the demonstrations in
``data/demos/<task>.npz``. ``cpu-300k`` is ``cpu`` run to 300k simulation steps on the
'fast' physics (``results/fig2-cpu-300k``), ``cpu-1m`` the same to the paper's 1M
(``results/fig2-cpu-1m``; about 3 hours a task on 2 cores, resumable from a checkpoint
every 50k steps).

Outputs, per task, in ``ROOT/<task>/`` (``ROOT/ablations/`` for the ablation grid, or
``ROOT/ablations-NAME/`` for a subset run as its own program): the
sweep's ``curves.csv`` (one row per arm, seed and chunk), ``evals.csv`` (one row per
evaluation, at the evaluated actor's simulation step), ``summary.csv``, ``manifest.json``
and ``fig2.json`` (the scale, the arms, the card, the demonstrations' return, where
pretraining ends, wall time, ``complete``). A task whose ``fig2.json`` says complete is
skipped (``--force`` reruns it from the start); a task cut short keeps whatever the sweep
wrote, and running it again continues from its last checkpoint (``Scale.checkpoint_every``
chunks apart; the sweep's ``resume``). ``plot``
reads only those files (numpy, matplotlib), writes ``ROOT/fig2.png`` (and
``ablations.png`` in each ablation folder) and the tables between markers in ``docs/RESULTS.md``.
The statistics are ``jaxpre.stats.compare``; reading the evaluations is ``load_curves``
alone, so a change of the files' columns touches one function.

No tyro: this runs where only jax, flax, optax, brax and matplotlib are installed.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import re
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from jaxpre import report
from jaxpre.envs.physics import recorded_physics

TASKS = ("halfcheetah", "hopper", "walker2d")
PRETRAIN_UPDATES = 30_000
RESULTS_MD = Path("docs/RESULTS.md")


@dataclasses.dataclass(frozen=True)
class Scale:
    preset: str  # DDPGConfig preset
    iterations_per_chunk: int  # sets how many simulation steps one chunk covers
    eval_every_steps: int  # folded evaluation: simulation steps between snapshots (0: off)
    eval_every: int  # separate evaluation: chunks between evaluations (0: off)
    total_sim_steps: int
    seeds: int
    ablation_seeds: int
    root: str
    note: str
    checkpoint_every: int = 25  # chunks between sweep checkpoints (a cut run resumes there)
    physics: str | None = None  # the physics setting (None: the default); --physics overrides


SCALES = {
    # 128 envs x 100 iterations = 12,800 simulation steps per chunk; a folded evaluation
    # every 10,000 steps (13 slots of 10 envs in the training's physics calls)
    "gpu": Scale("gpu", 100, 10_000, 0, 1_000_000, 8, 4, "results/fig2", "the paper's scale"),
    # 16 envs x 125 iterations = 2,000 steps per chunk, a separate evaluation every 5th
    # (a checkpoint every 5 chunks: 16 small buffers, and a 2-core run is easily cut)
    # (on 'brax' physics: results/fig2-cpu ran before 'fast' became the default)
    "cpu": Scale(
        "quickstart", 125, 0, 5, 120_000, 8, 4, "results/fig2-cpu", "CPU version", 5, physics="brax"
    ),
}
# the CPU version 2.5x as long, on the 'fast' physics (2.8x faster per step on 2 cores)
SCALES["cpu-300k"] = dataclasses.replace(
    SCALES["cpu"],
    total_sim_steps=300_000,
    root="results/fig2-cpu-300k",
    note="CPU version, 300k steps",
    physics="fast",
)
# and to the paper's 1M steps (about 3 hours a task on 2 cores: a checkpoint every 25
# chunks, so that a cut run, in another session too, resumes)
SCALES["cpu-1m"] = dataclasses.replace(
    SCALES["cpu-300k"],
    total_sim_steps=1_000_000,
    root="results/fig2-cpu-1m",
    note="CPU version, 1M steps",
    checkpoint_every=25,
)

# the paper's comparison: the same hyperparameters, pretraining on or off
ARMS = [
    {"name": "baseline", "label": "DDPG", "values": {"pretrain_updates": 0.0}},
    {
        "name": "pretrained",
        "label": f"DDPG + pretraining ({PRETRAIN_UPDATES:,} updates)",
        "values": {"pretrain_updates": float(PRETRAIN_UPDATES)},
    },
]
# the ablations of the paper's pretraining, one program on halfcheetah; every point not
# named here has the paper's setting (lambda_Q = lambda_pi = 1, 30,000 updates, the
# discounted sum over segments, the constraint-violation sign of the hinge)
ABLATIONS = [
    ARMS[0],
    {**ARMS[1], "name": "paper", "label": "paper: lambda_Q = lambda_pi = 1, 30k"},
    {"name": "hinge_only", "label": "hinge only (lambda_pi = 0)", "values": {"lambda_pi": 0.0}},
    {
        "name": "policy_only",
        "label": "policy term only (lambda_Q = 0)",
        "values": {"lambda_q": 0.0},
    },
    {"name": "literal_sign", "label": "printed hinge sign", "values": {"literal_sign": 1.0}},
    {
        "name": "mean_x",
        "label": "X as a plain mean (authors' code)",
        "values": {"expert_mean": 1.0},
    },
    # pretraining also clips each network's gradient (pretrain_clip_norm): these two
    # separate the clipping from the expert terms
    {
        "name": "clip_only",
        "label": "clipping only (lambda_Q = lambda_pi = 0)",
        "values": {"lambda_q": 0.0, "lambda_pi": 0.0},
    },
    {
        "name": "no_clip",
        "label": "expert terms, no clipping",
        "values": {"pretrain_clip_norm": 1e9},
    },
    {
        "name": "pretrain_10k",
        "label": "10k pretraining updates",
        "values": {"pretrain_updates": 1e4},
    },
    {
        "name": "pretrain_100k",
        "label": "100k pretraining updates",
        "values": {"pretrain_updates": 1e5},
    },
]


def select_ablations(names: str | None) -> list[dict]:
    """The ablation arms named in ``names`` (comma-separated; None: all), in ABLATIONS'
    order, with the baseline always among them (every ablation row is read against it)."""
    if names is None:
        return list(ABLATIONS)
    want = {x.strip() for x in names.split(",") if x.strip()}
    known = [a["name"] for a in ABLATIONS]
    bad = sorted(want - set(known))
    if bad:
        raise SystemExit(f"--arms: unknown ablation arm(s) {bad}; known: {', '.join(known)}")
    return [a for a in ABLATIONS if a["name"] in want | {"baseline"}]


# ------------------------------------------------------------------------------- run


def build(
    task: str,
    scale: Scale,
    total_sim_steps: int | None = None,
    backend: str = "mjx",
    physics: str | None = None,
):
    """``(config, hyper)`` of one task at one scale (``physics``: the preset's if None)."""
    from jaxpre.agents import ddpg_config

    preset = ddpg_config.CONFIG_PRESETS[scale.preset]
    config = dataclasses.replace(
        preset,
        env=task,
        backend=backend,
        physics=physics or scale.physics or preset.physics,
        iterations_per_chunk=scale.iterations_per_chunk,
        total_sim_steps=total_sim_steps or scale.total_sim_steps,
        eval_every_steps=scale.eval_every_steps,
    )
    hyper = ddpg_config.PRESETS["tuned"].replace(
        lambda_q=1.0, lambda_pi=1.0, pretrain_updates=float(PRETRAIN_UPDATES)
    )
    return config, hyper


def _card() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.device_kind} ({d.platform}, {len(jax.devices())} device(s))"


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))
    tmp.replace(path)


def run_task(
    task: str,
    scale: Scale,
    root: Path,
    arms: list[dict],
    seeds: int,
    total_sim_steps: int | None = None,
    demos_dir: Path = Path("data/demos"),
    out_name: str | None = None,
    force: bool = False,
    config_override=None,
    progress: bool = True,
    physics: str | None = None,
    checkpoint_every: int | None = None,
) -> Path:
    """One task as one vmapped sweep over ``arms`` x ``seeds``; returns its folder.

    ``config_override(config) -> config`` replaces the static config (tests use tiny ones).
    """
    from jaxpre.demos import format as demo_format
    from jaxpre.envs.brax import make_env
    from jaxpre.sweep import CHECKPOINT, run_sweep

    out = root / (out_name or task)
    info_path = out / "fig2.json"
    config, hyper = build(task, scale, total_sim_steps, physics=physics)
    if config_override is not None:
        config = config_override(config)
    old = json.loads(info_path.read_text()) if info_path.exists() else {}
    if old.get("complete") and not force:
        asked = (
            [a["name"] for a in arms],
            seeds,
            config.num_chunks * config.sim_steps_per_chunk,
            config.demo_batch_size,
            config.physics,
            str(demos_dir / f"{task}.npz"),
        )
        have = (
            [a["name"] for a in old["arms"]],
            old["seeds"],
            old["total_sim_steps"],
            old["config"]["demo_batch_size"],
            recorded_physics(old["config"]),
            old.get("demos", {}).get("path"),
        )
        if asked != have:
            raise SystemExit(
                f"{out} holds a complete run of other settings (arms, seeds, steps, demo "
                f"batch, physics, demonstrations: {have}; "
                f"asked {asked}): --force replaces it, or choose another --root"
            )
        print(f"{task}: complete in {out}, skipped (--force reruns it)")
        return out
    resuming = bool(old) and not force and (out / CHECKPOINT).exists()
    if resuming:
        # a cut run resumes: fig2.json's arm -> point map must stay the one its rows carry
        was = [(a["name"], a["values"]) for a in old.get("arms", [])]
        demo_was = old.get("demos", {}).get("path")
        if demo_was is not None and demo_was != str(demos_dir / f"{task}.npz"):
            raise SystemExit(
                f"{out} holds a cut run that learned from {demo_was}: rerun it with the same "
                "--demos-dir, --force restarts it, or choose another --root"
            )
        if was != [(a["name"], a["values"]) for a in arms]:
            raise SystemExit(
                f"{out} holds a cut run of other arms ({[n for n, _ in was]}; asked "
                f"{[a['name'] for a in arms]}): rerun it with the same arms, --force "
                "restarts it, or choose another --root / --ablation-dir"
            )
    out.mkdir(parents=True, exist_ok=True)
    demo_path = demos_dir / f"{task}.npz"
    demos = demo_format.load(
        demo_path,
        env=make_env(task, backend=config.backend),
        segment_length=config.demo_segment_length,
    )
    if checkpoint_every is None:
        checkpoint_every = scale.checkpoint_every
    used = dataclasses.replace(scale, physics=config.physics, checkpoint_every=checkpoint_every)
    info = {
        "task": task,
        "scale": dataclasses.asdict(used),  # with the physics and checkpoints this run used
        "arms": [{**a, "point": i} for i, a in enumerate(arms)],
        "seeds": seeds,
        "card": _card(),
        "preset": scale.preset,
        "hyper_preset": "tuned",
        "config": dataclasses.asdict(config),
        "base_hyper": {k: float(v) for k, v in dataclasses.asdict(hyper).items()},
        "demos": {"path": str(demo_path), "return_mean": float(demos.returns.mean())},
        "demo_return": float(demos.returns.mean()),
        "sim_steps_per_update": config.num_envs / config.updates_per_step,
        "learning_starts": config.learning_starts,
        "total_sim_steps": config.num_chunks * config.sim_steps_per_chunk,
        "eval_interval_sim_steps": scale.eval_every_steps
        or config.sim_steps_per_chunk * scale.eval_every,
        "eval_episodes": config.eval_envs,
        "command": sys.argv,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "complete": False,
        # the processes that ran it (a cut run resumed from its checkpoint adds one) and
        # their wall time so far, rewritten after every chunk: a run over several sessions
        # reports the time it took in all, the chunks redone since a checkpoint included
        # (a run cut before its first checkpoint starts again: its time counts from there)
        "segments": old.get("segments", 1) + 1 if resuming else 1,
        "wall_s_so_far": float(old.get("wall_s_so_far", 0.0)) if resuming else 0.0,
    }
    if resuming:
        info["started"] = old.get("started", info["started"])
        info["resumed"] = [*old.get("resumed", []), time.strftime("%Y-%m-%dT%H:%M:%S%z")]
        # a run cut before these records existed: its earlier time is not known
        info["wall_s_partial"] = bool(old.get("wall_s_partial")) or "wall_s_so_far" not in old
    before = info["wall_s_so_far"]
    _write_json(info_path, info)
    print(
        f"{task}: {len(arms)} arms x {seeds} seeds, {info['total_sim_steps']:,} simulation steps "
        f"each, on {info['card']}; demonstrations {demo_path} (return "
        f"{info['demo_return']:.1f}); out {out}",
        flush=True,
    )
    t0 = time.perf_counter()

    def chunk_done(piece, chunk, metrics) -> None:
        info["wall_s_so_far"] = before + time.perf_counter() - t0
        _write_json(info_path, info)

    res = run_sweep(
        config,
        hyper,
        [a["values"] for a in arms],
        seeds,
        demos=demos,
        out_dir=out,
        eval_every=scale.eval_every,
        progress=progress,
        resume=not force,
        checkpoint_every=checkpoint_every,
        progress_fn=chunk_done,
    )
    wall = before + time.perf_counter() - t0
    info.update(
        complete=True,
        wall_s=wall,
        wall_s_so_far=wall,
        # every run's steps over the wall time of all processes (the sweep's own rate
        # divides all steps by its last process's time)
        sim_steps_per_s=res.sim_steps / wall,
        finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )
    _write_json(info_path, info)
    print(f"{task}: done in {wall:.0f} s ({info['sim_steps_per_s']:,.0f} sim steps/s)")
    return out


def time_task(task: str, scale: Scale, chunks: int = 2, seeds: int | None = None) -> dict:
    """Time the compiled chunk and evaluation of the full program (both arms x seeds) on this
    machine and project the whole run's wall time. The timed chunks are the first ones, while
    the pretrained arm pretrains; once no run pretrains the sweep's gate skips the expert loss
    (``experiments/bench_gate.py``), so the projection is an upper bound."""
    from jaxpre.agents.ddpg import demo_arrays
    from jaxpre.demos import format as demo_format
    from jaxpre.envs.brax import make_env

    config, hyper = build(task, scale)
    demos = demo_format.load(
        Path("data/demos") / f"{task}.npz",
        env=make_env(task, backend=config.backend),
        segment_length=config.demo_segment_length,
    )
    points = [a["values"] for a in ARMS]
    arrays = demo_arrays(demos, config)
    return time_program(task, config, hyper, demos, arrays, points, seeds or scale.seeds,
                        scale.eval_every, chunks)  # fmt: skip


def time_program(
    task: str, config, hyper, demos, arrays, points: list, seeds: int, eval_every: int, chunks: int
) -> dict:
    """Time one sweep program (``points`` x ``seeds`` runs vmapped): its first chunk (the
    compile), ``chunks`` more, and with ``eval_every`` the separate evaluation (the folded one
    is inside the chunks); prints and returns them with the whole run's projected wall time."""
    import jax
    import jax.numpy as jnp

    from jaxpre.sweep import batch_hyper, make_program, run_keys

    n = len(points) * seeds
    prog = make_program(config, demos, n)
    h = batch_hyper(hyper, [p for p in points for _ in range(seeds)])
    k_init, k_eval = run_keys([s for _ in points for s in range(seeds)])
    t = time.perf_counter()
    state = prog.init(k_init, h)
    state, m = prog.chunk(state, h, arrays)
    jax.block_until_ready(m)
    compile_chunk = time.perf_counter() - t
    t = time.perf_counter()
    for _ in range(chunks):
        state, m = prog.chunk(state, h, arrays)
    jax.block_until_ready(m)
    chunk_s = (time.perf_counter() - t) / chunks
    eval_s = compile_eval = 0.0
    n_evals = 0
    if eval_every:
        t = time.perf_counter()
        jax.block_until_ready(prog.evaluate(state.actor, prog.chunk_keys(k_eval, jnp.int32(0))))
        compile_eval = time.perf_counter() - t
        t = time.perf_counter()
        jax.block_until_ready(prog.evaluate(state.actor, prog.chunk_keys(k_eval, jnp.int32(1))))
        eval_s = time.perf_counter() - t
        n_evals = -(-config.num_chunks // eval_every)
    total = compile_chunk + compile_eval + config.num_chunks * chunk_s + n_evals * eval_s
    out = {
        "task": task,
        "runs": n,
        "card": _card(),
        "chunk_sim_steps": config.sim_steps_per_chunk,
        "chunk_s": chunk_s,
        "eval_s": eval_s,
        "compile_s": compile_chunk + compile_eval,
        "chunks": config.num_chunks,
        "evaluations": n_evals,
        "projected_s": total,
    }
    print(json.dumps(out, indent=2))
    return out


# ------------------------------------------------------------------------ read back


def load_curves(task_dir: Path) -> tuple[np.ndarray, dict[int, np.ndarray], dict[int, list]]:
    """The evaluations of a sweep folder, ``(steps, {point: returns [S, E]}, {point:
    seeds})``: ``jaxpre.plotting.sweep_curves``, the one place that knows the files'
    columns."""
    from jaxpre.plotting import sweep_curves

    return sweep_curves(task_dir)


def load_task(task_dir: Path) -> dict | None:
    """``{"info", "steps", "arms": {name: returns [S, E]}}`` of a task folder, or None if it
    holds no evaluated curves yet. Without ``fig2.json`` (a plain sweep folder) point 0 is
    taken as the baseline and point 1 as the pretrained arm."""
    from jaxpre.plotting import diverged_runs, sweep_arms, table

    if table(task_dir, "evals.csv") is None and table(task_dir, "curves.csv") is None:
        return None
    info = {}
    if (task_dir / "fig2.json").exists():
        info = json.loads((task_dir / "fig2.json").read_text())
    arms = info.get("arms") or [{**a, "point": i} for i, a in enumerate(ARMS)]
    # the steps where every run of every arm was evaluated, diverged runs left out
    steps, curves = sweep_arms(task_dir, arms)
    if not curves:
        return None
    bad = diverged_runs(task_dir)
    diverged = {a["name"]: bad[a["point"]] for a in arms if a["point"] in bad}
    return {"info": info, "arms": arms, "steps": steps, "curves": curves, "diverged": diverged}


# ----------------------------------------------------------------------------- text


# the formatting lives in jaxpre.report (shared with fig3.py and methods.py)
_f, _ci, _row_ci, _factor = report.fmt, report.ci, report.row_ci, report.factor
claim_sentence = report.claim_sentence


def task_stats(data: dict, base: str = "baseline", arm: str = "pretrained") -> dict:
    from jaxpre import stats

    return stats.compare(data["steps"], data["curves"][base], data["curves"][arm])


def _settings_line(info: dict, data: dict) -> str:
    cfg = info.get("config", {})
    hp = info.get("base_hyper", {})
    nan = float("nan")
    done = "" if info.get("complete") else " **Partial: the run was cut or is still going.**"
    div = data.get("diverged") or {}
    if div:
        runs = "; ".join(f"{k} seeds {', '.join(map(str, v))}" for k, v in div.items())
        done += f" Diverged and left out: {runs}."
    last = int(data["steps"][-1]) if data["steps"].size else 0
    wall = ""
    at_least = "at least " if info.get("wall_s_partial") else ""
    if "wall_s" in info:
        wall = f"; wall time {at_least}{info['wall_s'] / 60:,.0f} min"
    elif info.get("wall_s_so_far"):
        wall = f"; wall time so far {at_least}{info['wall_s_so_far'] / 60:,.0f} min"
    if wall and info.get("segments", 1) > 1:
        wall += f" in {info['segments']} processes (a cut run resumed)"
    return (
        f"{info.get('preset', '?')} preset: {cfg.get('num_envs', '?')} envs, "
        f"{cfg.get('updates_per_step', '?')} updates per env step "
        f"({info.get('sim_steps_per_update', nan):g} simulation steps per update), networks "
        f"{tuple(cfg.get('hidden', ()))}, {info.get('hyper_preset', '?')} hyperparameters "
        f"(actor lr {hp.get('actor_lr', nan):g}, critic lr {hp.get('critic_lr', nan):g}), "
        f"lambda_Q = lambda_pi = 1, expert batch {cfg.get('demo_batch_size', '?')} segments "
        f"of {cfg.get('demo_segment_length', '?')} steps, {info.get('seeds', '?')} seeds per "
        f"arm; evaluated up to "
        f"{last:,} of {info.get('total_sim_steps', 0):,} simulation steps, "
        f"{info.get('eval_episodes', '?')} deterministic episodes every "
        f"{info.get('eval_interval_sim_steps', 0):,}; demonstrations' mean return "
        f"{info.get('demo_return', nan):,.1f}; {cfg.get('backend', '?')} backend, "
        f"{recorded_physics(cfg)} physics; "
        f"device: {info.get('card', '?')}" + f"{wall}.{done}"
    )


STATS_NOTE = report.STATS_NOTE.format(unit="simulation steps")


def _arm_row(label: str, n: int, row: dict, arm: str, reached: str) -> str:
    return (
        f"| {label} | {n} | {_row_ci(row, f'{arm}_final')} | {_row_ci(row, f'{arm}_auc')} "
        f"| {reached} |"
    )


def tables_markdown(root: Path, tasks=TASKS) -> str:
    """The generated block of docs/RESULTS.md for one root: per task the arms' final return
    and AUC, the efficiency factor, the difference of final returns and the verdict."""
    lines = [
        f"Figure: [`{root}/fig2.png`](../{root}/fig2.png); curves: `{root}/<task>/evals.csv`, "
        "`curves.csv` (gzipped in `results/`).",
        "",
    ]
    summary = []
    for task in tasks:
        data = load_task(root / task)
        lines += [f"### {task}", ""]
        if data is None:
            lines += ["Not yet run.", ""]
            summary.append(f"| {task} | not yet run | not yet run | not yet run |")
            continue
        row = task_stats(data)
        pre_at = _f(row["pre_steps"]) if math.isfinite(row["pre_steps"]) else "never (censored)"
        lines += [
            _settings_line(data["info"], data),
            "",
            "| arm | seeds | final return [95% CI] | AUC [95% CI] | runs reaching the target |",
            "|---|---|---|---|---|",
            _arm_row("DDPG", row["n_base"], row, "base", f"{row['base_reached_frac']:.0%}"),
            _arm_row(
                "DDPG + pretraining", row["n_pre"], row, "pre", f"{row['pre_reached_frac']:.0%}"
            ),
            "",
            f"- efficiency factor: {_factor(row)}; target {_f(row['target'], 1)}, reached by "
            f"the baseline's mean at {_f(row['base_steps'])} simulation steps and by the "
            f"pretrained mean at {pre_at}",
            f"- final return, pretrained - baseline: {_row_ci(row, 'diff_final')}; AUC: "
            f"{_row_ci(row, 'diff_auc')}",
            f"- the paper's claim: {claim_sentence(row)}",
            "",
        ]
        verdict = report.verdict(row)
        summary.append(f"| {task} | {_factor(row)} | {_row_ci(row, 'diff_final')} | {verdict} |")
    lines += [
        "Summary:",
        "",
        "| task | efficiency factor [95% CI] | final return difference [95% CI] | "
        "the paper's claim |",
        "|---|---|---|---|",
        *summary,
    ]
    return "\n".join(lines) + "\n"


def ablation_dirs(root: Path) -> list[Path]:
    """The ablation programs under ``root``: ``ROOT/ablations`` and any ``ROOT/ablations-*``
    (a subset of the grid run as its own program, ``run --ablations --ablation-dir``)."""
    found = [d for d in sorted(root.glob("ablations-*")) if (d / "fig2.json").exists()]
    return [root / "ablations", *found]


def _ablation_task(data: dict) -> str:
    """The task of an ablation program (its fig2.json's; halfcheetah, the grid's task, for
    folders written before other tasks had ablations)."""
    return data["info"].get("task", "halfcheetah")


def ablation_markdown(root: Path, d: Path | None = None) -> str:
    """The table of one ablation program (``d``; default ``ROOT/ablations``)."""
    from jaxpre import stats

    d = root / "ablations" if d is None else d
    data = load_task(d)
    if data is None:
        return "Not yet run (`make fig2-ablations`).\n"
    labels = {a["name"]: a.get("label", a["name"]) for a in data["arms"]}
    lines = [
        f"{_ablation_task(data)}. {_settings_line(data['info'], data)} "
        f"Figure: [`{d}/ablations.png`](../{d}/ablations.png).",
        "",
        "| arm | seeds | final return [95% CI] | AUC [95% CI] | efficiency factor vs the "
        "baseline [95% CI] | runs reaching the target | final return - baseline [95% CI] |",
        "|---|---|---|---|---|---|---|",
    ]
    base = data["curves"]["baseline"]
    fin = _ci(*stats.mean_ci(stats.final_returns(data["steps"], base)))
    auc = _ci(*stats.mean_ci([stats.area_under_curve(data["steps"], r) for r in base]))
    lines.append(f"| {labels['baseline']} | {len(base)} | {fin} | {auc} | 1 | - | - |")
    for name in data["curves"]:
        if name == "baseline":
            continue
        r = task_stats(data, "baseline", name)
        lines.append(
            f"| {labels[name]} | {r['n_pre']} | {_row_ci(r, 'pre_final')} | "
            f"{_row_ci(r, 'pre_auc')} | {_factor(r)} | {r['pre_reached_frac']:.0%} | "
            f"{_row_ci(r, 'diff_final')} |"
        )
    if "mean_x" in data["curves"] and "paper" in data["curves"]:
        r = task_stats(data, "paper", "mean_x")
        better = r["diff_final_lo"] > 0 or (r["diff_auc_lo"] > 0 and r["diff_final_hi"] >= 0)
        worse = r["diff_final_hi"] < 0 or (r["diff_auc_hi"] < 0 and r["diff_final_lo"] <= 0)
        if better:
            verdict = "the plain mean does better here, a case for making it the default"
        elif worse:
            verdict = "the paper's discounted sum does better here and stays the default"
        else:
            verdict = "no clear difference, so the paper's discounted sum stays the default"
        lines += [
            "",
            f"The reduction of X (`expert_reduction`), plain mean minus discounted sum: final "
            f"return {_row_ci(r, 'diff_final')}, AUC {_row_ci(r, 'diff_auc')}: {verdict}.",
        ]
    return "\n".join(lines) + "\n"


RESULTS_HEAD = (
    """# Results: the paper's Figures 2 and 3 (DDPG and ACER, with and without pretraining)

Zhang and Ma's Figure 2 compares DDPG with and without their pretraining (lambda_Q =
lambda_pi = 1, the first 30,000 updates, 60,000 simulation steps) on HalfCheetah, Hopper
and Walker2d. Each task here is one vmapped program of both arms over 8 seeds
(`experiments/fig2.py`). The sections below are written by `make fig2-plot` (`python
experiments/fig2.py plot --root ROOT`) from the committed curves; the text between the
markers is regenerated, the rest is kept.

"""
    + "\n".join(textwrap.wrap(STATS_NOTE, 92))
    + "\n\n"
)


def write_results_md(root: Path, path: Path = RESULTS_MD, tasks=TASKS, ablations=None) -> None:
    """Replace (or append) this root's block of ``path`` between its markers. ``ablations``
    (default: for the GPU root, or where an ablation folder exists) adds the ablation tables:
    each folder's, and a "not yet run" line for a missing ``ROOT/ablations`` where asked for
    (``ablations=True``) or at the GPU root, whose grid it is (``make fig2-ablations``)."""
    missing_too = ablations if ablations is not None else str(root) == SCALES["gpu"].root
    if ablations is None:
        ablations = missing_too or any(d.is_dir() for d in ablation_dirs(root))
    title = {
        "results/fig2": "Figure 2 at the paper's scale (GPU, 1M steps, `make fig2`)",
        "results/fig2-cpu": "Figure 2, CPU version, 120k steps (`make fig2-cpu ENV=...`)",
        "results/fig2-cpu-300k": "Figure 2, CPU version, 300k steps (`make fig2-cpu-300k ENV=...`)",
        "results/fig2-cpu-1m": "Figure 2, CPU version, 1M steps (`make fig2-cpu-1m ENV=...`)",
        "results/fig2-cpu-300k-cpuexpert": "Figure 2, CPU version, 300k steps, weaker experts "
        "(`--demos-dir data/demos/cpu`)",
    }.get(str(root), f"Figure 2: `{root}`")
    block = [f"<!-- BEGIN fig2 {root} -->", f"## {title}", "", tables_markdown(root, tasks)]
    if ablations:
        for d in ablation_dirs(root):
            if d.is_dir() or missing_too:
                block += [f"### Ablations ({d})", "", ablation_markdown(root, d)]
    block.append(f"<!-- END fig2 {root} -->")
    text = "\n".join(block) + "\n"
    report.replace_block(
        path, f"<!-- BEGIN fig2 {root} -->", f"<!-- END fig2 {root} -->", text, RESULTS_HEAD
    )


# ----------------------------------------------------------------------------- plot


def plot_roots(task: str, roots: list[Path], out: Path) -> Path:
    """One panel: ``task``'s baseline and pretrained arms from each root (programs of other
    settings side by side, e.g. two experts' demonstrations), mean and 95% band over seeds,
    each root's demonstrations' return dotted in its pretrained arm's colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxpre.plotting import save_png

    fig, ax = plt.subplots(figsize=(8, 5))
    colors = plt.get_cmap("tab20").colors  # pairs: a dark and a light shade
    for i, root in enumerate(roots):
        data = load_task(Path(root) / task)
        if data is None:
            raise SystemExit(f"{Path(root) / task} holds no evaluated curves")
        demo = data["info"].get("demo_return")
        tag = f"{root}" + (f", demonstrations {demo:,.0f}" if demo is not None else "")
        pre_color, base_color = colors[(2 * i) % 20], colors[(2 * i + 1) % 20]
        arms = [("baseline", f"DDPG ({tag})", base_color),
                ("pretrained", f"DDPG + pretraining ({tag})", pre_color)]  # fmt: skip
        _draw_arms(ax, data, arms)
        if demo is not None:
            ax.axhline(demo, color=pre_color, ls=":", lw=1.2)
        if i == 0:
            for end, color, label in pretrain_lines(data, arms):
                ax.axvline(end, color=color, ls="--", lw=1, label=label)
    ax.set_title(f"{task}: DDPG with and without pretraining, mean and 95% bootstrap band")
    ax.set_xlabel("simulation steps")
    ax.set_ylabel("evaluation return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, out, dpi=110)
    plt.close(fig)
    return out


_band = report.band


def _pretrain_end(info: dict, updates: float = PRETRAIN_UPDATES) -> float | None:
    ratio = info.get("sim_steps_per_update")
    if not ratio:
        return None
    return updates * ratio + info.get("learning_starts", 0)


def pretrain_lines(data: dict, arms_to_draw) -> list[tuple[float, str, str]]:
    """``(step, colour, label)`` of where each drawn arm's pretraining ends: one black line
    at the program's own length (its ``pretrain_updates``, else its base hyperparameters',
    else the paper's), a line in the arm's colour for an arm of another length (the length
    ablation), none for an arm without pretraining or one that ends past the last step."""
    info, x = data["info"], data["steps"]
    base = info.get("base_hyper", {}).get("pretrain_updates", PRETRAIN_UPDATES)
    base = info.get("pretrain_updates", base)
    values = {a["name"]: a.get("values", {}) for a in info.get("arms") or ARMS}
    lines = []
    for name, label, color in arms_to_draw:
        updates = values.get(name, {}).get("pretrain_updates", base)
        end = _pretrain_end(info, updates) if updates > 0 else None
        if end is None or name not in data["curves"] or (len(x) and end > x[-1]):
            continue
        if updates != base:
            lines.append((end, color, f"{label}: pretraining ends"))
        elif (end, "black", "pretraining ends") not in lines:
            lines.append((end, "black", "pretraining ends"))
    return lines


def _draw_arms(ax, data, arms_to_draw):
    """Each arm of ``arms_to_draw`` (name, label, colour) that ``data`` holds: its seed mean
    and 95% bootstrap band."""
    x = data["steps"]
    for name, label, color in arms_to_draw:
        if name not in data["curves"]:
            continue
        c = data["curves"][name]
        m, lo, hi = _band(c)
        ax.plot(x, m, color=color, label=f"{label} (n={len(c)})", lw=1.5)
        ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)


def _draw(ax, data, arms_to_draw, title):
    info = data["info"]
    _draw_arms(ax, data, arms_to_draw)
    for end, color, label in pretrain_lines(data, arms_to_draw):
        ax.axvline(end, color=color, ls="--", lw=1, label=label)
    if "demo_return" in info:
        ax.axhline(info["demo_return"], color="saddlebrown", ls="--", lw=1, label="demonstrations")
    ax.set_title(title + ("" if info.get("complete", True) else " (partial)"))
    ax.set_xlabel("simulation steps")
    ax.grid(alpha=0.3)


def plot_root(root: Path, tasks=TASKS) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxpre.plotting import save_png, table

    written = []
    dirs = [root / t for t in tasks] + ablation_dirs(root)
    if not any(table(d, f) for d in dirs for f in ("evals.csv", "curves.csv")):
        print(f"{root}: no runs yet, skipped")  # no figure of empty panels
        return written
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 4), squeeze=False)
    arms = [("baseline", "DDPG", "tab:blue"), ("pretrained", "DDPG + pretraining", "tab:red")]
    for ax, task in zip(axes[0], tasks, strict=True):
        data = load_task(root / task)
        if data is None:
            ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
            ax.set_title(task)
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        _draw(ax, data, arms, task)
    axes[0][0].set_ylabel("evaluation return")
    report.figure_legend(fig, axes[0], loc="lower center", fontsize=9)
    fig.suptitle(
        f"DDPG with and without pretraining, mean and 95% bootstrap band over seeds ({root})",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    out = root / "fig2.png"
    save_png(fig, out, dpi=110)
    plt.close(fig)
    written.append(out)

    for d in ablation_dirs(root):
        data = load_task(d)
        if data is None:
            continue
        fig, ax = plt.subplots(figsize=(8, 5))
        cmap = plt.get_cmap("tab10")
        arms = [(a["name"], a.get("label", a["name"]), cmap(i)) for i, a in enumerate(data["arms"])]
        title = f"{_ablation_task(data)} ablations" + (
            "" if d.name == "ablations" else f" ({d.name})"
        )
        _draw(ax, data, arms, title)
        ax.set_ylabel("evaluation return")
        ax.legend(fontsize=7)
        fig.tight_layout()
        out = d / "ablations.png"
        save_png(fig, out, dpi=110)
        plt.close(fig)
        written.append(out)
    return written


# ------------------------------------------------------------------------------ CLI


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="experiments/fig2.py", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run tasks (one vmapped sweep each); finished ones are skipped")
    r.add_argument("--scale", choices=sorted(SCALES), default="gpu")
    r.add_argument(
        "--tasks",
        default=None,
        help="comma-separated tasks (default all; with --ablations one task, default halfcheetah)",
    )
    r.add_argument("--root", default=None, help="output root (default: the scale's)")
    r.add_argument("--seeds", type=int, default=None, help="seeds per arm (default: the scale's)")
    r.add_argument(
        "--total-sim-steps", type=int, default=None, help="run length (default: the scale's)"
    )
    r.add_argument(
        "--ablations",
        action="store_true",
        help="the ablation grid instead (halfcheetah, the paper's; another task needs "
        "--ablation-dir ablations-NAME)",
    )
    r.add_argument(
        "--arms",
        default=None,
        help="with --ablations: comma-separated arms to run (default all; the baseline always)",
    )
    r.add_argument(
        "--ablation-dir",
        default="ablations",
        help="with --ablations: the folder under ROOT (ablations or ablations-NAME; another "
        "subset of the grid is another program, so it needs a folder of its own)",
    )
    r.add_argument("--force", action="store_true", help="rerun tasks marked complete")
    r.add_argument(
        "--physics", default=None, help="physics setting (brax, fast, warp; default: the scale's)"
    )
    r.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        help="chunks between sweep checkpoints (0: none; default: the scale's)",
    )
    r.add_argument(
        "--demo-batch-size",
        type=int,
        default=None,
        help="expert segments per pretraining update (default: the preset's, 64 segments of "
        "10 steps); a static size, so another value is another program and folder",
    )
    r.add_argument(
        "--demos-dir",
        default="data/demos",
        help="folder of the demonstrations, TASK.npz (default data/demos: the shipped experts')",
    )
    r.add_argument("--no-plot", action="store_true", help="skip the figure and tables at the end")
    r.add_argument("--no-progress", action="store_true")
    q = sub.add_parser("plot", help="figure and docs/RESULTS.md tables from the curves")
    q.add_argument(
        "--root", nargs="+", default=["results/fig2"], help="roots (missing ones skipped)"
    )
    q.add_argument("--results", default=str(RESULTS_MD), help="markdown file for the tables")
    q.add_argument("--tasks", default=None, help="comma-separated tasks (default all three)")
    pr = sub.add_parser("plot-roots", help="one task's arms from several roots in one panel")
    pr.add_argument("task", choices=TASKS)
    pr.add_argument("roots", nargs="+", type=Path, help="roots holding ROOT/TASK")
    pr.add_argument("--out", type=Path, required=True, help="the figure (.png)")
    t = sub.add_parser("time", help="time one chunk and one evaluation, project the run time")
    t.add_argument("--scale", choices=sorted(SCALES), default="cpu")
    t.add_argument("--task", default="halfcheetah")
    t.add_argument("--chunks", type=int, default=2)
    a = p.parse_args(argv)

    if a.cmd == "time":
        time_task(a.task, SCALES[a.scale], a.chunks)
        return
    if a.cmd == "plot-roots":
        print(f"wrote {plot_roots(a.task, a.roots, a.out)}")
        return
    if a.cmd == "plot":
        tasks = tuple(x.strip() for x in (a.tasks or ",".join(TASKS)).split(",") if x.strip())
        if not tasks or set(tasks) - set(TASKS):
            raise SystemExit(f"--tasks must be some of {', '.join(TASKS)}, got {a.tasks!r}")
        for root in map(Path, a.root):
            if root.is_dir():
                for f in plot_root(root, tasks):
                    print(f"wrote {f}")
            else:
                print(f"{root}: no such folder, no figure; its tables say 'not yet run'")
            write_results_md(root, Path(a.results), tasks)
            print(f"wrote the tables of {root} into {a.results}")
        return
    scale = SCALES[a.scale]
    root = Path(a.root or scale.root)
    # the ablation grid's task is halfcheetah unless named; Figure 2's, all three
    default = "halfcheetah" if a.ablations else ",".join(TASKS)
    tasks = [x.strip() for x in (a.tasks or default).split(",") if x.strip()]
    bad = [x for x in tasks if x not in TASKS]
    if bad:
        raise SystemExit(f"unknown task(s) {bad}; known: {', '.join(TASKS)}")
    if a.arms is not None and not a.ablations:
        raise SystemExit("--arms selects ablation arms: use it with --ablations")
    if a.ablation_dir != "ablations" and not (
        a.ablations and re.fullmatch(r"ablations-[A-Za-z0-9_]+", a.ablation_dir)
    ):
        raise SystemExit(
            "--ablation-dir is a folder name ablations-NAME (NAME: letters, digits, _), "
            "used with --ablations"
        )
    demos_dir = Path(a.demos_dir)
    missing = [t for t in tasks if not (demos_dir / f"{t}.npz").is_file()]
    if missing:
        raise SystemExit(f"--demos-dir {demos_dir} has no {', '.join(t + '.npz' for t in missing)}")
    override = None
    if a.demo_batch_size is not None:
        if a.demo_batch_size < 1:
            raise SystemExit(f"--demo-batch-size must be >= 1, got {a.demo_batch_size}")
        override = functools.partial(dataclasses.replace, demo_batch_size=a.demo_batch_size)
    if a.ablations:
        if len(tasks) != 1:
            raise SystemExit(f"--ablations runs one task's grid at a time, got --tasks {a.tasks}")
        task = tasks[0]
        if task != "halfcheetah" and a.ablation_dir == "ablations":
            raise SystemExit(
                f"{root / 'ablations'} is halfcheetah's grid: name {task}'s program's folder "
                f"with --ablation-dir ablations-NAME (e.g. ablations-{task})"
            )
        run_task(
            task,
            scale,
            root,
            select_ablations(a.arms),
            a.seeds or scale.ablation_seeds,
            a.total_sim_steps,
            demos_dir=demos_dir,
            out_name=a.ablation_dir,
            force=a.force,
            config_override=override,
            progress=not a.no_progress,
            physics=a.physics,
            checkpoint_every=a.checkpoint_every,
        )
    else:
        for task in tasks:
            run_task(
                task,
                scale,
                root,
                ARMS,
                a.seeds or scale.seeds,
                a.total_sim_steps,
                demos_dir=demos_dir,
                force=a.force,
                config_override=override,
                progress=not a.no_progress,
                physics=a.physics,
                checkpoint_every=a.checkpoint_every,
            )
    if not a.no_plot:
        for f in plot_root(root):
            print(f"wrote {f}")
        if Path(root).resolve().is_relative_to(Path.cwd().resolve()):
            write_results_md(root)
            print(f"wrote the tables of {root} into {RESULTS_MD}")
        else:  # a scratch root (/tmp/...) has no place in the repository's results page
            print(f"{root} is outside {Path.cwd()}: its tables are not written into {RESULTS_MD}")


if __name__ == "__main__":
    main()
