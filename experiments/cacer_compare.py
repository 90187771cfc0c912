"""Continuous ACER with and without expert pretraining, over seeds, with the Figure 2
statistics (``jaxpre.stats.compare``).

    python experiments/cacer_compare.py run [--scale gpu|cpu] [--envs halfcheetah,hopper]
        [--seeds N] [--arms baseline,pretrained] [--total-sim-steps N] [--out DIR]
        [--checkpoint-every N] [--no-progress]
    python experiments/cacer_compare.py summary [--scale ...] [--envs ...] [--out DIR]

``run``: per task one vmapped sweep (``jaxpre.sweep.run_sweep``, one compiled program) of
the arms x seeds in OUT/ENV/: ``curves.csv`` (per run and chunk: the losses, the training
episodes' return), ``evals.csv`` (the folded evaluations of the policy's mean),
``summary.csv``, ``manifest.json``, written after every chunk, and ``cacer.json`` (the
arms' grid points). A cut sweep resumes from its checkpoint (every ``--checkpoint-every``
chunks; deleted when it ends), a finished one is skipped; ``--arms`` picks the sweep's
points, and a folder holds one sweep (another set of arms there is refused: pass another
``--out``). The pretrained arm learns from data/demos/ENV.npz. ``summary`` (also the end of
``run``): OUT/ENV/summary.json (final return and AUC, means with 95% bootstrap CIs over
seeds, the difference, the efficiency factor; of the evaluations, and under
``train_return`` of the training episodes) and OUT/ENV/returns.png (mean and 95% band per
arm, both measures, pretraining's mean end), from the files on disk. Both measures, because
the policy's mean and its samples can disagree: the mean can stand still in most episodes
where the samples run (see results/README.md).

Scales (``SCALES``): ``gpu`` 32 envs of 20-step rollouts, replay ratio 16 with at most 32
replay updates (about 26k updates in 1M steps), the 'fast' physics, 4 seeds, 1M
simulation steps, halfcheetah and hopper; ``cpu`` the settings of the committed CPU run
(``experiments/cacer_cpu.py`` reads them from here: the quickstart preset, 4 envs of
20-step rollouts, replay ratio 4 with at most 8 replay updates, Adam 5e-4, initial std
0.6), 5 seeds, 120k steps, halfcheetah. The paper gives no ACER pretraining length; as
Figure 3 (``fig3.py``) the pretrained arm keeps the expert terms for the first 36% of its
updates, the share of the authors' released ACER run (``pretrain_updates_for``). Needs brax
and mujoco, not tyro.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from jaxpre import report, stats
from jaxpre.agents.cacer_config import CONFIG_PRESETS, QUICKSTART_HYPER, CACERConfig, CACERHyper
from jaxpre.plotting import read_table, save_png, sweep_arms, table

ARMS = ("baseline", "pretrained")
PRETRAIN_SHARE = 0.36  # of the run's updates (fig3.py: 4M of the authors' 11M agent steps)


@dataclasses.dataclass(frozen=True)
class Scale:
    config: CACERConfig
    hyper: CACERHyper
    seeds: int
    envs: tuple[str, ...]
    out: str


SCALES = {
    # the 'gpu' preset's 128 envs of 50-step rollouts make ~800 updates in 1M steps, too few
    # to move the policy (a CPU pilot at 128 x 50: no gain in 64k steps; at 32 x 20 with
    # replay ratio 8: none in 300k); these settings, piloted on the CPU for 600k steps (one
    # seed, no demonstrations), learn: the training episodes' return rises from 250k steps
    "gpu": Scale(
        dataclasses.replace(
            CONFIG_PRESETS["gpu"],
            num_envs=32,
            rollout_len=20,
            batch_size=32,
            max_replay=32,
            iterations_per_chunk=15,
            log_std_init=-0.5,
            eval_every_steps=20_000,
            physics="fast",
        ),
        CACERHyper(policy_lr=5e-4, critic_lr=5e-4, replay_ratio=16.0),
        4,
        ("halfcheetah", "hopper"),
        "results/acer-continuous/gpu",
    ),
    "cpu": Scale(
        dataclasses.replace(
            CONFIG_PRESETS["quickstart"],
            total_sim_steps=120_000,
            max_replay=8,
            log_std_init=-0.5,
            eval_envs=4,
            eval_every_steps=10_000,
            physics="brax",  # as its committed results ran, before 'fast' became the default
        ),
        QUICKSTART_HYPER.replace(policy_lr=5e-4, critic_lr=5e-4, replay_ratio=4.0),
        5,
        ("halfcheetah",),
        "results/acer-continuous/cpu-compare",
    ),
}


def expected_updates(config: CACERConfig, replay_ratio: float) -> float:
    """Mean number of updates of a run: per iteration one on-policy update and
    min(Poisson(replay_ratio), max_replay) replay updates."""
    m = config.max_replay
    p = [math.exp(-replay_ratio) * replay_ratio**k / math.factorial(k) for k in range(m)]
    mean_replay = sum(k * pk for k, pk in enumerate(p)) + m * (1.0 - sum(p))
    iterations = config.num_chunks * config.iterations_per_chunk
    return iterations * (1.0 + mean_replay)


def pretrain_updates_for(config: CACERConfig, replay_ratio: float) -> float:
    return float(round(PRETRAIN_SHARE * expected_updates(config, replay_ratio)))


def arm_hyper(scale: Scale, config: CACERConfig, arm: str) -> CACERHyper:
    pre = pretrain_updates_for(config, scale.hyper.replay_ratio) if arm == "pretrained" else 0.0
    return scale.hyper.replace(pretrain_updates=pre)


def arm_points(scale: Scale, config: CACERConfig, arms) -> list[dict]:
    """The sweep's grid points, one per arm, in ``arms`` order: the arms differ in
    ``pretrain_updates`` alone."""
    return [{"pretrain_updates": arm_hyper(scale, config, arm).pretrain_updates} for arm in arms]


def run(scale: Scale, config: CACERConfig, envs, seeds: int, arms, out: Path,
        progress: bool = True, checkpoint_every: int = 25,
        demo_file: str = "data/demos/{env}.npz") -> None:  # fmt: skip
    """Per task one vmapped sweep of (arms x seeds) in OUT/ENV/ (``jaxpre.sweep.run_sweep``:
    its CSVs after every chunk, a checkpoint every ``checkpoint_every`` chunks; a rerun
    resumes a cut sweep, and skips a finished one) and ``cacer.json``, the arms' points.
    The pretrained arm learns from ``demo_file`` (``{env}``: the task)."""
    from jaxpre.demos import format as demo_format
    from jaxpre.envs.brax import make_env
    from jaxpre.sweep import run_sweep

    for env_name in envs:
        cfg = dataclasses.replace(config, env=env_name)
        d = out / env_name
        points = arm_points(scale, cfg, arms)
        info = {"arms": [{"name": a, "point": i, **pt}
                         for i, (a, pt) in enumerate(zip(arms, points, strict=True))]}  # fmt: skip
        if _finished(d, info, cfg, seeds):
            print(f"{env_name}: done already ({d})")
            continue
        if (d / "cacer.json").exists() and json.loads((d / "cacer.json").read_text()) != info:
            raise SystemExit(
                f"cacer_compare: {d} holds a sweep of other arms or settings (cacer.json); "
                "a new sweep there would overwrite it: pass another --out"
            )
        demos = None
        if "pretrained" in arms:
            env = make_env(env_name, backend=cfg.backend, physics=cfg.physics)
            demos = demo_format.load(
                demo_file.format(env=env_name), env=env, segment_length=cfg.demo_segment_length
            )
        d.mkdir(parents=True, exist_ok=True)
        (d / "cacer.json").write_text(json.dumps(info, indent=1) + "\n")
        t0 = time.time()
        res = run_sweep(
            cfg, scale.hyper, points, seeds, demos=demos, out_dir=d, progress=progress,
            resume=True, checkpoint_every=checkpoint_every,
        )  # fmt: skip
        for a in info["arms"]:
            last = res.evals["eval_return"][a["point"], :, -1]
            print(f"{env_name} {a['name']}: last evaluations {np.round(last, 1).tolist()}, "
                  f"{time.time() - t0:.0f} s for the sweep", flush=True)  # fmt: skip


def _finished(d: Path, info: dict, cfg: CACERConfig, seeds: int) -> bool:
    """Whether OUT/ENV holds a finished sweep of these arms, seeds and settings."""
    from jaxpre.train import to_jsonable

    if not (d / "cacer.json").exists() or not (d / "manifest.json").exists():
        return False
    m = json.loads((d / "manifest.json").read_text())
    return (
        json.loads((d / "cacer.json").read_text()) == info
        and m.get("complete") is True
        and m.get("seeds") == list(range(seeds))
        and m.get("config") == json.loads(json.dumps(to_jsonable(cfg)))
    )


def load_arms(task_dir: Path, column: str = "eval_return") -> dict | None:
    """``{"steps", "curves": {arm: [seeds, steps]}, "arms"}`` of a task's sweep folder, on
    the steps where every run of every arm has a value; None before it has any.
    ``eval_return``: the folded evaluations (the policy's mean); ``train_return``: the
    training episodes (the policy's samples), per chunk."""
    if not (task_dir / "cacer.json").exists() or table(task_dir, "curves.csv") is None:
        return None
    arms = json.loads((task_dir / "cacer.json").read_text())["arms"]
    steps, curves = sweep_arms(task_dir, arms, column)
    if len(curves) < len(ARMS):
        return None
    return {"steps": steps, "curves": curves, "arms": arms}


def pretrain_ends(task_dir: Path, point: int) -> list[float]:
    """Per seed of ``point``: the simulation step that ends the first chunk whose
    ``pretraining`` flag (its mean over the chunk's updates) is below 1, as
    ``jaxpre.plotting.pretrain_end`` reads a run's log."""
    ends: dict[str, float] = {}
    for r in read_table(table(task_dir, "curves.csv")):
        if int(r["point"]) == point and r["seed"] not in ends and float(r["pretraining"]) < 1:
            ends[r["seed"]] = float(r["sim_steps"])
    return list(ends.values())


def summary(envs, out: Path) -> None:
    for env_name in envs:
        d = out / env_name
        data = {c: load_arms(d, c) for c in ("eval_return", "train_return")}
        if data["eval_return"] is None:
            print(f"{env_name}: no evaluation of both arms yet")
            continue
        rows = {}
        for c, dat in data.items():
            if dat is not None:
                cv = dat["curves"]
                rows[c] = stats.compare(dat["steps"], cv["baseline"], cv["pretrained"])
        pre = next(a["point"] for a in data["eval_return"]["arms"] if a["name"] == "pretrained")
        ends = pretrain_ends(d, pre)
        end = float(np.mean(ends)) if ends else None
        row = {**rows["eval_return"], "pretrain_end": end}
        if "train_return" in rows:
            row["train_return"] = rows["train_return"]
        (d / "summary.json").write_text(json.dumps(row, indent=1) + "\n")
        _plot(d / "returns.png", data, env_name, end)
        for c, r in rows.items():
            what = "evaluation (mean)" if c == "eval_return" else "training episodes (samples)"
            print(
                f"{env_name}, {what}: final {report.row_ci(r, 'base_final')} (baseline) against "
                f"{report.row_ci(r, 'pre_final')} (pretrained), difference "
                f"{report.row_ci(r, 'diff_final')}; AUC difference {report.row_ci(r, 'diff_auc')};"
                f" efficiency factor {report.factor(r)}; seeds {r['n_base']} and {r['n_pre']}"
            )


def _plot(path: Path, data: dict, env_name: str, end: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    titles = {
        "eval_return": "evaluation: the policy's mean",
        "train_return": "training episodes: the policy's samples",
    }
    panels = [(c, t) for c, t in titles.items() if data.get(c)]
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4), squeeze=False)
    names = {"baseline": "continuous ACER", "pretrained": "+ pretraining"}
    for ax, (c, title) in zip(axes[0], panels, strict=True):
        steps, curves = data[c]["steps"], data[c]["curves"]
        for arm, color in zip(ARMS, ("tab:blue", "tab:red"), strict=True):
            m, lo, hi = report.band(curves[arm])
            ax.plot(steps, m, color=color, label=f"{names[arm]} ({len(curves[arm])} seeds)")
            ax.fill_between(steps, lo, hi, color=color, alpha=0.2)
        if end is not None:
            ax.axvline(end, color="k", ls="--", lw=1, label="pretraining ends (mean)")
        ax.set_xlabel("simulation steps")
        ax.set_ylabel("return")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0][0].legend()
    fig.suptitle(f"continuous ACER, {env_name}: mean and 95% band over seeds")
    fig.tight_layout()
    save_png(fig, path, dpi=120)
    plt.close(fig)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("phase", choices=("run", "summary"))
    p.add_argument("--scale", choices=tuple(SCALES), default="gpu")
    p.add_argument("--envs", help="comma-separated (default: the scale's)")
    p.add_argument("--seeds", type=int, help="seeds per arm (default: the scale's)")
    p.add_argument("--arms", default=",".join(ARMS), help="comma-separated, of " + ",".join(ARMS))
    p.add_argument("--total-sim-steps", type=int, help="per run (default: the scale's)")
    p.add_argument("--out", help="results folder (default: the scale's)")
    p.add_argument("--checkpoint-every", type=int, default=25, help="chunks (0: never)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    scale = SCALES[a.scale]
    envs = a.envs.split(",") if a.envs else list(scale.envs)
    arms = a.arms.split(",")
    if not set(arms) <= set(ARMS) or not arms:
        p.error(f"--arms takes {', '.join(ARMS)}, got {a.arms!r}")
    seeds = scale.seeds if a.seeds is None else a.seeds
    if seeds < 1:
        p.error(f"--seeds must be >= 1, got {seeds}")
    config = scale.config
    if a.total_sim_steps is not None:
        config = dataclasses.replace(config, total_sim_steps=a.total_sim_steps)
    out = Path(a.out or scale.out)
    if a.phase == "run":
        run(scale, config, envs, seeds, arms, out, not a.no_progress, a.checkpoint_every)
    summary(envs, out)


if __name__ == "__main__":
    main()
