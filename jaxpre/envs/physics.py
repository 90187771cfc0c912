"""Physics settings: which solver options and which MJX implementation steps the MuJoCo tasks.

``physics`` is chosen per run (``make_env(..., physics=...)``, ``DDPGConfig.physics``,
``--physics`` on the command line):

* ``brax``: Brax's own MJX models, unchanged (the default before ``fast`` was measured).
  hopper, walker2d and halfcheetah leave MJX at their XMLs' options: Newton, 4 solver
  iterations, 50 line-search iterations (MuJoCo's default), Euler damping on.
* ``fast`` (the default, ``DEFAULT_PHYSICS``): the same models with per-task solver options
  (``FAST_OPTIONS``), chosen by measuring the dynamics against MuJoCo C (see the README and
  ``tests/test_physics.py``).
  Under ``vmap`` MJX's line search runs all of its ``ls_iterations`` passes in every env
  (a ``lax.scan`` around a ``lax.cond`` that becomes a select), and the solver's
  ``while_loop`` waits for the slowest env, so these counts set the cost of a step.
* ``warp``: MuJoCo Warp through MJX (``mjx.put_model(..., impl='warp')``) with the ``fast``
  options, stepped by ``jaxpre.envs.mjx_pipeline`` (one Warp call for the whole batch).
  It needs a CUDA GPU and the optional extra ``jaxpre[warp]``.
"""

from __future__ import annotations

import copy
import dataclasses

from jaxpre.errors import ConfigError

PHYSICS = ("brax", "fast", "warp")
# The default setting of every run: the fastest that passes the faithfulness tests and runs
# everywhere. On an H200 'fast' stepped the three tasks 3.6-4.9x faster than 'brax' at 128
# envs (results/bench/physics-NVIDIA-H200.json), on the 2-core CPU 2.4-5.6x; 'warp' needs a
# CUDA GPU, so it cannot be a default. Runs from before the switch (and results committed
# from them) used 'brax' (a manifest without 'physics' is from before the setting: 'brax'),
# and the experiment scripts that made them name it (README, "Physics settings").
DEFAULT_PHYSICS = "fast"


def recorded_physics(record: dict) -> str:
    """The physics setting a stored config (or a policy's metadata) names; 'brax' for one
    written before runs recorded it, when Brax's own models were the only setting."""
    return record.get("physics", "brax")


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """MuJoCo solver options to set on a model; ``None`` keeps the model's own value."""

    iterations: int | None = None
    ls_iterations: int | None = None
    tolerance: float | None = None
    ls_tolerance: float | None = None
    solver: str | None = None  # "newton" or "cg"
    eulerdamp: bool | None = None

    def __post_init__(self):
        for f in ("iterations", "ls_iterations"):
            v = getattr(self, f)
            if v is not None and v < 1:
                raise ValueError(f"SolverOptions.{f} must be >= 1, got {v}")
        for f in ("tolerance", "ls_tolerance"):
            v = getattr(self, f)
            if v is not None and not v >= 0:
                raise ValueError(f"SolverOptions.{f} must be >= 0, got {v}")
        if self.solver not in (None, "newton", "cg"):
            raise ValueError(f"SolverOptions.solver must be 'newton' or 'cg', got {self.solver!r}")

    def apply(self, mj_model):
        """A copy of the ``mujoco.MjModel`` with these options set (the original is left
        alone)."""
        import mujoco

        m = copy.deepcopy(mj_model)
        o = m.opt
        if self.iterations is not None:
            o.iterations = self.iterations
        if self.ls_iterations is not None:
            o.ls_iterations = self.ls_iterations
        if self.tolerance is not None:
            o.tolerance = self.tolerance
        if self.ls_tolerance is not None:
            o.ls_tolerance = self.ls_tolerance
        if self.solver is not None:
            o.solver = {
                "newton": mujoco.mjtSolver.mjSOL_NEWTON,
                "cg": mujoco.mjtSolver.mjSOL_CG,
            }[self.solver]
        if self.eulerdamp is not None:
            bit = int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)
            o.disableflags = (o.disableflags & ~bit) if self.eulerdamp else (o.disableflags | bit)
        return m

    def as_dict(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


# Chosen by measurement against MuJoCo C (README, "Physics settings";
# experiments/faithfulness.py; tests/test_physics.py): per task the fewest solver iterations
# that stay as close to MuJoCo C as brax does (one fewer fails visibly on every task), and
# one line-search iteration more than the fewest that passed. Newton and Euler damping stay
# as Brax's XMLs have them: CG and eulerdamp off both change the dynamics measurably.
FAST_OPTIONS: dict[str, SolverOptions] = {
    "hopper": SolverOptions(iterations=3, ls_iterations=2),
    "walker2d": SolverOptions(iterations=4, ls_iterations=3),
    "halfcheetah": SolverOptions(iterations=4, ls_iterations=3),
}


def model_options(mj_model) -> dict:
    """The solver options of a ``mujoco.MjModel`` as plain values (for reports)."""
    import mujoco

    o = mj_model.opt
    return {
        "iterations": int(o.iterations),
        "ls_iterations": int(o.ls_iterations),
        "tolerance": float(o.tolerance),
        "ls_tolerance": float(o.ls_tolerance),
        "solver": {
            int(mujoco.mjtSolver.mjSOL_NEWTON): "newton",
            int(mujoco.mjtSolver.mjSOL_CG): "cg",
        }.get(int(o.solver), str(int(o.solver))),
        "eulerdamp": not (int(o.disableflags) & int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP)),
    }


def require_warp() -> None:
    """Raise ``ConfigError`` naming the setting unless MuJoCo Warp can run here: jax must see
    a CUDA device and warp-lang must import. Called before any model is built."""
    import jax

    try:
        cuda = jax.devices("cuda")
    except RuntimeError:
        cuda = []
    if not cuda:
        seen = ", ".join(sorted({d.platform for d in jax.devices()}))
        raise ConfigError(
            "physics='warp' runs MuJoCo Warp, which needs a CUDA GPU; jax sees none here "
            f"(platforms: {seen}). Use physics='fast' or 'brax' on this machine."
        )
    from mujoco.mjx import warp as mjx_warp

    if not mjx_warp.WARP_INSTALLED:
        raise ConfigError(
            "physics='warp' needs warp-lang, which is not installed: "
            "pip install 'jaxpre[warp]' (mujoco-mjx[warp]==3.17.0, warp-lang 1.18.0)"
        )


def set_solver_options(brax_env, options: SolverOptions):
    """Set ``options`` on a Brax MJX env's model in place: ``brax_env.sys`` gets the MJX
    options of the changed ``MjModel`` (built by ``mjx.put_model``, so that MJX reads them
    exactly as it would from an XML) and keeps the changed ``MjModel`` as its ``mj_model``.
    Returns that ``MjModel``."""
    from mujoco import mjx

    mj_model = options.apply(brax_env.sys.mj_model)
    brax_env.sys = brax_env.sys.replace(opt=mjx.put_model(mj_model).opt, mj_model=mj_model)
    return mj_model
