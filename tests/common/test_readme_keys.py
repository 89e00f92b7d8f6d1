"""The README's key table ("## Architecture") says what ``services.common.keys.KEY_TABLE`` says.

Each row of the table names one or more keys (backticked, comma-separated, placeholders written
``<axis>``), who sends them to whom, their rate and their message. Every key of the code must have
a row and every key of the table must exist in the code; for each key the row's route, rate and
message must be the code's (a row may list several keys only where those agree).
"""

from __future__ import annotations

import re
from pathlib import Path

from services.common.keys import ALIVE_SUFFIX, KEY_TABLE

README = Path(__file__).resolve().parents[2] / "README.md"
HEADER = "| key (under `a3cqp/<robot>/`) |"
CELL_SPLIT = re.compile(r"(?<!\\)\|")  # a cell may hold an escaped pipe (\|)
BACKTICKED = re.compile(r"`([^`]+)`")


def _key(text: str) -> str:
    """README spelling -> code spelling: ``agent/<axis>/out`` -> ``agent/{axis}/out``."""
    return re.sub(r"<(\w+)>", r"{\1}", text.strip())


def _route(text: str) -> str:
    return " ".join(text.replace("→", "->").split())


def _words(text: str) -> str:
    return " ".join(text.split())


def architecture_section(text: str) -> str:
    start = text.index("\n## Architecture\n")
    end = text.find("\n## ", start + 1)
    return text[start:] if end < 0 else text[start:end]


def readme_rows(text: str) -> list[tuple[list[str], str, str, str]]:
    """(keys, route, rate, message cell) of every row of the key table in README text."""
    lines = architecture_section(text).splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(HEADER))
    rows = []
    for line in lines[start + 2:]:  # past the header and the |---| line
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in CELL_SPLIT.split(line.strip())[1:-1]]
        assert len(cells) == 4, f"a key table row needs 4 cells: {line}"
        keys = [_key(k) for k in BACKTICKED.findall(cells[0])]
        assert keys, f"a key table row names no key: {line}"
        rows.append((keys, cells[1], cells[2], cells[3]))
    return rows


def key_table_problems(text: str) -> list[str]:
    """Every disagreement between the README text's key table and KEY_TABLE (empty: none)."""
    code = {spec.suffix: spec for spec in KEY_TABLE.values()}
    problems, seen = [], set()
    for keys, route, rate, message in readme_rows(text):
        named = set(BACKTICKED.findall(message))
        for key in keys:
            if key in seen:
                problems.append(f"{key}: in more than one row of the README")
            seen.add(key)
            spec = code.get(key)
            if spec is None:
                problems.append(f"{key}: in the README, not in services/common/keys.py")
                continue
            if _route(route) != _route(spec.route):
                problems.append(f"{key}: route {route!r} in the README, {spec.route!r} in the code")
            if _words(rate) != _words(spec.rate):
                problems.append(f"{key}: rate {rate!r} in the README, {spec.rate!r} in the code")
            if spec.message.__name__ not in named:
                problems.append(f"{key}: the README's message cell does not name `{spec.message.__name__}`")
    problems += [f"{key}: in services/common/keys.py, not in the README" for key in code if key not in seen]
    return problems


def test_readme_key_table_matches_the_code():
    assert key_table_problems(README.read_text()) == []


def test_readme_names_the_liveliness_tokens():
    alive = ALIVE_SUFFIX.replace("{", "<").replace("}", ">")
    assert f"`{alive}`" in architecture_section(README.read_text())


def test_the_check_catches_a_wrong_table():
    text = README.read_text()
    assert key_table_problems(text.replace("| `state/ft` |", "| `state/force` |"))  # renamed key
    assert key_table_problems(text.replace("| `state/scene` | sim → dashboard | 30 Hz |",
                                           "| `state/scene` | sim → dashboard | 10 Hz |"))  # rate
    missing = "\n".join(line for line in text.splitlines() if not line.startswith("| `cmd/torque` |"))
    assert key_table_problems(missing) == ["cmd/torque: in services/common/keys.py, not in the README"]
    extra = text.replace("| `state/ft` |", "| `state/ft`, `state/imu` |")
    assert key_table_problems(extra) == ["state/imu: in the README, not in services/common/keys.py"]
