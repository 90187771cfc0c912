"""experiments/cacer_compare.py: the pretraining length against a simulation of the
Poisson replay draws, the arms' settings, the summary from a sweep folder written by hand
(its statistics against jaxpre.stats on the same numbers), and one end-to-end sweep on the
toy env."""

import csv
import dataclasses
import json

import numpy as np
import pytest

from jaxpre import stats

from tiny import load_experiment


@pytest.fixture(scope="module")
def cc():
    return load_experiment("cacer_compare")


@pytest.mark.parametrize("scale", ["cpu", "gpu"])
def test_expected_updates_match_simulated_draws(cc, scale):
    s = cc.SCALES[scale]
    cfg, rr = s.config, s.hyper.replay_ratio
    iterations = cfg.num_chunks * cfg.iterations_per_chunk
    draws = np.random.default_rng(0).poisson(rr, size=(2000, iterations))
    simulated = (1 + np.minimum(draws, cfg.max_replay)).sum(axis=1).mean()
    assert cc.expected_updates(cfg, rr) == pytest.approx(simulated, rel=2e-3)
    # the cap matters: without it the mean would be iterations * (1 + rr)
    capped = dataclasses.replace(cfg, max_replay=2)
    assert cc.expected_updates(capped, rr) < iterations * 3


def test_each_scale_keeps_the_physics_its_committed_results_ran_on(cc):
    """The CPU scale's results (results/acer-continuous) ran on 'brax', before 'fast' became
    the default: rerunning it reproduces them only if it names 'brax'."""
    assert cc.SCALES["cpu"].config.physics == "brax"
    assert cc.SCALES["gpu"].config.physics == "fast"


def test_arms_differ_in_the_pretraining_length_alone(cc):
    s = cc.SCALES["cpu"]
    base = cc.arm_hyper(s, s.config, "baseline")
    pre = cc.arm_hyper(s, s.config, "pretrained")
    assert base.pretrain_updates == 0.0
    want = round(0.36 * cc.expected_updates(s.config, s.hyper.replay_ratio))
    assert pre.pretrain_updates == want > 0
    assert pre.replace(pretrain_updates=0.0) == base
    # the pretraining ends well inside the run, never past it
    assert pre.pretrain_updates < cc.expected_updates(s.config, s.hyper.replay_ratio) / 2


def _write_sweep(d, steps, base, pre, pretrain_until=25):
    """A sweep folder by hand: point 0 the baseline, point 1 the pretrained arm; the folded
    evaluations at ``steps``; per chunk (one per step after the first) a training return
    of 10x the evaluation and cumulative updates 10 per chunk, pretraining for the first
    ``pretrain_until`` updates."""
    d.mkdir(parents=True)
    arms = [
        {"name": "baseline", "point": 0, "pretrain_updates": 0.0},
        {"name": "pretrained", "point": 1, "pretrain_updates": float(pretrain_until)},
    ]
    (d / "cacer.json").write_text(json.dumps({"arms": arms}))
    with open(d / "evals.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point", "pretrain_updates", "seed", "kind", "sim_steps", "eval_return"])
        for p, runs in enumerate((base, pre)):
            for s, ys in enumerate(runs):
                for x, y in zip(steps, ys, strict=True):
                    w.writerow([p, 0, s, "folded", x, y])
                w.writerow([p, 0, s, "final", steps[-1], 1e6])  # never read
    with open(d / "curves.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["point", "pretrain_updates", "seed", "chunk", "sim_steps", "train_steps",
                    "train_return", "pretraining"])  # fmt: skip
        for p, runs in enumerate((base, pre)):
            for s, ys in enumerate(runs):
                for c, (x, y) in enumerate(zip(steps[1:], ys[1:], strict=True)):
                    n = 10 * (c + 1)
                    flag = float(p == 1 and n <= pretrain_until)
                    w.writerow([p, 0, s, c, x, n, 10 * y, flag])


def test_summary_of_a_sweep_folder(cc, tmp_path):
    steps = [0, 10, 20, 30, 40]
    base = [[0, 1, 2, 3, 4], [0, 2, 2, 2, 2]]
    pre = [[0, 3, 5, 6, 7], [1, 2, 4, 6, 8], [0, 4, 4, 5, 6]]
    task = tmp_path / "halfcheetah"
    _write_sweep(task, steps, base, pre)
    cc.summary(["halfcheetah"], tmp_path)
    row = json.loads((task / "summary.json").read_text())
    want = stats.compare(np.array(steps), np.array(base, float), np.array(pre, float))
    assert row["n_base"] == 2 and row["n_pre"] == 3
    for k in ("base_final_mean", "pre_final_mean", "diff_final", "diff_auc", "factor"):
        assert row[k] == pytest.approx(want[k])
    # final return = the mean over the last 10% of steps: the last evaluation here
    assert row["pre_final_mean"] == pytest.approx(np.mean([7, 8, 6]))
    # the training episodes' statistics, from curves.csv (the chunks' ends: no step 0)
    tr = row["train_return"]
    want_tr = stats.compare(
        np.array(steps[1:]), 10 * np.array(base, float)[:, 1:], 10 * np.array(pre, float)[:, 1:]
    )
    assert tr["diff_final"] == pytest.approx(want_tr["diff_final"])
    assert tr["pre_final_mean"] == pytest.approx(10 * np.mean([7, 8, 6]))
    # the first chunk whose pretraining flag is below 1 (updates 21-30) ends at step 30
    assert row["pretrain_end"] == 30.0
    assert (task / "returns.png").stat().st_size > 0


def test_summary_waits_for_both_arms(cc, tmp_path, capsys):
    d = tmp_path / "hopper"
    _write_sweep(d, [0, 10], [[1, 2]], [[1, 2]])
    rows = [r for r in csv.DictReader(open(d / "evals.csv")) if r["point"] == "0"]
    with open(d / "evals.csv", "w", newline="") as f:  # the pretrained arm not evaluated yet
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cc.summary(["hopper"], tmp_path)
    assert "no evaluation of both arms" in capsys.readouterr().out
    assert not (d / "summary.json").exists()


def test_run_is_one_sweep_per_task_and_a_rerun_skips_it(cc, tmp_path, capsys):
    """End to end on the physics-free toy env: the two arms x 2 seeds in one vmapped sweep,
    its files, the summary, and a second call that finds the sweep finished."""
    from tests.test_cacer import HYPER, TINY
    from tests.tiny import synthetic_demos

    synthetic_demos().save(tmp_path / "toy.npz")
    cfg = dataclasses.replace(TINY, total_sim_steps=160)
    scale = cc.Scale(cfg, HYPER, 2, ("toy",), str(tmp_path / "out"))
    out = tmp_path / "out"
    kw = dict(progress=False, demo_file=str(tmp_path / "{env}.npz"))
    cc.run(scale, cfg, ["toy"], 2, cc.ARMS, out, **kw)
    d = out / "toy"
    manifest = json.loads((d / "manifest.json").read_text())
    assert manifest["algo"] == "acer-continuous-sweep" and manifest["complete"]
    assert manifest["runs"] == 4 and manifest["batch"] == 4  # one program
    info = json.loads((d / "cacer.json").read_text())
    n_pre = cc.pretrain_updates_for(cfg, HYPER.replay_ratio)
    assert [a["pretrain_updates"] for a in info["arms"]] == [0.0, n_pre] and n_pre > 0
    cc.summary(["toy"], out)
    row = json.loads((d / "summary.json").read_text())
    assert row["n_base"] == row["n_pre"] == 2
    assert 0 < row["pretrain_end"] < cfg.total_sim_steps
    mtime = (d / "evals.csv").stat().st_mtime_ns
    capsys.readouterr()
    cc.run(scale, cfg, ["toy"], 2, cc.ARMS, out, **kw)
    assert "done already" in capsys.readouterr().out
    assert (d / "evals.csv").stat().st_mtime_ns == mtime
    # one arm alone into the same folder would overwrite the two-arm sweep: refused
    with pytest.raises(SystemExit, match="holds a sweep of other arms"):
        cc.run(scale, cfg, ["toy"], 2, ["baseline"], out, **kw)
    assert (d / "evals.csv").stat().st_mtime_ns == mtime


def test_bad_arguments_are_one_line_errors(cc):
    with pytest.raises(SystemExit):
        cc.main(["run", "--arms", "expert"])
    with pytest.raises(SystemExit):
        cc.main(["run", "--seeds", "0"])
