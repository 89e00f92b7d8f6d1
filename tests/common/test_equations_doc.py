"""docs/equations.md names only what exists: every `module:qualname` imports and resolves, every
`tests/...py::test_name` is a test function defined in that file."""

import ast
import importlib
import re
from functools import cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
DOC = REPO / "docs" / "equations.md"
FUNC = re.compile(r"`([A-Za-z_][\w.]*):([A-Za-z_][\w.]*)`")
TEST = re.compile(r"`(tests/[\w/]+\.py)::([\w:]+)`")


def table_rows() -> list[list[str]]:
    """The cells of the table's body rows (header and separator left out)."""
    rows = [line.strip() for line in DOC.read_text().splitlines() if line.strip().startswith("|")]
    return [[c.strip() for c in row.strip("|").split("|")] for row in rows[2:]]


def refs(pattern: re.Pattern) -> list[tuple[str, str]]:
    return sorted(set(pattern.findall(DOC.read_text())))


def test_the_table_has_one_row_per_equation_with_its_function_and_test():
    rows = table_rows()
    assert len(rows) >= 20
    for cells in rows:
        assert len(cells) == 4, cells
        equation, function, tests, _note = cells
        assert re.search(r"eq\. \d+", equation, re.IGNORECASE), equation
        assert FUNC.search(function), f"no `module:qualname` for {equation!r}"
        assert TEST.search(tests) or tests == "none", f"no `tests/...::test` for {equation!r}"


@pytest.mark.parametrize("module, qualname", refs(FUNC), ids=lambda v: v)
def test_listed_function_exists(module, qualname):
    obj = importlib.import_module(module)
    for part in qualname.split("."):
        assert hasattr(obj, part), f"{module}:{qualname}: no {part!r}"
        obj = getattr(obj, part)


@cache
def _definitions(path: str) -> frozenset[str]:
    """Test functions of a file: ``name`` at module level, ``Class::name`` in classes."""
    tree = ast.parse((REPO / path).read_text())
    names = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            names.add(node.name)
        elif isinstance(node, ast.ClassDef):
            names.update(f"{node.name}::{f.name}" for f in node.body
                         if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef))
    return frozenset(n for n in names if n.split("::")[-1].startswith("test"))


@pytest.mark.parametrize("path, name", refs(TEST), ids=lambda v: v)
def test_listed_test_exists(path, name):
    assert (REPO / path).is_file(), path
    assert name in _definitions(path), f"{path} defines no test {name!r}"
