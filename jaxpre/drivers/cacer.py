"""Continuous ACER's host driver: ``train_cacer``, one run through DDPG's driver
(``jaxpre.drivers.ddpg.train_ddpg`` with the CACER agent: the same progress bar, CSVs,
folded and separate evaluations, checkpoints, resume and manifest), and
``save_cacer_policy``, DDPG's policy folder for the Gaussian policy (``load_policy`` and
``jaxpre demos collect --policy`` read it)."""

from __future__ import annotations

from jaxpre.agents.cacer import FINITE_METRICS, make_cacer
from jaxpre.agents.cacer_config import CACERConfig, CACERHyper
from jaxpre.drivers.ddpg import save_ddpg_policy, train_ddpg
from jaxpre.envs.brax import VecEnv

ALGO = "acer-continuous"


def train_cacer(config: CACERConfig, hyper: CACERHyper, *, demos=None, **kwargs):
    """One continuous-ACER run; returns ``(state, rows)``. Keyword arguments as
    ``train_ddpg`` (``seed``, ``run_dir``, ``resume``, ``eval_every``, ``final_eval``,
    ``checkpoint_every``, ``progress``, ``evals``, ``best``, ...)."""
    hyper.validate()
    agent = make_cacer(config, demos)
    return train_ddpg(
        config,
        hyper,
        demos=demos,
        agent=agent,
        algo=ALGO,
        finite_keys=FINITE_METRICS,
        **kwargs,
    )


def save_cacer_policy(path, state, config: CACERConfig, rows, **kwargs):
    """Saves the run's policy (its deterministic action: the mean, clipped to the action
    bounds); keyword arguments as ``save_ddpg_policy`` (``extra``, ``best``, ``evals``)."""
    return save_ddpg_policy(
        path, state, config, rows, algo=ALGO,
        action_bounds=(VecEnv.action_low, VecEnv.action_high), **kwargs,
    )  # fmt: skip
