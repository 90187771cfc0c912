"""Range checks of configs and hyperparameters: every bad value named, arrays checked element
by element, tracers let through (nothing breaks inside jit or vmap); a diverged ACER run
stops like a DDPG one."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpre import sweep
from jaxpre.agents import acer, ddpg_config
from jaxpre.drivers import acer as acer_driver
from jaxpre.errors import (
    COUNT,
    DISCOUNT,
    POSITIVE,
    ConfigError,
    NonFiniteError,
    Range,
    check_ranges,
)

from tiny import TINY_ACER

DDPG_BAD = [
    ("actor_lr", 0.0, "> 0"),
    ("actor_lr", -1.0, "> 0"),
    ("critic_lr", math.inf, "> 0"),
    ("tau", 0.0, "in (0, 1]"),
    ("tau", 1.5, "in (0, 1]"),
    ("gamma", 0.0, "in (0, 1]"),
    ("gamma", 1.01, "in (0, 1]"),
    ("critic_weight_decay", -0.1, ">= 0"),
    ("noise_sigma", -0.2, ">= 0"),
    ("ou_theta", 1.5, "in [0, 1]"),
    ("lambda_q", -1.0, ">= 0"),
    ("lambda_pi", math.nan, ">= 0"),
    ("pretrain_updates", -1.0, ">= 0"),
    ("pretrain_clip_norm", 0.0, "> 0"),
]

ACER_BAD = [
    ("lr", 0.0, "> 0"),
    ("gamma", 1.5, "in (0, 1]"),
    ("entropy_cost", -0.001, ">= 0"),
    ("c", 0.0, "> 0"),
    ("delta", -1.0, "> 0"),
    ("avg_decay", 1.01, "in [0, 1]"),
    ("value_coef", -0.5, ">= 0"),
    ("max_grad_norm", 0.0, "> 0"),
    ("lambda_q", -1.0, ">= 0"),
    ("lambda_pi", -1.0, ">= 0"),
    ("pretrain_updates", -1, "an integer >= 0"),
    ("pretrain_updates", 2.5, "an integer >= 0"),
]


@pytest.mark.parametrize("field, value, rule", DDPG_BAD)
def test_each_bad_ddpg_hyperparameter_is_named(field, value, rule):
    h = ddpg_config.DDPGHyper().replace(**{field: value})
    with pytest.raises(ConfigError, match=rf"^DDPGHyper\.{field} must be {_re(rule)}, got"):
        h.validate()


@pytest.mark.parametrize("field, value, rule", ACER_BAD)
def test_each_bad_acer_hyperparameter_is_named(field, value, rule):
    h = acer.ACERHyper().replace(**{field: value})
    with pytest.raises(ConfigError, match=rf"^ACERHyper\.{field} must be {_re(rule)}, got"):
        h.validate()


def _re(s):
    import re

    return re.escape(s)


def test_presets_and_edges_are_valid():
    for h in ddpg_config.PRESETS.values():
        assert h.validate() is h
    for _, h in acer.PRESETS.values():
        h.validate()
    ddpg_config.DDPGHyper(tau=1.0, gamma=1.0, noise_sigma=0.0, lambda_q=0.0, pretrain_updates=0.0)
    ddpg_config.DDPGHyper(pretrain_updates=math.inf).validate()  # the expert loss throughout
    acer.ACERHyper(avg_decay=0.0, entropy_cost=0.0, pretrain_updates=0).validate()


def test_configs_are_checked_when_built():
    with pytest.raises(ConfigError, match=r"^DDPGConfig\.learning_starts must be an integer >= 0"):
        dataclasses.replace(ddpg_config.DDPGConfig(), learning_starts=-1)
    with pytest.raises(ConfigError, match=r"DDPGConfig\.hidden must be an integer >= 1, got 0 at"):
        ddpg_config.DDPGConfig(hidden=(64, 0))
    with pytest.raises(ConfigError, match=r"^ACERConfig\.replay_ratio must be >= 0"):
        acer.ACERConfig(replay_ratio=-1.0)
    with pytest.raises(ConfigError, match=r"^ACERConfig\.rms_decay must be in \[0, 1\)"):
        acer.ACERConfig(rms_decay=1.0)


def test_array_leaves_are_checked_element_by_element():
    """A sweep's hyperparameters are arrays [B]: each element is checked, and the message
    says which."""
    h = ddpg_config.DDPGHyper().as_arrays().replace(actor_lr=jnp.asarray([1e-3, 1e-4, -1e-4, 1e-3]))
    with pytest.raises(
        ConfigError, match=r"actor_lr must be > 0, got -0\.0001 at index 2 of \[4\]"
    ):
        h.validate()
    with pytest.raises(
        ConfigError, match=r"^grid axis gamma must be in \(0, 1\], got 2 at index 1"
    ):
        sweep.check_grid({"gamma": [0.9, 2.0]})
    with pytest.raises(ConfigError, match="DDPGHyper.tau must be in"):
        sweep.batch_hyper(ddpg_config.DDPGHyper(tau=0.0), [{"gamma": 0.9}, {"gamma": 0.99}])


def test_validation_lets_tracers_through_under_jit_and_vmap():
    """validate() inside jit/vmap sees tracers and checks nothing: it never breaks a trace
    (values are checked on the host, where they are built)."""
    h = ddpg_config.DDPGHyper().as_arrays()

    @jax.jit
    def f(hyper):
        return hyper.validate().actor_lr * 2

    assert float(f(h)) == pytest.approx(2e-3)
    # even a bad value passes under jit: a tracer is not checked (the host checks first)
    assert float(f(h.replace(actor_lr=jnp.float32(-1.0)))) == -2.0
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), h)
    out = jax.vmap(lambda hh: hh.validate().tau)(batch)
    assert out.shape == (2,)
    # eval_shape placeholders are not numbers: skipped as well
    shapes = jax.tree.map(lambda x: jax.ShapeDtypeStruct((3,), jnp.float32), h)
    shapes.validate()


def test_range_descriptions_and_rules():
    assert POSITIVE.describe() == "> 0" and DISCOUNT.describe() == "in (0, 1]"
    assert COUNT.describe() == "an integer >= 0"
    assert Range(hi=5.0, hi_open=True).describe() == "< 5"
    np.testing.assert_array_equal(
        DISCOUNT.ok(np.array([0.0, 0.5, 1.0, 1.5, np.nan, np.inf])),
        [False, True, True, False, False, False],
    )
    np.testing.assert_array_equal(COUNT.ok(np.array([0, 3, -1, 2.5])), [True, True, False, False])
    check_ranges("x.", {"a": "text", "b": None}, {"a": POSITIVE, "b": POSITIVE})  # skipped
    with pytest.raises(ConfigError, match=r"^x\.c must be finite"):
        check_ranges("x.", {"c": np.nan}, {})


# ---------------------------------------------------------------- ACER stops on NaN

# tests/test_acer.py's resume test uses the same config (TINY with ALE's .xla() acting): one
# compile
ACER_TINY = acer.ACERConfig(game="breakout", **{**TINY_ACER, "fused_env": True})


def test_a_diverged_acer_run_stops_naming_the_first_bad_metric(tmp_path):
    hyper = acer.ACERHyper(lr=1e30, max_grad_norm=1e30)
    with pytest.raises(NonFiniteError, match=r"^chunk \d: loss is nan") as e:
        acer_driver.train_acer(
            ACER_TINY, hyper, seed=0, run_dir=tmp_path, num_iterations=6,
            iterations_per_chunk=1, checkpoint_every=1, progress=False,
        )  # fmt: skip
    c = e.value.row["chunk"]
    assert e.value.exit_code == 3 and "params_finite" in e.value.row
    rows = (tmp_path / "log.csv").read_text().splitlines()
    assert len(rows) == c + 2  # header, the good chunks and the bad one
    if c > 0:  # the checkpoint holds the last good chunk, not the bad state
        with np.load(tmp_path / "checkpoint.npz") as z:
            import json

            assert json.loads(bytes(z["meta_json"]).decode())["chunks_done"] == c
