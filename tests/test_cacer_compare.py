"""experiments/cacer_compare.py: the pretraining length against a simulation of the
Poisson replay draws, the arms' settings, and the summary from evaluation files written by
hand (its statistics against jaxpre.stats on the same numbers)."""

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


def _write_run(d, steps, returns, done=True):
    d.mkdir(parents=True)
    with open(d / "evals.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["chunk", "snapshot", "sim_steps", "train_steps", "eval_return", "kind"])
        for i, (x, y) in enumerate(zip(steps, returns, strict=True)):
            w.writerow([i + 1, i, x, 0, y, "folded"])
    if done:
        (d / "done.json").write_text("{}")
    # the log: cumulative updates per chunk; pretraining for the first 25 updates
    with open(d / "log.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["chunk", "sim_steps", "train_steps", "pretraining"])
        for i, x in enumerate(steps):
            w.writerow([i, x, 10 * (i + 1), float(10 * (i + 1) <= 25)])
    pre = d.name.startswith("pretrained")
    manifest = {"demos": "d.npz" if pre else None, "hyper": {"pretrain_updates": 25 * pre}}
    (d / "manifest.json").write_text(json.dumps(manifest))


def test_summary_from_finished_runs(cc, tmp_path):
    steps = [0, 10, 20, 30, 40]
    base = [[0, 1, 2, 3, 4], [0, 2, 2, 2, 2]]
    pre = [[0, 3, 5, 6, 7], [1, 2, 4, 6, 8], [0, 4, 4, 5, 6]]
    task = tmp_path / "halfcheetah"
    for i, y in enumerate(base):
        _write_run(task / f"baseline-s{i}", steps, y)
    for i, y in enumerate(pre):
        _write_run(task / f"pretrained-s{i}", steps, y)
    _write_run(task / "pretrained-s3", steps[:2], [9, 9], done=False)  # unfinished: left out
    cc.summary(["halfcheetah"], tmp_path)
    row = json.loads((task / "summary.json").read_text())
    want = stats.compare(np.array(steps), np.array(base, float), np.array(pre, float))
    assert row["n_base"] == 2 and row["n_pre"] == 3
    for k in ("base_final_mean", "pre_final_mean", "diff_final", "diff_auc", "factor"):
        assert row[k] == pytest.approx(want[k])
    # final return = the mean over the last 10% of steps: the last evaluation here
    assert row["pre_final_mean"] == pytest.approx(np.mean([7, 8, 6]))
    # the first chunk whose cumulative updates reach 25 ends at step 20, in every run
    assert row["pretrain_end"] == 20.0
    assert (task / "returns.png").stat().st_size > 0


def test_summary_waits_for_both_arms(cc, tmp_path, capsys):
    _write_run(tmp_path / "hopper" / "baseline-s0", [0, 10], [1, 2])
    cc.summary(["hopper"], tmp_path)
    assert "not every arm" in capsys.readouterr().out
    assert not (tmp_path / "hopper" / "summary.json").exists()


def test_bad_arguments_are_one_line_errors(cc):
    with pytest.raises(SystemExit):
        cc.main(["run", "--arms", "expert"])
    with pytest.raises(SystemExit):
        cc.main(["run", "--seeds", "0"])
