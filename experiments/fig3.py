"""The paper's Figure 3: ACER with and without expert pretraining on the five Atari games
(AirRaid, Breakout, Carnival, CrazyClimber, Gopher), one run per game, arm and seed.

    python experiments/fig3.py run  --scale gpu [--games breakout,gopher] [--seeds 3]
    python experiments/fig3.py run  --scale cpu                      # Breakout on a CPU
    python experiments/fig3.py run  --scale gpu --preset authors     # the authors' settings
    python experiments/fig3.py run  --scale gpu-2.5m --jobs 6        # half the frames
    python experiments/fig3.py run  --scale gpu-2.5m --lambda-q 0 --arms pretrained  # ablation
    python experiments/fig3.py ingest /tmp/job/out/fig3 results/fig3-2.5m  # a GPU job's runs
    python experiments/fig3.py plot results/fig3 [results/fig3-cpu]
    python experiments/fig3.py plot-arms breakout results/fig3-2.5m results/fig3-2.5m-lambda_q0
                                   # one game's pretrained arms against one baseline
    python experiments/fig3.py diagnostics results/fig3-2.5m  # the logs while pretraining, after

ACER steps its emulators on the host (ALE), so the runs are not vmapped as Figure 2's are:
each is one ``jaxpre.drivers.acer.train_acer`` call in this process, run in the order seed
0 of every game and arm, then seed 1, ..., so that a run cut short leaves both arms with
the same number of seeds (``--order game``: game by game instead, so that a cut leaves the
games before it whole; a GPU job over several games). Every run checkpoints into
``--work`` (default ``runs/fig3-<scale>``, git-ignored: a checkpoint holds the replay, 16
envs x 5,000 frames of 84 x 84 bytes, 0.56 GB) and, after each call, copies its ``log.csv`` and
``manifest.json`` to ``ROOT/<game>/<arm>-s<seed>/``; a finished run gets a ``done.json``
there and its checkpoint is deleted (``--keep-checkpoints`` keeps it). Running the same
command again skips the finished runs and resumes the others from their checkpoints;
``--max-minutes`` stops after the chunk that crosses the limit (a call runs at least one
chunk; resumable the same way).

Scales (``SCALES``), all the 'paper' ACER preset (16 envs, 20-step rollouts, replay ratio
4, 5,000 frames of replay per env, entropy 0.001, lambda_Q = lambda_pi = 1; README
"Presets"): ``gpu`` 5M frames per run and 3 seeds; ``gpu-2.5m`` half of that (3,515
pretraining updates), for device calls of about 10 minutes; ``cpu`` Breakout only (the
game its CPU policy played), 300k frames, 5 seeds. The paper gives no ACER pretraining
length; all pretrain for the first 36% of the run, the share of the authors' released run
(4M of 11M agent steps, ``jaxpre.agents.acer.AUTHORS``): 7,000 updates (about 1.8M frames)
at ``gpu``, 420 (about 108k frames) at ``cpu``, at 5 updates per 1,280-frame iteration.
``--preset authors`` runs the authors' released settings instead (``jaxpre.agents.acer.
AUTHORS``) for the same share of the run (:func:`pretrain_updates_for`: 5,030 updates at 5M
frames, as their replay waits for 10,000 steps per env) into ``ROOT-authors``; a results
folder holds one preset's runs (a call for another refuses it without ``--force``).
The baseline runs without demonstrations. Demonstrations: ``data/demos/<game>.npz``
(``make demos-atari GAME=...``; the five from 10M-frame GPU experts, session 26), the
``cpu`` scale's ``data/demos/cpu/breakout.npz`` (the CPU policy it ran with); a results
folder holds runs pretrained on one file (a call with another refuses it without ``--force``).

Ablations: ``--lambda-q 0`` (the expert policy term alone) or ``--lambda-pi 0`` (the hinge
alone) sets one expert weight and writes to ``ROOT-lambda_q0`` (and its own work folder);
a folder holds runs of one set of weights. With ``--arms pretrained`` only that arm runs:
copy ``<game>/baseline-s*/`` from the main folder to compare against the same baselines.

A run's curve is its ``log.csv``: per chunk, the mean raw (unclipped) return of the
training episodes that ended in it (a chunk in which none ended carries the run's last
return), against emulator frames. ``plot`` reads only the
copied files (numpy, matplotlib) and writes ``ROOT/fig3.png`` and the tables between
markers in ``docs/RESULTS.md`` (``jaxpre.stats.compare``: final return, AUC, efficiency
factor and the verdict, as for Figure 2).

No tyro: this runs where only jax, flax, optax, ale-py and matplotlib are installed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from jaxpre import report
from jaxpre.plotting import read_table, save_png

GAMES = ("airraid", "breakout", "carnival", "crazyclimber", "gopher")  # acer.PAPER_GAMES
RESULTS_MD = Path("docs/RESULTS.md")
FILES = ("log.csv", "manifest.json")  # what a run leaves in ROOT


@dataclasses.dataclass(frozen=True)
class Scale:
    preset: str  # ACER preset ('paper' or 'authors')
    total_frames: int  # per run
    pretrain_updates: int  # of the pretrained arm
    seeds: int
    games: tuple[str, ...]  # the default --games
    iterations_per_chunk: int  # one log row (one point of the curve) per chunk
    checkpoint_every: int  # chunks between checkpoints
    root: str
    note: str
    demos_dir: str = "data/demos"  # <game>.npz files; the default of --demos-dir
    # the expert terms' weights (ACERHyper.lambda_q, lambda_pi); None: the preset's. An
    # ablation (--lambda-q 0: the policy term alone) sets one.
    lambda_q: float | None = None
    lambda_pi: float | None = None
    # set where --pretrain-updates replaced the scale's rule (pretrain_updates is then this)
    pretrain_set: int | None = None


SCALES = {
    # 1,280 frames per iteration: 3,906 iterations per run, 78 chunks of 50 (64k frames)
    # and a last one of 6, to frame 4,999,680
    "gpu": Scale("paper", 5_000_000, 7_000, 3, GAMES, 50, 5, "results/fig3", "GPU"),
    # half the frames, for device calls of about 10 minutes (a wave of six runs in about
    # 5 minutes): 1,953 iterations, 39 chunks of 50 and a last one of 3
    "gpu-2.5m": Scale(
        "paper", 2_500_000, 3_515, 3, GAMES, 50, 5, "results/fig3-2.5m", "GPU, 2.5M frames"
    ),
    # 24 chunks of up to 10 iterations (12,800 frames) per run
    # its demonstrations: 4 episodes from the CPU-trained Breakout policy it was run with
    "cpu": Scale(
        "paper", 300_000, 420, 5, ("breakout",), 10, 5, "results/fig3-cpu", "CPU", "data/demos/cpu"
    ),
}

PRETRAIN_SHARE = 0.36  # of a run's iterations: the authors' 4M of 11M agent steps


def pretrain_updates_for(config) -> int:
    """The updates made while the first ``PRETRAIN_SHARE`` of ``config``'s iterations last:
    one on-policy update an iteration and ``replay_ratio`` replay updates (their Poisson
    mean) from the iteration ``replay_start`` steps per env are stored. For the 'paper'
    preset, which replays from the start, it gives 7,030 at 5M frames (the scale's 7,000
    rounded) and 420 at 300k; for 'authors', whose replay waits for 10,000 steps per env,
    5,030 at 5M frames."""
    it = round(PRETRAIN_SHARE * config.num_iterations)
    ready = math.ceil(config.replay_start / config.rollout_len)
    return int(round(it + config.replay_ratio * max(0, it - ready)))


def with_preset(scale: Scale, preset: str, total_frames: int | None = None) -> Scale:
    """``scale`` under another ACER preset or frame budget (``--total-frames``): its
    pretraining length recomputed (:func:`pretrain_updates_for`, the same share of the run)
    and, for another preset, its results folder ``ROOT-<preset>``."""
    from jaxpre.agents import acer

    frames = scale.total_frames if total_frames is None else total_frames
    if preset == scale.preset and frames == scale.total_frames:
        return scale
    config, _ = acer.preset(GAMES[1], preset, total_frames=frames)
    root = scale.root if preset == scale.preset else f"{scale.root}-{preset}"
    return dataclasses.replace(
        scale, preset=preset, total_frames=frames,
        pretrain_updates=pretrain_updates_for(config), root=root,
    )  # fmt: skip


ARMS = (
    {"name": "baseline", "label": "ACER", "color": "tab:blue"},
    {"name": "pretrained", "label": "ACER + pretraining", "color": "tab:red"},
)
ARM_NAMES = tuple(a["name"] for a in ARMS)


def arm_label(arm: str, info: dict) -> str:
    """An arm's name in the figure and tables; the pretrained arm's names the expert weights
    an ablation set (``fig3.json``'s scale), e.g. 'ACER + pretraining (lambda_Q 0)'."""
    label = next(a["label"] for a in ARMS if a["name"] == arm)
    sc = info.get("scale", {})
    names = (("lambda_q", "lambda_Q"), ("lambda_pi", "lambda_pi"))
    weights = [f"{name} {sc[k]:g}" for k, name in names if sc.get(k) is not None]
    if sc.get("pretrain_set") is not None:
        weights.append(f"{sc['pretrain_set']:,} updates")
    return f"{label} ({', '.join(weights)})" if arm == "pretrained" and weights else label


def build(game: str, scale: Scale, arm: str, total_frames: int | None = None):
    """``(ACERConfig, ACERHyper)`` of one arm: the scale's preset and length; pretraining
    only in the pretrained arm; the scale's expert weights where it sets them (both arms
    alike, so that either arm's record names them; the baseline has no expert terms)."""
    from jaxpre.agents import acer

    frames = scale.total_frames if total_frames is None else total_frames
    pre = scale.pretrain_updates if arm == "pretrained" else 0
    config, hyper = acer.preset(game, scale.preset, total_frames=frames, pretrain_updates=pre)
    weights = {k: getattr(scale, k) for k in EXPERT_WEIGHTS if getattr(scale, k) is not None}
    return config, dataclasses.replace(hyper, **weights)


EXPERT_WEIGHTS = ("lambda_q", "lambda_pi")  # Scale fields an ablation sets
# what must agree for runs to belong in one results folder (Scale fields, fig3.json "scale")
SAME_RUNS = ("preset", "total_frames", "pretrain_updates", *EXPERT_WEIGHTS)


def _mismatch(ran: dict, now: dict) -> list[tuple[str, object, object]]:
    """``(field, ran's, now's)`` for each :data:`SAME_RUNS` field by which two scale records
    (``fig3.json``'s ``scale``, ``dataclasses.asdict(Scale)``) differ. What a record without
    the field held: the preset and the budget unknown (nothing to hold against), the
    weights the preset's (None; folders from before the ablations)."""
    return [
        (k, ran.get(k), now.get(k))
        for k in SAME_RUNS
        if (k in EXPERT_WEIGHTS or (k in ran and k in now)) and ran.get(k) != now.get(k)
    ]


def _card() -> str:
    import jax

    d = jax.devices()[0]
    return f"{d.device_kind} ({d.platform}, {len(jax.devices())} device(s))"


def _write_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")  # several worker processes may write
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    tmp.replace(path)


def run_name(arm: str, seed: int) -> str:
    return f"{arm}-s{seed}"


def load_game_demos(game: str, demos_dir: Path, config):
    from jaxpre.demos import format as demo_format
    from jaxpre.drivers.acer import check_atari_demos
    from jaxpre.errors import UserError

    path = demos_dir / f"{game}.npz"
    if not path.exists():
        raise UserError(
            f"{path}: no demonstrations for {game}; record them with `make demos-atari "
            f"GAME={game}` (an ACER expert and 10 episodes), or leave {game} out of --games"
        )
    d = demo_format.load(path, segment_length=config.demo_len)
    check_atari_demos(d, config, path)
    return path, d


def run_one(
    scale: Scale,
    root: Path,
    work: Path,
    game: str,
    arm: str,
    seed: int,
    seeds: int,
    total_frames: int | None = None,
    demos_dir: Path | None = None,
    deadline: float | None = None,
    keep_checkpoints: bool = False,
    progress: bool = True,
    config_overrides: dict | None = None,
) -> bool:
    """One run, from the start or from its checkpoint, until it finishes or the chunk that
    crosses ``deadline`` (``time.time()``) ends; copies its log to ``ROOT/<game>/<arm>-s<seed>``.
    True when it finished. ``config_overrides``: ACERConfig fields to replace (tests use
    tiny ones). Runs in this process or in a worker of :func:`run`."""
    from jaxpre.drivers.acer import train_acer

    out = root / game / run_name(arm, seed)
    wd = work / game / run_name(arm, seed)
    demos_dir = Path(scale.demos_dir) if demos_dir is None else Path(demos_dir)
    config, hyper = build(game, scale, arm, total_frames)
    if config_overrides:
        config = dataclasses.replace(config, **config_overrides)
    demo_path, demos = load_game_demos(game, demos_dir, config)
    _write_game_info(root / game, game, scale, config, hyper, demo_path, demos, seeds)
    print(
        f"fig3: {game} {arm} seed {seed}: {config.total_frames:,} frames, "
        f"pretrain_updates {hyper.pretrain_updates:,}, on {_card()}",
        flush=True,
    )
    t0 = time.perf_counter()
    _, rows = train_acer(
        config,
        hyper,
        seed=seed,
        demos=demos if arm == "pretrained" else None,
        run_dir=wd,
        iterations_per_chunk=scale.iterations_per_chunk,
        checkpoint_every=scale.checkpoint_every,
        progress=progress,
        max_wall_s=None if deadline is None else deadline - time.time(),
    )
    out.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        if (wd / name).exists():
            shutil.copy2(wd / name, out / name)
    frames = int(rows[-1]["frames"])
    if frames < config.num_iterations * config.frames_per_iteration:
        print(f"fig3: {game} {arm} seed {seed} stopped at {frames:,} frames", flush=True)
        return False
    _write_json(
        out / "done.json",
        {"frames": frames, "call_wall_s": time.perf_counter() - t0, "card": _card(),
         "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")},
    )  # fmt: skip
    if not keep_checkpoints:
        (wd / "checkpoint.npz").unlink(missing_ok=True)
    print(f"fig3: {game} {arm} seed {seed} finished", flush=True)
    return True


def run(
    scale: Scale,
    root: Path,
    work: Path,
    games=None,
    seeds: int | None = None,
    total_frames: int | None = None,
    demos_dir: Path | None = None,
    max_minutes: float | None = None,
    force: bool = False,
    keep_checkpoints: bool = False,
    progress: bool = True,
    config_overrides: dict | None = None,
    jobs: int = 1,
    arms=ARM_NAMES,
    order: str = "seed",
) -> list[Path]:
    """Every run of ``games`` x ``arms`` x ``seeds`` not finished yet (:func:`run_one` each);
    returns the run folders in ROOT that are finished. ``arms``: a subset of ARM_NAMES (an
    ablation's folder runs the pretrained arm alone and takes the baseline's logs from the
    main folder). ``order``: 'seed' (seed-major: a cut leaves every game with as many seeds)
    or 'game' (game-major: a cut leaves the games before it whole; with ``jobs`` = seeds x
    arms a game is one wave, and a long job over several games keeps every worker busy).

    ``jobs`` > 1 runs that many at once, each in its own process (spawned: JAX does not
    survive a fork), taking the runs in the same order; the emulators of one run use the
    host's cores one batch at a time, so a machine with many cores runs several (measure
    the layout with ``bench_acer.py --processes``). Each process then gets 1/``jobs`` of a
    GPU's memory (``XLA_PYTHON_CLIENT_MEM_FRACTION``, unless it is set) and this one never
    touches the device. A call always starts its first ``jobs`` runs, whatever
    ``max_minutes``; later ones start only before it."""
    games = tuple(scale.games if games is None else games)
    unknown = sorted(set(games) - set(GAMES))
    if unknown:
        raise SystemExit(f"fig3: unknown games {unknown}; the paper's are {', '.join(GAMES)}")
    seeds = scale.seeds if seeds is None else seeds
    arms = tuple(arms)
    if order not in ("seed", "game"):
        raise SystemExit(f"fig3: order must be 'seed' or 'game', got {order!r}")
    if not arms or set(arms) - set(ARM_NAMES):
        raise SystemExit(f"fig3: arms must be some of {', '.join(ARM_NAMES)}, got {arms}")
    if seeds < 1 or jobs < 1:
        raise SystemExit(f"fig3: --seeds and --jobs must be >= 1, got {seeds} and {jobs}")
    demos_dir = Path(scale.demos_dir) if demos_dir is None else Path(demos_dir)
    deadline = None if max_minutes is None else time.time() + 60.0 * max_minutes
    for game in games:  # every missing demonstration file fails before any run starts
        cfg, _ = build(game, scale, "pretrained", total_frames)
        demo_path, demos = load_game_demos(game, demos_dir, cfg)
        info = read_info(root / game)
        ran = info.get("scale", {})
        bad = [] if force or not ran else _mismatch(ran, dataclasses.asdict(scale))
        if bad and bad[0][0] == "preset":
            raise SystemExit(
                f"fig3: {root / game} holds runs of the {ran['preset']!r} preset, this call "
                f"asks for {scale.preset!r}: use another --root, or --force to start over"
            )
        if bad:
            k, was, now = bad[0]
            note = " (None: the preset's)" if k in EXPERT_WEIGHTS else ""
            raise SystemExit(
                f"fig3: {root / game} holds runs with {k} {was}{note}, this call asks "
                f"for {now}: use another --root, or --force to start over"
            )
        if not force and "demo_return" in info:
            now = (int(len(demos.returns)), float(np.mean(demos.returns)))
            was = (int(info.get("demos", {}).get("episodes", -1)), float(info["demo_return"]))
            sha = info.get("demos", {}).get("sha256")  # folders from before session 26: none
            if (
                now[0] != was[0]
                or not np.isclose(now[1], was[1], rtol=1e-6)
                or (sha is not None and sha != _sha256(demo_path))
            ):
                raise SystemExit(
                    f"fig3: {root / game} holds runs pretrained on other demonstrations "
                    f"({was[0]} episodes, return {was[1]:.1f}) than {demo_path} ({now[0]} "
                    f"episodes, return {now[1]:.1f}): use another --root or --demos-dir, or "
                    f"--force to start over"
                )
    if order == "seed":
        queue = [(g, a, s) for s in range(seeds) for g in games for a in arms]
    else:
        queue = [(g, a, s) for g in games for s in range(seeds) for a in arms]
    if force:  # every run of these games, also seeds beyond this call's: they ran before
        for game in games:
            for d in (root / game, work / game):
                for arm in arms:
                    for r in d.glob(f"{arm}-s*"):
                        shutil.rmtree(r, ignore_errors=True)
    finished = [root / g / run_name(a, s) for g, a, s in queue]
    pending = [r for r, d in zip(queue, finished, strict=True) if not (d / "done.json").exists()]
    kw = dict(seeds=seeds, total_frames=total_frames, demos_dir=demos_dir, deadline=deadline,
              keep_checkpoints=keep_checkpoints, config_overrides=config_overrides)  # fmt: skip
    if jobs == 1:
        for i, (game, arm, seed) in enumerate(pending):
            if i > 0 and deadline is not None and time.time() >= deadline:
                print(f"fig3: --max-minutes reached before {game} {arm} seed {seed}")
                break
            if not run_one(scale, root, work, game, arm, seed, progress=progress, **kw):
                break
    else:
        import concurrent.futures
        import multiprocessing

        os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{0.9 / jobs:.3f}")
        here = str(Path(__file__).resolve().parent)
        if __name__ != "__main__" and here not in sys.path:
            sys.path.insert(0, here)  # a spawned worker imports this module by its name
        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
            futures = [
                pool.submit(_run_in_worker, i < jobs, scale, root, work, g, a, s, kw)
                for i, (g, a, s) in enumerate(pending)
            ]
            for f in futures:
                f.result()  # a failed run raises here, after the others
    return [d for d in finished if (d / "done.json").exists()]


def _run_in_worker(first: bool, scale, root, work, game, arm, seed, kw) -> bool:
    if not first and kw["deadline"] is not None and time.time() >= kw["deadline"]:
        return False
    return run_one(scale, root, work, game, arm, seed, progress=False, **kw)


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _write_game_info(d: Path, game, scale, config, hyper, demo_path, demos, seeds) -> None:
    """``ROOT/<game>/fig3.json``: what ``plot`` needs besides the logs (the hyperparameters
    without ``pretrain_updates``, which is the scale's in the pretrained arm, 0 in the other)."""
    info_path = d / "fig3.json"
    info = read_info(d)
    info.update(
        game=game,
        scale=dataclasses.asdict(scale),
        seeds=max(seeds, info.get("seeds", 0)),
        config=dataclasses.asdict(config),
        hyper={k: v for k, v in dataclasses.asdict(hyper).items() if k != "pretrain_updates"},
        frames_per_iteration=config.frames_per_iteration,
        demos={
            "path": str(demo_path),
            "episodes": int(len(demos.returns)),
            "sha256": _sha256(demo_path),
        },  # fmt: skip
        demo_return=float(np.mean(demos.returns)),
        card=info.get("card") or _card(),
        command=info.get("command") or sys.argv,
    )
    _write_json(info_path, info)


# ----------------------------------------------------------------- from a GPU job


def _other_runs(have: dict, new: dict) -> list[str]:
    """How two ``fig3.json`` records' runs differ: :func:`_mismatch` of their scales and
    the demonstrations' hash (where both records have it)."""
    diff = _mismatch(have.get("scale", {}), new.get("scale", {}))
    out = [f"{k} {a} against {b}" for k, a, b in diff]
    sa, sb = have.get("demos", {}).get("sha256"), new.get("demos", {}).get("sha256")
    if sa and sb and sa != sb:
        out.append("other demonstrations")
    return out


def _frames_done(run_dir: Path) -> int:
    rows = read_table(run_dir / "log.csv") if (run_dir / "log.csv").exists() else []
    return int(float(rows[-1]["frames"])) if rows else 0


def ingest(src: Path, dest: Path, games=None) -> dict[str, list[str]]:
    """Copy the finished runs of results folder ``src`` (a GPU job's, untarred) into results
    folder ``dest``, game by game: each ``<arm>-s<seed>/`` with a ``done.json`` that ``dest``
    does not hold finished yet (an unfinished one there is replaced), and ``fig3.json``
    where ``dest`` has none. A game whose runs differ from ``dest``'s (:data:`SAME_RUNS`, the
    demonstrations) is refused before anything is copied, and so is a finished run that
    ``dest`` holds with another ``log.csv``. Unfinished runs stay behind: they cannot
    resume elsewhere, as their checkpoints are not in ``src``; a game without a finished
    run leaves no trace in ``dest``. Returns the run names (``game/arm-sN``) ``copied``,
    ``present`` (the same run already in ``dest``) and ``unfinished`` (with the frames they
    reached), and the games with ``no finished run`` (the runs still in flight keep their
    logs in the job's ``--work`` folder, not in ``src``)."""
    src, dest = Path(src), Path(dest)
    if not src.is_dir():
        raise SystemExit(f"fig3: {src} is not a folder (untar the job's archive first)")
    unknown = sorted(set(games or ()) - set(GAMES))
    if unknown:
        raise SystemExit(f"fig3: unknown games {unknown}; the paper's are {', '.join(GAMES)}")
    games = tuple(g for g in (games or GAMES) if (src / g / "fig3.json").exists())
    if not games:
        raise SystemExit(f"fig3: {src} holds no game folder with a fig3.json")
    plan = []
    for game in games:
        new = json.loads((src / game / "fig3.json").read_text())
        have_path = dest / game / "fig3.json"
        have = json.loads(have_path.read_text()) if have_path.exists() else None
        if have is not None and (bad := _other_runs(have, new)):
            raise SystemExit(
                f"fig3: {dest / game} holds other runs than {src / game}: {'; '.join(bad)}"
            )
        for r in sorted(src.joinpath(game).glob("*-s*")):
            there = dest / game / r.name
            if (r / "done.json").exists() and (there / "done.json").exists():
                if (r / "log.csv").read_bytes() != (there / "log.csv").read_bytes():
                    raise SystemExit(
                        f"fig3: {there} is finished with another log.csv than {r}; "
                        "move one of them aside"
                    )
        plan.append((game, have))
    out = {"copied": [], "present": [], "unfinished": [], "no finished run": []}
    for game, have in plan:
        runs = sorted(src.joinpath(game).glob("*-s*"))
        if not any((r / "done.json").exists() for r in runs):
            out["no finished run"].append(game)  # nothing of it in dest, not even fig3.json
        elif have is None:
            (dest / game).mkdir(parents=True, exist_ok=True)
            shutil.copy2(src / game / "fig3.json", dest / game / "fig3.json")
        for r in runs:
            name, there = f"{game}/{r.name}", dest / game / r.name
            if not (r / "done.json").exists():
                out["unfinished"].append(f"{name} ({_frames_done(r):,} frames)")
            elif (there / "done.json").exists():
                out["present"].append(name)
            else:
                shutil.rmtree(there, ignore_errors=True)
                shutil.copytree(r, there)
                out["copied"].append(name)
    return out


# ------------------------------------------------------------------------ read back


def read_run(run_dir: Path) -> dict | None:
    """One run's curve from its ``log.csv``: ``{"frames", "returns", "pretraining",
    "done"}`` (arrays over chunks; NaN return where no episode ended in a chunk), or None."""
    path = run_dir / "log.csv"
    if not path.exists():
        return None
    rows = read_table(path)
    if not rows:
        return None

    def col(k):
        return np.array([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows])

    run = {
        "frames": col("frames"),
        "returns": col("episode_return"),
        "pretraining": col("pretraining"),
        "done": (run_dir / "done.json").exists(),
    }
    if "episodes" in rows[0]:
        run = fold_short_tail(run, col("episodes"))
    return run


def fold_short_tail(run: dict, episodes: np.ndarray) -> dict:
    """``run`` with a last chunk shorter than half the one before it (the iterations left
    over when a run's frames are not a whole number of chunks: 3 of 50 at 2.5M frames)
    folded into that chunk: one point at the run's last frame whose return is the mean
    over the episodes of both (a chunk of one or two episodes otherwise makes the curve's
    last point, and the final return, a coin toss)."""
    f = run["frames"]
    if f.size < 3 or f[-1] - f[-2] >= 0.5 * (f[-2] - f[-3]):
        return run
    r, e = run["returns"][-2:], np.nan_to_num(episodes[-2:])
    ok = np.isfinite(r) & (e > 0)
    ret = float(np.sum(r[ok] * e[ok]) / np.sum(e[ok])) if ok.any() else np.nan
    span = f[-2:] - f[-3:-1]  # the frames of each of the two chunks
    pre = float(np.sum(run["pretraining"][-2:] * span) / np.sum(span))
    out = {k: (v[:-1].copy() if isinstance(v, np.ndarray) else v) for k, v in run.items()}
    out["frames"][-1], out["returns"][-1], out["pretraining"][-1] = f[-1], ret, pre
    return out


def pretrain_end(run: dict, frames_per_chunk: float) -> float | None:
    """The frame where pretraining ended: inside the first chunk whose mean ``pretraining``
    (the share of its updates with the expert terms) is below 1, at that share of it."""
    p = run["pretraining"]
    if not np.any(p > 0):
        return None
    below = np.flatnonzero(p < 1.0)
    if below.size == 0:
        return None  # still pretraining at the last chunk
    i = int(below[0])
    start = run["frames"][i] - frames_per_chunk
    return float(start + p[i] * frames_per_chunk)


def carry_forward(returns: np.ndarray) -> np.ndarray:
    """A run's returns per chunk with a chunk in which no episode ended (NaN) given the
    last return before it; NaN stays only before the first episode's end. (A chunk of a
    long Atari episode otherwise drops that step from every run of the figure.)"""
    out = np.array(returns, np.float64)
    for i in range(1, out.size):
        if np.isnan(out[i]):
            out[i] = out[i - 1]
    return out


def read_info(game_dir: Path) -> dict:
    """A game folder's ``fig3.json`` (its settings), or {} without one."""
    path = game_dir / "fig3.json"
    return json.loads(path.read_text()) if path.exists() else {}


def _run_dirs(game_dir: Path, arm: str) -> list[Path]:
    """An arm's run folders, by seed."""
    return sorted(game_dir.glob(f"{arm}-s*"), key=lambda p: int(p.name.split("-s")[-1]))


def _kept(runs: dict[str, list]) -> tuple[dict[str, list], dict[str, int]]:
    """``(runs kept, finished runs per arm)``: only the finished ones (``r["done"]``) when
    every arm has at least two, otherwise all."""
    n_done = {a: sum(bool(r["done"]) for r in rs) for a, rs in runs.items()}
    if min(n_done.values()) >= 2:
        runs = {a: [r for r in rs if r["done"]] for a, rs in runs.items()}
    return runs, n_done


def load_game(game_dir: Path) -> dict | None:
    """``{"info", "steps", "curves": {arm: [S, E]}, "complete", "n_done", "pretrain_end"}``
    of a game folder, or None without runs. A run is kept when every arm has at least two
    finished runs and it is finished; otherwise every run is kept. A run's chunk without an
    ended episode carries its last return (``carry_forward``); the steps are those where
    every kept run has a return (all but the chunks before a run's first episode)."""
    if not game_dir.is_dir():
        return None
    info = read_info(game_dir)
    runs = {a: [r for d in _run_dirs(game_dir, a) if (r := read_run(d)) is not None]
            for a in ARM_NAMES}  # fmt: skip
    if not all(runs.values()):
        return None
    runs, n_done = _kept(runs)
    grid = sorted(set.intersection(*(set(r["frames"]) for rs in runs.values() for r in rs)))
    steps = np.array(grid, np.float64)

    def on_grid(r):
        col = {f: i for i, f in enumerate(r["frames"])}
        return carry_forward(r["returns"][[col[s] for s in grid]])

    curves = {a: np.stack([on_grid(r) for r in rs]) for a, rs in runs.items()}
    ok = np.all([np.isfinite(c).all(axis=0) for c in curves.values()], axis=0)
    if not ok.any():
        return None
    per_chunk = info.get("frames_per_iteration", 0) * info.get("scale", {}).get(
        "iterations_per_chunk", 0
    )
    ends = [pretrain_end(r, per_chunk) for r in runs["pretrained"]] if per_chunk else []
    ends = [e for e in ends if e is not None]
    return {
        "info": info,
        "steps": steps[ok],
        "curves": {a: c[:, ok] for a, c in curves.items()},
        "complete": all(r["done"] for rs in runs.values() for r in rs)
        and all(len(rs) >= info.get("seeds", 0) for rs in runs.values()),
        "n_done": n_done,
        "pretrain_end": float(np.mean(ends)) if ends else None,
    }


# ----------------------------------------------------------------------------- text

STATS_NOTE = report.STATS_NOTE.format(unit="emulator frames").replace(
    "mean of its evaluations", "mean of its per-chunk training returns"
)


def _settings_line(data: dict) -> str:
    info, cfg, hp = data["info"], data["info"].get("config", {}), data["info"].get("hyper", {})
    sc = info.get("scale", {})
    last = int(data["steps"][-1]) if data["steps"].size else 0
    end = data["pretrain_end"]
    n = {a: len(c) for a, c in data["curves"].items()}
    done = "" if data["complete"] else " **Partial: runs cut short or still to run.**"
    episodes = info.get("demos", {}).get("episodes", "?")
    if not sc:  # a folder put together by hand, without its fig3.json
        return (
            f"Settings not recorded (no `fig3.json` in the game's folder); {n['baseline']} and "
            f"{n['pretrained']} seeds ({data['n_done']['baseline']} and "
            f"{data['n_done']['pretrained']} finished); curves up to {last:,} frames.{done}"
        )
    return (
        f"{sc.get('preset', '?')} preset: {cfg.get('num_envs', '?')} envs, "
        f"{cfg.get('rollout_len', '?')}-step rollouts, replay ratio {cfg.get('replay_ratio', '?')}"
        f", {cfg.get('replay_frames_per_env', 0):,} frames of replay per env, entropy "
        f"{hp.get('entropy_cost', float('nan')):g}, lambda_Q {hp.get('lambda_q', float('nan')):g}"
        f", lambda_pi {hp.get('lambda_pi', float('nan')):g}, trust region on "
        f"{cfg.get('trust_region_on', '?')}; pretraining {sc.get('pretrain_updates', 0):,}"
        f" updates (ended near frame {report.fmt(end)}); {n['baseline']} and "
        f"{n['pretrained']} seeds ({data['n_done']['baseline']} and "
        f"{data['n_done']['pretrained']} finished); curves up to {last:,} of "
        f"{cfg.get('total_frames', sc.get('total_frames', 0)):,} frames; the training "
        f"episodes' raw return per chunk of "
        f"{sc.get('iterations_per_chunk', '?')} iterations; demonstrations' mean return "
        f"{info.get('demo_return', float('nan')):,.1f} ({episodes} episodes); device: "
        f"{info.get('card', '?')}.{done}"
    )


def tables_markdown(root: Path, games=GAMES) -> str:
    from jaxpre import stats

    lines = [
        f"Figure: [`{root}/fig3.png`](../{root}/fig3.png); curves: "
        f"`{root}/<game>/<arm>-s<seed>/log.csv`.",
        "",
    ]
    summary = []
    for game in games:
        data = load_game(root / game)
        lines += [f"### {game}", ""]
        if data is None:
            lines += ["Not yet run.", ""]
            summary.append(f"| {game} | not yet run | not yet run | not yet run |")
            continue
        row = stats.compare(data["steps"], data["curves"]["baseline"], data["curves"]["pretrained"])
        pre_at = report.fmt(row["pre_steps"]) if math.isfinite(row["pre_steps"]) else "never"
        claim = report.claim_sentence(row, agent="ACER")
        lines += [
            _settings_line(data),
            "",
            "| arm | seeds | final return [95% CI] | AUC [95% CI] | runs reaching the target |",
            "|---|---|---|---|---|",
        ]
        for arm, key in (("baseline", "base"), ("pretrained", "pre")):
            label = arm_label(arm, data["info"])
            lines.append(
                f"| {label} | {row[f'n_{key}']} | {report.row_ci(row, f'{key}_final', 1)} | "
                f"{report.row_ci(row, f'{key}_auc', 1)} | {row[f'{key}_reached_frac']:.0%} |"
            )
        lines += [
            "",
            f"- efficiency factor: {report.factor(row)}; target {report.fmt(row['target'], 1)}, "
            f"reached by the baseline's mean at {report.fmt(row['base_steps'])} frames and by "
            f"the pretrained mean at {pre_at}",
            f"- final return, pretrained - baseline: {report.row_ci(row, 'diff_final', 1)}; "
            f"AUC: {report.row_ci(row, 'diff_auc', 1)}",
            f"- the paper's claim: {claim}",
            "",
        ]
        summary.append(
            f"| {game} | {report.factor(row)} | {report.row_ci(row, 'diff_final', 1)} | "
            f"{report.verdict(row)} |"
        )
    lines += [
        "Summary:",
        "",
        "| game | efficiency factor [95% CI] | final return difference [95% CI] | "
        "the paper's claim |",
        "|---|---|---|---|",
        *summary,
        "",
        *textwrap.wrap(STATS_NOTE, 92),
    ]
    return "\n".join(lines) + "\n"


def write_results_md(root: Path, path: Path = RESULTS_MD, games=GAMES) -> None:
    title = {
        "results/fig3": "Figure 3 at 5M frames (GPU, `make fig3`)",
        "results/fig3-2.5m": "Figure 3 at 2.5M frames (GPU, `make fig3 FIG3_SCALE=gpu-2.5m`)",
        "results/fig3-2.5m-lambda_q0": "Figure 3 at 2.5M frames, the policy term alone "
        "(lambda_Q = 0, `results/fig3-2.5m-lambda_q0`)",
        "results/fig3-2.5m-lambda_pi0": "Figure 3 at 2.5M frames, the critic hinge alone "
        "(lambda_pi = 0, `results/fig3-2.5m-lambda_pi0`)",
        "results/fig3-pre3515": "Figure 3 at 5M frames, the 2.5M scale's 3,515 pretraining "
        "updates (`results/fig3-pre3515`)",
        "results/fig3-cpu": "Figure 3, CPU version, 300k frames (`make fig3-cpu`)",
    }.get(str(root), f"Figure 3: `{root}`")
    begin, end = f"<!-- BEGIN fig3 {root} -->", f"<!-- END fig3 {root} -->"
    text = "\n".join([begin, f"## {title}", "", tables_markdown(root, games), end])
    report.replace_block(path, begin, end, text, "# Results\n")


DIAGNOSTICS = ("grad_norm", "kl_avg", "entropy", "expert_hinge")


def _logs(game_dir: Path) -> dict[str, list[dict]]:
    """Per arm, the runs ``load_game`` keeps (:func:`_kept`), each its log's columns as
    arrays over chunks, and ``done``."""
    runs: dict[str, list] = {}
    for arm in ARM_NAMES:
        runs[arm] = []
        for d in _run_dirs(game_dir, arm):
            rows = read_table(d / "log.csv") if (d / "log.csv").exists() else []
            if rows:
                cols = {k: np.array([float(r.get(k) or "nan") for r in rows])
                        for k in ("frames", "pretraining", *DIAGNOSTICS)}  # fmt: skip
                runs[arm].append({**cols, "done": (d / "done.json").exists()})
    return _kept(runs)[0]


def diagnostics(game_dir: Path) -> dict | None:
    """What the learner's logs say while the expert terms are on and after: per arm, the
    chunk medians (and ranges) of ``DIAGNOSTICS`` over every run, in two spans set by the
    pretrained arm: to the last chunk that every pretrained run spends wholly pretraining
    (``during``), and from the first chunk in which none pretrains any more (``after``;
    the chunks between, where runs stop, are in neither). None without pretrained runs
    that pretrained, or a game folder of neither arm."""
    logs = _logs(game_dir)
    pre = [r for r in logs["pretrained"] if np.any(r["pretraining"] > 0)]
    if not pre or not logs["baseline"]:
        return None

    def last_whole(r):  # the last frame of a chunk at pretraining 1 (they come first)
        whole = r["pretraining"] >= 1.0
        return r["frames"][whole][-1] if whole.any() else -np.inf

    def first_none(r):  # the first frame from which the run never pretrains again
        on = np.flatnonzero(r["pretraining"] > 0)
        return r["frames"][on[-1] + 1] if on[-1] + 1 < r["frames"].size else np.inf

    during = float(min(last_whole(r) for r in pre))
    after = float(max(first_none(r) for r in pre))
    out = {"during_until": during, "after_from": after, "info": read_info(game_dir), "arms": {}}
    for arm, runs in logs.items():
        spans = {}
        for span, keep in (("during", lambda f: f <= during), ("after", lambda f: f >= after)):
            vals = {}
            for k in DIAGNOSTICS:
                v = np.concatenate([r[k][keep(r["frames"])] for r in runs])
                v = v[np.isfinite(v)]
                vals[k] = (float(np.median(v)), float(v.min()), float(v.max())) if v.size else None
            spans[span] = vals
        out["arms"][arm] = {"runs": len(runs), **spans}
    return out


def diagnostics_markdown(root: Path, games) -> str:
    """``diagnostics`` of each game in ``root`` as one table a game."""

    def cell(v, digits=3):
        return "-" if v is None else f"{v[0]:.{digits}g} [{v[1]:.{digits}g}, {v[2]:.{digits}g}]"

    lines = [
        f"Chunk medians [min, max] over every run's chunks (`{root}`): the gradient norm "
        "before clipping, the KL to the average policy, the policy's entropy, the expert "
        "hinge (computed only while a run pretrains, trained only where lambda_Q > 0).",
        "",
    ]
    for game in games:
        d = diagnostics(Path(root) / game)
        if d is None:
            continue
        lines += [
            f"{game}: while pretraining, to frame {d['during_until']:,.0f}; after, from "
            f"frame {d['after_from']:,.0f}",
            "",
            "| arm | runs | span | grad norm | kl_avg | entropy | expert hinge |",
            "|---|---|---|---|---|---|---|",
        ]
        for arm, a in d["arms"].items():
            label = arm_label(arm, d["info"])
            for span in ("during", "after"):
                v = a[span]
                hinge = v["expert_hinge"] if (arm, span) == ("pretrained", "during") else None
                lines.append(
                    f"| {label} | {a['runs']} | {span} | {cell(v['grad_norm'])} | "
                    f"{cell(v['kl_avg'])} | {cell(v['entropy'])} | {cell(hinge)} |"
                )
        lines.append("")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- plot


def _curve(ax, x, curves, color, label: str, alpha: float) -> None:
    """An arm's seed mean and its 95% bootstrap band, labelled with its seed count."""
    m, lo, hi = report.band(curves)
    ax.plot(x, m, color=color, lw=1.5, label=f"{label} (n={len(curves)})")
    ax.fill_between(x, lo, hi, color=color, alpha=alpha, lw=0)


def _reference_lines(ax, data: dict) -> None:
    """Pretraining's end (mean over the pretrained runs) and the demonstrations' return."""
    if data["pretrain_end"] is not None:
        ax.axvline(data["pretrain_end"], color="black", ls="--", lw=1, label="pretraining ends")
    if "demo_return" in data["info"]:
        ax.axhline(
            data["info"]["demo_return"], color="saddlebrown", ls="--", lw=1,
            label="demonstrations",
        )  # fmt: skip


def plot_root(root: Path, games=None) -> Path:
    """``ROOT/fig3.png``: a panel per game (the five, or ``games``), mean and 95% band over
    seeds per arm, pretraining's end and the demonstrations' return."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    games = tuple(GAMES if games is None else games)
    fig, axes = plt.subplots(
        1, len(games), figsize=(max(4.2 * len(games), 8.0), 3.8), squeeze=False
    )
    for ax, game in zip(axes[0], games, strict=True):
        data = load_game(root / game)
        ax.set_title(game)
        if data is None:
            ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        x = data["steps"]
        for a in ARMS:
            label = arm_label(a["name"], data["info"])
            _curve(ax, x, data["curves"][a["name"]], a["color"], label, alpha=0.2)
        _reference_lines(ax, data)
        if not data["complete"]:
            ax.set_title(f"{game} (partial)")
        ax.set_xlabel("emulator frames")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("training episode return")
    report.figure_legend(fig, axes[0], loc="lower center")
    fig.suptitle(
        f"ACER with and without pretraining, mean and 95% bootstrap band over seeds ({root})",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.1, 1, 0.94))
    out = root / "fig3.png"
    save_png(fig, out, dpi=110)
    plt.close(fig)
    return out


ABLATION_COLORS = ("tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def _run_logs(game_dir: Path, arm: str) -> dict:
    """``{seed folder name: log.csv bytes}`` of one arm's finished runs."""
    return {
        d.name: (d / "log.csv").read_bytes()
        for d in _run_dirs(game_dir, arm)
        if (d / "done.json").exists() and (d / "log.csv").exists()
    }


def compare_arms(game: str, roots) -> tuple[dict, list]:
    """One game's pretrained arms from several results folders (the main one and its
    ablations) against one baseline: ``(baseline data, [(label, data, compare row)])``.
    The baseline is the first folder's; every other folder must hold the same finished
    baseline runs (an ablation's are copied from the main folder), or the comparison would
    set its arms against different baselines, and it stops with a message."""
    from jaxpre import stats

    roots = [Path(r) for r in roots]
    if not roots:
        raise SystemExit("fig3: plot-arms needs at least one results folder")
    datas = []
    for r in roots:
        data = load_game(r / game)
        if data is None:
            raise SystemExit(f"fig3: {r / game} has no finished runs of both arms")
        datas.append(data)
    base = _run_logs(roots[0] / game, "baseline")
    for r in roots[1:]:
        if _run_logs(r / game, "baseline") != base:
            raise SystemExit(
                f"fig3: {r / game} holds other baseline runs than {roots[0] / game}; copy "
                f"{roots[0] / game}/baseline-s*/ there (an ablation takes the main folder's)"
            )
    rows = []
    for data in datas:
        row = stats.compare(data["steps"], data["curves"]["baseline"], data["curves"]["pretrained"])
        rows.append((arm_label("pretrained", data["info"]), data, row))
    return datas[0], rows


def arms_markdown(game: str, roots) -> str:
    """The table of :func:`compare_arms`: each pretrained arm's final return and its
    differences to the shared baseline (each on its own folder's common grid)."""
    base, rows = compare_arms(game, roots)
    lines = [
        f"{game}: pretrained arms against one baseline ({len(base['curves']['baseline'])} "
        f"seeds, final return {report.row_ci(rows[0][2], 'base_final', 1)})",
        "",
        "| arm | seeds | final return [95% CI] | difference [95% CI] | AUC difference [95% CI] "
        "| efficiency factor [95% CI] | folder |",
        "|---|---|---|---|---|---|---|",
    ]
    for (label, _, row), root in zip(rows, roots, strict=True):
        lines.append(
            f"| {label} | {row['n_pre']} | {report.row_ci(row, 'pre_final', 1)} | "
            f"{report.row_ci(row, 'diff_final', 1)} | {report.row_ci(row, 'diff_auc', 1)} | "
            f"{report.factor(row)} | `{root}` |"
        )
    return "\n".join(lines) + "\n"


def plot_arms(game: str, roots, out: Path | None = None) -> Path:
    """One panel: the shared baseline and the pretrained arm of each folder (:func:
    `compare_arms`), mean and 95% band over seeds; default ``ROOTS[0]/GAME-arms.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base, rows = compare_arms(game, roots)
    if len(rows) > len(ABLATION_COLORS):
        raise SystemExit(f"fig3: plot-arms draws at most {len(ABLATION_COLORS)} folders")
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    arms = [(arm_label("baseline", base["info"]), base, "baseline", "tab:blue")]
    colors = ABLATION_COLORS[: len(rows)]
    arms += [(lab, d, "pretrained", c) for (lab, d, _), c in zip(rows, colors, strict=True)]
    for label, data, arm, color in arms:
        _curve(ax, data["steps"], data["curves"][arm], color, label, alpha=0.15)
    _reference_lines(ax, base)
    ends = [d["pretrain_end"] for _, d, _ in rows]
    if len({None if e is None else round(e, -3) for e in ends}) > 1:  # arms of other lengths
        for e, c in zip(ends, colors, strict=True):
            if e is not None:
                ax.axvline(e, color=c, ls=":", lw=1.5)
    ax.set(xlabel="emulator frames", ylabel="training episode return")
    ax.set_title(f"{game}: ACER and its pretrained arms, mean and 95% bootstrap band", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    out = Path(out) if out is not None else Path(roots[0]) / f"{game}-arms.png"
    save_png(fig, out, dpi=110)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------ CLI


def _games(s: str | None):
    return None if s is None else tuple(g.strip() for g in s.split(",") if g.strip())


def plot_games(root: Path) -> tuple[str, ...]:
    """The games ``plot`` draws and tabulates in ``root`` without ``--games``: a scale's own
    folder lists the scale's games (those not run yet too, e.g. the CPU scale's Breakout
    alone); any other folder (an ablation, a partial job) the games it holds."""
    for scale in SCALES.values():
        if Path(scale.root) == Path(root):
            return tuple(scale.games)
    held = tuple(g for g in GAMES if (Path(root) / g).is_dir())
    return held or GAMES


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="experiments/fig3.py", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run (or resume) the comparison")
    r.add_argument("--scale", choices=sorted(SCALES), default="gpu")
    r.add_argument("--games", help="comma-separated (default: the scale's)")
    r.add_argument("--seeds", type=int, help="seeds per arm (default: the scale's)")
    r.add_argument("--total-frames", type=int, help="frames per run (default: the scale's)")
    r.add_argument(
        "--preset", choices=("paper", "authors"),
        help="ACER preset (default: the scale's, 'paper'); 'authors' pretrains for the same "
        "share of the run and writes to ROOT-authors",
    )  # fmt: skip
    r.add_argument("--root", type=Path, help="results folder (default: the scale's)")
    r.add_argument("--work", type=Path, help="checkpoints (default: runs/fig3-SCALE)")
    r.add_argument(
        "--demos-dir", type=Path,
        help="folder of <game>.npz (default: the scale's: data/demos, cpu data/demos/cpu)",
    )  # fmt: skip
    r.add_argument("--max-minutes", type=float, help="stop after the chunk crossing this")
    r.add_argument("--force", action="store_true", help="rerun finished runs from the start")
    r.add_argument("--keep-checkpoints", action="store_true")
    r.add_argument("--jobs", type=int, default=1, help="runs at once, one process each")
    r.add_argument(
        "--env-threads", type=int,
        help="emulator threads per run (ACERConfig.env_threads; default ALE's, one per env "
        "up to the cores, in every process)",
    )  # fmt: skip
    for flag, what in (("--lambda-q", "hinge"), ("--lambda-pi", "policy term")):
        r.add_argument(
            flag, type=float,
            help=f"weight of the expert {what} (default: the preset's); an ablation: "
            f"writes to ROOT-{flag[2:].replace('-', '_')}VALUE (and its own --work)",
        )  # fmt: skip
    r.add_argument(
        "--pretrain-updates", type=int,
        help="the pretrained arm's pretraining length in updates (default: the scale's, "
        f"{PRETRAIN_SHARE:.0%}% of the run); another length writes to ROOT-preN (and its "
        "own --work)",
    )  # fmt: skip
    r.add_argument(
        "--arms", default=",".join(ARM_NAMES),
        help="comma-separated arms to run (default: both); an ablation runs 'pretrained' and "
        "takes the baseline's logs (copy <game>/baseline-s*/ from the main folder)",
    )  # fmt: skip
    r.add_argument(
        "--order", choices=("seed", "game"), default="seed",
        help="run order: 'seed' (a cut leaves every game with as many seeds) or 'game' (a "
        "cut leaves the games before it whole; a GPU job over several games)",
    )  # fmt: skip
    r.add_argument("--no-progress", action="store_true")
    r.add_argument("--no-plot", action="store_true", help="skip the figure and tables")
    g = sub.add_parser("ingest", help="copy a GPU job's finished runs into a results folder")
    g.add_argument("src", type=Path, help="the job's results folder (e.g. out/fig3, untarred)")
    g.add_argument("dest", type=Path, help="the results folder (e.g. results/fig3-2.5m)")
    g.add_argument("--games", help="comma-separated (default: every game in SRC)")
    w = sub.add_parser(
        "plot-arms",
        help="one game's pretrained arms from several folders (an ablation) against one baseline",
    )
    w.add_argument("game", choices=GAMES)
    w.add_argument("roots", type=Path, nargs="+", help="the main folder first, then ablations")
    w.add_argument("--out", type=Path, help="figure (default: ROOTS[0]/GAME-arms.png)")
    d = sub.add_parser(
        "diagnostics",
        help="the logs' gradient norm, KL, entropy and hinge while pretraining and after",
    )
    d.add_argument("roots", type=Path, nargs="+")
    d.add_argument("--games", help="comma-separated (default: as plot's)")
    q = sub.add_parser("plot", help="figure and docs/RESULTS.md tables from the logs")
    q.add_argument("roots", type=Path, nargs="*", default=[Path(SCALES["gpu"].root)])
    q.add_argument(
        "--games",
        help="comma-separated (default: a scale's folder its scale's games, e.g. the CPU "
        "scale's Breakout; any other folder the games it holds)",
    )
    q.add_argument("--results-md", type=Path, default=RESULTS_MD)
    a = p.parse_args(argv)
    if a.cmd == "run":
        own = SCALES[a.scale]
        scale = with_preset(own, a.preset or own.preset, a.total_frames)
        suffix = "" if scale.preset == own.preset else f"-{scale.preset}"  # as with_preset's root
        weights = {"lambda_q": a.lambda_q, "lambda_pi": a.lambda_pi}
        weights = {k: v for k, v in weights.items() if v is not None}
        for k, v in weights.items():
            if not (math.isfinite(v) and v >= 0):
                p.error(f"--{k.replace('_', '-')} must be finite and >= 0, got {v}")
        if weights:
            if all(weights.get(k, 1.0) == 0 for k in EXPERT_WEIGHTS):
                p.error("--lambda-q and --lambda-pi both 0: no expert term (the baseline)")
            tag = "".join(f"-{k}{v:g}" for k, v in weights.items())
            scale = dataclasses.replace(scale, root=scale.root + tag, **weights)
            suffix += tag
        if a.pretrain_updates is not None:
            if a.pretrain_updates < 1:
                p.error(f"--pretrain-updates must be >= 1, got {a.pretrain_updates}")
            if a.pretrain_updates != scale.pretrain_updates:
                tag = f"-pre{a.pretrain_updates}"
                scale = dataclasses.replace(
                    scale, root=scale.root + tag, pretrain_updates=a.pretrain_updates,
                    pretrain_set=a.pretrain_updates,
                )  # fmt: skip
                suffix += tag
        arms = tuple(x for x in a.arms.split(",") if x)
        if not arms or set(arms) - set(ARM_NAMES):
            p.error(f"--arms must be some of {','.join(ARM_NAMES)}, got {a.arms!r}")
        if a.max_minutes is not None and a.max_minutes <= 0:
            p.error(f"--max-minutes must be > 0, got {a.max_minutes}")
        if a.total_frames is not None and a.total_frames < 1:
            p.error(f"--total-frames must be >= 1, got {a.total_frames}")
        if a.env_threads is not None and a.env_threads < 0:
            p.error(f"--env-threads must be >= 0, got {a.env_threads}")
        root = a.root or Path(scale.root)
        run(
            scale,
            root,
            a.work or Path(f"runs/fig3-{a.scale}{suffix}"),
            games=_games(a.games),
            seeds=a.seeds,
            total_frames=a.total_frames,
            demos_dir=a.demos_dir,
            max_minutes=a.max_minutes,
            force=a.force,
            keep_checkpoints=a.keep_checkpoints,
            progress=not a.no_progress,
            jobs=a.jobs,
            config_overrides=None if a.env_threads is None else {"env_threads": a.env_threads},
            arms=arms,
            order=a.order,
        )
        if not a.no_plot:
            games = _games(a.games) or scale.games
            print(plot_root(root, games))
            write_results_md(root, games=games)
    elif a.cmd == "ingest":
        done = ingest(a.src, a.dest, _games(a.games))
        for k, names in done.items():
            print(f"fig3: {k}: {', '.join(names) if names else 'none'}")
        print(f"fig3: now `python experiments/fig3.py plot {a.dest}`")
    elif a.cmd == "diagnostics":
        for root in a.roots:
            print(diagnostics_markdown(root, _games(a.games) or plot_games(root)))
    elif a.cmd == "plot-arms":
        print(arms_markdown(a.game, a.roots))
        print(plot_arms(a.game, a.roots, a.out))
    else:
        for root in a.roots:
            if not root.is_dir():
                print(f"{root}: no runs yet, skipped")
                continue
            games = _games(a.games) or plot_games(root)
            print(plot_root(root, games))
            write_results_md(root, a.results_md, games=games)


if __name__ == "__main__":
    main()
