"""ACER sequence replay on uint8 single frames, as pure (jittable) functions on pytrees.

Each environment gets its own circular store of ``capacity`` steps (the paper: 5000 frames
per ACER thread). A step stores only the newest 84x84 frame of its observation, never the
4-frame stack, plus a ``first`` flag (a frame stack starts at this observation: a reset,
or the end of the life-loss reset's forced steps), the action, the clipped reward,
``discount = 1 - terminated``, ``valid`` (False for the NEXT_STEP autoreset step whose
action ALE ignored and for forced steps, see :mod:`jaxpre.envs.atari`) and the behaviour
policy probabilities ``mu``.

The stacked observation of step t is rebuilt from frames t-3..t, zeroing every frame older
than the most recent ``first`` flag in (t-3, t]: exactly what ALE does at a reset (and the
life-loss reset's masking), so the rebuilt stack equals what the env gave, bit for bit
(tested).

:func:`sample` returns, per environment, one sequence of ``seq_len`` steps plus the
bootstrap observation (``obs`` has ``seq_len + 1`` entries). A sequence may contain an
episode end; no *valid* transition in it spans two episodes, because the one step that
does (the autoreset step) carries ``valid = 0``. Learners must mask it out and cut their
traces there (``jaxpre.agents.acer`` sets rho = 0 on it).

Logical step indices grow forever (``count``); physical slot = logical % capacity.
"""

from __future__ import annotations

from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
from flax import struct

STACK = 4


class SeqBatch(NamedTuple):
    """A batch of sequences, the learner's input (on-policy rollouts have the same form).

    obs: uint8 [B, T+1, 4, 84, 84]; action: int32 [B, T]; reward (clipped), discount,
    valid: float32 [B, T]; mu: float32 [B, T, A].
    """

    obs: chex.Array
    action: chex.Array
    reward: chex.Array
    discount: chex.Array
    valid: chex.Array
    mu: chex.Array


@struct.dataclass
class ReplayState:
    frames: chex.Array  # uint8 [E, N, 84, 84]
    first: chex.Array  # bool [E, N]
    action: chex.Array  # int32 [E, N]
    reward: chex.Array  # float32 [E, N]
    discount: chex.Array  # float32 [E, N]
    valid: chex.Array  # bool [E, N]
    mu: chex.Array  # float32 [E, N, A]
    count: chex.Array  # int32 [], logical index of the next write (same for every env)

    @property
    def capacity(self) -> int:
        return self.frames.shape[1]

    @property
    def num_envs(self) -> int:
        return self.frames.shape[0]


def init(num_envs: int, capacity: int, num_actions: int, frame_shape=(84, 84)) -> ReplayState:
    if capacity < 2 * STACK:
        raise ValueError(f"capacity must be >= {2 * STACK}, got {capacity}")
    e, n = num_envs, capacity
    return ReplayState(
        frames=jnp.zeros((e, n, *frame_shape), jnp.uint8),
        first=jnp.zeros((e, n), bool),
        action=jnp.zeros((e, n), jnp.int32),
        reward=jnp.zeros((e, n), jnp.float32),
        discount=jnp.zeros((e, n), jnp.float32),
        valid=jnp.zeros((e, n), bool),
        mu=jnp.zeros((e, n, num_actions), jnp.float32),
        count=jnp.zeros((), jnp.int32),
    )


def add(state: ReplayState, frames, first, action, reward, discount, valid, mu) -> ReplayState:
    """Appends T steps for every env. ``frames`` uint8 [E, T, 84, 84] is the newest frame of
    each step's observation (``obs[:, :, -1]``); the other arrays are [E, T] ([E, T, A] for
    mu). The bootstrap observation of the last step is written by the next call."""
    e, t = action.shape
    chex.assert_shape(frames, (e, t, *state.frames.shape[2:]))
    if t > state.capacity:
        raise ValueError(f"cannot add {t} steps to a store of capacity {state.capacity}")
    slots = (state.count + jnp.arange(t)) % state.capacity

    def put(buf, x):
        return buf.at[:, slots].set(x.astype(buf.dtype))

    return state.replace(
        frames=put(state.frames, frames),
        first=put(state.first, first),
        action=put(state.action, action),
        reward=put(state.reward, reward),
        discount=put(state.discount, discount),
        valid=put(state.valid, valid),
        mu=put(state.mu, mu),
        count=state.count + t,
    )


def _start_range(state: ReplayState, seq_len: int):
    """Inclusive logical range [lo, hi] of valid sequence starts."""
    lo = jnp.maximum(0, state.count - state.capacity + (STACK - 1))
    hi = state.count - 1 - seq_len  # obs at start + seq_len must be stored
    return lo, hi


def can_sample(state: ReplayState, seq_len: int) -> chex.Array:
    lo, hi = _start_range(state, seq_len)
    return hi >= lo


def stack_frames(frames, first):
    """Rebuilds stacks from a run of frames.

    frames: [..., K + 3, H, W], first: [..., K + 3] -> uint8 [..., K, 4, H, W], where
    stack k holds frames k..k+3, with frames before a reset (``first``) zeroed.
    """
    k = frames.shape[-3] - (STACK - 1)
    win = jnp.arange(k)[:, None] + jnp.arange(STACK)[None, :]  # [K, 4]
    f = jnp.take(frames, win, axis=-3)  # [..., K, 4, H, W]
    fl = jnp.take(first, win, axis=-1).astype(jnp.int32)  # [..., K, 4]
    # slot j survives iff no reset at any later slot j+1..3 of the same window.
    later = jnp.concatenate([fl[..., 1:], jnp.zeros_like(fl[..., :1])], axis=-1)
    later_any = jnp.flip(jnp.cumsum(jnp.flip(later, -1), -1), -1) > 0
    keep = ~later_any
    return jnp.where(keep[..., None, None], f, jnp.zeros_like(f))


def gather(state: ReplayState, env_idx, start, seq_len: int):
    """Sequences of ``seq_len`` steps at logical ``start`` [B] of envs ``env_idx`` [B].
    Returns ``(SeqBatch, logical_idx [B, seq_len + 1])``."""
    n = state.capacity
    offs = jnp.arange(-(STACK - 1), seq_len + 1)  # T + 4 frames
    logical = start[:, None] + offs[None, :]  # [B, T+4]
    slots = logical % n
    e = env_idx[:, None]
    frames = state.frames[e, slots]  # [B, T+4, H, W]
    first = state.first[e, slots] | (logical == 0)  # the very first obs is a reset
    obs = stack_frames(frames, first)  # [B, T+1, 4, H, W]
    step_slots = slots[:, STACK - 1 : STACK - 1 + seq_len]
    batch = SeqBatch(
        obs=obs,
        action=state.action[e, step_slots],
        reward=state.reward[e, step_slots],
        discount=state.discount[e, step_slots],
        valid=state.valid[e, step_slots].astype(jnp.float32),
        mu=state.mu[e, step_slots],
    )
    return batch, logical[:, STACK - 1 :]


def sample(state: ReplayState, key, seq_len: int, batch_size: int | None = None):
    """Uniformly random sequences. ``batch_size=None``: one sequence per env (as ACER's
    per-thread replay). Only meaningful when :func:`can_sample` is true; otherwise start
    indices are clamped and the batch is garbage (callers gate on ``can_sample``).
    Returns ``(SeqBatch, logical_idx)``."""
    lo, hi = _start_range(state, seq_len)
    k_env, k_start = jax.random.split(key)
    if batch_size is None:
        env_idx = jnp.arange(state.num_envs)
        batch_size = state.num_envs
    else:
        env_idx = jax.random.randint(k_env, (batch_size,), 0, state.num_envs)
    start = jax.random.randint(k_start, (batch_size,), lo, jnp.maximum(hi, lo) + 1)
    return gather(state, env_idx, start, seq_len)


def mark_last_invalid(state: ReplayState) -> ReplayState:
    """Marks the newest stored step invalid (used when the env restarts, e.g. on resume,
    so the step whose successor observation was never stored is masked out)."""
    slot = (state.count - 1) % state.capacity
    ok = state.count > 0
    return state.replace(valid=state.valid.at[:, slot].set(state.valid[:, slot] & ~ok))
