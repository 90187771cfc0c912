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
  (:func:`reset_after_life_loss`). Episode returns and lengths are whole games'. What
  baselines does after a life loss is not reproduced: its vector env resets the wrappers,
  which step a no-op, then actions 1 (FIRE) and 2, and the authors' runner zeroes the frame
  stack at every done; here the agent acts from the next frame and the stack runs on.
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
    num_threads: int = 0

    def __post_init__(self):
        rom_name(self.game)  # validates early, with the clear error
        if self.num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {self.num_envs}")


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


def num_actions(game: str) -> int:
    """Size of the minimal action set of ``game``."""
    import ale_py
    from ale_py import roms

    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.loadROM(roms.get_rom_path(rom_name(game)))
    return len(ale.getMinimalActionSet())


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
    autoreset step whose action ALE ignored. ``first`` (bool [E]) tells whether the current
    ``obs`` is a reset observation (the replay needs it to rebuild stacks). Finished
    episodes' (games') raw returns and lengths are appended to ``completed_returns`` /
    ``completed_lengths``; read and clear them with :meth:`pop_completed`.
    """

    def __init__(self, spec: AtariSpec, seed: int = 0):
        self.spec = spec
        self.env = make_vector_env(spec)
        self.num_actions = int(self.env.single_action_space.n)
        obs, info = self.env.reset(seed=int(seed))
        self.obs = obs
        n = spec.num_envs
        self.valid = np.ones(n, bool)  # whether the *next* step is a real transition
        self.first = np.ones(n, bool)  # whether ``self.obs`` is a reset observation
        self.lives = np.asarray(info["lives"]).copy()
        self._frame = np.asarray(info["episode_frame_number"]).copy()
        self._continues = np.zeros(n, bool)  # the last step lost a life; the game goes on
        self.ep_return = np.zeros(n, np.float64)
        self.ep_length = np.zeros(n, np.int64)
        self.completed_returns: list[float] = []
        self.completed_lengths: list[int] = []

    def step(self, actions: np.ndarray) -> tuple[EnvStep, np.ndarray]:
        valid = self.valid
        obs, r, term, trunc, info = self.env.step(np.asarray(actions, np.int32))
        lives = np.asarray(info["lives"])
        frame = np.asarray(info["episode_frame_number"])
        late = reset_after_life_loss(self._continues, frame, self._frame)
        valid = valid & ~late  # an autoreset step after all: its game ended before it
        r = r.astype(np.float32)
        self.ep_return += np.where(valid, r, 0.0)
        self.ep_length += valid
        lost = life_lost(term, lives, self.lives)
        done = (term | trunc) & ~lost  # the game ends: ALE resets it on the next step
        logged = done | late  # a game that ended here (or, late, before this step)
        for i in np.flatnonzero(logged):
            self.completed_returns.append(float(self.ep_return[i]))
            self.completed_lengths.append(int(self.ep_length[i]))
        self.ep_return[logged] = 0.0
        self.ep_length[logged] = 0
        self.valid = ~done
        self.first = ~valid  # the autoreset step returns the reset observation
        self.obs = obs
        self.lives, self._frame, self._continues = lives.copy(), frame.copy(), lost
        return EnvStep(obs, r, term, trunc), valid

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
