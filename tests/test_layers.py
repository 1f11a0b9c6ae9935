"""The layer order of the package: every import of every module under src/selflearn points down, and
no import circle exists anywhere (between layers or between the files of one layer).

Layers, bottom to top (a module may import its own layer and any layer below it, nothing else):

    core         selflearn.core      errors, registry, progress, figures, fileio, limits, keys
    plan         selflearn.plan      Part B search: POMDP protocol, beliefs, POMCPOW, guides, registries
    envs         selflearn.envs      Gymnasium envs and POMDP domains (register into plan's registries)
    rl | pgp     selflearn.rl, selflearn.pgp: Part A learning, Part B learned guides; siblings, never
                 importing each other
    runs         selflearn.runs      results store, executors, the one grid loop, paired statistics
    partA | partB  selflearn.partA, selflearn.partB: each paper's experiments; siblings, never
                 importing each other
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
    (0, "core", ("core",)),
    (1, "plan", ("plan",)),
    (2, "envs", ("envs",)),
    (3, "rl", ("rl",)),
    (3, "pgp", ("pgp",)),
    (4, "runs", ("runs",)),
    (5, "partA", ("partA",)),
    (5, "partB", ("partB",)),
    (6, "api", ("__init__", "agent")),
    (7, "cli", ("cli", "__main__")),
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


def imports_of(source: str, module: str, is_package: bool = False, src: Path = SRC) -> list[tuple[str, int]]:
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
              and _MODULE_STRING.fullmatch(node.value) and is_module(node.value.split(":")[0], src)):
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
        for target, line in imports_of(source, module, is_package, src):
            theirs = layer_of(resolve(target, src))
            if theirs is None:
                bad.append(f"{module}:{line} imports {target}, which is in no layer")
            elif theirs[1] != mine[1] and theirs[0] >= mine[0]:
                bad.append(f"{module}:{line} ({mine[1]}) imports {target} ({theirs[1]}): against the layer order")
    return bad


def import_graph(modules: dict[str, tuple[str, bool]], src: Path = SRC) -> dict[str, set[str]]:
    """module -> the package's modules it imports (every edge kind above; an attribute resolved to its module)."""
    graph: dict[str, set[str]] = {}
    for module, (source, is_package) in modules.items():
        targets = {resolve(t, src) if t not in modules else t for t, _ in imports_of(source, module, is_package, src)}
        graph[module] = {t for t in targets if t in modules and t != module}
    return graph


def circles(modules: dict[str, tuple[str, bool]], src: Path = SRC) -> list[list[str]]:
    """Every import circle among ``modules``: the strongly connected components of more than one module
    (Tarjan's algorithm), each sorted, so a loop inside one layer or one folder is found too."""
    graph = import_graph(modules, src)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def package_modules(src: Path = SRC) -> dict[str, tuple[str, bool]]:
    return {module_name(p, src): (p.read_text(), p.name == "__init__.py") for p in sorted(src.rglob("*.py"))}


def test_no_module_imports_against_the_layer_order():
    modules = package_modules()
    assert len(modules) > 40 and "selflearn.plan.pomcpow" in modules  # the walk sees the whole tree
    assert violations(modules) == []


def test_no_import_circle_anywhere():
    """No two modules import each other, directly or round a loop, at module level or inside a function."""
    assert circles(package_modules()) == []


def test_negative_control_a_circle_inside_one_layer_is_found(tmp_path):
    """A loop between files of one layer passes the layer check and must still fail here, however it hides
    (a function-local import, a ``module:Name`` string), and a chain without a loop must pass."""
    loop = {"selflearn.envs.a": ("from selflearn.envs import b\n", False),
            "selflearn.envs.b": ("def f():\n    from selflearn.envs.c import thing\n", False),
            "selflearn.envs.c": ('WORLD = "selflearn.envs.a:World"\n', False)}
    for module in loop:  # is_module() asks the file system: give the fake modules files
        path = tmp_path.joinpath(*module.split(".")).with_suffix(".py")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.touch()
    fake_src = tmp_path / "selflearn"
    assert violations(loop, fake_src) == []  # same layer, so the layer check alone is blind to it
    assert circles(loop, fake_src) == [["selflearn.envs.a", "selflearn.envs.b", "selflearn.envs.c"]]
    chain = dict(loop, **{"selflearn.envs.c": ("", False)})
    assert circles(chain, fake_src) == []
    # a loop across two folders of one part is found as well
    across = {"selflearn.partA.x": ("import selflearn.partA.auto.y\n", False),
              "selflearn.partA.auto.y": ("from selflearn.partA import x\n", False)}
    for module in across:
        path = tmp_path.joinpath(*module.split(".")).with_suffix(".py")
        path.parent.mkdir(parents=True, exist_ok=True)
        path.touch()
    assert circles(across, fake_src) == [["selflearn.partA.auto.y", "selflearn.partA.x"]]


def test_the_walk_finds_function_local_and_string_imports():
    """The edges the checker must see, on the real tree: a function-local import and a discover() string."""
    planning = (SRC / "partB" / "evaluator.py").read_text()
    targets = {t for t, _ in imports_of(planning, "selflearn.partB.evaluator")}
    assert {"selflearn.envs", "selflearn.pgp", "selflearn.runs.grid.run_grid"} <= targets


BAD_MODULE = '''"""A plan module that reaches up (the docstring names selflearn.cli and is no edge)."""
import numpy as np
from selflearn.core.errors import UserError           # fine: core
from . import belief                             # fine: same layer (relative)


def sneaky():
    from selflearn.partB import evaluator as planning   # function-local edge up to partB
    import importlib
    importlib.import_module("selflearn.pgp.train")   # string edge up to pgp
    return "selflearn.cli.app:app"                     # an entry-point string up to cli
'''


def test_negative_control_a_wrong_edge_fails():
    """A deliberately wrong module must fail, with every wrong edge named (function-local, importlib, string)."""
    found = violations({"selflearn.plan.bad": (BAD_MODULE, False)})
    assert len(found) == 3, found
    assert any("selflearn.partB.evaluator" in v for v in found)
    assert any("selflearn.pgp.train" in v for v in found)
    assert any("selflearn.cli.app" in v for v in found)
    # siblings never import each other, even at the same rank
    sibling = violations({"selflearn.rl.bad": ("from selflearn.pgp.networks import GuideModel\n", False)})
    assert len(sibling) == 1 and "(pgp)" in sibling[0]
    parts = violations({"selflearn.partA.bad": ("def f():\n    from selflearn.partB.verdicts import verdict\n", False),
                        "selflearn.partB.bad": ('RULE = "selflearn.partA.lookup:RULE"\n', False)})
    assert len(parts) == 2 and "(partB)" in parts[0] and "(partA)" in parts[1], parts
    # a module outside every layer is refused too
    assert violations({"selflearn.newthing": ("", False)})[0].startswith("selflearn.newthing: not in any layer")


@pytest.mark.parametrize("module,allowed", [("selflearn.pgp.guides", "selflearn.plan.guide"),
                                            ("selflearn.cli.plan", "selflearn.partB.evaluator"),
                                            ("selflearn.partB.pipeline", "selflearn.pgp.train")])
def test_edges_down_the_order_pass(module, allowed):
    assert violations({module: (f"import {allowed}\n", False)}) == []
