"""experiments/carry_pieces.sh: a file split into pieces here is put together there, piece
by piece as back-to-back device calls carry them, and only when it is the same file."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "carry_pieces.sh"
MIB = 1 << 20

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _sh(cwd, *args, env=None):
    return subprocess.run(
        ["bash", str(SCRIPT), *args], cwd=cwd, capture_output=True, text=True, env=env
    )


def test_split_then_gather_over_three_calls(tmp_path):
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    subprocess.run(["git", "init", "-q", str(here)], check=True)
    big = tmp_path / "big_wheel-1.0-py3-none-any.whl"
    data = os.urandom(2 * MIB + 12345)
    big.write_bytes(data)
    r = _sh(here, "split", str(big), "1", "1")
    assert r.returncode == 0, r.stderr
    sizes = [(here / f".carry{i}" / "piece").stat().st_size for i in (1, 2, 3)]
    assert sizes == [MIB, MIB, 12345]
    assert "/.carry*/" in (here / ".git/info/exclude").read_text().split()
    # each call's copy of the tree holds only the piece it carried; /tmp keeps the rest
    keep = tmp_path / "kept"
    env = {**os.environ, "CARRY_KEEP": str(keep)}
    for i, missing in ((1, "2 3"), (2, "3")):
        there.mkdir(exist_ok=True)
        for d in there.glob(".carry*"):
            shutil.rmtree(d)
        shutil.copytree(here / f".carry{i}", there / f".carry{i}")
        r = _sh(there, "gather", "dest", env=env)
        assert r.returncode == 3 and f"pieces {missing} of 3 still to come" in r.stdout
        assert not (there / "dest" / big.name).exists()
    shutil.rmtree(there / ".carry2")
    shutil.copytree(here / ".carry3", there / ".carry3")
    r = _sh(there, "gather", "dest", env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (there / "dest" / big.name).read_bytes() == data
    # a piece that changed on the way: refused, nothing left behind
    (keep / f"{big.name}.2").write_bytes(b"x" * MIB)
    (there / "dest" / big.name).unlink()
    r = _sh(there, "gather", "dest", env=env)
    assert r.returncode == 4 and "sha256" in r.stderr
    assert not list((there / "dest").iterdir())


def test_split_refuses_pieces_that_already_hold_the_file(tmp_path):
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    small = tmp_path / "f.bin"
    small.write_bytes(b"y" * 100)
    r = _sh(tmp_path, "split", str(small), "1")
    assert r.returncode == 2 and "already hold all" in r.stderr
    assert _sh(tmp_path, "split", str(small)).returncode == 2
