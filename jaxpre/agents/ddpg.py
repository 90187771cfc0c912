"""DDPG (Lillicrap et al. 2015) with the paper's expert pretraining, as pure functions.

``make_ddpg(config, ...)`` returns a ``DDPG`` whose ``init(key, hyper)``,
``chunk(state, hyper, demos)``, ``drain(state)`` and ``evaluate(actor_params, key)`` are
pure: they jit, they vmap over seeds and hyperparameters (``jaxpre.sweep``), and one trace
serves both phases of a run. ``jaxpre.drivers.ddpg.train_ddpg`` is the single-run entry
point with progress bar, CSV, checkpoints, resume and manifest. The settings are in
``jaxpre.agents.ddpg_config``, the folded evaluation's slots in ``jaxpre.agents.eval_slots``.

One iteration steps ``num_envs`` environments once, stores the transitions, then runs
``updates_per_step`` gradient updates. With the folded evaluation on
(``DDPGConfig.eval_every_steps``), the same batched physics call also steps the envs of
the evaluation slots, each driven by the deterministic actor of a snapshot; a chunk emits
the evaluations it completed (``folded_*`` metrics, ``folded_rows``), and ``drain``
completes the last ones after the last chunk. ``evaluate`` is the separate evaluation:
``eval_envs`` sequential episodes of one actor. Simulation steps (env transitions, summed over envs)
and training steps (gradient updates) are counted apart. While
``train_steps < hyper.pretrain_updates`` (and demonstrations are given) each update adds
the paper's two terms (``jaxpre.losses.expert_terms``, the values of
``ddpg_expert_loss``) on a batch of demonstration segments and clips each network's
gradient to ``hyper.pretrain_clip_norm``; after that the same compiled program is plain
DDPG. The critic and actor gradients come from one fused loss, evaluated at the same
parameters (the actor's term sees the critic through a stop-gradient). The segments' states
go through the replay batch's network passes (one actor and two critic passes, as in plain
DDPG, with more rows): on a GPU these small networks' updates cost kernel launches, so the
number of passes, not their rows, sets an update's time.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxpre import losses
from jaxpre.agents.ddpg_config import DDPGConfig, DDPGHyper
from jaxpre.agents.eval_slots import (
    EvalSlots,
    chunk_eval_metrics,
    eval_record,
    eval_slots_init,
    eval_snapshot,
    train_return_metrics,
)
from jaxpre.demo_transitions import demo_transitions
from jaxpre.envs.brax import VecEnv, make_env
from jaxpre.finite import all_finite
from jaxpre.networks import MLPActor, MLPCritic
from jaxpre.replay import Buffer, buffer_add, buffer_init, buffer_sample, buffer_sample_mixed
from jaxpre.segments import make_segment_sampler

# The chunk metrics that must stay finite, in the order a diverged run reports them
FINITE_METRICS = (
    "critic_loss",
    "actor_loss",
    "q",
    "expert_hinge",
    "expert_x",
    "bc_loss",
    "critic_grad_norm",
    "actor_grad_norm",
    "params_finite",
)


@struct.dataclass
class Transition:
    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@struct.dataclass
class DDPGState:
    actor: object
    critic: object
    target_actor: object
    target_critic: object
    actor_opt: object
    critic_opt: object
    env_state: object
    noise: jax.Array  # [num_envs, action_size] OU state
    buffer: Buffer
    key: jax.Array
    sim_steps: jax.Array  # int32
    train_steps: jax.Array  # int32
    ep_return: jax.Array  # [num_envs] running return of the current training episode
    evals: EvalSlots | None = None  # the folded evaluation; None when it is off


@dataclasses.dataclass(frozen=True)
class DDPG:
    config: DDPGConfig
    env: VecEnv  # the training envs
    eval_env: VecEnv  # eval_envs envs, for the separate evaluation (``evaluate``)
    step_env: VecEnv  # all envs of an iteration: training, then the evaluation slots'
    slot_env: VecEnv | None  # the evaluation slots' envs alone (``drain``); None when off
    actor_net: MLPActor
    critic_net: MLPCritic
    optimizer: optax.GradientTransformation
    with_demos: bool
    demo_sample: Callable | None  # (demo_arrays, key) -> Segments
    trace_count: list  # incremented each time ``chunk`` is traced

    # ----------------------------------------------------------------- pieces
    def critic_fn(self, params, obs, action):
        return self.critic_net.apply(params, obs, action)

    def actor_fn(self, params, obs):
        return self.actor_net.apply(params, obs)

    def eval_start_key(self, init_key: jax.Array) -> jax.Array:
        """The key of the evaluation envs' start states, derived from ``init``'s key: every
        folded evaluation of a run starts its ``eval_envs`` episodes from the states that
        ``evaluate(actor, eval_start_key(init_key))`` starts from."""
        return jax.random.fold_in(init_key, _EVAL_START)

    def init(self, key: jax.Array, hyper: DDPGHyper) -> DDPGState:
        cfg, env = self.config, self.env
        k_eval = self.eval_start_key(key)
        k_a, k_c, k_env, key = jax.random.split(key, 4)
        obs0 = jnp.zeros((1, env.observation_size))
        act0 = jnp.zeros((1, env.action_size))
        actor = self.actor_net.init(k_a, obs0)
        critic = self.critic_net.init(k_c, obs0, act0)
        example = Transition(
            obs=jnp.zeros(env.observation_size),
            action=jnp.zeros(env.action_size),
            reward=jnp.zeros(()),
            next_obs=jnp.zeros(env.observation_size),
            terminated=jnp.zeros(()),
            truncated=jnp.zeros(()),
        )
        env_state, evals = env.reset(k_env), None
        if cfg.eval_slots:
            # the same eval_envs start states for every slot, concatenated after the
            # training envs: one env batch
            starts = self.eval_env.reset(k_eval)
            tile = lambda x: jnp.tile(x, (cfg.eval_slots,) + (1,) * (x.ndim - 1))
            cat = lambda a, b: jnp.concatenate([a, tile(b)])
            env_state = jax.tree.map(cat, env_state, starts)
            evals = eval_slots_init(actor, cfg.eval_slots, cfg.eval_envs)
        return DDPGState(
            actor=actor,
            critic=critic,
            target_actor=actor,
            target_critic=critic,
            actor_opt=self.optimizer.init(actor),
            critic_opt=self.optimizer.init(critic),
            env_state=env_state,
            noise=jnp.zeros((cfg.num_envs, env.action_size)),
            buffer=buffer_init(example, cfg.buffer_size),
            key=key,
            sim_steps=jnp.int32(0),
            train_steps=jnp.int32(0),
            ep_return=jnp.zeros(cfg.num_envs),
            evals=evals,
        )

    # ----------------------------------------------------------------- update
    def loss(self, params, target, batch: Transition, segments, hyper: DDPGHyper, phase=None):
        """The fused scalar loss over (actor, critic) params and its parts.

        ``segments`` None: plain DDPG on the replay batch. Otherwise the demonstration terms
        on the segments too, their network passes batched with the replay batch's (one actor
        and two critic passes for both, as many as plain DDPG: on a GPU the passes' count,
        not their rows, sets an update's time). ``phase``: None for the Q-filter alone
        (``DDPGConfig.whole_run_segments`` after pretraining), else a 0/1 scalar (may be
        traced), 1 while pretraining: it weighs the paper's terms and the BC term."""
        actor, critic = params
        t_actor, t_critic = target
        q_next = self.critic_fn(t_critic, batch.next_obs, self.actor_fn(t_actor, batch.next_obs))
        expert = phase is not None
        if segments is not None and self.config.batched_passes:
            q, q_pi, demo = self._batched_passes(actor, critic, batch, segments, expert)
        else:
            q = self.critic_fn(critic, batch.obs, batch.action)
            q_pi = self.critic_fn(
                jax.lax.stop_gradient(critic), batch.obs, self.actor_fn(actor, batch.obs)
            )
            if segments is not None:  # batched_passes=False
                demo = self._separate_passes(actor, critic, segments, expert)
        td = jax.vmap(losses.ddpg_critic_loss, in_axes=(0, 0, 0, 0, None))(
            q, batch.reward, batch.terminated, q_next, hyper.gamma
        )
        # L2 weight decay on the hidden layers' kernels (not biases, not the output layer),
        # as in OpenAI baselines' DDPG
        l2 = sum(jnp.sum(w**2) for w in jax.tree.leaves(critic) if w.ndim >= 2 and w.shape[-1] > 1)
        critic_loss = jnp.mean(td) + 0.5 * hyper.critic_weight_decay * l2
        actor_loss = jnp.mean(jax.vmap(losses.ddpg_actor_loss)(q_pi))
        total = critic_loss + actor_loss
        zero = jnp.float32(0.0)
        aux = {"critic_loss": jnp.mean(td), "actor_loss": actor_loss, "q": jnp.mean(q)}
        aux.update(expert_hinge=zero, expert_x=zero, bc_loss=zero, qfilter_accept=zero)
        if segments is None:
            return total, aux
        on = None if phase is None else jnp.asarray(phase, jnp.float32) > 0.5
        if on is not None:
            e = losses.expert_terms(
                demo["q_expert"],
                demo["v_critic"],
                demo["v_policy"],
                segments.mask,
                hyper.gamma,
                hyper.lambda_q,
                hyper.lambda_pi,
                per_segment=self.config.hinge_per_segment,
                literal_sign=hyper.literal_sign,
                reduction=hyper.expert_mean,
            )
            total = total + jnp.where(on, e.loss, 0.0)
            aux.update(expert_hinge=jnp.where(on, e.hinge, 0.0), expert_x=jnp.where(on, e.x, 0.0))
        if self.config.bc_terms:
            # pretraining: BC at lambda_bc and the Q-filter at lambda_qfilter; after it, with
            # whole_run_segments, the Q-filter alone at lambda_qfilter * qfilter_whole_run
            after = self.config.whole_run_segments
            w_after = hyper.qfilter_whole_run if after else 0.0
            w_qf = hyper.lambda_qfilter * (w_after if on is None else jnp.where(on, 1.0, w_after))
            pi_s, a_s, mask = demo["pi"], segments.action, segments.mask
            bc = losses.bc_actor_loss(pi_s, a_s, mask)
            qf = losses.qfilter_bc_loss(pi_s, a_s, demo["q_expert"], demo["v_policy"], mask, w_qf)
            total = total + qf.loss
            if on is not None:
                total = total + jnp.where(on, hyper.lambda_bc * bc, 0.0)
            shown = True if on is None or after else on  # the terms' values, where they act
            aux.update(
                bc_loss=jnp.where(shown, bc, 0.0), qfilter_accept=jnp.where(shown, qf.accept, 0.0)
            )
        return total, aux

    def _separate_passes(self, actor, critic, segments, expert: bool):
        """The segments' values that the demonstration terms read, a pass per term:
        ``pi`` = pi(s*) ``[B, L, A]``, ``q_expert`` = Q(s*, a*), ``v_policy`` = Q(s*, pi(s*))
        with the critic stopped (the policy term's and the Q-filter's) and, with
        ``expert``, ``v_critic`` = Q(s*, pi(s*)) with the policy stopped (the hinge's);
        each ``[B, L]``."""
        sg = jax.lax.stop_gradient
        pi_s = self.actor_fn(actor, segments.obs)
        demo = {
            "pi": pi_s,
            "q_expert": self.critic_fn(critic, segments.obs, segments.action),
            "v_policy": self.critic_fn(sg(critic), segments.obs, pi_s),
        }
        if expert:
            demo["v_critic"] = self.critic_fn(critic, segments.obs, sg(pi_s))
        return demo

    def _batched_passes(self, actor, critic, batch: Transition, segments, expert: bool):
        """The replay batch's Q(s, a) and Q(s, pi(s)) (critic stopped), with the values of
        ``_separate_passes`` from the same passes: one actor and two critic passes over the
        replay and the segment rows together. Row for row the values of separate passes:
        every layer is per row."""
        n, shape = batch.obs.shape[0], segments.mask.shape
        s_obs = segments.obs.reshape(-1, segments.obs.shape[-1])
        s_act = segments.action.reshape(-1, segments.action.shape[-1])
        pi = self.actor_fn(actor, jnp.concatenate([batch.obs, s_obs]))
        pi_s = pi[n:]
        obs = [batch.obs, s_obs] + ([s_obs] if expert else [])
        act = [batch.action, s_act] + ([jax.lax.stop_gradient(pi_s)] if expert else [])
        q_live = self.critic_fn(critic, jnp.concatenate(obs), jnp.concatenate(act))
        q_stop = self.critic_fn(
            jax.lax.stop_gradient(critic), jnp.concatenate([batch.obs, s_obs]), pi
        )
        m = s_obs.shape[0]
        demo = {
            "pi": pi_s.reshape(shape + pi_s.shape[-1:]),
            "q_expert": q_live[n : n + m].reshape(shape),
            "v_policy": q_stop[n:].reshape(shape),
        }
        if expert:
            demo["v_critic"] = q_live[n + m :].reshape(shape)
        return q_live[:n], q_stop[:n], demo

    def update(
        self, state: DDPGState, hyper: DDPGHyper, demo_arrays, expert: bool = True
    ) -> tuple[DDPGState, dict]:
        """One gradient update. With demonstrations and ``expert`` (static), the pretraining
        update, its demonstration terms and gradient clip switched off by the traced
        ``train_steps < pretrain_updates`` (a mask, not a cond: under ``vmap`` a cond with a
        per-run predicate becomes a select that computes both updates); ``expert=False``
        traces the plain update alone, for a chunk where no run pretrains (``chunk``)."""
        key, k_batch, k_demo = jax.random.split(state.key, 3)
        cfg = self.config
        if cfg.demo_transitions:  # DDPGfD / RLPD: a share demo_ratio of demonstration rows
            batch, from_demo = buffer_sample_mixed(
                state.buffer, demo_arrays["transitions"], k_batch, cfg.batch_size, hyper.demo_ratio
            )
        else:
            batch = buffer_sample(state.buffer, k_batch, cfg.batch_size)
        params = (state.actor, state.critic)
        target = (state.target_actor, state.target_critic)
        pretrain = self.with_demos and expert
        in_pretrain = self.pretraining(state, hyper)
        segs = None
        if pretrain or (self.with_demos and cfg.whole_run_segments):
            segs = self.demo_sample(demo_arrays, k_demo)
        phase = in_pretrain.astype(jnp.float32) if pretrain else None
        (_, aux), g = jax.value_and_grad(self.loss, has_aux=True)(
            params, target, batch, segs, hyper, phase
        )
        aux.update(actor_grad_norm=optax.tree.norm(g[0]), critic_grad_norm=optax.tree.norm(g[1]))
        if pretrain:
            keep = lambda clipped, x: jnp.where(in_pretrain, clipped, x)  # noqa: E731
            g = tuple(jax.tree.map(keep, _clip(x, hyper.pretrain_clip_norm), x) for x in g)
        aux["pretraining"] = in_pretrain.astype(jnp.float32)
        if cfg.demo_transitions:
            aux["demo_share"] = jnp.mean(from_demo.astype(jnp.float32))
        g_actor, g_critic = g
        actor, actor_opt = _adam_step(
            self.optimizer, g_actor, state.actor_opt, state.actor, hyper.actor_lr
        )
        critic, critic_opt = _adam_step(
            self.optimizer, g_critic, state.critic_opt, state.critic, hyper.critic_lr
        )
        state = state.replace(
            actor=actor,
            critic=critic,
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            target_actor=optax.incremental_update(actor, state.target_actor, hyper.tau),
            target_critic=optax.incremental_update(critic, state.target_critic, hyper.tau),
            key=key,
            train_steps=state.train_steps + 1,
        )
        return state, aux

    # ----------------------------------------------------------------- acting
    def _noise(self, state: DDPGState, hyper: DDPGHyper, key) -> jax.Array:
        eps = jax.random.normal(key, state.noise.shape)
        if self.config.noise == "ou":
            return state.noise - hyper.ou_theta * state.noise + hyper.noise_sigma * eps
        return hyper.noise_sigma * eps

    def env_step(self, state: DDPGState, hyper: DDPGHyper) -> tuple[DDPGState, dict]:
        """One batched physics step of the training envs (noisy actor, replay writes) and,
        when the folded evaluation is on, of the evaluation slots' envs (each slot's
        snapshot, deterministic). ``stats`` holds the slots' ``record`` (``eval_record``)."""
        cfg = self.config
        n, slots = cfg.num_envs, cfg.eval_slots
        key, k_noise = jax.random.split(state.key)
        env = self.env
        obs = state.env_state.obs
        obs_train = obs[:n] if slots else obs
        noise = self._noise(state, hyper, k_noise)
        action = jnp.clip(
            self.actor_fn(state.actor, obs_train) + noise, env.action_low, env.action_high
        )
        if slots:
            obs_eval = obs[n:].reshape(slots, cfg.eval_envs, -1)
            a_eval = jax.vmap(self.actor_fn)(state.evals.actor, obs_eval)
            all_actions = jnp.concatenate([action, a_eval.reshape(-1, env.action_size)])
            env_state, out_all = self.step_env.step(state.env_state, all_actions)
            out = jax.tree.map(lambda x: x[:n], out_all)
            shape = (slots, cfg.eval_envs)
            evals, record = eval_record(
                state.evals,
                out_all.reward[n:].reshape(shape),
                jnp.maximum(out_all.terminated, out_all.truncated)[n:].reshape(shape),
            )
        else:
            env_state, out = env.step(state.env_state, action)
            evals = record = None
        tr = Transition(
            obs=obs_train,
            action=action,
            reward=out.reward,
            next_obs=out.next_obs,
            terminated=out.terminated,
            truncated=out.truncated,
        )
        done = jnp.maximum(out.terminated, out.truncated)
        ep_return = state.ep_return + out.reward
        stats = {
            "episodes": jnp.sum(done),
            "return_sum": jnp.sum(done * ep_return),
        }
        if record is not None:
            stats["eval"] = record
        state = state.replace(
            env_state=env_state,
            noise=noise * (1.0 - done)[:, None],
            buffer=buffer_add(state.buffer, tr),
            key=key,
            sim_steps=state.sim_steps + self.config.num_envs,
            ep_return=ep_return * (1.0 - done),
            evals=evals,
        )
        return state, stats

    def take_snapshot(self, state: DDPGState) -> DDPGState:
        """At the start of an iteration: a free slot takes the actor if a snapshot is due,
        and its envs restart from their start states."""
        cfg = self.config
        evals, reset = eval_snapshot(
            state.evals, state.actor, state.sim_steps, state.train_steps, cfg.eval_every_steps
        )
        mask = jnp.concatenate([jnp.zeros(cfg.num_envs, bool), jnp.repeat(reset, cfg.eval_envs)])
        return state.replace(
            evals=evals, env_state=self.step_env.reset_where(state.env_state, mask)
        )

    def iteration(self, state, hyper, demo_arrays, expert=True):
        """One env step and its updates. ``expert``: True, the pretraining updates; False,
        the plain ones; a bool array (unbatched under ``vmap``), a cond between the two
        (the physics stays outside it, compiled once)."""
        if self.config.eval_slots:
            state = self.take_snapshot(state)
        state, stats = self.env_step(state, hyper)
        can_learn = state.buffer.size >= self.config.learning_starts

        def learn(pretrain: bool):
            def run(s):
                def one(s, _):
                    return self.update(s, hyper, demo_arrays, pretrain)

                s, aux = jax.lax.scan(one, s, None, length=self.config.updates_per_step)
                return s, jax.tree.map(jnp.mean, aux)

            return run

        def skip(s):
            _, aux = jax.eval_shape(learn(False), s)
            return s, jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), aux)

        def updates(pretrain: bool):
            # under vmap can_learn is per run, so this cond is a select, and a cond inside
            # it would be one too: the gate goes outside
            return lambda s: jax.lax.cond(can_learn, learn(pretrain), skip, s)

        if isinstance(expert, bool):
            state, aux = updates(expert)(state)
        else:
            state, aux = jax.lax.cond(expert, updates(True), updates(False), state)
        aux["learning"] = can_learn.astype(jnp.float32)
        return state, (stats, aux)

    def pretraining(self, state: DDPGState, hyper: DDPGHyper) -> jax.Array:
        """Whether the run pretrains at its next update (``chunk``'s ``any_pretraining``)."""
        return jnp.logical_and(self.with_demos, state.train_steps < hyper.pretrain_updates)

    def chunk(self, state: DDPGState, hyper: DDPGHyper, demo_arrays=None, any_pretraining=None):
        """``iterations_per_chunk`` iterations in one scan. Pure; jit and vmap it.

        With demonstrations, ``any_pretraining`` (a bool, unbatched under ``vmap``) chooses,
        for the chunk, between pretraining updates (their terms masked off once a run's
        pretraining ends, ``update``) and plain ones, so that pretraining's work stops
        with it: pass ``pretraining(state, hyper)`` for one run, and
        ``jaxpre.sweep.any_pretraining`` of the batch with ``in_axes=None`` under ``vmap``
        (a per-run predicate there would turn the cond into a select that computes both).
        None: the pretraining updates always (correct, and dearer once pretraining is
        over)."""
        self.trace_count.append(1)
        if self.with_demos and demo_arrays is None:
            raise ValueError("this DDPG was built with demonstrations: pass demo_arrays")

        if not self.with_demos:
            expert = False
        else:
            expert = True if any_pretraining is None else jnp.asarray(any_pretraining, bool)
        body = lambda s, _: self.iteration(s, hyper, demo_arrays, expert)  # noqa: E731
        state, (stats, aux) = jax.lax.scan(
            body, state, None, length=self.config.iterations_per_chunk
        )
        folded = chunk_eval_metrics(
            stats.pop("eval", None), state.evals, self.config.eval_records_per_chunk
        )
        n_learn = jnp.maximum(jnp.sum(aux["learning"]), 1.0)
        metrics = {
            k: jnp.sum(v * aux["learning"]) / n_learn for k, v in aux.items() if k != "learning"
        }
        nets = (state.actor, state.critic, state.target_actor, state.target_critic)
        metrics.update(
            params_finite=all_finite(nets),
            sim_steps=state.sim_steps,
            train_steps=state.train_steps,
            **train_return_metrics(stats),
            **folded,
        )
        return state, metrics

    def drain(self, state: DDPGState) -> tuple[DDPGState, dict]:
        """Completes the folded evaluation at the end of a run, without training: takes the
        snapshot due at the final step, if any, then steps the evaluation envs alone (at most
        ``episode_length`` steps, a ``while_loop``) until every slot is free. Returns the
        state and the per-slot ``[S]`` record of the evaluations it completed (each slot
        completes at most once: no snapshot is taken meanwhile). Pure; jit and vmap it."""
        cfg = self.config
        if not cfg.eval_slots:
            raise ValueError("drain: the folded evaluation is off (eval_every_steps=0)")
        n, shape = cfg.num_envs, (cfg.eval_slots, cfg.eval_envs)
        state = self.take_snapshot(state)
        env_train = jax.tree.map(lambda x: x[:n], state.env_state)
        env_eval = jax.tree.map(lambda x: x[n:], state.env_state)
        _, empty = eval_record(state.evals, jnp.zeros(shape), jnp.zeros(shape))
        empty = jax.tree.map(jnp.zeros_like, empty)

        def body(carry):
            ev, es, acc = carry
            obs = es.obs.reshape(*shape, -1)
            a = jax.vmap(self.actor_fn)(ev.actor, obs).reshape(-1, self.env.action_size)
            es, out = self.slot_env.step(es, a)
            done = jnp.maximum(out.terminated, out.truncated)
            ev, rec = eval_record(ev, out.reward.reshape(shape), done.reshape(shape))
            acc = jax.tree.map(lambda old, new: jnp.where(rec["valid"], new, old), acc, rec)
            return ev, es, acc

        cond = lambda carry: jnp.any(carry[0].busy)
        evals, env_eval, acc = jax.lax.while_loop(cond, body, (state.evals, env_eval, empty))
        env_state = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), env_train, env_eval)
        return state.replace(evals=evals, env_state=env_state), acc

    def evaluate(self, actor_params, key: jax.Array) -> jax.Array:
        """Mean undiscounted return of the deterministic policy, one episode per eval env.

        A ``while_loop`` stops as soon as every eval episode has ended, so a policy that
        falls early (hopper, walker2d) costs few steps.
        """
        env = self.eval_env

        def cond(carry):
            _, _, alive, t = carry
            return (t < env.episode_length) & jnp.any(alive > 0)

        def body(carry):
            s, ret, alive, t = carry
            s, out = env.step(s, self.actor_fn(actor_params, s.obs))
            ret = ret + alive * out.reward
            alive = alive * (1.0 - jnp.maximum(out.terminated, out.truncated))
            return s, ret, alive, t + 1

        init = (env.reset(key), jnp.zeros(env.num_envs), jnp.ones(env.num_envs), jnp.int32(0))
        _, ret, _, _ = jax.lax.while_loop(cond, body, init)
        return jnp.mean(ret)


_EVAL_START = 0x65A1  # folded into init's key for the evaluation envs' start states


def _clip(tree, max_norm):
    norm = optax.tree.norm(tree)
    scale = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-12))
    return jax.tree.map(lambda g: g * scale, tree)


def _adam_step(opt, grads, opt_state, params, lr):
    updates, opt_state = opt.update(grads, opt_state, params)
    params = jax.tree.map(lambda p, u: p - lr * u, params, updates)
    return params, opt_state


def make_ddpg(config: DDPGConfig, demos=None) -> DDPG:
    """Build the agent. ``demos`` (a ``jaxpre.demos.format.Demonstrations``) enables pretraining.

    The demonstrations are not baked into the compiled program: pass
    ``demo_arrays(demos, config)`` to ``DDPG.chunk`` as an argument.
    """
    env = make_env(
        config.env,
        backend=config.backend,
        num_envs=config.num_envs,
        episode_length=config.episode_length,
        physics=config.physics,
    )
    eval_env = make_env(
        config.env,
        backend=config.backend,
        num_envs=config.eval_envs,
        episode_length=config.episode_length,
        physics=config.physics,
    )
    # the same env with other batch sizes (whatever options built it)
    n_eval = config.eval_slots * config.eval_envs
    step_env = dataclasses.replace(env, num_envs=config.num_envs + n_eval)
    slot_env = dataclasses.replace(env, num_envs=n_eval) if n_eval else None
    demo_sample = None
    if demos is not None:
        demo_sample = _demo_sampler(demos, config, env)
    return DDPG(
        config=config,
        env=env,
        eval_env=eval_env,
        step_env=step_env,
        slot_env=slot_env,
        actor_net=MLPActor(env.action_size, config.hidden, env.action_low, env.action_high),
        critic_net=MLPCritic(config.hidden),
        optimizer=optax.scale_by_adam(),
        with_demos=demos is not None,
        demo_sample=demo_sample,
        trace_count=[],
    )


def _demo_sampler(demos, config: DDPGConfig, env: VecEnv):
    if demos.obs_shape != (env.observation_size,) or tuple(demos.action.shape[1:]) != (
        env.action_size,
    ):
        raise ValueError(
            f"demonstrations have obs {demos.obs_shape} and actions "
            f"{tuple(demos.action.shape[1:])}, env {config.env} wants "
            f"({env.observation_size},) and ({env.action_size},)"
        )
    sampler = make_segment_sampler(demos, config.demo_segment_length, config.demo_batch_size)
    return sampler.apply


def demo_arrays(demos, config: DDPGConfig, method: str = "demo_transitions"):
    """The device arrays the pretraining sampler reads (pass them to ``DDPG.chunk``); with
    ``config.demo_transitions`` also ``"transitions"``, the demonstrations' (s, a, r, s',
    done) rows as a ``Transition`` (``jaxpre.demo_transitions``; ``method`` names the
    method that needs them in its ``DemoTransitionError``). Other agents' configs (continuous
    ACER's) have no ``demo_transitions`` flag and get the segments alone."""
    arrays = make_segment_sampler(demos, config.demo_segment_length, config.demo_batch_size).arrays
    if isinstance(config, DDPGConfig) and config.demo_transitions:
        tr = demo_transitions(demos, method)
        arrays = {
            **arrays,
            "transitions": Transition(**{k: jnp.asarray(v) for k, v in tr._asdict().items()}),
        }
    return arrays
