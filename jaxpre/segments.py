"""Uniform segments of expert demonstrations, sampled on the device: the pretraining batches.

``make_segment_sampler(demos, segment_length, batch_size)`` reads the arrays of a
``jaxpre.demos.format.Demonstrations`` (validated for that segment length) once onto the
device and returns a ``SegmentSampler``: ``sampler(key) -> Segments``, pure and jittable.
The agents take a sampler's ``apply`` and ``arrays``; they never read a file.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpre.errors import DemoError


class Segments(NamedTuple):
    """A batch of expert segments. ``mask`` is 1.0 on real steps, 0.0 on padding."""

    obs: jax.Array  # [B, L, *obs_shape]  (uint8 stays uint8)
    action: jax.Array  # [B, L, *act_shape]
    mask: jax.Array  # [B, L] float32


def _gather(arrays: dict, idx: jax.Array, frame_stack: int | None) -> tuple:
    action = arrays["action"][idx]
    if not frame_stack:
        return arrays["obs"][idx], action
    offsets = jnp.arange(frame_stack, dtype=jnp.int32) - (frame_stack - 1)  # oldest first
    rows = idx[..., None] + offsets  # [..., K]
    # before the stack's start (the episode's, or a reset inside it): zeros
    valid = offsets + arrays["stack_step"][idx][..., None] >= 0
    frames = arrays["obs"][jnp.maximum(rows, 0)]  # [..., K, H, W]
    valid = valid.reshape(valid.shape + (1,) * (frames.ndim - valid.ndim))
    return jnp.where(valid, frames, jnp.zeros((), frames.dtype)), action


def _indices(arrays: dict, key: jax.Array, cfg: tuple) -> tuple[jax.Array, jax.Array]:
    length, batch, full, _ = cfg
    t = jnp.arange(length, dtype=jnp.int32)
    if full:
        e = jax.random.randint(key, (batch,), 0, arrays["ep_start"].shape[0])
        start, ep_len = arrays["ep_start"][e], arrays["ep_len"][e]
        mask = t[None, :] < ep_len[:, None]
        idx = start[:, None] + jnp.minimum(t[None, :], ep_len[:, None] - 1)  # pad: last step
        return idx, mask.astype(jnp.float32)
    k = jax.random.randint(key, (batch,), 0, arrays["starts"].shape[0])
    idx = arrays["starts"][k][:, None] + t[None, :]
    return idx, jnp.ones((batch, length), jnp.float32)


def _sample(arrays: dict, key: jax.Array, cfg: tuple) -> Segments:
    idx, mask = _indices(arrays, key, cfg)
    obs, action = _gather(arrays, idx, cfg[3])
    return Segments(obs=obs, action=action, mask=mask)


_sample_jit = jax.jit(_sample, static_argnums=2)
_indices_jit = jax.jit(_indices, static_argnums=2)


@dataclasses.dataclass(frozen=True, eq=False)
class SegmentSampler:
    """``sampler(key) -> Segments``: pure, jittable, data already on the device.

    Called from Python, the device arrays go in as arguments of one cached executable.
    Called inside your own ``jit``, closed-over arrays become constants of that
    program; for large datasets prefer ``sampler.apply(sampler.arrays, key)`` with
    ``arrays`` passed in as a (pytree) argument.
    """

    arrays: dict  # jnp arrays: obs, action, stack_step, starts | ep_start, ep_len
    segment_length: int
    batch_size: int
    full_episode: bool
    frame_stack: int | None

    @property
    def _cfg(self) -> tuple:
        return (self.segment_length, self.batch_size, self.full_episode, self.frame_stack)

    def __call__(self, key: jax.Array) -> Segments:
        return _sample_jit(self.arrays, key, self._cfg)

    def apply(self, arrays: dict, key: jax.Array) -> Segments:
        """Pure form with the data as an explicit argument."""
        return _sample(arrays, key, self._cfg)

    def indices(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Row indices into the flat demonstration arrays, and the mask, for ``key``."""
        return _indices_jit(self.arrays, key, self._cfg)


def make_segment_sampler(
    demos, segment_length: int | None, batch_size: int, full_episode=False
) -> SegmentSampler:
    """Uniform segments of ``segment_length`` steps that never cross an episode boundary.

    Starts are uniform over all (episode, t) with 0 <= t <= len - L. With
    ``full_episode=True`` the length is the longest episode's (``segment_length`` must
    be None or equal to it), each segment starts at t=0 of a uniformly drawn episode,
    and steps past that episode's end have mask 0 (their obs/action repeat its last step).
    """
    if batch_size < 1:
        raise DemoError(f"batch_size must be >= 1, got {batch_size}")
    lengths = demos.episode_lengths
    starts = demos.episode_starts
    base = {
        "obs": jnp.asarray(demos.obs),
        "action": jnp.asarray(demos.action),
        "stack_step": jnp.asarray(demos.stack_steps, jnp.int32),
    }
    if full_episode:
        demos.validate()
        longest = int(lengths.max())
        if segment_length is not None and int(segment_length) != longest:
            raise DemoError(
                f"full_episode segments are as long as the longest episode ({longest}), "
                f"got segment_length={segment_length}"
            )
        arrays = {
            **base,
            "ep_start": jnp.asarray(starts, jnp.int32),
            "ep_len": jnp.asarray(lengths, jnp.int32),
        }
        return SegmentSampler(arrays, longest, int(batch_size), True, demos.frame_stack)
    if segment_length is None:
        raise DemoError("segment_length is required unless full_episode=True")
    length = int(segment_length)
    demos.validate(segment_length=length)
    valid = np.concatenate(
        [s + np.arange(n - length + 1) for s, n in zip(starts, lengths, strict=True)]
    )
    arrays = {**base, "starts": jnp.asarray(valid, jnp.int32)}
    return SegmentSampler(arrays, length, int(batch_size), False, demos.frame_stack)
