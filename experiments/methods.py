"""The demonstration methods side by side (jaxpre.agents.ddpg_methods): per task ONE
vmapped sweep over the methods x seeds, the same demonstrations, seeds and budget, then
the statistics of Figure 2 (jaxpre.stats: final return and AUC with 95% bootstrap
intervals, the simulation-efficiency factor against plain DDPG).

    python experiments/methods.py run --scale gpu            # make methods
    python experiments/methods.py run --scale cpu            # make methods-cpu
    python experiments/methods.py time --scale cpu           # project the wall time
    python experiments/methods.py plot --root results/methods

Scales: 'gpu' (halfcheetah and hopper, 8 seeds per method, 1M simulation steps, the 'gpu'
preset, a folded evaluation every 10,000 steps), 'cpu' (halfcheetah and hopper, 4 seeds,
60,000 steps, the 'quickstart' preset with 2,000 pretraining updates, a separate
evaluation every 5 chunks; about 70 minutes per task on a 2-core CPU). A run resumes
from its sweep checkpoint; a finished task is skipped.
Outputs: ROOT/TASK/ (the sweep's CSVs, methods.json), ROOT/methods.png, ROOT/table.md and
a block of docs/RESULTS.md between markers. No tyro: it runs on a bare GPU machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from jaxpre import report
from jaxpre.envs.physics import recorded_physics

_HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(_HERE.parent))
sys.path.append(str(_HERE))  # the sibling fig2.py, imported as a module (in sys.modules)
import fig2  # noqa: E402

# the arms, in this order; 'none' (plain DDPG) is the baseline of every factor
METHOD_ARMS = ("none", "zhang-ma", "bc", "qfilter", "qfilter-pretrain", "ddpgfd", "rlpd")
BASELINE = "none"
COLORS = dict(
    zip(
        METHOD_ARMS,
        ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:pink", "tab:orange", "tab:brown"),
        strict=True,
    )
)


@dataclasses.dataclass(frozen=True)
class Scale:
    tasks: tuple[str, ...]
    fig2_scale: str  # the Figure 2 scale whose preset and evaluation this one uses
    total_sim_steps: int
    seeds: int
    pretrain_updates: float
    root: str
    note: str


TASKS3 = ("halfcheetah", "hopper", "walker2d")
SCALES = {
    "gpu": Scale(("halfcheetah", "hopper"), "gpu", 1_000_000, 8, 30_000.0, "results/methods",
                 "the paper's scale"),
    "cpu": Scale(TASKS3, "cpu", 60_000, 4, 2_000.0, "results/methods-cpu",
                 "CPU version (quickstart preset)"),
}  # fmt: skip


def arms():
    from jaxpre.agents.ddpg_methods import METHODS

    return [{"name": m, "label": METHODS[m].label, "values": {"method": m}} for m in METHOD_ARMS]


def build(task: str, scale: Scale):
    """``(config, hyper, fig2 scale)``: fig2's setting of the scale, the methods' pretraining
    length, and the static method flags on (every arm in one program)."""
    s2 = fig2.SCALES[scale.fig2_scale]
    config, hyper = fig2.build(task, s2, scale.total_sim_steps)
    config = dataclasses.replace(
        config, demo_transitions=True, whole_run_segments=True, bc_terms=True
    )
    return config, hyper.replace(pretrain_updates=scale.pretrain_updates), s2


def _demos(task: str, config, demos_dir: Path):
    from jaxpre.demos import format as demo_format
    from jaxpre.envs.brax import make_env

    path = demos_dir / f"{task}.npz"
    d = demo_format.load(
        path, env=make_env(task, backend=config.backend), segment_length=config.demo_segment_length
    )
    return path, d


def run_task(task, scale: Scale, root: Path, seeds=None, demos_dir=Path("data/demos"),
             force=False, config_override=None, progress=True) -> Path:  # fmt: skip
    """One task: one vmapped sweep over every method x seed (explicit points); resumes
    from the sweep's checkpoint, skips a complete task (``methods.json``)."""
    from jaxpre.sweep import run_sweep

    out = root / task
    info_path = out / "methods.json"
    seeds = seeds or scale.seeds
    old = json.loads(info_path.read_text()) if info_path.exists() else {}
    config, hyper, s2 = build(task, scale)
    if config_override is not None:
        config = config_override(config)
    if old.get("complete") and not force:
        had = (old["seeds"], recorded_physics(old.get("config") or {}))
        if had != (seeds, config.physics):
            raise SystemExit(
                f"{out} holds a complete run of {had[0]} seeds per method on {had[1]!r} "
                f"physics, not {seeds} on {config.physics!r}: --force replaces it"
            )
        print(f"{task}: complete in {out}, skipped (--force reruns it)")
        return out
    out.mkdir(parents=True, exist_ok=True)
    demo_path, demos = _demos(task, config, demos_dir)
    a = arms()
    info = {
        "task": task,
        "scale": dataclasses.asdict(scale),
        "arms": [{**x, "point": i} for i, x in enumerate(a)],
        "seeds": seeds,
        "card": fig2._card(),
        "preset": s2.preset,
        "hyper_preset": "tuned",
        "config": dataclasses.asdict(config),
        "base_hyper": {k: float(v) for k, v in dataclasses.asdict(hyper).items()},
        "demo_return": float(demos.returns.mean()),
        "demos": {"path": str(demo_path)},
        "sim_steps_per_update": config.num_envs / config.updates_per_step,
        "learning_starts": config.learning_starts,
        "pretrain_updates": scale.pretrain_updates,
        "total_sim_steps": config.num_chunks * config.sim_steps_per_chunk,
        "eval_interval_sim_steps": s2.eval_every_steps
        or config.sim_steps_per_chunk * s2.eval_every,
        "eval_episodes": config.eval_envs,
        "command": sys.argv,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "complete": False,
    }
    fig2._write_json(info_path, info)
    print(f"{task}: {len(a)} methods x {seeds} seeds, {info['total_sim_steps']:,} steps each, "
          f"on {info['card']}; out {out}", flush=True)  # fmt: skip
    t0 = time.perf_counter()
    res = run_sweep(config, hyper, [x["values"] for x in a], seeds, demos=demos, out_dir=out,
                    eval_every=s2.eval_every, progress=progress, resume=not force,
                    checkpoint_every=s2.checkpoint_every)  # fmt: skip
    info.update(complete=True, wall_s=time.perf_counter() - t0,
                sim_steps_per_s=res.sim_steps_per_s,
                finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))  # fmt: skip
    fig2._write_json(info_path, info)
    return out


def time_task(task: str, scale: Scale, chunks: int = 2) -> dict:
    """Time the compiled chunk (and separate evaluation) of the full program (every method
    x seeds) here and project the whole run's wall time (vmapped, both branches of the
    pretraining cond run at every update, so every chunk costs about the same)."""
    from jaxpre.agents.ddpg import demo_arrays
    from jaxpre.sweep import expand_grid

    config, hyper, s2 = build(task, scale)
    _, demos = _demos(task, config, Path("data/demos"))
    _, points = expand_grid([x["values"] for x in arms()], hyper)
    arrays = demo_arrays(demos, config, "ddpgfd")
    return fig2.time_program(task, config, hyper, demos, arrays, points, scale.seeds,
                             s2.eval_every, chunks)  # fmt: skip


# ------------------------------------------------------------------------ statistics


def load(task_dir: Path) -> dict | None:
    """fig2's reader on a methods folder: ``{"info", "arms", "steps", "curves"}``."""
    if (task_dir / "methods.json").exists():
        info = json.loads((task_dir / "methods.json").read_text())
    else:
        return None
    steps, curves, _ = fig2.load_curves(task_dir)
    if steps.size == 0:
        return None
    by_name = {a["name"]: curves[a["point"]] for a in info["arms"] if a["point"] in curves}
    ok = np.all([np.isfinite(c).all(axis=0) for c in by_name.values()], axis=0)
    return {"info": info, "arms": info["arms"], "steps": steps[ok],
            "curves": {k: v[:, ok] for k, v in by_name.items()}}  # fmt: skip


def task_table(data: dict) -> list[str]:
    """Markdown rows: per method final return, AUC (95% CIs), the efficiency factor and
    final-return difference against plain DDPG, and the factor against the paper's method."""
    from jaxpre import stats

    head = ["| method | seeds | final return [95% CI] | AUC [95% CI] | factor vs DDPG "
            "| final - DDPG's | factor vs zhang-ma |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    rows = []
    x, c = data["steps"], data["curves"]
    for a in data["arms"]:
        name = a["name"]
        if name not in c:
            continue
        vs = stats.compare(x, c[BASELINE], c[name]) if BASELINE in c else None
        vz = stats.compare(x, c["zhang-ma"], c[name]) if "zhang-ma" in c else None
        one = vs or stats.compare(x, c[name], c[name])
        fac = lambda r: "-" if r is None else report.factor(r)  # noqa: E731
        diff = "-" if vs is None else report.ci(vs["diff_final"], vs["diff_final_lo"],
                                                vs["diff_final_hi"])  # fmt: skip
        rows.append(
            f"| {name} ({a['label']}) | {len(c[name])} | {report.row_ci(one, 'pre_final')} "
            f"| {report.row_ci(one, 'pre_auc')} | {fac(vs) if name != BASELINE else '1'} "
            f"| {diff if name != BASELINE else '0'} "
            f"| {fac(vz) if name != 'zhang-ma' else '1'} |"
        )
    return head + rows


def tables_markdown(root: Path, tasks) -> str:
    lines = []
    for task in tasks:
        data = load(root / task)
        if data is None:
            lines += [f"### {task}", "", "Not run yet.", ""]
            continue
        lines += [f"### {task}", "", fig2._settings_line(data["info"], data), "",
                  *task_table(data), ""]  # fmt: skip
    lines += [fig2.STATS_NOTE, ""]
    return "\n".join(lines)


def write_results_md(root: Path, tasks, path: Path = fig2.RESULTS_MD) -> None:
    begin, end = f"<!-- BEGIN methods {root} -->", f"<!-- END methods {root} -->"
    text = "\n".join([begin, f"## Demonstration methods (`{root}`)", "",
                      tables_markdown(root, tasks), end])  # fmt: skip
    report.replace_block(path, begin, end, text, fig2.RESULTS_HEAD)


def plot_root(root: Path, tasks, results_md: Path | None = fig2.RESULTS_MD) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxpre.plotting import save_png

    fig, axes = plt.subplots(1, len(tasks), figsize=(6 * len(tasks), 4.5), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        data = load(root / task)
        if data is None:
            ax.set_title(f"{task}: not run yet")
            continue
        draw = [(a["name"], a["label"], COLORS.get(a["name"], None)) for a in data["arms"]]
        fig2._draw(ax, data, draw, task)  # its pretraining line: info["pretrain_updates"]
        ax.set_ylabel("evaluation return")
    # one legend for the figure (the seeds per arm are in table.md)
    report.figure_legend(fig, axes[0], loc="lower center", ncol=5, fontsize=8)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    png = root / "methods.png"
    save_png(fig, png, dpi=110)
    plt.close(fig)
    table = root / "table.md"
    table.write_text(tables_markdown(root, tasks))
    if results_md is not None:
        write_results_md(root, tasks, results_md)
    return [png, table]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("run", "plot", "time"):
        p = sub.add_parser(name)
        p.add_argument("--scale", choices=list(SCALES), default="gpu")
        p.add_argument("--tasks", default=None, help="comma-separated; default the scale's")
        if name == "run":
            p.add_argument("--seeds", type=int, default=None)
            p.add_argument("--force", action="store_true")
        if name == "plot":
            p.add_argument("--root", default=None)
    a = ap.parse_args(argv)
    scale = SCALES[a.scale]
    tasks = tuple(a.tasks.split(",")) if a.tasks else scale.tasks
    if a.cmd == "run":
        for t in tasks:
            run_task(t, scale, Path(scale.root), seeds=a.seeds, force=a.force)
        plot_root(Path(scale.root), tasks)
    elif a.cmd == "plot":
        print(plot_root(Path(a.root or scale.root), tasks))
    else:
        for t in tasks:
            time_task(t, scale)


if __name__ == "__main__":
    main()
