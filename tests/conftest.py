"""Test-session settings: CPU only, a persistent compilation cache so that the same program
compiled by two tests (e.g. a run and its resumed twin, or two workers) is compiled once,
and the slowest files first."""

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("JAXPRE_TEST_CACHE", os.path.join(tempfile.gettempdir(), "jaxpre-jax-cache")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# The files whose tests take longest (compiles of MJX and ACER programs; `--durations` of a
# clean run), first: under `make test` two workers take whole files in this order, and a long
# file started last would leave one worker idle at the end.
HEAVY_FIRST = (
    "test_physics.py",
    "test_acer.py",
    "test_ddpg.py",
    "test_demos.py",
    "test_sweep.py",
    "test_fig3.py",
    "test_methods_ddpg.py",
    "test_cacer.py",
    "test_errors.py",
    "test_sweep_nan.py",
    "test_acer_continuous.py",
    "test_cli.py",
    "test_eval.py",
    "test_kill.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable otherwise
