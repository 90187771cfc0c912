"""Flax network modules."""

from __future__ import annotations

import flax.linen as nn
import jax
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


def _fan_in_uniform(scale: float | None = None):
    """Lillicrap et al.'s init: U(-1/sqrt(fan_in), 1/sqrt(fan_in)), or U(-scale, scale)."""

    def init(key, shape, dtype=jnp.float32):
        bound = scale if scale is not None else 1.0 / jnp.sqrt(shape[0])
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class MLPActor(nn.Module):
    """DDPG actor: ReLU hidden layers (400, 300), a tanh head scaled to the action bounds."""

    action_size: int
    hidden: tuple[int, ...] = (400, 300)
    action_low: float = -1.0
    action_high: float = 1.0

    @nn.compact
    def __call__(self, obs):
        x = obs
        for h in self.hidden:
            x = nn.relu(nn.Dense(h, kernel_init=_fan_in_uniform())(x))
        x = nn.Dense(self.action_size, kernel_init=_fan_in_uniform(3e-3))(x)
        half = (self.action_high - self.action_low) / 2.0
        mid = (self.action_high + self.action_low) / 2.0
        return mid + half * jnp.tanh(x)


class MLPCritic(nn.Module):
    """DDPG critic Q(s, a): the action enters at the second hidden layer (Lillicrap et al.)."""

    hidden: tuple[int, ...] = (400, 300)

    @nn.compact
    def __call__(self, obs, action):
        x = nn.relu(nn.Dense(self.hidden[0], kernel_init=_fan_in_uniform())(obs))
        x = jnp.concatenate([x, action], axis=-1)
        for h in self.hidden[1:]:
            x = nn.relu(nn.Dense(h, kernel_init=_fan_in_uniform())(x))
        return nn.Dense(1, kernel_init=_fan_in_uniform(3e-3))(x)[..., 0]
