"""What the actor has learned while pretraining lasts: DDPG alone, with Zhang and Ma's
two terms, and with behaviour cloning, each trained for a number of simulation steps that
lies inside the pretraining phase, then rolled out deterministically.

    python experiments/pretrain_actions.py --task halfcheetah --sim-steps 10000 --seeds 3

Per run it measures the evaluation return, the mean |action| and the share of saturated
actions (|a| > 0.99) in the rollout, and, on the demonstration states, the squared distance
(summed over action dimensions) between the actor's actions and the expert's. Means over
seeds with 95% bootstrap intervals (jaxpre.stats). The quickstart preset (16 envs, (64, 64)
networks, 'tuned' hyperparameters); pretraining lasts 30,000 updates, longer than the run,
so every update of the two demonstration arms is a pretraining update. Writes --out (JSON)
and prints a markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
DEMOS = Path(__file__).resolve().parent.parent / "data" / "demos"

ARMS = {
    "ddpg": {"pretrain_updates": 0.0},
    "zhang-ma": {"pretrain_updates": 30_000.0},
    "bc": {"pretrain_updates": 30_000.0, "lambda_q": 0.0, "lambda_pi": 0.0, "lambda_bc": 1.0},
}
METRICS = ("return", "mean_abs_action", "saturated", "sq_dist_to_expert")


# the physics of results/fig2-cpu's study, of which this is part (before 'fast' was the default)
PHYSICS = "brax"


def measure(task: str, sim_steps: int, arm: str, seed: int, run_dir: Path) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxpre.agents import ddpg, ddpg_config
    from jaxpre.agents.ddpg_methods import with_method_flags
    from jaxpre.demos import collect as demo_collect
    from jaxpre.demos import format as demo_format
    from jaxpre.drivers import ddpg as ddpg_driver
    from jaxpre.envs.brax import make_env

    cfg = dataclasses.replace(
        ddpg_config.CONFIG_PRESETS["quickstart"],
        env=task,
        total_sim_steps=sim_steps,
        eval_every_steps=0,
        physics=PHYSICS,
    )
    path = DEMOS / f"{task}.npz"
    env = make_env(task, backend=cfg.backend, physics=cfg.physics)
    demos = demo_format.load(path, env=env, segment_length=cfg.demo_segment_length)
    raw = np.load(path)
    hyper = ddpg_config.PRESETS["tuned"].replace(**ARMS[arm])
    cfg = with_method_flags(cfg, [ARMS[arm]])  # the BC arm needs the bc_terms flag
    state, _ = ddpg_driver.train_ddpg(
        cfg,
        hyper,
        seed=seed,
        demos=None if arm == "ddpg" else demos,
        run_dir=run_dir / f"{arm}-s{seed}",
    )
    actor_fn = ddpg.make_ddpg(cfg).actor_fn
    env = make_env(task, backend=cfg.backend, num_envs=cfg.eval_envs, physics=cfg.physics)
    ep = demo_collect.collect(
        env, lambda o: actor_fn(state.actor, o), jax.random.PRNGKey(10_000 + seed), cfg.eval_envs
    )
    on_expert = np.asarray(actor_fn(state.actor, jnp.asarray(raw["obs"])))
    return action_metrics(ep.returns, ep.action, on_expert, raw["action"])


def action_metrics(returns, rollout_actions, on_expert, expert_actions) -> dict:
    """The table's columns from one run: rollout ``returns`` [episodes], the rollout's
    ``[steps, A]`` actions, the actor's actions on the demonstration states and the
    expert's there (both ``[N, A]``)."""
    a = np.asarray(rollout_actions, np.float64)
    d = np.asarray(on_expert, np.float64) - np.asarray(expert_actions, np.float64)
    return {
        "return": float(np.mean(returns)),
        "mean_abs_action": float(np.abs(a).mean()),
        "saturated": float((np.abs(a) > 0.99).mean()),
        "sq_dist_to_expert": float((d**2).sum(-1).mean()),
    }


def table(result: dict) -> str:
    from jaxpre import report, stats

    rows = ["| arm | " + " | ".join(METRICS) + " |", "|---" * (len(METRICS) + 1) + "|"]
    for arm, runs in result["runs"].items():
        cells = []
        for k in METRICS:
            m, lo, hi = stats.mean_ci([r[k] for r in runs])
            nd = 0 if k == "return" else 2
            cells.append(report.ci(m, lo, hi, nd))
        rows.append(f"| {arm} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="halfcheetah")
    p.add_argument("--sim-steps", type=int, default=10_000)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--arms", default=",".join(ARMS), help=f"comma-separated, of {list(ARMS)}")
    p.add_argument("--out", default=None, help="JSON (default runs/pretrain_actions-TASK.json)")
    args = p.parse_args(argv)
    arms = [a.strip() for a in args.arms.split(",") if a.strip()]
    bad = sorted(set(arms) - set(ARMS))
    if bad:
        raise SystemExit(f"--arms: unknown {bad}; known: {list(ARMS)}")
    if args.sim_steps >= 2 * 30_000:
        raise SystemExit("--sim-steps must end inside pretraining (< 60,000 at 2 steps/update)")
    if not (DEMOS / f"{args.task}.npz").exists():
        have = sorted(x.stem for x in DEMOS.glob("*.npz"))
        raise SystemExit(f"--task {args.task}: no data/demos/{args.task}.npz (have: {have})")
    if args.sim_steps < 1:
        raise SystemExit("--sim-steps must be >= 1")
    if args.seeds < 2:
        raise SystemExit("--seeds must be >= 2 (the table's intervals are over seeds)")
    out = Path(args.out or f"runs/pretrain_actions-{args.task}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    from jaxpre.train import git_revision

    result = {
        "task": args.task,
        "git_revision": git_revision(),
        "sim_steps": args.sim_steps,
        "physics": PHYSICS,
        "seeds": args.seeds,
        "command": sys.argv,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "runs": {a: [] for a in arms},
    }
    for seed in range(args.seeds):
        for arm in arms:
            r = measure(args.task, args.sim_steps, arm, seed, out.parent / out.stem)
            result["runs"][arm].append({"seed": seed, **r})
            out.write_text(json.dumps(result, indent=1))  # every run kept as it ends
            print(arm, seed, r, flush=True)
    print(table(result))


if __name__ == "__main__":
    main()
