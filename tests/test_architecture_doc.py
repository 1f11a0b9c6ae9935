"""docs/architecture.md's tree gives each folder's size in lines of code: they stay within 20 % of the
code (the folder's own .py files, a subfolder on its line; blank lines, comments and docstrings not
counted), so the map keeps saying where the weight of the code is."""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "selflearn"
SKIP = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER}


def code_lines(path: Path) -> int:
    """Lines holding code: neither blank, nor only a comment, nor part of a docstring."""
    source = path.read_text()
    docs: set[int] = set()
    for node in ast.walk(ast.parse(source)):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and body:
            first = body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                docs.update(range(first.lineno, first.end_lineno + 1))
    lines: set[int] = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in SKIP:
            lines.update(n for n in range(tok.start[0], tok.end[0] + 1) if n not in docs)
    return len(lines)


def documented_sizes() -> dict[str, int]:
    """Folder (relative to src/selflearn) -> the size the tree gives it: a line ``  name/  (N)``, nested
    by its indentation."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    tree = text[text.index("src/selflearn/"):]
    sizes, parents = {}, {}
    for line in tree.splitlines()[1:]:
        if line.startswith("```"):
            break
        m = re.match(r"^( +)([a-zA-Z_]+)/ +\((\d+)\)", line)
        if m:
            depth = len(m.group(1)) // 2
            parents[depth] = m.group(2)
            sizes["/".join(parents[d] for d in range(1, depth + 1))] = int(m.group(3))
    return sizes


def test_the_trees_folder_sizes_are_the_codes():
    sizes = documented_sizes()
    folders = sorted(p.parent.relative_to(SRC).as_posix() for p in SRC.glob("*/*.py")) + \
        sorted(p.parent.relative_to(SRC).as_posix() for p in SRC.glob("*/*/*.py"))
    folders = sorted({f for f in folders if f != "data"})
    assert set(folders) <= set(sizes) | {f for f in folders if not any(SRC.joinpath(f).glob("*.py"))}, \
        f"folders the tree gives no size: {sorted(set(folders) - set(sizes))}"
    off = {}
    for folder, documented in sizes.items():
        measured = sum(code_lines(p) for p in SRC.joinpath(folder).glob("*.py"))
        if abs(measured - documented) > 0.2 * measured:
            off[folder] = (documented, measured)
    assert not off, f"docs/architecture.md folder sizes (documented, measured) to update: {off}"
