"""``jaxpre sweep ddpg`` and ``jaxpre sweep acer``: a vmapped grid of hyperparameters x seeds
(``jaxpre.sweep.run_sweep``) of DDPG, or of continuous ACER on a Brax task."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import tyro

from jaxpre.agents.cacer_config import CACERHyper
from jaxpre.agents.ddpg_config import DDPGHyper
from jaxpre.cli.args import check_args
from jaxpre.cli.train import TrainACERArgs, TrainDDPG, cacer_from_args, ddpg_from_args
from jaxpre.demos import format as demo_format
from jaxpre.envs.brax import make_env
from jaxpre.envs.physics import DEFAULT_PHYSICS
from jaxpre.errors import COUNT, POSITIVE, SIZE, ConfigError, NonFiniteError
from jaxpre.sweep import SweepResult, check_grid, load_grid_file, parse_grid, run_sweep


# The arguments are three dataclasses, so that `--help` lists them in a reader's order:
# the task, the agent's presets, then the sweep's options. A dataclass lists its fields in
# reverse MRO order: SweepDDPG's MRO is (SweepDDPG, _Sweep, _DDPGPresets, _Task), so
# _Task's fields come first, then the presets, then the sweep's.
@dataclass
class _Task:
    env: str = "halfcheetah"
    """Brax task: halfcheetah, hopper or walker2d."""
    physics: Literal["brax", "fast", "warp"] = DEFAULT_PHYSICS
    """Physics setting (see `jaxpre train ddpg --help`)."""


@dataclass
class _Sweep(_Task):
    """The arguments both agents' sweeps take."""

    demos: str | None = None
    """Demonstration file; without it pretraining is off in every grid point."""
    seeds: int = 8
    """Seeds per grid point (0..seeds-1)."""
    grid: tuple[str, ...] = ()
    """Axes KEY=V1,V2,... of the traced hyperparameters, e.g. --grid pretrain_updates=0,30000."""
    grid_file: str | None = None
    """A JSON or TOML file {KEY: [values]} (or under 'grid'); merged with --grid."""
    total_sim_steps: int | None = None
    """Run length in simulation steps (default: the preset's)."""
    pretrain_updates: int | None = None
    """Base value of pretrain_updates (a grid axis overrides it)."""
    set: tuple[str, ...] = ()
    """Overrides KEY=VALUE of the config / hyperparameter fields (static ones: here, not in
    --grid)."""
    out: str | None = None
    """Output folder (curves.csv, evals.csv, summary.csv, PNGs, manifest.json). Default
    runs/sweep-ENV (DDPG) or runs/sweep-acer-ENV."""
    chunk: int | None = None
    """Runs trained at once (pieces run one after another); default all."""
    eval_every_steps: int | None = None
    """Simulation steps between evaluations, folded into training (no wall time; default
    the preset's; 0 turns them off)."""
    eval_every: int = 0
    """Also evaluate separately (eval_envs sequential episodes) every this many chunks and
    at the end; 0: never."""
    final_eval: bool = False
    """Evaluate each final policy once more, separately, from the folded evaluation's start
    states (evals.csv, kind 'final'; summary columns final_eval_*)."""
    target: float | None = None
    """Return for 'steps to target' (default: the median final return of all runs)."""
    memory_gb: float | None = None
    """Memory per device to plan for (default: the device's limit, or host RAM on CPU)."""
    checkpoint_every: int = 25
    """Checkpoint the batched state every this many chunks (0: never). The replay buffers
    make it large: about runs x replay capacity x bytes per transition (172 on halfcheetah
    for DDPG); 189 MB per halfcheetah DDPG run at the 'gpu' preset, 1.5 GB for 8 runs."""
    resume: bool = False
    """Continue a cut sweep from the checkpoint in --out (same settings only)."""
    progress: bool = True
    """Show a progress bar over chunks."""


@dataclass
class _DDPGPresets(_Task):
    backend: str = "mjx"
    """Brax backend, passed explicitly (all but mjx with --physics brax)."""
    preset: Literal["paper", "gpu", "quickstart"] = "paper"
    """Static preset (see `jaxpre train ddpg --help`)."""
    hyper_preset: Literal["tuned", "paper", "lillicrap"] = "tuned"
    """Base DDPGHyper preset (see `jaxpre train ddpg --help`); grid axes override it."""


@dataclass
class _ACERPresets(_Task):
    preset: Literal["paper", "gpu", "quickstart"] = "paper"
    """Static preset (see `jaxpre train acer --help`, --env)."""


@dataclass
class SweepDDPG(_Sweep, _DDPGPresets):
    """Sweep DDPG over a grid of traced hyperparameters x seeds, as one vmapped program."""


@dataclass
class SweepACER(_Sweep, _ACERPresets):
    """Sweep continuous ACER (Gaussian policy, SDN critic) on a Brax task over a grid of
    traced CACERHyper fields x seeds, as one vmapped program."""


def _grid(a: _Sweep, hyper: type) -> dict[str, list[float]]:
    """--grid-file and --grid merged, checked against ``hyper``'s fields."""
    grid: dict[str, list[float]] = {}
    if a.grid_file:
        grid.update(load_grid_file(a.grid_file, hyper))
    for k, v in parse_grid(a.grid, hyper).items():
        if k in grid:
            raise ConfigError(f"grid key {k!r} is in both --grid-file and --grid")
        grid[k] = v
    return grid


def sweep_from_args(a: SweepDDPG):
    """``(config, base_hyper, grid)`` from parsed arguments (uses ``ddpg_from_args``)."""
    grid = _grid(a, DDPGHyper)
    t = TrainDDPG(
        env=a.env,
        backend=a.backend,
        physics=a.physics,
        preset=a.preset,
        hyper_preset=a.hyper_preset,
        demos=a.demos,
        pretrain_updates=a.pretrain_updates,
        total_sim_steps=a.total_sim_steps,
        eval_every_steps=a.eval_every_steps,
        set=a.set,
    )
    config, hyper = ddpg_from_args(t)
    return config, hyper, check_grid(grid)


def sweep_acer_from_args(a: SweepACER):
    """``(config, base_hyper, grid)`` of a continuous-ACER sweep (uses ``cacer_from_args``)."""
    grid = _grid(a, CACERHyper)
    t = TrainACERArgs(
        env=a.env,
        physics=a.physics,
        preset=a.preset,
        total_sim_steps=a.total_sim_steps,
        pretrain_updates=a.pretrain_updates,
        set=a.set,
    )
    config, hyper = cacer_from_args(t)
    if a.eval_every_steps is not None:
        config = dataclasses.replace(config, eval_every_steps=a.eval_every_steps)
    return config, hyper, check_grid(grid, CACERHyper)


def _run(a: _Sweep, config, hyper, grid, default_out: str) -> SweepResult:
    check_args(
        {
            "seeds": a.seeds,
            "chunk": a.chunk,
            "eval_every": a.eval_every,
            "checkpoint_every": a.checkpoint_every,
            "memory_gb": a.memory_gb,
        },
        {
            "seeds": SIZE,
            "chunk": SIZE,
            "eval_every": COUNT,
            "checkpoint_every": COUNT,
            "memory_gb": POSITIVE,
        },
    )
    d = None
    if a.demos:
        env = make_env(config.env, backend=config.backend, physics=config.physics)
        d = demo_format.load(a.demos, env=env, segment_length=config.demo_segment_length)
    out = a.out or default_out + ("-demos" if d is not None else "")
    res = run_sweep(
        config,
        hyper,
        grid,
        a.seeds,
        demos=d,
        out_dir=out,
        chunk=a.chunk,
        eval_every=a.eval_every,
        final_eval=a.final_eval,
        progress=a.progress,
        target=a.target,
        memory_gb=a.memory_gb,
        checkpoint_every=a.checkpoint_every,
        resume=a.resume,
        print_table=True,
    )
    if res.diverged.size and np.all(res.diverged != ""):
        raise NonFiniteError(
            f"every run of the sweep diverged ({res.diverged.size} runs; point 0 seed "
            f"{res.seeds[0]}: {res.diverged.flat[0]}); the 'diverged' column of "
            f"{out}/summary.csv names each"
        )
    return res


def sweep_ddpg_main(argv: Sequence[str] | None = None) -> SweepResult:
    a = tyro.cli(
        SweepDDPG, args=list(sys.argv[1:] if argv is None else argv), prog="jaxpre sweep ddpg"
    )
    config, hyper, grid = sweep_from_args(a)
    return _run(a, config, hyper, grid, f"runs/sweep-{a.env}")


def sweep_acer_main(argv: Sequence[str] | None = None) -> SweepResult:
    a = tyro.cli(
        SweepACER, args=list(sys.argv[1:] if argv is None else argv), prog="jaxpre sweep acer"
    )
    config, hyper, grid = sweep_acer_from_args(a)
    # an unknown task (or a physics the backend lacks) fails here, in one line
    make_env(config.env, backend=config.backend, physics=config.physics)
    return _run(a, config, hyper, grid, f"runs/sweep-acer-{a.env}")
