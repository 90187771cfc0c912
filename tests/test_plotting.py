"""Plots of DDPG and ACER logs: the right columns, the end of pretraining, a PNG written."""

import csv
import json

import numpy as np
import pytest

from jaxpre import plotting
from jaxpre.errors import UserError


def _run(tmp_path, name, rows, manifest):
    d = tmp_path / name
    d.mkdir()
    with open(d / "log.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    (d / "manifest.json").write_text(json.dumps(manifest))
    return d


def _acer_rows():
    # 4 chunks of 100 updates; pretraining covers the first 150 updates
    flags = [1.0, 0.5, 0.0, 0.0]
    return [
        {"chunk": c, "frames": 1000 * (c + 1), "episode_return": c + 0.5, "pretraining": p}
        for c, p in enumerate(flags)
    ]


def _ddpg_rows():
    return [
        {
            "chunk": c,
            "sim_steps": 2000 * (c + 1),
            "train_steps": 1000 * (c + 1),
            "eval_return": "" if c == 1 else 10.0 * c,
            "pretraining": float(c < 2),
        }
        for c in range(4)
    ]


DEMOS = {"path": "d.npz", "returns": {"mean": 7.0}}


def test_acer_log_axes_and_pretraining_end(tmp_path):
    rows = plotting.read_log(_run(tmp_path, "a", _acer_rows(), {}))
    xc, yc, _, _ = plotting.axes_of(rows)
    assert (xc, yc) == ("frames", "episode_return")
    x, y = plotting.curve(rows, xc, yc)
    np.testing.assert_array_equal(x, [1000, 2000, 3000, 4000])
    np.testing.assert_array_equal(y, [0.5, 1.5, 2.5, 3.5])
    m = {"demos": DEMOS, "hyper": {"pretrain_updates": 150}}
    assert plotting.pretrain_end(rows, m) == 2000.0  # first chunk not wholly pretraining
    assert plotting.pretrain_end(rows, {"demos": None, "hyper": {"pretrain_updates": 150}}) is None


def test_ddpg_log_axes_skip_missing_evals_and_pretraining_end(tmp_path):
    rows = plotting.read_log(_run(tmp_path, "d", _ddpg_rows(), {}))
    xc, yc, _, _ = plotting.axes_of(rows)
    assert (xc, yc) == ("sim_steps", "eval_return")
    x, y = plotting.curve(rows, xc, yc)
    np.testing.assert_array_equal(x, [2000, 6000, 8000])
    m = {"demos": DEMOS, "hyper": {"pretrain_updates": 2500}}
    assert plotting.pretrain_end(rows, m) == 6000.0  # train_steps 3000 >= 2500


def _evals(d, rows):
    with open(d / "evals.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        w.writeheader()
        w.writerows(rows)


def test_ddpg_curve_comes_from_evals_csv_at_the_snapshot_steps(tmp_path):
    """Folded evaluations complete after their snapshot, so evals.csv lists them in order
    of completion; the curve is at the snapshots' steps, sorted, the final one apart."""
    d = _run(tmp_path, "e", _ddpg_rows(), {})
    ev = [
        {"chunk": 0, "snapshot": 0, "sim_steps": 0, "eval_return": 1.0, "kind": "folded"},
        {"chunk": 2, "snapshot": 2, "sim_steps": 4000, "eval_return": 3.0, "kind": "folded"},
        {"chunk": 1, "snapshot": 1, "sim_steps": 2000, "eval_return": 2.0, "kind": "folded"},
        {"chunk": 3, "sim_steps": 8000, "eval_return": 9.0, "kind": "final"},
    ]
    _evals(d, ev)
    x, y, final, xlabel, ylabel = plotting.run_curve(d)
    np.testing.assert_array_equal(x, [0, 2000, 4000])
    np.testing.assert_array_equal(y, [1.0, 2.0, 3.0])
    assert final == (8000.0, 9.0) and xlabel == "simulation steps"
    # without evals.csv (logs of older runs): log.csv's eval_return column
    (d / "evals.csv").unlink()
    x, y, final, _, _ = plotting.run_curve(d)
    np.testing.assert_array_equal(x, [2000, 6000, 8000])
    assert final is None
    _evals(d, ev)
    out = plotting.plot_runs([d], tmp_path / "e.png")
    assert (tmp_path / "e.png").read_bytes()[:4] == b"\x89PNG" and str(out).endswith("e.png")


@pytest.mark.parametrize("kind", ["acer", "ddpg"])
def test_plot_runs_writes_a_png(tmp_path, kind):
    rows = _acer_rows() if kind == "acer" else _ddpg_rows()
    m = {"demos": DEMOS, "hyper": {"pretrain_updates": 150}}
    runs = [_run(tmp_path, "base", rows, {}), _run(tmp_path, "pre", rows, m)]
    out = plotting.plot_runs(runs, tmp_path / "p" / "plot.png", title=kind)
    data = (tmp_path / "p" / "plot.png").read_bytes()
    assert str(out).endswith("plot.png") and data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_smooth_is_a_trailing_mean():
    y = np.array([1.0, 3.0, 5.0, 7.0])
    np.testing.assert_allclose(plotting.smooth(y, 2), [1.0, 2.0, 4.0, 6.0])


def test_plot_command_labels_each_run_and_rejects_a_wrong_count(tmp_path, monkeypatch):
    from jaxpre.cli import plot as cli_plot

    runs = [str(_run(tmp_path, n, _acer_rows(), {})) for n in ("a", "b")]
    seen = {}
    monkeypatch.setattr(cli_plot, "plot_runs", lambda r, o, **kw: seen.update(kw, runs=r))
    cli_plot.plot_main([*runs, "--out", str(tmp_path / "x.png"), "--labels", "one", "two"])
    assert seen["labels"] == ("one", "two") and list(seen["runs"]) == runs
    with pytest.raises(UserError, match="1 labels for 2 runs"):
        cli_plot.plot_main([*runs, "--labels", "one"])


def test_sweep_arms_leave_out_the_runs_a_sweep_froze_when_they_diverged(tmp_path):
    """A diverged run's evaluations stop at its last good chunk: kept, it would cut every
    arm's curves there; left out (as the sweep's summary leaves it out), they run on."""
    rows = []
    for point in (0, 1):
        for seed in (0, 1, 2):
            last = 20 if (point, seed) == (1, 1) else 50  # point 1 seed 1 froze at step 20
            for step in range(0, last + 1, 10):
                rows.append(dict(point=point, seed=seed, kind="folded", sim_steps=step,
                                 eval_return=float(point * 100 + seed + step)))  # fmt: skip
    with open(tmp_path / "evals.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = [
        dict(point=0, diverged=0, diverged_at=""),
        dict(point=1, diverged=1, diverged_at="seed 1 chunk 3: critic_loss is nan"),
    ]
    with open(tmp_path / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(summary[0]))
        w.writeheader()
        w.writerows(summary)
    arms = [{"name": "base", "point": 0}, {"name": "pre", "point": 1}]
    assert plotting.diverged_runs(tmp_path) == {1: [1]}
    steps, curves = plotting.sweep_arms(tmp_path, arms)
    assert steps.tolist() == [0, 10, 20, 30, 40, 50]
    assert curves["base"].shape == (3, 6) and curves["pre"].shape == (2, 6)
    np.testing.assert_array_equal(curves["pre"][:, -1], [150.0, 152.0])  # seeds 0 and 2
    cut, kept = plotting.sweep_arms(tmp_path, arms, drop_diverged=False)
    assert cut.tolist() == [0, 10, 20] and kept["pre"].shape == (3, 3)


def test_sweep_curves_read_a_gzipped_curves_csv_as_the_plain_one(tmp_path):
    """results/ keeps curves.csv gzipped: the same curves from curves.csv.gz, evals.csv
    still first for the return, and a folder with neither table is a clear error."""
    import gzip
    import shutil

    rows = [dict(point=p, seed=s, chunk=c, sim_steps=10 * (c + 1), eval_return=p + s + c,
                 train_return=-(p + s + c), pretraining=float(c == 0))
            for p in (0, 1) for s in (0, 1) for c in range(3)]  # fmt: skip
    plain, zipped = tmp_path / "plain", tmp_path / "zipped"
    plain.mkdir()
    with open(plain / "curves.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    zipped.mkdir()
    with open(plain / "curves.csv", "rb") as a, gzip.open(zipped / "curves.csv.gz", "wb") as b:
        shutil.copyfileobj(a, b)
    assert plotting.table(zipped, "curves.csv") == zipped / "curves.csv.gz"
    assert plotting.table(zipped, "evals.csv") is None
    shutil.copy(zipped / "curves.csv.gz", plain)  # both: the plain one (a fresh run's) first
    assert plotting.table(plain, "curves.csv") == plain / "curves.csv"
    for column in ("eval_return", "train_return"):
        s0, c0, k0 = plotting.sweep_curves(plain, column)
        s1, c1, k1 = plotting.sweep_curves(zipped, column)
        np.testing.assert_array_equal(s0, s1)
        assert k0 == k1 and sorted(c0) == sorted(c1) == [0, 1]
        for p in c0:
            np.testing.assert_array_equal(c0[p], c1[p])
    np.testing.assert_array_equal(plotting.sweep_curves(zipped, "train_return")[1][1][1],
                                  [-2.0, -3.0, -4.0])  # fmt: skip
    with pytest.raises(UserError, match="neither evals.csv nor curves.csv"):
        plotting.sweep_curves(tmp_path)


def test_save_png_writes_a_palette_png_close_to_matplotlibs_and_smaller(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    fig, ax = plt.subplots(figsize=(6, 3))
    x = np.linspace(0, 10, 400)
    for k in range(4):
        ax.plot(x, np.sin(x + k), label=f"arm {k}")
        ax.fill_between(x, np.sin(x + k) - 0.2, np.sin(x + k) + 0.2, alpha=0.2)
    ax.legend()
    plain = tmp_path / "plain.png"
    fig.savefig(plain, dpi=100)
    out = plotting.save_png(fig, tmp_path / "sub" / "fig.png", dpi=100)
    plt.close(fig)
    assert out == tmp_path / "sub" / "fig.png"
    assert not list((tmp_path / "sub").glob(".*tmp"))
    with Image.open(out) as a, Image.open(plain) as b:
        assert a.mode == "P" and a.size == b.size
        pa = np.asarray(a.convert("RGB"), dtype=float)
        pb = np.asarray(b.convert("RGB"), dtype=float)
    # the same picture: the mean pixel within 1 of 255, no pixel off by much
    assert np.abs(pa - pb).mean() < 1.0
    assert np.quantile(np.abs(pa - pb), 0.999) < 40
    assert out.stat().st_size < 0.6 * plain.stat().st_size


def test_save_png_leaves_other_formats_to_matplotlib(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    for name, magic in (("fig.pdf", b"%PDF"), ("fig.svg", b"<?xml")):
        out = plotting.save_png(fig, tmp_path / name)
        assert out.read_bytes().startswith(magic)
    plt.close(fig)
