"""experiments/fig3.py: the figure and tables from logs written by hand (the hand-computed
example of test_stats), and a tiny Breakout comparison run, cut, resumed and skipped."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from tiny import TINY_ACER, load_experiment

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def fig3():
    return load_experiment("fig3")


CHUNK = 1000  # frames per chunk in the hand-written logs
STEPS = [1000, 2000, 3000, 4000, 5000]
BASE = [[0.0, 2.0, 4.0, 6.0, 8.0], [0.0, 0.0, 2.0, 4.0, 6.0]]
PRE = [[8.0, 8.0, 8.0, 8.0, 8.0], [4.0, 6.0, 8.0, 8.0, 8.0]]
PRETRAINING = [1.0, 0.25, 0.0, 0.0, 0.0]  # ends a quarter into the second chunk: frame 1250


def _write_run(d: Path, returns, pretraining, done=True):
    d.mkdir(parents=True)
    with open(d / "log.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["chunk", "frames", "episode_return", "pretraining"])
        w.writeheader()
        for c, (st, r, p) in enumerate(zip(STEPS, returns, pretraining, strict=False)):
            w.writerow({"chunk": c, "frames": st, "pretraining": p,
                        "episode_return": "" if np.isnan(r) else r})  # fmt: skip
    if done:
        (d / "done.json").write_text("{}")


def _write_game(fig3, d: Path, base, pre, done=True):
    for s, r in enumerate(base):
        _write_run(d / f"baseline-s{s}", r, [0.0] * 5, done)
    for s, r in enumerate(pre):
        _write_run(d / f"pretrained-s{s}", r, PRETRAINING, done)
    info = {"seeds": len(base), "demo_return": 25.5, "frames_per_iteration": CHUNK // 10,
            "scale": {**dataclasses.asdict(fig3.SCALES["cpu"]), "iterations_per_chunk": 10},
            "hyper": {"entropy_cost": 0.001, "lambda_q": 1.0, "lambda_pi": 1.0}}  # fmt: skip
    (d / "fig3.json").write_text(json.dumps(info))


def test_tables_and_figure_from_logs(fig3, tmp_path):
    root = tmp_path / "fig3"
    _write_game(fig3, root / "breakout", BASE, PRE)
    # a third pretrained seed, cut after 3 chunks: dropped, as both arms have 2 finished
    _write_run(root / "breakout" / "pretrained-s2", [0.0, 0.0, 0.0], PRETRAINING, done=False)
    # gopher: only partial runs; a chunk without an ended episode (carries the run's last
    # return) and one run's first chunk before its first episode (that step is dropped)
    gap = [list(r) for r in PRE]
    gap[0][1:3] = [7.0, float("nan")]
    gap[1][0] = float("nan")
    _write_game(fig3, root / "gopher", BASE, gap, done=False)

    data = fig3.load_game(root / "breakout")
    assert data["steps"].tolist() == STEPS and data["complete"]
    np.testing.assert_array_equal(data["curves"]["pretrained"], PRE)
    assert data["n_done"] == {"baseline": 2, "pretrained": 2}
    assert data["pretrain_end"] == pytest.approx(1250.0)
    gop = fig3.load_game(root / "gopher")
    assert gop["steps"].tolist() == [2000, 3000, 4000, 5000] and not gop["complete"]
    np.testing.assert_array_equal(gop["curves"]["pretrained"], [[7, 7, 8, 8], [6, 8, 8, 8]])
    assert fig3.load_game(root / "carnival") is None

    md = tmp_path / "RESULTS.md"
    md.write_text("# kept header\n\nhand-written text\n")
    fig3.write_results_md(root, md)
    text = md.read_text()
    assert text.startswith("# kept header\n\nhand-written text\n")
    # test_stats' hand-computed example: factor 2.5 [5/3, 5], final 7 vs 8
    assert "| ACER | 2 | 7.0 [6.0, 8.0] |" in text
    assert "efficiency factor: 2.50 [1.67, 5.00]" in text
    assert "final return, pretrained - baseline: 1.0 [0.0, 2.0]" in text
    assert "**Holds in part**: with pretraining ACER reaches" in text
    assert "### carnival\n\nNot yet run." in text and "| carnival | not yet run |" in text
    assert "ended near frame 1,250" in text and "Partial" in text  # gopher is cut
    fig3.write_results_md(root, md)  # regenerated in place, not appended
    assert md.read_text().count(f"<!-- BEGIN fig3 {root} -->") == 1

    out = fig3.plot_root(root)
    assert out == root / "fig3.png" and out.stat().st_size > 10_000

    # a game folder without its fig3.json says so, instead of a line of unknown settings
    (root / "gopher" / "fig3.json").unlink()
    fig3.write_results_md(root, md)
    text = md.read_text()
    assert "Settings not recorded (no `fig3.json` in the game's folder); 2 and 2 seeds" in text
    assert "? preset" not in text and "paper preset" not in text.split("### gopher")[1]


def test_plot_arms_sets_each_folders_pretrained_arm_against_one_baseline(fig3, tmp_path):
    import shutil

    main, abl = tmp_path / "main", tmp_path / "main-lambda_q0"
    _write_game(fig3, main / "breakout", BASE, PRE)
    # the ablation: its own pretrained arm (here the baseline's returns: no effect), the
    # main folder's baselines copied beside it, and its weight in fig3.json
    _write_game(fig3, abl / "breakout", [], BASE)
    for d in sorted((main / "breakout").glob("baseline-s*")):
        shutil.copytree(d, abl / "breakout" / d.name)
    info = json.loads((abl / "breakout" / "fig3.json").read_text())
    info["scale"]["lambda_q"] = 0.0
    (abl / "breakout" / "fig3.json").write_text(json.dumps(info))

    text = fig3.arms_markdown("breakout", [main, abl])
    assert "one baseline (2 seeds, final return 7.0 [6.0, 8.0])" in text
    # test_stats' hand-computed example, then an arm equal to the baseline
    assert "| ACER + pretraining | 2 | 8.0 [8.0, 8.0] | 1.0 [0.0, 2.0] |" in text
    assert "| 8.0 [8.0, 8.0] | 1.0 [0.0, 2.0] | 4.4 [" in text and "| 2.50 [1.67, 5.00] |" in text
    # the arm equal to the baseline: no difference and a factor of 1 (point estimates; the
    # bootstrap resamples the arms apart, so the intervals are not points)
    row = re.escape("| ACER + pretraining (lambda_Q 0) | 2 | 7.0 [6.0, 8.0] | 0.0 [")
    assert re.search(row + r"[^|]*\| 0\.0 \[[^|]*\| 1\.00 \[", text), text
    out = fig3.plot_arms("breakout", [main, abl])
    assert out == main / "breakout-arms.png" and out.stat().st_size > 10_000

    # a folder whose baselines are not the first one's is refused, and one with none
    log = abl / "breakout" / "baseline-s1" / "log.csv"
    log.write_text(log.read_text().replace("6.0", "5.0"))
    with pytest.raises(SystemExit, match="holds other baseline runs than"):
        fig3.arms_markdown("breakout", [main, abl])
    with pytest.raises(SystemExit, match="has no finished runs of both arms"):
        fig3.plot_arms("breakout", [main, tmp_path / "nothing"])


def test_ingest_copies_finished_runs_and_refuses_other_runs(fig3, tmp_path):
    """``ingest``: a GPU job's finished runs go into the results folder, unfinished ones and
    games without a finished run stay out; a second ingest copies nothing; a folder of
    another budget, or a finished run with another log, is refused before any copy."""
    src, dest = tmp_path / "job" / "fig3", tmp_path / "results"
    _write_game(fig3, src / "breakout", BASE, PRE)
    _write_run(src / "breakout" / "pretrained-s2", [0.0, 0.0, 0.0], PRETRAINING, done=False)
    (src / "gopher").mkdir(parents=True)  # a game whose runs were all in flight
    (src / "gopher" / "fig3.json").write_text((src / "breakout" / "fig3.json").read_text())
    # an unfinished run already in dest is replaced by the finished one
    _write_run(dest / "breakout" / "baseline-s1", [0.0], [0.0], done=False)
    got = fig3.ingest(src, dest)
    runs = ["baseline-s0", "baseline-s1", "pretrained-s0", "pretrained-s1"]
    assert got["copied"] == [f"breakout/{r}" for r in runs]
    assert got["unfinished"] == ["breakout/pretrained-s2 (3,000 frames)"]
    assert got["no finished run"] == ["gopher"] and not (dest / "gopher").exists()
    assert sorted(p.name for p in (dest / "breakout").iterdir()) == sorted(["fig3.json", *runs])
    for r in runs:
        assert (dest / "breakout" / r / "log.csv").read_bytes() == (
            src / "breakout" / r / "log.csv"
        ).read_bytes()
    assert fig3.ingest(src, dest)["present"] == [f"breakout/{r}" for r in runs]

    # pretrained-s2 finishes in the job, but dest's baseline-s0 has another log: refused,
    # and pretrained-s2 is not copied either
    (src / "breakout" / "pretrained-s2" / "done.json").write_text("{}")
    log = dest / "breakout" / "baseline-s0" / "log.csv"
    kept = log.read_bytes()
    log.write_bytes(kept + b"9,9000,1.0,0.0\n")
    with pytest.raises(SystemExit, match="baseline-s0 is finished with another log.csv"):
        fig3.ingest(src, dest)
    assert not (dest / "breakout" / "pretrained-s2").exists()
    log.write_bytes(kept)
    assert fig3.ingest(src, dest)["copied"] == ["breakout/pretrained-s2"]

    # a folder of another frame budget: refused by name
    info = json.loads((src / "breakout" / "fig3.json").read_text())
    info["scale"]["total_frames"] += 1
    (src / "breakout" / "fig3.json").write_text(json.dumps(info))
    with pytest.raises(SystemExit, match="total_frames"):
        fig3.ingest(src, dest)
    with pytest.raises(SystemExit, match="not a folder"):
        fig3.ingest(tmp_path / "nowhere", dest)
    with pytest.raises(SystemExit, match="unknown games"):
        fig3.ingest(src, dest, games=("pong",))
    # an ablation's folder (the hinge off) is not the main one's
    info["scale"]["total_frames"] -= 1
    info["scale"]["lambda_q"] = 0.0
    (src / "breakout" / "fig3.json").write_text(json.dumps(info))
    with pytest.raises(SystemExit, match="lambda_q None against 0.0"):
        fig3.ingest(src, dest)


def test_carry_forward_fills_chunks_without_an_episode(fig3):
    nan = float("nan")
    out = fig3.carry_forward([nan, nan, 3.0, nan, nan, 5.0, nan])
    np.testing.assert_array_equal(out, [nan, nan, 3.0, 3.0, 3.0, 5.0, 5.0])
    np.testing.assert_array_equal(fig3.carry_forward([1.0, 2.0]), [1.0, 2.0])


def test_a_short_last_chunk_is_folded_into_the_one_before_by_episodes(fig3, tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    rows = [(64000, 10, 5, 1.0), (128000, 20, 5, 0.5), (192000, 30, 9, 0.0),
            (195840, 90, 1, 0.0)]  # fmt: skip
    with open(d / "log.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames", "episode_return", "episodes", "pretraining"])
        w.writerows(rows)
    r = fig3.read_run(d)
    np.testing.assert_array_equal(r["frames"], [64000, 128000, 195840])
    np.testing.assert_allclose(r["returns"], [10, 20, (30 * 9 + 90 * 1) / 10])
    np.testing.assert_allclose(r["pretraining"], [1.0, 0.5, 0.0])
    # a last chunk of no episode keeps the one before; a full last chunk is not folded
    runs = {"frames": np.array([1.0, 2.0, 3.0, 3.1]), "returns": np.array([1.0, 2.0, 3.0, np.nan]),
            "pretraining": np.zeros(4), "done": True}  # fmt: skip
    out = fig3.fold_short_tail(runs, np.array([1, 1, 4, 0]))
    np.testing.assert_array_equal(out["frames"], [1, 2, 3.1])
    np.testing.assert_array_equal(out["returns"], [1, 2, 3])
    full = dict(runs, frames=np.array([1.0, 2.0, 3.0, 4.0]))
    assert fig3.fold_short_tail(full, np.ones(4)) is full


def test_missing_demonstrations_fail_before_any_run(fig3, tmp_path):
    from jaxpre.errors import UserError

    demos = tmp_path / "demos"  # breakout's file only, whichever games the repo ships
    demos.mkdir()
    (demos / "breakout.npz").symlink_to(ROOT / "data" / "demos" / "breakout.npz")
    with pytest.raises(UserError, match="make demos-atari GAME=gopher"):
        fig3.run(
            fig3.SCALES["cpu"], tmp_path / "r", tmp_path / "w", games=("breakout", "gopher"),
            demos_dir=demos,
        )  # fmt: skip
    assert not (tmp_path / "r").exists()
    with pytest.raises(SystemExit, match="unknown games"):
        fig3.run(fig3.SCALES["cpu"], tmp_path / "r", tmp_path / "w", games=("pong",))


def test_another_preset_gets_the_same_share_of_pretraining_and_its_own_folder(fig3, tmp_path):
    from jaxpre.agents import acer

    for sc in fig3.SCALES.values():  # the scales' own numbers, from the same rule
        cfg, _ = acer.preset("breakout", sc.preset, total_frames=sc.total_frames)
        assert abs(fig3.pretrain_updates_for(cfg) - sc.pretrain_updates) <= 30
    gpu = fig3.SCALES["gpu"]
    assert fig3.with_preset(gpu, "paper") is gpu
    half = fig3.with_preset(gpu, "paper", 2_500_000)  # --total-frames: the same share
    assert half.pretrain_updates == fig3.SCALES["gpu-2.5m"].pretrain_updates == 3515
    assert half.total_frames == 2_500_000 and half.root == gpu.root
    a = fig3.with_preset(gpu, "authors")
    # 3,906 iterations, 36%: 1,406 with pretraining; replay from iteration 500 (10,000 steps)
    assert a.pretrain_updates == 1406 + 4 * (1406 - 500) and a.root == "results/fig3-authors"
    assert fig3.build("breakout", a, "pretrained")[1].lambda_q == 0.5  # the authors' terms
    # a folder with runs of one preset refuses a call for the other
    (tmp_path / "r" / "breakout").mkdir(parents=True)
    (tmp_path / "r" / "breakout" / "fig3.json").write_text('{"scale": {"preset": "paper"}}')
    with pytest.raises(SystemExit, match="holds runs of the 'paper' preset"):
        fig3.run(a, tmp_path / "r", tmp_path / "w", games=("breakout",))


def test_an_ablation_sets_one_expert_weight_in_its_own_folders(fig3, tmp_path, monkeypatch):
    half = fig3.SCALES["gpu-2.5m"]
    assert fig3.build("breakout", half, "pretrained")[1].lambda_q == 1.0  # the preset's
    got = {}
    monkeypatch.setattr(fig3, "run", lambda scale, root, work, **k: got.update(
        scale=scale, root=root, work=work, arms=k["arms"]) or [])  # fmt: skip
    fig3.main(["run", "--scale", "gpu-2.5m", "--lambda-q", "0", "--arms", "pretrained",
               "--no-plot"])  # fmt: skip
    assert got["root"] == Path("results/fig3-2.5m-lambda_q0")
    assert got["work"] == Path("runs/fig3-gpu-2.5m-lambda_q0") and got["arms"] == ("pretrained",)
    info = {"scale": dataclasses.asdict(got["scale"])}
    assert fig3.arm_label("pretrained", info) == "ACER + pretraining (lambda_Q 0)"
    assert fig3.arm_label("baseline", info) == "ACER"
    assert fig3.arm_label("pretrained", {"scale": dataclasses.asdict(half)}) == (
        "ACER + pretraining"
    )
    for arm in fig3.ARM_NAMES:  # both arms' records name the weights
        _, hyper = fig3.build("breakout", got["scale"], arm)
        assert (hyper.lambda_q, hyper.lambda_pi) == (0.0, 1.0)
    assert fig3.build("breakout", got["scale"], "baseline")[1].pretrain_updates == 0
    for bad in (["--lambda-q", "0", "--lambda-pi", "0"], ["--lambda-pi", "-1"],
                ["--arms", "expert"], ["--arms", ","]):  # fmt: skip
        with pytest.raises(SystemExit):
            fig3.main(["run", "--scale", "gpu-2.5m", *bad])
    monkeypatch.undo()
    # no run starts in what follows (a refusal that failed would otherwise train 2.5M frames)
    calls = []
    monkeypatch.setattr(fig3, "run_one", lambda *a, **k: calls.append(a[3:6]) or False)
    # a folder of the paper's weights refuses an ablation's runs, and the other way round
    root = tmp_path / "r"
    (root / "breakout").mkdir(parents=True)
    (root / "breakout" / "fig3.json").write_text(json.dumps({"scale": {"preset": "paper"}}))
    with pytest.raises(SystemExit, match="holds runs with lambda_q None"):
        fig3.run(got["scale"], root, tmp_path / "w", games=("breakout",))
    info = {"scale": {"preset": "paper", "lambda_q": 0.0}}
    (root / "breakout" / "fig3.json").write_text(json.dumps(info))
    with pytest.raises(SystemExit, match="holds runs with lambda_q 0.0"):
        fig3.run(half, root, tmp_path / "w", games=("breakout",))
    # and one of another frame budget refuses this one's (its pretraining differs too)
    info = {"scale": {"preset": "paper", "total_frames": 5_000_000}}
    (root / "breakout" / "fig3.json").write_text(json.dumps(info))
    with pytest.raises(SystemExit, match="holds runs with total_frames 5000000, this call"):
        fig3.run(half, root, tmp_path / "w", games=("breakout",))
    info = {"scale": {"preset": "paper", "lambda_q": 0.0, "total_frames": 2_500_000}}
    (root / "breakout" / "fig3.json").write_text(json.dumps(info))
    # the ablation's call runs only its arm (the stub stops after the first run)
    assert calls == []
    fig3.run(got["scale"], root, tmp_path / "w", games=("breakout",), arms=("pretrained",))
    assert calls == [("breakout", "pretrained", 0)]
    with pytest.raises(SystemExit, match="arms must be some of"):
        fig3.run(half, root, tmp_path / "w", arms=("expert",))


def test_the_run_order_is_seed_major_or_game_major(fig3, tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(fig3, "run_one", lambda *a, **k: calls.append(a[3:6]) or True)
    sc = dataclasses.replace(fig3.SCALES["gpu-2.5m"], demos_dir="data/demos")
    kw = dict(games=("breakout", "gopher"), seeds=2)
    fig3.run(sc, tmp_path / "r", tmp_path / "w", **kw)
    assert calls[:4] == [("breakout", "baseline", 0), ("breakout", "pretrained", 0),
                         ("gopher", "baseline", 0), ("gopher", "pretrained", 0)]  # fmt: skip
    calls.clear()
    fig3.run(sc, tmp_path / "r", tmp_path / "w", order="game", **kw)
    assert calls[:4] == [("breakout", "baseline", 0), ("breakout", "pretrained", 0),
                         ("breakout", "baseline", 1), ("breakout", "pretrained", 1)]  # fmt: skip
    assert len(calls) == 8
    with pytest.raises(SystemExit, match="order must be"):
        fig3.run(sc, tmp_path / "r", tmp_path / "w", order="arm", **kw)


def test_a_folder_refuses_runs_on_other_demonstrations(fig3, tmp_path, monkeypatch):
    root = tmp_path / "r"
    (root / "breakout").mkdir(parents=True)
    info = {"scale": {"preset": "paper"}, "demos": {"episodes": 4}, "demo_return": 99.0}
    (root / "breakout" / "fig3.json").write_text(json.dumps(info))
    # the cpu scale's own file (its default --demos-dir): 4 episodes, return 25.5
    with pytest.raises(
        SystemExit,
        match=r"other demonstrations \(4 episodes, return 99.0\) "
        r"than data/demos/cpu/breakout.npz \(4 episodes, return 25.5\)",
    ):
        fig3.run(fig3.SCALES["cpu"], root, tmp_path / "w")
    info["demo_return"] = 25.5  # the same file: no refusal (every run marked finished)
    (root / "breakout" / "fig3.json").write_text(json.dumps(info))
    for arm in fig3.ARM_NAMES:
        (root / "breakout" / f"{arm}-s0").mkdir()
        (root / "breakout" / f"{arm}-s0" / "done.json").write_text("{}")
    assert len(fig3.run(fig3.SCALES["cpu"], root, tmp_path / "w", seeds=1)) == 2
    info["demos"]["sha256"] = "0" * 64  # the same statistics, another file
    (root / "breakout" / "fig3.json").write_text(json.dumps(info))
    with pytest.raises(SystemExit, match="other demonstrations"):
        fig3.run(fig3.SCALES["cpu"], root, tmp_path / "w", seeds=1)
    info["demos"]["sha256"] = fig3._sha256(ROOT / "data" / "demos" / "cpu" / "breakout.npz")
    (root / "breakout" / "fig3.json").write_text(json.dumps(info))
    assert len(fig3.run(fig3.SCALES["cpu"], root, tmp_path / "w", seeds=1)) == 2
    # a folder whose fig3.json names no demonstrations is not refused
    (root / "breakout" / "fig3.json").write_text(json.dumps({"scale": {"preset": "paper"}}))
    assert len(fig3.run(fig3.SCALES["cpu"], root, tmp_path / "w", seeds=1)) == 2
    # --force starts over: every earlier run goes, also those of seeds beyond this call's
    (root / "breakout" / "baseline-s3").mkdir()
    (root / "breakout" / "notes").mkdir()
    calls = []
    monkeypatch.setattr(fig3, "run_one", lambda *a, **k: calls.append(a[3:6]) or False)
    assert fig3.run(fig3.SCALES["cpu"], root, tmp_path / "w", seeds=1, force=True) == []
    assert sorted(p.name for p in (root / "breakout").iterdir()) == ["fig3.json", "notes"]
    assert calls == [("breakout", "baseline", 0)]  # then stopped: the stub did not finish


TINY = {**TINY_ACER, "demo_len": 4, "demo_batch": 2}  # test_acer's tiny ACER


def test_a_tiny_comparison_is_cut_resumed_and_skipped(fig3, tmp_path):
    scale = dataclasses.replace(
        fig3.SCALES["cpu"], total_frames=240, pretrain_updates=8, seeds=1,
        iterations_per_chunk=2, checkpoint_every=1,
    )  # fmt: skip
    root, work = tmp_path / "fig3", tmp_path / "work"
    kw = dict(config_overrides=TINY, progress=False)
    # a limit already crossed: one chunk of the first run, then the call stops
    assert fig3.run(scale, root, work, max_minutes=1e-9, **kw) == []
    cut = root / "breakout" / "baseline-s0"
    assert (cut / "log.csv").exists() and not (cut / "done.json").exists()
    assert (work / "breakout" / "baseline-s0" / "checkpoint.npz").exists()
    assert not (root / "breakout" / "pretrained-s0").exists()
    # again, two at once, each in its own process: the first resumes, the second starts
    done = fig3.run(scale, root, work, jobs=2, **kw)
    assert done == [cut, root / "breakout" / "pretrained-s0"]
    for d in done:
        run = fig3.read_run(d)
        assert run["done"] and run["frames"].tolist() == [80.0, 160.0, 240.0]
        assert not (work / "breakout" / d.name / "checkpoint.npz").exists()
    pre = fig3.read_run(root / "breakout" / "pretrained-s0")
    assert pre["pretraining"][0] > 0.0 and pre["pretraining"][-1] == 0.0
    assert np.all(fig3.read_run(cut)["pretraining"] == 0.0)
    info = json.loads((root / "breakout" / "fig3.json").read_text())
    assert info["demo_return"] == pytest.approx(25.5) and info["config"]["num_envs"] == 2
    assert info["demos"]["sha256"] == fig3._sha256(info["demos"]["path"])
    # a third call finds both finished and runs nothing
    before = (cut / "log.csv").read_text()
    assert fig3.run(scale, root, work, **kw) == done
    assert (cut / "log.csv").read_text() == before


def test_plot_draws_a_scales_games_or_the_games_a_folder_holds(fig3, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cpu, half = fig3.SCALES["cpu"], fig3.SCALES["gpu-2.5m"]
    assert fig3.plot_games(Path(cpu.root)) == ("breakout",) == tuple(cpu.games)
    assert fig3.plot_games(Path(half.root)) == fig3.GAMES  # the five, run or not
    abl = Path(half.root + "-lambda_q0")
    (abl / "breakout").mkdir(parents=True)
    (abl / "notes").mkdir()
    assert fig3.plot_games(abl) == ("breakout",)
    assert fig3.plot_games(tmp_path / "empty") == fig3.GAMES
    # the CLI: an ablation folder's tables name its game alone
    _write_game(fig3, abl / "breakout", BASE, PRE)
    md = tmp_path / "R.md"
    fig3.main(["plot", str(abl), "--results-md", str(md)])
    text = md.read_text()
    assert "### breakout" in text and "### gopher" not in text and "not yet run" not in text


def test_diagnostics_split_the_logs_where_every_run_pretrains_and_where_none_does(fig3, tmp_path):
    game = tmp_path / "r" / "breakout"
    cols = ["chunk", "frames", "episode_return", "pretraining", *fig3.DIAGNOSTICS]
    runs = {  # pretraining per chunk; the grad norm per chunk is its own index + offset
        "pretrained-s0": ([1, 1, 0.5, 0, 0], 10.0),
        "pretrained-s1": ([1, 1, 1, 0.2, 0], 20.0),
        "baseline-s0": ([0] * 5, 0.0),
        "baseline-s1": ([0] * 5, 100.0),
    }
    for name, (pre, off) in runs.items():
        d = game / name
        d.mkdir(parents=True)
        (d / "done.json").write_text("{}")
        with open(d / "log.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            for c, st in enumerate(STEPS):
                w.writerow({"chunk": c, "frames": st, "episode_return": 1.0, "pretraining": pre[c],
                            "grad_norm": off + c, "kl_avg": 0.5, "entropy": 1.0 - 0.1 * c,
                            "expert_hinge": 2.0 if pre[c] > 0 else 0.0})  # fmt: skip
    d = fig3.diagnostics(game)
    # every pretrained run is wholly pretraining to chunk 1 (frame 2000); none from frame 5000
    assert (d["during_until"], d["after_from"]) == (2000.0, 5000.0)
    pre, base = d["arms"]["pretrained"], d["arms"]["baseline"]
    assert pre["runs"] == base["runs"] == 2
    assert pre["during"]["grad_norm"] == (15.5, 10.0, 21.0)  # chunks 0-1 of both: 10 11 20 21
    assert pre["after"]["grad_norm"] == (19.0, 14.0, 24.0)  # chunk 4 of both: 14 24
    assert base["during"]["grad_norm"] == (50.5, 0.0, 101.0)
    assert base["after"]["entropy"] == pytest.approx((0.6, 0.6, 0.6))
    assert pre["during"]["expert_hinge"] == (2.0, 2.0, 2.0)
    text = fig3.diagnostics_markdown(tmp_path / "r", ["breakout", "gopher"])
    assert "breakout: while pretraining, to frame 2,000; after, from frame 5,000" in text
    assert "| ACER + pretraining | 2 | during | 15.5 [10, 21] | 0.5 [0.5, 0.5] |" in text
    # the hinge only where it is computed: the pretrained arm while pretraining
    assert text.count("| 2 [2, 2] |") == 1
    rows = [x for x in text.splitlines() if x.startswith("| ACER | 2 |")]
    assert len(rows) == 2 and all(x.endswith("| - |") for x in rows), rows
    assert "gopher" not in text  # no runs


def test_another_pretraining_length_runs_in_its_own_folders(fig3, tmp_path, monkeypatch):
    got = {}
    monkeypatch.setattr(fig3, "run", lambda scale, root, work, **k: got.update(
        scale=scale, root=root, work=work) or [])  # fmt: skip
    fig3.main(["run", "--scale", "gpu", "--pretrain-updates", "3515", "--arms", "pretrained",
               "--no-plot"])  # fmt: skip
    assert got["root"] == Path("results/fig3-pre3515")
    assert got["work"] == Path("runs/fig3-gpu-pre3515")
    sc = got["scale"]
    assert (sc.pretrain_updates, sc.pretrain_set, sc.total_frames) == (3515, 3515, 5_000_000)
    assert fig3.build("breakout", sc, "pretrained")[1].pretrain_updates == 3515
    assert fig3.build("breakout", sc, "baseline")[1].pretrain_updates == 0
    info = {"scale": dataclasses.asdict(sc)}
    assert fig3.arm_label("pretrained", info) == "ACER + pretraining (3,515 updates)"
    assert fig3.arm_label("baseline", info) == "ACER"
    # the scale's own length is no ablation: its folder and record stay the scale's
    fig3.main(["run", "--scale", "gpu", "--pretrain-updates", "7000", "--no-plot"])
    assert got["root"] == Path("results/fig3") and got["scale"] == fig3.SCALES["gpu"]
    with pytest.raises(SystemExit):
        fig3.main(["run", "--scale", "gpu", "--pretrain-updates", "0"])
    monkeypatch.undo()
    calls = []
    monkeypatch.setattr(fig3, "run_one", lambda *a, **k: calls.append(a[3:6]) or False)
    root = tmp_path / "r"
    (root / "breakout").mkdir(parents=True)
    info = {"scale": dataclasses.asdict(fig3.SCALES["gpu"])}
    (root / "breakout" / "fig3.json").write_text(json.dumps(info))
    with pytest.raises(SystemExit, match="holds runs with pretrain_updates 7000"):
        fig3.run(sc, root, tmp_path / "w", games=("breakout",))
    assert calls == []


@pytest.mark.parametrize("cmd", ["run", "ingest", "plot-arms", "diagnostics", "plot"])
def test_every_subcommand_prints_its_help(fig3, cmd, capsys):
    with pytest.raises(SystemExit) as e:
        fig3.main([cmd, "--help"])
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out
