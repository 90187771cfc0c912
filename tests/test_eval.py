"""The folded evaluation: its slot bookkeeping against a plain-Python reference, the slot
count against a brute-force count, folded returns against the separate evaluation, a
training trajectory it leaves unchanged, and snapshots at the right steps."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpre.agents import ddpg, ddpg_config, eval_slots

from tiny import TOY_DDPG

# the physics-free env (terminations too, which halfcheetah lacks); 2 slots; snapshots at 0,
# 52, 100, 152, 200, 252 and 300 simulation steps
CFG = TOY_DDPG
OFF = dataclasses.replace(CFG, eval_every_steps=0)
HYPER = ddpg_config.DDPGHyper(pretrain_updates=70.0)

# Tolerance of folded against separate returns. On XLA:CPU a batched step computes each env
# exactly as a smaller batch would, and the two returns come out bit-identical; another
# backend may tile a differently sized batch otherwise and round the last bits apart, which
# 20 steps of damped dynamics (or of contact physics) amplify little. 1e-5 relative would
# catch any wrong snapshot, start state, alive mask or reward sum (these move a return by
# 1e-2 and more here).
RTOL = 1e-5


# ------------------------------------------------------- slot bookkeeping, no physics


def _brute_force_slots(E, N, V, iters):
    """Most snapshots in flight at once: snapshot k starts at iteration ceil(k V / N) and
    runs E iterations (its episodes are truncated at E steps)."""
    starts = [-(-k * V // N) for k in range(iters * N // V + 2)]
    return max(sum(1 for s in starts if s <= i < s + E) for i in range(iters))


@pytest.mark.parametrize(
    "E,N,V", [(20, 4, 50), (20, 4, 30), (20, 4, 100), (7, 3, 5), (10, 1, 3), (5, 8, 8), (3, 5, 9)]
)
def test_slot_count_is_enough_and_tight(E, N, V):
    cfg = dataclasses.replace(CFG, episode_length=E, num_envs=N, eval_every_steps=V)
    # the schedule repeats every V / gcd(N, V) iterations: 3 (E + V) covers it
    assert cfg.eval_slots == _brute_force_slots(E, N, V, iters=3 * (E + V))


def _reference(S, M, N, V, T, rew, lengths):
    """The folded evaluation as specified, in plain Python: episodes end after the drawn
    ``lengths`` (redrawn at each restart), a slot restarts its envs when it takes a
    snapshot, a done env restarts by itself. Returns the records ``(t, slot, k, step,
    mean return)``, the snapshots skipped, and the best ``(return, k)``."""
    count = [[int(lengths[0, j, m]) for m in range(M)] for j in range(S)]
    slots = [None] * S
    taken = skipped = 0
    records, best = [], (-math.inf, None)
    for t in range(T):
        if t * N >= taken * V:
            free = [j for j in range(S) if slots[j] is None]
            if free:
                j = free[0]
                slots[j] = {"k": taken, "step": t * N, "ret": [0.0] * M, "alive": [True] * M}
                count[j] = [int(lengths[t, j, m]) for m in range(M)]
            else:
                skipped += 1
            taken += 1
        for j in range(S):
            for m in range(M):
                count[j][m] -= 1
                done = count[j][m] == 0
                if done:
                    count[j][m] = int(lengths[(t + 1) % T, j, m])
                sl = slots[j]
                if sl is not None and sl["alive"][m]:
                    sl["ret"][m] += float(rew[t, j, m])
                    sl["alive"][m] = not done
        for j in range(S):
            sl = slots[j]
            if sl is not None and not any(sl["alive"]):
                mean = sum(sl["ret"]) / M
                records.append((t, j, sl["k"], sl["step"], mean))
                if mean > best[0]:
                    best = (mean, sl["k"])
                slots[j] = None
    return records, skipped, best


def _jax_slots(S, M, N, V, T, rew, lengths):
    """The same schedule through ``eval_snapshot`` / ``eval_record``; the snapshot's
    "parameters" are its number k, so the best one can be read back."""
    snap = jax.jit(eval_slots.eval_snapshot, static_argnums=4)
    record = jax.jit(eval_slots.eval_record)
    ev = eval_slots.eval_slots_init(jnp.float32(-1.0), S, M)
    count = np.array(lengths[0], np.int64)
    recs = []
    for t in range(T):
        ev, reset = snap(ev, ev.taken.astype(jnp.float32), jnp.int32(t * N), jnp.int32(0), V)
        count = np.where(np.asarray(reset)[:, None], lengths[t], count)
        count = count - 1
        done = count == 0
        count = np.where(done, lengths[(t + 1) % T], count)
        ev, rec = record(ev, jnp.asarray(rew[t]), jnp.asarray(done, jnp.float32))
        recs.append(jax.device_get(rec))
    return ev, recs


@pytest.mark.parametrize("S_minus", [0, 1])
@pytest.mark.parametrize("E,N,V,M", [(20, 4, 30, 2), (7, 3, 5, 3)])
def test_slot_bookkeeping_matches_a_plain_python_reference(E, N, V, M, S_minus):
    """Random rewards and episode lengths in [1, E]; with one slot too few, the reference
    and the jitted functions skip the same snapshots."""
    S = math.ceil(E * N / V) - S_minus
    T = 6 * E
    rng = np.random.default_rng(E * 100 + V)
    rew = rng.normal(size=(T, S, M)).astype(np.float32)
    lengths = rng.integers(1, E + 1, size=(T, S, M))
    lengths[: T // 2] = E  # first half: every episode runs to its time limit
    want, skipped, best = _reference(S, M, N, V, T, rew, lengths)
    ev, recs = _jax_slots(S, M, N, V, T, rew, lengths)
    got = [
        (t, j, int(r["index"][j]), int(r["sim_steps"][j]), float(r["return"][j]))
        for t, r in enumerate(recs)
        for j in range(S)
        if r["valid"][j]
    ]
    assert [g[:4] for g in got] == [w[:4] for w in want]
    np.testing.assert_allclose([g[4] for g in got], [w[4] for w in want], rtol=1e-5, atol=1e-5)
    assert int(ev.skipped) == skipped and (skipped > 0) == (S_minus > 0)
    assert float(ev.best_return) == pytest.approx(best[0], rel=1e-5)
    assert float(ev.best_actor) == best[1]  # the best snapshot's own "parameters"
    # the chunk's compaction keeps the valid records in (iteration, slot) order
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *recs)
    packed = jax.device_get(eval_slots.compact_records(stacked, len(want) + 3))
    assert packed["valid"].tolist() == [True] * len(want) + [False] * 3
    assert packed["index"][: len(want)].tolist() == [w[2] for w in want]
    assert packed["index"][len(want) :].tolist() == [-1] * 3
    assert np.isnan(packed["return"][len(want) :]).all()
    # and no chunk of the real config's length completes more than it has room for
    cfg = dataclasses.replace(CFG, episode_length=E, num_envs=N, eval_every_steps=V)
    per_chunk = np.bincount([w[0] // cfg.iterations_per_chunk for w in want])
    assert per_chunk.max() <= cfg.eval_records_per_chunk


# ------------------------------------------------------------------- with the agent


def _loop(cfg, hyper, seed=0, perturb_eval=False):
    """A run as ``train_ddpg`` drives it: the state after each chunk, the chunk metrics, and
    the folded evaluation rows (the drain's last). ``perturb_eval``: the evaluation slots
    start with the envs and actor copies of another seed's initial state."""
    agent = ddpg.make_ddpg(cfg)
    h = hyper.as_arrays()
    k_init, _ = jax.random.split(jax.random.PRNGKey(seed))
    state = jax.jit(agent.init)(k_init, h)
    if perturb_eval:
        other = jax.jit(agent.init)(jax.random.PRNGKey(seed + 1000), h)
        n = cfg.num_envs
        mix = lambda a, b: jnp.concatenate([a[:n], b[n:]])
        env_state = jax.tree.map(mix, state.env_state, other.env_state)
        state = state.replace(env_state=env_state, evals=other.evals)
    chunk = jax.jit(agent.chunk)
    states, metrics, evals = [state], [], []
    for _ in range(cfg.num_chunks):
        state, m = chunk(state, h, None)
        m = jax.device_get(m)
        evals += eval_slots.folded_rows({k: m.pop(k) for k in list(m) if k.startswith("folded_")})
        metrics.append(m)
        states.append(state)
    if cfg.eval_slots:
        state, rec = jax.jit(agent.drain)(state)
        evals += eval_slots.folded_rows(jax.device_get(rec))
    return {"agent": agent, "k_init": k_init, "states": states, "metrics": metrics,
            "evals": evals, "final": state}  # fmt: skip


@pytest.fixture(scope="module")
def folded():
    return _loop(CFG, HYPER)


@pytest.fixture(scope="module")
def evaluate(folded):
    return jax.jit(folded["agent"].evaluate)


def test_folded_returns_equal_the_separate_evaluation_for_a_fixed_policy(folded, evaluate):
    """actor_lr = 0: every snapshot is the initial actor, so every folded evaluation must
    return what one separate evaluation of it from the same start states does."""
    run = _loop(CFG, HYPER.replace(actor_lr=0.0))
    actor0 = run["states"][0].actor
    for a, b in zip(jax.tree.leaves(actor0), jax.tree.leaves(run["final"].actor), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # the policy stayed fixed
    ref = float(evaluate(actor0, run["agent"].eval_start_key(run["k_init"])))
    got = [e["eval_return"] for e in run["evals"]]
    assert len(got) == 7
    np.testing.assert_allclose(got, ref, rtol=RTOL)
    # other start states give another return: the start states are the ones compared
    other = float(evaluate(actor0, jax.random.PRNGKey(123)))
    assert abs(other - ref) > 1e-3


def test_snapshots_every_eval_every_steps_carry_their_step(folded, evaluate):
    """Snapshot k at the first iteration starting at >= 50 k simulation steps (52: the
    iteration that crossed 50); the ones at chunk starts are of the actor at that start."""
    steps = [e["sim_steps"] for e in folded["evals"]]
    assert steps == [0, 52, 100, 152, 200, 252, 300] == CFG.eval_snapshot_steps()
    assert [e["snapshot"] for e in folded["evals"]] == list(range(7))
    # updates start at iteration 3 (16 transitions stored), 2 per iteration
    assert [e["train_steps"] for e in folded["evals"]] == [2 * max(0, s // 4 - 3) for s in steps]
    assert all(m["evals_skipped"] == 0 for m in folded["metrics"])
    assert [int(m["evals_completed"]) for m in folded["metrics"]] == [1, 2, 2]  # 300: drain
    key = folded["agent"].eval_start_key(folded["k_init"])
    by_step = {e["sim_steps"]: e["eval_return"] for e in folded["evals"]}
    rets = []
    for c, s in enumerate(folded["states"]):  # the actor at the start of chunk c (3: the end)
        rets.append(float(evaluate(s.actor, key)))
        assert by_step[100 * c] == pytest.approx(rets[-1], rel=RTOL), c
    assert len(set(rets)) == 4  # the actors differ, so a snapshot of the wrong one would show
    # the best-evaluated snapshot is kept on the device
    best = max(folded["evals"], key=lambda e: e["eval_return"])
    ev = folded["final"].evals
    assert float(ev.best_return) == pytest.approx(best["eval_return"], rel=1e-6)
    assert int(ev.best_sim_steps) == best["sim_steps"]


TRAINING = ("actor", "critic", "target_actor", "target_critic", "actor_opt", "critic_opt",
            "noise", "buffer", "key", "sim_steps", "train_steps", "ep_return")  # fmt: skip


# The training-state fields that are sums or records of the env's states, and their tolerance
# in the test below (set for MJX's contact physics, which these tests ran on before the toy
# env; its damped dynamics stay inside them); every other field (parameters, optimiser,
# counters) within 1e-4.
PHYSICS_TOL = {"buffer": 2e-2, "env_state": 2e-2, "ep_return": 5e-3}


def _training_leaves(state, n):
    train_envs = jax.tree.map(lambda x: x[:n], state.env_state)
    return {f: jax.tree.leaves(getattr(state, f)) for f in TRAINING} | {
        "env_state": jax.tree.leaves(train_envs)
    }


def test_evaluation_slots_do_not_touch_the_training(folded):
    """The same compiled program with other start states and parameters in the evaluation
    slots: every evaluation differs, the training stays the same bit for bit (the evaluation
    draws no random numbers, writes no transitions, and a batched physics step computes
    each env from its own inputs only)."""
    other = _loop(CFG, HYPER, perturb_eval=True)
    assert other["evals"][0]["eval_return"] != folded["evals"][0]["eval_return"]
    for a, b in zip(folded["metrics"], other["metrics"], strict=True):
        for k in ("critic_loss", "actor_loss", "q", "train_return", "train_episodes"):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    n = CFG.num_envs
    for s1, s2 in zip(folded["states"][1:], other["states"][1:], strict=True):
        t1, t2 = _training_leaves(s1, n), _training_leaves(s2, n)
        for f in t1:
            for a, b in zip(t1[f], t2[f], strict=True):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f)


def test_training_trajectory_is_unchanged_by_the_folded_evaluation(folded):
    """Same seed with and without the folded evaluation: the same training to float
    rounding. Not bit for bit: XLA:CPU vectorises an 8-env physics step (4 training + 4
    evaluation envs) otherwise than a 4-env one, and contact dynamics amplify the last-bit
    differences over 75 steps (measured on halfcheetah's MJX physics, where this test ran before
    the toy env: 3e-6 on the actor parameters; 2e-4 on the training
    return here, 4.6e-4 on a CI machine; 2e-3 on stored observations after 300 steps). The
    tolerances below are a few times those. A coupling (a shared random key, a stored
    evaluation transition, a perturbed training env) changes the exploration noise or the
    stored data, and with them every later update: differences of the order of the values
    themselves, not of their last bits."""
    off = _loop(OFF, HYPER)
    assert off["evals"] == [] and off["final"].evals is None
    for a, b in zip(folded["metrics"], off["metrics"], strict=True):
        for k in b:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-3, atol=1e-3, err_msg=k)
    n = CFG.num_envs
    for s_on, s_off in zip(folded["states"][1:], off["states"][1:], strict=True):
        t_on = _training_leaves(s_on, n)
        t_off = {f: jax.tree.leaves(getattr(s_off, f)) for f in TRAINING}
        t_off["env_state"] = jax.tree.leaves(s_off.env_state)
        for f in t_on:
            tol = PHYSICS_TOL.get(f, 1e-4)
            for a, b in zip(t_on[f], t_off[f], strict=True):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=tol, atol=tol,
                                           err_msg=f)  # fmt: skip
    assert CFG.eval_slots * CFG.eval_envs == 4  # the batch really was wider
    assert folded["states"][1].env_state.obs.shape[0] == n + 4


def test_reset_where_restarts_only_the_masked_envs():
    from jaxpre.envs.brax import make_env

    env = make_env("toy", num_envs=3, episode_length=50)  # VecEnv's own logic, any env
    s0 = jax.jit(env.reset)(jax.random.PRNGKey(0))
    # three envs 4 steps into their episodes, away from their start states
    moved = jax.tree.map(lambda x: x + 1 if x.dtype == jnp.float32 else x, s0.brax)
    s = s0.replace(brax=moved, steps=jnp.full(3, 4, jnp.int32))
    r = env.reset_where(s, jnp.array([False, True, False]))
    np.testing.assert_array_equal(np.asarray(r.steps), [4, 0, 4])
    for a, b, first in zip(
        jax.tree.leaves((r.brax.pipeline_state, r.obs)),
        jax.tree.leaves((s.brax.pipeline_state, s.obs)),
        jax.tree.leaves((s.first_pipeline_state, s.first_obs)),
        strict=True,
    ):
        a, b, first = np.asarray(a), np.asarray(b), np.asarray(first)
        np.testing.assert_array_equal(a[1], first[1])
        np.testing.assert_array_equal(a[[0, 2]], b[[0, 2]])
    assert not np.allclose(np.asarray(r.obs[0]), np.asarray(s.first_obs[0]))
    with pytest.raises(ValueError, match="mask must have shape"):
        env.reset_where(s, jnp.ones(2, bool))
