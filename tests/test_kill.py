"""A real kill: a DDPG run in a subprocess is SIGKILLed after some chunks are checkpointed,
restarted with the same --run-dir, and ends bit for bit where an uninterrupted run ends,
with no half-written file on the way."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxpre import cli

from tiny import TOY_DDPG, tiny_sets

ROOT = Path(__file__).resolve().parent.parent
CHUNKS = 40  # of 100 simulation steps, about 0.06 s each on a 2-core CPU
WALL = ("wall_s", "steps_per_s")  # wall-clock columns, different in every run


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    header = path.read_text().splitlines()[0].split(",")
    assert all(len(r) == len(header) and None not in r.values() for r in rows), "torn row"
    return rows


def _leaves(path: Path) -> tuple[dict, dict[str, bytes]]:
    with np.load(path) as z:  # reads every member: a torn archive raises here
        meta = json.loads(bytes(z["meta_json"]).decode())
        return meta, {k: z[k].tobytes() + str(z[k].dtype).encode() for k in z.files}


def _check_parses(run: Path) -> int:
    """Every file of the run folder parses; returns the checkpoint's chunk count."""
    json.loads((run / "manifest.json").read_text())
    _rows(run / "evals.csv")  # the folded evaluation's rows
    rows = _rows(run / "log.csv")
    meta, _ = _leaves(run / "checkpoint.npz")
    assert len(rows) >= meta["chunks_done"]
    return meta["chunks_done"]


def test_sigkill_and_restart_end_bit_equal_to_a_straight_run(tmp_path):
    # the physics-free 'toy' env: this test compiles its programs in three processes
    steps = CHUNKS * TOY_DDPG.sim_steps_per_chunk
    cfg = dataclasses.replace(TOY_DDPG, total_sim_steps=steps)
    args = ["train", "ddpg", "--set", *tiny_sets(cfg), "--eval-every", "3"]
    straight = tmp_path / "straight"
    cli.main([*args, "--run-dir", str(straight)])  # in-process; fills the compile cache

    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        JAX_COMPILATION_CACHE_DIR=jax.config.jax_compilation_cache_dir,
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="1",
        PYTHONPATH=str(ROOT),
    )
    run = tmp_path / "killed"
    cmd = [sys.executable, "-m", "jaxpre.cli", *args, "--run-dir", str(run)]
    with open(tmp_path / "first.err", "w") as err:
        p = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=err)
        deadline = time.monotonic() + 120
        while p.poll() is None and time.monotonic() < deadline:
            if (run / "log.csv").exists() and len(_rows(run / "log.csv")) >= 3:
                break
            time.sleep(0.02)
        os.kill(p.pid, signal.SIGKILL)
        p.wait()
    assert p.returncode == -signal.SIGKILL, (tmp_path / "first.err").read_text()
    done = _check_parses(run)
    assert 2 <= done < CHUNKS  # killed mid-run, after some checkpoints
    # what a kill inside atomic_write leaves behind, were it to land there
    (run / ".checkpoint.npz.x1y2z3.tmp").write_bytes(b"PK\x03\x04 half a checkpoint")
    (run / ".evals.csv.q7w8e9.tmp").write_text("sim_steps,eval_return\n52,")

    again = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert json.loads((run / "manifest.json").read_text())["resumed_from_chunk"] == done
    files = ["checkpoint.npz", "evals.csv", "log.csv", "manifest.json"]
    assert sorted(x.name for x in run.iterdir()) == files
    assert _check_parses(run) == CHUNKS

    meta_a, leaves_a = _leaves(straight / "checkpoint.npz")
    meta_b, leaves_b = _leaves(run / "checkpoint.npz")
    assert meta_a == meta_b and leaves_a.keys() == leaves_b.keys()
    diff = [k for k in leaves_a if leaves_a[k] != leaves_b[k]]
    assert not diff, f"checkpoint leaves differ: {diff}"
    rows_a, rows_b = _rows(straight / "log.csv"), _rows(run / "log.csv")
    assert len(rows_a) == len(rows_b) == CHUNKS
    for a, b in zip(rows_a, rows_b, strict=True):
        assert {k: v for k, v in a.items() if k not in WALL} == {
            k: v for k, v in b.items() if k not in WALL
        }
    # the evaluations too, the folded ones of slots that were mid-episode at the kill included
    evals_a, evals_b = _rows(straight / "evals.csv"), _rows(run / "evals.csv")
    assert len(evals_a) > CHUNKS and evals_a == evals_b
