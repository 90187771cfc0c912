"""Minari interop (the optional ``jaxpre[minari]`` extra): ``to_minari`` writes
``Demonstrations`` as a local Minari dataset, ``from_minari`` reads one back."""

from __future__ import annotations

import json

import numpy as np

from jaxpre.demos.format import Demonstrations
from jaxpre.errors import DemoError

_MINARI_TAG = "jaxpre-metadata-json:"


def _import_minari():
    try:
        import minari
    except ImportError as e:
        raise ImportError(
            "Minari interop needs the optional extra: pip install 'jaxpre[minari]'"
        ) from e
    return minari


def to_minari(demos: Demonstrations, dataset_id: str):
    """Write ``demos`` as a local Minari dataset and return it.

    Minari episodes hold T+1 observations; we store none past the last step, so the
    final observation is a copy of the last one (said in the description, which also
    carries our metadata JSON). Atari frames are exported unstacked, as raw uint8
    arrays (``jpeg_encoding=False``: Minari's default would store them as lossy JPEG).
    """
    minari = _import_minari()
    import gymnasium as gym
    from minari.data_collector.episode_buffer import EpisodeBuffer

    demos.validate()
    if demos.stack_step is not None:
        raise DemoError(
            "to_minari: these demonstrations zero their frame stacks inside episodes "
            "(stack_step, recorded with life_loss_reset), which a Minari dataset cannot carry"
        )
    row = demos.obs.shape[1:]
    if demos.obs.dtype == np.uint8:
        obs_space = gym.spaces.Box(0, 255, row, np.uint8)
    else:
        obs_space = gym.spaces.Box(-np.inf, np.inf, row, np.float32)
    m = demos.metadata
    if demos.discrete:
        act_space = gym.spaces.Discrete(int(m["num_actions"]))
    else:
        shape = demos.action.shape[1:]
        low = np.broadcast_to(np.asarray(m.get("action_low", -1.0), np.float32), shape)
        high = np.broadcast_to(np.asarray(m.get("action_high", 1.0), np.float32), shape)
        act_space = gym.spaces.Box(low.copy(), high.copy(), shape, np.float32)
    buffers = []
    for e, (s, n) in enumerate(zip(demos.episode_starts, demos.episode_lengths, strict=True)):
        sl = slice(int(s), int(s + n))
        obs = demos.obs[sl]
        buffers.append(
            EpisodeBuffer(
                id=e,
                observations=np.concatenate([obs, obs[-1:]], axis=0),
                actions=demos.action[sl],
                rewards=demos.reward[sl].astype(np.float64).tolist(),
                terminations=demos.terminated[sl].tolist(),
                truncations=demos.truncated[sl].tolist(),
            )
        )
    description = (
        f"jaxpre demonstrations of {m.get('env_id')} ({m.get('backend')}); the final "
        f"observation of each episode repeats the last one. {_MINARI_TAG}"
        + json.dumps(m, sort_keys=True)
    )
    return minari.create_dataset_from_buffers(
        dataset_id=dataset_id,
        buffer=buffers,
        observation_space=obs_space,
        action_space=act_space,
        algorithm_name=m.get("policy_source") or "jaxpre expert",
        description=description,
        data_format="hdf5",  # what the jaxpre[minari] extra installs
        jpeg_encoding=False,  # minari 0.5.4 JPEG-encodes uint8 image spaces by default
    )


def from_minari(dataset_id: str, **load_kwargs) -> Demonstrations:
    """Read a Minari dataset (local, or downloaded by Minari) into Demonstrations.

    The final observation of each Minari episode is dropped (we store s_t with a_t).
    Metadata written by :func:`to_minari` is restored; otherwise it is rebuilt from the
    dataset's spaces. ``load_kwargs`` are checked as in :func:`load`.
    """
    minari = _import_minari()
    ds = minari.load_dataset(dataset_id)
    description = getattr(ds.spec, "description", None)
    if not description:
        description = getattr(getattr(ds, "storage", None), "metadata", {}).get("description")
    description = description or ""
    meta = None
    if _MINARI_TAG in description:
        meta = json.loads(description.split(_MINARI_TAG, 1)[1])
    obs, act, rew, term, trunc = [], [], [], [], []
    for ep in ds.iterate_episodes():
        obs.append(np.asarray(ep.observations)[:-1])
        act.append(np.asarray(ep.actions))
        rew.append(np.asarray(ep.rewards, np.float32))
        term.append(np.asarray(ep.terminations, bool))
        trunc.append(np.asarray(ep.truncations, bool))
    space = ds.action_space
    num_actions = int(space.n) if hasattr(space, "n") else None
    low = None if num_actions else np.asarray(space.low)
    high = None if num_actions else np.asarray(space.high)
    meta = meta or {}
    demos = Demonstrations.from_episodes(
        obs,
        act,
        rew,
        term,
        trunc,
        env_id=meta.get("env_id", dataset_id),
        backend=meta.get("backend", "minari"),
        policy_source=meta.get("policy_source", f"minari:{dataset_id}"),
        frame_stack=meta.get("frame_stack"),
        num_actions=meta.get("num_actions", num_actions),
        action_low=meta.get("action_low", low),
        action_high=meta.get("action_high", high),
        returns=meta.get("returns", {}).get("all"),
        extra={**meta.get("extra", {}), "minari_dataset_id": dataset_id},
    )
    return demos.validate(**load_kwargs) if load_kwargs else demos
