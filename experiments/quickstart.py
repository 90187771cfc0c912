"""`make quickstart`: DDPG with and without expert pretraining on halfcheetah, on a CPU.

Uses the demonstration file shipped in data/demos/halfcheetah.npz (a GPU-trained expert;
`make demos ENV=halfcheetah EXPERT_PRESET=quickstart EXPERT_STEPS=150000` makes a weaker
one on a CPU). If it is missing, a short expert run makes stand-in demonstrations first. Writes
runs/quickstart/{baseline,pretrained}/ and returns.png.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax

from jaxpre.agents import ddpg, ddpg_config
from jaxpre.demos import collect as demo_collect
from jaxpre.demos import format as demo_format
from jaxpre.drivers import ddpg as ddpg_driver
from jaxpre.envs.brax import make_env
from jaxpre.plotting import plot_runs

DEMOS = Path("data/demos/halfcheetah.npz")
CONFIG = ddpg_config.CONFIG_PRESETS["quickstart"]
HYPER = ddpg_config.PRESETS["tuned"].replace(pretrain_updates=2_000.0)


def stand_in_demos(path: Path, out: Path) -> None:
    print(f"{path} not found: training a short stand-in expert first")
    cfg = dataclasses.replace(CONFIG, total_sim_steps=60_000)
    state, _ = ddpg_driver.train_ddpg(cfg, HYPER, seed=123, run_dir=out / "stand-in-expert")
    env = make_env("halfcheetah", backend=cfg.backend, num_envs=4)
    actor = ddpg.make_ddpg(cfg).actor_fn
    d = demo_collect.collect(
        env,
        lambda o: actor(state.actor, o),
        jax.random.PRNGKey(0),
        4,
        policy_source="quickstart stand-in expert",
    )
    d.save(path)


def main(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("out", nargs="?", type=Path, default=Path("runs/quickstart"),
                   help="output folder (default: runs/quickstart)")  # fmt: skip
    out = p.parse_args(argv).out
    if not DEMOS.exists():
        stand_in_demos(out / "stand-in-demos.npz", out)
        path = out / "stand-in-demos.npz"
    else:
        path = DEMOS
    d = demo_format.load(
        path, env=make_env("halfcheetah"), segment_length=CONFIG.demo_segment_length
    )
    print(
        f"demonstrations: {path}, {d.num_episodes} episodes, expert return {d.returns.mean():.1f}"
    )
    for name, demos in (("baseline", None), ("pretrained", d)):
        # evaluated every 6,000 simulation steps (the preset's), folded into training
        ddpg_driver.train_ddpg(CONFIG, HYPER, seed=0, demos=demos, run_dir=out / name)
    png = plot_runs(
        [out / "baseline", out / "pretrained"],
        out / "returns.png",
        title="halfcheetah, DDPG quickstart (CPU)",
    )
    print(f"wrote {png}")


if __name__ == "__main__":
    main()
