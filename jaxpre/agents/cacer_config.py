"""Continuous ACER's settings: the static ``CACERConfig`` (shapes, loop lengths: changing
one recompiles), the traced ``CACERHyper`` (scalars a sweep can vmap over), their range
rules and presets. Field names shared with DDPG (``env`` .. ``physics``, the demonstration
and evaluation fields) and with the discrete ACER (``c``, ``delta``, ``avg_decay``,
``hinge_per_segment``, ``lambda_q``, ``lambda_pi``, ``pretrain_updates``) mean the same."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from jaxpre.agents.ddpg_config import DDPGConfig
from jaxpre.envs.physics import DEFAULT_PHYSICS, PHYSICS
from jaxpre.errors import (
    COUNT,
    DECAY,
    DISCOUNT,
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    SIZE,
    SWITCH,
    ConfigError,
    Range,
    check_fields,
)

CONFIG_RULES: dict[str, Range] = {
    "num_envs": SIZE,
    "rollout_len": SIZE,
    "episode_length": SIZE,
    "hidden": SIZE,
    "num_samples": SIZE,
    "replay_rollouts": SIZE,
    "batch_size": SIZE,
    "max_replay": COUNT,
    "iterations_per_chunk": SIZE,
    "total_sim_steps": SIZE,
    "demo_segment_length": SIZE,
    "demo_batch_size": SIZE,
    "eval_envs": SIZE,
    "eval_every_steps": COUNT,
    "log_std_init": Range(-5.0, 2.0),
}

HYPER_RULES: dict[str, Range] = {
    "policy_lr": POSITIVE,
    "critic_lr": POSITIVE,
    "gamma": DISCOUNT,
    "lambda_ret": FRACTION,
    "c": POSITIVE,
    "delta": POSITIVE,
    "avg_decay": DECAY,
    "entropy_cost": NON_NEGATIVE,
    "max_grad_norm": POSITIVE,
    "replay_ratio": NON_NEGATIVE,
    "lambda_q": NON_NEGATIVE,
    "lambda_pi": NON_NEGATIVE,
    "pretrain_updates": Range(0.0, finite=False),  # inf: the expert loss throughout
    "literal_sign": SWITCH,
    "expert_mean": SWITCH,
}


@dataclasses.dataclass(frozen=True)
class CACERConfig:
    """Static settings of continuous ACER on the vectorised Brax/MJX envs."""

    env: str = "halfcheetah"
    """Brax task: halfcheetah, hopper or walker2d (or toy: no physics, for tests)."""
    backend: str = "mjx"
    """Brax physics backend."""
    physics: str = DEFAULT_PHYSICS
    """Physics setting (jaxpre.envs.physics): brax, fast or warp."""
    num_envs: int = 8
    """Environments stepped together; each iteration adds num_envs * rollout_len steps."""
    rollout_len: int = 50
    """k, the steps of one rollout and the length of a replayed sequence (Wang et al.: 50)."""
    episode_length: int = 1000
    """Time limit of an episode (a truncation, not a termination)."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the policy and of both SDN heads."""
    num_samples: int = 5
    """n, the policy samples u_i of the SDN's Q~ (Wang et al.: 5)."""
    log_std_init: float = 0.0
    """Initial log-std of the Gaussian policy."""
    replay_rollouts: int = 100
    """Replay capacity in rollouts (each num_envs sequences of rollout_len steps)."""
    batch_size: int = 8
    """Sequences per replay update."""
    max_replay: int = 8
    """Most replay updates in one iteration (the Poisson draw is capped here)."""
    iterations_per_chunk: int = 20
    """Iterations compiled into one lax.scan; the host logs and checkpoints between chunks."""
    total_sim_steps: int = 1_000_000
    """Length of the run in simulation steps (rounded up to whole chunks)."""
    demo_segment_length: int = 10
    """Length L of the demonstration segments of the expert loss."""
    demo_batch_size: int = 16
    """Demonstration segments per update while pretraining."""
    hinge_per_segment: bool = False
    """Hinge placement: False = outside the mean over segments (the paper), True = per segment."""
    eval_envs: int = 4
    """Episodes (one env each, the policy's mean) per evaluation."""
    eval_every_steps: int = 10_000
    """Simulation steps between folded evaluations of the policy's mean (0: off); as
    ``DDPGConfig.eval_every_steps``, checked at every env step of a rollout."""

    def __post_init__(self):
        check_fields(self, CONFIG_RULES, default=None)
        if self.physics not in PHYSICS:
            raise ConfigError(
                f"CACERConfig.physics must be one of {', '.join(PHYSICS)}, got {self.physics!r}"
            )
        if 0 < self.eval_every_steps < self.num_envs:
            raise ConfigError(
                f"CACERConfig.eval_every_steps={self.eval_every_steps} is below num_envs="
                f"{self.num_envs}; use eval_every_steps >= {self.num_envs}, or 0 to turn it off"
            )
        if self.rollout_len > self.episode_length:
            raise ConfigError("CACERConfig.rollout_len must be <= episode_length")

    @property
    def env_steps_per_chunk(self) -> int:
        return self.iterations_per_chunk * self.rollout_len

    @property
    def sim_steps_per_chunk(self) -> int:
        return self.num_envs * self.env_steps_per_chunk

    @property
    def num_chunks(self) -> int:
        return -(-self.total_sim_steps // self.sim_steps_per_chunk)

    @property
    def eval_slots(self) -> int:
        """Slots of the folded evaluation; the argument of ``DDPGConfig.eval_slots`` with an
        env step in place of DDPG's iteration (snapshots are checked at every env step)."""
        if self.eval_every_steps == 0:
            return 0
        return -(-self.episode_length * self.num_envs // self.eval_every_steps)

    @property
    def eval_records_per_chunk(self) -> int:
        if self.eval_every_steps == 0:
            return 0
        return self.eval_slots + -(
            -self.env_steps_per_chunk * self.num_envs // self.eval_every_steps
        )

    # the snapshots' simulation steps: DDPG's, whose sim_steps also grow by num_envs a step
    eval_snapshot_steps = DDPGConfig.eval_snapshot_steps


@struct.dataclass
class CACERHyper:
    """Traced hyperparameters (a pytree of scalars). Defaults: Wang et al. 2016's continuous
    settings where they are known (c = 5, delta = 1, avg_decay = 0.995, lambda = 1, n = 5)."""

    policy_lr: float = 3e-4
    critic_lr: float = 3e-4
    gamma: float = 0.99
    lambda_ret: float = 1.0
    """lambda of the continuous Retrace traces c_t = lambda min(1, rho_t^(1/d))."""
    c: float = 5.0
    """Importance-weight truncation of the policy gradient."""
    delta: float = 1.0
    """Trust-region size (KL to the average policy)."""
    avg_decay: float = 0.995
    """alpha of the average policy: avg <- alpha avg + (1 - alpha) theta."""
    entropy_cost: float = 1e-4
    max_grad_norm: float = 40.0
    """Global-norm clip of each network's gradient."""
    replay_ratio: float = 4.0
    """Mean of the Poisson number of replay updates after each on-policy update."""
    lambda_q: float = 1.0
    lambda_pi: float = 1.0
    pretrain_updates: float = 30_000.0
    literal_sign: float = 0.0
    expert_mean: float = 0.0

    def as_arrays(self) -> CACERHyper:
        return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), self)

    def validate(self) -> CACERHyper:
        """Returns self, or raises ``ConfigError`` naming the first field out of range."""
        check_fields(self, HYPER_RULES)
        return self


CONFIG_PRESETS: dict[str, CACERConfig] = {
    "paper": CACERConfig(),
    # minutes on a 2-core CPU: 4 envs of 20-step rollouts, 64-64 nets
    "quickstart": CACERConfig(
        num_envs=4,
        rollout_len=20,
        replay_rollouts=250,
        batch_size=4,
        max_replay=4,
        iterations_per_chunk=25,
        total_sim_steps=60_000,
        eval_envs=2,
        eval_every_steps=5_000,
    ),
    "gpu": CACERConfig(
        num_envs=128,
        rollout_len=50,
        replay_rollouts=100,
        batch_size=128,
        max_replay=8,
        iterations_per_chunk=10,
        eval_envs=10,
        eval_every_steps=50_000,
    ),
}

QUICKSTART_HYPER = CACERHyper(replay_ratio=2.0, pretrain_updates=500.0)
