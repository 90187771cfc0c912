"""Physics settings (``jaxpre.envs.physics``): names and errors, ``brax`` unchanged, ``warp``
refused off a GPU before anything compiles, the MJX pipeline against Brax's env, and the
faithfulness of ``fast`` per task against MuJoCo C and against ``brax``.

The faithfulness measurements (one compile per task and setting, shared through
``functools.cache``): the shipped expert's 10 deterministic episodes under ``brax``,
``fast`` and MuJoCo C (closed loop); the actions it took under ``brax``
and uniform random actions replayed open loop under each. The criteria are
``jaxpre.envs.reference.faithfulness`` (``experiments/faithfulness.py`` reports the same
numbers for candidate settings); ``test_checks_catch_broken_solver`` makes sure they fail
for a broken solver.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from jaxpre.envs import brax as brax_mod
from jaxpre.envs import physics
from jaxpre.envs import reference as ref
from jaxpre.envs.brax import ENVS, make_env
from jaxpre.envs.mjx_pipeline import MjxVecEnv, TaskState, make_mjx_env, task_spec
from jaxpre.envs.physics import FAST_OPTIONS, SolverOptions
from jaxpre.policies import load_policy

ROOT = Path(__file__).resolve().parent.parent

# The expert's 10 deterministic episodes, cut at 300 steps in the suite (hopper's and most
# of walker2d's end before that); JAXPRE_PHYSICS_FULL=1 runs them to 1000 steps, as
# results/physics/faithfulness-cpu.json (experiments/faithfulness.py) does.
EPISODES = 10
STEPS = 1000 if os.environ.get("JAXPRE_PHYSICS_FULL") else 300


# --------------------------------------------------------------------------- settings


def test_unknown_and_incompatible_settings():
    with pytest.raises(ValueError, match="unknown physics 'turbo'"):
        make_env("hopper", physics="turbo")
    with pytest.raises(ValueError, match="needs backend='mjx'"):
        make_env("hopper", backend="generalized", physics="fast")
    with pytest.raises(ValueError, match="ls_iterations must be >= 1"):
        SolverOptions(ls_iterations=0)
    with pytest.raises(ValueError, match="solver must be 'newton' or 'cg'"):
        SolverOptions(solver="pgs")
    assert set(FAST_OPTIONS) == set(ENVS)


def test_default_setting_is_one_constant():
    from jaxpre.agents.ddpg_config import DDPGConfig
    from jaxpre.cli.sweep import SweepDDPG
    from jaxpre.cli.train import TrainDDPG

    assert physics.DEFAULT_PHYSICS in physics.PHYSICS
    # a default runs everywhere: not 'warp' (a CUDA GPU only), and the toy env takes it
    assert physics.DEFAULT_PHYSICS != "warp"
    assert make_env("toy").physics == physics.DEFAULT_PHYSICS
    assert DDPGConfig().physics == physics.DEFAULT_PHYSICS
    assert TrainDDPG().physics == physics.DEFAULT_PHYSICS
    assert SweepDDPG().physics == physics.DEFAULT_PHYSICS
    assert make_env("hopper").physics == physics.DEFAULT_PHYSICS
    import inspect

    assert inspect.signature(make_env).parameters["physics"].default == physics.DEFAULT_PHYSICS


def test_every_command_takes_physics():
    import tyro

    from jaxpre.cli.demos import DemosCollect, DemosExpert
    from jaxpre.cli.sweep import SweepDDPG
    from jaxpre.cli.train import TrainDDPG

    for cls in (TrainDDPG, DemosExpert, DemosCollect, SweepDDPG):
        default = None if cls is DemosCollect else physics.DEFAULT_PHYSICS  # the policy's own
        assert cls.__dataclass_fields__["physics"].default == default
        assert tyro.cli(cls, args=["--physics", "fast"]).physics == "fast"
        with pytest.raises(SystemExit):
            tyro.cli(cls, args=["--physics", "turbo"])


def test_demos_collect_rolls_out_in_the_policys_physics(tmp_path, monkeypatch):
    """`demos collect` records in the physics the expert was trained in unless told
    otherwise; a policy saved before the setting was recorded was trained in 'brax'."""
    import json

    from jaxpre.cli import demos as cli_demos

    seen = []

    def fake_make_env(name, **kw):
        seen.append(kw["physics"])
        raise RuntimeError("stop here")

    monkeypatch.setattr(cli_demos, "make_env", fake_make_env)
    monkeypatch.setattr(
        cli_demos, "load_policy", lambda p: (None, None, json.loads(open(p).read()))
    )
    for extra, argv, want in [
        ({"physics": "fast"}, [], "fast"),
        ({}, [], "brax"),
        ({"physics": "fast"}, ["--physics", "brax"], "brax"),
    ]:
        p = tmp_path / "meta.json"
        p.write_text(json.dumps({"env": "hopper", "backend": "mjx", "extra": extra}))
        with pytest.raises(RuntimeError, match="stop here"):
            cli_demos.demos_collect_main(["--policy", str(p), *argv])
        assert seen.pop() == want


def test_warp_fails_at_once_without_cuda(monkeypatch):
    built = []
    monkeypatch.setattr(
        brax_mod.brax_envs, "get_environment", lambda *a, **k: built.append(a) or 1 / 0
    )
    t = time.perf_counter()
    with pytest.raises(ValueError, match="physics='warp'.*CUDA GPU"):
        make_env("hopper", num_envs=4, physics="warp")
    assert time.perf_counter() - t < 2.0 and not built  # no model built, nothing compiled

    from jaxpre.agents.ddpg import make_ddpg
    from jaxpre.agents.ddpg_config import DDPGConfig

    with pytest.raises(ValueError, match="physics='warp'"):
        make_ddpg(DDPGConfig(env="hopper", physics="warp"))
    assert not built


def test_settings_reach_the_model_and_the_manifest():
    base = make_env("walker2d", physics="brax").env
    # 'brax' leaves Brax's model alone: the XML's options, Brax's own System object type
    assert (base.sys.opt.iterations, base.sys.opt.ls_iterations) == (4, 50)
    assert physics.model_options(base.sys.mj_model)["eulerdamp"]
    fast = make_env("walker2d", physics="fast")
    assert fast.physics == "fast"
    want = dataclasses.replace(FAST_OPTIONS["walker2d"])
    for m in (fast.env.sys.opt, fast.env.sys.mj_model.opt):
        if want.iterations is not None:
            assert m.iterations == want.iterations
        if want.ls_iterations is not None:
            assert m.ls_iterations == want.ls_iterations
    # the options change a copy: a later 'brax' env is untouched
    assert make_env("walker2d", physics="brax").env.sys.opt.ls_iterations == 50
    # every other field of the MJX model is Brax's
    la = jax.tree.leaves(fast.env.sys.replace(opt=base.sys.opt))
    lb = jax.tree.leaves(base.sys)
    assert len(la) == len(lb) and all(np.array_equal(a, b) for a, b in zip(la, lb, strict=True))
    # flags: eulerdamp off sets MuJoCo's disable bit, on clears it
    off = SolverOptions(eulerdamp=False).apply(base.sys.mj_model)
    assert not physics.model_options(off)["eulerdamp"]
    assert physics.model_options(SolverOptions(eulerdamp=True).apply(off))["eulerdamp"]

    from jaxpre.agents.ddpg_config import DDPGConfig
    from jaxpre.cli.train import TrainDDPG, ddpg_from_args
    from jaxpre.train import make_manifest

    config, _ = ddpg_from_args(TrainDDPG(env="walker2d", physics="fast"))
    assert config.physics == "fast"
    assert make_manifest(config=config)["config"]["physics"] == "fast"
    assert DDPGConfig(physics="fast") != DDPGConfig(physics="brax")  # a resume would refuse


# ------------------------------------------------------- the MJX pipeline (warp's code)


@struct.dataclass
class _FakeData:
    """Stands in for ``mjx.Data``: a position that a step moves by the action."""

    x: jax.Array

    def where(self, done, other):
        return _FakeData(jnp.where(done, other.x, self.x))


class _FakeTask:
    """A one-dimensional task: x += action, terminated once x > 2.5, obs = [x]."""

    action_size = 1
    mj_model = types.SimpleNamespace(nq=2, nv=0)

    def reset(self, rng):
        x = jax.random.uniform(rng, (), maxval=0.1)
        return TaskState(data=_FakeData(x), obs=x[None], reward=x * 0, done=x * 0)

    def step(self, s, a):
        x = s.data.x + a[0]
        return TaskState(data=_FakeData(x), obs=x[None], reward=a[0], done=(x > 2.5) * 1.0)


def test_mjx_vec_env_auto_reset_on_termination_and_truncation():
    """MjxVecEnv's reset rule, exactly: next_obs is the state reached, a terminated or
    truncated env restarts from its first state, the step count restarts with it."""
    n, limit = 3, 4
    env = MjxVecEnv("fake", "mjx", n, limit, _FakeTask(), "warp")
    assert env.observation_size == 1 and env.action_size == 1
    s = env.reset(jax.random.PRNGKey(0))
    x0 = np.asarray(s.first_obs[:, 0])
    speed = np.array([1.0, 0.5, 0.0], np.float32)  # terminates at step 3, truncated, truncated
    x = x0.copy()
    steps = np.zeros(n, int)
    step = jax.jit(env.step)
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(s, jnp.zeros((n, 2)))
    for _ in range(9):
        s, out = step(s, jnp.asarray(speed[:, None]))
        x, steps = x + speed, steps + 1
        term = (x > 2.5).astype(np.float32)
        trunc = np.where(steps >= limit, 1.0 - term, 0.0)
        np.testing.assert_allclose(out.next_obs[:, 0], x, rtol=1e-6)
        np.testing.assert_array_equal(out.terminated, term)
        np.testing.assert_array_equal(out.truncated, trunc)
        np.testing.assert_allclose(out.reward, speed)
        done = np.maximum(term, trunc) > 0
        x, steps = np.where(done, x0, x), np.where(done, 0, steps)
        np.testing.assert_allclose(s.obs[:, 0], x, rtol=1e-6)
        np.testing.assert_allclose(s.brax.data.x, x, rtol=1e-6)
        np.testing.assert_array_equal(s.steps, steps)
    # the masked reset of the folded evaluation: only the masked envs restart
    s, _ = step(s, jnp.asarray(speed[:, None]))
    moved = np.asarray(s.obs[:, 0])
    mask = np.array([False, True, False])
    r = jax.jit(env.reset_where)(s, jnp.asarray(mask))
    np.testing.assert_allclose(r.obs[:, 0], np.where(mask, x0, moved), rtol=1e-6)
    np.testing.assert_allclose(r.brax.data.x, np.where(mask, x0, moved), rtol=1e-6)
    np.testing.assert_array_equal(r.steps, np.where(mask, 0, np.asarray(s.steps)))


def test_mjx_pipeline_reproduces_brax_env():
    """The pipeline that steps Warp, here on MJX's JAX implementation, against brax's
    VecEnv on the same model: 1000 steps of random actions on hopper (terminations every
    few dozen steps, each followed by an auto-reset) give the same observations, rewards
    and terminations (the brax run is the faithfulness tests' own, compiled once)."""
    b = _rollouts("hopper", "brax")["random"]
    brax_env = make_env("hopper", physics="brax").env
    pipe = make_mjx_env(
        "hopper",
        brax_env,
        brax_env.sys.mj_model,
        impl="jax",
        num_envs=EPISODES,
        episode_length=STEPS,
        physics="brax",
    )
    assert pipe.observation_size == 11 and pipe.action_size == 3
    actor, params = _expert("hopper")
    p = ref.mjx_rollout_fn(pipe, actor)(jax.random.PRNGKey(0), _random_actions("hopper"), params)
    np.testing.assert_array_equal(p["qpos0"], b["qpos0"])
    np.testing.assert_array_equal(p["qvel0"], b["qvel0"])
    assert b["done"].sum() >= 3 * EPISODES  # several auto-resets per env
    for k in ("obs", "reward", "done"):
        np.testing.assert_allclose(p[k], b[k], rtol=1e-5, atol=1e-5, err_msg=k)


@pytest.mark.parametrize("task", ENVS)
def test_mjx_pipeline_initial_states_are_brax(task):
    brax_env = make_env(task, physics="brax").env
    pipe = make_mjx_env(
        task,
        brax_env,
        brax_env.sys.mj_model,
        impl="jax",
        num_envs=1,
        episode_length=1,
        physics="brax",
    )
    keys = jax.random.split(jax.random.PRNGKey(0), EPISODES)  # as VecEnv.reset splits
    q, qd = jax.jit(jax.vmap(pipe.env.initial_state))(keys)
    b = _rollouts(task, "brax")["closed"]
    np.testing.assert_array_equal(np.asarray(q, np.float64), b["qpos0"])
    np.testing.assert_array_equal(np.asarray(qd, np.float64), b["qvel0"])


# ------------------------------------------------------------------- faithfulness


@functools.cache
def _expert(task):
    """The CPU-trained experts the criteria were calibrated with (small (64, 64) networks,
    kept in tests/data so that the suite does not move when data/experts is retrained).
    The shipped GPU experts fall later and harder: with them, 300-step closed-loop returns
    under brax and MuJoCo C differ by 5-9% on hopper and walker2d (chaos, float32 against
    float64), while fast stays within 1% of brax (results/README.md)."""
    actor, params, _ = load_policy(ROOT / "tests" / "data" / "experts-cpu" / task)
    return actor, params


@functools.cache
def _random_actions(task):
    n = make_env(task, physics="brax").action_size
    return np.random.default_rng(0).uniform(-1, 1, (STEPS, EPISODES, n)).astype(np.float32)


@functools.cache
def _rollouts(task, setting):
    """``ref.mjx_rollouts`` of ``setting`` ('brax', 'fast' or ``SolverOptions``), one
    compile each, from the same initial states (key 0)."""
    actor, params = _expert(task)
    env = ref.setting_env(task, setting, EPISODES, STEPS)
    brax_actions = None if setting == "brax" else _rollouts(task, "brax")["closed"]["actions"]
    key = jax.random.PRNGKey(0)
    return ref.mjx_rollouts(env, actor, params, key, _random_actions(task), brax_actions)


@functools.cache
def _c_reference(task):
    brax_env = make_env(task, physics="brax").env
    actor, params = _expert(task)
    return ref.c_references(
        task_spec(task, brax_env),
        brax_env.sys.mj_model,
        _rollouts(task, "brax"),
        _random_actions(task),
        jax.jit(lambda o: actor(params, o)),
        STEPS,
    )


def check_faithful(task, setting) -> list[str]:
    """What fails of ``ref.faithfulness`` for ``setting`` on ``task`` (empty: faithful)."""
    return ref.faithfulness(_rollouts(task, setting), _rollouts(task, "brax"), _c_reference(task))[
        0
    ]


@pytest.mark.parametrize("task", ENVS)
def test_brax_matches_mujoco_c(task):
    """The reference itself: brax's MJX against MuJoCo C (float32 against float64, the
    noise floor the criteria scale) agrees over the first steps of both action sequences,
    terminates at the same steps, and the expert's returns agree."""
    c, b = _c_reference(task), _rollouts(task, "brax")
    for kind in ("open", "random"):
        until = ref.first_done(c[kind]["done"])
        e = ref.error_curve(b[kind], c[kind], until, ref.CURVE)
        assert e[ref.CURVE.index(5)] < 1e-3, (kind, e)
        t_b, t_c = ref.first_done(b[kind]["done"]), ref.first_done(c[kind]["done"])
        assert np.mean(np.abs(t_b - t_c)) <= 1.0, (kind, t_b, t_c)
    r_b = ref.episode_returns(b["closed"]["reward"], b["closed"]["done"]).mean()
    r_c = c["closed"]["returns"].mean()
    assert abs(r_b - r_c) <= ref.RETURN_RTOL * abs(r_c), (r_b, r_c)


@pytest.mark.parametrize("task", ENVS)
def test_fast_is_faithful(task):
    fails = check_faithful(task, "fast")
    assert not fails, "\n".join(fails)

    # and it is another program: were the options lost before the step was traced, this
    # would compare brax with itself. (The rollouts cannot tell: on halfcheetah fast's equal
    # brax's bit for bit, so there fast changes only the time.)
    def traced(setting):
        env = make_env(task, physics=setting)
        a = jnp.zeros((env.num_envs, env.action_size))
        return str(jax.make_jaxpr(lambda k: env.step(env.reset(k), a))(jax.random.PRNGKey(0)))

    assert traced("fast") != traced("brax")


def _perturbed(runs, kind, **change):
    r = dict(runs[kind], **change)
    return dict(runs, **{kind: r})


def test_criteria_catch_perturbed_rollouts():
    """Each criterion fails when fast's own rollouts are changed by a little more than it
    allows: an offset on one observation from the first step, a reward offset, a
    termination three steps early, returns 6% lower."""
    task = "hopper"
    s, b, c = _rollouts(task, "fast"), _rollouts(task, "brax"), _c_reference(task)
    assert not ref.faithfulness(s, b, c)[0]
    obs = s["random"]["obs"].copy()
    obs[:, :, 3] += 1e-3
    fails = ref.faithfulness(_perturbed(s, "random", obs=obs), b, c)[0]
    assert any("random actions: observations over the first 1 steps" in f for f in fails)
    rew = s["open"]["reward"] + 1e-3
    fails = ref.faithfulness(_perturbed(s, "open", reward=rew), b, c)[0]
    assert fails == [f for f in fails if "per-step rewards" in f] and fails
    done = s["open"]["done"].copy()
    t = ref.first_done(done)
    done[np.arange(EPISODES), np.maximum(t - 3, 0)] = 1.0
    fails = ref.faithfulness(_perturbed(s, "open", done=done), b, c)[0]
    assert any("terminations" in f for f in fails), fails
    rew = s["closed"]["reward"] * 0.94
    fails = ref.faithfulness(_perturbed(s, "closed", reward=rew), b, c)[0]
    assert any("expert return" in f for f in fails), fails


@pytest.mark.skipif(not os.environ.get("JAXPRE_PHYSICS_FULL"), reason="JAXPRE_PHYSICS_FULL=1")
def test_checks_catch_broken_solver():
    """The criteria fail for one solver iteration of one line-search step (one more
    compile per task: outside the default suite; results/physics/faithfulness-cpu.json
    records the same verdicts)."""
    for task in ENVS:
        fails = check_faithful(task, SolverOptions(iterations=1, ls_iterations=1))
        assert any("observations over the first" in f for f in fails), (task, fails)


def test_configs_refuse_an_unknown_physics_before_building_anything():
    from jaxpre.agents.cacer_config import CACERConfig
    from jaxpre.agents.ddpg_config import DDPGConfig

    for cls in (DDPGConfig, CACERConfig):
        with pytest.raises(
            ValueError, match=r"physics must be one of brax, fast, warp, got 'turbo'"
        ):
            cls(physics="turbo")
        assert cls(physics="fast").physics == "fast"


def test_a_policy_of_another_backend_saves_under_its_own_physics(tmp_path):
    """Saving reads the env's sizes with the run's physics: a non-MJX run ('brax' only)
    saves its policy (it raised after training once 'fast' became the default)."""
    import json
    import types

    from jaxpre.agents.ddpg_config import DDPGConfig
    from jaxpre.drivers.ddpg import save_ddpg_policy

    cfg = DDPGConfig(env="hopper", backend="generalized", physics="brax", hidden=(4, 4))
    state = types.SimpleNamespace(actor={"w": np.zeros((2, 2), np.float32)})
    save_ddpg_policy(tmp_path / "p", state, cfg, [{"sim_steps": 0}])
    meta = json.loads((tmp_path / "p" / "policy.json").read_text())
    assert meta["backend"] == "generalized" and meta["extra"]["physics"] == "brax"
