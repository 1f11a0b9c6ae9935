"""The layer order of the package: every import of every module under src/selflearn points down.

Layers, bottom to top (a module may import its own layer and any layer below it, nothing else):

    base         errors, registry, progress, figures, fileio, limits   (shared helpers)
    plan         selflearn.plan      Part B search: POMDP protocol, beliefs, POMCPOW, guides, registries
    envs         selflearn.envs      Gymnasium envs and POMDP domains (register into plan's registries)
    rl | pgp     selflearn.rl, selflearn.pgp: Part A learning, Part B learned guides; siblings, never
                 importing each other
    experiments  selflearn.experiments: protocols, grids, evaluators, the PGP pipeline, reports
    api          selflearn (the package root) and selflearn.agent: the public Python API
    cli          selflearn.cli: the command line

An import edge is any way a module names another: ``import`` / ``from ... import`` at module level or
inside a function (the cycles that function-local imports hide are edges too), relative imports,
``importlib.import_module("selflearn...")`` / ``__import__`` / ``Registry.discover("selflearn...")``
with a literal name, and any other string literal that is exactly the path of one of the package's modules, or a
``module:Name`` reference to one (entry points, plugin lists). docs/architecture.md states the same order.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "selflearn"

#: (rank, layer name, top-level parts of selflearn.<part>); "__init__" is the package root itself
LAYERS = (
    (0, "base", ("errors", "registry", "progress", "figures", "fileio", "limits")),
    (1, "plan", ("plan",)),
    (2, "envs", ("envs",)),
    (3, "rl", ("rl",)),
    (3, "pgp", ("pgp",)),
    (4, "experiments", ("experiments",)),
    (5, "api", ("__init__", "agent")),
    (6, "cli", ("cli", "__main__")),
)
_LAYER_OF = {part: (rank, name) for rank, name, parts in LAYERS for part in parts}
_MODULE_STRING = re.compile(r"selflearn(\.[A-Za-z_][A-Za-z0-9_]*)+(:[A-Za-z_][A-Za-z0-9_.]*)?")
_IMPORT_CALLS = {"import_module", "__import__", "discover"}


def module_name(path: Path, src: Path = SRC) -> str:
    rel = path.relative_to(src.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer_of(module: str) -> tuple[int, str] | None:
    parts = module.split(".")
    return _LAYER_OF.get(parts[1] if len(parts) > 1 else "__init__")


def _docstring_nodes(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = getattr(node, "body", [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def imports_of(source: str, module: str, is_package: bool = False) -> list[tuple[str, int]]:
    """(imported selflearn module or attribute path, line) for every import edge of one module."""
    tree = ast.parse(source)
    package = module if is_package else module.rpartition(".")[0]
    docstrings = _docstring_nodes(tree)
    out: list[tuple[str, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            out += [(f"{base}.{a.name}", node.lineno) for a in node.names]
        elif isinstance(node, ast.Call):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", None)
            if name in _IMPORT_CALLS:
                out += [(a.value, node.lineno) for a in node.args
                        if isinstance(a, ast.Constant) and isinstance(a.value, str)]
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
              and _MODULE_STRING.fullmatch(node.value) and is_module(node.value.split(":")[0])):
            out.append((node.value.split(":")[0], node.lineno))  # a lazy reference ("selflearn.x.y:Name")
    edges = dict.fromkeys((t, line) for t, line in out if t == "selflearn" or t.startswith("selflearn."))
    return list(edges)  # once each (an import_module("...") argument is also a string constant)


def is_module(dotted: str, src: Path = SRC) -> bool:
    path = src.parent.joinpath(*dotted.split("."))
    return path.with_suffix(".py").exists() or (path / "__init__.py").exists()


def resolve(target: str, src: Path = SRC) -> str:
    """The module a dotted import names: itself if it is a module, else its package (an attribute)."""
    parts = target.split(".")
    while len(parts) > 1:
        if is_module(".".join(parts), src):
            return ".".join(parts)
        parts = parts[:-1]
    return "selflearn"


def violations(modules: dict[str, tuple[str, bool]], src: Path = SRC) -> list[str]:
    """Every edge against the layer order among ``{module: (source, is_package)}``, one line each."""
    bad = []
    for module, (source, is_package) in sorted(modules.items()):
        mine = layer_of(module)
        if mine is None:
            bad.append(f"{module}: not in any layer; add its top-level name to LAYERS (and docs/architecture.md)")
            continue
        for target, line in imports_of(source, module, is_package):
            theirs = layer_of(resolve(target, src))
            if theirs is None:
                bad.append(f"{module}:{line} imports {target}, which is in no layer")
            elif theirs[1] != mine[1] and theirs[0] >= mine[0]:
                bad.append(f"{module}:{line} ({mine[1]}) imports {target} ({theirs[1]}): against the layer order")
    return bad


def package_modules(src: Path = SRC) -> dict[str, tuple[str, bool]]:
    return {module_name(p, src): (p.read_text(), p.name == "__init__.py") for p in sorted(src.rglob("*.py"))}


def test_no_module_imports_against_the_layer_order():
    modules = package_modules()
    assert len(modules) > 40 and "selflearn.plan.pomcpow" in modules  # the walk sees the whole tree
    assert violations(modules) == []


def test_the_walk_finds_function_local_and_string_imports():
    """The edges the checker must see, on the real tree: a function-local import and a discover() string."""
    planning = (SRC / "experiments" / "planning.py").read_text()
    targets = {t for t, _ in imports_of(planning, "selflearn.experiments.planning")}
    assert {"selflearn.envs", "selflearn.pgp", "selflearn.experiments.grid.run_grid"} <= targets


BAD_MODULE = '''"""A plan module that reaches up (the docstring names selflearn.cli and is no edge)."""
import numpy as np
from selflearn.errors import UserError           # fine: base
from . import belief                             # fine: same layer (relative)


def sneaky():
    from selflearn.experiments import planning   # function-local edge up to experiments
    import importlib
    importlib.import_module("selflearn.pgp.train")   # string edge up to pgp
    return "selflearn.cli.app:app"                     # an entry-point string up to cli
'''


def test_negative_control_a_wrong_edge_fails():
    """A deliberately wrong module must fail, with every wrong edge named (function-local, importlib, string)."""
    found = violations({"selflearn.plan.bad": (BAD_MODULE, False)})
    assert len(found) == 3, found
    assert any("selflearn.experiments.planning" in v for v in found)
    assert any("selflearn.pgp.train" in v for v in found)
    assert any("selflearn.cli.app" in v for v in found)
    # siblings never import each other, even at the same rank
    sibling = violations({"selflearn.rl.bad": ("from selflearn.pgp.networks import GuideModel\n", False)})
    assert len(sibling) == 1 and "(pgp)" in sibling[0]
    # a module outside every layer is refused too
    assert violations({"selflearn.newthing": ("", False)})[0].startswith("selflearn.newthing: not in any layer")


@pytest.mark.parametrize("module,allowed", [("selflearn.pgp.guides", "selflearn.plan.guide"),
                                            ("selflearn.cli.plan", "selflearn.experiments.planning"),
                                            ("selflearn.experiments.pgp_pipeline", "selflearn.pgp.train")])
def test_edges_down_the_order_pass(module, allowed):
    assert violations({module: (f"import {allowed}\n", False)}) == []
