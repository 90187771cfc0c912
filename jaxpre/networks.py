"""Flax network modules."""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp


class AtariCNN(nn.Module):
    """ACER's two-headed Nature CNN (Mnih et al. 2015 torso, Wang et al. 2016 heads).

    Input: uint8 ``[..., 4, 84, 84]`` (channel first, as ale-py returns it), scaled by 1/255
    inside. conv 32 8x8/4, conv 64 4x4/2, conv 64 3x3/1, dense 512, all ReLU, then two heads
    on the shared torso: policy logits ``[..., A]`` (softmax policy) and ``Q [..., A]``.
    Returns ``(logits, q)``.
    """

    num_actions: int
    hidden: int = 512
    features: tuple[int, ...] = (32, 64, 64)
    kernels: tuple[int, ...] = (8, 4, 3)
    strides: tuple[int, ...] = (4, 2, 1)

    @nn.compact
    def __call__(self, obs):
        batch_shape = obs.shape[:-3]
        x = obs.reshape((-1, *obs.shape[-3:])).astype(jnp.float32) / 255.0
        x = jnp.transpose(x, (0, 2, 3, 1))  # NCHW -> NHWC for flax convs
        init = nn.initializers.orthogonal(jnp.sqrt(2.0))
        for f, k, s in zip(self.features, self.kernels, self.strides, strict=True):
            x = nn.relu(nn.Conv(f, (k, k), (s, s), padding="VALID", kernel_init=init)(x))
        x = x.reshape((x.shape[0], -1))
        x = nn.relu(nn.Dense(self.hidden, kernel_init=init)(x))
        head = nn.initializers.orthogonal(0.01)
        logits = nn.Dense(self.num_actions, kernel_init=head, name="policy")(x)
        q = nn.Dense(self.num_actions, kernel_init=nn.initializers.orthogonal(1.0), name="q")(x)
        return (
            logits.reshape((*batch_shape, self.num_actions)),
            q.reshape((*batch_shape, self.num_actions)),
        )
