"""The folded evaluation's slots: snapshots of the actor evaluated in the training's own
batched physics calls (``DDPGConfig.eval_every_steps``), as pure functions on ``EvalSlots``,
``chunk_eval_metrics``, what a chunk reports of them, and ``folded_rows``, the host rows of
the evaluations a chunk completed."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# ----------------------------------------------------------------- folded evaluation
#
# Pure functions on EvalSlots, apart from the agent so that the slot bookkeeping can be
# tested on synthetic rewards and episode ends. The envs of slot j are the evaluation envs
# j * M .. (j + 1) * M - 1 (M = eval_envs).


@struct.dataclass
class EvalSlots:
    """The folded evaluation's state: S slots of M evaluation envs; a busy slot runs one
    deterministic episode per env with the snapshot of the actor it took."""

    actor: object  # snapshot parameters, leaves [S, ...]
    index: jax.Array  # [S] int32: the snapshot's number k, due at k * eval_every_steps
    sim_steps: jax.Array  # [S] int32: simulation steps when the snapshot was taken
    train_steps: jax.Array  # [S] int32: training steps when the snapshot was taken
    busy: jax.Array  # [S] bool: the snapshot's episodes are running
    ret: jax.Array  # [S, M] running undiscounted return of each episode
    alive: jax.Array  # [S, M] 1.0 until the env's episode has ended
    taken: jax.Array  # int32: snapshots due so far; the next is due at taken * eval_every_steps
    skipped: jax.Array  # int32: snapshots due while no slot was free (0 by construction)
    best_actor: object  # the snapshot with the best completed evaluation so far
    best_return: jax.Array  # float32, -inf before the first completed evaluation
    best_sim_steps: jax.Array  # int32, -1 before the first completed evaluation


def eval_slots_init(actor, slots: int, envs: int) -> EvalSlots:
    """Free slots; their parameters are copies of ``actor`` (any finite values would do)."""
    stack = lambda a: jnp.broadcast_to(a, (slots, *a.shape))
    zi = jnp.zeros(slots, jnp.int32)
    return EvalSlots(
        actor=jax.tree.map(stack, actor),
        index=zi,
        sim_steps=zi,
        train_steps=zi,
        busy=jnp.zeros(slots, bool),
        ret=jnp.zeros((slots, envs)),
        alive=jnp.zeros((slots, envs)),
        taken=jnp.int32(0),
        skipped=jnp.int32(0),
        best_actor=actor,
        best_return=jnp.float32(-jnp.inf),
        best_sim_steps=jnp.int32(-1),
    )


def eval_snapshot(ev: EvalSlots, actor, sim_steps, train_steps, every: int):
    """At the start of an iteration: if a snapshot is due (``sim_steps >= taken * every``),
    the first free slot takes ``actor`` and restarts its episodes. Returns ``(ev, reset)``,
    ``reset`` the ``[S]`` mask of the slot whose envs must go back to their start states."""
    due = sim_steps >= ev.taken * every
    j = jnp.argmax(~ev.busy)
    take = due & ~ev.busy[j]
    put = lambda a, x: a.at[j].set(jnp.where(take, x, a[j]))
    m = ev.ret.shape[1]
    ev = ev.replace(
        actor=jax.tree.map(put, ev.actor, actor),
        index=put(ev.index, ev.taken),
        sim_steps=put(ev.sim_steps, sim_steps),
        train_steps=put(ev.train_steps, train_steps),
        busy=put(ev.busy, True),
        ret=put(ev.ret, jnp.zeros(m)),
        alive=put(ev.alive, jnp.ones(m)),
        taken=ev.taken + due.astype(jnp.int32),
        skipped=ev.skipped + (due & ~take).astype(jnp.int32),
    )
    reset = (jnp.arange(ev.busy.shape[0]) == j) & take
    return ev, reset


def eval_record(ev: EvalSlots, reward: jax.Array, done: jax.Array):
    """After a physics step with the slots' ``[S, M]`` rewards and episode ends: adds the
    rewards of running episodes, ends episodes, and completes the busy slots whose episodes
    have all ended. Returns ``(ev, record)``, ``record`` a dict of ``[S]`` arrays (``valid``
    where a slot completed: its snapshot's ``index``, ``sim_steps``, ``train_steps`` and mean
    ``return`` over its episodes); keeps the best completed snapshot."""
    ret = ev.ret + ev.alive * reward
    alive = ev.alive * (1.0 - done)
    complete = ev.busy & (jnp.sum(alive, axis=1) == 0)
    mean = jnp.mean(ret, axis=1)
    cand = jnp.where(complete, mean, -jnp.inf)
    jb = jnp.argmax(cand)
    better = cand[jb] > ev.best_return
    record = {
        "valid": complete,
        "index": ev.index,
        "sim_steps": ev.sim_steps,
        "train_steps": ev.train_steps,
        "return": mean,
    }
    ev = ev.replace(
        ret=ret,
        alive=alive,
        busy=ev.busy & ~complete,
        best_actor=jax.tree.map(lambda b, a: jnp.where(better, a[jb], b), ev.best_actor, ev.actor),
        best_return=jnp.where(better, cand[jb], ev.best_return),
        best_sim_steps=jnp.where(better, ev.sim_steps[jb], ev.best_sim_steps),
    )
    return ev, record


def compact_records(records: dict, size: int) -> dict:
    """``[T, S]`` per-iteration records -> ``[size]`` arrays holding the valid ones first, in
    (iteration, slot) order; the rest have ``valid`` False (``index`` -1, ``return`` NaN)."""
    valid = records["valid"].reshape(-1)
    pos = jnp.where(valid, jnp.cumsum(valid) - 1, size)  # invalid ones are dropped

    def pack(x, fill):
        out = jnp.full((size,), fill, x.dtype)
        return out.at[pos].set(x.reshape(-1), mode="drop")

    return {
        "valid": pack(valid, False),
        "index": pack(records["index"], -1),
        "sim_steps": pack(records["sim_steps"], -1),
        "train_steps": pack(records["train_steps"], -1),
        "return": pack(records["return"], jnp.nan),
    }


def chunk_eval_metrics(records: dict | None, evals: EvalSlots, size: int) -> dict:
    """A chunk's folded-evaluation metrics, as both agents' ``chunk`` report them: the
    ``[T, S]`` records of its iterations compacted to ``size`` (``folded_*``, for
    ``folded_rows``), how many evaluations completed and how many snapshots were skipped so
    far; none when the evaluation is off (``records`` None)."""
    if records is None:
        return {}
    rec = compact_records(records, size)
    out = {f"folded_{k}": v for k, v in rec.items()}
    out["evals_completed"] = jnp.sum(rec["valid"])
    out["evals_skipped"] = evals.skipped
    return out


def train_return_metrics(stats: dict) -> dict:
    """The chunk's training episodes and their mean undiscounted return (NaN when none
    ended), from the per-iteration ``episodes`` and ``return_sum`` sums."""
    episodes = jnp.sum(stats["episodes"])
    mean = jnp.sum(stats["return_sum"]) / jnp.maximum(episodes, 1.0)
    return {"train_episodes": episodes, "train_return": jnp.where(episodes > 0, mean, jnp.nan)}


def folded_rows(metrics: dict, kind: str = "folded") -> list[dict]:
    """Host rows (sorted by snapshot) of the completed evaluations in one run's chunk
    metrics (``folded_*`` arrays) or in ``DDPG.drain``'s record; none for no arrays."""
    m = {k.removeprefix("folded_"): np.asarray(v) for k, v in metrics.items()}
    if not m:
        return []
    ok = np.nonzero(m["valid"])[0]
    rows = [
        {
            "snapshot": int(m["index"][i]),
            "sim_steps": int(m["sim_steps"][i]),
            "train_steps": int(m["train_steps"][i]),
            "eval_return": float(m["return"][i]),
            "kind": kind,
        }
        for i in ok
    ]
    return sorted(rows, key=lambda r: r["snapshot"])
