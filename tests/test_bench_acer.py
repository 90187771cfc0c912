"""experiments/bench_acer.py: the --env-threads entries of a layout; the parts of an
iteration timed apart (jaxpre.drivers.acer.bench_parts), on a tiny config."""

from __future__ import annotations

import pytest

from tiny import TINY_ACER, load_experiment


def test_env_threads_split_the_cores_and_reject_bad_entries(monkeypatch):
    b = load_experiment("bench_acer")
    monkeypatch.setattr(b.os, "cpu_count", lambda: 16)
    assert [b.env_threads_for("split", p) for p in (1, 5, 8, 32)] == [16, 3, 2, 1]
    assert b.env_threads_for("0", 5) == 0 and b.env_threads_for("4", 5) == 4
    for bad in ("-1", "x", "1.5"):
        with pytest.raises(SystemExit, match="ints >= 0 or 'split'"):
            b.env_threads_for(bad, 5)


def test_bench_parts_times_each_part_and_sums_them_as_the_chunk_runs_them():
    from jaxpre.drivers import acer

    over = {k: v for k, v in TINY_ACER.items() if k not in ("num_envs", "env_threads", "fused_env")}
    r = acer.bench_parts(2, 3, env_threads=1, chunk_mode="xla-act", config_overrides=over)
    assert (r["num_envs"], r["rollout_len"], r["iterations"]) == (2, TINY_ACER["rollout_len"], 3)
    for k in ("act_ms", "on_policy_update_ms", "replay_update_ms", "replay_sample_ms", "chunk_ms"):
        assert r[k] > 0, k
    # a replay update samples a sequence and updates on it: it takes longer than sampling
    assert r["replay_update_ms"] > r["replay_sample_ms"]
    # the chunk's replay updates per iteration, measured: at most its Poisson mean's reach
    assert 0 <= r["replay_updates_per_iteration"] <= 4 * TINY_ACER["replay_ratio"]
    parts = (
        r["act_ms"]
        + r["on_policy_update_ms"]
        + (r["replay_updates_per_iteration"] * r["replay_update_ms"])
    )
    assert r["parts_ms"] == pytest.approx(parts)
    assert r["other_ms"] == pytest.approx(r["chunk_ms"] - parts)
    steps = TINY_ACER["rollout_len"] * 2
    assert r["chunk_ms"] == pytest.approx(steps / r["chunk_env_steps_per_s"] * 1e3)
    with pytest.raises(ValueError, match="chunk_mode must be one of"):
        acer.bench_parts(2, 1, chunk_mode="parts")
