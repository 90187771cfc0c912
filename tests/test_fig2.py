"""experiments/fig2.py: a tiny task end to end (one vmapped sweep of both arms, skipped once
complete), and the figure and the RESULTS.md tables from curves written by hand."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from jaxpre import stats, sweep

from tiny import TOY_DDPG, load_experiment, synthetic_demos

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def fig2():
    return load_experiment("fig2")


def _write_task(d: Path, steps, curves: dict, complete=True, demo_return=100.0):
    """A task folder as the sweep and fig2.py write it: curves.csv and fig2.json."""
    d.mkdir(parents=True)
    rows = []
    for p, ret in curves.items():
        for s, r in enumerate(ret):
            for c, (st, v) in enumerate(zip(steps, r, strict=True)):
                rows.append(
                    {
                        "point": p,
                        "pretrain_updates": 0.0,
                        "seed": s,
                        "chunk": c,
                        "sim_steps": int(st),
                        "train_steps": 0,
                        "eval_return": v,
                    }
                )
    with open(d / "curves.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    info = {
        "arms": [{"name": "baseline", "point": 0}, {"name": "pretrained", "point": 1}],
        "complete": complete,
        "demo_return": demo_return,
        "sim_steps_per_update": 2.0,
        "learning_starts": 0,
        "seeds": len(curves[0]),
        "total_sim_steps": int(steps[-1]),
    }
    (d / "fig2.json").write_text(json.dumps(info))


STEPS = [10, 20, 30, 40, 50]
BASE = [[0.0, 2.0, 4.0, 6.0, 8.0], [0.0, 0.0, 2.0, 4.0, 6.0]]
PRE = [[8.0, 8.0, 8.0, 8.0, 8.0], [4.0, 6.0, 8.0, 8.0, 8.0]]


def test_tables_and_figure_from_curves(fig2, tmp_path):
    root = tmp_path / "fig2"
    _write_task(root / "halfcheetah", STEPS, {0: BASE, 1: PRE})
    # a cut task: an evaluation of the last chunk is missing (NaN) for one seed
    cut = [list(r) for r in PRE]
    cut[1][-1] = float("nan")
    _write_task(root / "hopper", STEPS, {0: BASE, 1: cut}, complete=False)
    steps, curves, seeds = fig2.load_curves(root / "halfcheetah")
    assert steps.tolist() == STEPS and seeds == {0: [0, 1], 1: [0, 1]}
    np.testing.assert_array_equal(curves[1], PRE)
    hop = fig2.load_task(root / "hopper")
    assert hop["steps"].tolist() == STEPS[:-1]  # only steps where every run was evaluated
    assert fig2.load_task(root / "walker2d") is None

    md = tmp_path / "RESULTS.md"
    md.write_text("# kept header\n\nhand-written text\n")
    fig2.write_results_md(root, md, ablations=True)
    text = md.read_text()
    assert text.startswith("# kept header\n\nhand-written text\n")
    # the hand-computed example of test_stats: factor 2.5 [5/3, 5], final 7 vs 8
    assert "| DDPG | 2 | 7 [6, 8] |" in text
    assert "efficiency factor: 2.50 [1.67, 5.00]" in text
    assert "final return, pretrained - baseline: 1 [0, 2]" in text
    assert "**Holds in part**" in text  # faster, but the final difference's CI includes 0
    assert "### walker2d\n\nNot yet run." in text
    assert "| walker2d | not yet run |" in text
    assert "Partial" in text  # hopper is marked as cut
    assert "Not yet run (`make fig2-ablations`)" in text
    # regenerating replaces the block, it does not append a second one
    fig2.write_results_md(root, md)
    assert md.read_text().count(f"<!-- BEGIN fig2 {root} -->") == 1
    # another root gets its own block beside the first
    other = tmp_path / "fig2-cpu"
    _write_task(other / "halfcheetah", STEPS, {0: BASE, 1: BASE})
    fig2.write_results_md(other, md)
    text = md.read_text()
    assert text.count("<!-- BEGIN fig2") == 2 and "2.50 [1.67, 5.00]" in text

    written = fig2.plot_root(root)
    assert written == [root / "fig2.png"] and (root / "fig2.png").stat().st_size > 10_000


def test_plot_tasks_and_plot_roots(fig2, tmp_path, monkeypatch):
    """`plot --tasks` keeps a one-task root's tables to its task; `plot-roots` draws a task
    of several roots (another expert's demonstrations) in one panel, and names a root
    without that task."""
    one, two = tmp_path / "a", tmp_path / "b"
    _write_task(one / "halfcheetah", STEPS, {0: BASE, 1: PRE}, demo_return=30.0)
    _write_task(two / "halfcheetah", STEPS, {0: BASE, 1: BASE}, demo_return=10.0)
    md = tmp_path / "RESULTS.md"
    monkeypatch.chdir(tmp_path)
    fig2.main(["plot", "--root", str(two), "--tasks", "halfcheetah", "--results", str(md)])
    text = md.read_text()
    assert "### halfcheetah" in text and "hopper" not in text and "walker2d" not in text
    with pytest.raises(SystemExit, match="--tasks must be some of"):
        fig2.main(["plot", "--root", str(two), "--tasks", "ant"])
    out = tmp_path / "experts.png"
    fig2.main(["plot-roots", "halfcheetah", str(one), str(two), "--out", str(out)])
    assert out.stat().st_size > 10_000
    with pytest.raises(SystemExit, match="hopper holds no evaluated curves"):
        fig2.main(["plot-roots", "hopper", str(one), "--out", str(out)])


def test_claim_sentences(fig2):
    row = dict(factor=3.0, factor_lo=1.5, factor_hi=5.0, factor_censored=False, n_base=2, n_pre=2)
    assert (
        fig2.claim_sentence({**row, "diff_final": 5, "diff_final_lo": 1, "diff_final_hi": 9})[:9]
        == "**Holds**"
    )
    slower = {**row, "factor": 0.5, "factor_lo": 0.3, "factor_hi": 0.8}
    s = fig2.claim_sentence({**slower, "diff_final": 0, "diff_final_lo": -1, "diff_final_hi": 1})
    assert s.startswith("**Does not hold**")
    unclear = {**row, "factor_lo": 0.8, "diff_final": 0, "diff_final_lo": -1, "diff_final_hi": 1}
    assert fig2.claim_sentence(unclear).startswith("**Not shown**")
    lower = {**row, "diff_final": -5, "diff_final_lo": -9, "diff_final_hi": -1}
    assert fig2.claim_sentence(lower).startswith("**Does not hold**")
    # one seed in an arm: its interval is a point, and one seed ranks nothing
    one = {**row, "n_pre": 1, "factor_lo": 3.0, "factor_hi": 3.0}
    one.update(diff_final=5, diff_final_lo=5, diff_final_hi=5)
    assert fig2.claim_sentence(one).startswith("**Not judged**: 2 and 1 seeds")


def test_ablation_table(fig2, tmp_path):
    d = tmp_path / "root" / "ablations"
    _write_task(d, STEPS, {0: BASE, 1: PRE, 2: BASE})
    info = json.loads((d / "fig2.json").read_text())
    info["arms"] = [
        {"name": "baseline", "label": "DDPG", "point": 0},
        {"name": "paper", "label": "paper", "point": 1},
        {"name": "mean_x", "label": "plain mean", "point": 2},
    ]
    (d / "fig2.json").write_text(json.dumps(info))
    text = fig2.ablation_markdown(tmp_path / "root")
    assert "| paper | 2 | 8 [8, 8] |" in text and "2.50 [1.67, 5.00]" in text
    # plain mean (= the baseline's curves here) minus the paper's arm: 7 - 8 = -1 [-2, 0]
    assert "final return -1 [-2, 0]" in text
    assert "stays the default" in text
    assert (fig2.plot_root(tmp_path / "root")[-1]).name == "ablations.png"


def test_each_ablation_program_gets_its_table_and_figure(fig2, tmp_path):
    """Subsets of the grid run as separate programs (ROOT/ablations, ROOT/ablations-NAME):
    each gets its own section and figure; a folder without fig2.json is not one."""
    root = tmp_path / "root"
    programs = (("ablations", PRE, None), ("ablations-terms", BASE, "hopper"))
    for name, pre, task in programs:
        _write_task(root / name, STEPS, {0: BASE, 1: pre})
        info = json.loads((root / name / "fig2.json").read_text())
        other = "paper" if name == "ablations" else "hinge_only"
        info["arms"] = [
            {"name": "baseline", "label": "DDPG", "point": 0},
            {"name": other, "label": other, "point": 1},
        ]
        if task:  # folders of other tasks name theirs; older ones are halfcheetah's
            info["task"] = task
        (root / name / "fig2.json").write_text(json.dumps(info))
    (root / "ablations-empty").mkdir()
    assert fig2.ablation_dirs(root) == [root / "ablations", root / "ablations-terms"]
    md = tmp_path / "RESULTS.md"
    fig2.write_results_md(root, md)
    text = md.read_text()
    assert f"### Ablations ({root}/ablations)\n\nhalfcheetah. " in text
    assert f"### Ablations ({root}/ablations-terms)\n\nhopper. " in text
    assert "| paper | 2 | 8 [8, 8] |" in text and "| hinge_only | 2 | 7 [6, 8] |" in text
    pngs = [p.relative_to(root).as_posix() for p in fig2.plot_root(root)]
    assert "ablations/ablations.png" in pngs and "ablations-terms/ablations.png" in pngs
    # a root with only a named subset (a CPU root): no "not yet run" line for the grid
    shutil.rmtree(root / "ablations")
    fig2.write_results_md(root, md)
    text = md.read_text()
    assert f"### Ablations ({root}/ablations-terms)" in text
    assert "fig2-ablations" not in text and f"({root}/ablations)" not in text
    for bad in (["--ablation-dir", "x"], ["--ablations", "--ablation-dir", "ablations-a/b"]):
        with pytest.raises(SystemExit, match="ablation-dir is a folder name"):
            fig2.main(["run", "--scale", "cpu", *bad])
    # another task's grid: one task at a time, in a folder of its own
    for bad, msg in (
        (["--tasks", "hopper,walker2d"], "one task's grid at a time"),
        (["--tasks", "hopper"], "is halfcheetah's grid: name hopper's"),
        (["--tasks", "ant", "--ablation-dir", "ablations-ant"], r"unknown task\(s\) \['ant'\]"),
    ):
        with pytest.raises(SystemExit, match=msg):
            fig2.main(["run", "--scale", "cpu", "--ablations", *bad])


def test_the_ablation_grid_runs_on_halfcheetah_unless_a_task_is_named(fig2, monkeypatch, tmp_path):
    """`make fig2-ablations` names no task: the grid runs on halfcheetah, one program."""
    calls = []
    monkeypatch.setattr(fig2, "run_task", lambda task, *a, **k: calls.append((task, k)))
    fig2.main(["run", "--scale", "cpu", "--ablations", "--no-plot"])
    assert [(t, k["out_name"]) for t, k in calls] == [("halfcheetah", "ablations")]
    calls.clear()
    fig2.main(["run", "--scale", "cpu", "--ablations", "--tasks", "hopper", "--no-plot",
               "--ablation-dir", "ablations-hopper"])  # fmt: skip
    assert [(t, k["out_name"]) for t, k in calls] == [("hopper", "ablations-hopper")]
    calls.clear()
    fig2.main(["run", "--scale", "cpu", "--no-plot"])  # Figure 2 itself: all three tasks
    assert [t for t, _ in calls] == list(fig2.TASKS)
    assert {str(k["demos_dir"]) for _, k in calls} == {"data/demos"}
    calls.clear()
    fig2.main(["run", "--scale", "cpu", "--no-plot", "--tasks", "halfcheetah",
               "--demos-dir", "data/demos/cpu"])  # fmt: skip
    assert [(t, str(k["demos_dir"])) for t, k in calls] == [("halfcheetah", "data/demos/cpu")]
    (tmp_path / "halfcheetah.npz").write_bytes(b"")  # a folder without hopper's file
    with pytest.raises(SystemExit, match="--demos-dir .* has no hopper.npz, walker2d.npz$"):
        fig2.main(["run", "--scale", "cpu", "--no-plot", "--demos-dir", str(tmp_path)])


def test_pretraining_ends_where_each_arm_stops(fig2):
    """The figure's vertical lines: one black line for the paper's length, however many arms
    use it; an arm of another length gets its own, in its colour; none for the baseline or
    past the last evaluation."""
    arms = [fig2.ARMS[0], *[a for a in fig2.ABLATIONS if a["name"] != "baseline"]]
    info = {"sim_steps_per_update": 2.0, "learning_starts": 64, "arms": arms,
            "base_hyper": {"pretrain_updates": 30000.0}}  # fmt: skip
    data = {"info": info, "steps": np.arange(1, 9) * 10_000, "curves": {}}
    draw = [(a["name"], a["label"], f"C{i}") for i, a in enumerate(arms)]
    data["curves"] = {a["name"]: None for a in arms}
    lines = fig2.pretrain_lines(data, draw)
    colour = {a["name"]: f"C{i}" for i, a in enumerate(arms)}
    assert lines == [
        (60_064.0, "black", "pretraining ends"),
        (20_064.0, colour["pretrain_10k"], "10k pretraining updates: pretraining ends"),
    ]  # 100k updates end at 200,064, past the last evaluation
    del data["curves"]["pretrain_10k"]  # an arm without curves draws nothing
    assert fig2.pretrain_lines(data, draw) == lines[:1]
    assert fig2.pretrain_lines(data, draw[:1]) == []  # the baseline alone
    # a program of another length (methods.py's 2,000 updates): its own line is the black one
    data["info"] = {**info, "pretrain_updates": 2000.0, "arms": [{"name": "a"}, {"name": "b"}]}
    data["curves"] = {"a": None, "b": None}
    two = [("a", "A", "C0"), ("b", "B", "C1")]
    assert fig2.pretrain_lines(data, two) == [(4_064.0, "black", "pretraining ends")]


def test_a_subset_of_the_ablations_keeps_the_baseline_and_the_grid_order(fig2):
    names = lambda arms: [a["name"] for a in arms]  # noqa: E731
    assert names(fig2.select_ablations(None)) == names(fig2.ABLATIONS)
    assert names(fig2.select_ablations("mean_x, paper")) == ["baseline", "paper", "mean_x"]
    assert names(fig2.select_ablations("baseline")) == ["baseline"]
    with pytest.raises(SystemExit, match=r"unknown ablation arm\(s\) \['mean'\]"):
        fig2.select_ablations("paper,mean")
    with pytest.raises(SystemExit, match="use it with --ablations"):
        fig2.main(["run", "--scale", "cpu", "--arms", "paper"])
    with pytest.raises(SystemExit, match="demo-batch-size must be >= 1, got 0"):
        fig2.main(["run", "--scale", "cpu", "--demo-batch-size", "0"])


def test_tiny_task_runs_as_one_sweep_reads_its_snapshots_and_is_skipped_once_complete(
    fig2, tmp_path
):
    """A task end to end at the GPU scale: one vmapped sweep of both arms; its curves are
    the folded snapshots (evals.csv, at the evaluated actor's step), not the chunk ends,
    and the final separate evaluation is not part of them; a complete task is skipped, and
    one of other arms or seeds is an error. (The CPU scale's curves, from curves.csv, are
    read in the tests above.)"""
    demos_dir = tmp_path / "demos"
    demos_dir.mkdir()
    synthetic_demos().save(demos_dir / "halfcheetah.npz")
    tiny = lambda c: TOY_DDPG  # noqa: E731 - the physics-free env, every 50 steps
    scale = dataclasses.replace(fig2.SCALES["gpu"], eval_every=1)  # separate: in curves.csv
    arms = [dict(a) for a in fig2.ARMS]
    arms[1] = {**arms[1], "values": {"pretrain_updates": 70.0}}
    kw = dict(demos_dir=demos_dir, config_override=tiny, progress=False)
    out = fig2.run_task("halfcheetah", scale, tmp_path / "root", arms, 2, **kw)
    info = json.loads((out / "fig2.json").read_text())
    assert (
        info["complete"]
        and info["seeds"] == 2
        and info["demo_return"] == pytest.approx(float(synthetic_demos().returns.mean()))
    )
    assert info["total_sim_steps"] == 300 and info["sim_steps_per_update"] == 2.0
    # the scale as run: the config's physics and the checkpoints the call asked for
    assert info["scale"]["physics"] == TOY_DDPG.physics and scale.physics is None
    assert info["scale"]["checkpoint_every"] == scale.checkpoint_every
    with open(out / "evals.csv", newline="") as f:
        assert {r["kind"] for r in csv.DictReader(f)} == {"folded"}
    steps, curves, seeds = fig2.load_curves(out)
    assert steps.tolist() == TOY_DDPG.eval_snapshot_steps() == [0, 52, 100, 152, 200, 252, 300]
    assert seeds == {0: [0, 1], 1: [0, 1]} and np.isfinite(curves[0]).all()
    assert fig2.load_task(out)["steps"].tolist() == steps.tolist()
    assert not np.array_equal(curves[0], curves[1])  # the arms differ
    with open(out / "curves.csv", newline="") as f:
        first = next(csv.DictReader(f))
    assert float(first["pretrain_updates"]) == 0.0  # point 0 is the baseline
    assert stats.compare(steps, curves[0], curves[1])["n_pre"] == 2
    before = (out / "curves.csv").stat().st_mtime_ns
    fig2.run_task("halfcheetah", scale, tmp_path / "root", arms, 2, **kw)  # skipped
    assert (out / "curves.csv").stat().st_mtime_ns == before
    # other settings are not mistaken for this complete run: an error, nothing rerun
    for other_arms, other_seeds in ((arms, 3), (arms[:1], 2)):
        with pytest.raises(SystemExit, match="complete run of other settings"):
            fig2.run_task("halfcheetah", scale, tmp_path / "root", other_arms, other_seeds, **kw)
    smaller = dict(kw, config_override=lambda c: dataclasses.replace(TOY_DDPG, demo_batch_size=2))
    with pytest.raises(SystemExit, match=r"complete run of other settings .* demo batch"):
        fig2.run_task("halfcheetah", scale, tmp_path / "root", arms, 2, **smaller)
    other = "brax" if TOY_DDPG.physics != "brax" else "fast"  # not the run's physics
    moved = dict(kw, config_override=lambda c: dataclasses.replace(TOY_DDPG, physics=other))
    with pytest.raises(
        SystemExit, match=rf"complete run of other settings .* '{TOY_DDPG.physics}', '"
    ):
        fig2.run_task("halfcheetah", scale, tmp_path / "root", arms, 2, **moved)
    other_demos = tmp_path / "other-demos"
    other_demos.mkdir()
    shutil.copy(demos_dir / "halfcheetah.npz", other_demos / "halfcheetah.npz")
    assert info["demos"]["path"] == str(demos_dir / "halfcheetah.npz")
    with pytest.raises(SystemExit, match=r"complete run of other settings .*demos/halfcheetah"):
        fig2.run_task("halfcheetah", scale, tmp_path / "root", arms, 2,
                      **dict(kw, demos_dir=other_demos))  # fmt: skip
    assert (out / "curves.csv").stat().st_mtime_ns == before
    # a cut run (its checkpoint there) asked to go on with other arms: refused before
    # fig2.json's arm -> point map is rewritten, which would relabel the rows it has
    cut = {**info, "complete": False}
    (out / "fig2.json").write_text(json.dumps(cut))
    (out / sweep.CHECKPOINT).write_bytes(b"a cut run's checkpoint")
    with pytest.raises(SystemExit, match="cut run of other arms"):
        fig2.run_task("halfcheetah", scale, tmp_path / "root", arms[::-1], 2, **kw)
    with pytest.raises(SystemExit, match="cut run that learned from .*demos/halfcheetah.npz"):
        fig2.run_task("halfcheetah", scale, tmp_path / "root", arms, 2,
                      **dict(kw, demos_dir=other_demos))  # fmt: skip
    assert json.loads((out / "fig2.json").read_text()) == cut


def test_time_program_times_one_sweep_program_and_projects_its_wall_time(fig2, capsys):
    """``fig2.py time`` and ``methods.py time`` share this: the program of points x seeds,
    its compile apart, and a projection that adds the compile, every chunk and every
    separate evaluation."""
    from jaxpre.agents.ddpg import demo_arrays
    from jaxpre.agents.ddpg_config import PRESETS

    demos = synthetic_demos()
    points = [{"pretrain_updates": 0.0}, {"pretrain_updates": 70.0}]
    for eval_every in (0, 2):
        out = fig2.time_program(
            "toy", TOY_DDPG, PRESETS["tuned"], demos, demo_arrays(demos, TOY_DDPG), points, 2,
            eval_every, 1,
        )  # fmt: skip
        assert out["runs"] == 4 and out["chunks"] == TOY_DDPG.num_chunks
        assert out["chunk_s"] > 0 and out["compile_s"] > 0
        assert out["evaluations"] == (0 if eval_every == 0 else -(-TOY_DDPG.num_chunks // 2))
        assert (out["eval_s"] > 0) == (eval_every > 0)
        projected = out["compile_s"] + out["chunks"] * out["chunk_s"]
        projected += out["evaluations"] * out["eval_s"]
        assert out["projected_s"] == pytest.approx(projected)
        assert json.loads(capsys.readouterr().out) == out


def test_pretrain_actions_metrics_table_and_arguments():
    pa = load_experiment("pretrain_actions")
    acts = np.array([[1.0, -0.5], [0.995, 0.0]])
    m = pa.action_metrics([10.0, 20.0], acts, [[1.0, 0.0]], [[0.0, 2.0]])
    # |a| = 1, .5, .995, 0; two of four above 0.99; distance 1 + 4
    assert m == {
        "return": 15.0,
        "mean_abs_action": 2.495 / 4,
        "saturated": 0.5,
        "sq_dist_to_expert": 5.0,
    }
    runs = [{**m, "return": r} for r in (1.0, 2.0, 3.0)]
    assert "| ddpg | 2 [1, 3] | 0.62 [0.62, 0.62] | 0.50 [0.50, 0.50] | 5.00 [5.00, 5.00] |" in (
        pa.table({"runs": {"ddpg": runs}})
    )
    for argv, msg in (
        (["--arms", "ddpg,dagger"], "unknown"),
        (["--sim-steps", "60000"], "inside pretraining"),
        (["--seeds", "1"], "seeds must be >= 2"),
        (["--task", "ant"], "no data/demos/ant.npz"),
    ):
        with pytest.raises(SystemExit, match=msg):
            pa.main(argv)


def test_the_300k_cpu_scale_is_the_cpu_scale_longer_on_fast_physics(fig2):
    cpu, long = fig2.SCALES["cpu"], fig2.SCALES["cpu-300k"]
    c_cpu, h_cpu = fig2.build("hopper", cpu)
    c_long, h_long = fig2.build("hopper", long)
    assert c_long.total_sim_steps == 300_000 and c_long.physics == "fast"
    assert c_cpu.physics == "brax"  # named: results/fig2-cpu ran before 'fast' was the default
    assert fig2.build("hopper", fig2.SCALES["gpu"])[0].physics == "fast"  # the default's
    # the rest is the CPU scale's: the same program but for the run length and the physics
    same = dataclasses.replace(c_long, total_sim_steps=c_cpu.total_sim_steps, physics="brax")
    assert same == c_cpu and h_long == h_cpu
    assert fig2.build("hopper", long, physics="brax")[0].physics == "brax"  # --physics wins


def test_a_cut_task_resumes_and_reports_the_wall_time_of_all_its_processes(
    fig2, tmp_path, monkeypatch
):
    """A run cut after a checkpoint (as a session's end cuts a 3-hour CPU run) and run
    again resumes there, twice: fig2.json counts the processes, keeps the first start, and
    its wall time is that of all processes, kept after every chunk, not the last one's; a
    record from before these fields says its time is a lower bound. (That the curves are
    those of an uncut run is the sweep's test.)"""
    demos_dir = tmp_path / "demos"
    demos_dir.mkdir()
    synthetic_demos().save(demos_dir / "halfcheetah.npz")
    scale = dataclasses.replace(fig2.SCALES["cpu"], eval_every=1, checkpoint_every=1)
    six = dataclasses.replace(TOY_DDPG, total_sim_steps=600)  # 6 chunks
    assert six.num_chunks == 6
    kw = dict(demos_dir=demos_dir, config_override=lambda c: six, progress=False)
    arms = [fig2.ARMS[0], {**fig2.ARMS[1], "values": {"pretrain_updates": 70.0}}]
    real_save = sweep.save_checkpoint
    out = tmp_path / "cut" / "halfcheetah"
    read = lambda: json.loads((out / "fig2.json").read_text())  # noqa: E731

    def cut_after(saves: int, root=tmp_path / "cut") -> None:
        done = []

        def save_then_cut(*a, **k):
            real_save(*a, **k)
            done.append(1)
            if len(done) == saves:
                raise KeyboardInterrupt

        monkeypatch.setattr(sweep, "save_checkpoint", save_then_cut)
        with pytest.raises(KeyboardInterrupt):
            fig2.run_task("halfcheetah", scale, root, arms, 2, **kw)
        monkeypatch.setattr(sweep, "save_checkpoint", real_save)

    cut_after(2)  # chunks 0-1 checkpointed
    first = read()
    assert not first["complete"] and first["segments"] == 1 and first["wall_s_so_far"] > 0
    assert "wall time so far" in fig2._settings_line(first, fig2.load_task(out))
    # the first process as if it had run for an hour: the totals must carry it, also while
    # the second runs (it is cut too, after two more checkpoints)
    (out / "fig2.json").write_text(json.dumps({**first, "wall_s_so_far": 3600.0}))
    t0 = time.perf_counter()
    cut_after(2)
    second = read()
    assert not second["complete"] and second["segments"] == 2
    assert 3600.0 < second["wall_s_so_far"] <= 3600.0 + time.perf_counter() - t0
    assert second["started"] == first["started"] and len(second["resumed"]) == 1
    assert not second["wall_s_partial"]
    line = fig2._settings_line(second, fig2.load_task(out))
    assert "wall time so far 6" in line and "in 2 processes" in line  # 60-61 min
    fig2.run_task("halfcheetah", scale, tmp_path / "cut", arms, 2, **kw)
    info = read()
    assert info["complete"] and info["segments"] == 3 and len(info["resumed"]) == 2
    assert info["wall_s"] == info["wall_s_so_far"] > second["wall_s_so_far"]
    assert not info["wall_s_partial"]
    assert info["sim_steps_per_s"] == pytest.approx(2 * 2 * 600 / info["wall_s"])
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["resumed_from"]["chunk"] == 4
    steps, curves, _ = fig2.load_curves(out)  # every snapshot's evaluation, once
    assert steps.tolist() == six.eval_snapshot_steps() and np.isfinite(curves[1]).all()
    # a cut run whose record is from before these fields: its earlier time is unknown, and
    # the tables say the total is a lower bound
    out = tmp_path / "old" / "halfcheetah"
    cut_after(2, root=tmp_path / "old")
    older = {k: v for k, v in read().items() if k not in ("segments", "wall_s_so_far")}
    (out / "fig2.json").write_text(json.dumps(older))
    cut_after(1, root=tmp_path / "old")
    resumed = read()
    assert resumed["wall_s_partial"] and resumed["segments"] == 2
    line = fig2._settings_line({**resumed, "wall_s_so_far": 60.0}, fig2.load_task(out))
    assert "wall time so far at least 1 min in 2 processes" in line
