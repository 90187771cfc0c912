"""Atari env wiring and the ACER uint8 frame replay (CPU, small)."""

import dataclasses
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import numpy as np
import pytest

from jaxpre import acer_replay
from jaxpre.envs import atari


@pytest.mark.parametrize(
    "name,rom",
    [
        ("breakout", "breakout"),
        ("Breakout", "breakout"),
        ("AirRaid", "air_raid"),
        ("airraid", "air_raid"),
        ("air_raid", "air_raid"),
        ("CrazyClimber", "crazy_climber"),
        ("crazyclimber", "crazy_climber"),
        ("Carnival", "carnival"),
        ("gopher", "gopher"),
        ("ALE/Gopher-v5", "gopher"),
        ("GopherNoFrameskip-v4", "gopher"),
    ],
)
def test_game_names(name, rom):
    assert atari.rom_name(name) == rom


@pytest.mark.parametrize("bad", ["pong", "breakout2", "", "ms_pacman"])
def test_unknown_game_is_a_clear_error(bad):
    with pytest.raises(ValueError, match="unknown Atari game"):
        atari.rom_name(bad)
    with pytest.raises(ValueError, match="unknown Atari game"):
        atari.AtariSpec(game=bad)


def test_all_five_roms_load():
    for g in atari.GAMES:
        assert atari.num_actions(g) >= 2
    assert atari.num_actions("breakout") == 4


def _run(spec, steps, seed, policy_seed=0):
    """Runs a random policy; returns per-step records for envs [E]."""
    env = atari.HostAtari(spec, seed=seed)
    rng = np.random.default_rng(policy_seed)
    obs, first, recs = [env.obs.copy()], [env.first.copy()], []
    for _ in range(steps):
        a = rng.integers(0, env.num_actions, size=spec.num_envs).astype(np.int32)
        st, valid = env.step(a)
        recs.append((a, st.reward, st.terminated, st.truncated, valid))
        obs.append(st.obs.copy())
        first.append(env.first.copy())
    returns, _ = env.pop_completed()
    env.close()
    return np.stack(obs, 1), np.stack(first, 1), recs, returns


# Breakout with short episodes: no sticky actions keeps it quick, the 108k cap is lowered
# to force truncations as well as terminations inside ~200 steps.
SPEC = atari.AtariSpec(
    "breakout", num_envs=2, max_num_frames_per_episode=400, num_threads=1, noop_max=30
)
STEPS = 190


@pytest.fixture(scope="module")
def rollout():
    return _run(SPEC, STEPS, seed=3)


def test_env_semantics(rollout):
    obs, first, recs, returns = rollout
    assert obs.dtype == np.uint8 and obs.shape == (2, STEPS + 1, 4, 84, 84)
    valid = np.stack([r[4] for r in recs], 1)
    done = np.stack([r[2] | r[3] for r in recs], 1)
    reward = np.stack([r[1] for r in recs], 1)
    assert done.any(), "expected at least one episode end in the test rollout"
    assert returns, "completed episode returns must be logged"
    # the step after every done is the ignored autoreset step and returns a reset obs
    for e, t in zip(*np.nonzero(done[:, :-1]), strict=True):
        assert not valid[e, t + 1] and first[e, t + 2]
        assert reward[e, t + 1] == 0
        assert (obs[e, t + 2, :3] == 0).all()
    assert valid.sum() == valid.size - done[:, :-1].sum()
    # away from resets, stacks shift by one frame per step
    for e in range(2):
        for t in range(STEPS):
            if not first[e, t + 1]:
                np.testing.assert_array_equal(obs[e, t + 1, :3], obs[e, t, 1:])
    # true (unclipped) return of the first finished episode equals the sum of its rewards
    e, t = next(zip(*np.nonzero(done), strict=True))
    ep_start = max(i for i in range(t + 1) if first[e, i])
    assert returns.count(reward[e, ep_start : t + 1].sum()) >= 1


def test_env_is_deterministic_for_a_seed():
    a = _run(SPEC, 40, seed=7)
    b = _run(SPEC, 40, seed=7)
    np.testing.assert_array_equal(a[0], b[0])


def test_emulator_threads_change_no_frame():
    """ACERConfig.env_threads is a speed setting (a resume may change it: jaxpre.train's
    _SPEED_KEYS): the same frames, rewards and ends at 1 and 2 worker threads."""
    one = _run(dataclasses.replace(SPEC, num_envs=4, num_threads=1), 150, seed=3)
    two = _run(dataclasses.replace(SPEC, num_envs=4, num_threads=2), 150, seed=3)
    for x, y in zip(one, two, strict=True):
        np.testing.assert_array_equal(x, y)


def _run_lives(spec, steps, seed):
    """Like _run, also recording each step's lives (after the step)."""
    env = atari.HostAtari(spec, seed=seed)
    rng = np.random.default_rng(0)
    obs, first, lives, recs = [env.obs.copy()], [env.first.copy()], [env.lives.copy()], []
    for _ in range(steps):
        a = rng.integers(0, env.num_actions, size=spec.num_envs).astype(np.int32)
        st, valid = env.step(a)
        recs.append((st.reward, st.terminated, st.truncated, valid))
        obs.append(st.obs.copy())
        first.append(env.first.copy())
        lives.append(env.lives.copy())
    returns, lengths = env.pop_completed()
    env.close()
    stack = lambda i: np.stack([r[i] for r in recs], 1)
    return dict(obs=np.stack(obs, 1), first=np.stack(first, 1), lives=np.stack(lives, 1),
                reward=stack(0), term=stack(1), trunc=stack(2), valid=stack(3),
                returns=returns, lengths=lengths)  # fmt: skip


def test_episodic_life_ends_lives_not_games():
    """episodic_life=True (the 'authors' preset, baselines' EpisodicLifeEnv): the same game,
    frame for frame, as without it, with a terminal at each life loss and no reset there."""
    spec = atari.AtariSpec(
        "breakout", num_envs=2, repeat_action_probability=0.0, num_threads=1, noop_max=30
    )
    steps = 420  # a random Breakout policy loses its 5 lives in ~300 steps
    plain = _run_lives(spec, steps, seed=5)
    life = _run_lives(dataclasses.replace(spec, episodic_life=True), steps, seed=5)
    for k in ("obs", "first", "lives", "reward", "trunc", "valid"):
        np.testing.assert_array_equal(plain[k], life[k], k)
    assert plain["returns"] == life["returns"] and plain["lengths"] == life["lengths"]
    assert len(plain["returns"]) >= 2  # whole games ended, and were logged once each
    # terminals: the plain env's game ends plus every life loss that leaves lives
    lives_before, lives_after = life["lives"][:, :-1], life["lives"][:, 1:]
    lost = (lives_after < lives_before) & (lives_after > 0)
    np.testing.assert_array_equal(life["term"], plain["term"] | lost)
    assert lost.sum() >= 4 and not (plain["term"] & lost).any()
    # after a life loss the game goes on: the next step is real and its stack continues
    for e, t in zip(*np.nonzero(lost[:, :-1]), strict=True):
        assert life["valid"][e, t + 1] and not life["first"][e, t + 1]
        np.testing.assert_array_equal(life["obs"][e, t + 2, :3], life["obs"][e, t + 1, 1:])
    # a game's end is followed by the reset step, as without episodic_life
    for e, t in zip(*np.nonzero(plain["term"][:, :-1]), strict=True):
        assert life["lives"][e, t + 1] == 0 and not life["valid"][e, t + 1]
    # the first game logged (the earliest end, the lower env first) spans all its lives
    t, e = min((t, e) for e, t in zip(*np.nonzero(plain["term"]), strict=True))
    assert life["returns"][0] == life["reward"][e, : t + 1].sum()
    assert lost[e, : t + 1].sum() == 4  # Breakout: 5 lives, 4 life-loss terminals, then game over


def test_a_life_lost_on_the_cap_frame_ends_the_game():
    """ALE resets after a life loss on the frame the episode cap is reached (terminated, not
    truncated): the next step is then the ignored autoreset step, and the game is logged."""
    spec = atari.AtariSpec("breakout", num_envs=1, repeat_action_probability=0.0,
                           num_threads=1, episodic_life=True)  # fmt: skip
    actions = np.random.default_rng(0).integers(0, 4, size=(300, 1)).astype(np.int32)
    env = atari.HostAtari(spec, seed=2)
    start, rewards = int(env.book.frame[0]), []
    for t, a in enumerate(actions):  # the first life loss: its step and frame count
        st, _ = env.step(a)
        rewards.append(float(st.reward[0]))
        if st.terminated[0]:
            assert env.lives[0] == 4 and env.valid[0]  # a life loss: the game goes on
            lost_at, cap = t, int(env.book.frame[0]) - start  # frames since the no-op starts
            break
    env.close()
    env = atari.HostAtari(dataclasses.replace(spec, max_num_frames_per_episode=cap), seed=2)
    for t in range(lost_at + 1):
        st, valid = env.step(actions[t])
        assert valid[0] and not st.truncated[0]
    assert st.terminated[0] and env.valid[0]  # read as a life loss the game goes on from...
    st, valid = env.step(actions[lost_at + 1])
    assert not valid[0] and env.first[0] and st.reward[0] == 0  # ...but ALE reset it
    assert env.lives[0] == 5 and (st.obs[0, :3] == 0).all()
    returns, lengths = env.pop_completed()
    assert returns == [sum(rewards)] and lengths == [lost_at + 1]
    st, valid = env.step(actions[lost_at + 2])
    assert valid[0] and not env.first[0]  # the new game's first real step
    env.close()
    # recorded as demonstrations, that game ends, terminated, at the life loss
    from jaxpre.demos import collect

    env = atari.HostAtari(dataclasses.replace(spec, max_num_frames_per_episode=cap), seed=2)
    it = iter(actions)
    d = collect.collect_host(env, lambda obs: next(it), 1)
    env.close()
    assert d.episode_lengths.tolist() == [lost_at + 1] and d.returns.tolist() == [sum(rewards)]
    assert d.terminated[-1] and d.terminated.sum() == 1


def test_life_lost_rule():
    term = np.array([True, True, True, False, True])
    lives = np.array([3, 0, 4, 2, 4])
    prev = np.array([4, 1, 4, 3, 0])
    np.testing.assert_array_equal(
        atari.life_lost(term, lives, prev), [True, False, False, False, False]
    )


def _fill(obs, first, recs, capacity, chunk):
    """Adds a recorded rollout to a replay in chunks of ``chunk`` steps."""
    e, tp1 = obs.shape[:2]
    a = np.stack([r[0] for r in recs], 1)
    r = np.stack([r[1] for r in recs], 1)
    disc = 1.0 - np.stack([r[2] for r in recs], 1)
    valid = np.stack([r[4] for r in recs], 1)
    mu = np.random.default_rng(0).dirichlet(np.ones(4), size=a.shape).astype(np.float32)
    rs = acer_replay.init(e, capacity, 4)
    add = jax.jit(acer_replay.add)
    states = []
    for s in range(0, tp1 - 1 - chunk + 1, chunk):
        sl = slice(s, s + chunk)
        rs = add(rs, obs[:, sl, -1], first[:, sl], a[:, sl], r[:, sl], disc[:, sl], valid[:, sl],
                 mu[:, sl])  # fmt: skip
        states.append(rs)
    return rs, states, dict(a=a, r=r, disc=disc, valid=valid, mu=mu)


def test_frame_store_reproduces_stacked_obs_exactly(rollout):
    _check_frame_store(rollout)


def test_frame_store_reproduces_the_stacks_of_the_life_loss_reset():
    """With life_loss_reset the agent's stacks restart inside games (zeros before the frame
    after the forced steps); the store rebuilds them exactly from its first flags."""
    spec = dataclasses.replace(SPEC, max_num_frames_per_episode=4000, episodic_life=True,
                               life_loss_reset=True)  # fmt: skip
    rollout = _run(spec, 300, seed=3)
    obs, first, recs, _ = rollout
    ends = sum(int((r[2] | r[3]).sum()) for r in recs)  # terminals: life losses and game ends
    assert first[:, 1:].sum() >= 4 and ends >= 4  # stacks restarted after life losses
    assert (obs[:, 1:][first[:, 1:]][:, :3] == 0).all()
    _check_frame_store(rollout)


def _check_frame_store(rollout):
    obs, first, recs, _ = rollout
    t_seq, chunk = 20, 10
    capacity = 64  # small, so the store wraps several times
    _, states, ref = _fill(obs, first, recs, capacity, chunk)
    gather = jax.jit(acer_replay.gather, static_argnums=3)
    checked = 0
    for rs in states:
        lo, hi = (int(x) for x in acer_replay._start_range(rs, t_seq))
        if hi < lo:
            assert not acer_replay.can_sample(rs, t_seq)
            continue
        assert acer_replay.can_sample(rs, t_seq)
        for start in {lo, hi, (lo + hi) // 2}:
            starts = np.full(2, start, np.int32)
            b, idx = gather(rs, np.arange(2), starts, t_seq)
            np.testing.assert_array_equal(idx[0], np.arange(start, start + t_seq + 1))
            np.testing.assert_array_equal(np.asarray(b.obs), obs[:, start : start + t_seq + 1])
            st = slice(start, start + t_seq)
            np.testing.assert_array_equal(b.action, ref["a"][:, st])
            np.testing.assert_array_equal(b.valid, ref["valid"][:, st])
            np.testing.assert_array_equal(b.discount, ref["disc"][:, st])
            np.testing.assert_array_equal(b.reward, ref["r"][:, st])
            np.testing.assert_array_equal(b.mu, ref["mu"][:, st])
            checked += 1
    assert checked >= 20
    # a start at or before the reset that opens the data also rebuilds zeros exactly
    assert first[:, 0].all()


def test_replay_sequences_never_cross_an_episode_boundary(rollout):
    obs, first, recs, _ = rollout
    ep_id = np.cumsum(first, axis=1)  # episode id of every observation
    rs, _, _ = _fill(obs, first, recs, capacity=256, chunk=10)
    sample = jax.jit(acer_replay.sample, static_argnums=(2, 3))
    crossings = 0
    for i in range(40):
        b, idx = sample(rs, jax.random.PRNGKey(i), 20, 8)
        # recover the env of each sequence from its actions, then check episode ids
        for j in range(8):
            ids = np.asarray(idx[j])
            envs = [e for e in range(2) if (np.asarray(b.obs[j]) == obs[e, ids]).all()]
            assert envs, "sampled sequence does not match the env data"
            eid = ep_id[envs[0], ids]
            v = np.asarray(b.valid[j]) > 0
            # every valid transition stays inside one episode ...
            assert (eid[:-1][v] == eid[1:][v]).all()
            # ... and every change of episode is on an invalid (masked) step
            crossings += int((eid[:-1] != eid[1:]).sum())
            assert (~v[eid[:-1] != eid[1:]]).all()
    assert crossings > 0, "the test should sample some sequences that contain a reset"


def test_stack_frames_reference():
    rng = np.random.default_rng(1)
    frames = rng.integers(1, 255, size=(9, 2, 2), dtype=np.uint8)
    first = np.zeros(9, bool)
    first[[0, 4, 5]] = True
    out = np.asarray(acer_replay.stack_frames(frames, first))
    for k in range(6):
        t = k + 3
        start = max(i for i in range(t + 1) if first[i]) if first[: t + 1].any() else -99
        for j in range(4):
            src = t - 3 + j
            expect = frames[src] if src >= start else np.zeros((2, 2), np.uint8)
            np.testing.assert_array_equal(out[k, j], expect)


def _baselines_reference(spec, steps, seed, policy_seed=0):
    """A slow, plain reading of baselines' reset after a life loss over the raw ALE env
    (life-loss terminals, no forced steps of its own): per env a queue of forced actions
    (a no-op, then FIRE and 2 for Breakout) after each life loss, one more no-op first where
    FIRE or 2 loses a life (FireResetEnv's done there), and the agent's view of
    the frame stack kept as a list: reset to [0, 0, 0, f] when the forced steps end (the
    runner's zeroing at a done), else shifted by one frame. Returns per-step records."""
    plain = dataclasses.replace(spec, life_loss_reset=False)
    env = atari.make_vector_env(plain)
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(policy_seed)
    n_act = int(env.single_action_space.n)
    queue = [[] for _ in range(spec.num_envs)]
    view = [list(obs[i]) for i in range(spec.num_envs)]
    lives = list(info["lives"])
    autoreset = [False] * spec.num_envs
    ret, out = (
        [0.0] * spec.num_envs,
        dict(obs=[], valid=[], reward=[], returns=[], forced=0, lost_forced=0),
    )
    for _ in range(steps):
        agent = rng.integers(0, n_act, size=spec.num_envs).astype(np.int32)
        taken, forced = agent.copy(), [False] * spec.num_envs
        for i in range(spec.num_envs):
            if queue[i]:
                taken[i], forced[i] = queue[i].pop(0), True
        o, r, term, trunc, info = env.step(taken)
        valid = []
        for i in range(spec.num_envs):
            if autoreset[i]:  # ALE's autoreset step: the reset obs, no transition
                view[i], autoreset[i], queue[i] = list(o[i]), False, []
                lives[i] = info["lives"][i]
                valid.append(False)
                continue
            ret[i] += float(r[i])
            lost = bool(term[i]) and 0 < info["lives"][i] < lives[i]
            lives[i] = info["lives"][i]
            if (term[i] or trunc[i]) and not lost:  # the game ends
                out["returns"].append(ret[i])
                ret[i], autoreset[i], queue[i] = 0.0, True, []
            if lost and not forced[i]:
                queue[i] = list(atari.life_loss_reset_actions(spec.game))
            elif lost and taken[i] != 0:  # FireResetEnv's done on FIRE or 2: a reset no-op
                queue[i].insert(0, 0)
                out["lost_forced"] += 1
            if forced[i] and not queue[i] and not autoreset[i]:
                view[i] = [np.zeros_like(o[i, -1])] * 3 + [o[i, -1]]
            else:
                view[i] = view[i][1:] + [o[i, -1]]
            valid.append(not forced[i])
            out["forced"] += forced[i]
        out["obs"].append(np.stack([np.stack(v) for v in view]))
        out["valid"].append(valid)
        out["reward"].append(r.astype(np.float32))
    env.close()
    return out


def test_life_loss_reset_matches_a_plain_reference():
    """life_loss_reset (the 'authors' preset): after each life loss the env steps a no-op,
    FIRE and 2 in place of the agent's actions, as invalid steps, and the agent's stacks
    restart from the frame after them; games' returns include those steps' rewards."""
    spec = atari.AtariSpec("breakout", num_envs=2, repeat_action_probability=0.0,
                           num_threads=1, episodic_life=True, use_fire_reset=True,
                           life_loss_reset=True)  # fmt: skip
    ref = _baselines_reference(spec, 500, seed=3)
    env = atari.HostAtari(spec, seed=3)
    rng = np.random.default_rng(0)
    restarts = 0
    for t in range(500):
        a = rng.integers(0, env.num_actions, size=spec.num_envs).astype(np.int32)
        st, valid = env.step(a)
        np.testing.assert_array_equal(st.obs, ref["obs"][t], f"step {t}")
        np.testing.assert_array_equal(env.obs, ref["obs"][t])
        np.testing.assert_array_equal(valid, ref["valid"][t], f"step {t}")
        np.testing.assert_array_equal(st.reward, ref["reward"][t])
        restarts += int((env.first & env.real).sum())  # a stack restarted inside a game
    returns, _ = env.pop_completed()
    env.close()
    assert returns == ref["returns"] and len(returns) >= 1  # a game ended in the comparison
    assert ref["forced"] >= 3 * 2 and restarts >= 2  # and life losses were reset


def test_life_loss_reset_settings():
    assert atari.life_loss_reset_actions("breakout") == (0, 1, 2)
    assert atari.life_loss_reset_actions("crazyclimber") == (0,)  # no FIRE: the no-op only
    with pytest.raises(ValueError, match="needs episodic_life"):
        atari.AtariSpec("breakout", life_loss_reset=True)
    from jaxpre.agents import acer

    assert acer.AUTHORS_PRESETS["breakout"][0].env_spec.life_loss_reset
    assert not acer.PRESETS["breakout"][0].env_spec.life_loss_reset


def test_book_step_by_hand_a_life_lost_on_fire():
    """One env, hand-made step outputs: a life lost on an agent's step forces 0, 1, 2; a
    life lost on the FIRE puts a no-op before the 2 (baselines: FireResetEnv's done there
    resets EpisodicLifeEnv, one more no-op); the forced steps are invalid, their rewards
    count in the game's return; the stack restarts after the last of them."""
    m = atari.reset_machine("breakout")
    book = atari.init_book(np, [5], [0], "float64")
    obs = np.ones((1, 4, 1, 1), np.uint8)
    # (lives after the step, terminated, reward); the agent always asks for action 3
    events = [(4, True, 1.0), (4, False, 0.0), (3, True, 0.0), (3, False, 0.0), (3, False, 7.0),
              (3, False, 2.0), (0, True, 0.0)]  # fmt: skip
    taken, valid, first, zeroed = [], [], [], []
    for t, (lives, term, r) in enumerate(events):
        taken.append(int(atari.forced_actions(np, book, np.array([3], np.int32), m)[0]))
        book, out = atari.book_step(
            np, book, obs, np.array([r], np.float32), np.array([term]), np.array([False]),
            np.array([lives]), np.array([4 * (t + 1)]), m,
        )  # fmt: skip
        valid.append(bool(out.valid[0]))
        first.append(bool(book.first[0]))
        zeroed.append(int((out.obs[0] == 0).sum()))
    assert taken == [3, 0, 1, 0, 2, 3, 3]
    assert valid == [True, False, False, False, False, True, True]
    assert first == [False, False, False, False, True, False, False]
    assert zeroed == [2, 1, 0, 0, 3, 2, 1]  # (the first stack's start is the init)
    assert out.logged[0] and out.ep_return[0] == 10.0 and out.ep_length[0] == 7
    assert not book.valid[0] and book.pending[0] == 0  # the game ended: autoreset next


class _Scripted:
    """An env below baselines' wrappers whose step k loses a life iff ``losses[k]``."""

    def __init__(self, losses):
        self.losses, self.k, self.lives, self.actions = losses, 0, 9, []

    def step(self, a):
        self.lives -= bool(self.k < len(self.losses) and self.losses[self.k])
        self.k += 1
        self.actions.append(a)
        return None, 0.0, False, {}


class _EpisodicLife:  # baselines' EpisodicLifeEnv (atari_wrappers.py:50-84), games not ending
    def __init__(self, env):
        self.env, self.lives = env, env.lives

    def step(self, a):
        obs, r, done, info = self.env.step(a)
        done = done or 0 < self.env.lives < self.lives
        self.lives = self.env.lives
        return obs, r, done, info

    def reset(self):
        self.env.step(0)  # not a real done: a no-op on the env below, its losses unseen
        self.lives = self.env.lives


def _fire_reset(env):  # baselines' FireResetEnv._reset (atari_wrappers.py:40-48)
    env.reset()
    if env.step(1)[2]:
        env.reset()
    if env.step(2)[2]:
        env.reset()


def test_reset_machine_steps_what_baselines_wrappers_step():
    """Every pattern of life losses over the forced steps: the machine, driven through
    book_step, steps the actions baselines' wrappers step (0, 1, 2; 0, 1, 0, 2; 0, 1, 2, 0;
    0, 1, 0, 2, 0), and the stack restarts after the last of them."""
    import itertools

    m = atari.reset_machine("breakout")
    seen = set()
    for n in range(7):
        for losses in itertools.product([False, True], repeat=n):
            low = _Scripted(losses)
            _fire_reset(_EpisodicLife(low))
            if len(low.actions) != n:
                continue  # the pattern does not cover exactly the forced steps
            book = atari.init_book(np, [9], [0])
            book = book._replace(pending=np.array([m.start], np.int32))  # a life just lost
            lives, taken = 9, []
            for t in range(n):
                taken.append(int(atari.forced_actions(np, book, np.zeros(1, np.int32), m)[0]))
                lives -= losses[t]
                book, out = atari.book_step(
                    np, book, np.zeros((1, 4, 1, 1), np.uint8), np.zeros(1, np.float32),
                    np.array([losses[t]]), np.array([False]), np.array([lives]),
                    np.array([4 * (t + 1)]), m,
                )  # fmt: skip
                assert not out.valid[0]
            assert taken == low.actions, losses
            assert book.pending[0] == 0 and book.first[0], losses
            seen.add(tuple(taken))
    assert seen == {(0, 1, 2), (0, 1, 0, 2), (0, 1, 2, 0), (0, 1, 0, 2, 0)}


def test_mask_stack_keeps_the_frames_since_the_start():
    obs = np.arange(1, 2 * 4 * 2 + 1, dtype=np.uint8).reshape(2, 4, 2)
    out = atari.mask_stack(np, obs, np.array([0, 2]))
    np.testing.assert_array_equal(out[0], [[0, 0], [0, 0], [0, 0], obs[0, 3]])
    np.testing.assert_array_equal(out[1], [[0, 0], obs[1, 1], obs[1, 2], obs[1, 3]])
    np.testing.assert_array_equal(atari.mask_stack(np, obs, np.array([3, 9])), obs)
