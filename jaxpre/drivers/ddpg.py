"""DDPG's host driver: ``train_ddpg`` (one run through ``jaxpre.train.run_training``:
progress bar, CSV, evaluations, checkpoints, resume, manifest) and the saved policy of a
run (``save_ddpg_policy``)."""

from __future__ import annotations

import sys

import jax
import numpy as np

from jaxpre.agents.ddpg import DDPG, FINITE_METRICS, demo_arrays, make_ddpg
from jaxpre.agents.ddpg_config import DDPGConfig, DDPGHyper
from jaxpre.agents.ddpg_methods import check_method_needs
from jaxpre.agents.eval_slots import folded_rows
from jaxpre.envs.brax import make_env
from jaxpre.policies import save_policy
from jaxpre.train import git_revision, make_manifest, run_training


def train_ddpg(
    config: DDPGConfig,
    hyper: DDPGHyper,
    *,
    seed: int = 0,
    demos=None,
    run_dir=None,
    resume: bool = True,
    eval_every: int = 0,
    final_eval: bool = False,
    checkpoint_every: int = 1,
    progress: bool = True,
    progress_fn=None,
    best: dict | None = None,
    evals: list | None = None,
    agent=None,
    algo: str = "ddpg",
    finite_keys=FINITE_METRICS,
):
    """One DDPG run from the command line's point of view; returns ``(state, rows)``.

    ``rows`` has one dict per chunk: the chunk's mean losses, Q-value and gradient norms
    (before clipping), ``params_finite`` (1 while every network parameter is finite),
    ``sim_steps``, ``train_steps``, the training episodes' mean return,
    ``evals_completed``, and ``eval_return`` where a separate evaluation ran. A chunk where
    one of :data:`FINITE_METRICS` is NaN or inf ends the run with
    ``jaxpre.errors.NonFiniteError`` (its row logged, the checkpoint left at the last good
    chunk).

    Evaluations (``evals``, a list to fill, and ``RUN_DIR/evals.csv``; one row each, with
    ``sim_steps`` and ``train_steps`` of the evaluated actor, ``eval_return`` and ``kind``):

    * ``folded`` (``config.eval_every_steps`` > 0, the default): one snapshot of the actor
      every ``eval_every_steps``, evaluated in the training's own physics calls; the
      evaluations still running after the last chunk, and the snapshot due at the final
      step, are completed by ``DDPG.drain`` (at most ``episode_length`` eval-only steps);
    * ``separate``: every ``eval_every`` chunks (0: never) and at the end, ``evaluate``
      (``eval_envs`` sequential episodes) from start states keyed by the chunk;
    * ``final`` (``final_eval``): ``evaluate`` of the final actor once, from the folded
      evaluation's start states.

    ``best``: a dict to fill with the actor of the best evaluation (``actor``,
    ``eval_return``, ``sim_steps``, ``kind``; host copies), e.g. to keep an expert from
    before a late collapse. The best folded snapshot is kept on the device in the state
    (checkpointed with it); separate evaluations of an earlier, resumed part of the run are
    not seen.

    ``agent``: another agent with DDPG's protocol (``init``, ``chunk``, ``drain``,
    ``evaluate``, ``eval_start_key``, an ``actor`` field in its state), e.g.
    ``jaxpre.agents.cacer.make_cacer(config, demos)``; ``algo`` names it in the manifest and
    ``finite_keys`` are its metrics that must stay finite.
    """
    hyper.validate()
    if agent is None:  # DDPG (another agent, e.g. continuous ACER, checks its own settings)
        point = {f: float(getattr(hyper, f)) for f in ("demo_ratio", "lambda_bc", "lambda_qfilter")}
        point["qfilter_whole_run"] = float(hyper.qfilter_whole_run)
        check_method_needs(config, [point], demos)
        agent = make_ddpg(config, demos)
    h = hyper.as_arrays()
    arrays = demo_arrays(demos, config) if demos is not None else None
    k_init, k_eval = jax.random.split(jax.random.PRNGKey(seed))
    state = jax.jit(agent.init)(k_init, h)
    if isinstance(agent, DDPG):  # its chunk skips pretraining's work once the run is past it
        chunk = jax.jit(lambda s, h, d: agent.chunk(s, h, d, agent.pretraining(s, h)))
    else:
        chunk = jax.jit(agent.chunk)
    evaluate = jax.jit(agent.evaluate)
    manifest = make_manifest(
        algo=algo,
        seed=seed,
        config=config,
        hyper=hyper,
        demos=None if demos is None else demos.metadata,
    )
    host_best: dict = {}

    def keep(s, ret, kind):
        if best is not None and ret > host_best.get("eval_return", -float("inf")):
            actor = jax.device_get(s.actor)
            host_best.update(actor=actor, eval_return=ret, sim_steps=int(s.sim_steps), kind=kind)

    def chunk_fn(s):
        s, m = chunk(s, h, arrays)
        m = jax.device_get(m)
        folded = {k: m.pop(k) for k in list(m) if k.startswith("folded_")}
        return s, {**m, "evals": folded_rows(folded) if folded else []}

    def separate(s, key, kind):
        ret = float(evaluate(s.actor, key))
        keep(s, ret, kind)
        row = {"sim_steps": int(s.sim_steps), "train_steps": int(s.train_steps)}
        return ret, {**row, "eval_return": ret, "kind": kind}

    def eval_fn(s, c):
        ret, row = separate(s, jax.random.fold_in(k_eval, c), "separate")
        return {"eval_return": ret, "evals": [row]}

    def finish_fn(s):
        rows = []
        if config.eval_slots:
            s, rec = jax.jit(agent.drain)(s)
            rows += folded_rows(jax.device_get(rec))
        if final_eval:
            rows.append(separate(s, agent.eval_start_key(k_init), "final")[1])
        return s, {"evals": rows}

    ev_rows = [] if evals is None else evals
    state, rows = run_training(
        state=state,
        chunk_fn=chunk_fn,
        eval_fn=eval_fn,
        eval_every=eval_every,
        num_chunks=config.num_chunks,
        run_dir=run_dir,
        manifest=manifest,
        resume=resume,
        checkpoint_every=checkpoint_every,
        progress=progress,
        desc=f"{algo} {config.env}" + (" +demos" if demos is not None else ""),
        progress_fn=progress_fn,
        finite_keys=finite_keys,
        finish_fn=finish_fn,
        evals=ev_rows,
    )
    if best is not None:
        best.clear()
        if state.evals is not None and np.isfinite(float(state.evals.best_return)):
            best.update(
                actor=jax.device_get(state.evals.best_actor),
                eval_return=float(state.evals.best_return),
                sim_steps=int(state.evals.best_sim_steps),
                kind="folded",
            )
        if host_best and host_best["eval_return"] > best.get("eval_return", -float("inf")):
            best.update(host_best)
    return state, rows


def last_eval_return(rows, evals=None) -> float | None:
    """The return of the latest evaluated actor: the evaluation row (``train_ddpg(evals=...)``)
    with the most simulation steps (a final one before a folded one of the same step), else
    the last ``eval_return`` of the chunk rows; None without any."""
    if evals:
        order = {"final": 2, "separate": 1}
        r = max(evals, key=lambda r: (r["sim_steps"], order.get(r.get("kind"), 0)))
        return float(r["eval_return"])
    return next((r["eval_return"] for r in reversed(rows) if "eval_return" in r), None)


def save_ddpg_policy(
    path, state, config, rows, extra=None, best=None, evals=None, algo="ddpg", action_bounds=None
):
    """Saves the run's actor; with ``best`` (filled by ``train_ddpg(best=...)``) the actor of
    its best evaluation instead, recording which one was kept in the metadata. ``evals``
    (filled by ``train_ddpg(evals=...)``) gives the final evaluation return. ``algo`` and
    ``action_bounds``: as ``save_policy`` (continuous ACER's runs go through this driver too,
    ``jaxpre.drivers.cacer.save_cacer_policy``)."""
    env = make_env(config.env, backend=config.backend, physics=config.physics)  # sizes only
    last = last_eval_return(rows, evals)
    actor, kept = state.actor, {"kept": "last"}
    if best and "actor" in best:
        actor = best["actor"]
        kept = {
            "kept": "best",
            "best_eval_return": best["eval_return"],
            "best_sim_steps": best["sim_steps"],
            "best_kind": best["kind"],
        }
    return save_policy(
        path,
        actor,
        algo=algo,
        env=config.env,
        backend=config.backend,
        observation_size=env.observation_size,
        action_size=env.action_size,
        hidden=config.hidden,
        action_bounds=action_bounds,
        extra={
            "final_eval_return": last,
            "sim_steps": rows[-1]["sim_steps"],
            "physics": config.physics,
            "git_revision": git_revision(),
            "command": sys.argv,
            **kept,
            **(extra or {}),
        },
    )
