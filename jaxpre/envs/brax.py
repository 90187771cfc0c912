"""Vectorised Brax / MJX locomotion environments with termination kept apart from truncation.

``make_env`` wraps a Brax env in an episode counter and a vmapped auto-reset. Unlike
``brax.envs.wrappers.training.AutoResetWrapper``, ``step`` also returns the true next
observation *before* the reset (``StepOut.next_obs``), so a time-limit step can bootstrap
from the state it really reached. ``terminated`` (the MDP ended) and ``truncated`` (the
1000-step time limit) stay separate all the way to the critic's target.

As in Brax's own wrapper, a finished env restarts from the initial state it drew at the
first ``reset`` (one random initial state per env): a fresh reset at every done would cost
an extra ``mjx.forward`` per step. With many envs the starts stay diverse.

``physics`` picks the solver options and the MJX implementation (``jaxpre.envs.physics``):
``brax`` (Brax's models as they are), ``fast`` (per-task solver options) or ``warp``
(MuJoCo Warp, CUDA only, stepped by ``jaxpre.envs.mjx_pipeline``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from brax import envs as brax_envs
from flax import struct

from jaxpre.envs.physics import (
    DEFAULT_PHYSICS,
    FAST_OPTIONS,
    PHYSICS,
    require_warp,
    set_solver_options,
)
from jaxpre.envs.toy import ToyEnv
from jaxpre.errors import ConfigError

ENVS = ("halfcheetah", "hopper", "walker2d")
# physics-free stand-in with halfcheetah's sizes, for tests and smoke runs (jaxpre.envs.toy)
TOY = "toy"
BACKENDS = ("mjx", "generalized", "positional", "spring")


@struct.dataclass
class StepOut:
    """What one vectorised step returns besides the new state (all arrays ``[num_envs]``)."""

    next_obs: jax.Array  # s_{t+1} before any auto-reset, [num_envs, obs_size]
    reward: jax.Array
    terminated: jax.Array  # 1.0 where the MDP ended (no bootstrap)
    truncated: jax.Array  # 1.0 where the time limit cut the episode (bootstrap)


@struct.dataclass
class EnvState:
    """Batched env state: the Brax state plus the cached initial state used for resets."""

    brax: object  # brax.envs.State, batched
    first_pipeline_state: object
    first_obs: jax.Array
    steps: jax.Array  # [num_envs] int32, steps into the current episode

    @property
    def obs(self) -> jax.Array:
        return self.brax.obs


def _strong(tree):
    """Drops weak types: Brax's hopper and walker2d return some weakly typed metrics from
    ``step`` where ``reset`` gave strong ones, so a state passed from one jitted call to the
    next would retrace and recompile it once (seconds on a CPU, tens on a GPU)."""
    return jax.tree.map(lambda x: jnp.asarray(x, x.dtype), tree)


@dataclasses.dataclass(frozen=True)
class VecEnv:
    """A batch of ``num_envs`` copies of one Brax env, stepped together under jit/vmap."""

    name: str
    backend: str
    num_envs: int
    episode_length: int
    env: object  # the unbatched brax env
    physics: str = "brax"  # the physics setting it was built with (jaxpre.envs.physics)

    @property
    def observation_size(self) -> int:
        # Brax's own property runs an eager reset op by op (tens of seconds on a CPU);
        # the abstract evaluation gives the same size without running anything.
        return int(jax.eval_shape(self.env.reset, jax.random.PRNGKey(0)).obs.shape[-1])

    @property
    def action_size(self) -> int:
        return int(self.env.action_size)

    action_low = -1.0
    action_high = 1.0

    def reset(self, key: jax.Array) -> EnvState:
        keys = jax.random.split(key, self.num_envs)
        s = _strong(jax.vmap(self.env.reset)(keys))
        return EnvState(
            brax=s,
            first_pipeline_state=s.pipeline_state,
            first_obs=s.obs,
            steps=jnp.zeros(self.num_envs, jnp.int32),
        )

    def step(self, state: EnvState, action: jax.Array) -> tuple[EnvState, StepOut]:
        if action.shape != (self.num_envs, self.action_size):
            raise ValueError(
                f"action must have shape {(self.num_envs, self.action_size)}, got {action.shape}"
            )
        s = _strong(jax.vmap(self.env.step)(state.brax, action))
        steps = state.steps + 1
        terminated = s.done.astype(jnp.float32)
        truncated = jnp.where(steps >= self.episode_length, 1.0 - terminated, 0.0)
        done = jnp.maximum(terminated, truncated)
        out = StepOut(next_obs=s.obs, reward=s.reward, terminated=terminated, truncated=truncated)

        def where_done(first, now):
            d = jnp.reshape(done, (-1,) + (1,) * (now.ndim - 1))
            return jnp.where(d > 0, first, now)

        pipeline_state = jax.tree.map(where_done, state.first_pipeline_state, s.pipeline_state)
        obs = where_done(state.first_obs, s.obs)
        s = s.replace(
            pipeline_state=pipeline_state, obs=obs, done=jnp.zeros_like(s.done), reward=s.reward
        )
        steps = jnp.where(done > 0, 0, steps)
        return state.replace(brax=s, steps=steps), out

    def reset_where(self, state: EnvState, mask: jax.Array) -> EnvState:
        """Restart the envs where ``mask`` (``[num_envs]`` bool) is true from their cached
        initial states, with the same ``where`` as the auto-reset of ``step``, and their
        episode step counters at zero; the other envs are left as they are."""
        if mask.shape != (self.num_envs,):
            raise ValueError(f"mask must have shape {(self.num_envs,)}, got {mask.shape}")

        def where_reset(first, now):
            m = jnp.reshape(mask, (-1,) + (1,) * (now.ndim - 1))
            return jnp.where(m, first, now)

        s = state.brax
        pipeline_state = jax.tree.map(where_reset, state.first_pipeline_state, s.pipeline_state)
        s = s.replace(pipeline_state=pipeline_state, obs=where_reset(state.first_obs, s.obs))
        return state.replace(brax=s, steps=jnp.where(mask, 0, state.steps))


def make_env(
    name: str,
    *,
    backend: str = "mjx",
    num_envs: int = 1,
    episode_length: int = 1000,
    physics: str = DEFAULT_PHYSICS,
) -> VecEnv:
    """Build a vectorised Brax env. ``backend`` is always passed to Brax explicitly.
    ``name`` is one of ``ENVS`` or ``'toy'`` (``jaxpre.envs.toy``: no physics, for tests;
    ``backend`` is recorded and unused there).

    ``physics``: 'brax' (Brax's model unchanged), 'fast' (``FAST_OPTIONS[name]`` set on
    the model's MJX solver) or 'warp' (the 'fast' model on MuJoCo Warp; needs a CUDA GPU
    and ``jaxpre[warp]``, and fails here, before anything compiles, without them).
    """
    if name not in (*ENVS, TOY):
        raise ConfigError(f"unknown env {name!r}: choose one of {', '.join((*ENVS, TOY))}")
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}: choose one of {', '.join(BACKENDS)}")
    if physics not in PHYSICS:
        raise ConfigError(f"unknown physics {physics!r}: choose one of {', '.join(PHYSICS)}")
    if physics != "brax" and backend != "mjx" and name != TOY:
        raise ConfigError(
            f"physics={physics!r} sets MJX solver options and needs backend='mjx', "
            f"got backend={backend!r}: pass physics='brax' (--physics brax) for Brax's "
            f"{backend!r} pipeline"
        )
    if num_envs < 1 or episode_length < 1:
        raise ConfigError(
            f"num_envs and episode_length must be >= 1, got {num_envs}, {episode_length}"
        )
    if name == TOY:
        if physics == "warp":  # brax and fast only set solver options, which toy has none of
            raise ConfigError(
                f"the {TOY!r} env has no MJX physics to run on Warp: use 'brax' or 'fast'"
            )
        return VecEnv(
            name=name,
            backend=backend,
            num_envs=num_envs,
            episode_length=episode_length,
            env=ToyEnv(),
            physics=physics,
        )
    if physics == "warp":
        require_warp()
    env = brax_envs.get_environment(name, backend=backend)
    if physics == "brax":
        return VecEnv(
            name=name, backend=backend, num_envs=num_envs, episode_length=episode_length, env=env
        )
    if physics == "fast":
        set_solver_options(env, FAST_OPTIONS[name])
        return VecEnv(
            name=name,
            backend=backend,
            num_envs=num_envs,
            episode_length=episode_length,
            env=env,
            physics=physics,
        )
    from jaxpre.envs.mjx_pipeline import make_mjx_env

    return make_mjx_env(
        name,
        env,
        FAST_OPTIONS[name].apply(env.sys.mj_model),
        impl="warp",
        num_envs=num_envs,
        episode_length=episode_length,
        physics=physics,
    )
