"""``jaxpre train ddpg`` and ``jaxpre train acer``: their options (``TrainDDPG``,
``TrainACERArgs``), the settings they build (``ddpg_from_args``, ``acer_from_args``) and
their mains."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import tyro

from jaxpre.agents.acer import ACERConfig, ACERHyper, preset
from jaxpre.agents.cacer_config import CONFIG_PRESETS as CACER_PRESETS
from jaxpre.agents.cacer_config import QUICKSTART_HYPER, CACERConfig, CACERHyper
from jaxpre.agents.ddpg_config import CONFIG_PRESETS, PRESETS
from jaxpre.agents.ddpg_methods import check_method_needs, method_values, with_method_flags
from jaxpre.cli.args import _check_sets, apply_overrides, check_args
from jaxpre.demos import format as demo_format
from jaxpre.drivers.acer import check_atari_demos, save_acer_policy, train_acer
from jaxpre.drivers.cacer import save_cacer_policy, train_cacer
from jaxpre.drivers.ddpg import last_eval_return, save_ddpg_policy, train_ddpg
from jaxpre.envs import atari
from jaxpre.envs.brax import make_env
from jaxpre.envs.physics import DEFAULT_PHYSICS
from jaxpre.errors import POSITIVE, SIZE, ConfigError, UserError

# --------------------------------------------------------------------------------- ddpg


@dataclass
class TrainDDPG:
    """Train DDPG, with expert pretraining when --demos is given."""

    env: str = "halfcheetah"
    """Brax task: halfcheetah, hopper or walker2d."""
    backend: str = "mjx"
    """Brax backend, passed explicitly: mjx, generalized, positional or spring (all but mjx
    with --physics brax)."""
    physics: Literal["brax", "fast", "warp"] = DEFAULT_PHYSICS
    """Physics setting: 'brax' (Brax's MJX models as they are), 'fast' (per-task solver
    options, checked against MuJoCo C), 'warp' (MuJoCo Warp; CUDA GPU and jaxpre[warp])."""
    preset: Literal["paper", "gpu", "quickstart"] = "paper"
    """Static preset: 'paper' (2 envs, 1 update per step), 'gpu' (128 envs, 64 updates per
    step, the same ratio), 'quickstart' (small and short, for a CPU)."""
    hyper_preset: Literal["tuned", "paper", "lillicrap"] = "tuned"
    """'paper': actor lr 1e-3, critic 1e-4, critic L2 1e-2, as printed; 'lillicrap': the
    rates reversed, as in Lillicrap et al.; 'tuned' (default): Lillicrap's rates, no L2."""
    demos: str | None = None
    """Demonstration file (.npz from `jaxpre demos collect`). Without it: the DDPG baseline."""
    pretrain_updates: int | None = None
    """Training steps with the expert loss (default 30,000, the paper's)."""
    total_sim_steps: int | None = None
    """Run length in simulation steps (default: the preset's)."""
    seed: int = 0
    """Random seed."""
    run_dir: str | None = None
    """Output folder (log.csv, checkpoint.npz, manifest.json). Default runs/ddpg-ENV-...."""
    resume: bool = True
    """Continue from run_dir's checkpoint if there is one."""
    eval_every_steps: int | None = None
    """Simulation steps between evaluations of the deterministic policy, folded into
    training: the evaluation envs step in the training's physics calls, so they cost no
    sequential steps (default: the preset's, 10,000; 0 turns them off). Written to
    RUN_DIR/evals.csv at the snapshot's simulation step."""
    eval_every: int = 0
    """Also evaluate separately (eval_envs sequential episodes) every this many chunks and
    at the end; 0: never."""
    final_eval: bool = False
    """Evaluate the final actor once more, separately, from the folded evaluation's start
    states (evals.csv, kind 'final')."""
    save_policy: str | None = None
    """Also save the final actor here (a policy folder, as `jaxpre demos expert` does)."""
    keep: Literal["last", "best"] = "last"
    """With --save-policy: save the last actor, or the one of the best evaluation (folded or
    separate; a late collapse then keeps the policy from before it)."""
    set: tuple[str, ...] = ()
    """Overrides KEY=VALUE of DDPGConfig or DDPGHyper fields, e.g. --set num_envs=64 tau=0.005;
    method=NAME sets a demonstration method's fields (zhang-ma, bc, qfilter,
    qfilter-pretrain, ddpgfd, rlpd, none; README "Demonstration methods"), under any
    explicit --set of the same fields."""


def split_method(sets) -> tuple[str | None, tuple[str, ...]]:
    """``(method name or None, the other --set items)``."""
    method, rest = None, []
    for item in sets:
        if "=" in item and item.split("=", 1)[0].strip().replace("-", "_") == "method":
            method = item.split("=", 1)[1].strip()
            method_values(method)  # ConfigError listing the known methods
        else:
            rest.append(item)
    return method, tuple(rest)


def hyper_point(hyper, method: str | None = None) -> dict:
    """``hyper``'s fields as a mapping, with the method's name (for ``check_method_needs``)."""
    pt = {f.name: float(getattr(hyper, f.name)) for f in dataclasses.fields(hyper)}
    return {**pt, "method": method} if method else pt


def ddpg_from_args(a: TrainDDPG):
    config = dataclasses.replace(
        CONFIG_PRESETS[a.preset], env=a.env, backend=a.backend, physics=a.physics
    )
    hyper = PRESETS[a.hyper_preset]
    if a.preset == "quickstart":
        hyper = hyper.replace(pretrain_updates=2_000.0)
    method, sets = split_method(a.set)
    if method is not None:
        hyper = hyper.replace(**method_values(method))
    _check_sets(sets, config, hyper)
    config = apply_overrides(config, sets)
    hyper = apply_overrides(hyper, sets)
    if a.total_sim_steps is not None:
        config = dataclasses.replace(config, total_sim_steps=a.total_sim_steps)
    if a.eval_every_steps is not None:
        config = dataclasses.replace(config, eval_every_steps=a.eval_every_steps)
    if a.pretrain_updates is not None:
        hyper = hyper.replace(pretrain_updates=float(a.pretrain_updates))
    # the static flags the method's values need (demonstration transitions, segments after
    # pretraining)
    config = with_method_flags(config, [hyper_point(hyper)])
    return config, hyper.validate()


def _keep_best(a, evaluates: bool, hint: str) -> dict | None:
    """``--keep``: a dict for the driver to fill with the best evaluation's actor, or None
    (``--keep last``); clear errors where there is nothing to keep or nothing evaluated."""
    if a.keep == "last":
        return None
    if not a.save_policy:
        raise UserError("--keep best chooses the actor --save-policy writes: give --save-policy")
    if not evaluates:
        raise UserError(f"--keep best needs evaluations: {hint}")
    return {}


def train_ddpg_main(argv):
    a = tyro.cli(TrainDDPG, args=argv, prog="jaxpre train ddpg")
    config, hyper = ddpg_from_args(a)
    d = None
    if a.demos:
        env = make_env(config.env, backend=config.backend, physics=config.physics)
        d = demo_format.load(a.demos, env=env, segment_length=config.demo_segment_length)
    check_method_needs(config, [hyper_point(hyper, split_method(a.set)[0])], d)
    best = _keep_best(
        a, bool(config.eval_slots or a.eval_every), "--eval-every-steps or --eval-every > 0"
    )
    run_dir = a.run_dir or f"runs/ddpg-{a.env}-s{a.seed}" + ("-demos" if d is not None else "")
    evals: list = []
    state, rows = train_ddpg(
        config,
        hyper,
        seed=a.seed,
        demos=d,
        run_dir=run_dir,
        resume=a.resume,
        eval_every=a.eval_every,
        final_eval=a.final_eval,
        evals=evals,
        best=best,
    )
    if a.save_policy:
        save_ddpg_policy(
            a.save_policy, state, config, rows, extra={"run_dir": run_dir}, evals=evals,
            best=best,
        )  # fmt: skip
    last = last_eval_return(rows, evals)
    print(
        f"done: {rows[-1]['sim_steps']:,} simulation steps, {len(evals)} evaluations, last "
        f"eval return {float('nan') if last is None else last:.1f}; logs in {run_dir}"
    )


# --------------------------------------------------------------------------------- acer

QUICKSTART = dict(num_envs=4, replay_frames_per_env=1000, total_frames=200_000)


@dataclasses.dataclass
class TrainACERArgs:
    """Train ACER: on an Atari game (--game, discrete) or a Brax/MJX task (--env, continuous
    ACER with a Gaussian policy and an SDN critic), with expert pretraining when --demos is
    given. Exactly one of --game and --env."""

    game: str | None = None
    """Atari game (discrete ACER): airraid, breakout, carnival, crazyclimber or gopher."""
    env: str | None = None
    """Brax task (continuous ACER): halfcheetah, hopper or walker2d."""
    physics: Literal["brax", "fast", "warp"] = DEFAULT_PHYSICS
    """--env only: the physics setting, as for `train ddpg`."""
    total_sim_steps: int | None = None
    """--env only: run length in simulation steps (default: the preset's)."""
    preset: str = "paper"
    """--game: 'paper' (16 envs, 5000 frames of replay per env, 10M frames), 'authors' (the
    authors' released run: entropy 0.01, 50,000 frames per env, expert terms x 0.5 with a mean
    X; README "Presets") or 'quickstart' (4 envs, 1000 frames per env, 200k frames: a CPU
    smoke run). --env: 'paper' (8 envs, 50-step rollouts), 'quickstart' (4 envs, 20-step
    rollouts, 60k steps) or 'gpu' (128 envs)."""
    demos: str | None = None
    """Demonstration .npz (from `jaxpre demos atari`). Without it: the ACER baseline."""
    pretrain_updates: int | None = None
    """Updates with the expert loss (default 30,000)."""
    total_frames: int | None = None
    """Run length in emulator frames (default: the preset's)."""
    seed: int = 0
    """Random seed."""
    run_dir: str | None = None
    """Output folder (log.csv, checkpoint.npz, manifest.json). Default runs/acer-GAME-...."""
    resume: bool = True
    """Continue from run_dir's checkpoint if there is one."""
    host_env: bool = False
    """Act with the host loop instead of ALE's .xla() inside a jitted scan (the default)."""
    iterations_per_chunk: int = 50
    """Iterations per log row."""
    checkpoint_every: int = 10
    """Chunks between checkpoints (a checkpoint holds the whole replay)."""
    save_policy: str | None = None
    """Also save the final network here (a policy folder: for `jaxpre demos atari` with
    --game, `jaxpre demos collect` with --env)."""
    keep: Literal["last", "best"] = "last"
    """--env only, with --save-policy: save the last policy, or the one of the best folded
    evaluation."""
    max_minutes: float | None = None
    """Stop (checkpoint, save the policy) after the first chunk that ends this many minutes
    in; rerun the same command to resume."""
    set: tuple[str, ...] = ()
    """Overrides KEY=VALUE of ACERConfig / ACERHyper fields, e.g. --set num_envs=8 lr=1e-4."""


def acer_from_args(a: TrainACERArgs) -> tuple[ACERConfig, ACERHyper]:
    if a.preset not in ("paper", "authors", "quickstart"):
        raise ConfigError(f"--preset must be 'paper', 'authors' or 'quickstart', got {a.preset!r}")
    check_args(
        {"iterations_per_chunk": a.iterations_per_chunk, "checkpoint_every": a.checkpoint_every,
         "max_minutes": a.max_minutes},
        {"iterations_per_chunk": SIZE, "checkpoint_every": SIZE, "max_minutes": POSITIVE},
    )  # fmt: skip
    if a.preset == "quickstart":
        config, hyper = preset(a.game, **QUICKSTART)
    else:
        config, hyper = preset(a.game, a.preset)
    _check_sets(a.set, config, hyper)
    config = apply_overrides(config, a.set)
    hyper = apply_overrides(hyper, a.set)
    if a.total_frames is not None:
        config = dataclasses.replace(config, total_frames=a.total_frames)
    if a.host_env:
        config = dataclasses.replace(config, fused_env=False)
    if a.pretrain_updates is not None:
        hyper = hyper.replace(pretrain_updates=int(a.pretrain_updates))
    return config, hyper.validate()


def cacer_from_args(a: TrainACERArgs) -> tuple[CACERConfig, CACERHyper]:
    if a.preset not in CACER_PRESETS:
        raise ConfigError(
            f"--preset must be one of {sorted(CACER_PRESETS)} with --env, got {a.preset!r}"
        )
    config = dataclasses.replace(CACER_PRESETS[a.preset], env=a.env, physics=a.physics)
    hyper = QUICKSTART_HYPER if a.preset == "quickstart" else CACERHyper()
    _check_sets(a.set, config, hyper)
    config = apply_overrides(config, a.set)
    hyper = apply_overrides(hyper, a.set)
    if a.total_sim_steps is not None:
        config = dataclasses.replace(config, total_sim_steps=a.total_sim_steps)
    if a.pretrain_updates is not None:
        hyper = hyper.replace(pretrain_updates=float(a.pretrain_updates))
    return config, hyper.validate()


def train_cacer_main(a: TrainACERArgs):
    config, hyper = cacer_from_args(a)
    # an unknown task (or a physics the backend lacks) fails here, in one line
    make_env(config.env, backend=config.backend, physics=config.physics)
    d = None
    if a.demos:
        env = make_env(config.env, backend=config.backend, physics=config.physics)
        d = demo_format.load(a.demos, env=env, segment_length=config.demo_segment_length)
    best = _keep_best(a, bool(config.eval_slots), "--set eval_every_steps=N with N > 0")
    run_dir = a.run_dir or f"runs/acer-{a.env}-s{a.seed}" + ("-demos" if d is not None else "")
    evals: list = []
    state, rows = train_cacer(
        config, hyper, seed=a.seed, demos=d, run_dir=run_dir, resume=a.resume, evals=evals,
        best=best,
    )  # fmt: skip
    if a.save_policy:
        save_cacer_policy(
            a.save_policy, state, config, rows, extra={"run_dir": run_dir}, evals=evals,
            best=best,
        )  # fmt: skip
    last = last_eval_return(rows, evals)
    print(
        f"done: {rows[-1]['sim_steps']:,} simulation steps, {len(evals)} evaluations, last "
        f"eval return {float('nan') if last is None else last:.1f}; logs in {run_dir}"
    )


def train_acer_main(argv):
    """``jaxpre train acer ...``"""
    a = tyro.cli(TrainACERArgs, args=list(argv), prog="jaxpre train acer")
    if (a.game is None) == (a.env is None):
        raise UserError(
            "train acer: give exactly one of --game (Atari, discrete ACER) and --env (Brax, "
            f"continuous ACER), got {'both' if a.game else 'neither'}"
        )
    if a.env is not None:
        return train_cacer_main(a)
    if a.keep != "last":
        raise UserError("--keep best is for --env runs (discrete ACER saves its last network)")
    config, hyper = acer_from_args(a)
    d = None
    if a.demos:
        d = demo_format.load(a.demos, segment_length=config.demo_len)
        check_atari_demos(d, config, a.demos)
    run_dir = a.run_dir or f"runs/acer-{config.game}-s{a.seed}" + ("-demos" if d else "")
    carry, rows = train_acer(
        config,
        hyper,
        seed=a.seed,
        demos=d,
        run_dir=run_dir,
        iterations_per_chunk=a.iterations_per_chunk,
        checkpoint_every=a.checkpoint_every,
        resume=a.resume,
        max_wall_s=None if a.max_minutes is None else 60.0 * a.max_minutes,
    )
    if a.save_policy:
        last = next((r["episode_return"] for r in reversed(rows) if r.get("episode_return")), None)
        save_acer_policy(
            a.save_policy,
            carry.state.params,
            config,
            atari.num_actions(config.game),
            extra={"final_episode_return": last, "frames": rows[-1]["frames"], "run": run_dir},
        )
    ret = next((r["episode_return"] for r in reversed(rows) if r.get("episode_return")), None)
    print(f"done: {rows[-1]['frames']:,} frames, last episode return {ret}; logs in {run_dir}")
