"""The shared host driver: wall-clock stop, checkpoint and resume on a toy chunk."""

import jax.numpy as jnp
import numpy as np

from jaxpre import train
from jaxpre.train import run_training


def _chunk(state):
    new = {"x": state["x"] + 1.0}
    return new, {"sim_steps": new["x"] * 10, "x": new["x"]}


def test_max_wall_s_stops_checkpoints_and_resumes(tmp_path):
    s0 = {"x": jnp.zeros(())}
    evals = []
    # max_wall_s=0: the first chunk is already over the limit -> treated as the last one
    s1, rows1 = run_training(
        state=s0, chunk_fn=_chunk, num_chunks=5, run_dir=tmp_path, progress=False,
        eval_fn=lambda s, c: evals.append(c) or {"eval_return": float(s["x"])},
        checkpoint_every=100, max_wall_s=0.0,
    )  # fmt: skip
    assert len(rows1) == 1 and float(s1["x"]) == 1.0
    assert evals == [0] and rows1[0]["eval_return"] == 1.0  # evaluated as the last chunk
    assert (tmp_path / "checkpoint.npz").exists()  # saved despite checkpoint_every=100
    # the same call without the limit resumes from chunk 1 and finishes
    s2, rows2 = run_training(
        state=s0, chunk_fn=_chunk, num_chunks=5, run_dir=tmp_path, progress=False
    )
    assert [r["chunk"] for r in rows2] == [0, 1, 2, 3, 4]
    np.testing.assert_allclose([r["x"] for r in rows2], [1, 2, 3, 4, 5])
    # no limit: all chunks run
    _, rows3 = run_training(state=s0, chunk_fn=_chunk, num_chunks=3, progress=False)
    assert len(rows3) == 3


def test_checkpoint_every_zero_never_saves_and_negative_is_refused(tmp_path):
    import pytest

    _, rows = run_training(
        state={"x": jnp.zeros(())}, chunk_fn=_chunk, num_chunks=3, run_dir=tmp_path,
        progress=False, checkpoint_every=0,
    )  # fmt: skip
    assert len(rows) == 3 and (tmp_path / "log.csv").exists()
    assert not (tmp_path / "checkpoint.npz").exists()
    with pytest.raises(ValueError, match="checkpoint_every must be >= 0"):
        run_training(state={"x": jnp.zeros(())}, chunk_fn=_chunk, num_chunks=1,
                     progress=False, checkpoint_every=-1)  # fmt: skip


def test_eval_every_zero_never_evaluates():
    calls = []
    run_training(
        state={"x": jnp.zeros(())}, chunk_fn=_chunk, num_chunks=3, progress=False,
        eval_fn=lambda s, c: calls.append(c) or {}, eval_every=0,
    )  # fmt: skip
    assert calls == []


def test_atomic_write_keeps_old_file_on_failure_and_usual_mode(tmp_path):
    import os

    import pytest

    from jaxpre.train import atomic_write

    p = tmp_path / "f.bin"
    old = os.umask(0o022)
    try:
        atomic_write(p, lambda f: f.write(b"one"))
    finally:
        os.umask(old)
    assert p.read_bytes() == b"one" and (p.stat().st_mode & 0o777) == 0o644

    def boom(f):
        f.write(b"partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(p, boom)
    assert p.read_bytes() == b"one"  # the old file survives a failed write
    assert sorted(x.name for x in tmp_path.iterdir()) == ["f.bin"]  # no temp file left


def test_resume_refuses_a_run_with_other_settings_but_may_grow(tmp_path):
    import pytest

    m = {"algo": "toy", "seed": 0, "config": {"lr": 0.1, "total_sim_steps": 30}}
    kw = dict(state={"x": jnp.zeros(())}, chunk_fn=_chunk, run_dir=tmp_path, progress=False)
    run_training(num_chunks=3, manifest=m, **kw)
    other = {**m, "config": {"lr": 0.2, "total_sim_steps": 30}}
    with pytest.raises(ValueError, match=r"different config \(config: lr 0.1 there, 0.2 now\)"):
        run_training(num_chunks=3, manifest=other, **kw)
    # the physics named, and how to resume; a run from before runs recorded it: 'brax'
    brax = {**m, "config": {**m["config"], "physics": "brax"}}
    d2, d3 = tmp_path / "brax", tmp_path / "old"
    run_training(num_chunks=1, manifest=brax, **{**kw, "run_dir": d2})
    fast = {**m, "config": {**m["config"], "physics": "fast"}}
    with pytest.raises(ValueError, match="physics 'brax' there, 'fast' now.*pass --physics brax"):
        run_training(num_chunks=1, manifest=fast, **{**kw, "run_dir": d2})
    run_training(num_chunks=1, manifest=m, **{**kw, "run_dir": d3})
    with pytest.raises(ValueError, match=r"physics '\(none\)' there.*before runs recorded"):
        run_training(num_chunks=1, manifest=brax, **{**kw, "run_dir": d3})
    with pytest.raises(ValueError, match="different seed"):
        run_training(num_chunks=3, manifest={**m, "seed": 1}, **kw)
    # the emulator threads change only the speed (tests/test_atari_env): another count resumes
    threads = {**m, "config": {**m["config"], "env_threads": 0}}
    d4 = tmp_path / "threads"
    run_training(num_chunks=1, manifest=threads, **{**kw, "run_dir": d4})
    three = {**m, "config": {**m["config"], "env_threads": 3}}
    _, rows4 = run_training(num_chunks=2, manifest=three, **{**kw, "run_dir": d4})
    assert [r["chunk"] for r in rows4] == [0, 1]
    # a longer run with the same settings continues the checkpoint
    longer = {**m, "config": {"lr": 0.1, "total_sim_steps": 50}}
    s, rows = run_training(num_chunks=5, manifest=longer, **kw)
    assert float(s["x"]) == 5.0 and [r["chunk"] for r in rows] == [0, 1, 2, 3, 4]
    # resume=False starts afresh whatever the checkpoint holds
    s, rows = run_training(num_chunks=2, manifest=other, resume=False, **kw)
    assert float(s["x"]) == 2.0


def test_console_script_returns_none_so_exit_status_is_zero(monkeypatch):
    """The entry point calls sys.exit(main()): a command's return value (a sweep returns
    its result) must not leak out, or the shell sees status 1 and a printed object."""
    from jaxpre import cli

    calls = []
    monkeypatch.setitem(cli.COMMANDS, ("fake", "cmd"), lambda argv: calls.append(argv) or {1: 2})
    assert cli.main(["fake", "cmd", "--x", "1"]) is None
    assert calls == [["--x", "1"]]


def _diverging_chunk(bad_at, key="loss", value=float("nan")):
    def chunk(state):
        new = {"x": state["x"] + 1.0}
        c = int(state["x"])
        m = {"sim_steps": new["x"] * 10, "loss": new["x"], "grad_norm": new["x"], "ok_finite": 1.0}
        if c == bad_at:
            m[key] = jnp.float32(value)
        return new, m

    return chunk


def test_a_nonfinite_chunk_stops_the_run_keeps_the_good_checkpoint_and_logs_the_row(tmp_path):
    import json

    import pytest

    from jaxpre.errors import NonFiniteError

    evals = []
    keys = ("loss", "grad_norm", "ok_finite")
    with pytest.raises(NonFiniteError, match=r"^chunk 2: loss is nan; the run stopped") as e:
        run_training(
            state={"x": jnp.zeros(())}, chunk_fn=_diverging_chunk(2), num_chunks=5,
            run_dir=tmp_path, progress=False, finite_keys=keys,
            eval_fn=lambda s, c: evals.append(c) or {"eval_return": 0.0},
        )  # fmt: skip
    assert e.value.exit_code == 3 and "the state after 2 chunks" in str(e.value)
    assert evals == [0, 1]  # the diverged chunk is not evaluated
    with np.load(tmp_path / "checkpoint.npz") as z:  # the last good state, not the bad one
        assert json.loads(bytes(z["meta_json"]).decode())["chunks_done"] == 2
        assert float(z["leaf_00000"]) == 2.0
    import csv

    with open(tmp_path / "log.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["chunk"] for r in rows] == ["0", "1", "2"] and rows[2]["loss"] == "nan"
    # a resumed run starts from the good checkpoint and cuts the bad row (then fails again)
    with pytest.raises(NonFiniteError, match="chunk 2"):
        run_training(
            state={"x": jnp.zeros(())}, chunk_fn=_diverging_chunk(2), num_chunks=5,
            run_dir=tmp_path, progress=False, finite_keys=keys,
        )  # fmt: skip
    # without finite_keys nothing is checked
    _, rows = run_training(
        state={"x": jnp.zeros(())}, chunk_fn=_diverging_chunk(2), num_chunks=3, progress=False
    )
    assert len(rows) == 3


def test_the_first_bad_metric_in_key_order_is_named_and_flags_count(tmp_path):
    import pytest

    from jaxpre.errors import NonFiniteError

    kw = dict(state={"x": jnp.zeros(())}, num_chunks=3, progress=False)
    keys = ("loss", "grad_norm", "ok_finite")
    with pytest.raises(NonFiniteError, match=r"^chunk 0: grad_norm is inf; .*no checkpoint"):
        run_training(chunk_fn=_diverging_chunk(0, "grad_norm", np.inf), finite_keys=keys,
                     run_dir=tmp_path, **kw)  # fmt: skip
    with pytest.raises(NonFiniteError, match=r"^chunk 1: ok_finite is 0 \(a parameter"):
        run_training(chunk_fn=_diverging_chunk(1, "ok_finite", 0.0), finite_keys=keys, **kw)

    # two bad metrics: the first in finite_keys order is named, the other listed
    def both(state):
        return {"x": state["x"] + 1}, {"grad_norm": jnp.inf, "loss": jnp.nan}

    with pytest.raises(NonFiniteError, match=r"^chunk 0: loss is nan \(also grad_norm\)"):
        run_training(chunk_fn=both, finite_keys=keys, **kw)


def test_a_restart_removes_temp_files_of_a_killed_write(tmp_path):
    run_training(state={"x": jnp.zeros(())}, chunk_fn=_chunk, num_chunks=2, run_dir=tmp_path,
                 progress=False)  # fmt: skip
    stale = tmp_path / ".checkpoint.npz.abc123.tmp"
    stale.write_bytes(b"half a checkpoint")
    mine = tmp_path / "notes.tmp"  # not one of the run's files: left alone
    mine.write_text("x")
    s, _ = run_training(state={"x": jnp.zeros(())}, chunk_fn=_chunk, num_chunks=3,
                        run_dir=tmp_path, progress=False)  # fmt: skip
    assert float(s["x"]) == 3.0 and not stale.exists() and mine.exists()


def test_evaluation_rows_written_every_chunk_cut_back_on_resume_and_finished(tmp_path):
    """A chunk's "evals" rows go to evals.csv stamped with the chunk, after every chunk; a
    resumed run drops the rows of chunks it redoes and of the last run's finish."""
    import csv

    import pytest

    def chunk(state):
        new = {"x": state["x"] + 1.0}
        c = int(new["x"])
        return new, {"sim_steps": c * 10, "evals": [{"sim_steps": c * 10 - 5, "eval_return": c}]}

    def finish(state):
        return {"x": state["x"] + 100.0}, {"evals": [{"sim_steps": -1, "eval_return": -1.0}]}

    def read():
        with open(tmp_path / "evals.csv", newline="") as f:
            return [(int(r["chunk"]), int(r["sim_steps"])) for r in csv.DictReader(f)]

    class Killed(Exception):
        pass

    def kill_at_2(c, row):
        assert read() == [(i, 10 * i + 5) for i in range(c + 1)]  # on disk already
        if c == 2:
            raise Killed

    kw = dict(state={"x": jnp.zeros(())}, chunk_fn=chunk, num_chunks=4, run_dir=tmp_path,
              progress=False, finish_fn=finish, checkpoint_every=2)  # fmt: skip
    with pytest.raises(Killed):
        run_training(progress_fn=kill_at_2, **kw)
    evals = []
    s, rows = run_training(evals=evals, **kw)  # resumes from the checkpoint after chunk 1
    assert float(s["x"]) == 104.0  # the finish ran once, on the last chunk's state
    want = [(0, 5), (1, 15), (2, 25), (3, 35), (4, -1)]
    assert read() == want and [(e["chunk"], e["sim_steps"]) for e in evals] == want
    # a finished run started again redoes only its finish, and a fresh one starts empty
    run_training(evals=evals, **kw)
    assert read() == want
    run_training(resume=False, **{**kw, "num_chunks": 1})
    assert read() == [(0, 5), (1, -1)]


def test_git_revision_reads_the_checkout_or_the_override(monkeypatch):
    monkeypatch.delenv("JAXPRE_GIT_REVISION", raising=False)
    rev = train.git_revision()
    assert rev == "unknown" or len(rev.removesuffix("-dirty")) == 40
    monkeypatch.setenv("JAXPRE_GIT_REVISION", "b444c31 (copied tree)")
    assert train.git_revision() == "b444c31 (copied tree)"
    assert train.make_manifest(algo="ddpg")["git_revision"] == "b444c31 (copied tree)"


def _sparse_chunk(state):
    """Logs a return only in the first chunk, as ACER does for chunks where no episode ends."""
    new = {"x": state["x"] + 1.0}
    row = {"sim_steps": new["x"] * 10}
    return new, ({**row, "episode_return": 5.0} if float(new["x"]) == 1.0 else row)


def test_resume_keeps_the_rows_as_logged_and_the_bar_shows_the_last_return(tmp_path):
    kw = dict(state={"x": jnp.zeros(())}, chunk_fn=_sparse_chunk, run_dir=tmp_path,
              checkpoint_every=1, return_key="episode_return")  # fmt: skip
    _, rows = run_training(num_chunks=2, progress=False, **kw)
    assert "episode_return" not in rows[1]
    # resumed with the progress bar on: chunk 1's missing return reads back from log.csv as
    # "", which the bar must not take for the last return (it formats it as a number)
    _, rows2 = run_training(num_chunks=4, progress=True, **kw)
    assert [r["chunk"] for r in rows2] == [0, 1, 2, 3]
    assert rows2[0]["episode_return"] == 5.0
    assert all("episode_return" not in r for r in rows2[1:])
