"""The layers import one way (docs/architecture.md): the common layer imports no service and no
training code; no service imports the training package (torch and the trainer stay out of the
1 kHz and 100 Hz processes) or the evaluation campaigns; a service imports no other service (they
meet on the bus). Import statements only: the command line (``services/cli.py``, the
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


def test_no_service_imports_training_or_evaluation():
    def is_above(module: str) -> bool:
        return module.split(".")[0] in ("training", "evaluation")

    wrong = {path: sorted(filter(is_above, mods)) for path, mods in imports_from("services").items()
             if not path.endswith("services/cli.py")}
    assert not {p: m for p, m in wrong.items() if m}, wrong


def test_a_service_imports_no_other_service():
    packages = (REPO / "services").iterdir()
    services = [p.name for p in packages if (p / "__init__.py").exists() and p.name != "common"]
    wrong = {}
    for name in services:
        for path, mods in imports_from(f"services/{name}").items():
            other = sorted(m for m in mods if m.startswith("services.")
                           and m.split(".")[1] not in (name, "common"))
            if other:
                wrong[path] = other
    assert not wrong, wrong


def test_every_module_that_declares_a_config_section_is_registered():
    """The loader imports the modules of the ``a3cqp.config_sections`` entry points: a section
    declared anywhere else would never be validated (nor known to a3cqp.yaml)."""
    import tomllib

    from services.common.config import SECTION_MODULES_GROUP

    declared = set(tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"][
        SECTION_MODULES_GROUP].values())
    sources = [p for folder in ("services", "training", "evaluation") for p in (REPO / folder).rglob("*.py")]
    with_sections = {".".join(p.relative_to(REPO).with_suffix("").parts) for p in sources
                     if "\n@section(" in p.read_text()}
    assert with_sections - {"services.common.settings"} == declared
