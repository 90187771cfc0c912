"""Atari environments for ACER: ale-py's vectorised ALE with DeepMind preprocessing.

The five games of the paper (AirRaid, Breakout, Carnival, CrazyClimber, Gopher) are wired
up by name; names are case-, space-, dash- and underscore-insensitive, so ``"CrazyClimber"``,
``"crazy_climber"`` and ``"crazyclimber"`` are the same game. Anything else raises a
``ValueError`` listing the known games.

Preprocessing (all done in C++ by ``ale_py.vector_env.AtariVectorEnv``):

* frameskip 4 with max-pooling over the last two raw frames, 84x84 grayscale, 4 stacked
  frames: observations are ``uint8 [num_envs, 4, 84, 84]`` (channel first, oldest frame
  first). At a reset the three frames before the first one are zeros.
* up to 30 random no-op actions at every reset;
* v5 settings: sticky actions with ``repeat_action_probability=0.25`` and an episode cap of
  108000 raw frames (27000 agent steps), the minimal action set;
* reward clipping to [-1, 1] is for learning only: the env returns raw rewards
  (``reward_clipping=False`` in ALE), :func:`clip_reward` clips them for the learner, and
  :class:`HostAtari` logs true, unclipped episode returns.

Deviations from the DeepMind (Mnih et al. 2015) recipe, on purpose:

* no life-loss terminals (``episodic_life=False``) and no FIRE on reset
  (``use_fire_reset=False``): the Machado et al. (2018) / gymnasium v5 protocol. Both are
  switches on :class:`AtariSpec`. ``episodic_life=True`` is OpenAI baselines'
  ``EpisodicLifeEnv``: a life loss is a terminal for the learner (``terminated``, discount
  0) but the game goes on, and only the game's end resets it. It is built on ALE's
  ``life_loss_info`` (ALE's own ``episodic_life`` resets the whole game at the first life
  loss, so every episode would be one life). A life loss, as ALE counts it, is a step whose
  lives fall and stay above 0 (:func:`life_lost`); in the five games the game ends exactly
  when the lives reach 0 (AirRaid and Carnival have no lives counter, so no life losses).
  One case ALE resets after all: a life loss on the frame the episode cap is reached
  (``terminated``, not ``truncated``, and the episode is over). That reset is seen on the
  next step, whose episode frame number does not grow: the step is then the ignored
  autoreset step, and the game that ended before it is logged there
  (:func:`reset_after_life_loss`). Episode returns and lengths are whole games'.
  ``life_loss_reset=True`` (with ``episodic_life``) adds what OpenAI baselines does after
  a life loss, where its vector env resets the wrappers: ``EpisodicLifeEnv`` steps a no-op,
  ``FireResetEnv`` (games whose action 1 is FIRE) then actions 1 and 2, and the authors'
  runner zeroes the frame stack at every done. Here those steps are forced on the next
  steps of that env (:func:`forced_actions`; the agent's actions there are overridden, and
  the steps are not transitions: ``valid`` False), and the frames before the first
  observation after them are zeroed in every stack until they leave it
  (:func:`mask_stack`), so the agent sees ``[0, 0, 0, f]``, then ``[0, 0, f, f']``, ...
  as under baselines; a life lost during them adds a no-op as there (:class:`ResetMachine`).
  Their rewards count in the game's return (baselines' Monitor sits below the wrappers)
  but not for the learner; they take env steps from the rollout (3 per life lost with FIRE,
  1 without, one more per life lost on FIRE or 2), which baselines' hidden reset does not.
  A game that ends on a forced step (its last life, or the episode cap) is reset by ALE as
  any other, where baselines differs: on the no-op its Monitor refuses the next step, on
  FIRE or 2 it resets the game and steps what is left of 1, 2.
* sticky actions replace the 30 no-op starts as the main source of stochasticity, but the
  no-op starts are kept as well, as the issue asks.

Autoreset (gymnasium 1.x ``NEXT_STEP``, the only mode ALE's ``.xla()`` supports): the step
that ends an episode returns the *final* observation of that episode with
``terminated | truncated`` set; the next call to ``step`` ignores its action, resets that
sub-environment, and returns the reset observation with reward 0 and no done flag. That one
step is not a transition of the MDP (after a life-loss terminal the next step is a real one:
no reset). Every step carries ``valid = not done_prev``; the
learner masks steps with ``valid == 0`` out of every loss and cuts the Retrace trace there,
so no transition spans two episodes. A side benefit: on truncation the final observation is
the observation of the invalid step, so time-limit steps bootstrap from V(s_final) instead
of being treated as terminal. ``discount = 1 - terminated`` (truncation keeps 1).

Two interfaces:

* :class:`HostAtari`: a host loop (numpy in, numpy out), used by default.
* :func:`make_xla_env`: ALE's ``.xla()`` FFI handles, for acting inside a jitted program
  (CPU only; see ``jaxpre.agents.acer`` for the fused iteration and measured speeds).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from jaxpre.errors import ConfigError

GAMES: dict[str, str] = {
    "airraid": "air_raid",
    "breakout": "breakout",
    "carnival": "carnival",
    "crazyclimber": "crazy_climber",
    "gopher": "gopher",
}

OBS_SHAPE = (4, 84, 84)


def rom_name(game: str) -> str:
    """Maps a game name ('Breakout', 'crazy_climber', 'AirRaid', ...) to its ALE ROM name."""
    if not isinstance(game, str):
        raise ConfigError(f"game must be a string, got {type(game).__name__}")
    key = game.lower()
    for suffix in ("noframeskip-v4", "-v5", "-v4"):
        if key.endswith(suffix):
            key = key[: -len(suffix)]
    if key.startswith("ale/"):
        key = key[4:]
    key = key.replace("_", "").replace("-", "").replace(" ", "")
    if key not in GAMES:
        raise ConfigError(
            f"unknown Atari game {game!r}; this project wires up only {sorted(GAMES)} "
            "(case, '_' and '-' are ignored)"
        )
    return GAMES[key]


@dataclasses.dataclass(frozen=True)
class AtariSpec:
    """Static environment settings (defaults: DeepMind preprocessing + v5 protocol)."""

    game: str = "breakout"
    num_envs: int = 16
    repeat_action_probability: float = 0.25
    max_num_frames_per_episode: int = 108_000
    noop_max: int = 30
    frameskip: int = 4
    episodic_life: bool = False
    use_fire_reset: bool = False
    life_loss_reset: bool = False  # baselines' reset after a life loss: see the module doc
    num_threads: int = 0

    def __post_init__(self):
        rom_name(self.game)  # validates early, with the clear error
        if self.num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {self.num_envs}")
        if self.life_loss_reset and not self.episodic_life:
            raise ConfigError(
                "life_loss_reset=True needs episodic_life=True (it acts after life-loss terminals)"
            )


def make_vector_env(spec: AtariSpec):
    """Builds the ale-py ``AtariVectorEnv`` (NEXT_STEP autoreset, raw rewards)."""
    from ale_py.vector_env import AtariVectorEnv, AutoresetMode

    return AtariVectorEnv(
        rom_name(spec.game),
        num_envs=spec.num_envs,
        num_threads=spec.num_threads,
        max_num_frames_per_episode=spec.max_num_frames_per_episode,
        repeat_action_probability=spec.repeat_action_probability,
        full_action_space=False,
        autoreset_mode=AutoresetMode.NEXT_STEP,
        img_height=84,
        img_width=84,
        grayscale=True,
        stack_num=4,
        frameskip=spec.frameskip,
        maxpool=True,
        noop_max=spec.noop_max,
        episodic_life=False,  # ALE's resets the game at a life loss: see the module doc
        life_loss_info=spec.episodic_life,
        reward_clipping=False,
        use_fire_reset=spec.use_fire_reset,
    )


def minimal_action_set(game: str) -> list:
    """``game``'s minimal action set (ale-py ``Action`` values), the env's action order."""
    import ale_py
    from ale_py import roms

    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.loadROM(roms.get_rom_path(rom_name(game)))
    return list(ale.getMinimalActionSet())


def num_actions(game: str) -> int:
    """Size of the minimal action set of ``game``."""
    return len(minimal_action_set(game))


def life_loss_reset_actions(game: str) -> tuple[int, ...]:
    """The actions baselines' wrappers step after a life loss (indices into the minimal
    action set): a no-op (``EpisodicLifeEnv._reset``), then 1 (FIRE) and 2 where the game
    has FIRE (``FireResetEnv._reset``, which asserts that FIRE is action 1 of at least 3)."""
    from ale_py import Action

    acts = minimal_action_set(game)
    if Action.FIRE not in acts:
        return (0,)
    if acts.index(Action.FIRE) != 1 or len(acts) < 3:
        raise ConfigError(
            f"{game}: FIRE is not action 1 of 3 or more; baselines' FireResetEnv refuses it"
        )
    return (0, 1, 2)


class ResetMachine(NamedTuple):
    """The forced steps after a life loss as a small state machine (state 0: none), so that
    a life lost *during* them is handled as baselines' wrappers do: the no-op is
    ``EpisodicLifeEnv._reset`` stepping the env below it, which sees no life loss; FIRE and
    2 go through ``EpisodicLifeEnv._step``, where a life loss is a done on which
    ``FireResetEnv`` resets it again: one more no-op before what was left. So 0, 1, 2
    becomes 0, 1, 0, 2 (a life lost on FIRE) or 0, 1, 2, 0 (on 2)."""

    action: tuple[int, ...]  # the action each state steps (state 0: unused)
    after: tuple[int, ...]  # the state after it
    after_loss: tuple[int, ...]  # the state after it when that step lost a life
    start: int  # the state a life lost on an agent's step starts


def reset_machine(game: str) -> ResetMachine:
    """:class:`ResetMachine` of ``game``'s forced actions (:func:`life_loss_reset_actions`)."""
    seq = life_loss_reset_actions(game)
    states, table, todo = [()], {}, [seq]  # a state: the forced actions still to step
    while todo:
        q = todo.pop(0)
        if q and q not in table:
            tail = q[1:]
            table[q] = (tail, tail if q[0] == 0 else (0, *tail))  # (after, after a life loss)
            states.append(q)
            todo += table[q]
    idx = {q: i for i, q in enumerate(states)}
    return ResetMachine(
        action=tuple(q[0] if q else 0 for q in states),
        after=tuple(idx[table[q][0]] if q else 0 for q in states),
        after_loss=tuple(idx[table[q][1]] if q else 0 for q in states),
        start=idx[seq],
    )


def clip_reward(r):
    """DeepMind reward clipping to [-1, 1] (for learning only). Works on numpy and jax."""
    return r.clip(-1, 1).astype("float32")


def life_lost(terminated, lives, prev_lives):
    """Whether each terminal step lost a life without ending the game (numpy or jax).

    ALE's rule (``PreprocessedEnv::step``): a life is lost when the lives fall and stay
    above 0; with ``life_loss_info`` that step is ``terminated`` and the game goes on. Only
    ``episodic_life=True`` envs have such steps: elsewhere ``terminated`` is the game's end.
    """
    return terminated & (lives < prev_lives) & (lives > 0)


class Book(NamedTuple):
    """Per-env bookkeeping between two vector steps: numpy arrays in :class:`HostAtari`,
    jax arrays in ACER's fused rollout; both step it with :func:`book_step`. All [E]."""

    valid: Any  # bool: the next step is not ALE's autoreset step
    first: Any  # bool: the current obs starts a frame stack (a reset, or a life-loss reset)
    age: Any  # int32: steps since that start (for mask_stack)
    pending: Any  # int32: forced steps still to take (life_loss_reset)
    lives: Any  # int32: lives after the last step (life_lost)
    frame: Any  # int32: ALE's episode frame number after the last step
    continues: Any  # bool: the last step lost a life and the game goes on
    ep_return: Any  # float: the running game's raw return
    ep_length: Any  # int32: the running game's length in steps


class BookStep(NamedTuple):
    """What :func:`book_step` reports of one step. All [E]."""

    valid: Any  # bool: a transition of the learner's MDP (not autoreset, not forced)
    real: Any  # bool: ALE stepped the game (not its autoreset step; forced steps are real)
    logged: Any  # bool: a game ended here (or, reset late, just before this step)
    ep_return: Any  # the ended game's return where ``logged``
    ep_length: Any
    obs: Any  # the observation after the step, masked (mask_stack) under life_loss_reset


def init_book(xp, lives, frame, return_dtype="float32") -> Book:
    """The bookkeeping after a reset of every env (``xp``: numpy or jax.numpy)."""
    lives = xp.asarray(lives).astype("int32")
    zeros = xp.zeros(lives.shape, "int32")
    return Book(
        valid=xp.ones(lives.shape, bool),
        first=xp.ones(lives.shape, bool),
        age=zeros,
        pending=zeros,
        lives=lives,
        frame=xp.asarray(frame).astype("int32"),
        continues=xp.zeros(lives.shape, bool),
        ep_return=xp.zeros(lives.shape, return_dtype),
        ep_length=zeros,
    )


def forced_actions(xp, book: Book, actions, machine: ResetMachine | None):
    """``actions`` with the life-loss reset's forced actions where they are due."""
    if machine is None:
        return actions
    forced = xp.asarray(machine.action, "int32")[book.pending]
    return xp.where(book.pending > 0, forced, actions).astype(actions.dtype)


def mask_stack(xp, obs, age):
    """Zeroes the frames of ``obs`` ([E, K, ...], oldest first) from before the stack's
    start, ``age`` steps ago: frame j survives iff j >= K - 1 - age."""
    k = obs.shape[1]
    keep = xp.arange(k)[None, :] >= (k - 1 - age)[:, None]
    keep = keep.reshape(keep.shape + (1,) * (obs.ndim - 2))
    return xp.where(keep, obs, xp.zeros((), obs.dtype))


def book_step(xp, book: Book, obs, reward, term, trunc, lives, frame, machine=None):
    """One vector step's bookkeeping (see the module doc): the raw step outputs in, the
    new :class:`Book` and a :class:`BookStep` out. ``machine``: the life-loss reset's
    :class:`ResetMachine` (None: no life-loss reset). The same code runs on numpy arrays
    (``xp=numpy``) and inside jit (``xp=jax.numpy``)."""
    lives = lives.astype("int32")
    frame = frame.astype("int32")
    late = reset_after_life_loss(book.continues, frame, book.frame)
    real = book.valid & ~late  # ALE stepped the game (not its autoreset step)
    forced = book.pending > 0
    valid = real & ~forced
    ep_return = book.ep_return + xp.where(real, reward, 0).astype(book.ep_return.dtype)
    ep_length = book.ep_length + real.astype("int32")
    # the game's end (a life loss that leaves lives is a terminal, not an end)
    lost = life_lost(term, lives, book.lives)
    done = (term | trunc) & ~lost
    logged = done | late  # a game that ended here (or, late, before this step)
    zero = xp.zeros_like(book.pending)
    if machine is None:
        pending = zero
    else:
        after = xp.asarray(machine.after, "int32")[book.pending]
        after_loss = xp.asarray(machine.after_loss, "int32")[book.pending]
        pending = xp.where(
            forced, xp.where(lost, after_loss, after), xp.where(lost, machine.start, 0)
        )
        pending = xp.where(done | ~real, zero, pending).astype("int32")
    # the obs starts a stack: the autoreset step's reset obs, or the last forced step's
    first = ~real | (forced & (pending == 0) & ~done)
    age = xp.where(first, zero, book.age + 1)
    if machine is not None:
        obs = mask_stack(xp, obs, age)
    new = Book(
        valid=~done,
        first=first,
        age=age,
        pending=pending,
        lives=lives,
        frame=frame,
        continues=lost,
        ep_return=xp.where(logged, 0, ep_return).astype(ep_return.dtype),
        ep_length=xp.where(logged, 0, ep_length).astype("int32"),
    )
    return new, BookStep(valid, real, logged, ep_return, ep_length, obs)


def reset_after_life_loss(continues, frame, prev_frame):
    """Whether ALE reset a game the last step's life loss had not ended (numpy or jax):
    ``continues`` (that step lost a life and the game was to go on) and the episode frame
    number did not grow, as it does on every real step (it restarts at a reset). It happens
    when the life is lost on the frame the episode cap is reached."""
    return continues & (frame <= prev_frame)


class EnvStep(NamedTuple):
    """What one vectorised step returns; all leading dims are ``[num_envs]``.

    ``obs`` is the observation *after* the step. ``reward`` is raw (unclipped).
    ``done_prev``-style masking is applied by the caller (see module docstring).
    """

    obs: Any  # uint8 [E, 4, 84, 84]
    reward: Any  # float32 [E], raw
    terminated: Any  # bool [E]
    truncated: Any  # bool [E]


class HostAtari:
    """Host-loop wrapper: keeps the NEXT_STEP bookkeeping and the true episode returns.

    ``step(actions)`` returns an :class:`EnvStep` plus ``valid`` (bool [E]): False for the
    autoreset step whose action ALE ignored and for the life-loss reset's forced steps
    (``life_loss_reset``). ``first`` (bool [E]) tells whether the current ``obs`` starts a
    frame stack (the replay needs it to rebuild stacks), ``age`` how many steps ago its stack
    started, ``real`` whether the last step advanced the game (False on the
    autoreset step only). Finished episodes' (games') raw returns and lengths are appended to
    ``completed_returns`` / ``completed_lengths``; read and clear them with
    :meth:`pop_completed`.
    """

    def __init__(self, spec: AtariSpec, seed: int = 0):
        self.spec = spec
        self.env = make_vector_env(spec)
        self.num_actions = int(self.env.single_action_space.n)
        self.reset_machine = reset_machine(spec.game) if spec.life_loss_reset else None
        obs, info = self.env.reset(seed=int(seed))
        self.obs = obs
        self.book = init_book(np, info["lives"], info["episode_frame_number"], "float64")
        self.real = np.ones(spec.num_envs, bool)
        self.completed_returns: list[float] = []
        self.completed_lengths: list[int] = []

    @property
    def valid(self) -> np.ndarray:
        """Whether the next step is not ALE's autoreset step (the game goes on)."""
        return self.book.valid

    @property
    def first(self) -> np.ndarray:
        return self.book.first

    @property
    def age(self) -> np.ndarray:
        return self.book.age

    @property
    def lives(self) -> np.ndarray:
        """Lives after the last step."""
        return self.book.lives

    def step(self, actions: np.ndarray) -> tuple[EnvStep, np.ndarray]:
        actions = forced_actions(np, self.book, np.asarray(actions, np.int32), self.reset_machine)
        obs, r, term, trunc, info = self.env.step(actions)
        r = r.astype(np.float32)
        self.book, out = book_step(
            np,
            self.book,
            obs,
            r,
            term,
            trunc,
            np.asarray(info["lives"]),
            np.asarray(info["episode_frame_number"]),
            self.reset_machine,
        )
        for i in np.flatnonzero(out.logged):
            self.completed_returns.append(float(out.ep_return[i]))
            self.completed_lengths.append(int(out.ep_length[i]))
        self.obs, self.real = out.obs, out.real
        return EnvStep(out.obs, r, term, trunc), out.valid

    def pop_completed(self) -> tuple[list[float], list[int]]:
        out = (self.completed_returns, self.completed_lengths)
        self.completed_returns, self.completed_lengths = [], []
        return out

    def close(self):
        self.env.close()


def make_xla_env(spec: AtariSpec, seed: int = 0):
    """ALE's FFI interface for jitted acting: returns ``(env, handle, obs, info, step_fn)``.

    The env is reset from Python with ``seed`` exactly as :class:`HostAtari` does, so both
    interfaces see the same episodes. ``obs`` is the reset observation, ``info`` the reset's
    ``lives`` and ``episode_frame_number`` (for :func:`life_lost`). ``handle`` is a
    uint8[8] array to thread through the jitted program (the FFI calls have side effects on
    the C++ env; carrying the handle orders them).
    ``step_fn(handle, actions_int32) -> (handle, (obs, reward_int32, term, trunc, info))``,
    with the same NEXT_STEP semantics as :class:`HostAtari`. Keep ``env`` alive while the
    handle is in use.
    """
    env = make_vector_env(spec)
    obs, info = env.reset(seed=int(seed))
    handle, _, step_fn = env.xla()
    return env, handle, obs, info, step_fn
