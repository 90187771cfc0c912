"""DDPG's settings: the static ``DDPGConfig`` (shapes, loop lengths: changing one
recompiles), the traced ``DDPGHyper`` (scalars a sweep vmaps over), their range rules and
presets."""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from flax import struct

from jaxpre.envs.physics import DEFAULT_PHYSICS, PHYSICS
from jaxpre.errors import (
    COUNT,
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

# The range of each DDPGConfig field (by name; a field without a rule is not checked here)
CONFIG_RULES: dict[str, Range] = {
    "num_envs": SIZE,
    "updates_per_step": SIZE,
    "episode_length": SIZE,
    "hidden": SIZE,
    "batch_size": SIZE,
    "buffer_size": SIZE,
    "learning_starts": COUNT,
    "iterations_per_chunk": SIZE,
    "total_sim_steps": SIZE,
    "demo_segment_length": SIZE,
    "demo_batch_size": SIZE,
    "eval_envs": SIZE,
}

# The range of each DDPGHyper field; a field without a rule must be finite
HYPER_RULES: dict[str, Range] = {
    "actor_lr": POSITIVE,
    "critic_lr": POSITIVE,
    "tau": Range(0.0, 1.0, lo_open=True),
    "gamma": DISCOUNT,
    "critic_weight_decay": NON_NEGATIVE,
    "noise_sigma": NON_NEGATIVE,
    "ou_theta": FRACTION,
    "lambda_q": NON_NEGATIVE,
    "lambda_pi": NON_NEGATIVE,
    "pretrain_updates": Range(0.0, finite=False),  # inf: the expert loss throughout
    "pretrain_clip_norm": POSITIVE,
    "literal_sign": SWITCH,
    "expert_mean": SWITCH,
    "demo_ratio": FRACTION,
    "lambda_bc": NON_NEGATIVE,
    "lambda_qfilter": NON_NEGATIVE,
    "qfilter_whole_run": SWITCH,
}


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """Static settings: each one sets a shape or a loop length, so changing it recompiles."""

    env: str = "halfcheetah"
    """Brax task: halfcheetah, hopper or walker2d (or toy: no physics, for tests)."""
    backend: str = "mjx"
    """Brax physics backend, always passed explicitly: mjx, generalized, positional, spring."""
    physics: str = DEFAULT_PHYSICS
    """Physics setting (jaxpre.envs.physics): brax (Brax's models), fast (per-task MJX solver
    options), warp (MuJoCo Warp, CUDA only)."""
    num_envs: int = 2
    """Environments stepped together in one iteration."""
    updates_per_step: int = 1
    """Gradient updates after each vectorised env step. num_envs / updates_per_step is the
    simulation-to-training ratio; the paper's 60,000 / 30,000 is 2."""
    episode_length: int = 1000
    """Time limit of an episode (a truncation, not a termination)."""
    hidden: tuple[int, ...] = (400, 300)
    """Hidden layer sizes of actor and critic."""
    batch_size: int = 64
    """Replay minibatch size."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions."""
    learning_starts: int = 64
    """Simulation steps stored before the first gradient update."""
    iterations_per_chunk: int = 500
    """Iterations compiled into one lax.scan; the host logs and checkpoints between chunks."""
    total_sim_steps: int = 1_000_000
    """Length of the run in simulation steps (rounded up to whole chunks)."""
    noise: Literal["ou", "gaussian"] = "ou"
    """Exploration noise: Ornstein-Uhlenbeck (theta 0.15, sigma 0.2) or Gaussian."""
    demo_segment_length: int = 10
    """Length L of the demonstration segments of the expert loss."""
    demo_batch_size: int = 64
    """Demonstration segments per update while pretraining."""
    hinge_per_segment: bool = False
    """Hinge placement: False = outside the mean over segments (the paper), True = per segment."""
    eval_envs: int = 10
    """Episodes (one env each, deterministic actor) per evaluation of a policy."""
    eval_every_steps: int = 10_000
    """Simulation steps between evaluated snapshots of the actor, in the folded evaluation:
    the evaluation envs step in the same batched physics call as the training envs, so it
    costs no sequential steps (see ``eval_slots``). Snapshot k is taken at the first
    iteration that starts with at least k * eval_every_steps simulation steps done, k = 0,
    1, ...; its return is recorded with that step when its episodes have ended. 0 turns
    the folded evaluation off."""
    demo_transitions: bool = False
    """Demonstration transitions (s, a, r, s', done) in the replay batch, a share
    ``DDPGHyper.demo_ratio`` of every batch (DDPGfD, RLPD; ``jaxpre.agents.ddpg_methods``).
    Static: the program takes the transition arrays as an argument and gathers a second
    batch per update. Needs demonstrations with per-step rewards."""
    whole_run_segments: bool = False
    """Demonstration segments also after pretraining, for the Q-filtered BC term of
    ``DDPGHyper.qfilter_whole_run`` (Nair et al.). Static: off, the plain updates touch no
    demonstrations. Needs ``bc_terms``."""
    bc_terms: bool = False
    """The behaviour-cloning terms (``DDPGHyper.lambda_bc``, ``lambda_qfilter``: BC and
    Q-filtered BC on the demonstration segments) in the program. Static: off, the
    pretraining update computes the paper's expert terms alone. The BC terms read the
    values of those terms' network passes (no pass of their own), but their traced weights
    cannot be compiled away at 0."""
    batched_passes: bool = True
    """The demonstration segments' states go through the replay batch's network passes
    (one actor and two critic passes per update, as in plain DDPG). False: a pass per term
    (one actor and three critic passes more), the same values; kept for
    ``experiments/bench_gate.py --separate-passes``."""

    def __post_init__(self):
        check_fields(self, CONFIG_RULES, default=None)
        if self.physics not in PHYSICS:
            raise ConfigError(
                f"DDPGConfig.physics must be one of {', '.join(PHYSICS)}, got {self.physics!r}"
            )
        if self.whole_run_segments and not self.bc_terms:
            raise ConfigError(
                "DDPGConfig.whole_run_segments keeps the Q-filtered BC term after pretraining "
                "and needs bc_terms=True"
            )
        if self.noise not in ("ou", "gaussian"):
            raise ConfigError(f"DDPGConfig.noise must be 'ou' or 'gaussian', got {self.noise!r}")
        if self.buffer_size < self.num_envs:
            raise ConfigError("DDPGConfig.buffer_size must hold at least num_envs transitions")
        if self.eval_every_steps < 0:
            raise ConfigError(
                f"DDPGConfig.eval_every_steps must be >= 0 (0: no folded evaluation), "
                f"got {self.eval_every_steps}"
            )
        if 0 < self.eval_every_steps < self.num_envs:
            raise ConfigError(
                f"DDPGConfig.eval_every_steps={self.eval_every_steps} is below num_envs="
                f"{self.num_envs}: one iteration adds num_envs simulation steps and takes at "
                f"most one snapshot, so snapshots cannot come more often than every num_envs "
                f"steps; use eval_every_steps >= {self.num_envs}, or 0 to turn it off"
            )

    @property
    def eval_slots(self) -> int:
        """Evaluation slots of the folded evaluation (0 when it is off), each ``eval_envs``
        envs evaluating one snapshot at a time.

        A slot that takes a snapshot at the start of iteration i steps its episodes in
        iterations i .. i + episode_length - 1 (every episode has ended by then, truncated at
        the latest) and is free again at the start of iteration i + episode_length. Snapshot
        k is taken at iteration i_k = ceil(k V / N) (V = eval_every_steps, N = num_envs), so
        the snapshots busy at iteration i are those with i_k in [i - E + 1, i] (E =
        episode_length), i.e. k V / N in (i - E, i]: the integers of a half-open interval of
        length E N / V, at most ceil(E N / V) of them. That many slots never miss one.
        """
        if self.eval_every_steps == 0:
            return 0
        return -(-self.episode_length * self.num_envs // self.eval_every_steps)

    @property
    def eval_records_per_chunk(self) -> int:
        """Most evaluations one chunk can complete: those in flight when it starts (at most
        ``eval_slots``) and those it takes (at most ceil(T N / V) in T iterations, by the
        argument of ``eval_slots``)."""
        if self.eval_every_steps == 0:
            return 0
        return self.eval_slots + -(
            -self.iterations_per_chunk * self.num_envs // self.eval_every_steps
        )

    def eval_snapshot_steps(self, total_sim_steps: int | None = None) -> list[int]:
        """Simulation steps of the snapshots a run of ``total_sim_steps`` (default: the whole
        run, whole chunks) evaluates: ceil(k V / N) N for k = 0 .. floor(total / V); the last
        may be the final step, evaluated after the last chunk (``DDPG.drain``)."""
        if self.eval_every_steps == 0:
            return []
        total = self.num_chunks * self.sim_steps_per_chunk
        if total_sim_steps is not None:
            total = min(total, total_sim_steps)
        V, N = self.eval_every_steps, self.num_envs
        return [-(-k * V // N) * N for k in range(total // V + 1)]

    @property
    def sim_steps_per_chunk(self) -> int:
        return self.num_envs * self.iterations_per_chunk

    @property
    def num_chunks(self) -> int:
        return -(-self.total_sim_steps // self.sim_steps_per_chunk)


@struct.dataclass
class DDPGHyper:
    """Traced hyperparameters: a pytree of scalars, so a sweep vmaps over them.

    ``literal_sign`` and ``expert_mean`` are switches, 0 or 1 (``HYPER_RULES``): 1 gives the
    hinge the paper's printed sign (ascent on [X]_+, an ablation), and X the authors' code's
    plain mean over the expert steps instead of the paper's discounted sum over segments
    (``jaxpre.losses.expert_step_weights``). Traced, so one sweep can cover both values.
    """

    actor_lr: float = 1e-3
    critic_lr: float = 1e-4
    tau: float = 1e-3
    gamma: float = 0.99
    critic_weight_decay: float = 1e-2
    noise_sigma: float = 0.2
    ou_theta: float = 0.15
    lambda_q: float = 1.0
    lambda_pi: float = 1.0
    pretrain_updates: float = 30_000.0
    pretrain_clip_norm: float = 10.0
    literal_sign: float = 0.0
    expert_mean: float = 0.0
    # the other demonstration methods (``jaxpre.agents.ddpg_methods``); 0 = the paper's DDPG
    demo_ratio: float = 0.0
    """Share of each replay batch drawn from the demonstration transitions (needs
    ``DDPGConfig.demo_transitions``)."""
    lambda_bc: float = 0.0
    """Weight of behaviour cloning (``losses.bc_actor_loss``) while pretraining."""
    lambda_qfilter: float = 0.0
    """Weight of Q-filtered behaviour cloning (``losses.qfilter_bc_loss``) while pretraining."""
    qfilter_whole_run: float = 0.0
    """Switch: 1 keeps the Q-filtered BC term after pretraining too (needs
    ``DDPGConfig.whole_run_segments``)."""

    def as_arrays(self) -> DDPGHyper:
        return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), self)

    def validate(self) -> DDPGHyper:
        """Returns self, or raises ``ConfigError`` naming the first field outside its range
        (``HYPER_RULES``; fields without a rule must be finite). Reads host values, every
        element of a sweep's array leaves; tracers pass unchecked, so call it where a
        hyperparameter set is built, not inside ``jit``."""
        check_fields(self, HYPER_RULES)
        return self


# DDPGHyper fields that are 0/1 switches
# Hyperparameter presets. The paper prints actor 1e-3 and critic 1e-4, the reverse of
# Lillicrap et al.'s actor 1e-4 and critic 1e-3; both use critic L2 weight decay 1e-2.
# 'tuned' (the default) keeps Lillicrap's rates and drops the weight decay: on the CPU
# quickstart scale (40k halfcheetah steps, one seed each) only it learned; see the README.
PRESETS: dict[str, DDPGHyper] = {
    "paper": DDPGHyper(actor_lr=1e-3, critic_lr=1e-4, critic_weight_decay=1e-2).validate(),
    "lillicrap": DDPGHyper(actor_lr=1e-4, critic_lr=1e-3, critic_weight_decay=1e-2).validate(),
    "tuned": DDPGHyper(actor_lr=1e-4, critic_lr=1e-3, critic_weight_decay=0.0).validate(),
}
DEFAULT_PRESET = "tuned"


# Static presets. Each keeps the paper's simulation-to-training ratio of 2 (60,000 simulation
# steps for 30,000 training steps while pretraining).
CONFIG_PRESETS: dict[str, DDPGConfig] = {
    # the paper's setting, one update per two env steps
    "paper": DDPGConfig(num_envs=2, updates_per_step=1),
    # the same ratio on a wide env batch, for a GPU
    "gpu": DDPGConfig(num_envs=128, updates_per_step=64, iterations_per_chunk=100),
    # minutes on a laptop CPU: small networks, short run, short pretraining (set in hyper)
    "quickstart": DDPGConfig(
        num_envs=16,
        updates_per_step=8,
        hidden=(64, 64),
        buffer_size=100_000,
        iterations_per_chunk=125,
        total_sim_steps=30_000,
        eval_envs=4,
        eval_every_steps=6_000,  # 3 slots of 4 envs: the CPU pays for every env
    ),
}
