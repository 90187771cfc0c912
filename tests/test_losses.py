"""Tests for jaxpre.losses against slow float64 references (Python loops and numpy).

Every loss is checked on fresh random inputs for several seeds, under ``jax.jit`` and
``jax.vmap``, for its value and its gradient. The references are written independently of
the implementation: hand-derived numpy gradients for toy linear / quadratic models,
``jax.jacobian`` pieces for small MLPs, and rlax as a second oracle for Retrace.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import rlax

from jaxpre import losses as L

SEEDS = [0, 1, 2]
TOL = dict(rtol=1e-9, atol=1e-11)


@pytest.fixture(autouse=True)
def _x64():
    """float64 for tight comparisons; restored afterwards for the other test files."""
    old = bool(jax.config.jax_enable_x64)
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", old)


def close(a, b, **kw):
    np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), **(TOL | kw))


def exactly_zero(tree):
    for leaf in jax.tree_util.tree_leaves(tree):
        leaf = np.asarray(leaf)
        assert leaf.size > 0
        assert np.all(leaf == 0.0), f"expected exact zeros, max |g| = {np.abs(leaf).max()}"


def softmax(z):
    z = z - z.max(-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(-1, keepdims=True)


def log_softmax(z):
    z = z - z.max(-1, keepdims=True)
    return z - np.log(np.exp(z).sum(-1, keepdims=True))


def np_hinge(x, per_segment=False, literal_sign=False):
    """Value and d value / d x of the critic hinge, written case by case."""
    b = len(x)
    m = float(np.mean(x))
    if not literal_sign and not per_segment:
        return max(-m, 0.0), np.full(b, -1.0 / b if m < 0 else 0.0)
    if not literal_sign and per_segment:
        return float(np.mean(np.maximum(-x, 0.0))), np.where(x < 0, -1.0 / b, 0.0)
    if literal_sign and not per_segment:
        return -max(m, 0.0), np.full(b, -1.0 / b if m > 0 else 0.0)
    return -float(np.mean(np.maximum(x, 0.0))), np.where(x > 0, -1.0 / b, 0.0)


def disc_weights(gamma, mask):
    """gamma^k mask_k by an explicit loop, k counted from each segment's start."""
    w = np.zeros_like(mask)
    for b in range(mask.shape[0]):
        for k in range(mask.shape[1]):
            w[b, k] = gamma**k * mask[b, k]
    return w


def ref_weights(gamma, mask, reduction="discounted_sum"):
    """Per-step weights of X by loops: gamma^k mask_k, or (reduction "mean") B / N on each of
    the N valid steps of the batch, so that mean_b sum_k w_bk A_bk is the plain mean of the
    valid steps' advantages."""
    if reduction == "discounted_sum":
        return disc_weights(gamma, mask)
    b_size, length = mask.shape
    n_valid = sum(1 for b in range(b_size) for k in range(length) if mask[b, k] == 1.0)
    w = np.zeros_like(mask)
    for b in range(b_size):
        for k in range(length):
            if mask[b, k] == 1.0:
                w[b, k] = b_size / n_valid
    return w


def random_mask(rng, b, length):
    """Each segment is real up to a random end, then padding (mask 0)."""
    ends = rng.integers(1, length + 1, size=b)
    return (np.arange(length)[None, :] < ends[:, None]).astype(np.float64)


# ------------------------------------------------------------------ expert advantage sum


@pytest.mark.parametrize("seed", SEEDS)
def test_expert_advantage_sum_matches_loop_jit_and_vmap(seed):
    rng = np.random.default_rng(seed)
    b, n = 4, 7
    q, v = rng.normal(size=(2, b, n))
    mask = random_mask(rng, b, n)
    gamma = rng.uniform(0.5, 0.99)
    ref = [sum(gamma**k * mask[i, k] * (q[i, k] - v[i, k]) for k in range(n)) for i in range(b)]

    f = jax.jit(L.expert_advantage_sum)
    for i in range(b):
        close(f(q[i], v[i], mask[i], gamma), ref[i])
    fv = jax.jit(jax.vmap(L.expert_advantage_sum, in_axes=(0, 0, 0, None)))
    close(fv(q, v, mask, gamma), ref)
    # vmap over a traced gamma too
    gammas = rng.uniform(0.5, 0.99, size=b)
    ref_g = [
        sum(gammas[i] ** k * mask[i, k] * (q[i, k] - v[i, k]) for k in range(n)) for i in range(b)
    ]
    close(jax.vmap(L.expert_advantage_sum)(q, v, mask, gammas), ref_g)

    gq, gv = jax.jit(jax.vmap(jax.grad(L.expert_advantage_sum, argnums=(0, 1)), (0, 0, 0, None)))(
        q, v, mask, gamma
    )
    w = disc_weights(gamma, mask)
    close(gq, w)
    close(gv, -w)


def test_expert_advantage_sum_masked_steps_have_no_effect():
    rng = np.random.default_rng(3)
    n = 6
    q, v = rng.normal(size=(2, n))
    mask = np.array([1, 1, 1, 0, 0, 0], np.float64)
    q2, v2 = q.copy(), v.copy()
    q2[3:] = rng.normal(size=3) * 1e3
    v2[3:] = rng.normal(size=3) * 1e3
    f = jax.jit(jax.value_and_grad(L.expert_advantage_sum, argnums=(0, 1)))
    x1, (gq1, gv1) = f(q, v, mask, 0.9)
    x2, (gq2, gv2) = f(q2, v2, mask, 0.9)
    close(x1, x2, rtol=1e-14, atol=0)
    close(x1, sum(0.9**k * (q[k] - v[k]) for k in range(3)))
    exactly_zero(gq1[3:])
    exactly_zero(gv2[3:])
    np.testing.assert_array_equal(gq1, gq2)
    # an all-padding segment contributes nothing
    assert float(L.expert_advantage_sum(q, v, np.zeros(n), 0.9)) == 0.0


# --------------------------------------------------------------------------- critic hinge


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("per_segment", [False, True])
@pytest.mark.parametrize("literal_sign", [False, True])
def test_hinge_value_and_grad_match_numpy(seed, per_segment, literal_sign):
    rng = np.random.default_rng(seed)
    xs = rng.normal(size=(3, 5)) + np.array([[-1.0], [0.0], [1.0]])  # mostly <0, mixed, >0

    def h(x):
        return L.expert_critic_hinge(x, per_segment=per_segment, literal_sign=literal_sign)

    vals, grads = jax.jit(jax.vmap(jax.value_and_grad(h)))(xs)
    for i, x in enumerate(xs):
        rv, rg = np_hinge(x, per_segment, literal_sign)
        close(vals[i], rv)
        close(grads[i], rg)


def test_hinge_exactly_zero_when_constraint_holds():
    g = jax.jit(jax.value_and_grad(L.expert_critic_hinge))
    gs = jax.jit(jax.value_and_grad(lambda x: L.expert_critic_hinge(x, per_segment=True)))
    for x in (np.array([0.3, 2.0, 0.1]), np.array([1.0, -1.0]), np.zeros(3)):  # X >= 0, incl. 0
        val, grad = g(x)
        assert float(val) == 0.0
        exactly_zero(grad)
    val, grad = gs(np.array([0.0, 0.5, 3.0]))
    assert float(val) == 0.0
    exactly_zero(grad)
    # placement matters: mean(x) >= 0 with a negative segment is slack outside the mean only
    x = np.array([2.0, -1.0])
    assert float(g(x)[0]) == 0.0
    close(gs(x)[0], 0.5)
    close(gs(x)[1], [0.0, -0.5])


def test_hinge_descent_raises_x_when_violated():
    x = jnp.array([-0.4, -1.0, 0.3])
    for per_segment in (False, True):
        grad = jax.jit(jax.grad(lambda z, p=per_segment: L.expert_critic_hinge(z, per_segment=p)))(
            x
        )
        x_new = x - 0.1 * grad
        assert float(jnp.mean(x_new)) > float(jnp.mean(x))
        assert np.all(np.asarray(x_new) >= np.asarray(x))
    # literal sign: ascent on [X]_+, i.e. descent pushes a positive X further up, none if X < 0
    lit = jax.jit(jax.grad(lambda z: L.expert_critic_hinge(z, literal_sign=True)))
    xp = jnp.array([0.5, 1.0])
    assert float(jnp.mean(xp - 0.1 * lit(xp))) > float(jnp.mean(xp))
    exactly_zero(lit(jnp.array([-0.5, -1.0])))


def test_policy_term_is_mean():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 6))
    vals, grads = jax.jit(jax.vmap(jax.value_and_grad(L.expert_policy_term)))(x)
    close(vals, x.mean(1))
    close(grads, np.full_like(x, 1 / 6))


# ------------------------------------------------------------ DDPG toy: linear + quadratic

OD, A, B, LEN = 3, 2, 4, 5


def quad_critic(p, s, a):
    """Q(s, a) = -0.5 a^T P a + a^T C s + d.s + e, linear in its parameters."""
    return (
        -0.5 * jnp.einsum("...i,ij,...j->...", a, p["P"], a)
        + jnp.einsum("...i,ij,...j->...", a, p["C"], s)
        + s @ p["d"]
        + p["e"]
    )


def lin_actor(p, s):
    return s @ p["W"] + p["b"]


def make_ddpg(seed, regime="random"):
    """Toy params and data; ``regime`` forces X < 0 ('violated') or X > 0 ('holds')."""
    rng = np.random.default_rng(seed)
    m = rng.normal(size=(A, A))
    cp = dict(P=m @ m.T + np.eye(A), C=rng.normal(size=(A, OD)), d=rng.normal(size=OD), e=0.3)
    cp["e"] = np.float64(cp["e"])
    obs = rng.normal(size=(B, LEN, OD))
    a_opt = np.linalg.solve(cp["P"], np.einsum("ij,blj->bli", cp["C"], obs)[..., None])[..., 0]
    ap = dict(W=rng.normal(size=(OD, A)), b=rng.normal(size=A))
    act = rng.normal(size=(B, LEN, A))
    if regime == "violated":  # policy near the critic's argmax, expert far from it
        ap = dict(
            W=np.linalg.solve(cp["P"], cp["C"]).T + 0.05 * rng.normal(size=(OD, A)),
            b=0.05 * rng.normal(size=A),
        )
        act = a_opt + rng.normal(size=a_opt.shape)
    elif regime == "holds":  # expert at the critic's argmax
        act = a_opt
    mask = random_mask(rng, B, LEN)
    mask[0] = 1.0
    return cp, ap, obs, act, mask, rng


def np_ddpg_ref(
    cp,
    ap,
    obs,
    act,
    mask,
    gamma,
    lq,
    lp,
    per_segment=False,
    literal_sign=False,
    reduction="discounted_sum",
):
    """Values and gradients of the fused DDPG expert loss, all derived by hand."""
    P, C, d, e = cp["P"], cp["C"], cp["d"], cp["e"]

    def q(s, a):
        return (
            -0.5 * np.einsum("bli,ij,blj->bl", a, P, a)
            + np.einsum("bli,ij,blj->bl", a, C, s)
            + s @ d
            + e
        )

    pi = obs @ ap["W"] + ap["b"]
    w = ref_weights(gamma, mask, reduction)
    x = (w * (q(obs, act) - q(obs, pi))).sum(1)
    hinge, dh = np_hinge(x, per_segment, literal_sign)
    nb = x.shape[0]
    # critic: dX_b/dP = sum_k w (-0.5)(a a^T - pi pi^T), dX_b/dC = sum_k w (a - pi) s^T
    dxdp = -0.5 * (
        np.einsum("bl,bli,blj->bij", w, act, act) - np.einsum("bl,bli,blj->bij", w, pi, pi)
    )
    dxdc = np.einsum("bl,bli,blj->bij", w, act - pi, obs)
    g_critic = dict(
        P=lq * np.einsum("b,bij->ij", dh, dxdp),
        C=lq * np.einsum("b,bij->ij", dh, dxdc),
        d=np.zeros(OD),
        e=np.float64(0.0),
    )
    # actor: deterministic policy gradient, -mean_b sum_k w dQ/da|_{pi(s)} dpi/dtheta
    dqda = -pi @ P.T + obs @ C.T  # P symmetric
    g_actor = dict(
        W=-lp / nb * np.einsum("bl,bli,blj->ij", w, obs, dqda),
        b=-lp / nb * np.einsum("bl,blj->j", w, dqda),
    )
    policy = float(x.mean())
    return dict(loss=lq * hinge + lp * policy, hinge=hinge, policy=policy, x=policy), (
        g_critic,
        g_actor,
    )


def ddpg_fused(cp, ap, obs, act, mask, gamma, lq, lp, per_segment=False, literal_sign=False):
    out = L.ddpg_expert_loss(
        cp,
        ap,
        quad_critic,
        lin_actor,
        obs,
        act,
        mask,
        gamma,
        lq,
        lp,
        per_segment=per_segment,
        literal_sign=literal_sign,
    )
    return out.loss, out


_ddpg_vg = jax.jit(
    jax.value_and_grad(ddpg_fused, argnums=(0, 1), has_aux=True), static_argnums=(8, 9)
)


def ddpg_vg(cp, ap, obs, act, mask, gamma, lq, lp, per_segment=False, literal_sign=False):
    return _ddpg_vg(cp, ap, obs, act, mask, gamma, lq, lp, per_segment, literal_sign)


def check_expert_out(out, ref_vals, i=None):
    for name in ("loss", "hinge", "policy", "x"):
        got = getattr(out, name) if i is None else getattr(out, name)[i]
        close(got, ref_vals[name])


def check_tree(got, ref, i=None):
    for key in ref:
        close(got[key] if i is None else got[key][i], ref[key])


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("regime", ["violated", "holds", "random"])
@pytest.mark.parametrize("per_segment", [False, True])
def test_ddpg_expert_loss_value_and_grads_match_numpy(seed, regime, per_segment):
    cp, ap, obs, act, mask, rng = make_ddpg(seed, regime)
    gamma, lq, lp = rng.uniform(0.8, 0.99), rng.uniform(0.5, 2), rng.uniform(0.5, 2)
    (_, out), (gc, ga) = ddpg_vg(cp, ap, obs, act, mask, gamma, lq, lp, per_segment)
    ref_vals, (rc, ra) = np_ddpg_ref(cp, ap, obs, act, mask, gamma, lq, lp, per_segment)
    check_expert_out(out, ref_vals)
    check_tree(gc, rc)
    check_tree(ga, ra)
    if regime == "violated":
        assert ref_vals["x"] < 0 and np.abs(gc["P"]).max() > 1e-3
    if regime == "holds":
        assert ref_vals["x"] > 0
        exactly_zero(gc)  # hinge inactive: the critic gets exactly nothing
    assert np.abs(ga["W"]).max() > 1e-6  # the test has something to compare


@pytest.mark.parametrize("seed", SEEDS)
def test_ddpg_expert_loss_under_vmap_over_data_and_hyperparameters(seed):
    datas = [make_ddpg(seed * 10 + j, r) for j, r in enumerate(["violated", "holds", "random"])]
    cp, ap = datas[0][0], datas[0][1]
    obs, act, mask = (np.stack([d[i] for d in datas]) for i in (2, 3, 4))
    gammas = np.array([0.9, 0.99, 0.7])
    lqs = np.array([1.0, 0.5, 2.0])
    lps = np.array([0.3, 1.0, 0.0])
    g = jax.value_and_grad(ddpg_fused, argnums=(0, 1), has_aux=True)
    f = jax.jit(jax.vmap(g, in_axes=(None, None, 0, 0, 0, 0, 0, 0)))
    (_, out), (gc, ga) = f(cp, ap, obs, act, mask, gammas, lqs, lps)
    for i in range(3):
        ref_vals, (rc, ra) = np_ddpg_ref(cp, ap, obs[i], act[i], mask[i], gammas[i], lqs[i], lps[i])
        check_expert_out(out, ref_vals, i)
        check_tree(gc, rc, i)
        check_tree(ga, ra, i)


@pytest.mark.parametrize("literal_sign", [False, True])
def test_ddpg_expert_literal_sign(literal_sign):
    for regime in ("violated", "holds"):
        cp, ap, obs, act, mask, _ = make_ddpg(5, regime)
        (_, out), (gc, _) = ddpg_vg(cp, ap, obs, act, mask, 0.95, 1.0, 1.0, False, literal_sign)
        ref_vals, (rc, _) = np_ddpg_ref(cp, ap, obs, act, mask, 0.95, 1.0, 1.0, False, literal_sign)
        check_expert_out(out, ref_vals)
        check_tree(gc, rc)
        active = (regime == "violated") != literal_sign
        assert (np.abs(gc["P"]).max() > 1e-6) == active


def test_ddpg_hinge_descent_step_raises_x_and_leaves_actor_alone():
    cp, ap, obs, act, mask, _ = make_ddpg(1, "violated")
    out = L.ExpertLoss(*ddpg_vg(cp, ap, obs, act, mask, 0.95, 1.0, 1.0)[0][1])
    assert float(out.x) < 0
    (_, out_h), (gc, ga) = ddpg_vg(cp, ap, obs, act, mask, 0.95, 1.0, 0.0)  # hinge only
    exactly_zero(ga)  # the hinge sends no gradient to the policy
    cp_new = jax.tree_util.tree_map(lambda p, g: p - 1e-3 * g, cp, gc)
    assert float(ddpg_vg(cp_new, ap, obs, act, mask, 0.95, 1.0, 1.0)[0][1].x) > float(out.x)
    # and the policy term sends none to the critic
    _, (gc_pi, ga_pi) = ddpg_vg(cp, ap, obs, act, mask, 0.95, 0.0, 1.0)
    exactly_zero(gc_pi)
    assert np.abs(ga_pi["W"]).max() > 1e-6


# --------------------------------------------------------- DDPG with MLPs, jacobian oracle


def mlp_actor(p, s):
    return jnp.tanh(s @ p["W1"] + p["b1"]) @ p["W2"]


def mlp_critic(p, s, a):
    h = jnp.tanh(jnp.concatenate([s, a], -1) @ p["V1"] + p["c1"])
    return h @ p["v2"]


@jax.jit
def mlp_pieces(cp, ap, s, a_star):
    """Per-state Q values, dQ/da at pi(s), dpi/dtheta and dQ/dw, one state at a time (vmap)."""
    one = lambda f, *ax: jax.vmap(f, in_axes=ax)
    a_pi = one(mlp_actor, None, 0)(ap, s)
    return (
        one(mlp_critic, None, 0, 0)(cp, s, a_star),
        one(mlp_critic, None, 0, 0)(cp, s, a_pi),
        one(jax.grad(mlp_critic, argnums=2), None, 0, 0)(cp, s, a_pi),
        one(jax.jacobian(mlp_actor), None, 0)(ap, s),
        one(jax.grad(mlp_critic), None, 0, 0)(cp, s, a_star),
        one(jax.grad(mlp_critic), None, 0, 0)(cp, s, a_pi),
    )


@jax.jit
def mlp_fused_vg(cp, ap, obs, act, mask, gamma, lq, lp):
    def fused(c, a):
        out = L.ddpg_expert_loss(c, a, mlp_critic, mlp_actor, obs, act, mask, gamma, lq, lp)
        return out.loss, out

    return jax.value_and_grad(fused, argnums=(0, 1), has_aux=True)(cp, ap)


@pytest.mark.parametrize("seed", SEEDS)
def test_ddpg_expert_mlp_grads_vs_jacobian_pieces(seed):
    rng = np.random.default_rng(seed)
    hid = 4
    ap = dict(W1=rng.normal(size=(OD, hid)), b1=rng.normal(size=hid), W2=rng.normal(size=(hid, A)))
    cp = dict(V1=rng.normal(size=(OD + A, hid)), c1=rng.normal(size=hid), v2=rng.normal(size=hid))
    obs, act = rng.normal(size=(B, LEN, OD)), rng.normal(size=(B, LEN, A))
    mask = random_mask(rng, B, LEN)
    gamma, lq, lp = 0.9, 1.3, 0.7

    (_, out), (gc, ga) = mlp_fused_vg(cp, ap, obs, act, mask, gamma, lq, lp)

    # reference: per state, from jax.grad / jax.jacobian pieces of the plain functions
    w = disc_weights(gamma, mask).reshape(-1)
    seg = np.repeat(np.arange(B), LEN)
    q_star, q_pi, dqda, jac, dqdw_star, dqdw_pi = (
        jax.tree_util.tree_map(np.asarray, t)
        for t in mlp_pieces(cp, ap, obs.reshape(-1, OD), act.reshape(-1, A))
    )
    xs = np.array([np.sum((w * (q_star - q_pi))[seg == b]) for b in range(B)])
    # dpg: -mean_b sum_k w_k dQ/da . dpi/dtheta; jac leaves are [N, A, *param_shape]
    dpg = {key: -np.einsum("n,na,na...->...", w, dqda, jac[key]) / B for key in ap}
    dxdw = [
        {key: np.einsum("n,n...->...", w * (seg == b), dqdw_star[key] - dqdw_pi[key]) for key in cp}
        for b in range(B)
    ]
    hinge, dh = np_hinge(xs)
    close(out.x, xs.mean())
    close(out.hinge, hinge)
    for key in ap:
        close(ga[key], lp * dpg[key])
    for key in cp:
        close(gc[key], lq * sum(dh[b] * dxdw[b][key] for b in range(B)))


# ------------------------------------------------------------------- discrete expert loss

NA = 3


def np_discrete_ref(
    q,
    logits,
    act,
    mask,
    gamma,
    lq,
    lp,
    per_segment=False,
    literal_sign=False,
    reduction="discounted_sum",
):
    """Values and gradients wrt q_values and logits of the fused discrete expert loss."""
    nb = q.shape[0]
    pi = softmax(logits)
    v = (pi * q).sum(-1)
    onehot = np.eye(q.shape[-1])[act]
    q_a = (onehot * q).sum(-1)
    w = ref_weights(gamma, mask, reduction)
    x = (w * (q_a - v)).sum(1)
    hinge, dh = np_hinge(x, per_segment, literal_sign)
    g_q = lq * (dh[:, None] * w)[..., None] * (onehot - pi)
    # d/dlogits sum_a pi(a) Q(a) = pi (Q - V): sum_a grad pi(a|s*) Q(s*, a), weighted -gamma^k
    g_logits = lp / nb * (-w)[..., None] * pi * (q - v[..., None])
    policy = float(x.mean())
    vals = dict(loss=lq * hinge + lp * policy, hinge=hinge, policy=policy, x=policy)
    return vals, g_q, g_logits


def make_discrete(seed, b=B, length=LEN):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(b, length, NA))
    logits = rng.normal(size=(b, length, NA))
    act = rng.integers(0, NA, size=(b, length))
    return q, logits, act, random_mask(rng, b, length), rng


def disc_fused(q, logits, act, mask, gamma, lq, lp, per_segment=False, literal_sign=False):
    out = L.discrete_expert_loss(
        q, logits, act, mask, gamma, lq, lp, per_segment=per_segment, literal_sign=literal_sign
    )
    return out.loss, out


_disc_vg = jax.jit(
    jax.value_and_grad(disc_fused, argnums=(0, 1), has_aux=True), static_argnums=(7, 8)
)


def disc_vg(q, logits, act, mask, gamma, lq, lp, per_segment=False, literal_sign=False):
    return _disc_vg(q, logits, act, mask, gamma, lq, lp, per_segment, literal_sign)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("per_segment", [False, True])
@pytest.mark.parametrize("literal_sign", [False, True])
def test_discrete_expert_loss_value_and_grads_match_numpy(seed, per_segment, literal_sign):
    q, logits, act, mask, rng = make_discrete(seed)
    q[0] -= 3.0 * np.eye(NA)[act[0]]  # make segment 0 strongly negative: hinge active
    gamma, lq, lp = rng.uniform(0.8, 0.99), rng.uniform(0.5, 2), rng.uniform(0.5, 2)
    (_, out), (gq, gl) = disc_vg(q, logits, act, mask, gamma, lq, lp, per_segment, literal_sign)
    vals, rq, rl = np_discrete_ref(q, logits, act, mask, gamma, lq, lp, per_segment, literal_sign)
    check_expert_out(out, vals)
    close(gq, rq)
    close(gl, rl)
    assert np.abs(rl).max() > 1e-6


@pytest.mark.parametrize("seed", SEEDS)
def test_discrete_expert_loss_under_vmap(seed):
    items = [make_discrete(seed * 7 + j) for j in range(3)]
    q, logits, act, mask = (np.stack([it[i] for it in items]) for i in range(4))
    gammas, lqs, lps = np.array([0.9, 0.5, 0.99]), np.array([1.0, 2.0, 0.0]), np.ones(3)
    f = jax.jit(jax.vmap(jax.value_and_grad(disc_fused, argnums=(0, 1), has_aux=True)))
    (_, out), (gq, gl) = f(q, logits, act, mask, gammas, lqs, lps)
    for i in range(3):
        vals, rq, rl = np_discrete_ref(q[i], logits[i], act[i], mask[i], gammas[i], lqs[i], lps[i])
        check_expert_out(out, vals, i)
        close(gq[i], rq)
        close(gl[i], rl)


def torso_net(p, obs):
    h = jnp.tanh(obs @ p["Wt"])
    return h @ p["Wq"], h @ p["Wp"]


def make_torso(seed):
    rng = np.random.default_rng(seed)
    hid = 5
    p = dict(
        Wt=rng.normal(size=(OD, hid)), Wq=rng.normal(size=(hid, NA)), Wp=rng.normal(size=(hid, NA))
    )
    obs = rng.normal(size=(B, LEN, OD))
    return p, obs, random_mask(rng, B, LEN), rng


def np_torso_grads(p, obs, g_q, g_logits):
    """Back-propagation through the toy torso by hand, given d loss / d (q, logits)."""
    h = np.tanh(obs @ p["Wt"])
    dh = g_q @ p["Wq"].T + g_logits @ p["Wp"].T
    return dict(
        Wt=np.einsum("blo,blh->oh", obs, dh * (1 - h**2)),
        Wq=np.einsum("blh,bla->ha", h, g_q),
        Wp=np.einsum("blh,bla->ha", h, g_logits),
    )


def torso_parts(params, obs, act, mask, gamma, lq, lp, literal_sign=False):
    q, logits = torso_net(params, obs)
    return L.discrete_expert_loss(q, logits, act, mask, gamma, lq, lp, literal_sign=literal_sign)


@jax.jit
def torso_all(params, obs, act, mask, gamma, lq, lp):
    """Parts and the gradients of hinge, policy, loss and the literal-sign hinge."""
    out = torso_parts(params, obs, act, mask, gamma, lq, lp)
    grads = {
        name: jax.grad(lambda t, n=name: getattr(torso_parts(t, obs, act, mask, gamma, lq, lp), n))(
            params
        )
        for name in ("hinge", "policy", "loss")
    }
    grads["literal"] = jax.grad(
        lambda t: torso_parts(t, obs, act, mask, gamma, lq, lp, literal_sign=True).hinge
    )(params)
    return out, grads


@pytest.mark.parametrize("seed", SEEDS)
def test_discrete_shared_torso_hinge_via_q_only_policy_via_pi_only(seed):
    p, obs, mask, rng = make_torso(seed)
    q0, _ = torso_net(p, obs)
    act = np.asarray(jnp.argmin(q0, -1))  # the worst action: X < 0, hinge active
    gamma, lq, lp = 0.9, 1.5, 0.8
    out, grads = torso_all(p, obs, act, mask, gamma, lq, lp)
    assert float(out.x) < 0
    g_hinge, g_policy, g_loss = grads["hinge"], grads["policy"], grads["loss"]
    exactly_zero(grads["literal"])  # literal sign: inactive while X < 0
    exactly_zero(g_hinge["Wp"])
    exactly_zero(g_policy["Wq"])

    q_np, logits_np = (np.asarray(z) for z in torso_net(p, obs))
    _, rq, rl = np_discrete_ref(q_np, logits_np, act, mask, gamma, 1.0, 1.0)
    ref_h = np_torso_grads(p, obs, rq, np.zeros_like(rl))
    ref_p = np_torso_grads(p, obs, np.zeros_like(rq), rl)
    check_tree(g_hinge, ref_h)
    check_tree(g_policy, ref_p)
    check_tree(g_loss, {k: lq * ref_h[k] + lp * ref_p[k] for k in p})
    # a small descent step on the hinge, torso included, raises X
    p_new = jax.tree_util.tree_map(lambda a, g: a - 1e-3 * g, p, g_hinge)
    assert float(torso_all(p_new, obs, act, mask, gamma, lq, lp)[0].x) > float(out.x)


def test_discrete_literal_sign_descent_raises_positive_x():
    p, obs, mask, _ = make_torso(4)
    q0, _ = torso_net(p, obs)
    act = np.asarray(jnp.argmax(q0, -1))  # the best action: X > 0
    out, grads = torso_all(p, obs, act, mask, 0.9, 1.0, 1.0)
    x0 = float(out.x)
    assert x0 > 0
    exactly_zero(grads["hinge"])
    g = grads["literal"]
    exactly_zero(g["Wp"])
    assert np.abs(g["Wq"]).max() > 1e-6
    p_new = jax.tree_util.tree_map(lambda a, d: a - 1e-3 * d, p, g)
    assert float(torso_all(p_new, obs, act, mask, 0.9, 1.0, 1.0)[0].x) > x0


# ------------------------------------------------------------- masking and segment starts


def test_discrete_masked_steps_have_no_effect():
    q, logits, act, mask, rng = make_discrete(11)
    mask[:, -2:] = 0.0
    q2, logits2, act2 = q.copy(), logits.copy(), act.copy()
    pad = mask == 0
    q2[pad] = rng.normal(size=(pad.sum(), NA)) * 100
    logits2[pad] = rng.normal(size=(pad.sum(), NA)) * 10
    act2[pad] = rng.integers(0, NA, size=pad.sum())
    (_, o1), (gq1, gl1) = disc_vg(q, logits, act, mask, 0.9, 1.0, 1.0)
    (_, o2), (gq2, gl2) = disc_vg(q2, logits2, act2, mask, 0.9, 1.0, 1.0)
    for name in ("loss", "hinge", "policy", "x"):
        close(getattr(o1, name), getattr(o2, name), rtol=1e-13, atol=1e-15)
    exactly_zero(np.asarray(gq2)[pad])
    exactly_zero(np.asarray(gl2)[pad])
    close(gq1, gq2, rtol=1e-13, atol=1e-15)
    close(gl1, gl2, rtol=1e-13, atol=1e-15)


def test_ddpg_masked_steps_have_no_effect():
    cp, ap, obs, act, mask, rng = make_ddpg(2, "violated")
    mask[:, -2:] = 0.0
    obs2, act2 = obs.copy(), act.copy()
    obs2[:, -2:] = rng.normal(size=obs2[:, -2:].shape) * 50
    act2[:, -2:] = rng.normal(size=act2[:, -2:].shape) * 50
    (_, o1), g1 = ddpg_vg(cp, ap, obs, act, mask, 0.9, 1.0, 1.0)
    (_, o2), g2 = ddpg_vg(cp, ap, obs2, act2, mask, 0.9, 1.0, 1.0)
    for name in ("loss", "hinge", "policy", "x"):
        close(getattr(o1, name), getattr(o2, name), rtol=1e-12, atol=1e-13)
    for a, b in zip(jax.tree_util.tree_leaves(g1), jax.tree_util.tree_leaves(g2), strict=True):
        close(a, b, rtol=1e-12, atol=1e-13)


def test_discount_restarts_at_each_segment_start():
    rng = np.random.default_rng(8)
    t_len, length, starts, gamma = 12, 5, [0, 3, 7], 0.8
    q_traj, logit_traj = rng.normal(size=(2, t_len, NA))
    act_traj = rng.integers(0, NA, size=t_len)
    q = np.stack([q_traj[s : s + length] for s in starts])
    logits = np.stack([logit_traj[s : s + length] for s in starts])
    act = np.stack([act_traj[s : s + length] for s in starts])
    mask = np.ones((len(starts), length))
    out = jax.jit(L.discrete_expert_loss)(q, logits, act, mask, gamma)
    pi = softmax(logit_traj)
    adv = q_traj[np.arange(t_len), act_traj] - (pi * q_traj).sum(-1)
    per_seg = [sum(gamma**k * adv[s + k] for k in range(length)) for s in starts]
    absolute = [sum(gamma ** (s + k) * adv[s + k] for k in range(length)) for s in starts]
    close(out.x, np.mean(per_seg))
    assert not np.isclose(np.mean(per_seg), np.mean(absolute))


# ---------------------------------------------------- reduction of X and traced switches


def loop_mean_advantage(adv, mask):
    """The authors' X: the plain mean of the advantages of the valid steps, by a loop."""
    vals = [adv[b, k] for b in range(adv.shape[0]) for k in range(adv.shape[1]) if mask[b, k]]
    return sum(vals) / len(vals)


def batch_x(w, q, v):
    return np.asarray(jnp.mean(jnp.sum(w * (q - v), axis=-1)))


@pytest.mark.parametrize("seed", SEEDS)
def test_expert_step_weights_match_loops_static_and_traced(seed):
    rng = np.random.default_rng(seed)
    b, n = 5, 6
    q, v = rng.normal(size=(2, b, n))
    mask = random_mask(rng, b, n)
    mask[1, 2:] = 0.0  # at least one short segment, so the two means differ
    gamma = rng.uniform(0.8, 0.99)
    w_sum = jax.jit(L.expert_step_weights, static_argnums=2)(mask, gamma, "discounted_sum")
    w_mean = jax.jit(L.expert_step_weights, static_argnums=2)(mask, gamma, "mean")
    close(w_sum, ref_weights(gamma, mask))
    close(w_mean, ref_weights(gamma, mask, "mean"))
    # the batch's X under each reduction, against loops written from the definitions
    ref_sum = np.mean(
        [sum(gamma**k * mask[i, k] * (q[i, k] - v[i, k]) for k in range(n)) for i in range(b)]
    )
    close(batch_x(w_sum, q, v), ref_sum)
    close(batch_x(w_mean, q, v), loop_mean_advantage(q - v, mask))
    # a traced 0/1 switch selects exactly one of the two, under jit and vmap
    sel = jax.jit(jax.vmap(L.expert_step_weights, in_axes=(None, None, 0)))
    both = sel(mask, gamma, jnp.array([0.0, 1.0]))
    np.testing.assert_array_equal(both[0], w_sum)
    np.testing.assert_array_equal(both[1], w_mean)


def test_mean_reduction_of_full_segments_is_each_segments_mean_and_smaller_by_the_sum():
    rng = np.random.default_rng(7)
    b, n, gamma = 3, 10, 0.99
    mask = np.ones((b, n))
    w = np.asarray(L.expert_step_weights(mask, gamma, "mean"))
    adv = rng.normal(size=(b, n))
    close((w * adv).sum(1), adv.mean(1))
    # a constant advantage a: X = a under the mean, a * sum_k gamma^k under the sum (9.56 here)
    w_sum = np.asarray(L.expert_step_weights(mask, gamma, "discounted_sum"))
    ratio = (w_sum * 2.0).sum(1).mean() / (w * 2.0).sum(1).mean()
    close(ratio, (1 - gamma**n) / (1 - gamma))
    assert 9.5 < ratio < 9.6


def test_mean_reduction_ignores_masked_steps_and_survives_all_padding():
    rng = np.random.default_rng(4)
    q, logits, act, mask, _ = make_discrete(12)
    mask[:, -2:] = 0.0
    q2, logits2 = q.copy(), logits.copy()
    q2[:, -2:] = rng.normal(size=q2[:, -2:].shape) * 1e3
    logits2[:, -2:] = rng.normal(size=logits2[:, -2:].shape) * 1e2
    for traced in (False, True):
        red = jnp.float64(1.0) if traced else "mean"
        f = jax.jit(
            jax.value_and_grad(
                lambda qq, ll: L.discrete_expert_loss(qq, ll, act, mask, 0.9, reduction=red).loss,
                argnums=(0, 1),
            )
        )
        v1, (gq1, gl1) = f(q, logits)
        v2, (gq2, gl2) = f(q2, logits2)
        close(v1, v2, rtol=1e-13, atol=1e-13)
        exactly_zero(gq1[:, -2:])
        exactly_zero(gl2[:, -2:])
        close(gq1, gq2, rtol=1e-12, atol=1e-13)
    # an all-padding batch: X = 0, finite gradients (no division by zero valid steps)
    zero = np.zeros_like(mask)
    for red in ("mean", jnp.float64(1.0)):
        out, grads = jax.value_and_grad(
            lambda qq: L.discrete_expert_loss(qq, logits, act, zero, 0.9, reduction=red).loss
        )(q)
        assert float(out) == 0.0
        exactly_zero(grads)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("regime", ["violated", "holds", "random"])
@pytest.mark.parametrize("per_segment", [False, True])
def test_ddpg_expert_loss_mean_reduction_matches_numpy(seed, regime, per_segment):
    cp, ap, obs, act, mask, rng = make_ddpg(seed, regime)
    mask[1, 3:] = 0.0  # segments of unequal length
    gamma, lq, lp = rng.uniform(0.8, 0.99), rng.uniform(0.5, 2), rng.uniform(0.5, 2)
    ref_vals, (rc, ra) = np_ddpg_ref(
        cp, ap, obs, act, mask, gamma, lq, lp, per_segment, reduction="mean"
    )
    pi = obs @ ap["W"] + ap["b"]
    q_fn = lambda a: np.asarray(quad_critic(cp, obs, a))  # noqa: E731
    close(ref_vals["x"], loop_mean_advantage(q_fn(act) - q_fn(pi), mask))
    for red in ("mean", jnp.float64(1.0)):

        def f(c, a, red=red):
            out = L.ddpg_expert_loss(
                c,
                a,
                quad_critic,
                lin_actor,
                obs,
                act,
                mask,
                gamma,
                lq,
                lp,
                per_segment=per_segment,
                reduction=red,
            )
            return out.loss, out

        (_, out), (gc, ga) = jax.jit(jax.value_and_grad(f, argnums=(0, 1), has_aux=True))(cp, ap)
        check_expert_out(out, ref_vals)
        check_tree(gc, rc)
        check_tree(ga, ra)
    if regime == "holds":
        exactly_zero(gc)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("per_segment", [False, True])
@pytest.mark.parametrize("literal_sign", [False, True])
def test_discrete_expert_loss_mean_reduction_matches_numpy(seed, per_segment, literal_sign):
    q, logits, act, mask, rng = make_discrete(seed)
    q[0] -= 3.0 * np.eye(NA)[act[0]]
    gamma, lq, lp = rng.uniform(0.8, 0.99), rng.uniform(0.5, 2), rng.uniform(0.5, 2)
    vals, rq, rl = np_discrete_ref(
        q, logits, act, mask, gamma, lq, lp, per_segment, literal_sign, reduction="mean"
    )
    v = (softmax(logits) * q).sum(-1)
    q_a = np.take_along_axis(q, act[..., None], -1)[..., 0]
    close(vals["x"], loop_mean_advantage(q_a - v, mask))

    def f(qq, ll):
        out = L.discrete_expert_loss(
            qq,
            ll,
            act,
            mask,
            gamma,
            lq,
            lp,
            per_segment=per_segment,
            literal_sign=literal_sign,
            reduction="mean",
        )
        return out.loss, out

    (_, out), (gq, gl) = jax.jit(jax.value_and_grad(f, argnums=(0, 1), has_aux=True))(q, logits)
    check_expert_out(out, vals)
    close(gq, rq)
    close(gl, rl)


def test_traced_switches_equal_the_static_choices_in_one_vmapped_call():
    """literal_sign and reduction as traced 0/1 scalars, all four combinations in one vmap:
    each equals the loss with the static bool / string, value and gradients."""
    for regime in ("violated", "holds"):
        cp, ap, obs, act, mask, _ = make_ddpg(3, regime)
        mask[2, 2:] = 0.0

        def f(c, a, lit, red):
            out = L.ddpg_expert_loss(
                c,
                a,
                quad_critic,
                lin_actor,
                obs,
                act,
                mask,
                0.95,
                1.0,
                1.0,
                literal_sign=lit,
                reduction=red,
            )
            return out.loss, out

        vg = jax.value_and_grad(f, argnums=(0, 1), has_aux=True)
        lits = jnp.array([0.0, 1.0, 0.0, 1.0])
        reds = jnp.array([0.0, 0.0, 1.0, 1.0])
        (_, outs), (gcs, gas) = jax.jit(jax.vmap(vg, in_axes=(None, None, 0, 0)))(
            cp, ap, lits, reds
        )
        for i, (lit, red) in enumerate(
            [(False, "discounted_sum"), (True, "discounted_sum"), (False, "mean"), (True, "mean")]
        ):
            ref_vals, (rc, ra) = np_ddpg_ref(
                cp, ap, obs, act, mask, 0.95, 1.0, 1.0, literal_sign=lit, reduction=red
            )
            check_expert_out(outs, ref_vals, i)
            check_tree(gcs, rc, i)
            check_tree(gas, ra, i)
            (_, o_static), (gc_s, _) = jax.jit(vg, static_argnums=(2, 3))(cp, ap, lit, red)
            np.testing.assert_allclose(outs.loss[i], o_static.loss, rtol=1e-14, atol=0)
            for key in gc_s:
                np.testing.assert_allclose(gcs[key][i], gc_s[key], rtol=1e-12, atol=1e-14)
        # the printed sign is active exactly where the violation reading is not
        active = np.abs(np.asarray(gcs["P"])).reshape(4, -1).max(1) > 1e-9
        assert list(active[:2]) == ([True, False] if regime == "violated" else [False, True])


def test_bad_reduction_and_flags_raise_value_error():
    x = jnp.zeros(3)
    mask = np.ones((2, 3))
    with pytest.raises(ValueError, match="^reduction must be one of"):
        L.expert_step_weights(mask, 0.9, "sum")
    with pytest.raises(ValueError, match="^reduction must be a scalar"):
        L.expert_step_weights(mask, 0.9, jnp.zeros(2))
    with pytest.raises(ValueError, match="^literal_sign must be a scalar"):
        L.expert_critic_hinge(x, literal_sign=jnp.zeros(2))
    with pytest.raises(ValueError, match="^literal_sign must be a bool"):
        L.expert_critic_hinge(x, literal_sign="yes")
    with pytest.raises(ValueError, match="^mask must have rank 2"):
        L.expert_step_weights(np.ones(3), 0.9)


# ------------------------------------------------- fused = base + lambda-weighted terms


def ddpg_base_loss(cp, ap, batch, gamma):
    s, a, r, term, s2, cp_t, ap_t = batch
    q_tm1 = quad_critic(cp, s, a)
    q_t = quad_critic(cp_t, s2, lin_actor(ap_t, s2))
    critic = jnp.mean(jax.vmap(L.ddpg_critic_loss, (0, 0, 0, 0, None))(q_tm1, r, term, q_t, gamma))
    q_pi = quad_critic(jax.lax.stop_gradient(cp), s, lin_actor(ap, s))
    return critic + jnp.mean(jax.vmap(L.ddpg_actor_loss)(q_pi))


def ddpg_total(cp, ap, lq, lp, obs, act, mask, batch, gamma):
    out = L.ddpg_expert_loss(cp, ap, quad_critic, lin_actor, obs, act, mask, gamma, lq, lp)
    return ddpg_base_loss(cp, ap, batch, gamma) + out.loss


def ddpg_term(cp, ap, obs, act, mask, gamma, name):
    return getattr(L.ddpg_expert_loss(cp, ap, quad_critic, lin_actor, obs, act, mask, gamma), name)


_g_total = jax.jit(jax.grad(ddpg_total, argnums=(0, 1)))
_g_base = jax.jit(jax.grad(ddpg_base_loss, argnums=(0, 1)))
_g_term = jax.jit(jax.grad(ddpg_term, argnums=(0, 1)), static_argnums=6)


@pytest.mark.parametrize("seed", SEEDS)
def test_ddpg_fused_grads_are_base_plus_weighted_terms(seed):
    cp, ap, obs, act, mask, rng = make_ddpg(seed, "violated")
    n = 6
    batch = (
        rng.normal(size=(n, OD)),
        rng.normal(size=(n, A)),
        rng.normal(size=n),
        (rng.uniform(size=n) < 0.3).astype(np.float64),
        rng.normal(size=(n, OD)),
        jax.tree_util.tree_map(lambda x: x + 0.1, cp),
        jax.tree_util.tree_map(lambda x: x - 0.1, ap),
    )
    gamma = 0.95
    data = (obs, act, mask, batch, gamma)
    leaves = jax.tree_util.tree_leaves
    g_base = _g_base(cp, ap, batch, gamma)
    # lambda = 0 gives back the base gradients: the fused loss then contributes exact zeros,
    # and the sum matches the base program up to XLA's fusion order (an ulp)
    exactly_zero(ddpg_vg(cp, ap, obs, act, mask, gamma, 0.0, 0.0)[1])
    for a, b in zip(leaves(_g_total(cp, ap, 0.0, 0.0, *data)), leaves(g_base), strict=True):
        close(a, b, rtol=1e-14, atol=1e-15)
    g_h = _g_term(cp, ap, obs, act, mask, gamma, "hinge")
    g_p = _g_term(cp, ap, obs, act, mask, gamma, "policy")
    lq, lp = 0.7, 2.5
    got = _g_total(cp, ap, lq, lp, *data)
    want = jax.tree_util.tree_map(lambda b, h, p: b + lq * h + lp * p, g_base, g_h, g_p)
    for a, b in zip(leaves(got), leaves(want), strict=True):
        close(a, b)
    # and against the hand-derived references
    _, (rc, ra) = np_ddpg_ref(cp, ap, obs, act, mask, gamma, lq, lp)
    check_tree(jax.tree_util.tree_map(lambda t, b: t - b, got[0], g_base[0]), rc)
    check_tree(jax.tree_util.tree_map(lambda t, b: t - b, got[1], g_base[1]), ra)


def test_discrete_fused_with_zero_lambdas_gives_base_gradients():
    p, obs, mask, rng = make_torso(6)
    act = rng.integers(0, NA, size=(B, LEN))

    def base(params):
        q, logits = torso_net(params, obs)
        return jnp.mean(q**2) + jnp.mean(L.entropy(logits))

    def total(params, lq, lp):
        q, logits = torso_net(params, obs)
        return base(params) + L.discrete_expert_loss(q, logits, act, mask, 0.9, lq, lp).loss

    g_base = jax.jit(jax.grad(base))(p)
    g_tot = jax.jit(jax.grad(total))
    g_zero = g_tot(p, 0.0, 0.0)
    for k in p:
        close(g_zero[k], g_base[k], rtol=1e-14, atol=1e-15)
    # the fused loss with both lambdas 0 contributes exactly nothing, so base + fused == base
    q, logits = (np.asarray(z) for z in torso_net(p, obs))
    _, (gq, gl) = disc_vg(q, logits, act, mask, 0.9, 0.0, 0.0)
    exactly_zero((gq, gl))
    q_np, l_np = (np.asarray(z) for z in torso_net(p, obs))
    _, rq, rl = np_discrete_ref(q_np, l_np, act, mask, 0.9, 0.4, 1.7)
    ref = np_torso_grads(p, obs, rq, rl)
    got = g_tot(p, 0.4, 1.7)
    for k in p:
        close(got[k] - g_base[k], ref[k])


# ------------------------------------------------------------------------------ DDPG base


@pytest.mark.parametrize("seed", SEEDS)
def test_ddpg_critic_loss_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    n = 8
    q_tm1, r, q_t = rng.normal(size=(3, n))
    term = (rng.uniform(size=n) < 0.5).astype(np.float64)
    term[:2] = [0.0, 1.0]
    gamma = 0.97
    target = r + gamma * (1 - term) * q_t
    f = jax.jit(
        jax.vmap(jax.value_and_grad(L.ddpg_critic_loss, argnums=(0, 1, 2, 3)), (0, 0, 0, 0, None))
    )
    val, (g_q, g_r, g_term, g_qt) = f(q_tm1, r, term, q_t, gamma)
    close(val, [0.5 * (target[i] - q_tm1[i]) ** 2 for i in range(n)])
    close(g_q, -(target - q_tm1))
    exactly_zero(g_r)
    exactly_zero(g_term)
    exactly_zero(g_qt)  # target gradients stopped

    def unstopped(*a):
        return L.ddpg_critic_loss(*a, stop_target_gradients=False)

    fu = jax.jit(jax.vmap(jax.value_and_grad(unstopped, argnums=(0, 3)), (0, 0, 0, 0, None)))
    val_u, (g_q_u, g_qt_u) = fu(q_tm1, r, term, q_t, gamma)
    close(val_u, val)
    close(g_q_u, g_q)
    close(g_qt_u, gamma * (1 - term) * (target - q_tm1))

    # termination cuts the bootstrap; a truncated step (not terminated) still bootstraps
    lf = jax.jit(L.ddpg_critic_loss)
    assert float(lf(0.2, 1.0, 1.0, 5.0, gamma)) == float(lf(0.2, 1.0, 1.0, -7.0, gamma))
    close(lf(0.2, 1.0, 1.0, 5.0, gamma), 0.5 * 0.8**2)
    close(lf(0.2, 1.0, 0.0, 5.0, gamma), 0.5 * (1.0 + gamma * 5.0 - 0.2) ** 2)
    names = L.ddpg_critic_loss.__code__.co_varnames[: L.ddpg_critic_loss.__code__.co_argcount]
    assert not any("trunc" in nm for nm in names)


@pytest.mark.parametrize("seed", SEEDS)
def test_ddpg_actor_loss_is_minus_q_and_gives_dpg(seed):
    cp, ap, obs, _, _, rng = make_ddpg(seed)
    s = obs[:, 0]  # [B, OD]

    def loss(a):
        q_pi = quad_critic(jax.lax.stop_gradient(cp), s, lin_actor(a, s))
        return jnp.mean(jax.vmap(L.ddpg_actor_loss)(q_pi))

    val, g = jax.jit(jax.value_and_grad(loss))(ap)
    pi = s @ ap["W"] + ap["b"]
    q_pi = (
        -0.5 * np.einsum("bi,ij,bj->b", pi, cp["P"], pi)
        + np.einsum("bi,ij,bj->b", pi, cp["C"], s)
        + s @ cp["d"]
        + cp["e"]
    )
    close(val, -q_pi.mean())
    dqda = -pi @ cp["P"] + s @ cp["C"].T
    close(g["W"], -np.einsum("bi,bj->ij", s, dqda) / len(s))
    close(g["b"], -dqda.mean(0))
    x = rng.normal(size=4)
    vals, grads = jax.jit(jax.vmap(jax.value_and_grad(L.ddpg_actor_loss)))(x)
    close(vals, -x)
    close(grads, -np.ones(4))


# ------------------------------------------------------------------------------ ACER


def np_retrace(q_a, v, r, disc, rho):
    """Q^ret_t = r_t + d_t (V_{t+1} + min(1, rho_{t+1}) (Q^ret_{t+1} - Q_{t+1})); V_T at the end."""
    t_len = len(r)
    out = [0.0] * t_len
    for t in reversed(range(t_len)):
        if t == t_len - 1:
            out[t] = r[t] + disc[t] * v[t + 1]
        else:
            c = min(1.0, rho[t + 1])
            out[t] = r[t] + disc[t] * (v[t + 1] + c * (out[t + 1] - q_a[t + 1]))
    return np.array(out)


def make_trajectory(rng, t_len=8):
    q_all = rng.normal(size=(t_len + 1, NA))
    pi = softmax(rng.normal(size=(t_len + 1, NA)))
    mu = softmax(rng.normal(size=(t_len + 1, NA)) * 1.5)
    a = rng.integers(0, NA, size=t_len + 1)
    r = rng.normal(size=t_len)
    disc = np.full(t_len, 0.95)
    disc[rng.integers(0, t_len - 1)] = 0.0  # an episode end inside the window
    idx = np.arange(t_len)
    v = (pi * q_all).sum(-1)
    q_a = q_all[idx, a[:-1]]
    rho = pi[idx, a[:-1]] / mu[idx, a[:-1]]
    return dict(q_all=q_all, pi=pi, mu=mu, a=a, r=r, disc=disc, v=v, q_a=q_a, rho=rho)


@pytest.mark.parametrize("seed", SEEDS)
def test_retrace_targets_match_loop_and_rlax(seed):
    rng = np.random.default_rng(seed)
    trajs = [make_trajectory(rng) for _ in range(3)]
    assert any((tr["rho"] > 1).any() for tr in trajs) and any((tr["rho"] < 1).any() for tr in trajs)
    f = jax.jit(L.retrace_targets)
    fv = jax.jit(jax.vmap(L.retrace_targets))
    stacked = [np.stack([tr[k] for tr in trajs]) for k in ("q_a", "v", "r", "disc", "rho")]
    batched = fv(*stacked)
    for i, tr in enumerate(trajs):
        ref = np_retrace(tr["q_a"], tr["v"], tr["r"], tr["disc"], tr["rho"])
        got = f(tr["q_a"], tr["v"], tr["r"], tr["disc"], tr["rho"])
        close(got, ref)
        close(batched[i], ref)
        # rlax oracle: its q_t / pi_t / mu_t are at times 1..T, it returns target - Q(s_t, a_t)
        idx = np.arange(len(tr["r"]))
        mu_a = tr["mu"][np.arange(len(tr["a"])), tr["a"]]
        q_tm1_a = tr["q_all"][idx, tr["a"][:-1]]
        err = jax.jit(rlax.retrace)(
            tr["q_all"][:-1],
            tr["q_all"][1:],
            tr["a"][:-1],
            tr["a"][1:],
            tr["r"],
            tr["disc"],
            tr["pi"][1:],
            mu_a[1:],
            1.0,
            eps=0.0,
        )
        close(got, np.asarray(err) + q_tm1_a)
        # and rlax's general q-and-v form with c_t = min(1, rho_t) at times 1..T-1
        g = jax.jit(rlax.general_off_policy_returns_from_q_and_v)(
            tr["q_a"][1:], tr["v"][1:], tr["r"], tr["disc"], np.minimum(1.0, tr["rho"][1:])
        )
        close(got, g)


def test_retrace_targets_have_no_gradient():
    tr = make_trajectory(np.random.default_rng(0))
    grads = jax.jit(jax.grad(lambda *a: jnp.sum(L.retrace_targets(*a)), argnums=(0, 1, 2, 3, 4)))(
        tr["q_a"], tr["v"], tr["r"], tr["disc"], tr["rho"]
    )
    exactly_zero(grads)


def np_acer_policy(logits, a, mu, q, q_ret, c):
    """Wang et al.'s truncated IS term with bias correction; per-step loss and d loss/d logits."""
    pi = softmax(logits)
    log_pi = log_softmax(logits)
    t_len, na = logits.shape
    loss, grad = np.zeros(t_len), np.zeros((t_len, na))
    for t in range(t_len):
        v = sum(pi[t, b] * q[t, b] for b in range(na))
        rho = pi[t] / mu[t]
        w_main = min(c, rho[a[t]]) * (q_ret[t] - v)
        loss[t] -= w_main * log_pi[t, a[t]]
        grad[t] -= w_main * (np.eye(na)[a[t]] - pi[t])  # d log pi(a) / d logits = e_a - pi
        for b in range(na):
            w_bias = max(0.0, 1.0 - c / rho[b]) * pi[t, b] * (q[t, b] - v)
            loss[t] -= w_bias * log_pi[t, b]
            grad[t] -= w_bias * (np.eye(na)[b] - pi[t])
    return loss, grad


def make_acer_step(rng, t_len=6):
    logits = rng.normal(size=(t_len, NA))
    mu = softmax(rng.normal(size=(t_len, NA)) * 2.0)
    q = rng.normal(size=(t_len, NA))
    a = rng.integers(0, NA, size=t_len)
    q_ret = rng.normal(size=t_len)
    return logits, a, mu, q, q_ret


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("c", [0.5, 1.0, 10.0])
def test_acer_policy_loss_value_and_grad_match_numpy(seed, c):
    rng = np.random.default_rng(seed)
    items = [make_acer_step(rng) for _ in range(3)]

    def summed(logits, a, mu, q, q_ret, c):
        return jnp.sum(L.acer_policy_loss(logits, a, mu, q, q_ret, c))

    f = jax.jit(jax.vmap(jax.grad(summed, argnums=(0, 3, 4)), (0, 0, 0, 0, 0, None)))
    fl = jax.jit(jax.vmap(L.acer_policy_loss, (0, 0, 0, 0, 0, None)))
    stacked = [np.stack([it[i] for it in items]) for i in range(5)]
    g_logits, g_q, g_qret = f(*stacked, c)
    losses = fl(*stacked, c)
    for i, it in enumerate(items):
        ref_loss, ref_grad = np_acer_policy(*it, c)
        close(losses[i], ref_loss)
        close(g_logits[i], ref_grad)
        close(jax.jit(L.acer_policy_loss)(*it, c), ref_loss)
    exactly_zero(g_q)  # Q, V and the targets are constants
    exactly_zero(g_qret)


def test_acer_policy_loss_on_policy_reduces_to_plain_pg():
    rng = np.random.default_rng(4)
    logits, a, _, q, q_ret = make_acer_step(rng)
    pi = softmax(logits)
    loss = jax.jit(L.acer_policy_loss)(logits, a, pi, q, q_ret, 10.0)
    v = (pi * q).sum(-1)
    close(loss, -log_softmax(logits)[np.arange(len(a)), a] * (q_ret - v))


def test_acer_policy_loss_weights_are_constant_in_mu():
    rng = np.random.default_rng(5)
    logits, a, mu, q, q_ret = make_acer_step(rng)
    g_mu = jax.jit(jax.grad(lambda m: jnp.sum(L.acer_policy_loss(logits, a, m, q, q_ret, 10.0))))(
        mu
    )
    exactly_zero(g_mu)


@pytest.mark.parametrize("seed", SEEDS)
def test_acer_value_loss(seed):
    rng = np.random.default_rng(seed)
    q_a, q_ret = rng.normal(size=(2, 3, 7))
    f = jax.jit(jax.vmap(jax.grad(lambda x, y: jnp.sum(L.acer_value_loss(x, y)), argnums=(0, 1))))
    g_q, g_ret = f(q_a, q_ret)
    close(jax.jit(jax.vmap(L.acer_value_loss))(q_a, q_ret), 0.5 * (q_ret - q_a) ** 2)
    close(g_q, -(q_ret - q_a))
    exactly_zero(g_ret)


@pytest.mark.parametrize("shape", [(4,), (3, 5), (2, 3, 4)])
def test_entropy_and_categorical_kl_match_numpy(shape):
    rng = np.random.default_rng(len(shape))
    x, y = rng.normal(size=(2, *shape)) * 2
    p, lp, lq = softmax(x), log_softmax(x), log_softmax(y)
    ent = -(p * lp).sum(-1)
    kl = (p * (lp - lq)).sum(-1)
    close(jax.jit(L.entropy)(x), ent)
    close(jax.jit(L.categorical_kl)(x, y), kl)
    if len(shape) > 1:
        close(jax.jit(jax.vmap(L.entropy))(x), ent)
        close(jax.jit(jax.vmap(L.categorical_kl))(x, y), kl)
    g_ent = jax.jit(jax.grad(lambda z: jnp.sum(L.entropy(z))))(x)
    close(g_ent, -p * (lp + ent[..., None]))
    g_p, g_q = jax.jit(jax.grad(lambda a, b: jnp.sum(L.categorical_kl(a, b)), argnums=(0, 1)))(x, y)
    close(g_q, softmax(y) - p)
    close(g_p, p * (lp - lq - kl[..., None]))
    close(jax.jit(L.categorical_kl)(x, x), np.zeros(shape[:-1]), atol=1e-14)


# ----------------------------------------------------------------------- trust region


def np_project(g, k, delta):
    kg = float(g @ k)
    if kg <= delta:
        return g.copy()
    return g - (kg - delta) / float(k @ k) * k


@pytest.mark.parametrize("seed", SEEDS)
def test_trust_region_projection(seed):
    rng = np.random.default_rng(seed)
    n, dim = 8, 5
    g, k = rng.normal(size=(2, n, dim))
    kg = (g * k).sum(-1)
    violated = np.arange(n) % 2 == 0
    delta = np.where(violated, np.abs(kg) * 0.3 - 0.1 * (kg < 0), kg + 0.5)
    g = np.where((violated & (kg < 0))[:, None], -g, g)  # make k.g > delta where violated
    assert np.all(((g * k).sum(-1) > delta) == violated)
    z = jax.jit(jax.vmap(L.trust_region_projection))(g, k, delta)
    for i in range(n):
        close(
            jax.jit(L.trust_region_projection)(g[i], k[i], delta[i]),
            np_project(g[i], k[i], delta[i]),
        )
        close(z[i], np_project(g[i], k[i], delta[i]))
        kz = float(z[i] @ k[i])
        assert kz <= delta[i] + 1e-10
        if violated[i]:
            close(kz, delta[i])
            # it is the minimiser: feasible points nearby are no closer to g
            best = np.linalg.norm(g[i] - z[i])
            cand = z[i] + rng.normal(size=(500, dim)) * rng.uniform(1e-3, 1.0, size=(500, 1))
            cand = cand[cand @ k[i] <= delta[i]]
            assert len(cand) > 50
            assert np.all(np.linalg.norm(g[i] - cand, axis=1) >= best - 1e-12)
            # KKT: g - z is a non-negative multiple of k
            lam = float((g[i] - z[i]) @ k[i]) / float(k[i] @ k[i])
            assert lam > 0
            close(g[i] - z[i], lam * k[i])
        else:
            np.testing.assert_array_equal(z[i], g[i])


@jax.jit
def tr_all(w, obs, avg_logits, a, mu, q, q_ret, deltas):
    def loss_fn(lg):
        return L.acer_policy_loss(lg, a, mu, q, q_ret, 1.0) - 0.01 * L.entropy(lg)

    def surrogate(w_, delta):
        out = L.trust_region_surrogate(loss_fn, obs @ w_, avg_logits, delta)
        return out.surrogate, out

    (_, out), g_w = jax.vmap(jax.value_and_grad(surrogate, has_aux=True), (None, 0))(w, deltas)
    g_plain = jax.grad(lambda w_: jnp.mean(loss_fn(obs @ w_)))(w)
    tr = lambda lg, av: L.trust_region_surrogate(loss_fn, lg, av, deltas[1]).surrogate
    g_logits = jax.grad(tr)(obs @ w, avg_logits)
    g_avg = jax.grad(tr, argnums=1)(obs @ w, avg_logits)
    return out, g_w, g_plain, g_logits, g_avg


@pytest.mark.parametrize("seed", SEEDS)
def test_trust_region_surrogate_grad_is_minus_projected_step(seed):
    rng = np.random.default_rng(seed)
    n, obs_dim = 10, 4
    obs = rng.normal(size=(n, obs_dim))
    w = rng.normal(size=(obs_dim, NA))
    avg_logits = obs @ w + 2.0 * rng.normal(size=(n, NA))
    _, a, mu, q, q_ret = make_acer_step(rng, n)
    c = 1.0
    deltas = np.array([1e6, 1e-4])  # slack, violated; vmapped as a traced hyperparameter
    out, g_w, g_plain, g_logits, g_avg = tr_all(w, obs, avg_logits, a, mu, q, q_ret, deltas)
    logits = obs @ w
    ref_loss, ref_dloss = np_acer_policy(logits, a, mu, q, q_ret, c)
    p = softmax(logits)
    ent = -(p * log_softmax(logits)).sum(-1)
    ref_loss = ref_loss - 0.01 * ent
    ref_dloss = ref_dloss - 0.01 * (-p * (log_softmax(logits) + ent[:, None]))
    k = p - softmax(avg_logits)  # d KL(avg || softmax(z)) / dz, by hand
    kl = (softmax(avg_logits) * (log_softmax(avg_logits) - log_softmax(logits))).sum(-1)
    n_violated = 0
    for j, delta in enumerate(deltas):
        z = np.stack([np_project(-ref_dloss[i], k[i], delta) for i in range(n)])
        close(g_w[j], obs.T @ (-z / n))
        close(out.loss[j], ref_loss.mean())
        close(out.kl[j], kl.mean())
        assert np.all((z * k).sum(-1) <= delta + 1e-12)
        n_violated += int(np.sum((-ref_dloss * k).sum(-1) > delta))
    assert n_violated > 0
    # slack: the surrogate's gradient is the plain loss gradient
    close(g_w[0], g_plain)
    # per example in the logits: -z / N
    z = np.stack([np_project(-ref_dloss[i], k[i], deltas[1]) for i in range(n)])
    close(g_logits, -z / n)
    exactly_zero(g_avg)


# --------------------------------------------------------------------------- bad inputs

F = np.zeros
I32 = np.int32


def _bad_cases():
    f3 = F((2, 3, 4))
    ia = np.zeros((2, 3), I32)
    cp = dict(P=np.eye(A), C=F((A, OD)), d=F(OD), e=np.float64(0))
    ap = dict(W=F((OD, A)), b=F(A))

    def ddpg(obs=None, act=None, mask=None):
        obs = F((2, 3, OD)) if obs is None else obs
        act = F((2, 3, A)) if act is None else act
        mask = F((2, 3)) if mask is None else mask
        return L.ddpg_expert_loss(cp, ap, quad_critic, lin_actor, obs, act, mask, 0.9)

    return [
        ("q_t", lambda: L.expert_advantage_sum(F((2, 3)), F((2, 3)), F((2, 3)), 0.9)),
        ("v_t", lambda: L.expert_advantage_sum(F(3), F(4), F(3), 0.9)),
        ("mask_t", lambda: L.expert_advantage_sum(F(3), F(3), np.ones(3, I32), 0.9)),
        ("gamma", lambda: L.expert_advantage_sum(F(3), F(3), F(3), F(2))),
        ("x", lambda: L.expert_critic_hinge(F(()))),
        ("x", lambda: L.expert_policy_term(F((2, 2)))),
        ("action", lambda: L.discrete_expert_loss(f3, f3, F((2, 3)), F((2, 3)), 0.9)),
        ("logits", lambda: L.discrete_expert_loss(f3, F((2, 3, 5)), ia, F((2, 3)), 0.9)),
        ("q_values", lambda: L.discrete_expert_loss(f3.astype(I32), f3, ia, F((2, 3)), 0.9)),
        ("q_values", lambda: L.discrete_expert_loss(F((2, 3)), F((2, 3)), ia, F((2, 3)), 0.9)),
        ("mask", lambda: L.discrete_expert_loss(f3, f3, ia, F((2, 4)), 0.9)),
        ("action", lambda: L.discrete_expert_loss(f3, f3, np.zeros((2, 4), I32), F((2, 3)), 0.9)),
        ("obs", lambda: ddpg(obs=F((2, OD)))),
        ("action", lambda: ddpg(act=F((2, 4, A)))),
        ("action", lambda: ddpg(act=np.zeros((2, 3, A), I32))),
        ("mask", lambda: ddpg(mask=F((3, 2)))),
        ("v_critic", lambda: L.expert_terms(F((2, 3)), F((2, 4)), F((2, 3)), F((2, 3)), 0.9)),
        ("v_policy", lambda: L.expert_terms(F((2, 3)), F((2, 3)), F(6), F((2, 3)), 0.9)),
        ("mask", lambda: L.expert_terms(F((2, 3)), F((2, 3)), F((2, 3)), F(6), 0.9)),
        ("r_t", lambda: L.ddpg_critic_loss(F(()), F(2), F(()), F(()), 0.9)),
        ("terminated_t", lambda: L.ddpg_critic_loss(F(()), F(()), I32(0), F(()), 0.9)),
        ("gamma", lambda: L.ddpg_critic_loss(F(()), F(()), F(()), F(()), F(3))),
        ("q_pi", lambda: L.ddpg_actor_loss(F(3))),
        ("v_t", lambda: L.retrace_targets(F(4), F(4), F(4), F(4), F(4))),
        ("rho_t", lambda: L.retrace_targets(F(4), F(5), F(4), F(4), np.ones(4, I32))),
        ("q_a_t", lambda: L.retrace_targets(F((4, 2)), F(5), F(4), F(4), F(4))),
        ("a_t", lambda: L.acer_policy_loss(F((4, 3)), F(4), F((4, 3)), F((4, 3)), F(4))),
        (
            "mu_t",
            lambda: L.acer_policy_loss(F((4, 3)), np.zeros(4, I32), F((4, 2)), F((4, 3)), F(4)),
        ),
        (
            "c",
            lambda: L.acer_policy_loss(
                F((4, 3)), np.zeros(4, I32), F((4, 3)), F((4, 3)), F(4), F(2)
            ),
        ),
        ("q_ret_t", lambda: L.acer_value_loss(F(4), F(5))),
        ("logits", lambda: L.entropy(F(()))),
        ("logits", lambda: L.entropy(np.zeros(3, I32))),
        ("q_logits", lambda: L.categorical_kl(F((2, 3)), F((2, 4)))),
        ("g", lambda: L.trust_region_projection(F((2, 3)), F((2, 3)), 0.1)),
        ("k", lambda: L.trust_region_projection(F(3), F(4), 0.1)),
        ("delta", lambda: L.trust_region_projection(F(3), F(3), F(2))),
        ("loss_fn(logits)", lambda: L.trust_region_surrogate(jnp.sum, F((2, 3)), F((2, 3)), 0.1)),
        ("avg_logits", lambda: L.trust_region_surrogate(L.entropy, F((2, 3)), F((3, 3)), 0.1)),
        ("logits", lambda: L.trust_region_surrogate(L.entropy, [[0.0, 1.0]], F((1, 2)), 0.1)),
    ]


@pytest.mark.parametrize("name,thunk", _bad_cases(), ids=lambda v: v if isinstance(v, str) else "")
def test_bad_inputs_raise_value_error_naming_the_argument(name, thunk):
    with pytest.raises(ValueError, match="^" + re.escape(name) + " must"):
        thunk()


def test_bad_inputs_raise_under_jit_too():
    with pytest.raises(ValueError, match="^action must be an integer"):
        jax.jit(L.discrete_expert_loss)(F((2, 3, 4)), F((2, 3, 4)), F((2, 3)), F((2, 3)), 0.9)
    with pytest.raises(ValueError, match="^v_t must have shape"):
        jax.vmap(L.retrace_targets)(F((2, 4)), F((2, 4)), F((2, 4)), F((2, 4)), F((2, 4)))


def test_float32_inputs_stay_float32_and_match_reference():
    cp, ap, obs, act, mask, _ = make_ddpg(0, "violated")
    f32 = lambda t: jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), t)
    (_, out), (gc, ga) = ddpg_vg(f32(cp), f32(ap), *f32((obs, act, mask)), 0.95, 1.0, 1.0)
    assert out.loss.dtype == jnp.float32 and gc["P"].dtype == jnp.float32
    ref_vals, (rc, ra) = np_ddpg_ref(cp, ap, obs, act, mask, 0.95, 1.0, 1.0)
    close(out.loss, ref_vals["loss"], rtol=1e-4, atol=1e-5)
    close(gc["P"], rc["P"], rtol=1e-4, atol=1e-4)
    close(ga["W"], ra["W"], rtol=1e-4, atol=1e-4)
