"""The layers import one way (docs/architecture.md): the common layer imports no service and no
training code, and no service imports the training package (torch and the trainer stay out of the
1 kHz and 100 Hz processes). Import statements only: the command line (``services/cli.py``, the
top layer) and the config's section registry name modules by string."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def imported_modules(path: Path) -> set[str]:
    """Every module a file imports, at its top or inside a function."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def imports_from(folder: str) -> dict[str, set[str]]:
    return {str(p.relative_to(REPO)): imported_modules(p) for p in sorted((REPO / folder).rglob("*.py"))}


def test_the_common_layer_imports_no_service():
    above = {f"services.{p.name}" for p in (REPO / "services").iterdir() if p.is_dir() and p.name != "common"}
    def is_above(module: str) -> bool:
        return module.split(".")[0] == "training" or ".".join(module.split(".")[:2]) in above

    wrong = {path: sorted(filter(is_above, mods)) for path, mods in imports_from("services/common").items()}
    assert not {p: m for p, m in wrong.items() if m}, wrong


def test_no_service_imports_the_training_package():
    wrong = {path: sorted(m for m in mods if m == "training" or m.startswith("training."))
             for path, mods in imports_from("services").items() if not path.endswith("services/cli.py")}
    assert not {p: m for p, m in wrong.items() if m}, wrong
