"""experiments/bench_peers.py at a tiny size: the floor and jaxpre rows of one task, rejax
hidden from the import system (a "not installed" row), the JSON's structure and ratios
that follow from the measured numbers."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from tiny import load_experiment

# Opt-in: in the full suite, running this script in-process before tests/test_eval.py and
# tests/test_sweep.py coincided with two of their float tolerances failing (session 7, not
# yet explained); JAXPRE_BENCH_TESTS=1 runs it.
pytestmark = pytest.mark.skipif(
    not os.environ.get("JAXPRE_BENCH_TESTS"), reason="set JAXPRE_BENCH_TESTS=1 to run"
)

ROOT = Path(__file__).resolve().parent.parent


def load_script():
    return load_experiment("bench_peers")


@pytest.fixture(scope="module")
def bench():
    return load_script()


@pytest.fixture(scope="module")
def run(bench, tmp_path_factory):
    out = tmp_path_factory.mktemp("peers") / "peers.json"
    argv = [
        "--tasks=hopper",
        "--num-envs=4",
        "--updates-per-step=2",
        "--hidden=8,8",
        "--batch-size=8",
        "--budget=180",  # 45 iterations: rounded up to 2 chunks of 25 (200 steps)
        "--chunk-iters=25",
        "--learning-starts=8",
        "--systems=floor,jaxpre,rejax",
        f"--out={out}",
    ]
    with pytest.MonkeyPatch.context() as mp:
        mp.setitem(sys.modules, "rejax", None)  # import rejax raises ImportError
        report = bench.main(argv)
    return report, json.loads(out.read_text())


def by_system(results):
    return {(r["system"], r.get("policy_delay")): r for r in results}


def test_json_structure(run):
    report, written = run
    assert written == json.loads(json.dumps(report))
    for k in ("device", "git_revision", "versions", "command", "settings", "differences"):
        assert k in written
    assert written["versions"]["rejax"] is None or isinstance(written["versions"]["rejax"], str)
    assert written["settings"]["budget_sim_steps"] == 180
    assert written["solver_options"]["hopper"]["solver"] == "newton"
    rows = by_system(written["results"])
    assert set(rows) == {
        ("floor-env", None),
        ("floor-update", None),
        ("floor-env-rejax", None),
        ("jaxpre-ddpg", None),
        ("rejax-td3", 1),
    }
    for r in written["results"]:
        assert (r["task"], r["num_envs"], r["updates_per_step"]) == ("hopper", 4, 2)


def test_missing_peer_is_a_row(run, bench):
    rows = by_system(run[1]["results"])
    for key in (("floor-env-rejax", None), ("rejax-td3", 1)):
        r = rows[key]
        assert r["status"] == "not installed"
        assert "rejax" in r["reason"] and "[bench]" in r["reason"]
        assert "sim_steps_per_s" not in r and "ratio_to_floor" not in r
        assert "not installed" in bench.row_line(r)
    assert "jaxpre_over_this" not in rows[("rejax-td3", 1)]
    assert "over_peers" not in rows[("jaxpre-ddpg", None)]


def test_rates_and_ratios_follow_from_measurements(run):
    rows = by_system(run[1]["results"])
    env, upd, mine = (rows[(k, None)] for k in ("floor-env", "floor-update", "jaxpre-ddpg"))
    for r in (env, upd, mine):
        assert r["status"] == "ok", r
    assert upd["updates_timed"] == 2 * 25
    assert upd["update_ms"] == pytest.approx(1e3 / upd["updates_per_s"])
    assert (mine["sim_steps"], mine["updates"]) == (200, 100)
    assert mine["sim_steps_per_s"] == pytest.approx(200 / mine["wall_s"])
    assert mine["updates_per_s"] == pytest.approx(100 / mine["wall_s"])
    assert mine["compile_s"] > 0 and 0 < mine["host_dispatch_s"] <= mine["wall_s"]
    sps = mine["sim_steps_per_s"]
    assert mine["ratio_to_env_floor"] == pytest.approx(sps / env["sim_steps_per_s"])
    step_s = 1 / env["sim_steps_per_s"] + (2 / 4) / upd["updates_per_s"]
    assert mine["ratio_to_floor"] == pytest.approx(sps * step_s)
    p = mine["profile"]
    assert p["iteration_ms"] == pytest.approx(1e3 * mine["wall_s"] / 50)
    assert p["env_ms"] == pytest.approx(env["env_step_ms"])
    assert p["update_ms"] == pytest.approx(2 * upd["update_ms"])
    assert p["rest_ms"] == pytest.approx(p["iteration_ms"] - p["env_ms"] - p["update_ms"])


def test_peer_ratios(bench):
    """add_ratios on made-up rows: jaxpre over each peer at the same seeds, none where a
    row failed; derived keys are recomputed, not kept."""

    def row(system, seeds, sps, **kw):
        r = {
            "task": "t",
            "num_envs": 2,
            "system": system,
            "seeds": seeds,
            "updates_per_step": 1,
            "status": "ok",
            "sim_steps": 100 * seeds,
            "sim_steps_per_s": sps * seeds,
            "sim_steps_per_s_per_seed": sps,
            "wall_s": 100 / sps,
        }
        r.update(kw)
        return r

    rows = [
        {**row("floor-env", 1, 400.0), "env_step_ms": 5.0},
        row("jaxpre-ddpg", 1, 100.0, host_dispatch_s=0.01),
        row("rejax-td3", 1, 25.0, policy_delay=1, jaxpre_over_this=99.0),
        row("rejax-td3", 1, 20.0, policy_delay=2),
        row("brax-sac", 1, 50.0),
        row("jaxpre-ddpg-vmap", 4, 80.0),
        row("rejax-td3-vmap", 4, 10.0, policy_delay=1),
        {**row("rejax-td3-vmap", 8, 1.0, policy_delay=1), "status": "error"},
    ]
    bench.add_ratios(rows)
    assert rows[2]["jaxpre_over_this"] == pytest.approx(4.0)
    assert rows[3]["jaxpre_over_this"] == pytest.approx(5.0)
    assert rows[4]["jaxpre_over_this"] == pytest.approx(2.0)
    assert rows[6]["jaxpre_over_this"] == pytest.approx(8.0)  # against jaxpre's 4 seeds
    assert rows[1]["over_peers"] == {
        "rejax-td3 d1": pytest.approx(4.0),
        "rejax-td3 d2": pytest.approx(5.0),
        "brax-sac": pytest.approx(2.0),
    }
    assert rows[5]["over_peers"] == {"rejax-td3-vmap d1": pytest.approx(8.0)}
    assert "jaxpre_over_this" not in rows[7]
    assert rows[2]["ratio_to_env_floor"] == pytest.approx(25.0 / 400.0)
    assert "ratio_to_floor" not in rows[2]  # no update floor measured
