"""ACER's trust_region_on switch and the authors' preset: config checks, --set, and the
update's policy gradient against the per-step numpy loops of tests/test_trust_region.py."""

import dataclasses
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_trust_region import (
    ENT,
    C,
    np_logits_reference,
    np_probs_g,
    np_probs_reference,
    softmax,
)

from jaxpre.acer_replay import SeqBatch
from jaxpre.agents import acer
from jaxpre.cli import train as cli_train
from jaxpre.errors import ConfigError

TINY = acer.ACERConfig(
    game="breakout", num_envs=2, rollout_len=5, replay_frames_per_env=24, hidden=32
)


def _batch(b=2, t=6, na=4, seed=0):
    rng = np.random.default_rng(seed)
    valid = np.ones((b, t), np.float32)
    valid[0, 3] = valid[1, 4] = 0.0
    discount = np.ones((b, t), np.float32)
    discount[0, 2] = 0.0
    return SeqBatch(
        obs=jnp.asarray(rng.integers(0, 256, size=(b, t + 1, 4, 84, 84), dtype=np.uint8)),
        action=jnp.asarray(rng.integers(0, na, size=(b, t)), jnp.int32),
        reward=jnp.asarray(rng.choice([-1.0, 0.0, 1.0], size=(b, t)), jnp.float32),
        discount=jnp.asarray(discount),
        valid=jnp.asarray(valid),
        mu=jnp.asarray(rng.dirichlet(np.ones(na) * 0.7, size=(b, t)), jnp.float32),
    )


def test_default_is_the_papers_probability_vector_and_bad_values_are_config_errors():
    assert acer.ACERConfig().trust_region_on == "probs"
    assert acer.preset("breakout")[0].trust_region_on == "probs"
    assert acer.preset("breakout", "authors")[0].trust_region_on == "probs"
    with pytest.raises(ConfigError, match="trust_region_on must be one of"):
        acer.ACERConfig(trust_region_on="logit")
    with pytest.raises(ConfigError, match="preset must be one of"):
        acer.preset("breakout", "wang")


def test_set_trust_region_on_from_the_command_line():
    args = lambda *s, **kw: cli_train.TrainACERArgs(game="breakout", set=tuple(s), **kw)
    cfg, _ = cli_train.acer_from_args(args("trust_region_on=logits"))
    assert cfg.trust_region_on == "logits"
    cfg, _ = cli_train.acer_from_args(args("trust_region_on=probs", preset="authors"))
    assert cfg.trust_region_on == "probs" and cfg.replay_frames_per_env == 50_000
    with pytest.raises(ConfigError, match="trust_region_on must be one of"):
        cli_train.acer_from_args(args("trust_region_on=kl"))
    with pytest.raises(ConfigError, match="--preset must be"):
        cli_train.acer_from_args(args(preset="baselines"))


def test_authors_preset_holds_the_released_runs_settings():
    assert set(acer.AUTHORS_PRESETS) == set(acer.PRESETS)
    for game, (cfg, hyp) in acer.AUTHORS_PRESETS.items():
        assert cfg.game == acer.PRESETS[game][0].game
        assert (cfg.num_envs, cfg.rollout_len, cfg.replay_ratio) == (16, 20, 4.0)
        assert (cfg.replay_frames_per_env, cfg.replay_start) == (50_000, 10_000)
        assert cfg.total_frames == 44_000_000 and cfg.rms_eps_in_sqrt
        assert (cfg.rms_decay, cfg.rms_eps, cfg.rms_initial_scale) == (0.99, 1e-5, 1.0)
        assert cfg.fresh_optimizer_after_pretraining and cfg.max_episode_frames == 400_000
        assert (cfg.demo_batch, cfg.demo_len, cfg.expert_reduction) == (16, 20, "mean")
        assert (cfg.sticky, cfg.episodic_life, cfg.use_fire_reset, cfg.noop_max) == (
            0.0,
            True,
            True,
            30,
        )
        assert (hyp.lr, hyp.entropy_cost, hyp.gamma, hyp.c, hyp.delta) == (
            7e-4,
            0.01,
            0.99,
            10.0,
            1.0,
        )
        assert (hyp.avg_decay, hyp.value_coef, hyp.max_grad_norm) == (0.99, 0.5, 10.0)
        assert (hyp.lambda_q, hyp.lambda_pi, hyp.pretrain_updates) == (0.5, 0.5, 60_500)
    # overrides still win over the preset
    cfg, hyp = acer.preset("gopher", "authors", entropy_cost=0.02, num_envs=8)
    assert (cfg.num_envs, hyp.entropy_cost) == (8, 0.02)


@pytest.mark.parametrize("variant", ["probs", "logits"])
def test_acer_loss_gradient_is_the_per_step_projection(variant):
    cfg = dataclasses.replace(TINY, trust_region_on=variant)
    net = acer.make_network(cfg, 4)
    state = acer.init(cfg, 4, jax.random.PRNGKey(1))
    avg_params = jax.tree.map(lambda x: x + 0.05 * jnp.sign(x), state.params)
    batch = _batch()
    b, t = batch.action.shape
    h0 = acer.ACERHyper(c=C, entropy_cost=ENT)

    # network outputs and targets at float64 on the host
    logits, q = net.apply(state.params, batch.obs)
    tg = acer.acer_targets(logits, q, batch, h0)
    avg_logits = net.apply(avg_params, batch.obs[:, :t])[0]
    f64 = lambda x: np.asarray(x, np.float64).reshape(b * t, *np.shape(x)[2:])
    lg, av = f64(logits[:, :t]), f64(avg_logits)
    a, mu, qq, qret = (
        np.asarray(batch.action).reshape(-1),
        f64(batch.mu),
        f64(q[:, :t]),
        f64(tg["q_ret"]),
    )
    valid = np.asarray(batch.valid).reshape(-1) > 0
    ref_fn = np_probs_reference if variant == "probs" else np_logits_reference
    # delta at the median of the steps' k.g: the constraint binds on about half of them
    lv, avv, av_, mv, qv_, rv = lg[valid], av[valid], a[valid], mu[valid], qq[valid], qret[valid]
    kgs = []
    slack = np_logits_reference(lv, avv, av_, mv, qv_, rv, np.inf)[0]
    for i in range(len(av_)):
        p, avg = softmax(lv[i]), softmax(avv[i])
        if variant == "probs":
            kgs.append(float(-avg / (p + 1e-6) @ np_probs_g(p, av_[i], mv[i], qv_[i], rv[i])))
        else:  # with delta = inf the reference's z is g, and it returns -g / N
            kgs.append(float((p - avg) @ (-slack[i] * len(av_))))
    delta = float(np.median(kgs))
    ref, active = ref_fn(lv, avv, av_, mv, qv_, rv, delta)[:2]
    assert 0 < active.sum() < len(active)
    cot = np.zeros((b * t, 4))
    cot[valid] = ref  # d policy surrogate / d logits: -J^T z / N_valid, 0 at masked steps
    cot = jnp.asarray(cot.reshape(b, t, 4), jnp.float32)

    h = h0.replace(delta=delta)

    def reference(params):
        lgt, qv = net.apply(params, batch.obs)
        pol = jnp.sum(cot * lgt[:, :t])
        q_a = jnp.take_along_axis(qv[:, :t], batch.action[..., None], -1)[..., 0]
        vl = 0.5 * (tg["q_ret"] - q_a) ** 2
        return pol + h.value_coef * jnp.sum(vl * batch.valid) / jnp.sum(batch.valid)

    want = jax.grad(reference)(state.params)
    got = jax.grad(lambda p: acer.acer_loss(p, avg_params, net, batch, h, True, variant)[0])(
        state.params
    )
    for g1, g2 in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(np.asarray(g1), np.asarray(g2), rtol=2e-3, atol=2e-6)
    # the two variants take different steps when the constraint binds
    other = "logits" if variant == "probs" else "probs"
    g_other = jax.grad(lambda p: acer.acer_loss(p, avg_params, net, batch, h, True, other)[0])(
        state.params
    )
    diff = max(
        float(jnp.max(jnp.abs(x - y)))
        for x, y in zip(*map(jax.tree.leaves, (got, g_other)), strict=True)
    )
    assert diff > 1e-6
