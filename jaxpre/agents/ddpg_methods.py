"""Ways to use demonstrations with DDPG, by name: each ``method`` is a point in the traced
``DDPGHyper`` space, so one vmapped sweep covers them all (``jaxpre sweep ddpg --grid
method=zhang-ma,bc,qfilter,ddpgfd,rlpd``).

- ``zhang-ma`` (default): the paper's critic hinge and expert policy term while
  pretraining, ``lambda_q = lambda_pi = 1`` (Zhang & Ma 2018).
- ``bc``: behaviour cloning of the actor (MSE to the expert action) for the same
  pretraining updates, the critic trained by TD as usual (Pomerleau 1991).
- ``qfilter``: BC only where Q(s*, a*) > Q(s*, pi(s*)), for the whole run (Nair et al.
  2018); ``qfilter-pretrain``: the same while pretraining only.
- ``ddpgfd``: demonstration transitions, with their rewards, a fixed share 0.25 of every
  replay batch for the whole run (Vecerik et al. 2017; the share is ours: the paper sets
  it through priorities).
- ``rlpd``: symmetric sampling, half of every batch demonstration transitions (Ball et
  al. 2023).
- ``none``: plain DDPG (Lillicrap et al. 2015), demonstrations unused.

A method sets only the fields it names (``MethodSpec.values``); explicit ``--set`` /
``--grid`` values of the same fields win. The segment methods keep the preset's
``pretrain_updates`` (30,000; 2,000 at the quickstart scale), which also sets the
gradient-clip phase, so ``bc`` and ``qfilter`` clip exactly like ``zhang-ma``. Three parts
change the compiled program and are static ``DDPGConfig`` flags, derived on the host from
the points (``method_flags``): ``demo_transitions`` (``demo_ratio > 0``),
``whole_run_segments`` (``lambda_qfilter > 0`` with ``qfilter_whole_run = 1``) and
``bc_terms`` (``lambda_bc > 0`` or ``lambda_qfilter > 0``).

Not implemented: DDPGfD's prioritised replay (priority bonus eps_D, importance weights) and
n-step loss; Nair et al.'s demonstration rows in the TD batch (their full recipe is
``qfilter`` plus ``demo_ratio=0.125``, one more point), their HER and resets; RLPD's
LayerNorm critic ensemble and high update-to-data ratio.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from jaxpre.agents.ddpg_config import DDPGConfig
from jaxpre.demo_transitions import demo_transitions
from jaxpre.errors import ConfigError

__all__ = [
    "METHODS",
    "MethodSpec",
    "check_method_needs",
    "method_flags",
    "method_values",
    "with_method_flags",
]


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    values: dict[str, float]  # DDPGHyper fields the method sets
    label: str  # for plots and tables
    needs_demos: bool = True


_OFF = {"lambda_q": 0.0, "lambda_pi": 0.0, "lambda_bc": 0.0, "lambda_qfilter": 0.0}
_NO_MIX = {"demo_ratio": 0.0, "qfilter_whole_run": 0.0}

METHODS: dict[str, MethodSpec] = {
    "zhang-ma": MethodSpec(
        {**_OFF, **_NO_MIX, "lambda_q": 1.0, "lambda_pi": 1.0}, "Zhang & Ma (paper)"
    ),
    "bc": MethodSpec({**_OFF, **_NO_MIX, "lambda_bc": 1.0}, "BC pretraining"),
    "qfilter": MethodSpec(
        {**_OFF, **_NO_MIX, "lambda_qfilter": 1.0, "qfilter_whole_run": 1.0},
        "Q-filtered BC, whole run",
    ),
    "qfilter-pretrain": MethodSpec(
        {**_OFF, **_NO_MIX, "lambda_qfilter": 1.0}, "Q-filtered BC, pretraining"
    ),
    "ddpgfd": MethodSpec(
        {**_OFF, **_NO_MIX, "demo_ratio": 0.25, "pretrain_updates": 0.0}, "DDPGfD (ratio 0.25)"
    ),
    "rlpd": MethodSpec(
        {**_OFF, **_NO_MIX, "demo_ratio": 0.5, "pretrain_updates": 0.0}, "RLPD sampling (0.5)"
    ),
    "none": MethodSpec(
        {**_OFF, **_NO_MIX, "pretrain_updates": 0.0}, "DDPG (no demonstrations)", False
    ),
}


def method_values(name: str) -> dict[str, float]:
    """The ``DDPGHyper`` values of method ``name``; ``ConfigError`` listing the known ones."""
    key = str(name).strip()
    if key not in METHODS:
        raise ConfigError(f"unknown method {key!r}; known methods: {', '.join(METHODS)}")
    return dict(METHODS[key].values)


def _needs_transitions(pt: Mapping) -> bool:
    return float(pt.get("demo_ratio", 0.0)) > 0


def _needs_whole_run(pt: Mapping) -> bool:
    return float(pt.get("lambda_qfilter", 0.0)) > 0 and float(pt.get("qfilter_whole_run", 0)) > 0


def _needs_bc(pt: Mapping) -> bool:
    return float(pt.get("lambda_bc", 0.0)) > 0 or float(pt.get("lambda_qfilter", 0.0)) > 0


def _who(pt: Mapping, field: str) -> str:
    if "method" in pt:
        return f"method {pt['method']!r}"
    return f"{field}={float(pt[field]):g}"


def method_flags(points: Sequence[Mapping]) -> dict[str, bool]:
    """The static ``DDPGConfig`` flags the points need (each an OR over the points):
    ``demo_transitions`` where a point has ``demo_ratio > 0``, ``whole_run_segments``
    where one has ``lambda_qfilter > 0`` and ``qfilter_whole_run = 1``, ``bc_terms`` where
    one has ``lambda_bc > 0`` or ``lambda_qfilter > 0``."""
    return {
        "demo_transitions": any(_needs_transitions(pt) for pt in points),
        "whole_run_segments": any(_needs_whole_run(pt) for pt in points),
        "bc_terms": any(_needs_bc(pt) for pt in points),
    }


def with_method_flags(config: DDPGConfig, points: Sequence[Mapping]) -> DDPGConfig:
    """``config`` with the flags of ``method_flags(points)`` turned on (a flag already on
    stays on)."""
    flags = method_flags(points)
    return dataclasses.replace(
        config,
        demo_transitions=config.demo_transitions or flags["demo_transitions"],
        whole_run_segments=config.whole_run_segments or flags["whole_run_segments"],
        bc_terms=config.bc_terms or flags["bc_terms"],
    )


def check_method_needs(config: DDPGConfig, points: Sequence[Mapping], demos) -> None:
    """Host checks across fields (``HYPER_RULES`` checks one field at a time). ``points``
    are mappings of ``DDPGHyper`` values, each with an optional ``method`` name for the
    messages. Raises ``ConfigError`` when a point needs demonstrations and ``demos`` is
    None (a named method other than ``none``, or nonzero ``lambda_bc``, ``lambda_qfilter``
    or ``demo_ratio``), or needs a static flag that ``config`` lacks; and
    ``jaxpre.demo_transitions.DemoTransitionError`` (naming the method) when
    ``demo_ratio > 0`` and the demonstrations cannot give transitions (no rewards)."""
    for pt in points:
        if demos is None:
            if "method" in pt and pt["method"] in METHODS and METHODS[pt["method"]].needs_demos:
                raise ConfigError(f"method {pt['method']!r} needs demonstrations (--demos FILE)")
            for f in ("lambda_bc", "lambda_qfilter", "demo_ratio"):
                if float(pt.get(f, 0.0)) > 0:
                    raise ConfigError(f"{_who(pt, f)} needs demonstrations (--demos FILE)")
        if _needs_transitions(pt) and not config.demo_transitions:
            raise ConfigError(
                f"{_who(pt, 'demo_ratio')} samples demonstration transitions and needs the "
                "static DDPGConfig flag demo_transitions (--set demo_transitions=true)"
            )
        if _needs_bc(pt) and not config.bc_terms:
            f = "lambda_bc" if float(pt.get("lambda_bc", 0.0)) > 0 else "lambda_qfilter"
            raise ConfigError(
                f"{_who(pt, f)} trains the actor by behaviour cloning and needs the static "
                "DDPGConfig flag bc_terms (--set bc_terms=true)"
            )
        if _needs_whole_run(pt) and not config.whole_run_segments:
            raise ConfigError(
                f"{_who(pt, 'lambda_qfilter')} keeps the Q-filter after pretraining and needs "
                "the static DDPGConfig flag whole_run_segments (--set whole_run_segments=true)"
            )
    if demos is not None and config.demo_transitions:
        first = next((pt for pt in points if _needs_transitions(pt)), {})
        demo_transitions(demos, str(first.get("method", "demo_transitions")))
