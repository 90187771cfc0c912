"""Test-session settings: CPU only, and a persistent compilation cache so that the same
program compiled by two tests (e.g. a run and its resumed twin) is compiled once."""

import os
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update(
    "jax_compilation_cache_dir",
    os.environ.get("JAXPRE_TEST_CACHE", os.path.join(tempfile.gettempdir(), "jaxpre-jax-cache")),
)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
