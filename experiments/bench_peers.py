"""`make bench-peers`: jaxpre DDPG against the peers a user would pick instead, side by side.

Per task and env batch, with the same num_envs, replay batch, network sizes, updates per
vectorised env step, replay capacity, episode length and physics model for every system:

* floors: ``floor-env``, the same vmapped env stepping with random actions and nothing else
  (``bench_physics.env_only``); ``floor-update`` and ``floor-update-pretrain``, jaxpre's
  DDPG update (plain, and with the expert loss) on a resident, filled replay buffer and
  nothing else, ``updates_per_step x chunk_iters`` updates in one scan; ``floor-env-rejax``,
  the random stepping through rejax's own env path (gymnax auto-reset over brax's wrappers);
* ``jaxpre-ddpg`` and ``jaxpre-ddpg-pretrain``: jaxpre's training chunk (``DDPG.chunk``,
  jitted as the driver does) without demonstrations, and with them in the pretraining phase
  for the whole budget;
* ``rejax-td3`` (rejax 0.1.3), configured as close to jaxpre's DDPG as it allows
  (``REJAX_DIFFERENCES``), its evaluation off;
* ``brax-sac`` (``brax.training.agents.sac``, ships with brax), its evaluation off;
* ``jaxpre-ddpg-vmap`` and ``rejax-td3-vmap``: ``--seeds`` seeds vmapped
  (``jaxpre.sweep.make_program``, ``jax.vmap(algo.train)``).

Every system runs a fixed budget (``--budget`` simulation steps per seed, rounded up to
whole jaxpre chunks; the peers get the same count): its wall time is listed with the
compile time apart. jaxpre and rejax are compiled ahead of time (``lower().compile()``);
the vmapped jaxpre program runs one warm-up chunk, and its compile time is that chunk's
time less a steady chunk's; Brax SAC compiles inside ``train``, so it runs two equal
epochs and its compile time is the first less the second. Ratios: each row's simulation
steps/s against ``floor-env`` and against the combined floor (env step + its updates, each
measured apart), and jaxpre's against each peer's (same seeds). The jaxpre rows also get a
profile: the iteration's time against the env time and update time measured apart, the
rest (acting, replay writes, fusion) and the host's dispatch time.

Peers are optional (``pip install -e '.[bench]'``): each is imported lazily; a missing one
gives a row with status "not installed" and the reason, an import that fails otherwise a
row with status "error". Every peer env is built by ``jaxpre.envs.brax.make_env`` (the
same MJX model and solver options, ``--physics``) and wrapped as the peer's own factory
wraps a brax env, so ``physics=fast`` reaches the peers too.

Writes results/bench/peers-<card>.json after every row (a cut run keeps its rows) and
prints a table; ``--max-minutes`` starts no new row after that much wall time.

    python experiments/bench_peers.py [--tasks halfcheetah,hopper] [--num-envs 128,1024]
        [--budget 200000] [--seeds 1,32] [--physics brax] [--max-minutes 50]

On a CPU the defaults are 16 envs, a 20,000-step budget and 1 and 4 seeds.

A bare GPU machine (jax+CUDA, flax, optax, orbax, chex, numpy, and the image's absl-py,
scipy, pyyaml, cloudpickle, six, attrs, wrapt, jinja2, matplotlib, seaborn) needs these
wheels (Python 3.12, x86-64), installed with ``pip install --no-deps --target /tmp/site``:
jaxpre and brax: mujoco==3.17.0 mujoco-mjx==3.17.0 brax==0.14.2 gymnasium==1.4.0
farama-notifications==0.0.6 ml-collections==1.1.0 jaxopt==0.8.5 trimesh==5.2.4
glfw==2.11.0 (``shared/device/wheels.sh`` fetches these, with a few more); rejax TD3 adds
rejax==0.1.3 gymnax==0.0.9 distrax==0.1.9 tfp-nightly==0.26.0.dev20261128 dm-tree==0.1.10
decorator==5.3.2 (the modules this script imports, read from ``sys.modules`` after a run;
tfp-nightly's declared gast is not imported on this path); Brax SAC needs nothing more.
These were run with jax 0.10.2 on the CPU; the GPU image's jax (0.11.2 when last read) is
untried with rejax.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import importlib
import importlib.metadata
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from flax import linen as nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_physics import env_only, timed  # noqa: E402

from jaxpre.agents import ddpg, ddpg_config  # noqa: E402
from jaxpre.demos.format import random_demonstrations  # noqa: E402
from jaxpre.envs.brax import make_env  # noqa: E402
from jaxpre.envs.physics import DEFAULT_PHYSICS, model_options  # noqa: E402
from jaxpre.sweep import batch_hyper, make_program, run_keys  # noqa: E402
from jaxpre.train import device_info, git_revision  # noqa: E402

SYSTEMS = ("floor", "jaxpre", "jaxpre-pretrain", "rejax", "sac", "seeds")
PEER_PACKAGES = (
    "jax",
    "jaxlib",
    "flax",
    "optax",
    "chex",
    "brax",
    "mujoco",
    "mujoco-mjx",
    "rejax",
    "gymnax",
    "distrax",
    "tfp-nightly",
)

# What rejax 0.1.3's TD3 cannot be made to match of jaxpre's DDPG (rejax/algos/td3.py)
REJAX_DIFFERENCES = [
    "twin critics: num_critics must be 2 (update_critic unpacks q1, q2), so each critic "
    "update trains two Q networks and takes the min of two targets; jaxpre has one critic",
    "critic input: obs and action concatenated at the first layer (rejax QNetwork); jaxpre's "
    "action enters at the second hidden layer (Lillicrap et al.)",
    "update order: per vectorised env step num_epochs critic updates, then num_epochs actor "
    "updates on the same minibatches (not interleaved); jaxpre fuses critic and actor in "
    "each of its updates_per_step updates",
    "target networks: one Polyak step per train iteration (target_update_freq counts env "
    "steps); set here to polyak = (1 - tau) ** (updates_per_step * policy_delay), jaxpre's "
    "rate per env step; jaxpre moves them after every update",
    "one learning rate and one Adam for actor and critic (set to jaxpre's critic_lr); "
    "jaxpre: actor_lr and critic_lr apart",
    "exploration: Gaussian noise (sigma = jaxpre's noise_sigma) and uniform random actions "
    "until fill_buffer steps; jaxpre: Ornstein-Uhlenbeck noise on the actor from the start",
    "time limits: brax's EpisodeWrapper done is treated as terminal (no bootstrap at the "
    "1000-step limit) and next_obs after a done is the reset obs; jaxpre keeps truncation "
    "apart and stores the true next obs",
    "env path: gymnax's step computes a fresh env.reset in every env at every step (and "
    "selects it where done); jaxpre restarts from cached first states (floor-env-rejax "
    "shows the cost)",
    "no critic L2 weight decay (jaxpre's 'tuned' preset has none either)",
    "networks: rejax fixes (64, 64) with swish in create_agent; here activation='relu' "
    "through actor_kwargs / critic_kwargs, and other sizes by replacing its actor and critic "
    "with its own DeterministicPolicy / QNetwork of those sizes",
]
SAC_DIFFERENCES = [
    "SAC, not DDPG: a stochastic tanh-Gaussian actor, twin critics, a learned entropy "
    "temperature (three Adam updates per gradient step)",
    "one learning rate for actor and critic (set to jaxpre's critic_lr)",
    "replay: brax's UniformSamplingQueue samples batch_size * grad_updates_per_step rows "
    "once per env step; jaxpre samples each update's batch inside the update",
    "evaluation: brax's Evaluator replaced by a no-op while timing (it has no off switch)",
    "brax 0.14.2's SAC calls jax.device_put_replicated, which jax 0.10 removed: the script "
    "supplies its old result (stacked copies, one per device) while SAC runs (row's "
    "jax_shims)",
]


class PeerMissing(Exception):
    """A peer package is not installed."""


def peer_import(module: str):
    """Import a peer's module, or raise ``PeerMissing`` saying which package to install."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise PeerMissing(f"{e} (pip install -e '.[bench]')") from e


def versions() -> dict:
    out = {}
    for p in PEER_PACKAGES:
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = None
    return out


@dataclasses.dataclass(frozen=True)
class Setup:
    """One matched setting, shared by every system of a (task, num_envs) group."""

    task: str
    num_envs: int
    updates_per_step: int
    batch_size: int
    hidden: tuple[int, ...]
    budget: int  # simulation steps per seed asked for
    chunk_iters: int
    buffer_size: int
    learning_starts: int
    episode_length: int
    physics: str

    @property
    def iterations(self) -> int:
        """Vectorised env steps of the budget, rounded up to whole chunks."""
        it = -(-self.budget // self.num_envs)
        return -(-it // self.chunk_iters) * self.chunk_iters

    @property
    def sim_steps(self) -> int:
        return self.iterations * self.num_envs

    @property
    def updates(self) -> int:
        return self.iterations * self.updates_per_step

    @property
    def chunks(self) -> int:
        return self.iterations // self.chunk_iters

    def ddpg_config(self) -> ddpg_config.DDPGConfig:
        return dataclasses.replace(
            ddpg_config.CONFIG_PRESETS["quickstart"],
            env=self.task,
            physics=self.physics,
            num_envs=self.num_envs,
            updates_per_step=self.updates_per_step,
            episode_length=self.episode_length,
            hidden=self.hidden,
            batch_size=self.batch_size,
            buffer_size=self.buffer_size,
            learning_starts=self.learning_starts,
            iterations_per_chunk=self.chunk_iters,
            total_sim_steps=self.sim_steps,
            eval_every_steps=0,  # training alone
        )

    def env(self, num_envs: int | None = None):
        return make_env(
            self.task,
            num_envs=num_envs or self.num_envs,
            episode_length=self.episode_length,
            physics=self.physics,
        )


HYPER = ddpg_config.PRESETS[ddpg_config.DEFAULT_PRESET]


def hyper(pretrain: bool) -> ddpg_config.DDPGHyper:
    return dataclasses.replace(HYPER, pretrain_updates=1e12 if pretrain else 0.0).as_arrays()


def demos_for(env):
    return random_demonstrations(
        env.observation_size,
        env.action_size,
        episodes=4,
        length=100,
        env_id=env.name,
        backend=env.backend,
    )


def rates(s: Setup, wall_s: float, seeds: int = 1, updates: int | None = None) -> dict:
    total_sim = s.sim_steps * seeds
    total_upd = (s.updates if updates is None else updates) * seeds
    return {
        "seeds": seeds,
        "sim_steps": total_sim,
        "updates": total_upd,
        "wall_s": wall_s,
        "sim_steps_per_s": total_sim / wall_s,
        "sim_steps_per_s_per_seed": total_sim / wall_s / seeds,
        "updates_per_s": total_upd / wall_s,
    }


# ------------------------------------------------------------------------------ floors


def floor_env(s: Setup) -> dict:
    r, _ = env_only(s.env(), s.chunk_iters, jax.random.PRNGKey(0))
    return {
        "sim_steps_per_s": r["env_only_sim_steps_per_s"],
        "env_step_ms": r["env_step_ms"],
        "compile_s": r["env_compile_s"],
        "sim_steps_timed": s.num_envs * s.chunk_iters,
    }


def filled(state: ddpg.DDPGState, key) -> ddpg.DDPGState:
    """The state with its replay buffer full of random rows (a resident buffer)."""
    buf = state.buffer
    leaves, tree = jax.tree.flatten(buf.data)
    keys = jax.random.split(key, len(leaves))
    data = [jax.random.normal(k, x.shape, x.dtype) for k, x in zip(keys, leaves, strict=True)]
    return state.replace(
        buffer=buf.replace(
            data=jax.tree.unflatten(tree, data), ptr=jnp.int32(0), size=jnp.int32(buf.capacity)
        )
    )


def floor_update(s: Setup, pretrain: bool) -> dict:
    cfg = s.ddpg_config()
    agent0 = ddpg.make_ddpg(cfg)
    demos = demos_for(agent0.env) if pretrain else None
    agent = ddpg.make_ddpg(cfg, demos) if pretrain else agent0
    arrays = ddpg.demo_arrays(demos, cfg) if pretrain else None
    h = hyper(pretrain)
    n = s.updates_per_step * s.chunk_iters
    state = filled(jax.jit(agent.init)(jax.random.PRNGKey(0), h), jax.random.PRNGKey(1))

    def run(state, h, arrays):
        def one(st, _):
            st, aux = agent.update(st, h, arrays)
            return st, aux["critic_loss"]

        return jax.lax.scan(one, state, None, length=n)

    t = time.perf_counter()
    compiled = jax.jit(run).lower(state, h, arrays).compile()
    compile_s = time.perf_counter() - t
    (state, _), _ = timed(compiled, state, h, arrays)  # warm
    ts = []
    for _ in range(2):
        (state, loss), dt = timed(compiled, state, h, arrays)
        ts.append(dt)
    dt = min(ts)
    return {
        "updates_per_s": n / dt,
        "update_ms": 1e3 * dt / n,
        "compile_s": compile_s,
        "updates_timed": n,
        "final_critic_loss": float(loss[-1]),
    }


# ------------------------------------------------------------------------------ jaxpre


def jaxpre_row(s: Setup, pretrain: bool) -> dict:
    """One run of the budget through jaxpre's chunk, compiled ahead of time, the host
    reading each chunk's metrics as the driver does."""
    cfg = s.ddpg_config()
    agent = ddpg.make_ddpg(cfg)
    arrays = None
    if pretrain:
        demos = demos_for(agent.env)
        agent = ddpg.make_ddpg(cfg, demos)
        arrays = ddpg.demo_arrays(demos, cfg)
    h = hyper(pretrain)
    t = time.perf_counter()
    state = jax.block_until_ready(jax.jit(agent.init)(jax.random.PRNGKey(0), h))
    init_s = time.perf_counter() - t
    t = time.perf_counter()
    chunk = jax.jit(agent.chunk, donate_argnums=0).lower(state, h, arrays).compile()
    compile_s = time.perf_counter() - t
    dispatch = 0.0
    t0 = time.perf_counter()
    for _ in range(s.chunks):
        t = time.perf_counter()
        state, m = chunk(state, h, arrays)
        dispatch += time.perf_counter() - t
        m = jax.device_get(m)
    wall = time.perf_counter() - t0
    assert int(m["sim_steps"]) == s.sim_steps, (int(m["sim_steps"]), s.sim_steps)
    return {
        **rates(s, wall),
        "compile_s": compile_s,
        "init_s": init_s,
        "host_dispatch_s": dispatch,
        "final_critic_loss": float(m["critic_loss"]),
        "pretraining_share": float(m["pretraining"]),
    }


def jaxpre_seeds_row(s: Setup, seeds: int) -> dict:
    """``seeds`` runs vmapped through the sweep's own program: one warm-up chunk, then the
    budget's chunks timed."""
    cfg = s.ddpg_config()
    prog = make_program(cfg, None, seeds)
    h = prog.put(batch_hyper(HYPER, [{"pretrain_updates": 0.0}] * prog.batch))
    k_init, _ = run_keys(range(prog.batch))
    state = jax.block_until_ready(prog.init(prog.put(k_init), h))
    t = time.perf_counter()
    state, m = prog.chunk(state, h, None)
    jax.device_get(m)
    first = time.perf_counter() - t
    t0 = time.perf_counter()
    for _ in range(s.chunks):
        state, m = prog.chunk(state, h, None)
        m = jax.device_get(m)
    wall = time.perf_counter() - t0
    return {
        **rates(s, wall, prog.batch),
        "compile_s": first - wall / s.chunks,
        "compile_note": "warm-up chunk less a steady chunk",
    }


# ------------------------------------------------------------------------------ rejax


def rejax_env(s: Setup):
    """jaxpre's brax env (same model, same solver options) wrapped as rejax's
    ``create_brax`` wraps ``brax.envs.create``'s: EpisodeWrapper, AutoResetWrapper,
    Brax2GymnaxEnv."""
    peer_import("rejax")
    from brax.envs.wrappers import training as bw
    from rejax.compat.brax2gymnax import Brax2GymnaxEnv

    base = s.env().env
    return Brax2GymnaxEnv(bw.AutoResetWrapper(bw.EpisodeWrapper(base, s.episode_length, 1)))


def rejax_algo(s: Setup, policy_delay: int):
    peer_import("rejax")
    from rejax import TD3
    from rejax.networks import DeterministicPolicy, QNetwork

    env = rejax_env(s)
    delay = policy_delay
    algo = TD3.create(
        env=env,
        env_params=env.default_params,
        num_envs=s.num_envs,
        buffer_size=s.buffer_size,
        fill_buffer=s.learning_starts,
        batch_size=s.batch_size,
        num_epochs=s.updates_per_step,
        policy_delay=delay,
        target_noise=0.0,
        target_noise_clip=0.0,
        exploration_noise=HYPER.noise_sigma,
        polyak=(1.0 - HYPER.tau) ** (s.updates_per_step * delay),
        learning_rate=HYPER.critic_lr,
        gamma=HYPER.gamma,
        total_timesteps=s.sim_steps,
        eval_freq=s.sim_steps,  # one eval iteration: the whole budget, then the no-op
        skip_initial_evaluation=True,
        actor_kwargs={"activation": "relu"},
        critic_kwargs={"activation": "relu"},
    )
    algo = algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))
    if tuple(s.hidden) != (64, 64):
        algo = algo.replace(
            actor=DeterministicPolicy(
                algo.actor.action_dim, algo.actor.action_range, tuple(s.hidden), nn.relu
            ),
            critic=QNetwork(hidden_layer_sizes=tuple(s.hidden), activation=nn.relu),
        )
    return algo


def rejax_row(s: Setup, seeds: int | None = None, policy_delay: int = 1) -> dict:
    """One run of ``algo.train`` (``seeds=None``), or ``seeds`` runs of
    ``jax.vmap(algo.train)``, compiled ahead of time."""
    algo = rejax_algo(s, policy_delay)
    train = algo.train if seeds is None else jax.vmap(algo.train)
    key = jax.random.PRNGKey(0)
    keys = key if seeds is None else jax.random.split(key, seeds)
    seeds = seeds or 1
    t = time.perf_counter()
    compiled = jax.jit(train).lower(keys).compile()
    compile_s = time.perf_counter() - t
    (ts, _), wall = timed(compiled, keys)
    # rejax runs ceil(budget / (num_envs * delay)) train iterations of delay env steps each
    steps = int(jnp.max(ts.global_step))
    row = {
        **rates(s, wall, seeds, updates=steps // s.num_envs * s.updates_per_step),
        "compile_s": compile_s,
        "policy_delay": policy_delay,
        "critic_updates_per_env_step": s.updates_per_step,
        "actor_updates_per_env_step": s.updates_per_step / policy_delay,
        "rejax_global_step": steps,
        "networks": {"hidden": list(s.hidden), "activation": "relu"},
    }
    row["sim_steps"] = steps * seeds
    row["sim_steps_per_s"] = row["sim_steps"] / wall
    row["sim_steps_per_s_per_seed"] = steps / wall
    return row


def rejax_env_floor(s: Setup) -> dict:
    """Random stepping through rejax's env path (gymnax's step over brax's wrappers), in
    ``env_only``'s scan."""
    env = rejax_env(s)
    params = env.default_params
    n = s.num_envs

    @dataclasses.dataclass(frozen=True)
    class Batch:  # what env_only reads of a VecEnv
        num_envs: int = n
        action_size: int = env.num_actions

        def reset(self, key):
            _, st = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, n), params)
            return key, st

        def step(self, state, action):
            key, st = state
            key, k = jax.random.split(key)
            step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
            _, st, _, _, _ = step(jax.random.split(k, n), st, action, params)
            return (key, st), None

    r, _ = env_only(Batch(), s.chunk_iters, jax.random.PRNGKey(0))
    return {
        "sim_steps_per_s": r["env_only_sim_steps_per_s"],
        "env_step_ms": r["env_step_ms"],
        "compile_s": r["env_compile_s"],
        "sim_steps_timed": n * s.chunk_iters,
    }


# ------------------------------------------------------------------------------ brax SAC


class _NoEval:
    """Stands in for ``brax.training.acting.Evaluator`` while SAC is timed."""

    def __init__(self, *args, **kwargs):
        pass

    def run_evaluation(self, policy_params, training_metrics, aggregate_episodes=True):
        return dict(training_metrics)


@contextlib.contextmanager
def _patched(obj, name, value):
    """``obj.name = value`` for the block; an attribute that was missing is removed again."""
    missing = object()
    old = obj.__dict__.get(name, missing)
    setattr(obj, name, value)
    try:
        yield
    finally:
        if old is missing:
            delattr(obj, name)
        else:
            setattr(obj, name, old)


def _device_put_replicated(x, devices):
    """``jax.device_put_replicated``'s old result (a leading axis of one copy per device,
    which ``pmap`` places), for brax 0.14.2's SAC on a jax that has removed it (0.10)."""
    return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)


def _jax_shims():
    """The removed jax functions brax's SAC calls, as ``(name, stand-in)`` pairs."""
    try:
        jax.device_put_replicated  # noqa: B018 - raises AttributeError where removed
        return []
    except AttributeError:
        return [("device_put_replicated", _device_put_replicated)]


def sac_row(s: Setup) -> dict:
    import functools

    sac_train = peer_import("brax.training.agents.sac.train")
    sac_networks = peer_import("brax.training.agents.sac.networks")
    epochs = []

    def progress(step, metrics):
        if "training/sps" in metrics:
            epochs.append((int(step), float(metrics["training/sps"])))

    net = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=tuple(s.hidden))
    shims = _jax_shims()
    t = time.perf_counter()
    with contextlib.ExitStack() as stack:
        stack.enter_context(_patched(sac_train.acting, "Evaluator", _NoEval))
        for name, fn in shims:
            stack.enter_context(_patched(jax, name, fn))
        sac_train.train(
            environment=s.env().env,
            num_timesteps=s.sim_steps,
            episode_length=s.episode_length,
            num_envs=s.num_envs,
            num_eval_envs=1,
            learning_rate=HYPER.critic_lr,
            discounting=HYPER.gamma,
            seed=0,
            batch_size=s.batch_size,
            num_evals=3,  # two equal training epochs: the first compiles
            tau=HYPER.tau,
            min_replay_size=s.learning_starts,
            max_replay_size=s.buffer_size,
            grad_updates_per_step=s.updates_per_step,
            network_factory=net,
            progress_fn=progress,
        )
    total = time.perf_counter() - t
    (_, sps1), (step2, sps2) = epochs
    per_epoch = (step2 - epochs[0][0]) if len(epochs) == 2 else step2 / 2
    t1, t2 = per_epoch / sps1, per_epoch / sps2
    wall = 2 * t2  # the budget's training at the steady rate
    iterations = step2 // s.num_envs
    return {
        "seeds": 1,
        "sim_steps": step2,
        "updates": iterations * s.updates_per_step,
        "wall_s": wall,
        "sim_steps_per_s": step2 / wall,
        "sim_steps_per_s_per_seed": step2 / wall,
        "updates_per_s": iterations * s.updates_per_step / wall,
        "compile_s": t1 - t2,
        "compile_note": "first epoch less the second (equal epochs)",
        "train_call_s": total,
        "jax_shims": [name for name, _ in shims],
    }


# ------------------------------------------------------------------------------ ratios


def add_ratios(rows: list[dict]) -> None:
    """Ratios from the measured numbers, per (task, num_envs): each system's simulation
    steps/s per seed against ``floor-env`` (``ratio_to_env_floor``) and against the
    combined floor, an env step plus its updates each at its floor rate
    (``ratio_to_floor``); jaxpre's against each peer's at the same seeds
    (``jaxpre_over_this`` on the peer's row, ``over_peers`` on jaxpre's); and the single
    jaxpre rows' ``profile``. Recomputed from scratch after every row."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["task"], r["num_envs"]), []).append(r)
    derived = (
        "ratio_to_env_floor",
        "ratio_to_floor",
        "combined_floor_sim_steps_per_s",
        "jaxpre_over_this",
        "over_peers",
        "profile",
    )
    for group in groups.values():
        ok = {(label(r), r["seeds"]): r for r in group if r["status"] == "ok"}
        env_f = ok.get(("floor-env", 1))
        for r in group:
            for k in derived:
                r.pop(k, None)
        for r in group:
            if r["status"] != "ok" or r["system"] in ("floor-env", "floor-update"):
                continue
            if r["system"] == "floor-update-pretrain":
                continue
            sps = r.get("sim_steps_per_s_per_seed", r["sim_steps_per_s"])
            if env_f:
                r["ratio_to_env_floor"] = sps / env_f["sim_steps_per_s"]
            if r["system"].startswith("floor"):
                continue
            pre = r["system"] == "jaxpre-ddpg-pretrain"
            upd = ok.get(("floor-update-pretrain" if pre else "floor-update", 1))
            u, n = r["updates_per_step"], r["num_envs"]
            if env_f and upd:
                step_s = 1.0 / env_f["sim_steps_per_s"] + (u / n) / upd["updates_per_s"]
                r["combined_floor_sim_steps_per_s"] = 1.0 / step_s
                r["ratio_to_floor"] = sps * step_s
                if r["system"].startswith("jaxpre") and "host_dispatch_s" in r:
                    it = r["sim_steps"] // n
                    iteration_ms = 1e3 * r["wall_s"] / it
                    env_ms, update_ms = env_f["env_step_ms"], u * upd["update_ms"]
                    r["profile"] = {
                        "iteration_ms": iteration_ms,
                        "env_ms": env_ms,
                        "update_ms": update_ms,
                        "rest_ms": iteration_ms - env_ms - update_ms,
                        "host_dispatch_ms": 1e3 * r["host_dispatch_s"] / it,
                    }
            vmap = r["system"].endswith("-vmap")
            mine = ok.get(("jaxpre-ddpg-vmap" if vmap else "jaxpre-ddpg", r["seeds"]))
            if not r["system"].startswith("jaxpre") and mine:
                ratio = mine["sim_steps_per_s_per_seed"] / sps
                r["jaxpre_over_this"] = ratio
                mine.setdefault("over_peers", {})[label(r)] = ratio


def label(r: dict) -> str:
    return r["system"] + (f" d{r['policy_delay']}" if "policy_delay" in r else "")


# ------------------------------------------------------------------------------ main


def plan(a) -> list[tuple[str, int, dict]]:
    """The rows of one (task, num_envs) group: (system, seeds, extra)."""
    want = set(a.systems.split(","))
    rows = []
    if "floor" in want:
        rows += [("floor-env", 1, {}), ("floor-update", 1, {})]
        if "jaxpre-pretrain" in want:
            rows.append(("floor-update-pretrain", 1, {}))
        if "rejax" in want:
            rows.append(("floor-env-rejax", 1, {}))
    if "jaxpre" in want:
        rows.append(("jaxpre-ddpg", 1, {}))
    if "jaxpre-pretrain" in want:
        rows.append(("jaxpre-ddpg-pretrain", 1, {}))
    if "rejax" in want:
        rows += [("rejax-td3", 1, {"policy_delay": d}) for d in a.rejax_delays]
    if "sac" in want:
        rows.append(("brax-sac", 1, {}))
    if "seeds" in want:
        for n in a.seeds:
            if "jaxpre" in want:
                rows.append(("jaxpre-ddpg-vmap", n, {}))
            if "rejax" in want:
                rows.append(("rejax-td3-vmap", n, {"policy_delay": a.rejax_delays[0]}))
    return rows


def run_one(s: Setup, system: str, seeds: int, extra: dict) -> dict:
    if system == "floor-env":
        return floor_env(s)
    if system == "floor-update":
        return floor_update(s, pretrain=False)
    if system == "floor-update-pretrain":
        return floor_update(s, pretrain=True)
    if system == "floor-env-rejax":
        return rejax_env_floor(s)
    if system == "jaxpre-ddpg":
        return jaxpre_row(s, pretrain=False)
    if system == "jaxpre-ddpg-vmap":
        return jaxpre_seeds_row(s, seeds)
    if system == "jaxpre-ddpg-pretrain":
        return jaxpre_row(s, pretrain=True)
    if system == "rejax-td3":
        return rejax_row(s, None, extra["policy_delay"])
    if system == "rejax-td3-vmap":
        return rejax_row(s, seeds, extra["policy_delay"])
    if system == "brax-sac":
        return sac_row(s)
    raise ValueError(system)


def fmt(x, spec=",.0f"):
    return "-" if x is None else format(x, spec)


HEAD = (
    f"{'task':11s} {'envs':>5s} {'system':22s} {'seeds':>5s} {'sim/s':>10s} "
    f"{'per seed':>9s} {'upd/s':>9s} {'compile':>8s} {'wall':>8s} {'xenv':>6s} "
    f"{'xfloor':>6s} {'jaxpre/':>7s}"
)


def row_line(r: dict) -> str:
    start = f"{r['task']:11s} {r['num_envs']:5d} {label(r):22s} {r['seeds']:5d} "
    if r["status"] != "ok":
        return start + f"{r['status']}: {r.get('reason', '')[:100]}"
    if r["system"] in ("floor-update", "floor-update-pretrain"):
        return (
            start
            + f"{'-':>10s} {'-':>9s} {fmt(r['updates_per_s']):>9s} "
            + (f"{fmt(r['compile_s'], '.1f'):>8s}")
        )
    return start + (
        f"{fmt(r.get('sim_steps_per_s')):>10s} {fmt(r.get('sim_steps_per_s_per_seed')):>9s} "
        f"{fmt(r.get('updates_per_s')):>9s} {fmt(r.get('compile_s'), '.1f'):>8s} "
        f"{fmt(r.get('wall_s'), '.1f'):>8s} {fmt(r.get('ratio_to_env_floor'), '.3f'):>6s} "
        f"{fmt(r.get('ratio_to_floor'), '.2f'):>6s} {fmt(r.get('jaxpre_over_this'), '.2f'):>7s}"
    )


def table(rows: list[dict]) -> str:
    """The rows, then the jaxpre profile: sim/s and per seed are simulation steps/s (all
    seeds, one seed), wall the budget's time without compile, xenv and xfloor the ratios
    to the env floor and the combined floor, jaxpre/ jaxpre's rate over this row's."""
    lines = [HEAD, "-" * len(HEAD)] + [row_line(r) for r in rows]
    prof = [r for r in rows if "profile" in r]
    if prof:
        lines += ["", "jaxpre iteration against env time + update time measured apart (ms):"]
        for r in prof:
            p = r["profile"]
            lines.append(
                f"{r['task']:11s} {r['num_envs']:5d} {r['system']:22s} iteration "
                f"{p['iteration_ms']:8.3f} = env {p['env_ms']:8.3f} + updates "
                f"{p['update_ms']:8.3f} + rest {p['rest_ms']:8.3f} (host dispatch "
                f"{p['host_dispatch_ms']:.3f})"
            )
    return "\n".join(lines)


def ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", default="halfcheetah,hopper")
    p.add_argument("--num-envs", default=None, help="comma-separated (GPU 128,1024; CPU 16)")
    p.add_argument("--updates-per-step", type=int, default=None, help="default num_envs // 2")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--hidden", default="64,64")
    p.add_argument("--budget", type=int, default=None, help="sim steps (GPU 200000, CPU 20000)")
    p.add_argument("--chunk-iters", type=int, default=None, help="iterations per jaxpre chunk")
    p.add_argument("--buffer-size", type=int, default=None, help="default min(budget, 1M)")
    p.add_argument("--learning-starts", type=int, default=64)
    p.add_argument("--episode-length", type=int, default=1000)
    p.add_argument("--physics", default=DEFAULT_PHYSICS, choices=("brax", "fast"))
    p.add_argument("--systems", default=",".join(SYSTEMS), help=",".join(SYSTEMS))
    p.add_argument("--seeds", default=None, help="vmapped seeds (GPU 1,32; CPU 1,4)")
    p.add_argument("--rejax-delays", default="1", help="rejax TD3 policy delays, e.g. 1,2")
    p.add_argument("--max-minutes", type=float, default=None, help="start no row after this")
    p.add_argument("--out", default=None, help="JSON (default results/bench/peers-CARD.json)")
    a = p.parse_args(argv)
    for x in a.systems.split(","):
        if x not in SYSTEMS:
            p.error(f"--systems: unknown {x!r}; choose from {', '.join(SYSTEMS)}")
    dev = device_info()
    cpu = dev["platform"] == "cpu"
    num_envs = ints(a.num_envs or ("16" if cpu else "128,1024"))
    a.seeds = ints(a.seeds or ("1,4" if cpu else "1,32"))
    a.rejax_delays = ints(a.rejax_delays)
    budget = a.budget or (20_000 if cpu else 200_000)
    hidden = tuple(ints(a.hidden))
    card = "cpu" if cpu else dev["kind"].replace(" ", "-")
    out = Path(a.out or f"results/bench/peers-{card}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "device": dev,
        "git_revision": git_revision(),
        "versions": versions(),
        "command": "python experiments/bench_peers.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "settings": {
            "budget_sim_steps": budget,
            "batch_size": a.batch_size,
            "hidden": list(hidden),
            "activation": "relu",
            "physics": a.physics,
            "hyper": dataclasses.asdict(HYPER),
        },
        "differences": {"rejax-td3": REJAX_DIFFERENCES, "brax-sac": SAC_DIFFERENCES},
        "results": [],
    }
    rows = report["results"]
    print(HEAD, flush=True)
    t0 = time.perf_counter()
    for task in a.tasks.split(","):
        for n in num_envs:
            u = a.updates_per_step or max(1, n // 2)
            chunk = a.chunk_iters or min(125 if cpu else 100, -(-budget // n))
            s = Setup(
                task=task,
                num_envs=n,
                updates_per_step=u,
                batch_size=a.batch_size,
                hidden=hidden,
                budget=budget,
                chunk_iters=chunk,
                buffer_size=a.buffer_size or min(max(budget, n), 1_000_000),
                learning_starts=a.learning_starts,
                episode_length=a.episode_length,
                physics=a.physics,
            )
            if not report.get("solver_options", {}).get(task):
                report.setdefault("solver_options", {})[task] = model_options(
                    s.env(1).env.sys.mj_model
                )
            for system, seeds, extra in plan(a):
                row = {
                    "task": task,
                    "num_envs": n,
                    "system": system,
                    "seeds": seeds,
                    "updates_per_step": u,
                    "physics": a.physics,
                    **extra,
                }
                if a.max_minutes is not None and time.perf_counter() - t0 > 60 * a.max_minutes:
                    row.update(status="skipped", reason=f"--max-minutes {a.max_minutes}")
                else:
                    try:
                        row.update(run_one(s, system, seeds, extra), status="ok")
                    except PeerMissing as e:
                        row.update(status="not installed", reason=str(e))
                    except Exception as e:  # noqa: BLE001 - keep the other rows
                        row.update(status="error", reason=f"{type(e).__name__}: {e}")
                rows.append(row)
                add_ratios(rows)
                out.write_text(json.dumps(report, indent=2))
                print(row_line(row), flush=True)
    print()
    print(table(rows))
    print(f"wrote {out}")
    return report


if __name__ == "__main__":
    main()
