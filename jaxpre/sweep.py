"""Hyperparameter x seed sweeps of DDPG (or of continuous ACER) as ONE vmapped training
program.

    jaxpre sweep ddpg --env halfcheetah --seeds 8 --demos data/demos/halfcheetah.npz \\
        --grid lambda_q=0,0.5,1 lambda_pi=0,1 pretrain_updates=0,30000 --out runs/sweep

Continuous ACER sweeps the same way from the library: ``run_sweep`` with a ``CACERConfig``
and a ``CACERHyper`` builds its agent (``jaxpre.agents.cacer``) instead of DDPG's; below,
read ``CACERHyper`` / ``CACERConfig`` for ``DDPGHyper`` / ``DDPGConfig`` (``Algo`` holds
what differs). The DDPG methods' grid key ``method`` is DDPG's only.

The Cartesian product of the grid axes and the seeds is flattened into one batch axis
``b = point * num_seeds + seed_index``. The whole batch trains in
``jit(vmap(agent.chunk, in_axes=(0, 0, None, None)))`` (the last argument the batch's
``any_pretraining``, unbatched): the train states (replay buffers included)
and the ``DDPGHyper`` values carry the batch axis, the demonstration arrays are shared.
Initialisation, the drain of the folded evaluation and the separate evaluation are vmapped
the same way. Run ``b`` with seed ``s`` uses the keys of ``train_ddpg(..., seed=s)``
(``split(PRNGKey(s))`` into init and eval keys; the folded evaluation's start states come
from the init key, the separate evaluation's from the eval key folded with the chunk
index), so a sweep reproduces the single runs.

Only ``DDPGHyper`` fields are sweepable: they are traced, so a new grid value reuses the
compiled program. ``DDPGConfig`` fields set shapes or loop lengths; a grid over one is refused
(it would recompile per value): run one sweep per value with ``--set KEY=VALUE``. The
switches ``literal_sign`` and ``expert_mean`` take 0 or 1. ``run_sweep`` also takes a list of
explicit points instead of axes, for grids that are not products (``expand_grid``).

Memory: the batch axis multiplies the replay buffer. The exact state size of a batch is
computed with ``jax.eval_shape`` before anything is allocated, and the sweep refuses to start
when it will not fit (``--memory-gb`` or the device's ``bytes_limit``, host RAM on CPU).
``--chunk K`` runs the batch in pieces of K runs, one after another; every piece has the same
size (the last is padded), so all pieces share one compiled program.

Devices: with more than one visible device, the batch axis is sharded over all of them
(``Mesh`` + ``NamedSharding`` on the leading axis; demonstrations replicated). The batch is
padded to a multiple of the device count by repeating the last run; padding never reaches
the outputs.

Outputs (``out_dir``): ``curves.csv`` (one row per grid point, seed and chunk: the chunk's
training metrics, and ``eval_return`` of the separate evaluation when ``eval_every`` > 0),
``evals.csv`` (one row per evaluation: grid point, seed, ``kind`` folded / separate /
final, the evaluated actor's ``sim_steps`` and ``train_steps``, ``eval_return``),
``summary.csv`` (per grid point: mean and bootstrap 95% interval over seeds of the final
return (mean over the last 10% of the steps), of the normalised area under the return curve
and of the simulation steps needed to reach ``target``, censored runs counted at their last
step; see ``summarize`` and ``jaxpre.stats``; all on the folded evaluation's snapshots when
it is on, else on the separate one's; ``final_eval_*`` with ``final_eval``),
``curves_<axis>.png`` (one plot per grid axis), ``manifest.json``. The three CSVs are
rewritten (atomically) after every chunk, so a cut sweep keeps what it measured;
``sweep_checkpoint.npz`` (every ``checkpoint_every`` chunks, deleted when the sweep ends)
lets ``resume=True`` continue it.

Divergence: a run whose ``FINITE_METRICS`` (``params_finite`` included) turn NaN or inf in a
chunk is frozen at its state before that chunk (``freeze_diverged``, inside the jitted chunk;
the other runs are untouched), warned about once, and ``SweepResult.diverged`` / the
summary's ``diverged`` and ``diverged_at`` columns name the chunk and the quantity; its rows
stop at its last good chunk and the summary statistics leave it out. The mask is part of the
checkpoint.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxpre.agents import cacer as _cacer
from jaxpre.agents import cacer_config as _cacer_config
from jaxpre.agents.ddpg import DDPG, FINITE_METRICS, demo_arrays, make_ddpg
from jaxpre.agents.ddpg_config import HYPER_RULES, DDPGConfig, DDPGHyper
from jaxpre.agents.ddpg_methods import (
    METHODS,
    check_method_needs,
    method_values,
    with_method_flags,
)
from jaxpre.errors import ConfigError, UserError, check_ranges
from jaxpre.plotting import save_png
from jaxpre.stats import (
    BOOT_SEED,
    N_BOOT,
    area_under_curve,
    bootstrap_ci,
    final_return,
    steps_to_target,
)
from jaxpre.train import (
    _check_same_run,
    atomic_write,
    load_checkpoint,
    make_manifest,
    nonfinite_metrics,
    remove_stale_temps,
    save_checkpoint,
    write_json,
)

SWEEPABLE = tuple(f.name for f in dataclasses.fields(DDPGHyper))
STATIC = tuple(f.name for f in dataclasses.fields(DDPGConfig))


@dataclass(frozen=True)
class Algo:
    """What a sweep needs to know of an agent with DDPG's protocol (``init``, ``chunk`` with
    ``any_pretraining``, ``drain``, ``evaluate``, ``eval_start_key``, ``with_demos``): its
    static config and traced hyperparameter classes and their range rules, how to build it,
    the chunk metrics that must stay finite, the field of its state that holds the replay
    (left out of ``freeze_diverged``, counted apart by ``estimate_memory``), the replay's
    capacity in transitions and the setting that sizes it, and whether the DDPG methods'
    grid key ``method`` applies."""

    name: str
    config: type
    hyper: type
    rules: Mapping
    make: Callable
    finite: tuple
    replay_field: str
    capacity: Callable
    replay_setting: str
    methods: bool


ALGOS = (
    Algo("ddpg", DDPGConfig, DDPGHyper, HYPER_RULES, make_ddpg, FINITE_METRICS, "buffer",
         lambda c: c.buffer_size, "buffer_size", True),
    Algo("acer-continuous", _cacer_config.CACERConfig, _cacer_config.CACERHyper,
         _cacer_config.HYPER_RULES, _cacer.make_cacer, _cacer.FINITE_METRICS, "replay",
         lambda c: c.replay_rollouts * c.num_envs * c.rollout_len, "replay_rollouts", False),
)  # fmt: skip


def algo_for(obj) -> Algo:
    """The ``Algo`` of a config or hyperparameter object (or class): DDPG's or continuous
    ACER's."""
    for a in ALGOS:
        if obj in (a.config, a.hyper) or isinstance(obj, (a.config, a.hyper)):
            return a
    raise TypeError(f"no sweepable agent takes {obj!r}")


# columns of curves.csv after the grid keys, in this order; other metrics follow
_FIRST_METRICS = ("sim_steps", "train_steps", "eval_return", "train_return")

# ------------------------------------------------------------------------------- grid


def _key(k: str) -> str:
    return k.strip().replace("-", "_")


def check_grid(
    grid: Mapping[str, Sequence[float]], hyper: type = DDPGHyper
) -> dict[str, list[float]]:
    """Validate a grid of ``hyper``'s fields (``DDPGHyper``, or ``CACERHyper`` for
    continuous ACER) and return it with normalised keys and float values.

    Raises ``ConfigError`` (a ``ValueError``) for a static config key (not sweepable: it
    would recompile), an unknown key, an empty axis, or a value out of the field's range
    (the agent's ``HYPER_RULES``).
    """
    a = algo_for(hyper)
    sweepable = tuple(f.name for f in dataclasses.fields(a.hyper))
    static = tuple(f.name for f in dataclasses.fields(a.config))
    hname, cname = a.hyper.__name__, a.config.__name__
    out: dict[str, list[float]] = {}
    for k, vals in grid.items():
        k2 = _key(k)
        if k2 == METHOD and not a.methods:
            raise ConfigError(
                f"grid key {METHOD!r} names DDPG's methods; {a.name} has none. Sweepable "
                f"(traced {hname}) keys: {', '.join(sweepable)}"
            )
        if k2 == METHOD:
            if isinstance(vals, str | bytes) or not isinstance(vals, Sequence):
                vals = [vals]
            names = [str(v).strip() for v in vals]
            if not names:
                raise ConfigError("grid axis 'method' has no values")
            for n in names:
                method_values(n)  # ConfigError listing the known methods
            if len(set(names)) != len(names):
                raise ConfigError(f"grid axis 'method' repeats a method: {names}")
            out[k2] = names
            continue
        if k2 in static:
            raise ConfigError(
                f"grid key {k2!r} is a static {cname} field: it sets a shape or a loop "
                f"length, so each value would recompile the training program; it is not "
                f"sweepable. Run one sweep per value with --set {k2}=VALUE. Sweepable "
                f"(traced {hname}) keys: {', '.join(sweepable)}"
            )
        if k2 not in sweepable:
            methods = f", and {METHOD!r} ({', '.join(METHODS)})" if a.methods else ""
            raise ConfigError(
                f"unknown grid key {k2!r}; sweepable (traced {hname}) keys: "
                f"{', '.join(sweepable)}{methods}"
            )
        if k2 in out:
            raise ConfigError(f"grid key {k2!r} given twice")
        if isinstance(vals, str | bytes) or not isinstance(vals, Sequence):
            vals = [vals]
        try:
            vals = [float(v) for v in vals]
        except (TypeError, ValueError):
            raise ConfigError(f"grid axis {k2!r}: values must be numbers, got {vals!r}") from None
        if not vals:
            raise ConfigError(f"grid axis {k2!r} has no values")
        check_ranges("grid axis ", {k2: np.asarray(vals)}, a.rules)
        out[k2] = vals
    return out


def expand_grid(
    grid: Mapping[str, Sequence[float]] | Sequence[Mapping[str, float]] | None,
    base: DDPGHyper | None = None,
    hyper: type | None = None,
) -> tuple[dict[str, list[float]], list[dict[str, float]]]:
    """``(axes, points)`` of a sweep.

    ``grid`` is either a mapping of axes (their Cartesian product, ``grid_points``) or a
    sequence of explicit points, ``[{"lambda_q": 0.0}, {"lambda_pi": 0.0}, ...]``, for
    grids that are not products (ablations). Explicit points are validated like axes; a key
    missing from a point takes its value in ``base`` (a ``DDPGHyper``, required then), so
    that every point names every key. ``axes`` then lists each key's distinct values in
    order of appearance.

    The key ``method`` (names of ``jaxpre.agents.ddpg_methods.METHODS``, in axes or points)
    is a label: each point gets its method's ``DDPGHyper`` values under its explicit ones
    (explicit wins), and keeps ``method`` as its first key (``custom`` for a point without
    one among points with one). ``axes`` then lists the given keys only.

    ``hyper``: the hyperparameter class whose fields the grid sweeps (default: ``base``'s
    class, else ``DDPGHyper``).
    """
    hyper = hyper or (type(base) if base is not None else DDPGHyper)
    if grid is None or isinstance(grid, Mapping):
        axes = check_grid(grid or {}, hyper)
        if METHOD not in axes:
            return axes, grid_points(axes)
        # named methods: the product as explicit points, each method's values filled in
        return axes, expand_grid(grid_points(axes), base, hyper)[1]
    if isinstance(grid, str | bytes) or not isinstance(grid, Sequence) or not grid:
        raise ValueError("a sweep's points must be a non-empty list of {key: value} mappings")
    checked = [check_grid(dict(pt), hyper) for pt in grid]
    keys = list(dict.fromkeys(k for pt in checked for k in pt))
    points = []
    for i, pt in enumerate(checked):
        for k, v in pt.items():
            if len(v) != 1:
                raise ValueError(f"point {i}: key {k!r} wants one value, got {v}")
        pt = _with_method({k: v[0] for k, v in pt.items()})
        if METHOD in keys and METHOD not in pt:
            pt[METHOD] = "custom"
        keys = list(dict.fromkeys([*keys, *pt]))
        points.append(pt)
    for i, pt in enumerate(points):
        missing = [k for k in keys if k not in pt]
        if missing and base is None:
            raise ValueError(f"point {i} lacks {missing} and no base hyperparameters were given")
        points[i] = {k: pt[k] if k in pt else float(getattr(base, k)) for k in keys}
    if METHOD in keys:  # the method first, then the other given keys, then the method's
        given = list(dict.fromkeys(k for c in checked for k in c))
        keys = [METHOD, *(k for k in given if k != METHOD)]
        keys += [k for k in dict.fromkeys(k for pt in points for k in pt) if k not in keys]
        points = [{k: pt[k] for k in keys} for pt in points]
    axes = {k: list(dict.fromkeys(pt[k] for pt in points)) for k in keys}
    if METHOD in keys:
        axes = {k: v for k, v in axes.items() if k in given}
    return axes, points


METHOD = "method"  # the categorical grid key: names of ``jaxpre.agents.ddpg_methods.METHODS``


def _with_method(pt: Mapping) -> dict:
    """A point with its method's values merged under its explicit values (explicit wins)."""
    pt = dict(pt)
    if METHOD not in pt:
        return pt
    name = pt.pop(METHOD)
    return {METHOD: name, **method_values(name), **pt}


def parse_grid(items: Sequence[str], hyper: type = DDPGHyper) -> dict[str, list[float]]:
    """``["lambda_q=0,0.5,1", "lambda_pi=0,1"]`` -> ``{"lambda_q": [0, .5, 1], ...}``."""
    grid: dict[str, list[float]] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--grid wants KEY=V1,V2,..., got {item!r}")
        k, v = item.split("=", 1)
        if _key(k) == METHOD:
            if METHOD in grid:
                raise ConfigError(f"grid key {METHOD!r} given twice")
            grid[METHOD] = [x.strip() for x in v.split(",") if x.strip()]
            continue
        try:
            vals = [float(x) for x in v.split(",") if x.strip()]
        except ValueError as e:
            raise ConfigError(f"--grid {item!r}: values must be numbers ({e})") from None
        if _key(k) in grid:
            raise ConfigError(f"grid key {_key(k)!r} given twice")
        grid[_key(k)] = vals
    return check_grid(grid, hyper)


def load_grid_file(path: str | os.PathLike, hyper: type = DDPGHyper) -> dict[str, list[float]]:
    """A grid from a JSON or TOML file: ``{"lambda_q": [0, 1], ...}`` or the same under a
    ``grid`` table (TOML: ``[grid]`` then ``lambda_q = [0, 1]``)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"grid file not found: {path}")
    try:
        text = p.read_text()
        if p.suffix.lower() == ".toml":
            import tomllib

            obj = tomllib.loads(text)
        else:
            obj = json.loads(text)
    except ValueError as e:  # JSONDecodeError, TOMLDecodeError, UnicodeDecodeError
        raise ConfigError(f"grid file {path} does not parse: {e}") from None
    if isinstance(obj, dict) and isinstance(obj.get("grid"), dict):
        obj = obj["grid"]
    if not isinstance(obj, dict):
        raise ConfigError(f"{path}: a grid file holds a mapping KEY -> list of values")
    return check_grid(obj, hyper)


def grid_points(grid: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """The Cartesian product of the axes, the last axis varying fastest."""
    keys = list(grid)
    return [dict(zip(keys, vals, strict=True)) for vals in itertools.product(*grid.values())]


def batch_hyper(base: DDPGHyper, values: Sequence[Mapping[str, float]]) -> DDPGHyper:
    """A hyperparameter object of ``base``'s class (``DDPGHyper``, ``CACERHyper``) whose
    leaves are float32 arrays ``[len(values)]``: ``base`` updated by each mapping of
    ``values``. A value out of its range is a ``ConfigError``."""
    cls, cols = type(base), {}
    for f in dataclasses.fields(cls):  # other keys (the method's name) are labels
        vals = [float(v.get(f.name, getattr(base, f.name))) for v in values]
        cols[f.name] = np.asarray(vals, np.float32)
    cls(**cols).validate()
    return cls(**{k: jnp.asarray(v) for k, v in cols.items()})


# ---------------------------------------------------------------------------- program


@dataclass
class SweepProgram:
    """The compiled pieces of a sweep for a fixed batch size (and device set).

    Reuse one across ``run_sweep`` calls with the same config, demonstrations and batch:
    any grid values then run without a new trace (``agent.trace_count`` stays at 1).
    """

    agent: DDPG
    batch: int  # runs per piece, a multiple of the device count
    devices: tuple
    init: object  # (keys [B, 2], hyper[B]) -> state[B]
    # (state[B], hyper[B], demo_arrays[, frozen[B]]) -> (state[B], metrics[B]); with
    # ``frozen``, see ``freeze_diverged``
    chunk: object
    evaluate: object  # (actor[B], keys [B, 2]) -> returns [B] of DDPG.evaluate
    drain: object  # state[B] -> (state[B], records [B, slots]); None without folded eval
    chunk_keys: object  # (eval keys [B, 2], chunk index) -> keys of the separate evaluation
    start_keys: object  # init keys [B, 2] -> keys of the folded evaluation's start states
    batch_sharding: object | None
    replicated: object | None

    def put(self, tree, replicated: bool = False):
        """Place ``tree`` for this program: sharded on the leading axis, or replicated."""
        if tree is None:
            return None
        sh = self.replicated if replicated else self.batch_sharding
        return jax.device_put(tree, sh) if sh is not None else tree


def any_pretraining(state, hyper, frozen=None) -> jax.Array:
    """Whether any run of a batch (``state``, ``hyper`` with a leading run axis) is still
    pretraining at the start of a chunk, as one unbatched bool; runs ``frozen`` [B] (diverged,
    ``freeze_diverged``: their step count no longer moves) do not count. ``train_steps`` only
    grows, so a batch that is past pretraining at a chunk's start stays past it for the whole
    chunk: under this cond the chunk skips the expert terms that each run's pretraining
    update would otherwise compute, masked off, for the rest of the run (``DDPG.chunk``)."""
    pretraining = state.train_steps < hyper.pretrain_updates
    if frozen is not None:
        pretraining = pretraining & ~frozen
    return jnp.any(pretraining)


def make_program(
    config: DDPGConfig, demos=None, batch: int = 1, devices=None, agent: DDPG | None = None
) -> SweepProgram:
    """Build (not yet compile) the vmapped init/chunk/evaluate for ``batch`` runs.

    ``config``: a ``DDPGConfig``, or a ``CACERConfig`` for continuous ACER (``agent``, if
    given, must be built from it). ``batch`` is rounded up to a multiple of the number of
    ``devices`` (default: all visible devices). With several devices the batch axis is
    sharded over them.
    """
    algo = algo_for(config)
    devices = tuple(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    batch = -(-max(int(batch), 1) // n_dev) * n_dev
    agent = agent if agent is not None else algo.make(config, demos)

    # On XLA:CPU the runs' init goes one run after another (lax.map), not vmapped: under
    # vmap the orthogonal initialisers (continuous ACER's networks) are batched QRs, and two
    # of them in one program, 10 runs each, wedge XLA:CPU's intra-op pool for good (jaxlib's
    # ParallelBatchMap waits inside a pool worker for work queued behind it; on 2 cores
    # every worker waits; tests/test_sweep_cacer.py). Other platforms keep the vmap.
    one_by_one = devices[0].platform == "cpu"

    def init(keys, hyper):
        if one_by_one:
            return jax.lax.map(lambda kh: agent.init(*kh), (keys, hyper))
        return jax.vmap(agent.init)(keys, hyper)

    def chunk(state, hyper, arrays, frozen=None):
        gate = any_pretraining(state, hyper, frozen) if agent.with_demos else None
        return jax.vmap(agent.chunk, in_axes=(0, 0, None, None))(state, hyper, arrays, gate)

    def masked_chunk(state, hyper, arrays, frozen):
        new, metrics = chunk(state, hyper, arrays, frozen)
        return freeze_diverged(state, new, metrics, frozen, algo.finite, algo.replay_field)

    def evaluate(actor, keys):
        return jax.vmap(agent.evaluate)(actor, keys)

    def drain(state):
        return jax.vmap(agent.drain)(state)

    # keys apart from the evaluation, so that one compiled evaluation serves both kinds
    chunk_keys = jax.jit(jax.vmap(jax.random.fold_in, in_axes=(0, None)))
    start_keys = jax.jit(jax.vmap(agent.eval_start_key))

    batch_sh = repl = None
    if n_dev > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.asarray(devices), ("batch",))
        batch_sh = NamedSharding(mesh, PartitionSpec("batch"))
        repl = NamedSharding(mesh, PartitionSpec())
        j_init = jax.jit(init, in_shardings=(batch_sh, batch_sh), out_shardings=batch_sh)
        j_chunk = jax.jit(
            chunk,
            in_shardings=(batch_sh, batch_sh, repl),
            out_shardings=(batch_sh, batch_sh),
            donate_argnums=0,
        )
        j_masked = jax.jit(
            masked_chunk,
            in_shardings=(batch_sh, batch_sh, repl, batch_sh),
            out_shardings=(batch_sh, batch_sh),
            donate_argnums=0,
        )
        j_eval = jax.jit(evaluate, in_shardings=(batch_sh, batch_sh), out_shardings=batch_sh)
        j_drain = jax.jit(drain, in_shardings=batch_sh, out_shardings=(batch_sh, batch_sh))
    else:
        j_init = jax.jit(init)
        j_chunk = jax.jit(chunk, donate_argnums=0)
        j_masked = jax.jit(masked_chunk, donate_argnums=0)
        j_eval = jax.jit(evaluate)
        j_drain = jax.jit(drain)
    return SweepProgram(
        agent=agent,
        batch=batch,
        devices=devices,
        init=j_init,
        chunk=lambda state, hyper, arrays, frozen=None: (
            j_chunk(state, hyper, arrays)
            if frozen is None
            else j_masked(state, hyper, arrays, frozen)
        ),
        evaluate=j_eval,
        drain=j_drain if agent.config.eval_slots else None,
        chunk_keys=chunk_keys,
        start_keys=start_keys,
        batch_sharding=batch_sh,
        replicated=repl,
    )


def run_finite(metrics: dict, keys: Sequence[str] = FINITE_METRICS) -> jax.Array:
    """``[B]`` bool: the runs whose chunk metrics of ``keys`` (the agent's
    ``FINITE_METRICS``) are all finite (a ``*_finite`` flag: 1), the rule of
    ``jaxpre.train.nonfinite_metrics``."""
    ok = []
    for k in keys:
        if k in metrics:
            v = metrics[k].reshape(metrics[k].shape[0], -1)
            ok.append(jnp.all(v == 1.0 if k.endswith("_finite") else jnp.isfinite(v), axis=1))
    return jnp.all(jnp.stack(ok), axis=0)


def freeze_diverged(
    old,
    new,
    metrics: dict,
    frozen: jax.Array,
    keys: Sequence[str] = FINITE_METRICS,
    replay_field: str = "buffer",
):
    """The batched state after a chunk with the diverged runs frozen: a run that was
    ``frozen`` [B] or whose chunk metrics of ``keys`` are not finite (``run_finite``) keeps
    ``old``, its state before the chunk (its last good one), the others take ``new`` bit for
    bit. The replay (the state's field ``replay_field``) is left out (it would double the
    largest array; a frozen run's replay is never read for an output).
    ``metrics["run_finite"]`` gets the flags [B] (1.0, 0.0)."""
    ok = run_finite(metrics, keys)
    keep = frozen | ~ok

    def pick(a, b):
        return jnp.where(keep.reshape(keep.shape + (1,) * (a.ndim - 1)), a, b)

    kept = {
        f.name: jax.tree.map(pick, getattr(old, f.name), getattr(new, f.name))
        for f in dataclasses.fields(new)
        if f.name != replay_field
    }
    return new.replace(**kept), {**metrics, "run_finite": ok.astype(jnp.float32)}


def run_keys(seeds: Sequence[int]) -> tuple[jax.Array, jax.Array]:
    """Init and eval keys ``[len(seeds), 2]``, as ``train_ddpg`` derives them from a seed."""
    pairs = [jax.random.split(jax.random.PRNGKey(int(s))) for s in seeds]
    return jnp.stack([p[0] for p in pairs]), jnp.stack([p[1] for p in pairs])


# ----------------------------------------------------------------------------- memory


def _nbytes(tree) -> int:
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(tree)))


def estimate_memory(program: SweepProgram, base_hyper: DDPGHyper, arrays=None) -> dict:
    """Bytes that one piece of ``program.batch`` runs needs, from ``jax.eval_shape`` of the
    vmapped init (nothing is allocated).

    ``replay_bytes`` = buffer_size x bytes per transition x batch; the updated parameters,
    optimiser and env states exist twice while a chunk runs (old and new), the replay buffer
    once (the state is donated and the buffer updated in place); the demonstrations once per
    device. ``required_bytes`` sums these for the whole piece.
    """
    b, algo = program.batch, algo_for(program.agent.config)
    keys = jax.ShapeDtypeStruct((b, 2), jnp.uint32)
    hyper = jax.tree.map(lambda _: jax.ShapeDtypeStruct((b,), jnp.float32), base_hyper.as_arrays())
    shapes = jax.eval_shape(jax.vmap(program.agent.init), keys, hyper)
    state_bytes = _nbytes(shapes)
    replay = getattr(shapes, algo.replay_field)
    replay_bytes = _nbytes(getattr(replay, "data", replay))
    capacity = algo.capacity(program.agent.config)
    other = state_bytes - replay_bytes
    demo_b = _nbytes(arrays) if arrays is not None else 0
    n_dev = len(program.devices)
    required = replay_bytes + 2 * other + demo_b * n_dev
    return {
        "batch": b,
        "devices": n_dev,
        "state_bytes": state_bytes,
        "replay_bytes": replay_bytes,
        "replay_bytes_per_transition": replay_bytes // max(b * capacity, 1),
        "replay_setting": algo.replay_setting,
        "other_state_bytes": other,
        "demo_bytes": demo_b,
        "required_bytes": required,
        "required_bytes_per_run": (replay_bytes + 2 * other) // b,
    }


def _host_ram_bytes() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def available_memory(devices, memory_gb: float | None = None) -> tuple[int | None, str, bool]:
    """``(bytes, where, per_device)``: the memory a sweep may fill.

    ``memory_gb`` (per device) wins; else the first device's ``bytes_limit - bytes_in_use``
    from ``memory_stats()``; else (CPU) the host's available RAM, shared by all devices.
    """
    if memory_gb is not None:
        return int(memory_gb * 2**30), f"--memory-gb {memory_gb:g} per device", True
    d = devices[0]
    try:
        stats = d.memory_stats()
    except Exception:  # noqa: BLE001 - backends without memory stats
        stats = None
    if stats and stats.get("bytes_limit"):
        free = int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
        return free, f"{d.device_kind} bytes_limit", True
    ram = _host_ram_bytes()
    return ram, "host RAM (available)", False


class SweepMemoryError(UserError, MemoryError):
    """The sweep's batch won't fit the memory (reported in one line by the command line)."""


def check_memory(est: dict, devices, memory_gb: float | None = None, fraction: float = 0.9):
    """Raise ``SweepMemoryError`` (with advice) when ``est`` won't fit; returns the limit."""
    avail, where, per_device = available_memory(devices, memory_gb)
    if avail is None:
        return None
    n_dev = est["devices"]
    need = est["required_bytes"] / n_dev if per_device else est["required_bytes"]
    cap = fraction * avail
    if need > cap:
        per_run = est["required_bytes_per_run"] / (n_dev if per_device else 1)
        fit = int(max(cap - est["demo_bytes"], 0) // max(per_run, 1))
        fit = fit // n_dev * n_dev if per_device else fit
        gib, setting = 2**30, est.get("replay_setting", "buffer_size")
        raise SweepMemoryError(
            f"the sweep won't fit: {est['batch']} runs at once need about "
            f"{need / gib:.3f} GiB{' per device' if per_device else ''} "
            f"(replay {est['replay_bytes'] / gib:.3f} GiB = {setting} x "
            f"{est['replay_bytes_per_transition']} bytes/transition x {est['batch']} runs; "
            f"other state {est['other_state_bytes'] / gib:.3f} GiB, counted twice; "
            f"demonstrations {est['demo_bytes'] / gib:.3f} GiB), but only "
            f"{cap / gib:.3f} GiB ({fraction:.0%} of {where}) is available. "
            + (
                f"Use --chunk {fit} (runs per piece) or fewer; "
                if fit >= max(1, n_dev if per_device else 1)
                else "Not even one run fits: "
            )
            + f"or a smaller replay buffer (--set {setting}=N), or more devices."
        )
    return avail


# ---------------------------------------------------------------------------- metrics


def summarize(
    points: Sequence[Mapping[str, float]],
    sim_steps: np.ndarray,
    eval_return: np.ndarray,
    target: float | None = None,
    n_boot: int = N_BOOT,
    seed: int = BOOT_SEED,
) -> tuple[list[dict], float]:
    """Per grid point (arrays ``[points, seeds, chunks]``, NaN returns where not evaluated):
    the mean over seeds and bootstrap 95% interval of three per-run statistics of
    ``jaxpre.stats``:

    * ``final_*``: the run's final return, the mean of its evaluations over the last 10% of
      its steps (``stats.final_return``);
    * ``auc_*``: the normalised area under its return curve (``stats.area_under_curve``);
    * ``steps_*``: the simulation steps to its first evaluation at or above ``target``
      (``stats.steps_to_target``). A run that never reaches it is censored, not dropped: it
      counts at its last evaluated step, so ``steps_mean`` is a restricted mean, a lower
      bound on the true mean whenever ``steps_censored > 0``. ``reached_frac`` is the
      fraction of runs that reached the target.

    ``target`` defaults to the median final return over all runs. Runs without any
    evaluation yet (a sweep in progress) are left out. Returns ``(rows, target)``.
    The efficiency factor between two arms is ``jaxpre.stats.efficiency``.
    """
    P, S, _ = eval_return.shape
    finals = np.array(
        [[final_return(sim_steps[p, s], eval_return[p, s]) for s in range(S)] for p in range(P)]
    )
    if target is None:
        ok = finals[np.isfinite(finals)]
        target = float(np.median(ok)) if ok.size else float("nan")
    rows = []
    for p in range(P):
        auc = np.array([area_under_curve(sim_steps[p, s], eval_return[p, s]) for s in range(S)])
        tts = np.array(
            [steps_to_target(sim_steps[p, s], eval_return[p, s], target) for s in range(S)]
        )
        last = np.array(
            [np.max(sim_steps[p, s][np.isfinite(eval_return[p, s])], initial=0) for s in range(S)]
        )
        reached = np.isfinite(tts)
        steps = np.where(reached, tts, last)
        row = {"point": p, **points[p], "seeds": S}
        done = np.isfinite(finals[p])  # runs not yet evaluated (a sweep in progress) are out
        reached = reached[done]
        for name, v in (("final", finals[p][done]), ("auc", auc[done]), ("steps", steps[done])):
            lo, hi = bootstrap_ci(v, n_boot, seed)
            row[f"{name}_mean"] = float(np.mean(v)) if v.size else float("nan")
            row[f"{name}_lo"], row[f"{name}_hi"] = lo, hi
            if name == "auc":
                row["target"] = target
                row["reached_frac"] = float(reached.mean()) if reached.size else float("nan")
        row["steps_censored"] = int(reached.size - reached.sum())
        rows.append(row)
    return rows, target


def format_table(rows: list[dict], grid_keys: Sequence[str]) -> str:
    head = [
        "point",
        *grid_keys,
        "final, last 10% [95% CI]",
        "AUC [95% CI]",
        "reached",
        "steps to target [95% CI]",
    ]
    with_div = any(r.get("diverged") for r in rows)  # the column only when a run diverged
    head += ["diverged"] if with_div else []
    body = []
    for r in rows:

        def ci(n, fmt="{:.1f}"):
            m, lo, hi = r[f"{n}_mean"], r[f"{n}_lo"], r[f"{n}_hi"]
            if not np.isfinite(m):
                return "-"
            return f"{fmt.format(m)} [{fmt.format(lo)}, {fmt.format(hi)}]"

        body.append(
            [
                str(r["point"]),
                *(r[k] if isinstance(r[k], str) else f"{r[k]:g}" for k in grid_keys),
                ci("final"),
                ci("auc"),
                f"{r['reached_frac']:.0%}" if np.isfinite(r["reached_frac"]) else "-",
                (">= " if r.get("steps_censored", 0) else "") + ci("steps", "{:,.0f}"),
            ]
        )
        if with_div:
            n, first = r.get("diverged", 0), r.get("diverged_at", "").split("; ")[0]
            more = ", ..." if n > 1 else ""
            body[-1].append(f"{n}/{r['seeds']} ({first}{more})" if n else "-")
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths, strict=True))
    return "\n".join([line(head), line(["-" * w for w in widths]), *map(line, body)])


# ------------------------------------------------------------------------------ output


@dataclass
class SweepResult:
    grid: dict[str, list[float]]
    points: list[dict[str, float]]
    seeds: list[int]
    curves: dict[str, np.ndarray]  # chunk metric -> [points, seeds, chunks]
    summary: list[dict]
    target: float
    wall_s: float  # whole sweep, compilation included
    first_chunk_s: float  # the first chunk call of the first piece (compiles init/chunk)
    sim_steps: int  # simulation steps of the real runs (padding excluded)
    sim_steps_per_s: float  # sim_steps / wall_s
    steady_sim_steps_per_s: float  # excluding the first chunk call (compilation)
    batch: int  # runs per piece (padded to the device count)
    pieces: int
    num_devices: int
    memory: dict
    out_dir: str | None = None
    actors: object = None  # with keep_actors: final actor params, leaves [points, seeds, ...]
    # the evaluation curve of the summary and plots: "sim_steps", "train_steps",
    # "eval_return", each [points, seeds, evaluations] (NaN where not evaluated); the folded
    # evaluation's snapshots, else the separate per-chunk evaluations (eval_every), else empty
    evals: dict = field(default_factory=dict)
    eval_kind: str = "none"  # "folded", "separate" or "none"
    final_eval: np.ndarray | None = None  # with final_eval: [points, seeds] returns
    # [points, seeds] str: "" or, for a run frozen by NaN or inf, "chunk C: what was not finite"
    diverged: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def _write_csv(path: Path, rows: list[dict]) -> None:
    """Rewrite ``path`` with ``rows`` atomically (nothing for no rows)."""
    import io

    if not rows:
        return
    keys = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    w.writerows(rows)
    data = buf.getvalue().encode()
    atomic_write(path, lambda f: f.write(data))


def curve_rows(res: SweepResult, chunks_done: np.ndarray | None = None) -> list[dict]:
    """The rows of ``curves.csv``: one per (grid point, seed, chunk), chunks done only
    (``chunks_done`` ``[points, seeds]``, default all)."""
    names = [*_FIRST_METRICS, *sorted(k for k in res.curves if k not in _FIRST_METRICS)]
    names = [n for n in names if n in res.curves]
    P, S, C = res.curves["sim_steps"].shape
    rows = []
    for p in range(P):
        for si in range(S):
            done = C if chunks_done is None else int(chunks_done[p, si])
            for c in range(done):
                row = {"point": p, **res.points[p], "seed": res.seeds[si], "chunk": c}
                for n in names:
                    v = res.curves[n][p, si, c]
                    row[n] = int(v) if n in ("sim_steps", "train_steps") else float(v)
                rows.append(row)
    return rows


def eval_rows(res: SweepResult) -> list[dict]:
    """The rows of ``evals.csv``: one per completed evaluation of each (grid point, seed),
    ``kind`` folded (``snapshot`` k, at its snapshot's simulation step), separate
    (``chunk``) or final."""
    rows = []
    P, S = len(res.points), len(res.seeds)
    for p in range(P):
        for si in range(S):
            head = {"point": p, **res.points[p], "seed": res.seeds[si]}
            if res.eval_kind != "none":
                ret = res.evals["eval_return"][p, si]
                for j in np.nonzero(np.isfinite(ret))[0]:
                    rows.append(
                        {
                            **head,
                            "kind": res.eval_kind,
                            ("snapshot" if res.eval_kind == "folded" else "chunk"): int(j),
                            "sim_steps": int(res.evals["sim_steps"][p, si, j]),
                            "train_steps": int(res.evals["train_steps"][p, si, j]),
                            "eval_return": float(ret[j]),
                        }
                    )
            if res.final_eval is not None and np.isfinite(res.final_eval[p, si]):
                rows.append(
                    {
                        **head,
                        "kind": "final",
                        "sim_steps": int(res.curves["sim_steps"][p, si, -1]),
                        "train_steps": int(res.curves["train_steps"][p, si, -1]),
                        "eval_return": float(res.final_eval[p, si]),
                    }
                )
    return rows


def plot_axes(res: SweepResult, out_dir: Path) -> list[str]:
    """One PNG per grid axis: for each value of the axis, the mean eval-return curve over all
    runs with that value (every other axis and seed), with a mean +- 1.96 s.e. band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if res.eval_kind == "none":
        return []
    steps = res.evals["sim_steps"]
    ret = res.evals["eval_return"]
    good = np.ones(ret.shape[:2], bool) if res.diverged is None else res.diverged == ""
    ok = np.all(np.isfinite(ret) | ~good[:, :, None], axis=(0, 1))  # in every good run
    if not ok.any() or not good.any():
        return []
    x = steps[0, 0][ok]
    axes = list(res.grid) or [None]
    written = []
    for axis in axes:
        fig, ax = plt.subplots(figsize=(6, 4))
        values = res.grid[axis] if axis is not None else [None]
        for val in values:
            sel = [i for i, pt in enumerate(res.points) if axis is None or pt[axis] == val]
            y = ret[sel][:, :, ok][good[sel]]  # the runs that did not diverge
            if not len(y):
                continue
            m = y.mean(axis=0)
            se = y.std(axis=0, ddof=1) / np.sqrt(len(y)) if len(y) > 1 else np.zeros_like(m)
            shown = val if isinstance(val, str) else f"{val:g}"
            label = f"{axis}={shown}" if axis is not None else "all runs"
            (line,) = ax.plot(x, m, label=f"{label} (n={len(y)})")
            ax.fill_between(x, m - 1.96 * se, m + 1.96 * se, color=line.get_color(), alpha=0.2)
        ax.set_xlabel("simulation steps")
        ax.set_ylabel("evaluation return")
        ax.set_title(f"sweep over {axis}" if axis is not None else "sweep")
        ax.legend(fontsize=8)
        fig.tight_layout()
        name = f"curves_{axis}.png" if axis is not None else "curves.png"
        save_png(fig, out_dir / name, dpi=100)
        plt.close(fig)
        written.append(name)
    return written


def write_outputs(
    res: SweepResult, out_dir, manifest: dict | None = None, chunks_done=None, plots=True
) -> None:
    """``curves.csv``, ``evals.csv``, ``summary.csv`` (atomically), the plots and the
    manifest. ``chunks_done`` ``[points, seeds]``: write only the chunks done so far."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(out / "curves.csv", curve_rows(res, chunks_done))
    _write_csv(out / "evals.csv", eval_rows(res))
    _write_csv(out / "summary.csv", res.summary)
    if plots:
        res.extra["plots"] = plot_axes(res, out)
    if manifest is not None:
        write_json(out / "manifest.json", manifest)


# -------------------------------------------------------------------------------- run

CHECKPOINT = "sweep_checkpoint.npz"
# what must match for a sweep's checkpoint to be resumed (its length too: it sets shapes)
# ``points`` in order: equal grids given in another order list their points in another
# order, and a resumed run's rows would carry the other points' labels
_SWEEP_KEYS = (
    "algo", "config", "hyper", "grid", "points", "seeds", "demos", "batch", "eval_every"
)  # fmt: skip


class _Host:
    """The sweep's host-side record of every padded run: chunk metrics ``[R, C]``, folded
    evaluations ``[R, K]``, final evaluations ``[R]``, chunks done ``[R]`` and ``diverged``
    ``[R]`` (``""``, or the first non-finite quantity of a frozen run and its chunk); what a
    checkpoint stores beside the state, as JSON."""

    def __init__(self, runs: int, chunks: int, snapshots: int):
        self.R, self.C, self.K = runs, chunks, snapshots
        nan = lambda *shape: np.full(shape, np.nan)
        self.chunk: dict[str, np.ndarray] = {}
        self.folded = {"eval_return": nan(runs, snapshots), "train_steps": nan(runs, snapshots)}
        self.final = nan(runs)
        self.done = np.zeros(runs, np.int64)
        self.diverged = [""] * runs

    @property
    def frozen(self) -> np.ndarray:
        return np.asarray([bool(d) for d in self.diverged])

    def put_chunk(self, sl: slice, c: int, metrics: dict, keep=None) -> None:
        """Chunk ``c``'s metrics ``[B]`` of the runs of ``sl`` where ``keep`` (default all)."""
        idx = np.arange(self.R)[sl]
        idx = idx if keep is None else idx[np.asarray(keep, bool)]
        for k, v in metrics.items():
            col = self.chunk.setdefault(k, np.full((self.R, self.C), np.nan))
            col[idx, c] = np.asarray(v)[idx - sl.start]
        self.done[idx] = c + 1

    def put_folded(self, sl: slice, rec: dict, steps: np.ndarray) -> None:
        """Records ``[B, n]`` (``valid``, ``index``, ``sim_steps``, ``train_steps``,
        ``return``) into the snapshot columns."""
        b, j = np.nonzero(np.asarray(rec["valid"]))
        k = np.asarray(rec["index"])[b, j]
        if np.any(np.asarray(rec["sim_steps"])[b, j] != steps[k]):
            raise RuntimeError("a folded evaluation's simulation step is not its snapshot's")
        self.folded["eval_return"][sl.start + b, k] = np.asarray(rec["return"])[b, j]
        self.folded["train_steps"][sl.start + b, k] = np.asarray(rec["train_steps"])[b, j]

    def to_json(self) -> dict:
        lists = lambda d: {k: v.tolist() for k, v in d.items()}
        return {
            "chunk": lists(self.chunk),
            "folded": lists(self.folded),
            "final": self.final.tolist(),
            "done": self.done.tolist(),
            "diverged": list(self.diverged),
        }

    @classmethod
    def from_json(cls, d: dict, runs: int, chunks: int, snapshots: int) -> _Host:
        h = cls(runs, chunks, snapshots)
        h.chunk = {k: np.asarray(v, np.float64) for k, v in d["chunk"].items()}
        h.folded = {k: np.asarray(v, np.float64) for k, v in d["folded"].items()}
        h.final = np.asarray(d["final"], np.float64)
        h.done = np.asarray(d["done"], np.int64)
        h.diverged = [str(x) for x in d.get("diverged", h.diverged)]
        return h


def _result_arrays(host: _Host, config: DDPGConfig, n_runs, P, S, eval_every, final_eval):
    """``(curves, evals, eval_kind, final_eval, chunks_done)`` of the real runs, by point and
    seed."""
    C, K = host.C, host.K
    cut = lambda a: a[:n_runs].reshape(P, S, *a.shape[1:])
    curves = {k: cut(v) for k, v in host.chunk.items()}
    if config.eval_slots:
        kind = "folded"
        steps = np.asarray(config.eval_snapshot_steps(), np.float64)
        evals = {
            "sim_steps": np.broadcast_to(steps, (P, S, K)).copy(),
            "train_steps": cut(host.folded["train_steps"]),
            "eval_return": cut(host.folded["eval_return"]),
        }
    elif eval_every > 0 and "eval_return" in curves:
        kind = "separate"
        evals = {k: curves[k] for k in ("sim_steps", "train_steps", "eval_return")}
    else:
        kind = "none"
        evals = {k: np.full((P, S, C), np.nan) for k in ("sim_steps", "train_steps")}
        evals["eval_return"] = np.full((P, S, C), np.nan)
    final = cut(host.final) if final_eval else None
    return curves, evals, kind, final, cut(host.done)


def _latest(returns: np.ndarray) -> float:
    """The last finite value of a run's snapshot returns (NaN: not completed yet)."""
    done = returns[np.isfinite(returns)]
    return float(done[-1]) if done.size else float("nan")


def run_sweep(
    config: DDPGConfig,
    base_hyper: DDPGHyper,
    grid: Mapping[str, Sequence[float]] | Sequence[Mapping[str, float]] | None,
    seeds: int | Sequence[int],
    demos=None,
    out_dir=None,
    chunk: int | None = None,
    eval_every: int = 0,
    progress: bool = True,
    target: float | None = None,
    *,
    memory_gb: float | None = None,
    devices=None,
    program: SweepProgram | None = None,
    print_table: bool = False,
    keep_actors: bool = False,
    final_eval: bool = False,
    resume: bool = False,
    checkpoint_every: int = 25,
    progress_fn=None,
) -> SweepResult:
    """Train every (grid point, seed) of the sweep in one vmapped program; see the module doc.

    ``grid``: axes (their product) or a list of explicit points (``expand_grid``).
    ``seeds``: a count (seeds 0..n-1) or the seeds themselves. ``chunk``: runs per piece
    (default: all at once). ``program``: a ``make_program`` result to reuse (its batch must
    equal the piece size). ``memory_gb`` overrides the device memory limit (per device).
    ``keep_actors``: also return the final actor parameters (host numpy, ``[P, S, ...]``).

    Evaluation: the folded one of ``config.eval_every_steps`` (completed after each piece's
    last chunk by ``DDPG.drain``); ``eval_every`` > 0 adds the separate evaluation every
    that many chunks and at the end (keys as ``train_ddpg``'s); ``final_eval`` evaluates
    each final actor once more, separately, from the folded evaluation's start states.

    With ``out_dir``, ``curves.csv``, ``evals.csv`` and ``summary.csv`` are rewritten after
    every chunk, and every ``checkpoint_every`` chunks (0: never) the piece's batched state
    goes to ``sweep_checkpoint.npz`` (about ``memory["state_bytes"]``, the replay buffers
    mostly: runs x buffer_size x bytes per transition). ``resume=True`` continues from that
    checkpoint, refusing one written with other settings; a finished sweep deletes it.
    ``progress_fn(piece, chunk, metrics)`` is called after each chunk's outputs are written.
    """
    algo = algo_for(config)
    if not isinstance(base_hyper, algo.hyper):
        raise ConfigError(
            f"a {type(config).__name__} sweeps {algo.hyper.__name__} values, got a "
            f"{type(base_hyper).__name__}"
        )
    grid, points = expand_grid(grid, base_hyper)
    if algo.methods:
        # the static flags the points' methods need (demonstration transitions, segments
        # after pretraining), then the checks across fields (demonstrations, rewards)
        config = with_method_flags(config, points)
        check_method_needs(config, points, demos)
    seed_list = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    if not seed_list:
        raise ConfigError("a sweep needs at least one seed")
    if eval_every < 0:
        raise ConfigError(f"eval_every must be >= 0 (0: no separate evaluation), got {eval_every}")
    if checkpoint_every < 0:
        raise ConfigError(f"checkpoint_every must be >= 0 (0: never), got {checkpoint_every}")
    if resume and out_dir is None:
        raise ConfigError("resume needs the out_dir of the sweep to resume")
    P, S, C = len(points), len(seed_list), config.num_chunks
    n_runs = P * S
    devices = tuple(jax.devices() if devices is None else devices)
    if chunk is not None and chunk < 1:
        raise ConfigError(f"--chunk must be >= 1, got {chunk}")
    piece = min(chunk or n_runs, n_runs)
    if program is None:
        program = make_program(config, demos, piece, devices)
    elif dataclasses.replace(program.agent.config, total_sim_steps=1) != dataclasses.replace(
        config, total_sim_steps=1
    ):
        raise ValueError(
            "program was built for another static config (only total_sim_steps may differ)"
        )
    elif chunk is not None:
        want = -(-piece // len(program.devices)) * len(program.devices)
        if program.batch != want:
            raise ValueError(f"program.batch {program.batch} != pieces of {want} runs")
    B = program.batch
    n_pieces = -(-n_runs // B)
    first = next((pt for pt in points if pt.get("demo_ratio", 0) > 0), {})
    method = str(first.get(METHOD, "demo_transitions"))
    arrays = demo_arrays(demos, config, method) if demos is not None else None

    est = estimate_memory(program, base_hyper, arrays)
    check_memory(est, program.devices, memory_gb)

    # flat run list, point-major; padded with copies of the last run
    run_point = [p for p in range(P) for _ in range(S)]
    run_seed = [s for _ in range(P) for s in seed_list]
    pad = n_pieces * B - n_runs
    run_point += [run_point[-1]] * pad
    run_seed += [run_seed[-1]] * pad
    all_hyper = batch_hyper(base_hyper, [points[p] for p in run_point])
    k_init_all, k_eval_all = run_keys(run_seed)
    arrays_dev = program.put(arrays, replicated=True)
    snap_steps = np.asarray(config.eval_snapshot_steps(), np.int64)
    host = _Host(n_pieces * B, C, len(snap_steps))

    out = Path(out_dir) if out_dir is not None else None
    settings = dict(
        algo=f"{algo.name}-sweep",
        config=config,
        hyper=base_hyper,
        grid=grid,
        points=points,
        seeds=seed_list,
        demos=None if demos is None else demos.metadata,
        num_points=P,
        runs=n_runs,
        batch=B,
        pieces=n_pieces,
        eval_every=eval_every,
        final_eval=final_eval,
        checkpoint_every=checkpoint_every,
        checkpoint_bytes=est["state_bytes"],
        memory=est,
    )
    start_piece = start_chunk = 0
    if out is not None:
        remove_stale_temps(out)
        ckpt = out / CHECKPOINT
        start_manifest = make_manifest(**settings, complete=False)
        if resume and ckpt.exists():
            _check_same_run(
                out / "manifest.json", start_manifest, keys=_SWEEP_KEYS, length_may_grow=False
            )
            with np.load(ckpt) as z:
                meta = json.loads(bytes(z["meta_json"]).decode())
            start_piece, start_chunk = int(meta["piece"]), int(meta["chunks_done"])
            host = _Host.from_json(meta["host"], n_pieces * B, C, len(snap_steps))
        elif resume:
            print(f"no checkpoint in {out}: the sweep starts from the beginning")
        write_json(out / "manifest.json", start_manifest)

    def snapshot_result(wall=float("nan")) -> tuple[SweepResult, np.ndarray]:
        curves, evals, kind, final, done = _result_arrays(
            host, config, n_runs, P, S, eval_every, final_eval
        )
        div = np.asarray(host.diverged[:n_runs], object).reshape(P, S)
        bad = div != ""
        # a diverged run's evaluations up to its divergence stay in evals, not in the summary
        ret = np.where(bad[:, :, None], np.nan, evals["eval_return"])
        summary, tgt = summarize(points, evals["sim_steps"], ret, target)
        for p, row in enumerate(summary):
            row["diverged"] = int(bad[p].sum())
            row["diverged_at"] = "; ".join(
                f"seed {seed_list[s]} {div[p, s]}" for s in range(S) if bad[p, s]
            )
        if final is not None:
            for p, row in enumerate(summary):
                v = final[p][np.isfinite(final[p])]
                row["final_eval_mean"] = float(np.mean(v)) if v.size else float("nan")
                row["final_eval_lo"], row["final_eval_hi"] = bootstrap_ci(v)
        res = SweepResult(
            grid=grid,
            points=points,
            seeds=seed_list,
            curves=curves,
            summary=summary,
            target=tgt,
            wall_s=wall,
            first_chunk_s=first_chunk_s,
            sim_steps=0,
            sim_steps_per_s=float("nan"),
            steady_sim_steps_per_s=float("nan"),
            batch=B,
            pieces=n_pieces,
            num_devices=len(program.devices),
            memory=est,
            out_dir=None if out_dir is None else str(out_dir),
            evals=evals,
            eval_kind=kind,
            final_eval=final,
            diverged=div,
        )
        return res, done

    def report_diverged(r: int, c: int, bad: list[str]) -> None:
        host.diverged[r] = f"chunk {c}: {bad[0]}"
        if r >= n_runs:  # padding
            return
        pt = ", ".join(
            f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
            for k, v in points[run_point[r]].items()
        )
        also = f" (also {', '.join(b.split(' is ')[0] for b in bad[1:])})" if bad[1:] else ""
        msg = (
            f"jaxpre: warning: sweep point {run_point[r]}{f' ({pt})' if pt else ''} seed "
            f"{run_seed[r]} diverged in chunk {c}: {bad[0]}{also}; it stays at its last good "
            f"state, the other runs go on"
        )
        (bar.write if bar is not None else print)(msg, file=sys.stderr)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=n_pieces * C,
            initial=start_piece * C + start_chunk,
            desc=f"sweep {config.env} x{n_runs}",
            unit="chunk",
        )
    actors = []
    t0 = time.perf_counter()
    first_chunk_s = float("nan")
    steps_timed = 0  # simulation steps of the real runs after the first chunk call
    try:
        for piece_i in range(start_piece, n_pieces):
            sl = slice(piece_i * B, (piece_i + 1) * B)
            live = min(B, n_runs - piece_i * B)
            hyper = program.put(jax.tree.map(lambda x: x[sl], all_hyper))  # noqa: B023
            k_eval = program.put(k_eval_all[sl])
            k_init = program.put(k_init_all[sl])
            state = program.init(k_init, hyper)
            c0 = 0
            if piece_i == start_piece and start_chunk > 0:
                state, _ = load_checkpoint(out / CHECKPOINT, state)
                state, c0 = program.put(state), start_chunk
            for c in range(c0, C):
                frozen = host.frozen[sl]
                if frozen[:live].all():  # every run of the piece diverged: nothing to train
                    if bar is not None:
                        bar.update(C - c)
                    break
                tc = time.perf_counter()
                state, metrics = program.chunk(
                    state, hyper, arrays_dev, program.put(jnp.asarray(frozen))
                )
                m = {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}
                keep = (m.pop("run_finite") == 1.0) & ~frozen
                for b in np.nonzero(~keep & ~frozen)[0]:
                    row = {k: m[k][b] for k in algo.finite if k in m}
                    report_diverged(sl.start + b, c, nonfinite_metrics(row, algo.finite))
                folded = {k.removeprefix("folded_"): m.pop(k) for k in list(m) if "folded_" in k}
                if folded:
                    folded["valid"] = np.asarray(folded["valid"]) & keep[:, None]
                if eval_every > 0 and ((c + 1) % eval_every == 0 or c == C - 1):
                    keys = program.put(program.chunk_keys(k_eval, jnp.int32(c)))
                    r = program.evaluate(state.actor, keys)
                    m["eval_return"] = np.asarray(jax.device_get(r), np.float64)
                elif eval_every > 0:
                    m["eval_return"] = np.full(B, np.nan)
                if np.isnan(first_chunk_s):
                    first_chunk_s = time.perf_counter() - tc
                else:
                    steps_timed += config.sim_steps_per_chunk * live
                host.put_chunk(sl, c, m, keep)
                if folded:
                    host.put_folded(sl, folded, snap_steps)
                if out is not None:
                    res, done = snapshot_result()
                    write_outputs(res, out, chunks_done=done, plots=False)
                    if checkpoint_every and (c + 1) % checkpoint_every == 0:
                        meta = {"piece": piece_i, "chunks_done": c + 1, "host": host.to_json()}
                        save_checkpoint(out / CHECKPOINT, state, meta)
                if bar is not None:
                    post = {"steps": f"{int(m['sim_steps'][0]):,}"}
                    ret = np.where(keep, m.get("eval_return", np.nan), np.nan)[:live]
                    if folded:  # each run's latest completed snapshot
                        ret = [_latest(r) for r in host.folded["eval_return"][sl][:live]]
                    if np.isfinite(ret).any():
                        post["return"] = f"{np.nanmean(ret):.1f}"
                    bar.set_postfix(post)
                    bar.update(1)
                if progress_fn is not None:
                    progress_fn(piece_i, c, m)
            if program.drain is not None:
                state, rec = program.drain(state)
                rec = {k: np.asarray(v) for k, v in jax.device_get(rec).items()}
                rec["valid"] = rec["valid"] & ~host.frozen[sl][:, None]
                host.put_folded(sl, rec, snap_steps)
            if final_eval:
                r = program.evaluate(state.actor, program.put(program.start_keys(k_init)))
                r = np.asarray(jax.device_get(r), np.float64)
                host.final[sl] = np.where(host.frozen[sl], np.nan, r)
            if keep_actors:
                actors.append(jax.device_get(state.actor))
            if out is not None:
                res, done = snapshot_result()
                write_outputs(res, out, chunks_done=done, plots=False)
            del state
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    res, done = snapshot_result(wall)
    actors_out = None
    if keep_actors:
        if start_piece > 0 or start_chunk > 0:
            raise ValueError("keep_actors: a resumed sweep has no actors of its earlier pieces")
        actors_out = jax.tree.map(
            lambda *xs: np.concatenate(xs, axis=0)[:n_runs].reshape(P, S, *xs[0].shape[1:]),
            *actors,
        )
    # a diverged run counts up to its last good chunk (fmax: no warning for none)
    total_steps = int(np.nansum(np.fmax.reduce(res.curves["sim_steps"], axis=2)))
    steady_t = wall - first_chunk_s
    res.sim_steps = total_steps
    res.sim_steps_per_s = total_steps / wall if wall > 0 else float("nan")
    res.steady_sim_steps_per_s = (
        steps_timed / steady_t if steady_t > 0 and steps_timed > 0 else float("nan")
    )
    res.actors = actors_out
    if out is not None:
        manifest = make_manifest(
            **settings,
            complete=True,
            resumed_from={"piece": start_piece, "chunk": start_chunk},
            eval_kind=res.eval_kind,
            target=res.target,
            wall_s=wall,
            first_chunk_s=first_chunk_s,
            sim_steps=total_steps,
            sim_steps_per_s=res.sim_steps_per_s,
            steady_sim_steps_per_s=res.steady_sim_steps_per_s,
            summary=res.summary,
        )
        write_outputs(res, out, manifest, chunks_done=done)
        (out / CHECKPOINT).unlink(missing_ok=True)  # large, and of no use once finished
    if print_table:
        print(format_table(res.summary, list(grid)))
        print(
            f"target return {res.target:.1f}; {n_runs} runs x {C} chunks in {wall:.1f} s "
            f"({res.sim_steps_per_s:,.0f} sim steps/s)"
            + (f"; outputs in {out_dir}" if out_dir is not None else "")
        )
        n_bad = int(np.sum(res.diverged != ""))
        if n_bad:
            print(f"{n_bad} of {n_runs} runs diverged (NaN or inf): see the 'diverged' column")
    return res


__all__ = [
    "SWEEPABLE",
    "STATIC",
    "SweepMemoryError",
    "SweepProgram",
    "SweepResult",
    "batch_hyper",
    "check_grid",
    "check_memory",
    "estimate_memory",
    "expand_grid",
    "grid_points",
    "load_grid_file",
    "make_program",
    "parse_grid",
    "run_keys",
    "run_sweep",
    "summarize",
]
