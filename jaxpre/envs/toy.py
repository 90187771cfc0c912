"""``toy``: a physics-free stand-in for the MuJoCo tasks, for tests and smoke runs of the
machinery (sweeps, evaluation, checkpoints, the experiment scripts) where the physics is
beside the point.

It has halfcheetah's sizes (17 observations, 6 actions in [-1, 1]), so configs and
demonstration files written for halfcheetah carry over, and its step compiles in about a
second on a CPU, where an MJX step takes tens of seconds. The dynamics are a damped linear
system with a bounded input: ``x' = 0.9 x + 0.1 tanh(B a)`` with a fixed ``B``; the
observation is ``x``, the reward ``x'[0] - 0.05 |a|^2`` (push the first coordinate up at
little cost), and the episode terminates when ``x'[1] > 0.3`` (as hopper falls), which
random actions reach now and then and a good policy avoids. Initial states are uniform in
``[-0.1, 0.1]``.

``ToyEnv`` answers the few members of a Brax env that ``jaxpre.envs.brax.VecEnv`` uses
(``reset``, ``step``, ``action_size``; a Brax ``State`` with the array ``x`` as its
``pipeline_state``); build it through ``make_env("toy")``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

OBS_SIZE = 17
ACTION_SIZE = 6
DECAY = 0.9
GAIN = 0.1
ACTION_COST = 0.05
FALL = 0.3


def input_matrix() -> np.ndarray:
    """The fixed ``B`` (``[OBS_SIZE, ACTION_SIZE]``): every coordinate driven by a mix of
    the actions, the same on every call."""
    return np.random.default_rng(0).normal(size=(OBS_SIZE, ACTION_SIZE)).astype(np.float32)


class ToyEnv:
    """One unbatched toy env (``VecEnv`` vmaps it)."""

    observation_size = OBS_SIZE
    action_size = ACTION_SIZE

    def __init__(self):
        self._b = jnp.asarray(input_matrix())

    def reset(self, key: jax.Array) -> State:
        x = jax.random.uniform(key, (OBS_SIZE,), jnp.float32, -0.1, 0.1)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=x, obs=x, reward=zero, done=zero, metrics={}, info={})

    def step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(action, -1.0, 1.0)
        x = DECAY * state.pipeline_state + GAIN * jnp.tanh(self._b @ action)
        reward = x[0] - ACTION_COST * jnp.sum(action**2)
        done = (x[1] > FALL).astype(jnp.float32)
        return state.replace(pipeline_state=x, obs=x, reward=reward, done=done)
