"""experiments/gpu_acer_experts.sh: which runs `train` starts, with one seed or several, and
where each one's logs, policy and demonstrations go (python replaced by a stub that records
its arguments)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "gpu_acer_experts.sh"

STUB = """#!/usr/bin/env bash
# records `-m jaxpre.cli train|demos ...` and makes the files the real commands would
echo "$*" >> "$CALLS"
args=("$@")
for ((i = 0; i < ${#args[@]}; i++)); do
  case "${args[i]}" in
    --run-dir) mkdir -p "${args[i + 1]}" ;;
    --out) : > "${args[i + 1]}" ;;
  esac
done
"""


def _train(tmp_path, *games, seeds=None):
    stub = tmp_path / "py"
    stub.write_text(STUB)
    stub.chmod(0o755)
    calls = tmp_path / "calls.txt"
    env = {**os.environ, "PY": str(stub), "CALLS": str(calls)}
    env.pop("SEEDS", None)
    if seeds is not None:
        env["SEEDS"] = seeds
    out, pol = tmp_path / "out", tmp_path / "pol"
    p = subprocess.run(
        ["bash", str(SCRIPT), "train", str(out), str(pol), "15", *games],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    lines = sorted(calls.read_text().splitlines()) if calls.exists() else []
    return p, out, pol, lines


def _arg(line: str, flag: str) -> str:
    words = line.split()
    return words[words.index(flag) + 1]


def test_one_seed_keeps_the_game_folders(tmp_path):
    p, out, pol, lines = _train(tmp_path, "breakout", "gopher")
    assert p.returncode == 0, p.stderr
    train = [x for x in lines if " train acer " in x]
    demos = [x for x in lines if " demos atari " in x]
    assert len(train) == 2 and len(demos) == 2
    assert {_arg(x, "--run-dir") for x in train} == {f"{out}/breakout", f"{out}/gopher"}
    assert {_arg(x, "--seed") for x in train} == {"0"}
    assert {_arg(x, "--out") for x in demos} == {
        f"{out}/breakout/breakout.npz", f"{out}/gopher/gopher.npz"
    }  # fmt: skip
    assert {_arg(x, "--policy") for x in demos} == {f"{pol}/breakout", f"{pol}/gopher"}
    assert "breakout: demos exit status 0" in p.stdout


def test_several_seeds_run_side_by_side_into_their_own_folders(tmp_path):
    p, out, pol, lines = _train(tmp_path, "gopher", seeds="0 3 7")
    assert p.returncode == 0, p.stderr
    train = [x for x in lines if " train acer " in x]
    assert sorted(
        (_arg(x, "--seed"), _arg(x, "--run-dir"), _arg(x, "--save-policy")) for x in train
    ) == [  # fmt: skip
        (s, f"{out}/gopher-s{s}", f"{pol}/gopher-s{s}") for s in ("0", "3", "7")
    ]
    demos = sorted(_arg(x, "--out") for x in lines if " demos atari " in x)
    assert demos == [f"{out}/gopher-s{s}/gopher.npz" for s in ("0", "3", "7")]
    for s in ("0", "3", "7"):
        assert (out / f"gopher-s{s}.train.log").exists()
        assert f"gopher-s{s}: train exit status 0" in p.stdout


def test_bad_seeds_and_no_game_are_refused_before_any_run(tmp_path):
    for seeds in ("1 x", "-1", "", "2 1 2"):
        p, _, _, lines = _train(tmp_path, "gopher", seeds=seeds)
        assert p.returncode == 2 and lines == [], (seeds, p.stderr)
        assert "gpu_acer_experts:" in p.stderr
    p, _, _, lines = _train(tmp_path)
    assert p.returncode == 2 and "name at least one game" in p.stderr and lines == []
