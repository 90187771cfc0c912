"""The demonstration methods wired into DDPG and the sweep: one vmapped program for all of
them, the batch share of demonstration rows, BC and the Q-filter acting on the actor only
and only in their phase, the default program unchanged, and the errors."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
import types
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxpre import sweep
from jaxpre.agents import ddpg, ddpg_config, ddpg_methods
from jaxpre.cli.sweep import sweep_ddpg_main
from jaxpre.cli.train import TrainDDPG, ddpg_from_args
from jaxpre.demo_transitions import DemoTransitionError
from jaxpre.drivers.ddpg import train_ddpg
from jaxpre.errors import ConfigError

from tiny import TOY_DDPG, load_experiment, synthetic_demos

ROOT = Path(__file__).resolve().parent.parent
# 2 chunks: 50 iterations, 96 updates (learning starts after 4 iterations)
CFG = dataclasses.replace(TOY_DDPG, total_sim_steps=200)  # the physics-free env
HYPER = ddpg_config.DDPGHyper(pretrain_updates=40.0)
ARMS = ["zhang-ma", "bc", "qfilter", "ddpgfd", "rlpd"]
PRE_CHANGE = "efab2d7"  # the last commit before the methods were wired in


@pytest.fixture(scope="module")
def demos():
    return synthetic_demos()


@pytest.fixture(scope="module")
def methods_sweep(demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("methods")
    cfg = ddpg_methods.with_method_flags(CFG, sweep.expand_grid({"method": ARMS}, HYPER)[1])
    prog = sweep.make_program(cfg, demos, batch=len(ARMS))
    res = sweep.run_sweep(
        CFG, HYPER, {"method": ARMS}, 1, demos=demos, out_dir=out, progress=False, program=prog
    )
    return res, out, prog


def test_one_program_for_all_methods(methods_sweep):
    res, out, prog = methods_sweep
    assert len(prog.agent.trace_count) == 1
    assert prog.agent.config.demo_transitions and prog.agent.config.whole_run_segments
    assert prog.agent.config.bc_terms
    assert [pt["method"] for pt in res.points] == ARMS
    for k in ("critic_loss", "actor_loss", "q", "bc_loss", "qfilter_accept", "demo_share"):
        assert np.all(np.isfinite(res.curves[k])), k
    # the share of demonstration rows in each batch is the method's ratio
    want = {"ddpgfd": 0.25, "rlpd": 0.5}
    for p, pt in enumerate(res.points):
        np.testing.assert_allclose(res.curves["demo_share"][p], want.get(pt["method"], 0.0))
    # bc trains the actor on the segments while pretraining (chunk 0: updates 0..47 of 40)
    bc = res.curves["bc_loss"]
    assert bc[ARMS.index("bc"), 0, 0] > 0 and bc[ARMS.index("qfilter"), 0, 1] > 0
    # the method column in the CSVs
    for name in ("summary.csv", "curves.csv"):
        with open(out / name) as f:
            rows = list(csv.DictReader(f))
        assert {r["method"] for r in rows} == set(ARMS), name
    assert sweep.format_table(res.summary, list(res.grid)).count("qfilter") == 1


def _update_after(agent, hyper, arrays, train_steps):
    h = hyper.as_arrays()
    state = jax.jit(agent.init)(jax.random.PRNGKey(0), h)
    # a filled replay buffer of random rows
    rng = np.random.default_rng(0)
    data = jax.tree.map(lambda d: np.asarray(rng.normal(size=d.shape), d.dtype), state.buffer.data)
    buf = state.buffer.replace(data=data, size=np.int32(CFG.buffer_size))
    state = state.replace(buffer=buf, train_steps=np.int32(train_steps))
    state, _ = _jit_update(agent)(state, h, arrays)
    return jax.device_get((state.actor, state.critic))


_UPDATES: dict = {}


def _jit_update(agent):
    return _UPDATES.setdefault(id(agent), jax.jit(agent.update))


def _same(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(np.array_equal(x, y) for x, y in zip(la, lb, strict=True))


def test_bc_and_qfilter_change_the_actor_only_and_only_in_their_phase(demos):
    cfg = dataclasses.replace(CFG, demo_transitions=True, whole_run_segments=True, bc_terms=True)
    agent = ddpg.make_ddpg(cfg, demos)
    arrays = ddpg.demo_arrays(demos, cfg)
    hyp = lambda m: HYPER.replace(**{**ddpg_methods.method_values(m), "pretrain_updates": 40.0})
    none = hyp("none")  # plain DDPG, with the same pretraining length as the others
    for phase, steps in (("pretraining", 0), ("after", 100)):
        base = _update_after(agent, none, arrays, steps)
        for m in ("bc", "qfilter", "qfilter-pretrain"):
            actor, critic = _update_after(agent, hyp(m), arrays, steps)
            assert _same(critic, base[1]), (m, phase)  # BC never reaches the critic
            active = phase == "pretraining" or m == "qfilter"
            assert _same(actor, base[0]) != active, (m, phase)


def test_bc_terms_flag_leaves_them_out_of_the_program(demos):
    """The BC and Q-filter terms are in the pretraining update only with ``bc_terms``: their
    weights are traced, so at 0 they would still be computed. They read the values of the
    expert loss's passes (no pass of their own), so they add operations, not products."""

    def ops(cfg):
        agent = ddpg.make_ddpg(cfg, demos)
        h = HYPER.as_arrays()
        state = jax.eval_shape(agent.init, jax.random.PRNGKey(0), h)
        jaxpr = jax.make_jaxpr(agent.update)(state, h, ddpg.demo_arrays(demos, cfg))
        return str(jaxpr).count("dot_general"), len(jaxpr.jaxpr.eqns)

    (dots_off, off), (dots_on, on) = ops(CFG), ops(dataclasses.replace(CFG, bc_terms=True))
    assert dots_off == dots_on and off < on, (off, on)


def test_default_program_is_the_pre_change_one(demos):
    """The paper's method with both flags off gives the numbers of the code before the
    methods were wired in (its agent module at PRE_CHANGE, on today's other modules), to
    float rounding: the demonstration rows now share the replay batch's passes, and a
    matrix product over more rows sums the weight gradient in another order."""
    try:
        src = subprocess.run(
            ["git", "show", f"{PRE_CHANGE}:jaxpre/agents/ddpg.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip(f"no git history with {PRE_CHANGE} here")
    old = types.ModuleType("_ddpg_pre_methods")
    sys.modules[old.__name__] = old
    try:
        exec(compile(src, "ddpg_pre_methods.py", "exec"), old.__dict__)
    finally:
        del sys.modules[old.__name__]
    cfg = dataclasses.replace(TOY_DDPG, total_sim_steps=100)
    h = HYPER.replace(**ddpg_methods.method_values("zhang-ma")).as_arrays()
    outs = []
    for mod in (old, ddpg):
        agent = mod.make_ddpg(cfg, demos)
        state = jax.jit(agent.init)(jax.random.PRNGKey(0), h)
        state, m = jax.jit(agent.chunk)(state, h, mod.demo_arrays(demos, cfg))
        assert len(agent.trace_count) == 1
        outs.append(jax.device_get((state.actor, state.critic, m)))
    (a0, c0, m0), (a1, c1, m1) = outs
    for x, y in zip(jax.tree.leaves((a0, c0)), jax.tree.leaves((a1, c1)), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
    assert m0["expert_hinge"] > 0  # pretraining ran
    for k in m0:
        np.testing.assert_allclose(m0[k], m1[k], rtol=1e-4, atol=1e-6, err_msg=k)
    assert set(m1) - set(m0) == {"bc_loss", "qfilter_accept"}


class _NoRewards:
    """Demonstrations without rewards (an in-memory object; files always have them)."""

    def __init__(self, d):
        self._d = d

    reward = None

    def __getattr__(self, name):
        return getattr(self._d, name)


def test_method_errors(demos, tmp_path):
    # unknown method, on the grid and in --set
    with pytest.raises(ConfigError, match=r"unknown method 'nope'; known methods: zhang-ma, bc"):
        sweep.parse_grid(["method=zhang-ma,nope"])
    with pytest.raises(ConfigError, match="unknown method 'nope'"):
        ddpg_from_args(TrainDDPG(set=("method=nope",)))
    with pytest.raises(ConfigError, match="unknown method"):
        sweep_ddpg_main(["--grid", "method=nope", "--out", str(tmp_path), "--no-progress"])
    # a method needing demonstrations without them
    with pytest.raises(ConfigError, match=r"method 'bc' needs demonstrations \(--demos FILE\)"):
        sweep.run_sweep(CFG, HYPER, {"method": ["none", "bc"]}, 1, progress=False)
    with pytest.raises(ConfigError, match=r"lambda_bc=1 needs demonstrations"):
        train_ddpg(CFG, HYPER.replace(lambda_bc=1.0), progress=False)
    # transitions without rewards: the method-named error, before anything compiles
    with pytest.raises(DemoTransitionError, match=r"method 'ddpgfd' trains the critic"):
        sweep.run_sweep(
            CFG, HYPER, {"method": ["bc", "ddpgfd"]}, 1, demos=_NoRewards(demos), progress=False
        )
    # a ratio, a BC weight without the static flag (a programmatic config)
    with pytest.raises(ConfigError, match=r"demo_ratio=0.5 .*--set demo_transitions=true"):
        train_ddpg(CFG, HYPER.replace(demo_ratio=0.5), demos=demos, progress=False)
    for field in ("lambda_bc", "lambda_qfilter"):
        with pytest.raises(ConfigError, match=rf"{field}=1 trains .*--set bc_terms=true"):
            train_ddpg(CFG, HYPER.replace(**{field: 1.0}), demos=demos, progress=False)
    with pytest.raises(ConfigError, match="whole_run_segments .* needs bc_terms=True"):
        dataclasses.replace(CFG, whole_run_segments=True)


def test_method_settings_from_the_command_line():
    config, hyper = ddpg_from_args(TrainDDPG(set=("method=ddpgfd", "demo_ratio=0.125")))
    assert hyper.demo_ratio == 0.125 and hyper.pretrain_updates == 0  # explicit --set wins
    assert config.demo_transitions and not config.whole_run_segments and not config.bc_terms
    config, hyper = ddpg_from_args(TrainDDPG(preset="quickstart", set=("method=qfilter",)))
    assert hyper.lambda_qfilter == 1 and hyper.qfilter_whole_run == 1
    assert hyper.pretrain_updates == 2000 and hyper.lambda_q == 0  # the preset's length
    assert config.whole_run_segments and config.bc_terms and not config.demo_transitions
    config, hyper = ddpg_from_args(TrainDDPG(set=("method=bc",)))
    assert config.bc_terms and not config.whole_run_segments
    config, hyper = ddpg_from_args(TrainDDPG())  # the default: nothing changes
    assert not (config.demo_transitions or config.whole_run_segments or config.bc_terms)
    assert (hyper.lambda_bc, hyper.lambda_qfilter, hyper.demo_ratio) == (0, 0, 0)
    # explicit values under a method on the grid; axes keep the given keys only
    axes, pts = sweep.expand_grid(sweep.parse_grid(["method=bc,none", "lambda_bc=2"]), HYPER)
    assert list(axes) == ["method", "lambda_bc"]
    assert [(p["method"], p["lambda_bc"], p["pretrain_updates"]) for p in pts] == [
        ("bc", 2.0, 40.0),
        ("none", 2.0, 0.0),
    ]
    with pytest.raises(ConfigError, match="lambda_qfilter"):
        ddpg_config.DDPGHyper(lambda_qfilter=-1.0).validate()
    with pytest.raises(ConfigError, match="qfilter_whole_run"):
        sweep.check_grid({"qfilter_whole_run": [0.5]})


def _methods_module():
    return load_experiment("methods", "methods_exp")


def test_methods_plot_and_tables_from_curves(tmp_path):
    """experiments/methods.py's plot path on a task folder written by hand: the figure, one
    table row per method, and the efficiency factor of a copy of the baseline is 1."""
    exp = _methods_module()
    task = tmp_path / "root" / "halfcheetah"
    task.mkdir(parents=True)
    steps = np.arange(0, 10_001, 1_000)
    rng = np.random.default_rng(0)
    arms = exp.arms()
    base = np.linspace(0, 1000, len(steps))[None] + rng.normal(0, 20, (3, len(steps)))
    rows = []
    for i, a in enumerate(arms):
        ret = base if a["name"] in ("none", "rlpd") else base * (1 + 0.1 * i)
        for s in range(3):
            for st, v in zip(steps, ret[s], strict=True):
                rows.append({"point": i, "seed": s, "kind": "separate", "sim_steps": int(st),
                             "eval_return": float(v)})  # fmt: skip
    with open(task / "evals.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    info = {"arms": [{**a, "point": i} for i, a in enumerate(arms)], "complete": True,
            "sim_steps_per_update": 2.0, "pretrain_updates": 2000.0, "seeds": 3}  # fmt: skip
    (task / "methods.json").write_text(json.dumps(info))
    md = tmp_path / "RESULTS.md"
    png, table = exp.plot_root(tmp_path / "root", ("halfcheetah",), results_md=md)
    assert png.stat().st_size > 10_000
    lines = [x for x in table.read_text().splitlines() if x.startswith("| ") and "(" in x]
    assert [x.split()[1] for x in lines] == list(exp.METHOD_ARMS)
    rlpd = next(x for x in lines if x.startswith("| rlpd"))
    assert rlpd.split("|")[5].strip().startswith("1.00")  # same curves as the baseline
    text = md.read_text()
    assert text.count("<!-- BEGIN methods") == 1
    exp.write_results_md(tmp_path / "root", ("halfcheetah",), md)  # replaced, not appended
    assert md.read_text().count("<!-- BEGIN methods") == 1
    # the complete task is skipped, but not when other seeds are asked for
    scale = exp.SCALES["cpu"]
    assert exp.run_task("halfcheetah", scale, tmp_path / "root", seeds=3) == task
    with pytest.raises(
        SystemExit, match="complete run of 3 seeds per method on 'brax' physics, not 4"
    ):
        exp.run_task("halfcheetah", scale, tmp_path / "root", seeds=4)
    # nor when it ran on other physics than the scale's (no record: 'brax', as the CPU scale)
    (task / "methods.json").write_text(json.dumps({**info, "config": {"physics": "fast"}}))
    with pytest.raises(SystemExit, match="3 seeds per method on 'fast' physics, not 3 on 'brax'"):
        exp.run_task("halfcheetah", scale, tmp_path / "root", seeds=3)
