"""experiments/bench_acer.py: the --env-threads entries of a layout."""

from __future__ import annotations

import pytest

from tiny import load_experiment


def test_env_threads_split_the_cores_and_reject_bad_entries(monkeypatch):
    b = load_experiment("bench_acer")
    monkeypatch.setattr(b.os, "cpu_count", lambda: 16)
    assert [b.env_threads_for("split", p) for p in (1, 5, 8, 32)] == [16, 3, 2, 1]
    assert b.env_threads_for("0", 5) == 0 and b.env_threads_for("4", 5) == 4
    for bad in ("-1", "x", "1.5"):
        with pytest.raises(SystemExit, match="ints >= 0 or 'split'"):
            b.env_threads_for(bad, 5)
