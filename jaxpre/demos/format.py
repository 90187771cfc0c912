"""Expert demonstrations: the file format, the container, and loading with validation.

File format (version 1): a single ``.npz`` that ``numpy.load`` reads without pickle.
Every per-step array has the same leading length ``N`` (all episodes concatenated, in
order, each one contiguous):

    obs            [N, *obs_shape]   float32, or uint8 for images (Atari: single frames
                                     [N, 84, 84], see ``frame_stack``)
    action         [N, *act_shape]   float32 (continuous) or int32 [N] (discrete)
    reward         [N] float32       stored for the record; pretraining never reads it
    terminated     [N] bool          the MDP ended after this step
    truncated      [N] bool          a time limit cut the episode after this step
    episode        [N] int32         0..E-1, non-decreasing, contiguous
    step           [N] int32         time step inside the episode, 0..len-1
    metadata_json  [M] uint8         UTF-8 JSON object (``json.loads(bytes(arr))``)

and, optionally (frame-stacked files only):

    stack_step     [N] int32         steps since the frame stack last started (0 at each
                                     episode's first step, and where the stack was zeroed
                                     inside an episode, as after baselines' life-loss
                                     reset: ``AtariSpec.life_loss_reset``); absent, it is
                                     ``step``

The metadata holds ``format`` ("jaxpre.demos"), ``format_version``, ``env_id``,
``backend``, ``obs_shape``/``obs_dtype`` (one stored row), ``action_shape``/
``action_dtype``, ``discrete``, ``num_actions``, ``action_low``/``action_high``,
``frame_stack`` (null, or K: rows are single frames and a sample's obs is the K most
recent frames, oldest first, zeros before the episode's first frame, as ale-py's vector
env gives at reset, or before the row where ``stack_step`` is 0), ``num_episodes``,
``num_steps``, ``episode_lengths``, ``returns`` (``mean``, ``std``, ``all``),
``policy_source``, ``git_revision``, ``created``, ``extra``.

Files are written atomically (temporary file in the same directory, fsync, os.replace).
"""

from __future__ import annotations

import dataclasses
import datetime
import io
import json
import math
import os
import zipfile
from collections.abc import Sequence
from typing import Any

import numpy as np

from jaxpre.errors import DemoError
from jaxpre.train import atomic_write, git_revision

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "Demonstrations",
    "random_demonstrations",
    "load",
]

FORMAT = "jaxpre.demos"
FORMAT_VERSION = 1
_ARRAY_KEYS = ("obs", "action", "reward", "terminated", "truncated", "episode", "step")
_OPTIONAL_KEYS = ("stack_step",)
_BOUND_TOL = 1e-5
_REQUIRED_META = (
    "obs_shape",
    "obs_dtype",
    "action_shape",
    "action_dtype",
    "discrete",
    "num_episodes",
    "num_steps",
    "returns",
)


# --------------------------------------------------------------------------------------
# The container
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Demonstrations:
    """Host (numpy) arrays of concatenated expert episodes, plus a metadata dict.

    See the module docstring for shapes and the metadata keys. Build one with
    :meth:`from_episodes`, :func:`collect`, :func:`load` or :func:`from_minari`.
    """

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode: np.ndarray
    step: np.ndarray
    metadata: dict
    stack_step: np.ndarray | None = None  # see the module doc; None: ``step``

    # ---- derived quantities ----------------------------------------------------------
    @property
    def num_steps(self) -> int:
        return int(self.obs.shape[0])

    @property
    def num_episodes(self) -> int:
        return int(self.episode_lengths.shape[0])

    @property
    def episode_lengths(self) -> np.ndarray:
        if self.episode.shape[0] == 0:
            return np.zeros((0,), np.int64)
        return np.bincount(self.episode.astype(np.int64))

    @property
    def episode_starts(self) -> np.ndarray:
        lengths = self.episode_lengths
        return np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)

    @property
    def frame_stack(self) -> int | None:
        return self.metadata.get("frame_stack")

    @property
    def stack_steps(self) -> np.ndarray:
        """Steps since each row's frame stack started (``stack_step``, else ``step``)."""
        return self.step if self.stack_step is None else self.stack_step

    @property
    def discrete(self) -> bool:
        return bool(self.metadata.get("discrete", False))

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """Shape of one *sampled* observation (frames re-stacked when ``frame_stack``)."""
        row = tuple(self.obs.shape[1:])
        return (self.frame_stack, *row) if self.frame_stack else row

    @property
    def returns(self) -> np.ndarray:
        return np.asarray(self.metadata["returns"]["all"], np.float64)

    # ---- construction ----------------------------------------------------------------
    @classmethod
    def from_episodes(
        cls,
        obs: Sequence[np.ndarray],
        action: Sequence[np.ndarray],
        reward: Sequence[np.ndarray],
        terminated: Sequence[np.ndarray] | None = None,
        truncated: Sequence[np.ndarray] | None = None,
        *,
        env_id: str = "",
        backend: str = "",
        policy_source: str = "",
        frame_stack: int | None = None,
        num_actions: int | None = None,
        action_low: float | Sequence[float] | None = None,
        action_high: float | Sequence[float] | None = None,
        returns: Sequence[float] | None = None,
        extra: dict | None = None,
        stack_step: Sequence[np.ndarray] | None = None,
    ) -> Demonstrations:
        """Concatenate per-episode arrays (lists of length E) into one Demonstrations.

        ``stack_step`` (frame-stacked files only): per episode, the steps since each row's
        frame stack started; None where every stack starts with its episode.

        ``terminated``/``truncated`` default to "truncated at the last step". With
        ``frame_stack=K``, ``obs`` may be given already stacked ([T, K, ...]; only the
        newest frame, index -1, is kept) or as single frames. ``returns`` defaults to
        the sum of each episode's rewards (pass them for e.g. unclipped Atari scores).
        Integer actions mean a discrete action space and need ``num_actions``.
        """
        n_ep = len(obs)
        if not (len(action) == len(reward) == n_ep):
            raise DemoError("obs, action and reward must list the same number of episodes")
        o_list, a_list, r_list, te_list, tr_list, ep_list, st_list = [], [], [], [], [], [], []
        for e in range(n_ep):
            o = np.asarray(obs[e])
            a = np.asarray(action[e])
            r = np.asarray(reward[e], np.float32).reshape(-1)
            t = r.shape[0]
            if frame_stack and o.ndim == 4 and o.shape[1] == frame_stack:
                o = o[:, -1]  # stacked [T, K, H, W]: keep the newest frame
            if o.shape[0] != t or a.shape[0] != t:
                raise DemoError(
                    f"episode {e}: obs, action and reward lengths differ "
                    f"({o.shape[0]}, {a.shape[0]}, {t})"
                )
            te = (
                np.zeros(t, bool)
                if terminated is None
                else np.asarray(terminated[e]).reshape(-1).astype(bool)
            )
            if truncated is None:
                tr = np.zeros(t, bool)
                if t and not te[-1]:
                    tr[-1] = True
            else:
                tr = np.asarray(truncated[e]).reshape(-1).astype(bool)
            o_list.append(o)
            a_list.append(a)
            r_list.append(r)
            te_list.append(te)
            tr_list.append(tr)
            ep_list.append(np.full(t, e, np.int32))
            st_list.append(np.arange(t, dtype=np.int32))

        def cat(xs, dtype=None, tail=()):
            if not xs:
                return np.zeros((0, *tail), dtype or np.float32)
            out = np.concatenate(xs, axis=0)
            return out if dtype is None else out.astype(dtype)

        obs_a = cat(o_list)
        if obs_a.dtype != np.uint8:
            obs_a = obs_a.astype(np.float32)
        act_a = cat(a_list)
        discrete = np.issubdtype(act_a.dtype, np.integer)
        act_a = act_a.astype(np.int32 if discrete else np.float32)
        if discrete and num_actions is None:
            raise DemoError("integer (discrete) actions need num_actions")
        rew_a = cat(r_list, np.float32)
        if returns is None:
            returns = [float(np.sum(r, dtype=np.float64)) for r in r_list]
        lengths = [int(r.shape[0]) for r in r_list]
        metadata = _make_metadata(
            obs=obs_a,
            action=act_a,
            lengths=lengths,
            returns=returns,
            env_id=env_id,
            backend=backend,
            policy_source=policy_source,
            frame_stack=frame_stack,
            discrete=discrete,
            num_actions=num_actions,
            action_low=None if discrete else (-1.0 if action_low is None else action_low),
            action_high=None if discrete else (1.0 if action_high is None else action_high),
            extra=extra,
        )
        demos = cls(
            obs=obs_a,
            action=act_a,
            reward=rew_a,
            terminated=cat(te_list, bool),
            truncated=cat(tr_list, bool),
            episode=cat(ep_list, np.int32),
            step=cat(st_list, np.int32),
            metadata=metadata,
            stack_step=None
            if stack_step is None
            else cat([np.asarray(x).reshape(-1) for x in stack_step], np.int32),
        )
        demos.validate()
        return demos

    # ---- validation ------------------------------------------------------------------
    def validate(
        self,
        env: Any = None,
        *,
        obs_size: int | Sequence[int] | None = None,
        action_size: int | None = None,
        action_low: Any = None,
        action_high: Any = None,
        segment_length: int | None = None,
    ) -> Demonstrations:
        """Check internal consistency, and fit to an env / segment length if given.

        Raises one :class:`DemoError` naming the first problem found. Returns ``self``.
        """
        _validate(
            self,
            env=env,
            obs_size=obs_size,
            action_size=action_size,
            action_low=action_low,
            action_high=action_high,
            segment_length=segment_length,
        )
        return self

    # ---- I/O -------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, *, compress: bool = False) -> str:
        """Validate, then write atomically to ``path`` (exactly; no suffix is added).

        ``compress=True`` stores each array LZMA-compressed inside the .npz's zip (lossless;
        worthwhile for Atari frames: 3-6x smaller than ``np.savez_compressed``'s deflate on
        the five games' demonstrations). ``np.load`` reads either kind, as does :func:`load`.
        """
        self.validate()
        path = os.fspath(path)
        meta = json.dumps(self.metadata, sort_keys=True).encode("utf-8")
        keys = _ARRAY_KEYS + tuple(k for k in _OPTIONAL_KEYS if getattr(self, k) is not None)
        arrays = {k: np.ascontiguousarray(getattr(self, k)) for k in keys}
        arrays["metadata_json"] = np.frombuffer(meta, np.uint8)
        if compress:
            atomic_write(path, lambda f: _savez_lzma(f, arrays))
        else:
            atomic_write(path, lambda f: np.savez(f, **arrays))
        return path


def _savez_lzma(f, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` with each member LZMA-compressed: the same .npy members in a zip that
    ``np.load`` opens (zipfile decompresses LZMA members itself)."""
    with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_LZMA) as zf:
        for k, v in arrays.items():
            with zf.open(f"{k}.npy", "w", force_zip64=True) as m:
                np.lib.format.write_array(m, v, allow_pickle=False)


def random_demonstrations(
    obs_size: int,
    action_size: int,
    *,
    episodes: int = 3,
    length: int = 12,
    env_id: str = "halfcheetah",
    backend: str = "mjx",
    seed: int = 0,
) -> Demonstrations:
    """Random, valid continuous-action demonstrations of the given sizes, for tests and
    benchmarks: Gaussian observations, uniform actions in [-1, 1], zero rewards."""
    rng = np.random.default_rng(seed)
    obs = [rng.normal(size=(length, obs_size)).astype(np.float32) for _ in range(episodes)]
    act = [rng.uniform(-1, 1, (length, action_size)).astype(np.float32) for _ in range(episodes)]
    rew = [np.zeros(length, np.float32) for _ in range(episodes)]
    return Demonstrations.from_episodes(
        obs, act, rew, env_id=env_id, backend=backend, policy_source="random (synthetic)"
    )


# --------------------------------------------------------------------------------------
# Metadata, validation, load
# --------------------------------------------------------------------------------------


def _jsonable_bound(b: Any) -> Any:
    if b is None:
        return None
    arr = np.asarray(b, np.float64)
    return float(arr) if arr.ndim == 0 else arr.tolist()


def _make_metadata(
    *,
    obs,
    action,
    lengths,
    returns,
    env_id,
    backend,
    policy_source,
    frame_stack,
    discrete,
    num_actions,
    action_low,
    action_high,
    extra,
) -> dict:
    ret = [float(x) for x in returns]
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "env_id": str(env_id),
        "backend": str(backend),
        "obs_shape": list(obs.shape[1:]),
        "obs_dtype": str(obs.dtype),
        "action_shape": list(action.shape[1:]),
        "action_dtype": str(action.dtype),
        "discrete": bool(discrete),
        "num_actions": None if num_actions is None else int(num_actions),
        "action_low": _jsonable_bound(action_low),
        "action_high": _jsonable_bound(action_high),
        "frame_stack": None if not frame_stack else int(frame_stack),
        "num_episodes": len(lengths),
        "num_steps": int(sum(lengths)),
        "episode_lengths": [int(x) for x in lengths],
        "returns": {
            "mean": float(np.mean(ret)) if ret else None,
            "std": float(np.std(ret)) if ret else None,
            "all": ret,
        },
        "policy_source": str(policy_source),
        "git_revision": git_revision(),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "extra": dict(extra or {}),
    }


def _as_shape(size: Any) -> tuple[int, ...]:
    if isinstance(size, (int, np.integer)):
        return (int(size),)
    return tuple(int(s) for s in size)


def _validate(
    d: Demonstrations,
    *,
    env=None,
    obs_size=None,
    action_size=None,
    action_low=None,
    action_high=None,
    segment_length=None,
) -> None:
    m = d.metadata
    if not isinstance(m, dict):
        raise DemoError("metadata must be a dict")
    if m.get("format_version") != FORMAT_VERSION:
        raise DemoError(
            f"unsupported demonstration format version {m.get('format_version')!r} "
            f"(this jaxpre reads version {FORMAT_VERSION})"
        )
    missing = [k for k in _REQUIRED_META if k not in m]
    if missing:
        raise DemoError(f"demonstration metadata is missing {', '.join(missing)}")
    n = d.obs.shape[0]
    for k in _ARRAY_KEYS:
        arr = getattr(d, k)
        if not isinstance(arr, np.ndarray):
            raise DemoError(f"field {k!r} must be a numpy array, got {type(arr).__name__}")
        if arr.shape[:1] != (n,):
            raise DemoError(f"field {k!r} has {arr.shape[:1]} rows, obs has {n}")
    for k in ("reward", "terminated", "truncated", "episode", "step"):
        if getattr(d, k).ndim != 1:
            raise DemoError(f"field {k!r} must be 1-D, got shape {getattr(d, k).shape}")
    if n == 0 or int(m["num_episodes"]) == 0:
        raise DemoError("demonstrations contain zero episodes")

    # Declared shapes and dtypes must match the arrays.
    if list(d.obs.shape[1:]) != list(m.get("obs_shape", [])) or str(d.obs.dtype) != m.get(
        "obs_dtype"
    ):
        raise DemoError(
            f"obs array {d.obs.shape[1:]} {d.obs.dtype} does not match metadata "
            f"obs_shape {m.get('obs_shape')} {m.get('obs_dtype')}"
        )
    if list(d.action.shape[1:]) != list(m.get("action_shape", [])) or str(d.action.dtype) != m.get(
        "action_dtype"
    ):
        raise DemoError(
            f"action array {d.action.shape[1:]} {d.action.dtype} does not match metadata "
            f"action_shape {m.get('action_shape')} {m.get('action_dtype')}"
        )

    # Episode layout: contiguous, in order, time steps 0..len-1.
    ep = d.episode.astype(np.int64)
    if ep[0] != 0 or np.any(np.diff(ep) < 0) or np.any(np.diff(ep) > 1):
        raise DemoError("episode indices must start at 0 and increase by 0 or 1 per step")
    lengths = d.episode_lengths
    if lengths.shape[0] != int(m["num_episodes"]) or n != int(m.get("num_steps", -1)):
        raise DemoError(
            f"metadata says {m.get('num_episodes')} episodes / {m.get('num_steps')} steps, "
            f"arrays hold {lengths.shape[0]} / {n}"
        )
    expected_step = np.arange(n) - np.repeat(d.episode_starts, lengths)
    if not np.array_equal(d.step.astype(np.int64), expected_step):
        bad = int(np.argmax(d.step.astype(np.int64) != expected_step))
        raise DemoError(
            f"time steps must count 0..len-1 inside each episode (first bad row {bad}, "
            f"episode {int(ep[bad])})"
        )
    done = d.terminated | d.truncated
    last = np.zeros(n, bool)
    last[np.cumsum(lengths) - 1] = True
    if np.any(done & ~last):
        bad = int(np.argmax(done & ~last))
        raise DemoError(
            f"episode {int(ep[bad])} has a terminated/truncated flag at step "
            f"{int(d.step[bad])}, before its last step"
        )
    if d.stack_step is not None:
        _validate_stack_step(d, ep)
    if len(m.get("returns", {}).get("all", [])) != lengths.shape[0]:
        raise DemoError("metadata returns.all must have one entry per episode")

    # Finite values.
    for k in ("obs", "action", "reward"):
        arr = getattr(d, k)
        if np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            bad = np.argwhere(~np.isfinite(arr.reshape(n, -1)).all(axis=1))[0, 0]
            raise DemoError(
                f"{k} contains NaN or inf ({int(np.sum(~np.isfinite(arr)))} values, first in "
                f"episode {int(ep[bad])} step {int(d.step[bad])})"
            )

    # Fit to the environment.
    if env is not None:
        if obs_size is None:
            obs_size = getattr(env, "observation_size", None)
        if action_size is None:
            action_size = getattr(env, "num_actions", None) if d.discrete else None
            if action_size is None:
                action_size = getattr(env, "action_size", None)
        if action_low is None:
            action_low = getattr(env, "action_low", None)
        if action_high is None:
            action_high = getattr(env, "action_high", None)
    if obs_size is not None:
        want = _as_shape(obs_size)
        have = d.obs_shape
        flat_ok = len(want) == 1 and want[0] == math.prod(have)
        if want != have and not flat_ok:
            raise DemoError(f"observation shape {have} does not match the env's {want}")
    if d.discrete:
        num_actions = m.get("num_actions")
        if num_actions is None:
            raise DemoError("discrete demonstrations need metadata num_actions")
        if action_size is not None and int(action_size) != int(num_actions):
            raise DemoError(
                f"demonstrations have {num_actions} discrete actions, the env has {action_size}"
            )
        if d.action.min() < 0 or d.action.max() >= int(num_actions):
            raise DemoError(
                f"discrete actions must lie in [0, {num_actions}), found "
                f"[{int(d.action.min())}, {int(d.action.max())}]"
            )
    else:
        if action_size is not None and d.action.shape[1:] != (int(action_size),):
            raise DemoError(
                f"action shape {d.action.shape[1:]} does not match the env's action_size "
                f"{int(action_size)}"
            )
        # bounds: explicit argument > env attribute > the file's own metadata > [-1, 1]
        low = action_low if action_low is not None else m.get("action_low")
        high = action_high if action_high is not None else m.get("action_high")
        low = -1.0 if low is None else low
        high = 1.0 if high is None else high
        low = np.broadcast_to(np.asarray(low, np.float64), d.action.shape[1:])
        high = np.broadcast_to(np.asarray(high, np.float64), d.action.shape[1:])
        below = d.action < low - _BOUND_TOL
        above = d.action > high + _BOUND_TOL
        if np.any(below | above):
            count = int(np.sum(below | above))
            raise DemoError(
                f"{count} action values lie outside the action bounds [{low.min()}, "
                f"{high.max()}] (min {float(d.action.min())}, max {float(d.action.max())})"
            )

    if segment_length is not None:
        segment_length = int(segment_length)
        if segment_length < 1:
            raise DemoError(f"segment_length must be >= 1, got {segment_length}")
        short = np.flatnonzero(lengths < segment_length)
        if short.size:
            raise DemoError(
                f"{short.size} episode(s) are shorter than segment_length={segment_length} "
                f"(episode {int(short[0])} has {int(lengths[short[0]])} steps)"
            )


def _validate_stack_step(d: Demonstrations, ep: np.ndarray) -> None:
    s = d.stack_step
    if not isinstance(s, np.ndarray) or s.shape != d.step.shape:
        raise DemoError(f"stack_step must be an array of shape {d.step.shape}")
    if not d.frame_stack:
        raise DemoError("stack_step is for frame-stacked demonstrations (frame_stack set)")
    s = s.astype(np.int64)
    prev = np.concatenate([[-1], s[:-1]])
    # 0 at each episode's first step; later, a restart at 0 or one more than the row before
    ok = (s == 0) | ((s == prev + 1) & (d.step > 0))
    if not np.all(ok):
        bad = int(np.argmax(~ok))
        raise DemoError(
            f"stack_step must be 0 at each episode's first step and then either count on by "
            f"one or restart at 0 (first bad row {bad}, episode {int(ep[bad])})"
        )


def load(
    path: str | os.PathLike,
    env: Any = None,
    obs_size: int | Sequence[int] | None = None,
    action_size: int | None = None,
    action_low: Any = None,
    action_high: Any = None,
    segment_length: int | None = None,
) -> Demonstrations:
    """Read and validate a demonstration file; raise one :class:`DemoError` if unusable.

    ``env`` is any object with ``observation_size`` and ``action_size`` (optionally
    ``action_low``/``action_high``, default -1/1, and ``num_actions`` for discrete
    actions). Explicit keyword arguments override the env's attributes.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise DemoError(f"demonstration file not found: {path}")
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise DemoError(f"{path} is not a jaxpre demonstration file (not an .npz archive)")
        with z:
            missing = [k for k in (*_ARRAY_KEYS, "metadata_json") if k not in z.files]
            if missing:
                raise DemoError(
                    f"{path} is not a jaxpre demonstration file (missing {', '.join(missing)})"
                )
            arrays = {k: z[k] for k in _ARRAY_KEYS + _OPTIONAL_KEYS if k in z.files}
            meta_raw = z["metadata_json"]
        metadata = json.loads(meta_raw.tobytes().decode("utf-8"))
    except DemoError:
        raise
    except (
        zipfile.BadZipFile,
        ValueError,
        OSError,
        EOFError,
        KeyError,
        UnicodeDecodeError,
        io.UnsupportedOperation,
    ) as e:
        raise DemoError(
            f"demonstration file {path} is truncated or corrupt ({type(e).__name__}: {e})"
        ) from e
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT:
        raise DemoError(f"{path} is not a jaxpre demonstration file (format {FORMAT!r})")
    demos = Demonstrations(metadata=metadata, **arrays)
    return demos.validate(
        env,
        obs_size=obs_size,
        action_size=action_size,
        action_low=action_low,
        action_high=action_high,
        segment_length=segment_length,
    )
