"""Tests for jaxpre.demos (format, validation errors, collection, Minari) and
jaxpre.segments (segment sampling)."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import zipfile
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from jaxpre import segments
from jaxpre.demos import collect as C
from jaxpre.demos import format as D
from jaxpre.demos import minari as M
from jaxpre.demos.format import Demonstrations
from jaxpre.errors import DemoError

# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------


def make_demos(lengths, act_dim=2, seed=0, **kw) -> Demonstrations:
    """obs row = [episode, step, global row]; action = random in [-1, 1]."""
    rng = np.random.default_rng(seed)
    obs, act, rew, row = [], [], [], 0
    for e, n in enumerate(lengths):
        t = np.arange(n)
        obs.append(np.stack([np.full(n, e), t, row + t], axis=1).astype(np.float32))
        act.append(rng.uniform(-1, 1, (n, act_dim)).astype(np.float32))
        rew.append(rng.normal(size=n).astype(np.float32))
        row += n
    return Demonstrations.from_episodes(obs, act, rew, env_id="fake", backend="none", **kw)


@dataclasses.dataclass
class SpecEnv:
    observation_size: object = 3
    action_size: int = 2
    action_low: float = -1.0
    action_high: float = 1.0


def write_raw(path, demos: Demonstrations, meta=None, **arrays):
    """Write a file bypassing validation, with metadata / array overrides."""
    m = {**demos.metadata, **(meta or {})}
    out = {k: getattr(demos, k) for k in D._ARRAY_KEYS}
    out.update(arrays)
    out["metadata_json"] = np.frombuffer(json.dumps(m).encode(), np.uint8)
    with open(path, "wb") as f:
        np.savez(f, **out)
    return path


def naive_stack(frames, steps, rows, k):
    """Reference frame stacking with Python loops: oldest first, zeros before t=0."""
    out = np.zeros((len(rows), k, *frames.shape[1:]), frames.dtype)
    for b, i in enumerate(rows):
        for j in range(k):
            back = k - 1 - j
            if steps[i] - back >= 0:
                out[b, j] = frames[i - back]
    return out


# ----------------------------------------------------------------------------------------
# format: save / load round trip
# ----------------------------------------------------------------------------------------


def test_roundtrip_preserves_arrays_and_metadata(tmp_path):
    d = make_demos([5, 3, 7], policy_source="unit-test", extra={"note": "x"})
    path = d.save(tmp_path / "d.npz")
    e = D.load(path)
    for k in D._ARRAY_KEYS:
        np.testing.assert_array_equal(getattr(e, k), getattr(d, k))
        assert getattr(e, k).dtype == getattr(d, k).dtype, k
    assert e.metadata == d.metadata
    assert e.num_episodes == 3 and e.num_steps == 15
    np.testing.assert_array_equal(e.episode_lengths, [5, 3, 7])
    m = e.metadata
    assert m["format_version"] == D.FORMAT_VERSION
    assert m["policy_source"] == "unit-test" and m["extra"] == {"note": "x"}
    sums = [float(d.reward[d.episode == i].sum(dtype=np.float64)) for i in range(3)]
    np.testing.assert_allclose(m["returns"]["all"], sums, rtol=1e-6)
    np.testing.assert_allclose(m["returns"]["mean"], np.mean(sums), rtol=1e-6)
    np.testing.assert_allclose(m["returns"]["std"], np.std(sums), rtol=1e-6)
    assert m["git_revision"]


def test_file_is_readable_with_numpy_alone(tmp_path):
    d = make_demos([4, 6])
    path = d.save(tmp_path / "d.npz", compress=True)
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(bytes(z["metadata_json"]).decode())
        obs, step = z["obs"], z["step"]
    assert meta["format"] == "jaxpre.demos"
    assert meta["num_steps"] == obs.shape[0] == 10
    assert meta["obs_shape"] == [3] and meta["action_shape"] == [2]
    np.testing.assert_array_equal(step, [0, 1, 2, 3, 0, 1, 2, 3, 4, 5])


def test_uint8_frames_stay_uint8(tmp_path):
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, (n, 84, 84), dtype=np.uint8) for n in (3, 5)]
    d = Demonstrations.from_episodes(
        frames,
        [rng.integers(0, 4, n).astype(np.int32) for n in (3, 5)],
        [np.ones(n) for n in (3, 5)],
        frame_stack=4,
        num_actions=4,
    )
    path = d.save(tmp_path / "atari.npz", compress=True)
    with zipfile.ZipFile(path) as zf:  # each member LZMA-compressed
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_LZMA}
    e = D.load(path)
    assert e.obs.dtype == np.uint8 and e.obs.shape == (8, 84, 84)
    np.testing.assert_array_equal(e.obs, np.concatenate(frames))
    assert e.metadata["frame_stack"] == 4 and e.obs_shape == (4, 84, 84)
    assert e.action.dtype == np.int32 and e.discrete


def test_from_episodes_unstacks_stacked_frames():
    rng = np.random.default_rng(2)
    lengths = [3, 6]
    frames = rng.integers(0, 256, (sum(lengths), 7, 5), dtype=np.uint8)
    steps = np.concatenate([np.arange(n) for n in lengths])
    stacked = naive_stack(frames, steps, np.arange(len(frames)), 4)
    d = Demonstrations.from_episodes(
        [stacked[:3], stacked[3:]],
        [np.zeros(n, np.int32) for n in lengths],
        [np.zeros(n) for n in lengths],
        frame_stack=4,
        num_actions=6,
    )
    np.testing.assert_array_equal(d.obs, frames)


def test_save_is_atomic_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "d.npz"
    make_demos([4, 4]).save(path)
    before = path.read_bytes()

    def boom(f, **arrays):
        f.write(b"partial garbage")
        raise RuntimeError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        make_demos([9]).save(path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["d.npz"]  # no temporary file left behind
    monkeypatch.undo()
    assert D.load(path).num_episodes == 2


# ----------------------------------------------------------------------------------------
# validation: one clear DemoError per problem
# ----------------------------------------------------------------------------------------


def test_demo_error_is_value_error():
    assert issubclass(DemoError, ValueError)


def test_error_missing_file(tmp_path):
    with pytest.raises(DemoError, match="not found"):
        D.load(tmp_path / "nope.npz")


def test_error_truncated_file(tmp_path):
    path = make_demos([50, 50]).save(tmp_path / "d.npz")
    data = open(path, "rb").read()
    with open(path, "wb") as f:
        f.write(data[: len(data) // 2])
    with pytest.raises(DemoError, match="truncated or corrupt"):
        D.load(path)


@pytest.mark.parametrize("how", ["garbage", "flipped"])
def test_error_corrupt_file(tmp_path, how):
    path = make_demos([50, 50]).save(tmp_path / "d.npz")
    data = bytearray(open(path, "rb").read())
    if how == "garbage":
        data = bytearray(np.random.default_rng(0).integers(0, 256, 4000, np.uint8).tobytes())
    else:  # flip bytes inside the obs member's data: the zip CRC must catch it
        start = data.find(b"obs.npy") + 300
        data[start : start + 16] = bytes(255 - b for b in data[start : start + 16])
    with open(path, "wb") as f:
        f.write(bytes(data))
    with pytest.raises(DemoError, match="truncated or corrupt"):
        D.load(path)


def test_error_not_a_demo_archive(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, x=np.zeros(3))
    with pytest.raises(DemoError, match="missing"):
        D.load(path)


def test_error_wrong_format_version(tmp_path):
    path = write_raw(tmp_path / "d.npz", make_demos([4]), meta={"format_version": 99})
    with pytest.raises(DemoError, match="format version 99"):
        D.load(path)


def test_error_obs_size_mismatch(tmp_path):
    path = make_demos([4, 4]).save(tmp_path / "d.npz")
    assert D.load(path, env=SpecEnv()).num_episodes == 2  # the matching env passes
    with pytest.raises(DemoError, match="observation shape"):
        D.load(path, env=SpecEnv(observation_size=4))
    with pytest.raises(DemoError, match="observation shape"):
        D.load(path, obs_size=17)


def test_error_action_size_mismatch(tmp_path):
    path = make_demos([4, 4]).save(tmp_path / "d.npz")
    with pytest.raises(DemoError, match="action_size 6"):
        D.load(path, env=SpecEnv(action_size=6))


@pytest.mark.parametrize("field,value", [("obs", np.nan), ("action", np.inf), ("reward", -np.inf)])
def test_error_nan_or_inf(tmp_path, field, value):
    d = make_demos([4, 5])
    arr = getattr(d, field).copy()
    arr[(6,) + (0,) * (arr.ndim - 1)] = value  # row 6 = episode 1, step 2
    path = write_raw(tmp_path / "d.npz", d, **{field: arr})
    with pytest.raises(DemoError, match=f"{field} contains NaN or inf.*episode 1 step 2"):
        D.load(path)


def test_error_zero_episodes(tmp_path):
    d = make_demos([3])
    empty = {k: getattr(d, k)[:0] for k in D._ARRAY_KEYS}
    meta = {"num_episodes": 0, "num_steps": 0, "episode_lengths": [], "returns": {"all": []}}
    path = write_raw(tmp_path / "d.npz", d, meta=meta, **empty)
    with pytest.raises(DemoError, match="zero episodes"):
        D.load(path)
    with pytest.raises(DemoError, match="zero episodes"):
        Demonstrations.from_episodes([], [], [])


def test_error_episode_shorter_than_segment(tmp_path):
    path = make_demos([6, 2, 8]).save(tmp_path / "d.npz")
    assert D.load(path, segment_length=2).num_episodes == 3
    with pytest.raises(DemoError, match=r"shorter than segment_length=3 \(episode 1 has 2"):
        D.load(path, segment_length=3)


def test_error_actions_out_of_bounds(tmp_path):
    d = make_demos([5, 5])
    path = d.save(tmp_path / "d.npz")
    with pytest.raises(DemoError, match="outside the action bounds"):
        D.load(path, env=SpecEnv(action_low=-0.5, action_high=0.5))
    act = d.action.copy()
    act[3, 1] = 1.5
    path = write_raw(tmp_path / "e.npz", d, action=act)
    with pytest.raises(DemoError, match="1 action values lie outside"):
        D.load(path)  # the file's own bounds, [-1, 1]
    meta = {"action_low": -2.0, "action_high": 2.0}
    assert D.load(write_raw(tmp_path / "f.npz", d, meta=meta, action=act)).num_episodes == 2
    with pytest.raises(DemoError, match="outside the action bounds"):
        D.load(tmp_path / "f.npz", action_low=-1.0, action_high=1.0)  # explicit bounds win


def test_error_discrete_actions(tmp_path):
    d = Demonstrations.from_episodes(
        [np.zeros((4, 2), np.float32)], [np.array([0, 1, 2, 3])], [np.zeros(4)], num_actions=4
    )
    path = d.save(tmp_path / "d.npz")
    env = SpecEnv(observation_size=2, action_size=1)
    env.num_actions = 4
    assert D.load(path, env=env).discrete
    env.num_actions = 6
    with pytest.raises(DemoError, match="4 discrete actions, the env has 6"):
        D.load(path, env=env)
    path = write_raw(tmp_path / "e.npz", d, action=np.array([0, 1, 4, 3], np.int32))
    with pytest.raises(DemoError, match=r"discrete actions must lie in \[0, 4\)"):
        D.load(path)


def test_error_episode_layout(tmp_path):
    d = make_demos([4, 4])
    bad_flags = d.truncated.copy()
    bad_flags[1] = True  # a done flag in the middle of episode 0
    with pytest.raises(DemoError, match="episode 0 has a terminated/truncated flag at step 1"):
        D.load(write_raw(tmp_path / "a.npz", d, truncated=bad_flags))
    bad_steps = d.step.copy()
    bad_steps[5] = 7
    with pytest.raises(DemoError, match="time steps must count"):
        D.load(write_raw(tmp_path / "b.npz", d, step=bad_steps))


# ----------------------------------------------------------------------------------------
# segment sampling
# ----------------------------------------------------------------------------------------

LENGTHS = [5, 3, 7, 4]


def test_segments_never_cross_episode_boundaries():
    d = make_demos(LENGTHS)
    s = segments.make_segment_sampler(d, segment_length=3, batch_size=512)
    seg = s(jax.random.key(0))
    obs = np.asarray(seg.obs)
    assert obs.shape == (512, 3, 3) and seg.action.shape == (512, 3, 2)
    np.testing.assert_array_equal(np.asarray(seg.mask), 1.0)
    ep, t, row = obs[..., 0], obs[..., 1], obs[..., 2].astype(int)
    assert np.all(ep == ep[:, :1])  # one episode per segment
    np.testing.assert_array_equal(np.diff(t, axis=1), 1)  # consecutive steps
    lengths = np.asarray(LENGTHS)[ep[:, 0].astype(int)]
    assert np.all(t[:, -1] <= lengths - 1)  # stays inside the episode
    np.testing.assert_array_equal(np.asarray(seg.action), d.action[row])  # actions align
    idx, _ = s.indices(jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(idx), row)


def test_segment_starts_are_uniform_over_valid_starts():
    d = make_demos(LENGTHS)
    L, B = 3, 22000
    seg = segments.make_segment_sampler(d, L, B)(jax.random.key(1))
    first = np.asarray(seg.obs)[:, 0, :2].astype(int)
    pairs, counts = np.unique(first, axis=0, return_counts=True)
    valid = [(e, t) for e, n in enumerate(LENGTHS) for t in range(n - L + 1)]
    assert [tuple(p) for p in pairs] == valid  # all valid starts, nothing else
    expected = B / len(valid)
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected)), counts


def test_full_episode_mode_masks_past_the_end():
    d = make_demos(LENGTHS)
    s = segments.make_segment_sampler(d, None, batch_size=4000, full_episode=True)
    assert s.segment_length == max(LENGTHS)
    seg = s(jax.random.key(2))
    obs, mask = np.asarray(seg.obs), np.asarray(seg.mask)
    assert mask.dtype == np.float32 and mask.shape == (4000, 7)
    ep = obs[:, 0, 0].astype(int)
    lengths = np.asarray(LENGTHS)[ep]
    np.testing.assert_array_equal(mask, (np.arange(7)[None] < lengths[:, None]).astype(float))
    np.testing.assert_array_equal(obs[:, 0, 1], 0)  # starts at t=0
    on = mask > 0
    np.testing.assert_array_equal(obs[..., 1][on], np.broadcast_to(np.arange(7), on.shape)[on])
    assert np.all((obs[..., 0] == ep[:, None])[on])
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(np.asarray(seg.action)))
    counts = np.bincount(ep, minlength=4)
    assert np.all(np.abs(counts - 1000) < 5 * np.sqrt(1000)), counts  # uniform episodes
    with pytest.raises(DemoError, match="longest episode"):
        segments.make_segment_sampler(d, 3, 4, full_episode=True)


def test_sampler_errors():
    d = make_demos(LENGTHS)
    with pytest.raises(DemoError, match="shorter than segment_length=4"):
        segments.make_segment_sampler(d, 4, 8)
    with pytest.raises(DemoError, match="segment_length is required"):
        segments.make_segment_sampler(d, None, 8)


def test_sampler_is_jittable_pure_and_on_device():
    d = make_demos(LENGTHS)
    s = segments.make_segment_sampler(d, 2, 16)
    assert all(isinstance(v, jax.Array) for v in s.arrays.values())
    k = jax.random.key(3)
    a, b = s(k), jax.jit(s)(k)
    c = jax.jit(s.apply)(s.arrays, k)
    for x, y, z in zip(a, b, c, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        np.testing.assert_array_equal(np.asarray(x), np.asarray(z))
    np.testing.assert_array_equal(np.asarray(s(k).obs), np.asarray(a.obs))  # deterministic
    assert not np.array_equal(np.asarray(s(jax.random.key(4)).obs), np.asarray(a.obs))
    # vmap over keys, as a sweep would
    v = jax.vmap(s)(jax.random.split(k, 3))
    assert v.obs.shape == (3, 16, 2, 3)


@pytest.mark.parametrize("full,restart", [(False, False), (True, False), (False, True)])
def test_frame_stack_matches_naive_reference(full, restart):
    rng = np.random.default_rng(5)
    lengths = [4, 2, 6]
    frames = [rng.integers(1, 256, (n, 6, 5), dtype=np.uint8) for n in lengths]
    # restart: the last episode's stack restarts at its step 3 (a life-loss reset)
    stack_step = [np.arange(4), np.arange(2), np.array([0, 1, 2, 0, 1, 2])] if restart else None
    d = Demonstrations.from_episodes(
        frames,
        [rng.integers(0, 3, n).astype(np.int32) for n in lengths],
        [np.zeros(n) for n in lengths],
        frame_stack=4,
        num_actions=3,
        stack_step=stack_step,
    )
    s = segments.make_segment_sampler(d, None if full else 2, 64, full_episode=full)
    key = jax.random.key(6)
    seg = s(key)
    idx = np.asarray(s.indices(key)[0])
    L = 6 if full else 2
    assert seg.obs.shape == (64, L, 4, 6, 5) and seg.obs.dtype == jnp.uint8
    ref = naive_stack(d.obs, d.stack_steps, idx.reshape(-1), 4).reshape(64, L, 4, 6, 5)
    np.testing.assert_array_equal(np.asarray(seg.obs), ref)
    np.testing.assert_array_equal(np.asarray(seg.action), d.action[idx])
    if restart:
        assert (idx == 9).any()  # the restart row was drawn: its stack holds it alone
        np.testing.assert_array_equal(np.asarray(seg.obs)[idx == 9][0, :3], 0)
    t0 = d.step[idx] == 0  # at an episode's first step, the 3 older frames are zeros
    assert t0.any()
    assert np.all(np.asarray(seg.obs)[t0][:, :3] == 0)
    assert np.all(np.asarray(seg.obs)[t0][:, 3] > 0)


# ----------------------------------------------------------------------------------------
# collection, against a tiny fake vectorised env with the jaxpre.envs.brax interface
# ----------------------------------------------------------------------------------------


@struct.dataclass
class FakeState:
    obs: jax.Array
    first_obs: jax.Array
    steps: jax.Array


@struct.dataclass
class FakeOut:
    next_obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array


@dataclasses.dataclass(frozen=True)
class FakeEnv:
    """obs = [x, y, clock]; x, y += action; clock += 0.1; terminates when clock > 1.5."""

    num_envs: int = 3
    episode_length: int = 12
    name: str = "fake"
    backend: str = "jnp"
    observation_size: int = 3
    action_size: int = 2

    def reset(self, key):
        obs = jax.random.uniform(key, (self.num_envs, 3))
        return FakeState(obs, obs, jnp.zeros(self.num_envs, jnp.int32))

    def step(self, state, action):
        nxt = state.obs + jnp.concatenate([action, jnp.full((self.num_envs, 1), 0.1)], 1)
        steps = state.steps + 1
        term = (nxt[:, 2] > 1.5).astype(jnp.float32)
        trunc = jnp.where(steps >= self.episode_length, 1.0 - term, 0.0)
        done = jnp.maximum(term, trunc) > 0
        out = FakeOut(nxt, action.sum(-1), term, trunc)
        obs = jnp.where(done[:, None], state.first_obs, nxt)
        return FakeState(obs, state.first_obs, jnp.where(done, 0, steps)), out


def fake_policy(obs):
    return 1.5 * jnp.tanh(obs[:, :2] - 0.5)  # exceeds the bounds sometimes: gets clipped


@pytest.mark.parametrize("noise_std", [0.0, 0.3])
def test_collect_with_fake_env(noise_std):
    env = FakeEnv()
    d = C.collect(env, fake_policy, jax.random.key(7), 5, noise_std=noise_std, policy_source="p")
    assert d.num_episodes == 5  # 3 envs: two rounds, first episode of each env
    assert d.metadata["env_id"] == "fake" and d.metadata["policy_source"] == "p"
    assert d.metadata["extra"]["collection"]["noise_std"] == noise_std
    assert np.all(np.abs(d.action) <= 1.0)
    policy_act = np.clip(np.asarray(fake_policy(jnp.asarray(d.obs))), -1, 1)
    if noise_std == 0.0:
        np.testing.assert_allclose(d.action, policy_act, rtol=1e-6, atol=1e-6)
    else:
        inside = np.abs(d.action) < 1.0
        resid = (d.action - policy_act)[inside]
        assert 0.2 < resid.std() < 0.4
    for e, (s, n) in enumerate(zip(d.episode_starts, d.episode_lengths, strict=True)):
        o, a = d.obs[s : s + n], d.action[s : s + n]
        # recorded obs are the pre-step obs: s_{t+1} = s_t + (a_t, 0.1)
        np.testing.assert_allclose(o[1:, :2], o[:-1, :2] + a[:-1], atol=1e-5)
        np.testing.assert_allclose(np.diff(o[:, 2]), 0.1, atol=1e-5)
        clock_end = o[-1, 2] + 0.1
        assert d.terminated[s + n - 1] == (clock_end > 1.5)
        assert d.truncated[s + n - 1] == (not clock_end > 1.5 and n == env.episode_length)
        assert n <= env.episode_length
        np.testing.assert_allclose(d.metadata["returns"]["all"][e], a.sum(), rtol=1e-5)
    assert d.terminated.any() and d.truncated.any()  # both endings occur with this seed
    segments.make_segment_sampler(d, 2, 4)(jax.random.key(0))  # usable as is


def test_collect_real_brax_env(tmp_path):
    """One short real MJX rollout (compiles once; ~30 s on a small CPU)."""
    brax_env = pytest.importorskip("jaxpre.envs.brax")
    env = brax_env.make_env("halfcheetah", backend="mjx", episode_length=20, num_envs=2)
    w = jax.random.normal(jax.random.key(0), (env.observation_size, env.action_size)) * 0.1

    d = C.collect(env, lambda o: jnp.tanh(o @ w), jax.random.key(1), 2, policy_source="linear")
    assert d.obs.shape == (40, env.observation_size) and d.action.shape == (40, env.action_size)
    np.testing.assert_array_equal(d.episode_lengths, [20, 20])  # halfcheetah never terminates
    assert d.truncated[[19, 39]].all() and not d.terminated.any()
    assert d.metadata["env_id"] == "halfcheetah" and d.metadata["backend"] == "mjx"
    np.testing.assert_allclose(
        d.metadata["returns"]["all"], d.reward.reshape(2, 20).sum(1), rtol=1e-5
    )
    e = D.load(d.save(tmp_path / "hc.npz"), env=env, segment_length=10)
    np.testing.assert_array_equal(e.obs, d.obs)


class FakeHostAtari:
    """HostAtari-like env: stacked uint8 frames, oldest first, NEXT_STEP autoreset."""

    class Step(NamedTuple):
        obs: np.ndarray
        reward: np.ndarray
        terminated: np.ndarray
        truncated: np.ndarray

    def __init__(self, num_envs=3, seed=0):
        self.rng = np.random.default_rng(seed)
        self.num_actions = 3
        self.obs = np.zeros((num_envs, 4, 6, 5), np.uint8)
        self.t = np.zeros(num_envs, int)
        self.length = np.zeros(num_envs, int)
        self.pending = np.zeros(num_envs, bool)
        self.first = np.ones(num_envs, bool)
        self.episodes = [[] for _ in range(num_envs)]  # per env: (stacked obs, action)
        self.completed = []  # (env, episode) of finished episodes, in order of finishing
        for i in range(num_envs):
            self._reset(i)

    def _reset(self, i):
        self.obs[i] = 0
        self.obs[i, -1] = self.rng.integers(1, 256, (6, 5))
        self.t[i], self.length[i] = 0, self.rng.integers(2, 7)

    def step(self, actions):
        n = len(actions)
        valid = ~self.pending
        reward, term, trunc = np.zeros(n, np.float32), np.zeros(n, bool), np.zeros(n, bool)
        for i in range(n):
            if self.pending[i]:  # the action is ignored, the env resets
                self._reset(i)
                self.pending[i] = False
                continue
            self.episodes[i].append((self.obs[i].copy(), int(actions[i])))
            self.obs[i] = np.roll(self.obs[i], -1, axis=0)
            self.obs[i, -1] = self.rng.integers(1, 256, (6, 5))
            self.t[i] += 1
            reward[i] = actions[i] + 0.5
            if self.t[i] == self.length[i]:
                term[i], trunc[i] = (True, False) if self.rng.random() < 0.5 else (False, True)
                self.pending[i] = True
                self.completed.append((i, self.episodes[i]))
                self.episodes[i] = []
        self.first = ~valid
        return self.Step(self.obs.copy(), reward, term, trunc), valid


def test_stack_step_is_checked(tmp_path):
    rng = np.random.default_rng(0)
    kw = dict(frame_stack=4, num_actions=3)
    eps = (
        [rng.integers(1, 256, (5, 6, 5), dtype=np.uint8)],
        [np.zeros(5, np.int32)],
        [np.zeros(5)],
    )
    ok = Demonstrations.from_episodes(*eps, stack_step=[np.array([0, 1, 0, 1, 2])], **kw)
    back = D.load(ok.save(tmp_path / "d.npz"))
    np.testing.assert_array_equal(back.stack_step, [0, 1, 0, 1, 2])
    assert (
        D.load(Demonstrations.from_episodes(*eps, **kw).save(tmp_path / "e.npz")).stack_step is None
    )
    for bad in ([1, 2, 3, 4, 5], [0, 1, 3, 4, 5], [0, 1, 2, 3]):
        with pytest.raises(DemoError, match="stack_step"):
            Demonstrations.from_episodes(*eps, stack_step=[np.array(bad)], **kw)
    flat = ([np.zeros((5, 3), np.float32)], [np.zeros((5, 2), np.float32)], [np.zeros(5)])
    with pytest.raises(DemoError, match="frame-stacked"):
        Demonstrations.from_episodes(*flat, stack_step=[np.arange(5)])
    # a second episode whose stack counts on from the first's instead of starting at 0
    two = tuple(x * 2 for x in eps)
    with pytest.raises(DemoError, match="first bad row 5, episode 1"):
        Demonstrations.from_episodes(*two, stack_step=[np.arange(5), np.arange(5, 10)], **kw)


def test_collect_host_atari_rebuilds_the_stacks_the_env_gave():
    env = FakeHostAtari()
    policy = lambda obs: obs.reshape(len(obs), -1).astype(int).sum(1) % 3
    d = C.collect_host(env, policy, 7, policy_source="fake", env_id="fakegame")
    assert d.num_episodes == 7 and d.frame_stack == 4 and d.obs.shape[1:] == (6, 5)
    assert d.metadata["num_actions"] == 3 and d.metadata["backend"] == "ale-py"
    # each env's first episodes (3 envs, 7 episodes: 3, 2, 2), in (episode index, env) order
    per_env = [[e for i, e in env.completed if i == k] for k in range(3)]
    assert min(len(e) for e in per_env) >= 2
    expected = [per_env[k][j] for j in range(3) for k in range(3) if j < (3, 2, 2)[k]]
    np.testing.assert_array_equal(d.episode_lengths, [len(e) for e in expected])
    stacked = np.asarray(
        segments._gather(segments.make_segment_sampler(d, 1, 1).arrays, jnp.arange(d.num_steps), 4)[
            0
        ]
    )
    want_obs = np.concatenate([np.stack([o for o, _ in e]) for e in expected])
    want_act = np.concatenate([[a for _, a in e] for e in expected])
    np.testing.assert_array_equal(stacked, want_obs)
    np.testing.assert_array_equal(d.action, want_act)
    np.testing.assert_allclose(
        d.metadata["returns"]["all"], [sum(a + 0.5 for _, a in e) for e in expected]
    )
    done = d.terminated | d.truncated
    np.testing.assert_array_equal(np.flatnonzero(done), np.cumsum(d.episode_lengths) - 1)


@pytest.mark.parametrize("life_loss_reset", [False, True])
def test_collect_host_real_ale_matches_env_stacks(life_loss_reset, tmp_path):
    """Real ale-py Breakout, one env: the rebuilt stacks equal what the env returned, also
    where the life-loss reset restarts them inside a game (the file's stack_step); the
    stored returns are the games' the env logged."""
    pytest.importorskip("ale_py")
    atari = pytest.importorskip("jaxpre.envs.atari")
    spec = atari.AtariSpec(game="breakout", num_envs=1, episodic_life=life_loss_reset,
                           life_loss_reset=life_loss_reset)  # fmt: skip
    env = atari.HostAtari(spec, seed=0)
    assert np.all(env.obs[:, :3] == 0)  # ale-py at reset: 3 zero frames, oldest first
    seen, acted, real_step = [], [], env.step

    def logged_step(actions):
        obs_before = env.obs.copy()
        out, valid = real_step(actions)
        if valid[0]:
            seen.append(obs_before[0])
            acted.append(int(actions[0]))
        return out, valid

    env.step = logged_step
    rng = np.random.default_rng(0)
    d = C.collect_host(env, lambda o: rng.integers(0, env.num_actions, len(o)), 2)
    games, _ = env.pop_completed()
    env.close()
    d = D.load(d.save(tmp_path / "d.npz"))  # stack_step survives the file
    stacked = segments._gather(
        segments.make_segment_sampler(d, 1, 1).arrays, jnp.arange(d.num_steps), 4
    )[0]
    np.testing.assert_array_equal(np.asarray(stacked), np.stack(seen))
    np.testing.assert_array_equal(d.action, acted)  # one row per valid step: none forced
    np.testing.assert_allclose(d.returns, games[:2])
    restarts = int(((d.stack_steps == 0) & (d.step > 0)).sum())
    assert (d.stack_step is not None) == life_loss_reset
    assert (restarts >= 4) == life_loss_reset  # Breakout: 5 lives a game


def test_collect_host_handed_an_env_after_a_life_loss_waits_for_a_game_start():
    """A HostAtari whose stack restarted after a life-loss reset is mid-game: its first
    stored episode is the next whole game."""
    pytest.importorskip("ale_py")
    atari = pytest.importorskip("jaxpre.envs.atari")
    spec = atari.AtariSpec(game="breakout", num_envs=1, repeat_action_probability=0.0,
                           episodic_life=True, life_loss_reset=True)  # fmt: skip
    env = atari.HostAtari(spec, seed=0)
    rng = np.random.default_rng(0)
    env.step(rng.integers(0, env.num_actions, 1))
    while not (env.first[0] and env.real[0]):  # to the first restart after a life loss
        env.step(rng.integers(0, env.num_actions, 1))
    lives = int(env.lives[0])
    assert 0 < lives < 5
    d = C.collect_host(env, lambda o: rng.integers(0, env.num_actions, len(o)), 1)
    games, lengths = env.pop_completed()
    env.close()
    # the game in progress ended first (logged, not stored); the stored one is the next
    assert len(games) >= 2 and d.num_episodes == 1
    np.testing.assert_allclose(d.returns, games[1:2])
    assert ((d.stack_steps == 0) & (d.step > 0)).sum() == 4  # all 5 lives of a game


def test_collect_host_with_life_loss_terminals_stores_whole_games():
    """episodic_life=True: a life loss is a terminal but not an episode end, so the stored
    episodes are the same whole games as without it (Breakout: 5 lives a game)."""
    pytest.importorskip("ale_py")
    atari = pytest.importorskip("jaxpre.envs.atari")
    spec = atari.AtariSpec(game="breakout", num_envs=1, repeat_action_probability=0.0)
    got = []
    for life in (False, True):
        env = atari.HostAtari(dataclasses.replace(spec, episodic_life=life), seed=0)
        rng = np.random.default_rng(0)
        got.append(C.collect_host(env, lambda o: rng.integers(0, env.num_actions, len(o)), 1))
        env.close()
    plain, life = got
    for f in ("obs", "action", "reward", "terminated", "truncated", "step"):
        np.testing.assert_array_equal(getattr(plain, f), getattr(life, f), f)
    np.testing.assert_array_equal(plain.returns, life.returns)
    assert life.num_episodes == 1 and life.terminated[-1] and life.terminated.sum() == 1


def test_acer_policy_keeps_its_env_settings(tmp_path):
    """A saved ACER policy records the env it was trained in, and loading restores it, so
    `demos atari` records in that env; a file without the settings gets the defaults."""
    from jaxpre.agents import acer
    from jaxpre.drivers import acer as acer_driver
    from jaxpre.errors import UserError

    cfg = acer.ACERConfig(game="breakout", hidden=8, sticky=0.0, episodic_life=True,
                          use_fire_reset=True, noop_max=7, max_episode_frames=400)  # fmt: skip
    params = acer.init(cfg, 4, jax.random.PRNGKey(0)).params
    acer_driver.save_acer_policy(tmp_path / "p", params, cfg, 4, extra={"frames": 3})
    back, _, meta = acer_driver.load_acer_policy(tmp_path / "p")
    for k in acer_driver.ENV_SETTINGS:
        assert getattr(back, k) == getattr(cfg, k), k
    assert back.env_spec == dataclasses.replace(cfg, num_envs=back.num_envs).env_spec
    assert meta["extra"]["frames"] == 3
    policy_json = tmp_path / "p" / "policy.json"
    m = json.loads(policy_json.read_text())
    del m["extra"]["env_settings"]
    policy_json.write_text(json.dumps(m))
    old, _, _ = acer_driver.load_acer_policy(tmp_path / "p")
    assert old.env_spec == acer.ACERConfig(game="breakout", hidden=8).env_spec
    m["extra"]["env_settings"] = {"frameskip": 2}
    policy_json.write_text(json.dumps(m))
    with pytest.raises(UserError, match="unknown env settings"):
        acer_driver.load_acer_policy(tmp_path / "p")


# ----------------------------------------------------------------------------------------
# Minari (optional extra)
# ----------------------------------------------------------------------------------------


def test_minari_missing_gives_install_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "minari", None)  # makes `import minari` fail
    with pytest.raises(ImportError, match=r"pip install 'jaxpre\[minari\]'"):
        M.to_minari(make_demos([3]), "jaxpre/test/demo-v0")
    with pytest.raises(ImportError, match=r"jaxpre\[minari\]"):
        M.from_minari("jaxpre/test/demo-v0")


def test_minari_roundtrip(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    rng = np.random.default_rng(8)
    d = make_demos([4, 6])
    M.to_minari(d, "jaxpre/test/vec-v0")
    e = M.from_minari("jaxpre/test/vec-v0")
    for k in D._ARRAY_KEYS:
        np.testing.assert_array_equal(getattr(e, k), getattr(d, k))
    frames = [rng.integers(0, 256, (n, 84, 84), dtype=np.uint8) for n in (3, 4)]
    a = Demonstrations.from_episodes(
        frames, [np.zeros(n, np.int32) for n in (3, 4)], [np.ones(n) for n in (3, 4)],
        frame_stack=4, num_actions=4,
    )  # fmt: skip
    M.to_minari(a, "jaxpre/test/atari-v0")
    b = M.from_minari("jaxpre/test/atari-v0")
    np.testing.assert_array_equal(b.obs, a.obs)  # lossless: no JPEG
    assert b.obs.dtype == np.uint8 and b.frame_stack == 4
