"""ACER agent: end to end on Breakout (tiny), reference update, determinism, trace count."""

import dataclasses
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpre import acer_replay
from jaxpre.acer_replay import SeqBatch
from jaxpre.agents import acer, acer_iteration
from jaxpre.demos.format import Demonstrations
from jaxpre.drivers import acer as acer_driver
from jaxpre.envs import atari
from jaxpre.segments import make_segment_sampler

from tiny import TINY_ACER

# 2 envs x 5-step rollouts x 12 iterations = 120 env steps per run.
TINY = acer.ACERConfig(game="breakout", **TINY_ACER)
ITERS = 12
HYPER = acer.ACERHyper(pretrain_updates=6)


@pytest.fixture(scope="module")
def demos():
    rng = np.random.default_rng(0)
    eps = [rng.integers(0, 256, size=(n, 84, 84), dtype=np.uint8) for n in (9, 7)]
    d = Demonstrations.from_episodes(
        eps,
        [rng.integers(0, 4, size=len(e)) for e in eps],
        [np.zeros(len(e)) for e in eps],
        frame_stack=4,
        num_actions=4,
        env_id="breakout",
    )
    return make_segment_sampler(d, segment_length=4, batch_size=3)


def _finite(history):
    for m in history:
        for k, v in m.items():
            if v != "":  # rows read back from the CSV leave absent keys empty
                assert np.isfinite(v), (k, v)


def test_unknown_game_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown Atari game"):
        acer.ACERConfig(game="pong")
    with pytest.raises(ValueError, match="unknown Atari game"):
        acer.preset("montezuma")
    with pytest.raises(ValueError, match="unknown ACER settings"):
        acer.preset("breakout", learning_rate=1.0)


def test_presets_hold_the_paper_settings():
    assert set(acer.PRESETS) == {"airraid", "breakout", "carnival", "crazyclimber", "gopher"}
    for game, (cfg, hyp) in acer.PRESETS.items():
        assert atari.rom_name(cfg.game) == atari.rom_name(game)
        assert (cfg.rollout_len, cfg.replay_frames_per_env, cfg.replay_ratio) == (20, 5000, 4)
        assert (hyp.entropy_cost, hyp.gamma, hyp.c, hyp.delta) == (0.001, 0.99, 10.0, 1.0)
        assert (hyp.avg_decay, hyp.lambda_q, hyp.lambda_pi) == (0.99, 1.0, 1.0)
        assert cfg.trust_region and cfg.sticky == 0.25 and cfg.max_episode_frames == 108_000


def _train(cfg, seed, demos, iters, **kw):
    carry, rows = acer_driver.train_acer(
        cfg, HYPER, seed=seed, demos=demos, num_iterations=iters, iterations_per_chunk=1,
        progress=False, **kw,
    )  # fmt: skip
    return carry, rows


def test_end_to_end_with_demos_deterministic_and_compiled_once(demos):
    before = acer.trace_counts()["update_step"]
    c1, h1 = _train(TINY, 1, demos, ITERS)
    after_first = acer.trace_counts()["update_step"]
    c2, h2 = _train(TINY, 1, demos, ITERS)
    # one trace for both phases (pretraining and after), all updates, and both runs; on
    # XLA:CPU a second one: the program without demonstrations, once pretraining is over
    assert after_first - before == (2 if acer.expert_by_select() else 1)
    assert acer.trace_counts()["update_step"] == after_first
    _finite(h1)
    assert len(h1) == ITERS and h1[-1]["frames"] == ITERS * 2 * 5 * 4
    assert h1[-1]["env_steps"] == ITERS * 2 * 5 < 200
    assert int(c1.state.step) == h1[-1]["updates"] > ITERS  # replay updates happened
    assert int(c1.iteration) == ITERS
    pre = [m["pretraining"] for m in h1]
    assert pre[0] == 1.0 and pre[-1] == 0.0  # crossed the end of pretraining
    assert any(m["expert_loss"] != 0.0 or m["expert_hinge"] != 0.0 for m in h1)
    assert h1[-1]["expert_x"] == 0.0  # expert branch off after pretraining
    assert h1[-1]["episodes"] > 0 and any("episode_return" in m for m in h1)
    # determinism for a fixed seed
    for a, b in zip(jax.tree.leaves(c1), jax.tree.leaves(c2), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert [m["loss"] for m in h1] == [m["loss"] for m in h2]
    # a different seed gives a different run
    c3, _ = _train(TINY, 2, demos, 2)
    assert not np.array_equal(
        np.asarray(jax.tree.leaves(c3.state.params)[0]),
        np.asarray(jax.tree.leaves(c1.state.params)[0]),
    )


def test_end_to_end_without_demos_xla_acting_and_resume(tmp_path):
    cfg = dataclasses.replace(TINY, fused_env=True)  # also exercises ALE's .xla() acting
    carry, hist = _train(cfg, 0, None, 3, run_dir=tmp_path)
    _finite(hist)
    assert all(m["pretraining"] == 0.0 and m["expert_loss"] == 0.0 for m in hist)
    assert int(carry.state.step) == hist[-1]["updates"]
    assert (tmp_path / "checkpoint.npz").exists() and (tmp_path / "manifest.json").exists()
    # resume from the checkpoint and go on to 6 iterations
    carry2, hist2 = _train(cfg, 0, None, 6, run_dir=tmp_path)
    assert len(hist2) == 6 and [r["chunk"] for r in hist2] == list(range(6))
    assert hist2[:3] == hist[:3] or [r["loss"] for r in hist2[:3]] == [r["loss"] for r in hist]
    assert int(carry2.iteration) == 6 and int(carry2.state.step) > int(carry.state.step)
    _finite(hist2)


@pytest.mark.parametrize(
    "episodic_life,life_loss_reset", [(False, False), (True, False), (True, True)]
)
def test_xla_rollout_equals_host_rollout(episodic_life, life_loss_reset):
    cfg = dataclasses.replace(TINY, episodic_life=episodic_life, life_loss_reset=life_loss_reset)
    fns = acer_iteration.make_fns(cfg, 4)
    state = acer.init(cfg, 4, jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(3)
    env = atari.HostAtari(cfg.env_spec, seed=4)
    xenv, carry, step_fn = acer_iteration.init_env_carry(cfg, 4)
    fused = acer_iteration.make_fused_rollout(cfg, 4, step_fn)
    invalid = continued = games = 0
    for it in range(14):
        r1 = acer_driver.host_rollout(env, fns.act, state.params, key, it * 5, 5)
        carry, r2, ep = fused(state.params, carry, key, it * 5)
        for f in r1._fields:
            np.testing.assert_array_equal(getattr(r1, f), np.asarray(getattr(r2, f)), f)
        for name in atari.Book._fields:
            np.testing.assert_array_equal(
                np.asarray(getattr(carry.book, name)), getattr(env.book, name)
            )
        invalid += int((r1.valid == 0).sum())
        games += int(np.asarray(ep["done"]).sum())
        # terminals the game went on from: a life loss, logged as no episode's end
        ended = np.asarray(ep["done"]).T  # [E, T]
        continued += int(((r1.discount == 0) & ~ended).sum())
    assert invalid > 0  # the comparison covered autoreset steps
    assert (continued > 0) == episodic_life
    # forced steps after life losses: more invalid steps than autoreset steps (one a game)
    assert (invalid > games + 2) == life_loss_reset
    env.close()
    del xenv


@pytest.mark.parametrize("life_loss_reset", [False, True])
def test_xla_rollout_equals_host_rollout_when_a_life_is_lost_on_the_cap_frame(life_loss_reset):
    """The cap case of the life-loss terminals (ALE resets the game after a life lost on
    the frame the episode cap is reached): the fused rollout takes the step after it as the
    autoreset step and logs the game there, as the host loop does (with the life-loss reset
    too: its forced no-op falls on that autoreset step)."""
    cfg = dataclasses.replace(
        TINY, episodic_life=True, life_loss_reset=life_loss_reset, max_episode_frames=108_000
    )
    fns = acer_iteration.make_fns(cfg, 4)
    state = acer.init(cfg, 4, jax.random.PRNGKey(0))
    key, t = jax.random.PRNGKey(3), 5
    env = atari.HostAtari(cfg.env_spec, seed=4)
    start, lost = int(env.book.frame[0]), None
    for i in range(2_000):  # env 0's first life loss under this policy: its frame count
        a, _ = fns.act(state.params, env.obs, key, i)
        st, _ = env.step(np.asarray(a))
        if st.terminated[0]:
            assert env.valid[0] and env.lives[0] > 0  # a life lost, not the game
            lost, cap = i, int(env.book.frame[0]) - start
            break
    env.close()
    assert lost is not None
    cfg = dataclasses.replace(cfg, max_episode_frames=cap)
    env = atari.HostAtari(cfg.env_spec, seed=4)
    xenv, carry, step_fn = acer_iteration.init_env_carry(cfg, 4)
    fused = acer_iteration.make_fused_rollout(cfg, 4, step_fn)
    host_eps, fused_eps = [], []
    for it in range(lost // t + 2):
        r1 = acer_driver.host_rollout(env, fns.act, state.params, key, it * t, t)
        carry, r2, ep = fused(state.params, carry, key, it * t)
        for f in r1._fields:
            np.testing.assert_array_equal(getattr(r1, f), np.asarray(getattr(r2, f)), f)
        for name in atari.Book._fields:
            np.testing.assert_array_equal(
                np.asarray(getattr(carry.book, name)), getattr(env.book, name)
            )
        returns, lengths = env.pop_completed()
        host_eps += sorted(zip(returns, lengths, strict=True))
        done = np.asarray(ep["done"])
        ret, length = np.asarray(ep["ret"])[done].tolist(), np.asarray(ep["length"])[done].tolist()
        fused_eps += sorted(zip(ret, length, strict=True))
    env.close()
    del xenv
    assert host_eps == fused_eps and (lost + 1) in [n for _, n in host_eps]  # the case ran


def test_fused_chunk_equals_host_iterations(demos):
    """Whole iterations in one jitted scan (the GPU default) == the host-driven loop."""
    # trust_region_on="logits": with the default "probs" the two runs of seed 3 part at the
    # third iteration (float32 drift flips a sampled action; one update on a fixed batch agrees
    # to 1.3e-6 between a jitted call and a scan for both variants)
    cfg = dataclasses.replace(TINY, fused_env=True, trust_region_on="logits")
    # 6 iterations in chunks of 3 cross the end of pretraining (6 updates). Float32 sums in
    # another order drift apart slowly through RMSProp (~1e-3 after 22 updates), so the run
    # is kept short enough for a tight tolerance.
    kw = dict(seed=3, demos=demos, num_iterations=6, iterations_per_chunk=3, progress=False)
    c_host, h_host = acer_driver.train_acer(
        dataclasses.replace(cfg, fused_updates=False), HYPER, **kw
    )
    c_fused, h_fused = acer_driver.train_acer(
        dataclasses.replace(cfg, fused_updates=True), HYPER, **kw
    )
    assert int(c_fused.state.step) == int(c_host.state.step) > 6  # same Poisson draws
    assert h_host[0]["pretraining"] > 0.0 and h_host[-1]["pretraining"] == 0.0
    for a, b in zip(jax.tree.leaves(c_host), jax.tree.leaves(c_fused), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    for r1, r2 in zip(h_host, h_fused, strict=True):
        assert r1["episodes"] == r2["episodes"] and r1["updates"] == r2["updates"]
        for k in ("loss", "value_loss", "entropy", "expert_loss", "q_ret", "episode_return"):
            np.testing.assert_allclose(r1.get(k, 0.0), r2.get(k, 0.0), rtol=1e-4, atol=1e-5)


def test_fused_chunk_equals_host_iterations_with_the_default_probs_projection(demos):
    """The default projection (on the probabilities) through both paths, over the two
    iterations for which the runs stay on the same actions (see the test above)."""
    cfg = dataclasses.replace(TINY, fused_env=True, trust_region_on="probs")
    kw = dict(seed=3, demos=demos, num_iterations=2, iterations_per_chunk=1, progress=False)
    c_host, h_host = acer_driver.train_acer(
        dataclasses.replace(cfg, fused_updates=False), HYPER, **kw
    )
    c_fused, h_fused = acer_driver.train_acer(
        dataclasses.replace(cfg, fused_updates=True), HYPER, **kw
    )
    assert int(c_fused.state.step) == int(c_host.state.step) > 2
    for a, b in zip(jax.tree.leaves(c_host), jax.tree.leaves(c_fused), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)
    for r1, r2 in zip(h_host, h_fused, strict=True):
        for k in ("loss", "value_loss", "entropy", "expert_loss", "kl_avg"):
            np.testing.assert_allclose(r1.get(k, 0.0), r2.get(k, 0.0), rtol=1e-4, atol=1e-5)


# ------------------------------------------------------------------ reference update


def _fixed_batch(num_actions=4, b=2, t=6, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.integers(0, 256, size=(b, t + 1, 4, 84, 84), dtype=np.uint8)
    valid = np.ones((b, t), np.float32)
    discount = np.ones((b, t), np.float32)
    discount[0, 2] = 0.0  # termination at t=2 ...
    valid[0, 3] = 0.0  # ... followed by the ignored autoreset step
    valid[1, 4] = 0.0  # truncation at t=3 of env 1: bootstrap, then a masked step
    return SeqBatch(
        obs=jnp.asarray(obs),
        action=jnp.asarray(rng.integers(0, num_actions, size=(b, t)), jnp.int32),
        reward=jnp.asarray(rng.choice([-1.0, 0.0, 1.0], size=(b, t)), jnp.float32),
        discount=jnp.asarray(discount),
        valid=jnp.asarray(valid),
        mu=jnp.asarray(rng.dirichlet(np.ones(num_actions) * 0.7, size=(b, t)), jnp.float32),
    )


def _reference_loss(params, net, batch, h):
    """ACER's loss written out step by step (Wang et al. 2016, eqs. 5-9), no vmap/scan."""
    sg = jax.lax.stop_gradient
    logits, q = net.apply(params, batch.obs)
    b, t = batch.action.shape
    pol_terms, val_terms, n = [], [], 0.0
    for i in range(b):
        pi = [jax.nn.softmax(logits[i, s]) for s in range(t + 1)]
        v = [sg(jnp.dot(pi[s], q[i, s])) for s in range(t + 1)]
        qa = [sg(q[i, s, batch.action[i, s]]) for s in range(t)]
        rho = []
        for s in range(t):
            a = batch.action[i, s]
            r_ = sg(pi[s][a]) / batch.mu[i, s, a]
            rho.append(r_ if float(batch.valid[i, s]) > 0 else 0.0)  # trace cut on invalid
        # Q^ret_s = r_s + gamma_s [min(1, rho_{s+1}) (Q^ret_{s+1} - Q_{s+1}) + V_{s+1}],
        # Q^ret of the last step bootstraps from V(s_T).
        q_ret = [None] * t
        for s in reversed(range(t)):
            gam = h.gamma * batch.discount[i, s]
            if s == t - 1:
                nxt = v[t]
            else:
                nxt = jnp.minimum(1.0, rho[s + 1]) * (q_ret[s + 1] - qa[s + 1]) + v[s + 1]
            q_ret[s] = batch.reward[i, s] + gam * nxt
        for s in range(t):
            if float(batch.valid[i, s]) == 0.0:
                continue
            n += 1.0
            a = batch.action[i, s]
            logp = jax.nn.log_softmax(logits[i, s])
            p = sg(pi[s])
            rho_all = p / batch.mu[i, s]
            main = jnp.minimum(h.c, rho_all[a]) * logp[a] * (q_ret[s] - v[s])
            corr = 0.0
            for aa in range(logits.shape[-1]):
                w = max(0.0, 1.0 - h.c / float(rho_all[aa])) * p[aa]
                corr = corr + w * logp[aa] * sg(q[i, s, aa] - v[s])
            ent = -jnp.sum(jnp.exp(logp) * logp)
            pol_terms.append(-(main + corr) - h.entropy_cost * ent)
            val_terms.append(0.5 * (sg(q_ret[s]) - q[i, s, a]) ** 2)
    return sum(pol_terms) / n + h.value_coef * sum(val_terms) / n


@pytest.mark.parametrize(
    "trust_region,eps_in_sqrt,ms0", [(False, False, 0.0), (True, False, 0.0), (False, True, 1.0)]
)
def test_update_equals_reference_without_trust_region(trust_region, eps_in_sqrt, ms0):
    # trust_region=True with a huge delta must equal no trust region: the projection is off.
    # the reference is written in the logits; "probs" equals it up to its eps of 1e-6
    # (tests/test_trust_region.py checks that)
    cfg = dataclasses.replace(
        TINY,
        trust_region=trust_region,
        rms_eps_in_sqrt=eps_in_sqrt,
        rms_initial_scale=ms0,
        trust_region_on="logits",
    )
    h = acer.ACERHyper(c=1.0, delta=1e9, lr=1e-3, max_grad_norm=1e6, avg_decay=0.9)
    net = acer.make_network(cfg, 4)
    state = acer.init(cfg, 4, jax.random.PRNGKey(0))
    batch = _fixed_batch()
    new, m = jax.jit(lambda s, bt, hh: acer.update_step(cfg, net, s, bt, None, hh))(
        state, batch, h.as_arrays()
    )
    ref_loss, ref_g = jax.value_and_grad(_reference_loss)(state.params, net, batch, h)
    np.testing.assert_allclose(float(m.loss), float(ref_loss), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        float(m.policy_loss - h.entropy_cost * m.entropy + h.value_coef * m.value_loss),
        float(ref_loss),
        rtol=1e-5,
        atol=1e-6,
    )
    g_norm = float(np.sqrt(sum(np.sum(np.square(x)) for x in jax.tree.leaves(ref_g))))
    np.testing.assert_allclose(float(m.grad_norm), g_norm, rtol=1e-4)
    # RMSProp (decay 0.99, eps 1e-5 outside the sqrt as torch's, or inside it as TF's) from
    # second moments ms0 (0 as torch's, 1 as TF's), then the average network
    for p0, g, p1, avg in zip(
        jax.tree.leaves(state.params),
        jax.tree.leaves(ref_g),
        jax.tree.leaves(new.params),
        jax.tree.leaves(new.avg_params),
        strict=True,
    ):
        g = np.asarray(g, np.float64)
        ms = 0.99 * ms0 + 0.01 * g * g
        if eps_in_sqrt:
            expect = np.asarray(p0) - 1e-3 * g / np.sqrt(ms + 1e-5)
        else:
            expect = np.asarray(p0) - 1e-3 * g / (np.sqrt(ms) + 1e-5)
        np.testing.assert_allclose(np.asarray(p1), expect, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(
            np.asarray(avg), 0.9 * np.asarray(p0) + 0.1 * np.asarray(p1), rtol=1e-5, atol=1e-7
        )
    assert int(new.step) == 1


def test_a_run_without_demonstrations_keeps_its_optimizer():
    """The baseline of the authors' preset (no demonstrations, pretrain_updates still set)
    never pretrains, so nothing restarts its optimiser at update pretrain_updates: the run
    is the one without the switch."""
    fresh = dataclasses.replace(TINY, fresh_optimizer_after_pretraining=True)
    c_fresh, _ = _train(fresh, 2, None, 4)
    c_base, _ = _train(TINY, 2, None, 4)
    assert int(c_base.state.step) > HYPER.pretrain_updates  # the switch's update was run
    for a, b in zip(jax.tree.leaves(c_fresh), jax.tree.leaves(c_base), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_fresh_optimizer_after_pretraining_restarts_rmsprop_at_the_switch():
    """The authors' second RMSProp: the update at which pretraining ends starts from a fresh
    optimiser state, so it equals an update of a newly initialised state; before it, and
    without the switch, the state carries on."""
    base = TINY  # RMSProp from zero second moments: a fresh state's step is ~10x lr
    fresh = dataclasses.replace(base, fresh_optimizer_after_pretraining=True)
    h = acer.ACERHyper(pretrain_updates=2).as_arrays()
    net = acer.make_network(base, 4)
    batches = [_fixed_batch(seed=i) for i in range(3)]
    step = lambda cfg: jax.jit(lambda st, bt: acer.update_step(cfg, net, st, bt, None, h)[0])
    leaves = lambda st: [np.asarray(x, np.float64) for x in jax.tree.leaves(st.params)]

    def delta(after, before):  # the update each parameter took
        return [a - b for a, b in zip(leaves(after), leaves(before), strict=True)]

    s0 = acer.init(base, 4, jax.random.PRNGKey(0))
    sf, sb = s0, s0
    for bt in batches[:2]:  # updates 0 and 1 (pretraining): the same as without the switch
        sf1, sb1 = step(fresh)(sf, bt), step(base)(sb, bt)
        for a, b in zip(delta(sf1, sf), delta(sb1, sb), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=3e-8)  # float32 params: ~1e-8 rounding
        sf, sb = sf1, sb1
    s2 = sb
    restarted = step(fresh)(s2, batches[2])  # update 2 == pretrain_updates: the switch
    reference = step(base)(s2.replace(opt_state=acer.make_optimizer(base).init(s2.params)),
                           batches[2])  # fmt: skip
    carried = step(base)(s2, batches[2])
    d_restart, d_ref, d_carried = (delta(x, s2) for x in (restarted, reference, carried))
    for a, b in zip(d_restart, d_ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=3e-8)
    size = lambda d: sum(float(np.abs(x).sum()) for x in d)
    assert size(d_restart) > 1.3 * size(d_carried)  # RMSProp's larger first steps, again


@pytest.mark.parametrize("scale", [1e-4, 1.0])
def test_default_rmsprop_step_is_about_lr_whatever_the_gradient_scale(scale):
    # ACER's per-weight gradients on Breakout are ~1e-4; with eps = 1e-5 inside the sqrt
    # (TF's RMSProp) the step would be ~0.03 lr for them, and ACER did not learn.
    opt = acer.make_optimizer(acer.ACERConfig())
    params = jnp.zeros(3)
    g = jnp.full(3, scale, jnp.float32)
    step = jax.jit(lambda st: opt.update(g, st, params))
    st = opt.init(params)
    for _ in range(1000):  # nu = (1 - 0.99^1000) g^2, within 5e-5 of g^2
        upd, st = step(st)
    ratio = float(jnp.abs(upd[0])) / 7e-4  # 1 / (1 + eps / |g|) with eps outside the sqrt
    assert 0.85 < ratio <= 1.001, ratio


@pytest.mark.parametrize("trust_region_on", ["probs", "logits"])
def test_trust_region_changes_the_step_when_active(trust_region_on):
    cfg = dataclasses.replace(TINY, trust_region_on=trust_region_on)
    net = acer.make_network(cfg, 4)
    state = acer.init(cfg, 4, jax.random.PRNGKey(0))
    # an average network far from the current one, so the KL constraint binds
    state = state.replace(avg_params=jax.tree.map(lambda x: x + 0.05 * jnp.sign(x), state.params))
    batch = _fixed_batch()
    up = jax.jit(lambda s, hh: acer.update_step(cfg, net, s, batch, None, hh)[1])
    # the policy gradient alone (value_coef 0): the value loss's gradient would swamp the
    # probability-vector projection's smaller change
    loose = up(state, acer.ACERHyper(c=1.0, delta=1e9, value_coef=0.0).as_arrays())
    tight = up(state, acer.ACERHyper(c=1.0, delta=1e-6, value_coef=0.0).as_arrays())
    assert float(loose.kl_avg) > 0
    assert float(tight.grad_norm) != pytest.approx(float(loose.grad_norm), rel=1e-3)
    assert float(tight.loss) == pytest.approx(float(loose.loss), rel=1e-5)  # same loss value


def test_retrace_is_cut_at_invalid_steps():
    """Data after an autoreset step must not change targets before it."""
    cfg = TINY
    net = acer.make_network(cfg, 4)
    state = acer.init(cfg, 4, jax.random.PRNGKey(0))
    batch = _fixed_batch()
    h = acer.ACERHyper().as_arrays()
    logits, q = net.apply(state.params, batch.obs)
    tg = acer.acer_targets(logits, q, batch, h)
    # env 1 has its masked step at t=4: change rewards at t >= 4 there
    b2 = batch._replace(reward=batch.reward.at[1, 4:].add(5.0))
    tg2 = acer.acer_targets(logits, q, b2, h)
    np.testing.assert_array_equal(tg["q_ret"][1, :4], tg2["q_ret"][1, :4])
    assert not np.allclose(tg["q_ret"][1, 4:], tg2["q_ret"][1, 4:])
    assert float(tg["rho"][1, 4]) == 0.0
    # env 0 terminates at t=2: Q^ret_2 is its reward alone
    assert float(tg["q_ret"][0, 2]) == pytest.approx(float(batch.reward[0, 2]))


def test_replay_feeds_the_update_with_sequences_of_the_right_form():
    fns = acer_iteration.make_fns(TINY, 4)
    rs = acer_replay.init(2, TINY.replay_frames_per_env, 4)
    state = acer.init(TINY, 4, jax.random.PRNGKey(0))
    env = atari.HostAtari(TINY.env_spec, seed=0)
    ros = []
    for it in range(3):
        ro = acer_driver.host_rollout(env, fns.act, state.params, jax.random.PRNGKey(1), it * 5, 5)
        rs = fns.add(rs, ro)
        ros.append(ro)
    env.close()
    batch = fns.sample(rs, jax.random.PRNGKey(0))
    assert jax.tree.map(lambda x: (x.shape, x.dtype), batch) == jax.tree.map(
        lambda x: (jnp.shape(x), jnp.asarray(x).dtype), ro.batch()
    )
    # reconstructed stacks of a stored rollout are the env's own (the last one has no
    # bootstrap stored yet, so take the second rollout, logical steps 5..10)
    b, _ = acer_replay.gather(rs, jnp.arange(2), jnp.full(2, 5), 5)
    for f in SeqBatch._fields:
        np.testing.assert_array_equal(np.asarray(getattr(b, f)), getattr(ros[1].batch(), f), f)


def test_expert_reduction_reaches_the_expert_loss(demos):
    """ACERConfig.expert_reduction selects X's reduction inside update_step: the logged X is
    the discounted sum or the plain mean of the expert batch's advantages."""
    from jaxpre import losses

    with pytest.raises(ValueError, match="expert_reduction must be one of"):
        acer.ACERConfig(game="breakout", expert_reduction="sum")
    seg = demos(jax.random.PRNGKey(3))
    h = acer.ACERHyper(pretrain_updates=6)
    xs = {}
    for red in ("discounted_sum", "mean"):
        cfg = dataclasses.replace(TINY, expert_reduction=red)
        net = acer.make_network(cfg, 4)
        state = acer.init(cfg, 4, jax.random.PRNGKey(0))
        _, m = jax.jit(lambda s, bt, d, hh, c=cfg, n=net: acer.update_step(c, n, s, bt, d, hh))(
            state, _fixed_batch(), seg, h.as_arrays()
        )
        logits, q = net.apply(state.params, seg.obs)
        ref = losses.discrete_expert_loss(
            q, logits, seg.action.astype(jnp.int32), seg.mask, h.gamma, reduction=red
        )
        np.testing.assert_allclose(float(m.expert_x), float(ref.x), rtol=1e-5, atol=1e-7)
        xs[red] = float(m.expert_x)
    assert xs["mean"] != pytest.approx(xs["discounted_sum"], rel=1e-3)


@pytest.mark.parametrize("step", [0, 100])
def test_expert_terms_by_select_equal_the_cond(demos, step, monkeypatch):
    """The XLA:CPU form of the pretraining switch (the expert gradient always computed, kept
    by a select) gives the update of the ``lax.cond`` form, during pretraining and after;
    after it, so does the update built without demonstrations (the host loop's switch)."""
    hyper = HYPER.as_arrays()  # pretrain_updates 6: step 0 pretrains, step 100 does not
    rng = np.random.default_rng(step)
    B, T = TINY.num_envs, TINY.rollout_len
    ro = acer_iteration.Rollout(
        obs=jnp.asarray(rng.integers(0, 256, (B, T + 1, 4, 84, 84)), jnp.uint8),
        first=jnp.zeros((B, T + 1), bool), action=jnp.asarray(rng.integers(0, 4, (B, T))),
        reward=jnp.asarray(rng.normal(size=(B, T)), jnp.float32),
        discount=jnp.ones((B, T)), valid=jnp.ones((B, T)), mu=jnp.full((B, T, 4), 0.25),
    )  # fmt: skip
    state = acer.init(TINY, 4, jax.random.PRNGKey(3))
    state = state.replace(step=jnp.asarray(step, state.step.dtype))
    net = acer.make_network(TINY, 4)
    out = {}
    for select in (True, False):
        monkeypatch.setattr(acer, "_EXPERT_BY_SELECT", select)
        before = acer.trace_counts()["update_step"]
        # a fresh jit for each form (make_fns caches one per config)
        update = jax.jit(acer_iteration._make_update(TINY, net, demos.apply))
        out[select] = update(state, ro.batch(), demos.arrays, hyper)
        assert acer.trace_counts()["update_step"] == before + 1
    (s1, m1), (s2, m2) = out[True], out[False]
    if step >= 6:  # pretraining over: the update without demonstrations is the same
        s3, m3 = jax.jit(acer_iteration._make_update(TINY, net, None))(
            state, ro.batch(), None, hyper
        )
        for k in m2:
            np.testing.assert_allclose(np.asarray(m3[k]), np.asarray(m2[k]), rtol=1e-5, atol=1e-6)
        for a, b in zip(jax.tree.leaves(s3), jax.tree.leaves(s2), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert float(m1["pretraining"]) == float(m2["pretraining"]) == float(step < 6)
    assert (float(m1["expert_x"]) != 0.0) == (step < 6)  # the expert branch ran, or not
    for k in m2:
        np.testing.assert_allclose(np.asarray(m1[k]), np.asarray(m2[k]), rtol=1e-5, atol=1e-6)
    # parameters after one RMSProp step: a gradient entry near sqrt(eps) turns a last-bit
    # difference between the two programs into ~1e-6 (1 weight of 8192 seen); the expert
    # gradient itself moves them by up to lr (7e-4)
    for a, b in zip(jax.tree.leaves(s1.params), jax.tree.leaves(s2.params), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-4, atol=1e-5)


def test_atari_demos_are_checked_against_the_learner(capsys):
    """Demonstrations of another action set are refused; ones whose expert was trained in
    other env settings than the learner's are used with a warning naming the settings;
    files without a record of their expert are not compared, and an expert's record without
    settings (saved before policies kept them) counts as the defaults."""
    from jaxpre.errors import UserError

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, size=(5, 84, 84), dtype=np.uint8)]

    def make(num_actions=4, settings=None, policy=True):
        extra = {"policy": {"extra": {} if settings is None else {"env_settings": settings}}}
        extra = extra if policy else {}
        return Demonstrations.from_episodes(
            frames, [np.zeros(5, np.int32)], [np.zeros(5)], frame_stack=4,
            num_actions=num_actions, env_id="breakout", extra=extra,
        )  # fmt: skip

    same = {k: getattr(TINY, k) for k in acer_driver.ENV_SETTINGS}
    for d in (make(settings=same), make(policy=False)):
        acer_driver.check_atari_demos(d, TINY, "d.npz")
        assert capsys.readouterr().err == ""
    authors = acer.preset("breakout", "authors")[0]
    acer_driver.check_atari_demos(make(policy=False), authors, "d.npz")  # no expert record
    assert capsys.readouterr().err == ""
    acer_driver.check_atari_demos(make(), authors, "d.npz")  # an expert with the defaults
    assert "sticky=0.25 (here 0.0)" in capsys.readouterr().err
    acer_driver.check_atari_demos(make(), TINY, "d.npz")  # TINY caps its episodes
    assert capsys.readouterr().err.endswith("max_episode_frames=108000 (here 240)\n")
    other = {**same, "sticky": 0.0, "episodic_life": not TINY.episodic_life}
    acer_driver.check_atari_demos(make(settings=other), TINY, "d.npz")
    err = capsys.readouterr().err
    assert "jaxpre: warning: d.npz" in err and "sticky=0.0 (here 0.25)" in err
    assert f"episodic_life={not TINY.episodic_life!r}" in err and "noop_max" not in err
    # a file written before life_loss_reset existed: its expert ran without it
    authors = dataclasses.replace(TINY, episodic_life=True, life_loss_reset=True)
    older = {k: v for k, v in same.items() if k != "life_loss_reset"} | {"episodic_life": True}
    acer_driver.check_atari_demos(make(settings=older), authors, "d.npz")
    assert "life_loss_reset=False (here True)" in capsys.readouterr().err
    with pytest.raises(UserError, match="6 actions, breakout has 4"):
        acer_driver.check_atari_demos(make(num_actions=6), TINY, "d.npz")
