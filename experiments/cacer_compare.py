"""Continuous ACER with and without expert pretraining, over seeds, with the Figure 2
statistics (``jaxpre.stats.compare``).

    python experiments/cacer_compare.py run [--scale gpu|cpu] [--envs halfcheetah,hopper]
        [--seeds N] [--arms baseline,pretrained] [--total-sim-steps N] [--out DIR]
    python experiments/cacer_compare.py summary [--scale ...] [--envs ...] [--out DIR]

``run``: for each task, seed and arm one run in OUT/ENV/ARM-sSEED/ (log.csv, evals.csv,
manifest.json; a run cut short resumes from its checkpoint, a finished one is skipped; the
checkpoint, with its replay, is deleted when the run ends). The pretrained arm learns from
data/demos/ENV.npz. ``--arms`` lets the two arms run as two processes. ``summary`` (also
the end of ``run``): OUT/ENV/summary.json (final return and AUC of the folded evaluations,
means with 95% bootstrap CIs over seeds, the difference, the efficiency factor) and
OUT/ENV/returns.png (mean and 95% band per arm, pretraining's mean end), from the finished
runs on disk.

Scales (``SCALES``): ``gpu`` the 'gpu' preset (128 envs, 50-step rollouts), 4 seeds, 1M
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
from jaxpre.plotting import eval_curve, pretrain_end, read_evals, read_log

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
    "gpu": Scale(
        dataclasses.replace(CONFIG_PRESETS["gpu"], log_std_init=-0.5),
        CACERHyper(policy_lr=5e-4, critic_lr=5e-4, replay_ratio=4.0),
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


def run(scale: Scale, config: CACERConfig, envs, seeds: int, arms, out: Path) -> None:
    from jaxpre.demos import format as demo_format
    from jaxpre.drivers.cacer import train_cacer
    from jaxpre.envs.brax import make_env
    from jaxpre.train import CHECKPOINT

    for env_name in envs:
        cfg = dataclasses.replace(config, env=env_name)
        demos = None
        if "pretrained" in arms:
            env = make_env(env_name, backend=cfg.backend, physics=cfg.physics)
            demos = demo_format.load(
                f"data/demos/{env_name}.npz", env=env, segment_length=cfg.demo_segment_length
            )
        for seed in range(seeds):
            for arm in arms:
                run_dir = out / env_name / f"{arm}-s{seed}"
                if (run_dir / "done.json").exists():
                    continue
                hyper = arm_hyper(scale, cfg, arm)
                t0 = time.time()
                train_cacer(cfg, hyper, seed=seed, demos=demos if arm == "pretrained" else None,
                            run_dir=run_dir, progress=False)  # fmt: skip
                wall = time.time() - t0
                (run_dir / CHECKPOINT).unlink(missing_ok=True)
                done = {"wall_s": wall, "pretrain_updates": hyper.pretrain_updates}
                (run_dir / "done.json").write_text(json.dumps(done, indent=1) + "\n")
                _, y, _ = eval_curve(read_evals(run_dir))
                print(f"{env_name} {arm} s{seed}: last evaluation {y[-1]:.1f}, {wall:.0f} s",
                      flush=True)  # fmt: skip


def load_arm(task_dir: Path, arm: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Steps and [seeds, evaluations] returns of an arm's finished runs, on the steps
    every run evaluated."""
    runs = []
    for d in sorted(task_dir.glob(f"{arm}-s*"), key=lambda p: int(p.name.split("-s")[-1])):
        if (d / "done.json").exists():
            x, y, _ = eval_curve(read_evals(d))
            runs.append(dict(zip(x.tolist(), y.tolist(), strict=True)))
    if not runs:
        return None
    steps = sorted(set.intersection(*(set(r) for r in runs)))
    return np.array(steps), np.array([[r[s] for s in steps] for r in runs])


def summary(envs, out: Path) -> None:
    for env_name in envs:
        d = out / env_name
        arms = {arm: load_arm(d, arm) for arm in ARMS}
        if any(a is None for a in arms.values()):
            print(f"{env_name}: not every arm has a finished run yet")
            continue
        steps = np.array(sorted(set(arms["baseline"][0]) & set(arms["pretrained"][0])))
        curves = {a: y[:, np.isin(x, steps)] for a, (x, y) in arms.items()}
        row = stats.compare(steps, curves["baseline"], curves["pretrained"])
        ends = [pretrain_end(read_log(r), json.loads((r / "manifest.json").read_text()))
                for r in d.glob("pretrained-s*") if (r / "done.json").exists()]  # fmt: skip
        ends = [e for e in ends if e is not None]
        row["pretrain_end"] = float(np.mean(ends)) if ends else None
        (d / "summary.json").write_text(json.dumps(row, indent=1) + "\n")
        _plot(d / "returns.png", steps, curves, env_name, row["pretrain_end"])
        print(
            f"{env_name}: final {report.row_ci(row, 'base_final')} (baseline) against "
            f"{report.row_ci(row, 'pre_final')} (pretrained), difference "
            f"{report.row_ci(row, 'diff_final')}; AUC difference {report.row_ci(row, 'diff_auc')};"
            f" efficiency factor {report.factor(row)}; seeds {row['n_base']} and {row['n_pre']}"
        )


def _plot(path: Path, steps, curves: dict, env_name: str, end: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    names = {"baseline": "continuous ACER", "pretrained": "+ pretraining"}
    for arm, color in zip(ARMS, ("tab:blue", "tab:red"), strict=True):
        m, lo, hi = report.band(curves[arm])
        label = f"{names[arm]} ({len(curves[arm])} seeds)"
        ax.plot(steps, m, color=color, label=label)
        ax.fill_between(steps, lo, hi, color=color, alpha=0.2)
    if end is not None:
        ax.axvline(end, color="k", ls="--", lw=1, label="pretraining ends (mean)")
    ax.set_xlabel("simulation steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(f"continuous ACER, {env_name}: mean and 95% band over seeds")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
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
        run(scale, config, envs, seeds, arms, out)
    summary(envs, out)


if __name__ == "__main__":
    main()
