"""The ``jaxpre`` command: train, demos, sweep, plot and bench.

    jaxpre train ddpg --env halfcheetah [--demos FILE] [--pretrain-updates N] ...
    jaxpre train acer --env breakout [--demos FILE] ...
    jaxpre demos expert --algo ddpg --env hopper ...
    jaxpre demos collect --policy DIR --env hopper --episodes 10 ...
    jaxpre sweep ddpg --env halfcheetah --seeds 8 --grid lambda_q=0,1 ...
    jaxpre sweep acer --env hopper --seeds 4 --grid pretrain_updates=0,9000 ...
    jaxpre plot RUN_DIR [RUN_DIR ...] --out FILE.png

Every subcommand has ``--help``. One module per command group (``train``, ``demos``,
``sweep``, ``plot``, ``bench``), the shared ``--set`` handling in ``args``; this module
dispatches (``main``, the console script) and turns user errors into one line.
"""

from __future__ import annotations

import importlib
import sys
import typing

from jaxpre.errors import JaxpreError, UserError, one_line


def _lazy(module: str, fn: str):
    """A command that imports its module when it runs, so that ``jaxpre --help`` and each
    command load only what they use."""

    def run(argv):
        return getattr(importlib.import_module(module), fn)(argv)

    return run


COMMANDS = {
    ("train", "ddpg"): _lazy("jaxpre.cli.train", "train_ddpg_main"),
    ("demos", "expert"): _lazy("jaxpre.cli.demos", "demos_expert_main"),
    ("demos", "collect"): _lazy("jaxpre.cli.demos", "demos_collect_main"),
    ("train", "acer"): _lazy("jaxpre.cli.train", "train_acer_main"),
    ("demos", "atari"): _lazy("jaxpre.cli.demos", "demos_atari_main"),
    ("sweep", "ddpg"): _lazy("jaxpre.cli.sweep", "sweep_ddpg_main"),
    ("sweep", "acer"): _lazy("jaxpre.cli.sweep", "sweep_acer_main"),
    ("bench", "acer"): _lazy("jaxpre.cli.bench", "bench_acer_main"),
}
_PLOT = _lazy("jaxpre.cli.plot", "plot_main")


def usage() -> str:
    lines = ["usage: jaxpre COMMAND [SUBCOMMAND] [--help]", "", "commands:"]
    for a, b in COMMANDS:
        lines.append(f"  jaxpre {a} {b}")
    lines.append("  jaxpre plot RUN_DIR [RUN_DIR ...] --out FILE.png")
    return "\n".join(lines)


def _dispatch(argv: list[str]) -> None:
    if argv[0] == "plot":
        _PLOT(argv[1:])
        return
    if len(argv) < 2 or (argv[0], argv[1]) not in COMMANDS:
        raise UserError(
            f"unknown command {' '.join(argv[:2])!r}; 'jaxpre --help' lists the commands"
        )
    COMMANDS[(argv[0], argv[1])](argv[2:])


def main(argv: typing.Sequence[str] | None = None) -> None:
    """The console script. Returns None: the entry point passes the return value to
    ``sys.exit``, which would print a returned object and exit with status 1.

    A user error (``jaxpre.errors.JaxpreError``, or an ``OSError`` about a named file) is
    printed as one line ``jaxpre: error: ...`` on stderr, and the process exits with status
    2 (3 for a run stopped by NaN or inf). Any other exception is a bug: its traceback shows.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage())
        return
    try:
        _dispatch(argv)
    except JaxpreError as e:
        _fail(e, e.exit_code)
    except OSError as e:
        if e.filename is None:
            raise
        _fail(e, 2)


def _fail(e: BaseException, code: int) -> typing.NoReturn:
    sys.stdout.flush()
    print(f"jaxpre: error: {one_line(e)}", file=sys.stderr, flush=True)
    raise SystemExit(code) from None
