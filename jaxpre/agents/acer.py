"""ACER (Wang et al. 2016) for discrete Atari, with the paper's expert pretraining.

Layout (DESIGN.md): a static :class:`ACERConfig` (shapes, loop lengths), a traced
:class:`ACERHyper` pytree (every scalar a sweep may vmap over), a learner state
:class:`ACERState` (flax.struct), and pure functions:

* :func:`init` -> ``ACERState``
* :func:`act` -> sampled actions and the behaviour probabilities mu (jitted)
* :func:`update_step` -> one ACER update on a ``SeqBatch`` ``[B, T]`` (on-policy rollout
  *and* replay share it), plus the fused expert loss while ``step < pretrain_updates``

``jaxpre.agents.acer_iteration`` builds the iteration from these (``make_fns``,
``iteration``, the fused ``make_fused_rollout`` / ``make_fused_chunk``), and
``jaxpre.drivers.acer`` runs it (``host_rollout``, ``train_acer``).

Pretraining (paper, section 4): during the first ``hyper.pretrain_updates`` updates the
gradient of ``jaxpre.losses.discrete_expert_loss`` on a batch of demonstration segments is
added to ACER's gradient. The trust region projects only ACER's own policy gradient; the
expert gradient is added unprojected, as the paper says. The phase switch is a traced
``lax.cond`` on ``state.step < hyper.pretrain_updates``: one compiled program for both
phases, and the expert forward pass is skipped once pretraining is over. Not on XLA:CPU,
which runs the CNN's convolutions nested in a conditional about 40 times slower (measured
on 2 cores with another job running, the paper network, 16 x 20 demonstration frames: the
expert gradient 0.9 s alone, 34.5 s inside ``lax.cond``; a whole update 1.3 s without
demonstrations, 33.7 s with them): there the expert gradient is computed on every update
and kept by a ``jnp.where`` while pretraining lasts (:func:`expert_by_select`); the host
loop of ``jaxpre.drivers.acer`` then switches to a program without demonstrations once
pretraining is over, so the select costs nothing after it.

Episode boundaries: steps with ``valid == 0`` (the NEXT_STEP autoreset step, see
:mod:`jaxpre.envs.atari`) are masked from every loss and get rho = 0, which cuts the
Retrace trace there; ``discount = gamma * (1 - terminated)``, so truncated steps bootstrap
from V of the final observation.

Choices not fixed by either paper (documented defaults, all switchable): RMSProp
(decay 0.99, eps 1e-5) and ``value_coef = 0.5`` and ``max_grad_norm = 10`` as in the
OpenAI baselines ACER; the entropy bonus is part of the policy objective that the trust
region projects (as in Wang et al.'s eq. 12 implementation in baselines); constant lr.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxpre import losses
from jaxpre.acer_replay import SeqBatch
from jaxpre.envs import atari
from jaxpre.errors import (
    COUNT,
    DECAY,
    DISCOUNT,
    FRACTION,
    NON_NEGATIVE,
    POSITIVE,
    SIZE,
    ConfigError,
    Range,
    check_fields,
)
from jaxpre.networks import AtariCNN

# The range of each ACERConfig field (by name; a field without a rule is not checked here)
CONFIG_RULES: dict[str, Range] = {
    "num_envs": SIZE,
    "rollout_len": SIZE,
    "replay_frames_per_env": SIZE,
    "replay_ratio": NON_NEGATIVE,
    "replay_start": COUNT,
    "total_frames": SIZE,
    "hidden": SIZE,
    "rms_decay": DECAY,
    "rms_eps": POSITIVE,
    "rms_initial_scale": NON_NEGATIVE,
    "demo_batch": SIZE,
    "demo_len": SIZE,
    "sticky": FRACTION,
    "max_episode_frames": SIZE,
    "noop_max": COUNT,
    "env_threads": COUNT,
}

# The range of each ACERHyper field; a field without a rule must be finite
HYPER_RULES: dict[str, Range] = {
    "lr": POSITIVE,
    "gamma": DISCOUNT,
    "entropy_cost": NON_NEGATIVE,
    "c": POSITIVE,
    "delta": POSITIVE,
    "avg_decay": FRACTION,
    "value_coef": NON_NEGATIVE,
    "max_grad_norm": POSITIVE,
    "lambda_q": NON_NEGATIVE,
    "lambda_pi": NON_NEGATIVE,
    "pretrain_updates": COUNT,
}

# The chunk metrics that must stay finite, in the order a diverged run reports them
FINITE_METRICS = (
    "loss",
    "policy_loss",
    "value_loss",
    "q_ret",
    "entropy",
    "kl_avg",
    "rho",
    "expert_loss",
    "expert_hinge",
    "expert_policy",
    "expert_x",
    "grad_norm",
    "params_finite",
)

# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ACERConfig:
    """Static settings: anything that sets a shape, a loop length or a code path."""

    game: str = "breakout"
    num_envs: int = 16  # Wang et al.: 16 actor-learner threads
    rollout_len: int = 20  # k = 20 step rollouts
    replay_frames_per_env: int = 5000  # the paper's only change from Wang et al.
    replay_ratio: float = 4.0  # mean of the Poisson number of replay updates per rollout
    replay_start: int = 0  # steps per env stored before replay updates start (beyond T+4)
    total_frames: int = 10_000_000  # emulator frames (= env steps * frameskip)
    hidden: int = 512
    trust_region: bool = True
    # where the trust region projects the per-step policy gradient: "probs" (Wang et al. and
    # OpenAI baselines: phi = the probability vector, k = -avg_pi / pi) or "logits" (k =
    # pi - avg_pi); see jaxpre.losses.trust_region_surrogate_probs / trust_region_surrogate
    trust_region_on: str = "probs"
    rms_decay: float = 0.99
    rms_eps: float = 1e-5
    # eps outside the square root, as torch.optim.RMSprop: the step is about lr whatever the
    # gradient's scale. Inside it (TF's RMSProp), sqrt(1e-5) = 3e-3 swamps ACER's per-weight
    # gradients (~1e-4 on Breakout) and shrinks the step ~40-fold (see results/README.md)
    rms_eps_in_sqrt: bool = False
    # RMSProp's second moments start here: 0 as optax and torch, 1 as TF 1.x (its `rms`
    # slot starts at ones, so the first steps are about lr * |g|, tiny for ACER's gradients)
    rms_initial_scale: float = 0.0
    # the authors' run pretrains with an RMSProp of its own (expert_trainer) and then steps a
    # main one that was never used: the optimiser's state starts afresh at the update
    # pretraining ends (acer_simple.py:217-223, 556-561)
    fresh_optimizer_after_pretraining: bool = False
    demo_batch: int = 16  # demonstration segments per update while pretraining
    demo_len: int = 20  # length of each demonstration segment
    hinge_per_segment: bool = False
    # X of the expert loss: the paper's discounted sum over each segment ("discounted_sum") or
    # the authors' released code's plain mean over the expert steps ("mean"); see
    # jaxpre.losses.expert_step_weights
    expert_reduction: str = "discounted_sum"
    # environment (see jaxpre.envs.atari.AtariSpec)
    sticky: float = 0.25
    max_episode_frames: int = 108_000
    noop_max: int = 30
    episodic_life: bool = False
    use_fire_reset: bool = False
    # baselines' reset after a life loss (no-op, FIRE, 2; frame stack zeroed); needs
    # episodic_life (jaxpre.envs.atari, module doc)
    life_loss_reset: bool = False
    env_threads: int = 0
    # act through ALE's .xla() in a jitted scan (measured a little faster than the host loop
    # on CPU); falls back to the host loop where the ALE has no FFI target for the backend
    fused_env: bool = True
    # run whole iterations (acting, replay, on-policy and replay updates) as one jitted scan
    # of a chunk's iterations: no host round trip per update. None = wherever acting is
    # fused and the backend is not XLA:CPU, whose conv gradients inside loops are ~30x
    # slower (see make_fns); True/False force it.
    fused_updates: bool | None = None

    def __post_init__(self):
        atari.rom_name(self.game)
        check_fields(self, CONFIG_RULES, default=None)
        if self.expert_reduction not in losses.REDUCTIONS:
            raise ConfigError(
                f"ACERConfig.expert_reduction must be one of {losses.REDUCTIONS}, "
                f"got {self.expert_reduction!r}"
            )
        if self.trust_region_on not in losses.TRUST_REGION_ON:
            raise ConfigError(
                f"ACERConfig.trust_region_on must be one of {losses.TRUST_REGION_ON}, "
                f"got {self.trust_region_on!r}"
            )
        if self.life_loss_reset and not self.episodic_life:
            raise ConfigError("ACERConfig.life_loss_reset=True needs episodic_life=True")
        if self.replay_frames_per_env < self.rollout_len + 8:
            raise ConfigError(
                f"replay_frames_per_env ({self.replay_frames_per_env}) must be at least "
                f"rollout_len + 8 ({self.rollout_len + 8})"
            )

    @property
    def env_spec(self) -> atari.AtariSpec:
        return atari.AtariSpec(
            game=self.game,
            num_envs=self.num_envs,
            repeat_action_probability=self.sticky,
            max_num_frames_per_episode=self.max_episode_frames,
            noop_max=self.noop_max,
            episodic_life=self.episodic_life,
            use_fire_reset=self.use_fire_reset,
            life_loss_reset=self.life_loss_reset,
            num_threads=self.env_threads,
        )

    @property
    def frames_per_iteration(self) -> int:
        return self.num_envs * self.rollout_len * 4  # frameskip 4

    @property
    def num_iterations(self) -> int:
        return max(1, self.total_frames // self.frames_per_iteration)


@struct.dataclass
class ACERHyper:
    """Traced hyperparameters: a pytree of scalars (vmap-able, no recompilation)."""

    lr: float = 7e-4
    gamma: float = 0.99
    entropy_cost: float = 0.001
    c: float = 10.0  # importance weight truncation
    delta: float = 1.0  # trust region
    avg_decay: float = 0.99  # average policy network: avg <- d * avg + (1 - d) * params
    value_coef: float = 0.5
    max_grad_norm: float = 10.0
    lambda_q: float = 1.0
    lambda_pi: float = 1.0
    pretrain_updates: int = 0  # expert loss during the first N updates (0: no pretraining)

    def as_arrays(self) -> ACERHyper:
        """Every field as a 0-d array (ints as int32), so jit never specialises on them."""
        return jax.tree.map(
            lambda x: jnp.asarray(x, jnp.int32 if isinstance(x, int) else jnp.float32), self
        )

    def validate(self) -> ACERHyper:
        """Returns self, or raises ``ConfigError`` naming the first field outside its range
        (``HYPER_RULES``; fields without a rule must be finite). Host values only; tracers
        pass unchecked."""
        check_fields(self, HYPER_RULES)
        return self


PAPER_GAMES = ("airraid", "breakout", "carnival", "crazyclimber", "gopher")


# The authors' released run (zhangyx96/baselines @ da8d109, baselines/acer/run_atari.py and
# acer_simple.py learn() defaults; README.md "Presets" has the table with line numbers).
# Pretraining there lasts 4e6 agent steps (run_atari.py:51, acer_simple.py:556), i.e.
# 12,501 iterations of 320 steps; with 1 + Poisson(4) updates per iteration once 10,000
# steps per env are stored (from iteration 499) that is 12,501 + 4 * 12,002 ~= 60,500
# updates in expectation, which is what pretrain_updates counts here.
AUTHORS = dict(
    num_envs=16,  # run_atari.py:75 num_cpu=16
    rollout_len=20,  # acer_simple.py:507 nsteps=20
    replay_frames_per_env=50_000,  # acer_simple.py:509 buffer_size; buffer.py:11 per env
    replay_ratio=4.0,  # acer_simple.py:509
    replay_start=10_000,  # acer_simple.py:509; buffer.py:25-28 (steps per env)
    total_frames=44_000_000,  # run_atari.py:37,49: 1.1 * 1e7 agent steps, frameskip 4
    rms_eps_in_sqrt=True,  # tf.train.RMSPropOptimizer, acer_simple.py:217,222
    rms_initial_scale=1.0,  # TF 1.x's RMSProp `rms` slot starts at ones
    fresh_optimizer_after_pretraining=True,  # acer_simple.py:217-223, 556-561
    expert_reduction="mean",  # expert.py:180-181
    sticky=0.0,  # *NoFrameskip-v4 (run_atari.py:43): no sticky actions
    episodic_life=True,  # wrap_deepmind(episode_life=True), atari_wrappers.py:190,193
    use_fire_reset=True,  # atari_wrappers.py:195
    # after a life loss the vector env resets the wrappers (EpisodicLifeEnv._reset: a no-op,
    # atari_wrappers.py:73-84; FireResetEnv._reset: actions 1 and 2, :40-48) and the runner
    # zeroes the frame stack at the done (acer_simple.py:355-359, update_obs)
    life_loss_reset=True,
    # gym's TimeLimit on the *NoFrameskip-v4 ids: 4 x 100,000 raw frames (a done there, so a
    # terminal; here a truncation, bootstrapped)
    max_episode_frames=400_000,
    entropy_cost=0.01,  # acer_simple.py:507 ent_coef
    lambda_q=0.5,  # expert terms enter as q_coef * expert_loss: acer_simple.py:154,196
    lambda_pi=0.5,
    pretrain_updates=60_500,
)

PRESET_NAMES = ("paper", "authors")


def preset(game: str, name: str = "paper", **overrides) -> tuple[ACERConfig, ACERHyper]:
    """ACER settings for one of the paper's five games: ``name="paper"`` (below) or
    ``"authors"``, the authors' released run (:data:`AUTHORS`; the rest of it equals the
    paper preset: lr 7e-4 constant, RMSProp decay 0.99 and eps 1e-5, gamma 0.99, c 10,
    delta 1, average decay 0.99, value coefficient 0.5, max grad norm 10, 16 x 20 expert
    segments).

    The paper's ACER settings:

    Zhang & Ma: entropy 0.001, gamma 0.99, c 10, trust region as in Wang et al. (delta 1,
    average-network decay 0.99), replay of 5000 frames per thread, lambda_Q = lambda_pi = 1,
    gradient clipping while pretraining. Wang et al.: 16 threads, 20-step rollouts, replay
    ratio 4. The paper gives no ACER pretraining length; 30000 updates reuses its DDPG
    setting (switch it off with ``pretrain_updates=0``). Overrides go to whichever of the
    two dataclasses has the field.
    """
    if name not in PRESET_NAMES:
        raise ConfigError(f"ACER preset must be one of {PRESET_NAMES}, got {name!r}")
    rom = atari.rom_name(game).replace("_", "")
    cfg_fields = {f.name for f in dataclasses.fields(ACERConfig)}
    hyp_fields = {f.name for f in dataclasses.fields(ACERHyper)}
    unknown = set(overrides) - cfg_fields - hyp_fields
    if unknown:
        raise ConfigError(f"unknown ACER settings: {sorted(unknown)}")
    overrides = {"pretrain_updates": 30_000, **(AUTHORS if name == "authors" else {}), **overrides}
    cfg = ACERConfig(game=rom, **{k: v for k, v in overrides.items() if k in cfg_fields})
    hyp = ACERHyper(**{k: v for k, v in overrides.items() if k in hyp_fields})
    return cfg, hyp.validate()


PRESETS: dict[str, tuple[ACERConfig, ACERHyper]] = {g: preset(g) for g in PAPER_GAMES}
AUTHORS_PRESETS: dict[str, tuple[ACERConfig, ACERHyper]] = {
    g: preset(g, "authors") for g in PAPER_GAMES
}


# --------------------------------------------------------------------------------------
# State
# --------------------------------------------------------------------------------------


@struct.dataclass
class ACERState:
    params: Any
    avg_params: Any
    opt_state: Any
    step: chex.Array  # int32: number of updates done (on-policy + replay)
    key: chex.Array


def make_network(config: ACERConfig, num_actions: int) -> AtariCNN:
    return AtariCNN(num_actions=num_actions, hidden=config.hidden)


def make_optimizer(config: ACERConfig) -> optax.GradientTransformation:
    return optax.inject_hyperparams(optax.rmsprop)(
        learning_rate=7e-4,
        decay=config.rms_decay,
        eps=config.rms_eps,
        eps_in_sqrt=config.rms_eps_in_sqrt,
        initial_scale=config.rms_initial_scale,
    )


def init(config: ACERConfig, num_actions: int, key) -> ACERState:
    net = make_network(config, num_actions)
    k_init, k_state = jax.random.split(key)
    params = net.init(k_init, jnp.zeros((1, *atari.OBS_SHAPE), jnp.uint8))
    opt_state = make_optimizer(config).init(params)
    return ACERState(
        params=params,
        avg_params=jax.tree.map(jnp.copy, params),  # own buffers (the fused chunk donates)
        opt_state=opt_state,
        step=jnp.zeros((), jnp.int32),
        key=k_state,
    )


def act(net: AtariCNN, params, obs, key):
    """Samples actions for uint8 obs [E, 4, 84, 84]. Returns (action int32 [E], mu [E, A])."""
    logits, _ = net.apply(params, obs)
    action = jax.random.categorical(key, logits).astype(jnp.int32)
    return action, jax.nn.softmax(logits)


# --------------------------------------------------------------------------------------
# Losses and the update
# --------------------------------------------------------------------------------------


class ACERMetrics(NamedTuple):
    loss: chex.Array
    policy_loss: chex.Array
    value_loss: chex.Array
    entropy: chex.Array
    kl_avg: chex.Array
    q_ret: chex.Array
    rho: chex.Array
    grad_norm: chex.Array
    pretraining: chex.Array
    expert_loss: chex.Array
    expert_hinge: chex.Array
    expert_policy: chex.Array
    expert_x: chex.Array


def _masked_mean(x, mask):
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def acer_targets(logits, q, batch: SeqBatch, hyper: ACERHyper):
    """Per-step quantities from network outputs [B, T+1, A] (no gradients through them).

    Returns dict with pi [B,T+1,A], v [B,T+1], q_a [B,T], rho [B,T] (0 on invalid steps),
    q_ret [B,T].
    """
    t = batch.action.shape[1]
    pi = jax.nn.softmax(logits)
    v = jnp.sum(pi * q, -1)
    q_a = jnp.take_along_axis(q[:, :t], batch.action[..., None], -1)[..., 0]
    pi_a = jnp.take_along_axis(pi[:, :t], batch.action[..., None], -1)[..., 0]
    mu_a = jnp.take_along_axis(batch.mu, batch.action[..., None], -1)[..., 0]
    rho = pi_a / jnp.maximum(mu_a, 1e-8) * batch.valid
    discount = hyper.gamma * batch.discount
    q_ret = jax.vmap(losses.retrace_targets)(q_a, v, batch.reward, discount, rho)
    return jax.lax.stop_gradient(dict(pi=pi, v=v, q_a=q_a, rho=rho, q_ret=q_ret))


def acer_loss(
    params,
    avg_params,
    net,
    batch: SeqBatch,
    hyper: ACERHyper,
    trust_region: bool,
    trust_region_on: str = "probs",
):
    """ACER's surrogate loss on a [B, T] batch (its gradient is ACER's update direction).

    The policy part (truncated IS with bias correction, minus the entropy bonus) is
    projected per step against the average network before backprop when ``trust_region``:
    ``trust_region_on="probs"`` projects its gradient w.r.t. the probability vector
    (``losses.trust_region_surrogate_probs`` on ``losses.acer_policy_loss_probs`` and
    ``losses.entropy_probs``, as Wang et al. and OpenAI baselines), ``"logits"`` its
    gradient w.r.t. the logits (``losses.trust_region_surrogate``). Both parts are means
    over valid steps.
    """
    b, t = batch.action.shape
    logits, q = net.apply(params, batch.obs)
    tg = acer_targets(logits, q, batch, hyper)
    mask = batch.valid.reshape(-1)
    n_valid = jnp.maximum(jnp.sum(mask), 1.0)
    a_flat = batch.action.reshape(-1)
    mu_flat = batch.mu.reshape(b * t, -1)
    q_flat = jax.lax.stop_gradient(q[:, :t]).reshape(b * t, -1)
    q_ret_flat = tg["q_ret"].reshape(-1)

    def per_step(lg):  # [B*T, A] -> ([B*T] masked loss, parts)
        pl = losses.acer_policy_loss(lg, a_flat, mu_flat, q_flat, q_ret_flat, hyper.c)
        ent = losses.entropy(lg)
        return mask * (pl - hyper.entropy_cost * ent), (pl, ent)

    lg = logits[:, :t].reshape(b * t, -1)
    _, (pl, ent) = per_step(jax.lax.stop_gradient(lg))
    if trust_region:
        avg_logits = net.apply(avg_params, batch.obs[:, :t])[0].reshape(b * t, -1)
        if trust_region_on == "probs":

            def per_step_probs(p):  # [B*T, A] probabilities -> [B*T] masked loss
                pl_p = losses.acer_policy_loss_probs(
                    p, a_flat, mu_flat, q_flat, q_ret_flat, hyper.c
                )
                return mask * (pl_p - hyper.entropy_cost * losses.entropy_probs(p))

            tr = losses.trust_region_surrogate_probs(per_step_probs, lg, avg_logits, hyper.delta)
        elif trust_region_on == "logits":
            tr = losses.trust_region_surrogate(
                lambda x: per_step(x)[0], lg, avg_logits, hyper.delta
            )
        else:
            raise ConfigError(
                f"trust_region_on must be one of {losses.TRUST_REGION_ON}, got {trust_region_on!r}"
            )
        pol_sur = tr.surrogate * (b * t) / n_valid  # trust_region_surrogate means over B*T
        kl = tr.kl
    else:
        pol_sur = jnp.sum(per_step(lg)[0]) / n_valid
        kl = jnp.zeros(())
    q_a = jnp.take_along_axis(q[:, :t], batch.action[..., None], -1)[..., 0]
    vl = jax.vmap(losses.acer_value_loss)(q_a, tg["q_ret"])
    value_loss = _masked_mean(vl, batch.valid)
    total = pol_sur + hyper.value_coef * value_loss  # differentiated (projected policy part)
    objective = jnp.sum(pl * mask - hyper.entropy_cost * ent * mask) / n_valid
    aux = dict(
        loss=objective + hyper.value_coef * value_loss,  # the unprojected loss value
        policy_loss=jnp.sum(pl * mask) / n_valid,
        value_loss=value_loss,
        entropy=jnp.sum(ent * mask) / n_valid,
        kl_avg=kl,
        q_ret=_masked_mean(tg["q_ret"], batch.valid),
        rho=_masked_mean(tg["rho"], batch.valid),
    )
    return total, aux


def expert_loss(
    params,
    net,
    demo,
    hyper: ACERHyper,
    hinge_per_segment: bool = False,
    reduction: str = "discounted_sum",
):
    """The paper's fused discrete expert loss on demonstration segments ``demo``
    (``jaxpre.segments.Segments``: obs uint8 [B, L, 4, 84, 84], action [B, L], mask [B, L])."""
    logits, q = net.apply(params, demo.obs)
    out = losses.discrete_expert_loss(
        q,
        logits,
        demo.action.astype(jnp.int32),
        demo.mask.astype(jnp.float32),
        hyper.gamma,
        hyper.lambda_q,
        hyper.lambda_pi,
        per_segment=hinge_per_segment,
        reduction=reduction,
    )
    return out.loss, out


_TRACES = {"update_step": 0}

# None: by the backend (a select on XLA:CPU, lax.cond elsewhere; module docstring); a test
# may set True or False
_EXPERT_BY_SELECT: bool | None = None


def expert_by_select() -> bool:
    """Whether the expert gradient is computed on every update and kept by a select (XLA:CPU)
    rather than run inside ``lax.cond``."""
    if _EXPERT_BY_SELECT is not None:
        return _EXPERT_BY_SELECT
    return jax.default_backend() == "cpu"


def trace_counts() -> dict[str, int]:
    """How many times the python bodies were traced (a test asserts they compile once)."""
    return dict(_TRACES)


def update_step(
    config: ACERConfig,
    net: AtariCNN,
    state: ACERState,
    batch: SeqBatch,
    demo,
    hyper: ACERHyper,
) -> tuple[ACERState, ACERMetrics]:
    """One ACER update (+ expert gradient while pretraining).

    ``demo`` is a ``Segments`` batch, a zero-argument callable returning one (sampled only
    inside the pretraining branch), or None (no demonstrations: no expert branch at all).
    """
    _TRACES["update_step"] += 1
    (_, aux), g = jax.value_and_grad(acer_loss, has_aux=True)(
        state.params, state.avg_params, net, batch, hyper, config.trust_region,
        config.trust_region_on,
    )  # fmt: skip
    pretraining = state.step < hyper.pretrain_updates
    if demo is not None:

        def with_expert(params):
            d = demo() if callable(demo) else demo
            (el, out), ge = jax.value_and_grad(expert_loss, has_aux=True)(
                params, net, d, hyper, config.hinge_per_segment, config.expert_reduction
            )
            return ge, jnp.stack([el, out.hinge, out.policy, out.x])

        def without(params):
            return jax.tree.map(jnp.zeros_like, params), jnp.zeros((4,))

        if expert_by_select():
            ge, ex = with_expert(state.params)
            ge = jax.tree.map(lambda x: jnp.where(pretraining, x, jnp.zeros_like(x)), ge)
            ex = jnp.where(pretraining, ex, jnp.zeros_like(ex))
        else:
            ge, ex = jax.lax.cond(pretraining, with_expert, without, state.params)
        g = jax.tree.map(jnp.add, g, ge)
    else:
        ex = jnp.zeros((4,))
        pretraining = jnp.zeros((), bool)
    gnorm = optax.tree.norm(g)
    scale = jnp.minimum(1.0, hyper.max_grad_norm / jnp.maximum(gnorm, 1e-12))
    g = jax.tree.map(lambda x: x * scale, g)
    opt = make_optimizer(config)
    opt_state = state.opt_state
    if config.fresh_optimizer_after_pretraining:
        restart = (state.step == hyper.pretrain_updates) & (hyper.pretrain_updates > 0)
        opt_state = jax.tree.map(
            lambda new, old: jnp.where(restart, new, old), opt.init(state.params), opt_state
        )
    hp = {**opt_state.hyperparams, "learning_rate": jnp.asarray(hyper.lr, jnp.float32)}
    opt_state = opt_state._replace(hyperparams=hp)
    updates, opt_state = opt.update(g, opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    avg_params = optax.incremental_update(params, state.avg_params, 1.0 - hyper.avg_decay)
    metrics = ACERMetrics(
        grad_norm=gnorm,
        pretraining=pretraining.astype(jnp.float32),
        expert_loss=ex[0],
        expert_hinge=ex[1],
        expert_policy=ex[2],
        expert_x=ex[3],
        **{**aux, "loss": aux["loss"] + ex[0]},
    )
    new = state.replace(params=params, avg_params=avg_params, opt_state=opt_state)
    return new.replace(step=state.step + 1), metrics
