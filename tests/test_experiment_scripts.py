"""The experiment scripts without an argparse of their own answer --help, and refuse
arguments they do not know, before any work starts (quickstart once trained into a
folder named '--help')."""

import runpy
import sys
from pathlib import Path

import pytest

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def _run(script: str, argv: list[str], monkeypatch) -> SystemExit:
    monkeypatch.setattr(sys, "argv", [script, *argv])
    monkeypatch.syspath_prepend(str(EXPERIMENTS.parent))  # cacer_cpu imports experiments.*
    with pytest.raises(SystemExit) as e:
        runpy.run_path(str(EXPERIMENTS / script), run_name="__main__")
    return e.value


@pytest.mark.parametrize("script", ["quickstart.py", "cacer_cpu.py", "gpu_ddpg.py",
                                    "plot_deferred.py"])  # fmt: skip
def test_help_exits_cleanly(script, monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)
    e = _run(script, ["--help"], monkeypatch)
    out = capsys.readouterr().out
    assert e.code == 0, out
    assert "usage" in out.lower() or "python experiments/" in out
    assert list(tmp_path.iterdir()) == [], "--help must not write anything"


@pytest.mark.parametrize(
    "script, argv, message",
    [
        ("quickstart.py", ["--bogus"], "unrecognized arguments"),
        ("cacer_cpu.py", ["out", "0"], "TOTAL_SIM_STEPS must be >= 1"),
        ("cacer_cpu.py", ["out", "many"], "invalid int value"),
        ("gpu_ddpg.py", ["expert"], "unknown job 'expert'"),
        ("plot_deferred.py", ["fig3", "x"], "usage: plot_deferred.py"),
        ("plot_deferred.py", ["fig2"], "usage: plot_deferred.py"),
    ],
)
def test_bad_arguments_are_refused(script, argv, message, monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)
    e = _run(script, argv, monkeypatch)
    err = capsys.readouterr().err + (e.code if isinstance(e.code, str) else "")
    assert e.code != 0 and message in err
    assert list(tmp_path.iterdir()) == []
