"""A uniform replay buffer as pure functions on pytrees, usable inside jit, scan and vmap.

flashbax 0.1.3 would do, but a flat circular buffer is 40 lines, has no extra dependency,
and vmaps over a sweep's batch axis as plainly as any other array in the train state.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Buffer:
    data: object  # pytree of arrays [capacity, ...]
    ptr: jax.Array  # int32, next write position
    size: jax.Array  # int32, number of filled rows

    @property
    def capacity(self) -> int:
        return jax.tree.leaves(self.data)[0].shape[0]


def buffer_init(example, capacity: int) -> Buffer:
    """An empty buffer whose rows look like ``example`` (a pytree of unbatched arrays)."""
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example
    )
    return Buffer(data=data, ptr=jnp.int32(0), size=jnp.int32(0))


def buffer_add(buf: Buffer, batch) -> Buffer:
    """Write a batch (pytree of arrays ``[n, ...]``) at the write position, wrapping around."""
    n = jax.tree.leaves(batch)[0].shape[0]
    cap = buf.capacity
    if n > cap:
        raise ValueError(f"cannot add {n} rows to a buffer of capacity {cap}")
    idx = (buf.ptr + jnp.arange(n, dtype=jnp.int32)) % cap
    data = jax.tree.map(lambda d, x: d.at[idx].set(x.astype(d.dtype)), buf.data, batch)
    return Buffer(data=data, ptr=(buf.ptr + n) % cap, size=jnp.minimum(buf.size + n, cap))


def buffer_sample(buf: Buffer, key: jax.Array, batch_size: int):
    """Rows drawn uniformly with replacement from the filled part of the buffer."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buf.size, 1))
    return jax.tree.map(lambda d: d[idx], buf.data)
