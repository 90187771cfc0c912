"""ACER's host driver: :func:`host_rollout` (acting through the host loop over
``HostAtari``), :func:`train_acer` (a run through ``jaxpre.train.run_training``), its saved
policy (:func:`save_acer_policy`, :func:`load_acer_policy`, :func:`make_policy_fn`) and
:func:`bench`, the env steps/s of whole iterations."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpre import acer_replay
from jaxpre.acer_replay import ReplayState
from jaxpre.agents.acer import (
    FINITE_METRICS,
    ACERConfig,
    ACERHyper,
    ACERState,
    expert_by_select,
    init,
)
from jaxpre.agents.acer_iteration import (
    Rollout,
    _use_fused_updates,
    init_env_carry,
    iteration,
    make_fns,
    make_fused_chunk,
    make_fused_rollout,
)
from jaxpre.envs import atari
from jaxpre.errors import UserError
from jaxpre.finite import all_finite
from jaxpre.policies import read_params, read_policy_meta, save_policy
from jaxpre.segments import make_segment_sampler
from jaxpre.train import make_manifest, run_training

# --------------------------------------------------------------------------------------
# Host driver
# --------------------------------------------------------------------------------------


def host_rollout(env: atari.HostAtari, act_fn, params, key, t0: int, rollout_len: int):
    """Runs ``rollout_len`` steps of the host env. Returns a numpy :class:`Rollout`."""
    obs, first, action, reward, disc, valid, mu = ([] for _ in range(7))
    for i in range(rollout_len):
        obs.append(env.obs)
        first.append(env.first)
        a, m = act_fn(params, env.obs, key, t0 + i)
        a = np.asarray(a)
        st, v = env.step(a)
        action.append(a)
        reward.append(atari.clip_reward(st.reward))
        disc.append(1.0 - st.terminated.astype(np.float32))
        valid.append(v.astype(np.float32))
        mu.append(np.asarray(m))
    obs.append(env.obs)
    first.append(env.first)
    st = lambda xs: np.stack(xs, 1)
    return Rollout(st(obs), st(first), st(action), st(reward), st(disc), st(valid), st(mu))


@struct.dataclass
class ACERCarry:
    """Everything a checkpoint holds: learner, replay (uint8 frames) and iteration count."""

    state: ACERState
    replay: ReplayState
    iteration: chex.Array  # int32


def _as_sampler(demos, config: ACERConfig):
    if demos is None or hasattr(demos, "apply"):
        return demos
    return make_segment_sampler(demos, config.demo_len, config.demo_batch)


def _ended(episodes, returns: list, lengths: list) -> None:
    """Appends the raw return and length of each episode that ended in ``episodes``
    (``done`` / ``ret`` / ``length`` arrays of any matching shape, from fused acting)."""
    done = np.asarray(episodes["done"])
    returns += np.asarray(episodes["ret"])[done].tolist()
    lengths += np.asarray(episodes["length"])[done].tolist()


def xla_env_available() -> bool:
    """Whether ALE's .xla() can run on jax's default backend (CPU always; GPU only with a
    CUDA build of ale-py)."""
    import ale_py

    backend = jax.default_backend()
    return backend == "cpu" or (backend == "gpu" and hasattr(ale_py._ale_py, "VectorXLAStepGPU"))


def train_acer(
    config: ACERConfig,
    hyper: ACERHyper,
    seed: int = 0,
    demos=None,
    run_dir=None,
    *,
    num_iterations: int | None = None,
    iterations_per_chunk: int = 50,
    checkpoint_every: int = 10,
    resume: bool = True,
    progress: bool = True,
    progress_fn: Callable[[int, dict], None] | None = None,
    max_wall_s: float | None = None,
):
    """Trains ACER on ``config.game`` through ``jaxpre.train.run_training``.

    Returns ``(ACERCarry, rows)``, one row per chunk of ``iterations_per_chunk``
    iterations: the mean losses of its updates, ``frames`` (emulator frames so far),
    ``env_steps``, ``updates``, ``episodes`` and ``episode_return`` (mean raw return of
    the training episodes that ended in the chunk; absent when none did).

    ``demos``: None, a ``jaxpre.demos.format.Demonstrations`` with ``frame_stack=4`` (segments of
    ``config.demo_len``, ``config.demo_batch`` per update), or a ready ``SegmentSampler``.

    Resume: checkpoints hold the learner and the replay. The ALE's own state cannot be
    saved, so a resumed run restarts its envs (seeded from ``seed`` and the iteration) and
    marks the replay's last stored step invalid (its successor is gone). It continues the
    same run, but is not bit-identical to an uninterrupted one.
    """
    hyper.validate()
    sampler = _as_sampler(demos, config)
    if sampler is None and config.fresh_optimizer_after_pretraining:
        # no demonstrations, no pretraining: the baseline keeps its one optimiser throughout
        # (the authors' use_expert=False run builds no second one to switch from)
        config = dataclasses.replace(config, fresh_optimizer_after_pretraining=False)
    num_actions = atari.num_actions(config.game)
    fns = make_fns(config, num_actions, sampler.apply if sampler is not None else None)
    demo_arrays = sampler.arrays if sampler is not None else None
    k_init, k_act = jax.random.split(jax.random.PRNGKey(seed))
    carry0 = ACERCarry(
        state=init(config, num_actions, k_init),
        replay=acer_replay.init(config.num_envs, config.replay_frames_per_env, num_actions),
        iteration=jnp.zeros((), jnp.int32),
    )
    h = hyper.as_arrays()
    n_iter = config.num_iterations if num_iterations is None else int(num_iterations)
    per_chunk = max(1, min(int(iterations_per_chunk), n_iter))
    num_chunks = -(-n_iter // per_chunk)
    t = config.rollout_len
    if config.fused_env and not xla_env_available():
        config = dataclasses.replace(config, fused_env=False)
    fused_updates = _use_fused_updates(config)
    sample_fn = sampler.apply if sampler is not None else None
    # The host loop with the expert gradient by a select (XLA:CPU): once pretraining is over
    # its updates run the program built without demonstrations, which gives the same update
    # (the select keeps zeros then) without computing the expert gradient.
    switch_after = sampler is not None and not fused_updates and expert_by_select()
    finite_fn = jax.jit(all_finite)
    live: dict[str, Any] = {}

    def start_env(it: int):
        env_seed = seed + 1_000_003 * it  # == seed for a fresh run
        if config.fused_env:
            env, ec, step_fn = init_env_carry(config, env_seed)
            live.update(env=env, carry=ec, rollout=make_fused_rollout(config, num_actions, step_fn))
            if fused_updates:
                live["chunk"] = make_fused_chunk(config, num_actions, step_fn, sample_fn)
        else:
            live.update(env=atari.HostAtari(config.env_spec, seed=env_seed))

    def chunk_fn(c: ACERCarry):
        it0 = int(c.iteration)
        state, replay = c.state, c.replay
        if "env" not in live:
            start_env(it0)
            if it0 > 0:  # resumed: the last stored step's successor is lost
                replay = acer_replay.mark_last_invalid(replay)
        ms, returns, lengths = [], [], []
        its = range(it0, min(it0 + per_chunk, n_iter))
        if fused_updates:
            out = live["chunk"](
                state, replay, live["carry"], demo_arrays, h, k_act, jnp.arange(its.start, its.stop)
            )
            state, replay, live["carry"] = out.state, out.replay, out.env
            metrics = jax.device_get(out.metrics)
            ms = [{k: v[i] for k, v in metrics.items()} for i in range(len(its))]
            _ended(out.episodes, returns, lengths)
        else:
            for it in its:
                if config.fused_env:
                    ec, rollout, eps = live["rollout"](state.params, live["carry"], k_act, it * t)
                    live["carry"] = ec
                    _ended(eps, returns, lengths)
                else:
                    rollout = host_rollout(live["env"], fns.act, state.params, k_act, it * t, t)
                    r, ln = live["env"].pop_completed()
                    returns += r
                    lengths += ln
                f, d = fns, demo_arrays
                if switch_after and int(state.step) >= hyper.pretrain_updates:
                    f, d = make_fns(config, num_actions, None), None
                state, replay, m = iteration(f, config, state, replay, rollout, d, h)
                ms.append(m)
        n_done = its.stop
        row = {k: float(np.mean([m[k] for m in ms])) for k in ms[0] if k != "updates"}
        row.update(
            updates=int(state.step),
            env_steps=n_done * t * config.num_envs,
            frames=n_done * config.frames_per_iteration,
            episodes=len(returns),
        )
        if returns:
            row["episode_return"] = float(np.mean(returns))
            row["episode_length"] = float(np.mean(lengths))
        row["params_finite"] = float(finite_fn((state.params, state.avg_params)))
        return ACERCarry(state, replay, jnp.asarray(n_done, jnp.int32)), row

    manifest = make_manifest(
        algo="acer",
        seed=seed,
        config=config,
        hyper=hyper,
        num_actions=num_actions,
        demos=None if demos is None or not hasattr(demos, "metadata") else demos.metadata,
    )
    try:
        return run_training(
            state=carry0,
            chunk_fn=chunk_fn,
            num_chunks=num_chunks,
            run_dir=run_dir,
            manifest=manifest,
            resume=resume,
            checkpoint_every=checkpoint_every,
            progress=progress,
            desc=f"acer {config.game}" + (" +demos" if demos is not None else ""),
            steps_key="frames",
            return_key="episode_return",
            progress_fn=progress_fn,
            max_wall_s=max_wall_s,
            finite_keys=FINITE_METRICS,
        )
    finally:
        if "env" in live:
            live["env"].close()


def make_policy_fn(config: ACERConfig, params, num_actions: int, seed: int = 0):
    """A host policy ``obs uint8 [E, 4, 84, 84] -> int32 actions [E]`` sampling from the
    learned softmax policy (e.g. for ``jaxpre.demos.collect.collect_host``)."""
    fns = make_fns(config, num_actions)
    key = jax.random.PRNGKey(seed)
    counter = [0]

    def policy(obs):
        a, _ = fns.act(params, jnp.asarray(obs), key, counter[0])
        counter[0] += 1
        return np.asarray(a)

    return policy


# --------------------------------------------------------------------------------------
# Saved policies
# --------------------------------------------------------------------------------------


# the env settings a policy was trained in; saved with it, so that demonstrations are
# recorded in the same env (a policy file without them was trained with the defaults)
ENV_SETTINGS = (
    "sticky",
    "max_episode_frames",
    "noop_max",
    "episodic_life",
    "use_fire_reset",
    "life_loss_reset",
)


_CONFIG_DEFAULTS = {f.name: f.default for f in dataclasses.fields(ACERConfig)}


def save_acer_policy(path, params, config: ACERConfig, num_actions: int, extra=None):
    """Saves the ACER network in ``jaxpre.policies``' folder format (algo 'acer'), with the
    env settings it was trained in (``extra["env_settings"]``)."""
    settings = {k: getattr(config, k) for k in ENV_SETTINGS}
    extra = {**(extra or {}), "env_settings": settings}
    return save_policy(
        path,
        params,
        algo="acer",
        env=config.game,
        backend="ale-py",
        observation_size=int(np.prod(atari.OBS_SHAPE)),
        action_size=num_actions,
        hidden=[config.hidden],
        extra=extra,
    )


def check_atari_demos(d, config: ACERConfig, path) -> None:
    """Refuses demonstrations ACER cannot learn from (not discrete 4-frame Atari ones, or of
    another action set than ``config.game``'s) and warns where the file records an expert
    trained in other env settings than ``config``'s (sticky actions, life-loss terminals,
    FIRE at reset, ...: the demonstrations then come from another MDP than the learner's).
    Files without a record of their expert are not compared; a setting the expert's record
    lacks (it was saved before policies recorded it) counts as its default, as
    :func:`load_acer_policy` reads it."""
    if d.frame_stack != 4 or not d.discrete:
        raise UserError(f"{path}: ACER needs discrete Atari demos with frame_stack=4")
    n_act = d.metadata.get("num_actions")
    if n_act is not None and int(n_act) != atari.num_actions(config.game):
        raise UserError(
            f"{path}: {n_act} actions, {config.game} has {atari.num_actions(config.game)}"
        )
    policy = (d.metadata.get("extra") or {}).get("policy")
    if not isinstance(policy, dict):
        return  # no record of a jaxpre expert: nothing to compare
    recorded = (policy.get("extra") or {}).get("env_settings") or {}
    # a setting the policy file does not record (saved before it existed) was the default,
    # as load_acer_policy reads it
    recorded = {**{k: _CONFIG_DEFAULTS[k] for k in ENV_SETTINGS}, **recorded}
    other = {
        k: (v, getattr(config, k))
        for k, v in recorded.items()
        if k in ENV_SETTINGS and v != getattr(config, k)
    }
    if other:
        diff = ", ".join(f"{k}={v!r} (here {h!r})" for k, (v, h) in sorted(other.items()))
        print(
            f"jaxpre: warning: {path} was recorded by an expert trained with {diff}",
            file=sys.stderr,
        )


def load_acer_policy(path):
    """Returns ``(config, params, meta)`` from a folder written by :func:`save_acer_policy`."""
    d = Path(path)
    meta = read_policy_meta(d)
    if meta.get("algo") != "acer":
        raise UserError(f"{d}: algo {meta.get('algo')!r}, expected 'acer'")
    try:
        settings = dict((meta.get("extra") or {}).get("env_settings") or {})
        unknown = sorted(set(settings) - set(ENV_SETTINGS))
        if unknown:
            raise UserError(f"{d}/policy.json: unknown env settings {unknown}")
        config = ACERConfig(game=meta["env"], hidden=int(meta["hidden"][0]), **settings)
        n_act = int(meta["action_size"])
    except (KeyError, IndexError, TypeError, ValueError) as e:
        if isinstance(e, UserError):
            raise
        raise UserError(f"{d}/policy.json is not a policy description ({e!r})") from None
    template = init(config, n_act, jax.random.PRNGKey(0)).params
    return config, read_params(d, template), meta


# --------------------------------------------------------------------------------------
# Benchmark
# --------------------------------------------------------------------------------------


BENCH_MODES = {
    "fused": dict(fused_env=True, fused_updates=True),  # one program per chunk
    "xla-act": dict(fused_env=True, fused_updates=False),  # jitted acting, host updates
    "host": dict(fused_env=False, fused_updates=False),  # host env loop, host updates
}


def bench(
    num_envs: int = 4, iterations: int = 10, mode: str = "fused", seed: int = 0,
    env_threads: int = 0,
):  # fmt: skip
    """Env steps/s of whole ACER iterations (paper network, 20-step rollouts, replay ratio
    4) in one of :data:`BENCH_MODES`: a first chunk of ``iterations`` (compile and warm-up),
    then a timed chunk of ``iterations``. ``env_threads``: the emulator batch's worker
    threads (``ACERConfig.env_threads``; 0: ALE's default). Returns a dict."""
    if mode not in BENCH_MODES:
        raise ValueError(f"mode must be one of {sorted(BENCH_MODES)}, got {mode!r}")
    config = ACERConfig(num_envs=num_envs, replay_frames_per_env=500, env_threads=env_threads)
    return {
        "num_envs": num_envs,
        "mode": mode,
        **_bench_config(config, iterations, mode, seed),
        "env_threads": env_threads,
        "device": jax.devices()[0].device_kind,
    }


def bench_parts(
    num_envs: int = 16, iterations: int = 50, seed: int = 0, env_threads: int = 0,
    chunk_mode: str = "fused", config_overrides: dict | None = None,
):  # fmt: skip
    """Where an iteration's time goes, each part timed apart in this process, then the
    whole: acting (``iterations`` jitted rollouts through ALE's FFI, fixed parameters: the
    CNN's forward passes and the emulators, one after the other as in a chunk), on-policy
    updates (as many as a chunk's iterations make, chained on one rollout batch), replay
    updates (a sequence sampled from a store of the rollouts, then the update), the sampling
    alone, and ``chunk_mode``'s chunk (:func:`bench`). Milliseconds per iteration; the
    parts' sum against the chunk's says how much of it is neither (host waits, launches),
    and the acting against raw ALE (timed by the caller) what the forward passes add."""
    import time

    if chunk_mode not in BENCH_MODES:
        raise ValueError(f"chunk_mode must be one of {sorted(BENCH_MODES)}, got {chunk_mode!r}")
    settings = dict(num_envs=num_envs, replay_frames_per_env=500, env_threads=env_threads)
    config = ACERConfig(**{**settings, **(config_overrides or {})}, **BENCH_MODES["xla-act"])
    if not xla_env_available():
        raise UserError("bench_parts needs ALE's FFI interface (ale_py[xla]) on this backend")
    n_act = atari.num_actions(config.game)
    t, e = config.rollout_len, config.num_envs
    k_init, key = jax.random.split(jax.random.PRNGKey(seed))
    state = init(config, n_act, k_init)
    replay = acer_replay.init(e, config.replay_frames_per_env, n_act)
    h = ACERHyper().as_arrays()
    fns = make_fns(config, n_act)
    env, ec, step_fn = init_env_carry(config, seed)
    rollout = make_fused_rollout(config, n_act, step_fn)

    def timed(fn, n):
        out = fn(0)  # compile and warm up
        jax.block_until_ready(out)
        t0 = time.perf_counter()
        for i in range(1, n + 1):
            out = fn(i)
        jax.block_until_ready(out)
        return (time.perf_counter() - t0) / n * 1e3

    rollouts = []

    def act(i):
        nonlocal ec
        ec, ro, _ = rollout(state.params, ec, key, i * t)
        rollouts.append(ro)
        return ro.obs

    act_ms = timed(act, iterations)
    for ro in rollouts:
        replay = fns.add(replay, ro)
    batch = rollouts[-1].batch()
    ratio = float(config.replay_ratio)
    n_replay = max(1, round(iterations * ratio))

    def on_policy(i):
        nonlocal state
        state, m = fns.update(state, batch, None, h)
        return m

    def replay_update(i):
        nonlocal state
        state, m = fns.update(
            state, fns.sample(replay, jax.random.fold_in(key, 10_000 + i)), None, h
        )
        return m

    update_ms = timed(on_policy, iterations)
    replay_ms = timed(replay_update, n_replay)
    sample_ms = timed(lambda i: fns.sample(replay, jax.random.fold_in(key, 20_000 + i)), n_replay)
    del env  # the FFI env, kept alive until the rollouts are done
    chunk = _bench_config(config, iterations, chunk_mode, seed)
    chunk_ms = t * e / chunk["env_steps_per_s"] * 1e3
    n_rep = chunk["updates_per_iteration"] - 1.0  # replay updates per iteration, measured
    parts = act_ms + update_ms + n_rep * replay_ms
    return {
        "num_envs": num_envs,
        "rollout_len": t,
        "iterations": iterations,
        "chunk_mode": chunk_mode,
        "act_ms": act_ms,
        "on_policy_update_ms": update_ms,
        "replay_update_ms": replay_ms,
        "replay_sample_ms": sample_ms,
        "replay_updates_per_iteration": n_rep,
        "parts_ms": parts,
        "chunk_ms": chunk_ms,
        "other_ms": chunk_ms - parts,
        "chunk_env_steps_per_s": chunk["env_steps_per_s"],
        "env_threads": env_threads,
        "device": jax.devices()[0].device_kind,
    }


def _bench_config(config: ACERConfig, iterations: int, mode: str, seed: int) -> dict:
    """:func:`bench`'s timing of ``config`` in ``mode``: a first chunk of ``iterations``
    (compile and warm-up), then a timed one."""
    config = dataclasses.replace(config, **BENCH_MODES[mode])
    _, rows = train_acer(
        config, ACERHyper(), seed, num_iterations=2 * iterations,
        iterations_per_chunk=iterations, progress=False,
    )  # fmt: skip
    steps = iterations * config.rollout_len * config.num_envs
    updates = rows[1]["updates"] - rows[0]["updates"]
    return {
        "env_steps_per_s": steps / rows[1]["wall_s"],
        "updates_per_s": updates / rows[1]["wall_s"],
        "updates_per_iteration": updates / iterations,
        "first_chunk_s": rows[0]["wall_s"],
    }
