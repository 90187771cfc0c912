"""Saved expert policies: the network's parameters plus what it takes to rebuild it.

A policy is a folder with ``params.msgpack`` (flax serialization of the parameter pytree)
and ``policy.json`` (algorithm, env, backend, observation and action sizes, hidden sizes,
and free-form provenance such as the training command and its final return).

``load_policy`` rebuilds the deterministic actor of each algorithm in ``LOADERS``: DDPG's
actor (``MLPActor``), and continuous ACER's Gaussian policy (``GaussianPolicy``), whose
deterministic action is its mean clipped to the action bounds saved with it.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
from flax import serialization

from jaxpre.errors import UserError, one_line
from jaxpre.networks import GaussianPolicy, MLPActor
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
    action_bounds: tuple[float, float] | None = None,
    extra: dict | None = None,
) -> Path:
    """Write ``params`` and the metadata that rebuilds the network; returns the folder.
    ``action_bounds``: (low, high) that a Gaussian policy's mean is clipped to."""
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
    if action_bounds is not None:
        meta["action_bounds"] = [float(action_bounds[0]), float(action_bounds[1])]
    blob = serialization.to_bytes(jax.device_get(params))
    atomic_write(d / "params.msgpack", lambda f: f.write(blob))
    atomic_write(d / "policy.json", lambda f: f.write(json.dumps(meta, indent=2).encode()))
    return d


def load_policy(path):
    """Return ``(actor_fn, params, meta)`` with ``actor_fn(params, obs) -> action``."""
    d = Path(path)
    meta = read_policy_meta(d)
    if meta.get("version") != POLICY_VERSION:
        raise UserError(f"{d}: policy version {meta.get('version')}, expected {POLICY_VERSION}")
    loader = LOADERS.get(meta.get("algo"))
    if loader is None:
        raise UserError(
            f"{d}: algo {meta.get('algo')!r} has no loader here (known: {sorted(LOADERS)})"
        )
    try:
        net, actor_fn = loader(meta)
        obs0 = jax.numpy.zeros((1, int(meta["observation_size"])))
    except (KeyError, TypeError, ValueError) as e:
        raise UserError(f"{d}/policy.json is not a policy description ({e!r})") from None
    template = net.init(jax.random.PRNGKey(0), obs0)
    return actor_fn, read_params(d, template), meta


def _ddpg_actor(meta):
    net = MLPActor(int(meta["action_size"]), tuple(int(h) for h in meta["hidden"]))
    return net, net.apply


def _gaussian_mean(meta):
    """Continuous ACER's deterministic policy: the Gaussian's mean, clipped to the bounds
    (``jaxpre.agents.cacer.CACER.actor_fn``)."""
    net = GaussianPolicy(int(meta["action_size"]), tuple(int(h) for h in meta["hidden"]))
    low, high = (float(b) for b in meta["action_bounds"])

    def actor_fn(params, obs):
        return jax.numpy.clip(net.apply(params, obs)[0], low, high)

    return net, actor_fn


LOADERS = {"ddpg": _ddpg_actor, "acer-continuous": _gaussian_mean}


def read_policy_meta(d: Path) -> dict:
    """``policy.json`` of the policy folder ``d``; ``UserError`` if ``d`` is not one."""
    if not (d / "policy.json").exists() or not (d / "params.msgpack").exists():
        raise UserError(f"{d} is not a saved policy (needs policy.json, params.msgpack)")
    try:
        meta = json.loads((d / "policy.json").read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{d}/policy.json is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise UserError(f"{d}/policy.json is not a policy description")
    return meta


def read_params(d: Path, template):
    """``params.msgpack`` of the policy folder ``d``, in the structure of ``template``."""
    try:
        params = serialization.from_bytes(template, (d / "params.msgpack").read_bytes())
    except Exception as e:  # noqa: BLE001 - msgpack and flax raise many types for a bad file
        raise UserError(
            f"{d}/params.msgpack does not hold this policy's parameters "
            f"({type(e).__name__}: {one_line(e)})"
        ) from None
    want = [(tuple(x.shape), x.dtype) for x in jax.tree.leaves(template)]
    have = [
        (tuple(getattr(x, "shape", ())), getattr(x, "dtype", None)) for x in jax.tree.leaves(params)
    ]
    if want != have:
        raise UserError(
            f"{d}/params.msgpack holds parameters of other shapes than policy.json says"
        )
    return params
