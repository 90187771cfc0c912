"""One ACER iteration, built from the pure pieces of ``jaxpre.agents.acer``.

* :func:`make_fns` -> the jitted pieces (act, update, replay add, replay sample), built once
  per config; :func:`iteration` -> one ACER iteration: add the rollout to the replay, one
  on-policy update, then ``Poisson(replay_ratio)`` replay updates, all through the *same*
  compiled ``update`` (see :func:`make_fns` for why the update loop is on the host)
* :func:`make_fused_rollout` (acting through ALE's ``.xla()`` inside one jitted ``scan``;
  the same rollouts as ``jaxpre.drivers.acer.host_rollout``'s host loop over ``HostAtari``)
  and :func:`make_fused_chunk` (whole iterations, acting included, as one jitted ``scan``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxpre import acer_replay
from jaxpre.acer_replay import ReplayState, SeqBatch
from jaxpre.agents.acer import (
    ACERConfig,
    ACERHyper,
    ACERState,
    act,
    make_network,
    update_step,
)
from jaxpre.envs import atari
from jaxpre.networks import AtariCNN

# --------------------------------------------------------------------------------------
# One iteration: rollout -> replay -> 1 + Poisson(replay_ratio) updates, one program
# --------------------------------------------------------------------------------------


class Rollout(NamedTuple):
    """One rollout of T steps in E envs, as the host loop or the fused acting produce it.

    obs uint8 [E, T+1, 4, 84, 84] (last: bootstrap obs), first bool [E, T+1] (a frame stack
    starts at the obs), action int32 [E, T], reward float32 [E, T] (clipped), discount
    float32 [E, T] (1 - terminated), valid float32 [E, T], mu float32 [E, T, A].
    """

    obs: chex.Array
    first: chex.Array
    action: chex.Array
    reward: chex.Array
    discount: chex.Array
    valid: chex.Array
    mu: chex.Array

    def batch(self) -> SeqBatch:
        return SeqBatch(self.obs, self.action, self.reward, self.discount, self.valid, self.mu)


DemoSampler = Callable[[Any, chex.Array], Any]  # (demo_arrays, key) -> Segments


class ACERFns(NamedTuple):
    """The jitted pieces of an ACER iteration (built once per config by :func:`make_fns`).

    act(params, obs, key, t) -> (action, mu); update(state, batch, demo_arrays, hyper) ->
    (state, metrics); add(replay, ...) -> replay (donated); sample(replay, key) -> SeqBatch;
    num_replay(key) -> Poisson(replay_ratio) draw.
    """

    act: Callable
    update: Callable
    add: Callable
    sample: Callable
    num_replay: Callable


@functools.lru_cache(maxsize=8)
def make_fns(
    config: ACERConfig, num_actions: int, sample_demos: DemoSampler | None = None
) -> ACERFns:
    """Builds (and caches, so each config compiles once per process) the jitted functions.

    ``sample_demos(demo_arrays, key)`` (e.g. ``jaxpre.segments.SegmentSampler.apply``) draws
    one demonstration batch per update, only inside the pretraining branch.

    Why updates are called from the host and not from a ``fori_loop`` inside one program:
    on XLA:CPU (jax 0.10.2) convolution *gradients* inside a while loop run ~30x slower
    than the same computation at top level (measured: 3.1 s vs 0.11 s for one CNN backward
    pass on 84 frames), so a loop of updates in one program is much slower on CPU. Acting
    (forward only) in a ``scan`` is unaffected; see :func:`make_fused_rollout`.
    """
    net = make_network(config, num_actions)
    t = config.rollout_len
    ratio = float(config.replay_ratio)
    return ACERFns(
        act=jax.jit(lambda p, o, k, i: act(net, p, o, jax.random.fold_in(k, i))),
        update=jax.jit(_make_update(config, net, sample_demos)),
        add=jax.jit(functools.partial(_add_rollout, t), donate_argnums=(0,)),
        sample=jax.jit(lambda r, k: acer_replay.sample(r, k, t)[0]),
        num_replay=jax.jit(lambda k: jax.random.poisson(k, ratio)),
    )


def _make_update(config: ACERConfig, net: AtariCNN, sample_demos: DemoSampler | None):
    """``update(state, batch, demo_arrays, hyper) -> (state, metrics dict)``, unjitted."""

    def update(state, batch, demo_arrays, hyper):
        key, k_d = jax.random.split(state.key)
        state = state.replace(key=key)
        demo = None
        if sample_demos is not None:
            demo = lambda: sample_demos(demo_arrays, k_d)
        state, m = update_step(config, net, state, batch, demo, hyper)
        return state, m._asdict()

    return update


def _add_rollout(t: int, replay: ReplayState, rollout: Rollout) -> ReplayState:
    return acer_replay.add(
        replay,
        rollout.obs[:, :t, -1],
        rollout.first[:, :t],
        rollout.action,
        rollout.reward,
        rollout.discount,
        rollout.valid > 0,
        rollout.mu,
    )


def _replay_ready(config: ACERConfig, replay: ReplayState):
    """Whether replay updates may run (a sequence can be sampled, replay_start reached)."""
    ok = acer_replay.can_sample(replay, config.rollout_len) & (replay.count >= config.replay_start)
    return ok & (config.replay_ratio > 0)


def iteration(
    fns: ACERFns,
    config: ACERConfig,
    state: ACERState,
    replay: ReplayState,
    rollout: Rollout,
    demo_arrays,
    hyper: ACERHyper,
):
    """One ACER iteration (Wang et al. Alg. 1): store the rollout, one on-policy update on it,
    then ``Poisson(replay_ratio)`` replay updates on sequences sampled from the store, all
    through the same compiled ``update``. Returns (state, replay, metrics): metrics are the
    mean over this iteration's updates, plus ``updates``."""
    replay = fns.add(replay, rollout)
    state, m = fns.update(state, rollout.batch(), demo_arrays, hyper)
    ms = [m]
    if bool(_replay_ready(config, replay)):
        n = int(fns.num_replay(jax.random.fold_in(state.key, 1)))
        for i in range(n):
            batch = fns.sample(replay, jax.random.fold_in(state.key, 2 + i))
            state, m = fns.update(state, batch, demo_arrays, hyper)
            ms.append(m)
    metrics = {k: np.mean([float(x[k]) for x in ms]) for k in ms[0]}
    metrics["updates"] = len(ms)
    return state, replay, metrics


# --------------------------------------------------------------------------------------
# Fused variant: acting through ALE's .xla() inside the same program
# --------------------------------------------------------------------------------------


@struct.dataclass
class EnvCarry:
    handle: chex.Array  # uint8 [8], ALE's FFI handle
    obs: chex.Array  # uint8 [E, 4, 84, 84]
    book: atari.Book  # the per-env bookkeeping, as HostAtari's (jax arrays)
    reset_machine: atari.ResetMachine | None = struct.field(pytree_node=False, default=None)


def init_env_carry(config: ACERConfig, seed: int):
    """Starts the ALE for fused acting. Returns (env, EnvCarry, step_fn); keep ``env`` alive."""
    spec = config.env_spec
    env, handle, obs, info, step_fn = atari.make_xla_env(spec, seed=seed)
    carry = EnvCarry(
        handle=handle,
        obs=jnp.asarray(obs),
        book=atari.init_book(jnp, info["lives"], info["episode_frame_number"]),
        reset_machine=atari.reset_machine(spec.game) if spec.life_loss_reset else None,
    )
    return env, carry, step_fn


def _fused_rollout(config, net, step_fn, params, env: EnvCarry, key, t0):
    def body(env, i):
        action, mu = act(net, params, env.obs, jax.random.fold_in(key, t0 + i))
        taken = atari.forced_actions(jnp, env.book, action, env.reset_machine)
        handle, (obs, r, term, trunc, info) = step_fn(env.handle, taken)
        r = r.astype(jnp.float32)
        book, out = atari.book_step(
            jnp,
            env.book,
            obs,
            r,
            term,
            trunc,
            info["lives"],
            info["episode_frame_number"],
            env.reset_machine,
        )
        rec = dict(
            obs=env.obs,
            first=env.book.first,
            action=action,
            reward=atari.clip_reward(r),
            discount=1.0 - term.astype(jnp.float32),
            valid=out.valid.astype(jnp.float32),
            mu=mu,
            done=out.logged,
            ep_return=out.ep_return,
            ep_length=out.ep_length,
        )
        return env.replace(handle=handle, obs=out.obs, book=book), rec

    env, rec = jax.lax.scan(body, env, jnp.arange(config.rollout_len))
    sw = lambda x: jnp.swapaxes(x, 0, 1)  # [T, E] -> [E, T]
    rollout = Rollout(
        obs=jnp.concatenate([sw(rec["obs"]), env.obs[:, None]], 1),
        first=jnp.concatenate([sw(rec["first"]), env.book.first[:, None]], 1),
        action=sw(rec["action"]),
        reward=sw(rec["reward"]),
        discount=sw(rec["discount"]),
        valid=sw(rec["valid"]),
        mu=sw(rec["mu"]),
    )
    episodes = dict(done=rec["done"], ret=rec["ep_return"], length=rec["ep_length"])
    return env, rollout, episodes


def make_fused_rollout(config: ACERConfig, num_actions: int, step_fn):
    """``rollout(params, env_carry, key, t0) -> (env_carry, Rollout, episodes)``: T steps of
    acting in the ALE through its ``.xla()`` FFI, as one jitted ``scan``; step i samples with
    ``fold_in(key, t0 + i)``, like :func:`host_rollout`, so both give identical rollouts.
    ``episodes`` holds [T, E] ``done`` flags and raw ``ret`` / ``length`` of episodes ending
    there."""
    net = make_network(config, num_actions)
    return jax.jit(lambda p, env, k, t0: _fused_rollout(config, net, step_fn, p, env, k, t0))


class FusedChunk(NamedTuple):
    """Output of a fused chunk: metrics are [K] per-iteration means over the iteration's
    updates (plus ``updates`` [K]); ``episodes`` holds [K, T, E] ``done``, ``ret``,
    ``length`` as in :func:`make_fused_rollout`."""

    state: ACERState
    replay: ReplayState
    env: EnvCarry
    metrics: dict
    episodes: dict


def make_fused_chunk(
    config: ACERConfig, num_actions: int, step_fn, sample_demos: DemoSampler | None = None
):
    """``chunk(state, replay, env, demo_arrays, hyper, key, its) -> FusedChunk``: the
    iterations ``its`` (int32 [K]) of ACER as one jitted ``scan``, acting included.

    Each iteration is exactly :func:`iteration` on a :func:`make_fused_rollout` rollout (same
    keys, same updates, same order); only the number of replay updates, a Poisson draw, is a
    ``fori_loop`` with a traced bound instead of a host loop, so the host waits once per
    chunk, not once per update. ``state`` and ``replay`` are donated.
    """
    net = make_network(config, num_actions)
    update = _make_update(config, net, sample_demos)
    t = config.rollout_len
    ratio = float(config.replay_ratio)

    def chunk(state, replay, env, demo_arrays, hyper, key, its):
        def one(carry, it):
            state, replay, env = carry
            env, rollout, eps = _fused_rollout(config, net, step_fn, state.params, env, key, it * t)
            replay = _add_rollout(t, replay, rollout)
            state, m = update(state, rollout.batch(), demo_arrays, hyper)
            n = jnp.where(
                _replay_ready(config, replay),
                jax.random.poisson(jax.random.fold_in(state.key, 1), ratio),
                0,
            )

            def replay_update(i, c):
                state, total = c
                batch = acer_replay.sample(replay, jax.random.fold_in(state.key, 2 + i), t)[0]
                state, m = update(state, batch, demo_arrays, hyper)
                return state, jax.tree.map(jnp.add, total, m)

            state, total = jax.lax.fori_loop(0, n, replay_update, (state, m))
            mean = {k: v / (n + 1).astype(v.dtype) for k, v in total.items()}
            return (state, replay, env), ({**mean, "updates": n + 1}, eps)

        (state, replay, env), (metrics, eps) = jax.lax.scan(one, (state, replay, env), its)
        return FusedChunk(state, replay, env, metrics, eps)

    return jax.jit(chunk, donate_argnums=(0, 1))


def _use_fused_updates(config: ACERConfig) -> bool:
    if not config.fused_env:
        return False
    if config.fused_updates is None:
        return jax.default_backend() != "cpu"
    return config.fused_updates
