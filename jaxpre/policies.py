"""Saved expert policies: the network's parameters plus what it takes to rebuild it.

A policy is a folder with ``params.msgpack`` (flax serialization of the parameter pytree)
and ``policy.json`` (algorithm, env, backend, observation and action sizes, hidden sizes,
and free-form provenance such as the training command and its final return).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
from flax import serialization

from jaxpre.train import atomic_write

POLICY_VERSION = 1


def save_policy(
    path,
    params,
    *,
    algo: str,
    env: str,
    backend: str,
    observation_size: int,
    action_size: int,
    hidden,
    extra: dict | None = None,
) -> Path:
    """Write ``params`` and the metadata that rebuilds the network; returns the folder."""
    d = Path(path)
    meta = {
        "version": POLICY_VERSION,
        "algo": algo,
        "env": env,
        "backend": backend,
        "observation_size": int(observation_size),
        "action_size": int(action_size),
        "hidden": [int(h) for h in hidden],
        "extra": extra or {},
    }
    blob = serialization.to_bytes(jax.device_get(params))
    atomic_write(d / "params.msgpack", lambda f: f.write(blob))
    atomic_write(d / "policy.json", lambda f: f.write(json.dumps(meta, indent=2).encode()))
    return d


def load_policy(path):
    """Return ``(actor_fn, params, meta)`` with ``actor_fn(params, obs) -> action``."""
    d = Path(path)
    if not (d / "policy.json").exists() or not (d / "params.msgpack").exists():
        raise FileNotFoundError(f"{d} is not a saved policy (needs policy.json, params.msgpack)")
    meta = json.loads((d / "policy.json").read_text())
    if meta.get("version") != POLICY_VERSION:
        raise ValueError(f"{d}: policy version {meta.get('version')}, expected {POLICY_VERSION}")
    if meta["algo"] != "ddpg":
        raise ValueError(f"{d}: algo {meta['algo']!r} has no loader here")
    from jaxpre.networks import MLPActor

    net = MLPActor(meta["action_size"], tuple(meta["hidden"]))
    template = net.init(jax.random.PRNGKey(0), jax.numpy.zeros((1, meta["observation_size"])))
    params = serialization.from_bytes(template, (d / "params.msgpack").read_bytes())
    return net.apply, params, meta
