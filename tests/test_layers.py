"""The package's layers: each module imports only from its own layer or those below it.

    0  utilities       errors, _quiet, stats, report
    1  pure pieces     losses, networks, replay, acer_replay, segments, finite,
                       demo_transitions, envs/
    2  agents          agents/ (pure init / update / act and the jitted chunk programs)
    3  drivers         train, drivers/, sweep, policies, plotting, demos/
    4  command line    cli/

Every ``import jaxpre...`` / ``from jaxpre... import`` in every module under ``jaxpre/`` is
read from its syntax tree, at module level and inside functions alike. A function-level
import of a jaxpre module is refused unless ``FUNCTION_LEVEL`` lists it with its reason.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "jaxpre"

# A module's layer: the longest matching prefix of its dotted name.
LAYERS = {
    "jaxpre": 1,  # the package root installs _quiet and exposes losses
    "jaxpre._quiet": 0,
    "jaxpre.errors": 0,
    "jaxpre.stats": 0,
    "jaxpre.report": 0,
    "jaxpre.losses": 1,
    "jaxpre.networks": 1,
    "jaxpre.replay": 1,
    "jaxpre.acer_replay": 1,
    "jaxpre.segments": 1,
    "jaxpre.finite": 1,
    "jaxpre.demo_transitions": 1,
    "jaxpre.envs": 1,
    "jaxpre.agents": 2,
    "jaxpre.train": 3,
    "jaxpre.drivers": 3,
    "jaxpre.sweep": 3,
    "jaxpre.policies": 3,
    "jaxpre.plotting": 3,
    "jaxpre.demos": 3,
    "jaxpre.cli": 4,
}

# (importing module, imported module): why the import is inside a function
FUNCTION_LEVEL = {
    ("jaxpre.envs.brax", "jaxpre.envs.mjx_pipeline"): (
        "physics='warp' only: the bare-mjx.Data pipeline builds on brax's VecEnv and is "
        "loaded only for the Warp setting"
    ),
}


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(name: str) -> int:
    best = max((k for k in LAYERS if name == k or name.startswith(k + ".")), key=len, default=None)
    if best is None:
        raise KeyError(f"{name} has no layer: add it to LAYERS")
    return LAYERS[best]


def is_module(name: str, root: Path = ROOT) -> bool:
    path = root.parent / Path(*name.split("."))
    return path.with_suffix(".py").exists() or path.is_dir()


def jaxpre_imports(path: Path, root: Path = ROOT):
    """``(imported module, line, at module level)`` for each jaxpre import in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # `from jaxpre import losses` imports the module jaxpre.losses
            names = [
                f"{node.module}.{a.name}"
                if is_module(f"{node.module}.{a.name}", root)
                else node.module
                for a in node.names
            ]
        else:
            if isinstance(node, ast.ImportFrom) and node.level:
                raise AssertionError(f"{path}:{node.lineno}: relative import")
            continue
        for n in names:
            if n == "jaxpre" or n.startswith("jaxpre."):
                yield n, node.lineno, id(node) in top


def violations(root: Path = ROOT) -> list[str]:
    bad = []
    for path in sorted(root.rglob("*.py")):
        me = module_name(path, root)
        for target, line, at_top in jaxpre_imports(path, root):
            where = f"{path.relative_to(root.parent)}:{line}"
            if layer_of(target) > layer_of(me):
                bad.append(
                    f"{where}: {me} (layer {layer_of(me)}) imports {target} "
                    f"(layer {layer_of(target)})"
                )
            if not at_top and (me, target) not in FUNCTION_LEVEL:
                bad.append(f"{where}: {me} imports {target} inside a function")
    return bad


def test_every_module_has_a_layer():
    for path in ROOT.rglob("*.py"):
        layer_of(module_name(path))


def test_no_import_runs_up_a_layer_and_none_hides_in_a_function():
    assert violations() == []


def test_the_allowed_function_level_imports_still_exist():
    seen = set()
    for path in ROOT.rglob("*.py"):
        me = module_name(path)
        seen |= {(me, t) for t, _, top in jaxpre_imports(path) if not top}
    assert set(FUNCTION_LEVEL) <= seen, set(FUNCTION_LEVEL) - seen


def test_the_check_catches_an_upward_and_a_hidden_import(tmp_path):
    pkg = tmp_path / "jaxpre"
    (pkg / "agents").mkdir(parents=True)
    (pkg / "cli").mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "train.py").write_text("")
    (pkg / "losses.py").write_text("")
    (pkg / "cli" / "__init__.py").write_text("")
    (pkg / "agents" / "__init__.py").write_text("")
    (pkg / "agents" / "x.py").write_text(
        "from jaxpre import train\n\n\ndef f():\n    from jaxpre import losses\n"
    )
    bad = violations(pkg)
    assert len(bad) == 2
    assert "jaxpre.agents.x (layer 2) imports jaxpre.train (layer 3)" in bad[0]
    assert "imports jaxpre.losses inside a function" in bad[1]


def test_the_cli_is_imported_by_nothing_below_it():
    for path in ROOT.rglob("*.py"):
        me = module_name(path)
        if me.startswith("jaxpre.cli"):
            continue
        for target, line, _ in jaxpre_imports(path):
            assert not target.startswith("jaxpre.cli"), f"{path}:{line} imports {target}"


if __name__ == "__main__":
    raise SystemExit(pytest.main([__file__, "-q"]))
