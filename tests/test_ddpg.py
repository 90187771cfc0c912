"""DDPG end to end on a tiny halfcheetah run (MJX): finite metrics, both phases, the saved
policy; on the physics-free 'toy' env (the same agent, programs that compile in seconds):
the baseline's best actor, one trace for both phases, determinism, resume == straight run,
the traced switches; clear errors, and the envs' truncation handling."""

from __future__ import annotations

import csv
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpre.agents import ddpg, ddpg_config
from jaxpre.drivers import ddpg as ddpg_driver
from jaxpre.envs.brax import make_env
from jaxpre.errors import ConfigError
from jaxpre.policies import load_policy
from jaxpre.train import load_checkpoint

from tiny import TINY_DDPG, TOY_DDPG, synthetic_demos

CFG = TINY_DDPG  # 3 chunks of 100 simulation steps
TOY = TOY_DDPG  # the same on the toy env
# 50 updates per chunk: pretraining ends inside the second chunk.
HYPER = ddpg_config.DDPGHyper(pretrain_updates=70.0)


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos()


def _run(
    demos=None, seed=0, run_dir=None, progress_fn=None, hyper=HYPER, best=None, evals=None, cfg=TOY
):
    return ddpg_driver.train_ddpg(
        cfg,
        hyper,
        seed=seed,
        demos=demos,
        run_dir=run_dir,
        progress=False,
        progress_fn=progress_fn,
        best=best,
        evals=evals,
    )


@pytest.fixture(scope="module")
def pretrained_run(demos, tmp_path_factory):
    d = tmp_path_factory.mktemp("straight")
    evals = []
    state, rows = _run(demos, run_dir=d, evals=evals, cfg=CFG)
    return state, rows, d, evals


@pytest.fixture(scope="module")
def toy_run(demos, tmp_path_factory):
    d = tmp_path_factory.mktemp("toy")
    evals = []
    state, rows = _run(demos, run_dir=d, evals=evals)
    return state, rows, d, evals


def test_runs_with_demos_give_finite_metrics_and_both_phases(pretrained_run):
    state, rows, _, evals = pretrained_run
    assert [r["sim_steps"] for r in rows] == [100, 200, 300]
    assert rows[-1]["train_steps"] > rows[0]["train_steps"] > 0
    for r in rows:
        for k in ("critic_loss", "actor_loss", "q"):
            assert np.isfinite(r[k]), (k, r)
    # one folded evaluation per snapshot, each finite, none skipped
    assert [e["sim_steps"] for e in evals] == CFG.eval_snapshot_steps()
    assert all(np.isfinite(e["eval_return"]) and e["kind"] == "folded" for e in evals)
    assert rows[-1]["evals_skipped"] == 0
    # pretraining is on for all of chunk 0, partly in chunk 1, off in chunk 2
    assert rows[0]["pretraining"] == pytest.approx(1.0)
    assert 0.0 < rows[1]["pretraining"] < 1.0
    assert rows[2]["pretraining"] == 0.0
    assert rows[0]["expert_hinge"] >= 0.0 and np.isfinite(rows[0]["expert_x"])
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(state.actor))


def test_baseline_without_demos_runs_and_keeps_its_best_actor():
    best, ev = {}, []
    state, rows = _run(None, best=best, evals=ev)
    assert len(rows) == 3 and all(np.isfinite(r["critic_loss"]) for r in rows)
    assert all(r["pretraining"] == 0.0 for r in rows)
    rets = [e["eval_return"] for e in ev]
    i = int(np.argmax(rets))
    assert best["eval_return"] == pytest.approx(max(rets))
    assert best["sim_steps"] == ev[i]["sim_steps"] and best["kind"] == "folded"
    same = [
        np.array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(jax.tree.leaves(best["actor"]), jax.tree.leaves(state.actor), strict=True)
    ]
    # the kept actor is the final one exactly when the last snapshot's evaluation was the best
    assert all(same) == (best["sim_steps"] == rows[-1]["sim_steps"])


def test_saved_policy_records_the_run_and_reloads(pretrained_run, tmp_path):
    state, rows, _, evals = pretrained_run
    path = ddpg_driver.save_ddpg_policy(tmp_path / "pol", state, CFG, rows, evals=evals)
    meta = json.loads((path / "policy.json").read_text())
    extra = meta["extra"]
    assert meta["env"] == CFG.env and extra["physics"] == CFG.physics
    assert extra["sim_steps"] == rows[-1]["sim_steps"] and extra["kept"] == "last"
    _, params, _ = load_policy(path)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(state.actor), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_compiled_step_traced_once_across_both_phases(demos):
    agent = ddpg.make_ddpg(TOY, demos)
    h = HYPER.as_arrays()
    arrays = ddpg.demo_arrays(demos, TOY)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0), h)
    chunk = jax.jit(lambda s, h, d: agent.chunk(s, h, d, agent.pretraining(s, h)))
    phases = []
    for _ in range(3):
        state, m = chunk(state, h, arrays)
        phases.append(float(m["pretraining"]))
    assert phases[0] == 1.0 and phases[-1] == 0.0
    # a new value of a traced hyperparameter does not retrace either
    state, _ = chunk(state, h.replace(lambda_q=jnp.float32(0.5)), arrays)
    assert len(agent.trace_count) == 1


def test_same_seed_same_metrics(toy_run, demos):
    _, rows, _, evals = toy_run
    ev = []
    _, again = _run(demos, evals=ev)
    keys = ("critic_loss", "actor_loss", "q", "expert_hinge", "train_return", "train_steps")
    for a, b in zip(rows, again, strict=True):
        for k in keys:
            assert a[k] == b[k], k
    assert ev == evals


def test_resume_equals_straight_run(toy_run, demos, tmp_path):
    """Killed after chunk 0, with the snapshot of step 52 still running in its slot."""
    state, rows, straight_dir, evals = toy_run

    class Killed(Exception):
        pass

    def kill_after_first(chunk, row):
        if chunk == 0:
            raise Killed

    with pytest.raises(Killed):
        _run(demos, run_dir=tmp_path, progress_fn=kill_after_first)
    # the cut run kept its measurements: chunk 0's row and evaluation (snapshot 0)
    cut = list(csv.DictReader(open(tmp_path / "evals.csv")))
    assert [int(r["sim_steps"]) for r in cut] == [0]
    assert float(cut[0]["eval_return"]) == pytest.approx(evals[0]["eval_return"])
    # the checkpoint holds a slot mid-episode
    template = jax.eval_shape(ddpg.make_ddpg(TOY, demos).init, jax.random.PRNGKey(0),
                              HYPER.as_arrays())  # fmt: skip
    zeros = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), template)
    ck, _ = load_checkpoint(tmp_path / "checkpoint.npz", zeros)
    busy = np.asarray(ck.evals.busy)
    assert busy.any() and np.asarray(ck.evals.sim_steps)[busy].tolist() == [52]
    ev2 = []
    resumed, rows2 = _run(demos, run_dir=tmp_path, evals=ev2)
    assert [r["chunk"] for r in rows2] == [0, 1, 2]
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(resumed), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert ev2 == evals
    text = (tmp_path / "log.csv").read_text().strip().splitlines()
    assert len(text) == 4  # header + 3 rows, none written twice
    assert (tmp_path / "evals.csv").read_text() == (straight_dir / "evals.csv").read_text()
    assert (tmp_path / "manifest.json").exists()


def test_wrong_shaped_demos_fail_before_compile():
    bad = synthetic_demos(obs_size=11)
    with pytest.raises(ValueError, match="obs"):
        ddpg.make_ddpg(CFG, bad)
    with pytest.raises(ValueError, match="demo_arrays"):
        agent = ddpg.make_ddpg(CFG, synthetic_demos())
        agent.chunk(None, HYPER.as_arrays(), None)


def test_bad_config_and_env_errors():
    with pytest.raises(ValueError, match="num_envs"):
        dataclasses.replace(CFG, num_envs=0)
    with pytest.raises(ValueError, match="noise"):
        dataclasses.replace(CFG, noise="pink")
    with pytest.raises(ValueError, match="eval_every_steps=3 is below num_envs=4"):
        dataclasses.replace(CFG, eval_every_steps=3)
    with pytest.raises(ValueError, match="eval_every_steps must be >= 0"):
        dataclasses.replace(CFG, eval_every_steps=-1)
    with pytest.raises(ValueError, match="unknown env"):
        make_env("ant")
    with pytest.raises(ValueError, match="unknown backend"):
        make_env("hopper", backend="warp")


def test_env_keeps_truncation_apart_and_returns_pre_reset_obs():
    # VecEnv's own logic (any env); the toy env with no input decays and never terminates
    env = make_env("toy", num_envs=2, episode_length=3)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    a = jnp.zeros((2, env.action_size))
    outs = []
    for _ in range(3):
        state, out = step(state, a)
        outs.append(out)
    np.testing.assert_array_equal(np.asarray(outs[1].truncated), [0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(outs[2].truncated), [1.0, 1.0])
    np.testing.assert_array_equal(np.asarray(outs[2].terminated), [0.0, 0.0])
    # the true final observation is returned, the state restarts from the first obs
    assert not np.allclose(np.asarray(outs[2].next_obs), np.asarray(state.obs))
    np.testing.assert_allclose(np.asarray(state.obs), np.asarray(state.first_obs))
    np.testing.assert_array_equal(np.asarray(state.steps), [0, 0])
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(state, jnp.zeros((3, env.action_size)))


def test_toy_env_against_a_numpy_reference():
    """The physics-free 'toy' env (the machinery tests' env) steps as its docstring says:
    x' = 0.9 x + 0.1 tanh(B a), reward x'[0] - 0.05 |a|^2, termination at x'[1] > 0.3 with
    a restart from the first state, truncation at the time limit; it takes no physics."""
    from jaxpre.envs import toy

    n, horizon = 64, 30
    env = make_env("toy", num_envs=n, episode_length=horizon)
    assert (env.observation_size, env.action_size) == (17, 6)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    b = toy.input_matrix().astype(np.float64)
    x = np.asarray(state.obs, np.float64)
    x0, t = x.copy(), np.zeros(n, int)
    actions = np.random.default_rng(1).uniform(-1, 1, (horizon, n, 6)).astype(np.float32)
    terminated = truncated = 0
    for a in actions:
        state, out = step(state, jnp.asarray(a))
        nxt = 0.9 * x + 0.1 * np.tanh(a.astype(np.float64) @ b.T)
        term, t = (nxt[:, 1] > 0.3).astype(float), t + 1
        trunc = np.where(t >= horizon, 1.0 - term, 0.0)
        np.testing.assert_allclose(np.asarray(out.next_obs), nxt, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(
            np.asarray(out.reward), nxt[:, 0] - 0.05 * (a.astype(np.float64) ** 2).sum(1),
            rtol=1e-5, atol=1e-6,
        )  # fmt: skip
        np.testing.assert_array_equal(np.asarray(out.terminated), term)
        np.testing.assert_array_equal(np.asarray(out.truncated), trunc)
        done = np.maximum(term, trunc) > 0
        x, t = np.where(done[:, None], x0, nxt), np.where(done, 0, t)
        terminated, truncated = terminated + term.sum(), truncated + trunc.sum()
    assert terminated >= 1 and truncated >= 1  # both ends of an episode were taken
    with pytest.raises(ConfigError, match="no MJX physics to run on Warp"):
        make_env("toy", physics="warp")
    assert make_env("toy", physics="fast").physics == "fast"  # the default: nothing to set


@pytest.mark.parametrize("name", ["hopper", "walker2d", "halfcheetah"])
def test_env_state_keeps_its_types_across_steps(name):
    """reset and step give the same avals (weak types included), so a state handed from one
    jitted call to the next never recompiles it (Brax's hopper/walker2d step returns weakly
    typed metrics; before the fix each second call recompiled for ~10 s on a CPU)."""
    env = make_env(name, num_envs=2)
    s0 = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    s1, _ = jax.eval_shape(env.step, s0, jnp.zeros((2, env.action_size)))
    assert jax.tree.structure(s0) == jax.tree.structure(s1)
    for a, b in zip(jax.tree.leaves(s0), jax.tree.leaves(s1), strict=True):
        assert (a.shape, a.dtype, a.weak_type) == (b.shape, b.dtype, b.weak_type)


def test_hopper_terminates_and_resets_through_the_same_compiled_step():
    env = make_env("hopper", num_envs=4, episode_length=1000)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    step = jax.jit(env.step)
    key = jax.random.PRNGKey(1)
    terminated = 0.0
    for i in range(150):  # random torques topple the hopper well within 150 steps
        a = jax.random.uniform(jax.random.fold_in(key, i), (4, env.action_size), minval=-1.0)
        state, out = step(state, a)
        terminated += float(out.terminated.sum())
        assert float(out.truncated.sum()) == 0.0
    assert terminated >= 1
    assert step._cache_size() == 1  # one compile for all 150 steps


def _loss_inputs(agent, demos, cfg, seed=0, scale=1.0):
    state = jax.jit(agent.init)(jax.random.PRNGKey(seed), HYPER.as_arrays())
    segs = agent.demo_sample(ddpg.demo_arrays(demos, cfg), jax.random.PRNGKey(seed + 1))
    rng = np.random.default_rng(seed)
    n, o, a = cfg.batch_size, agent.env.observation_size, agent.env.action_size
    batch = ddpg.Transition(
        obs=jnp.asarray(rng.normal(size=(n, o)), jnp.float32),
        action=jnp.asarray(rng.uniform(-1, 1, size=(n, a)), jnp.float32),
        reward=jnp.asarray(rng.normal(size=n), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(n, o)), jnp.float32),
        terminated=jnp.asarray(rng.uniform(size=n) < 0.2, jnp.float32),
        truncated=jnp.zeros(n),
    )
    params = jax.tree.map(lambda x: x * scale, (state.actor, state.critic))
    target = (state.target_actor, state.target_critic)
    return params, target, batch, segs


def test_traced_switches_select_the_sign_and_the_reduction_without_retracing(demos):
    """DDPGHyper.literal_sign / expert_mean reach the expert loss as traced 0/1 scalars: each
    combination equals jaxpre.losses with the static choice, all in one compiled loss."""
    from jaxpre import losses

    agent = ddpg.make_ddpg(TOY, demos)
    params, target, batch, segs = _loss_inputs(agent, demos, TOY)
    f = jax.jit(lambda h: agent.loss(params, target, batch, segs, h, True))
    seen = {}
    for lit, mean in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):
        h = HYPER.replace(literal_sign=lit, expert_mean=mean).as_arrays()
        _, aux = f(h)
        ref = losses.ddpg_expert_loss(
            params[1],
            params[0],
            agent.critic_fn,
            agent.actor_fn,
            segs.obs,
            segs.action,
            segs.mask,
            HYPER.gamma,
            literal_sign=bool(lit),
            reduction="mean" if mean else "discounted_sum",
        )
        np.testing.assert_allclose(float(aux["expert_x"]), float(ref.x), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(aux["expert_hinge"]), float(ref.hinge), atol=1e-6)
        seen[lit, mean] = float(aux["expert_x"]), float(aux["expert_hinge"])
    # the two reductions give different X; the two signs different hinges (one is zero)
    assert seen[0.0, 0.0][0] != pytest.approx(seen[0.0, 1.0][0], rel=1e-3)
    for mean in (0.0, 1.0):
        assert seen[0.0, mean][1] != seen[1.0, mean][1]
    assert f._cache_size() == 1  # one compiled loss for every switch value
    with pytest.raises(ValueError, match=r"DDPGHyper.expert_mean must be 0 or 1 \(a switch\)"):
        HYPER.replace(expert_mean=0.5).validate()
    HYPER.replace(literal_sign=1.0, expert_mean=np.array([0.0, 1.0])).validate()


def test_switches_from_the_command_line():
    from jaxpre.cli import train as cli_train

    _, h = cli_train.ddpg_from_args(cli_train.TrainDDPG(set=("literal_sign=true", "expert_mean=1")))
    assert h.literal_sign == 1.0 and h.expert_mean == 1.0
    _, h = cli_train.ddpg_from_args(cli_train.TrainDDPG(set=("literal_sign=off",)))
    assert h.literal_sign == 0.0 and h.expert_mean == 0.0
    with pytest.raises(ValueError, match="expert_mean must be 0 or 1"):
        cli_train.ddpg_from_args(cli_train.TrainDDPG(set=("expert_mean=0.5",)))


@pytest.mark.parametrize("bc,batched", [(False, True), (True, True), (True, False)])
def test_batched_passes_equal_the_losses_term_by_term(demos, bc, batched):
    """The pretraining loss runs the demonstration segments through the replay batch's
    passes (one actor and two critic passes in all; ``batched_passes=False``: a pass per
    term). Its value and both gradients equal a slow reference built from separate
    passes: the plain loss plus ``losses.ddpg_expert_loss`` (plus, with the BC terms,
    ``losses.bc_actor_loss`` and ``losses.qfilter_bc_loss`` on their own passes); at phase
    0 the plain loss alone."""
    from jaxpre import losses

    cfg = dataclasses.replace(TOY, bc_terms=bc, batched_passes=batched)
    agent = ddpg.make_ddpg(cfg, demos)
    # an actor and a critic that disagree with the expert in both directions (the hinge on)
    params, target, batch, segs = _loss_inputs(agent, demos, cfg, scale=3.0)
    h = HYPER.replace(lambda_bc=0.7, lambda_qfilter=0.4, lambda_q=1.3, lambda_pi=0.8)
    ha = h.as_arrays()

    def reference(params, phase):
        plain, _ = agent.loss(params, target, batch, None, ha)
        if not phase:
            return plain
        actor, critic = params
        e = losses.ddpg_expert_loss(
            critic, actor, agent.critic_fn, agent.actor_fn, segs.obs, segs.action, segs.mask,
            h.gamma, h.lambda_q, h.lambda_pi,
        )  # fmt: skip
        total = plain + e.loss
        if bc:
            pi = agent.actor_fn(actor, segs.obs)
            c = jax.lax.stop_gradient(critic)
            q_e = agent.critic_fn(c, segs.obs, segs.action)
            q_pi = agent.critic_fn(c, segs.obs, pi)
            total += h.lambda_bc * losses.bc_actor_loss(pi, segs.action, segs.mask)
            total += losses.qfilter_bc_loss(
                pi, segs.action, q_e, q_pi, segs.mask, h.lambda_qfilter
            ).loss
        return total

    def batched(params, phase):
        return agent.loss(params, target, batch, segs, ha, jnp.float32(phase))[0]

    for phase in (1.0, 0.0):
        want, g_want = jax.value_and_grad(reference)(params, phase)
        got, g_got = jax.value_and_grad(batched)(params, phase)
        np.testing.assert_allclose(float(got), float(want), rtol=1e-5, atol=1e-6)
        for x, y in zip(jax.tree.leaves(g_got), jax.tree.leaves(g_want), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-6)
    # the expert terms are not zero here: phase 1 and phase 0 differ in every network
    g1 = jax.grad(batched)(params, 1.0)
    g0 = jax.grad(batched)(params, 0.0)
    for net1, net0 in zip(g1, g0, strict=True):
        assert not np.allclose(
            np.concatenate([np.ravel(x) for x in jax.tree.leaves(net1)]),
            np.concatenate([np.ravel(x) for x in jax.tree.leaves(net0)]),
            rtol=1e-3,
        )


def test_pretraining_update_has_the_plain_updates_passes(demos):
    """On a GPU an update of these small networks is a chain of kernel launches: the
    pretraining update batches the demonstration rows into the replay batch's passes, so
    it has as many matrix products as the plain one (more rows in each), and one update
    masked by the phase, not a cond, so no select of two updates under vmap."""
    agent = ddpg.make_ddpg(TOY, demos)
    h = HYPER.as_arrays()
    state = jax.eval_shape(agent.init, jax.random.PRNGKey(0), h)
    arrays = ddpg.demo_arrays(demos, TOY)

    def dots(expert, batched=False):
        f = lambda s, hh: agent.update(s, hh, arrays, expert)  # noqa: E731
        if batched:
            f = jax.vmap(f)
            s, hh = jax.tree.map(
                lambda x: jax.ShapeDtypeStruct((2, *jnp.shape(x)), jnp.result_type(x)), (state, h)
            )
        else:
            s, hh = state, h
        jaxpr = str(jax.make_jaxpr(f)(s, hh))
        return jaxpr.count("dot_general"), jaxpr.count("cond[") + jaxpr.count(" cond ")

    (plain, _), (pre, conds) = dots(False), dots(True)
    assert pre == plain, (pre, plain)
    assert conds == 0
    assert dots(True, batched=True)[0] == plain
    agent = ddpg.make_ddpg(dataclasses.replace(TOY, batched_passes=False), demos)
    assert dots(True)[0] > plain  # a pass per term
