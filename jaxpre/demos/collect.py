"""Demonstration collection: an expert policy rolled out in a vectorised Brax/MJX env
(``collect``, one jitted ``scan`` per round of episodes) or in a host env such as ale-py's
Atari vector env (``collect_host``), into ``Demonstrations``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxpre.demos.format import Demonstrations
from jaxpre.errors import DemoError


def collect(
    env: Any,
    policy_fn: Callable[[jax.Array], jax.Array],
    key: jax.Array,
    num_episodes: int,
    noise_std: float = 0.0,
    policy_source: str = "",
    extra: dict | None = None,
) -> Demonstrations:
    """Roll out ``policy_fn`` in ``env`` under jit and keep each env's first episode.

    ``env`` follows ``jaxpre.envs.brax.VecEnv``: ``reset(key)``, ``step(state, action)
    -> (state, out)`` with ``out.reward/terminated/truncated`` of shape [num_envs],
    ``state.obs``, ``num_envs``, ``episode_length``. ``policy_fn`` maps a batch of
    observations [num_envs, obs_size] to actions [num_envs, action_size]. Each round
    runs ``episode_length`` steps in all envs; rounds repeat (fresh reset keys) until
    ``num_episodes`` first episodes are gathered. Actions get Gaussian noise of
    ``noise_std`` (off by default) and are always clipped to the env's bounds, so the
    stored actions are the executed ones. An episode still running after
    ``episode_length`` steps is stored as truncated there.
    """
    if num_episodes < 1:
        raise DemoError(f"num_episodes must be >= 1, got {num_episodes}")
    num_envs = int(env.num_envs)
    horizon = int(env.episode_length)
    low = np.asarray(getattr(env, "action_low", -1.0), np.float32)
    high = np.asarray(getattr(env, "action_high", 1.0), np.float32)
    noise_std = float(noise_std)

    @jax.jit
    def rollout(k):
        k_reset, k_noise = jax.random.split(k)
        state = env.reset(k_reset)

        def body(carry, k_t):
            state, alive = carry
            obs = state.obs
            act = policy_fn(obs)
            if noise_std > 0.0:
                act = act + noise_std * jax.random.normal(k_t, act.shape, act.dtype)
            act = jnp.clip(act, low, high)
            state, out = env.step(state, act)
            done = jnp.maximum(out.terminated, out.truncated) > 0
            rec = (obs, act, out.reward, out.terminated > 0, out.truncated > 0, alive)
            return (state, alive & ~done), rec

        alive0 = jnp.ones((num_envs,), bool)
        (_, alive_end), recs = jax.lax.scan(
            body, (state, alive0), jax.random.split(k_noise, horizon)
        )
        return recs, alive_end

    episodes: dict[str, list] = {k: [] for k in ("obs", "act", "rew", "term", "trunc")}
    round_keys = jax.random.split(key, -(-num_episodes // num_envs))
    for rk in round_keys:
        recs, alive_end = jax.device_get(rollout(rk))
        obs, act, rew, term, trunc, alive = (np.asarray(x) for x in recs)
        for i in range(num_envs):
            if len(episodes["obs"]) == num_episodes:
                break
            n = int(alive[:, i].sum())
            tr = trunc[:n, i].copy()
            if alive_end[i]:
                tr[-1] = True  # ran out of steps without a done flag
            episodes["obs"].append(obs[:n, i])
            episodes["act"].append(act[:n, i])
            episodes["rew"].append(rew[:n, i])
            episodes["term"].append(term[:n, i])
            episodes["trunc"].append(tr)

    info = {
        "collection": {
            "noise_std": noise_std,
            "num_envs": num_envs,
            "episode_length": horizon,
            "rounds": int(len(round_keys)),
        }
    }
    info.update(extra or {})
    return Demonstrations.from_episodes(
        episodes["obs"],
        episodes["act"],
        episodes["rew"],
        episodes["term"],
        episodes["trunc"],
        env_id=str(getattr(env, "name", "")),
        backend=str(getattr(env, "backend", "")),
        policy_source=policy_source,
        action_low=low,
        action_high=high,
        extra=info,
    )


def _empty_episode() -> dict[str, list]:
    """An episode being recorded by ``collect_host``: newest frames, actions, rewards,
    terminated and truncated flags, the steps since each row's stack started, and the
    rewards of forced steps (not rows, but part of the game's return)."""
    return {"o": [], "a": [], "r": [], "te": [], "tr": [], "age": [], "forced_r": 0.0}


def collect_host(
    env: Any,
    policy_fn: Callable[[np.ndarray], Any],
    num_episodes: int,
    *,
    max_steps: int = 10_000_000,
    policy_source: str = "",
    env_id: str | None = None,
    backend: str = "ale-py",
    extra: dict | None = None,
) -> Demonstrations:
    """Collect Atari demonstrations from a host vector env (``jaxpre.envs.atari.HostAtari``).

    ``env`` has ``obs`` (uint8 [E, K, H, W], oldest frame first), ``num_actions`` and
    ``step(actions) -> (EnvStep(obs, reward, terminated, truncated), valid)`` with
    gymnasium NEXT_STEP autoreset: steps with ``valid == False`` (the autoreset step,
    whose action is ignored) are not transitions and are skipped. ``policy_fn`` maps the
    stacked obs batch to int actions [E]. Only the newest frame of each observation is
    stored (``frame_stack=K``); the sampler rebuilds the stacks, with zeros before an
    episode's first frame. Episodes that were already running when ``env`` was handed in
    are skipped, so every stored episode starts at a reset. Rewards and returns are the
    env's (raw, unclipped for HostAtari). Env i gives its first ``num_episodes // E`` (+1
    for the first ``num_episodes % E`` envs) episodes, stored in the order (episode index,
    env): which episodes are kept does not depend on their lengths (the first episodes to
    finish would favour short ones).
    An episode ends where the env's next step is its autoreset step (``env.valid`` False
    after the step, when the env has it; else at ``terminated | truncated``): with
    life-loss terminals (``episodic_life=True``) an episode is a whole game, and its
    ``terminated`` flag is set at the game's end only. With ``life_loss_reset`` the forced
    steps after a life loss (``valid`` False but ``env.real`` True) are no rows: the expert
    did not choose them; their rewards count in the episode's return, and the rows after
    them restart their stacks (the file's ``stack_step``), as the policy saw them.
    """
    if num_episodes < 1:
        raise DemoError(f"num_episodes must be >= 1, got {num_episodes}")
    obs = np.array(env.obs)  # copies: the env may reuse its buffers
    num_envs, frame_stack = obs.shape[0], obs.shape[1]
    first = np.asarray(getattr(env, "first", np.ones(num_envs, bool)), bool)
    book = getattr(env, "book", None)  # HostAtari's: a stack also starts after a life loss
    if book is not None:
        first = first & (np.asarray(book.ep_length) == 0)  # a game's start only
    recording = first.copy()  # record an env only from a reset onwards
    cur: list[dict[str, list]] = [_empty_episode() for _ in obs]
    want = [num_episodes // num_envs + (i < num_episodes % num_envs) for i in range(num_envs)]
    per_env: list[list[dict[str, list]]] = [[] for _ in range(num_envs)]
    steps = 0
    while any(len(e) < w for e, w in zip(per_env, want, strict=True)):
        if steps >= max_steps:
            got = sum(min(len(e), w) for e, w in zip(per_env, want, strict=True))
            raise DemoError(
                f"collect_host: only {got} of {num_episodes} episodes ended within "
                f"max_steps={max_steps}"
            )
        actions = np.asarray(policy_fn(obs)).astype(np.int32).reshape(num_envs)
        age = np.array(getattr(env, "age", np.full(num_envs, -1)))  # of ``obs``; -1: unknown
        out, valid = env.step(actions)
        valid = np.asarray(valid, bool)
        real = np.asarray(getattr(env, "real", valid), bool)  # False: the autoreset step
        term, trunc = np.asarray(out.terminated, bool), np.asarray(out.truncated, bool)
        ends = ~np.asarray(env.valid, bool) if hasattr(env, "valid") else term | trunc
        term, trunc = term & ends, trunc & ends  # a life loss the game goes on from: no end
        reward = np.asarray(out.reward, np.float32)
        for i in range(num_envs):
            if real[i] and not valid[i]:  # a forced step of the life-loss reset: no row
                c = cur[i]
                if recording[i] and c["o"]:
                    c["forced_r"] += float(reward[i])
                    if term[i] or trunc[i]:  # the game ended on it: at the last row
                        c["te"][-1], c["tr"][-1] = bool(term[i]), bool(trunc[i])
                        per_env[i].append(c)
                        cur[i] = _empty_episode()
                continue
            if not valid[i]:  # autoreset step: the new obs is a reset observation
                if recording[i] and cur[i]["o"]:
                    # a game read as going on (a life lost on the episode cap's frame) that
                    # ALE reset: it ended, terminated, at its last step
                    cur[i]["te"][-1] = True
                    per_env[i].append(cur[i])
                    cur[i] = _empty_episode()
                recording[i] = True
                continue
            if not recording[i]:
                continue
            c = cur[i]
            c["o"].append(obs[i, -1].copy())  # not a view that pins the whole batch
            c["a"].append(actions[i])
            c["r"].append(reward[i])
            c["te"].append(term[i])
            c["tr"].append(trunc[i])
            c["age"].append(int(age[i]))
            if term[i] or trunc[i]:
                per_env[i].append(c)
                cur[i] = _empty_episode()
        obs = np.array(out.obs)
        steps += 1
    done_eps = [per_env[i][j] for j in range(max(want)) for i in range(num_envs) if j < want[i]]
    spec = getattr(env, "spec", None)
    info = {"collection": {"num_envs": int(num_envs), "env_steps": int(steps)}}
    info.update(extra or {})
    stack_step = [np.asarray(c["age"], np.int32) for c in done_eps]
    # stacks that restart inside an episode (an env without ``age`` restarts none)
    restarts = [(a >= 0).all() and not np.array_equal(a, np.arange(len(a))) for a in stack_step]
    return Demonstrations.from_episodes(
        [np.stack(c["o"]) for c in done_eps],
        [np.asarray(c["a"], np.int32) for c in done_eps],
        [np.asarray(c["r"], np.float32) for c in done_eps],
        [np.asarray(c["te"], bool) for c in done_eps],
        [np.asarray(c["tr"], bool) for c in done_eps],
        env_id=env_id if env_id is not None else str(getattr(spec, "game", "")),
        backend=backend,
        policy_source=policy_source,
        frame_stack=int(frame_stack),
        num_actions=int(env.num_actions),
        returns=[float(np.sum(c["r"], dtype=np.float64)) + c["forced_r"] for c in done_eps],
        extra=info,
        stack_step=stack_step if any(restarts) else None,
    )
