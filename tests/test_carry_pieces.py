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
    assert (here / ".git/info/exclude").read_text().split().count("/.carry*/") == 1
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
    sum_ = (here / ".carry1" / "PIECE").read_text().split()[1]
    (keep / f"{sum_}.2").write_bytes(b"x" * MIB)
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


def test_gather_by_name_and_by_split(tmp_path):
    """Another file's pieces still to come do not hold up the one asked for, and the pieces
    of an older split of the same name never mix into the new one."""
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    subprocess.run(["git", "init", "-q", str(here)], check=True)
    env = {**os.environ, "CARRY_KEEP": str(tmp_path / "kept")}

    def carry(i):
        for d in there.glob(".carry*"):
            shutil.rmtree(d)
        shutil.copytree(here / f".carry{i}", there / f".carry{i}")
        return _sh(there, "gather", "dest", *names, env=env)

    other, f = tmp_path / "other.bin", tmp_path / "f.bin"
    other.write_bytes(os.urandom(MIB + 1))
    assert _sh(here, "split", str(other), "1").returncode == 0
    names = []
    assert carry(1).returncode == 3  # other.bin: piece 2 still to come
    old, new = os.urandom(MIB + 7), os.urandom(MIB + 9)
    f.write_bytes(old)
    assert _sh(here, "split", str(f), "1").returncode == 0
    assert carry(1).returncode == 3
    f.write_bytes(new)  # split again before its last piece came: a new file
    assert _sh(here, "split", str(f), "1").returncode == 0
    assert (here / ".git/info/exclude").read_text().split().count("/.carry*/") == 1
    names = ["f.bin"]
    r = carry(2)  # the new split's second piece; the old one's first must not be used
    assert r.returncode == 3 and "pieces 1 of 2 still to come" in r.stdout
    r = carry(1)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (there / "dest" / "f.bin").read_bytes() == new
    names = []  # every name: other.bin is still short
    assert carry(1).returncode == 3
    assert _sh(there, "gather", "dest", "nothing.bin", env=env).returncode == 3
    r = _sh(here, "split", str(f), "0.5")
    assert r.returncode == 2 and "whole MiB" in r.stderr
