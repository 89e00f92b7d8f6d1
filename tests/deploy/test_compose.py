import sys

import pytest

from services.launcher.compose import ComposeError, load_compose, nice_for_shares
from services.launcher.supervisor import resolve_command


def test_shipped_compose_expands_and_orders():
    specs = load_compose()
    names = [s.name for s in specs]
    assert names[0] == "router"
    agents = [n for n in names if n.startswith("agents-")]
    assert agents == ["agents-x", "agents-y", "agents-z", "agents-rx", "agents-ry", "agents-rz"]
    for spec in specs:  # every service after everything it depends on
        for dep in spec.depends_on:
            assert names.index(dep) < names.index(spec.name)
    by_name = {s.name: s for s in specs}
    assert by_name["agents-rz"].command == ["a3cqp", "agent", "--axis", "rz"]
    assert by_name["agents-rz"].liveliness == "agent-rz"
    assert by_name["sim"].restart == "on-failure"
    assert "recorder" not in by_name  # profile "record" is off by default
    assert "recorder" in {s.name for s in load_compose(profiles=("record",))}


def test_only_keeps_dependencies():
    names = [s.name for s in load_compose(only=("controller",))]
    assert names == ["router", "sim", "controller"]


def test_variables_are_substituted():
    specs = {s.name: s for s in load_compose(base_env={"SCENE": "polishing"})}
    assert specs["sim"].command[-1] == "polishing"


def write(tmp_path, text):
    path = tmp_path / "compose.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, message", [
    ("services:\n  a: {command: x, depends_on: [b]}\n  b: {command: y, depends_on: [a]}\n", "cycle"),
    ("services:\n  a: {command: x, depends_on: [nope]}\n", "unknown service 'nope'"),
    ("services:\n  a: {command: x, restart: sometimes}\n", r"services\.a\.restart"),
    ("services:\n  a: {image: x}\n", r"services\.a\.command: missing"),
    ("services:\n  a: {command: x, deploy: {restart_policy: {delay: soon}}}\n", "delay"),
    ("nothing: here\n", "services"),
])
def test_errors_name_the_field(tmp_path, text, message):
    with pytest.raises(ComposeError, match=message):
        load_compose(write(tmp_path, text))


def test_cpu_shares_become_nice_values_with_the_same_weight_ratio(tmp_path):
    assert [nice_for_shares(v, "w") for v in (None, 1024, 4096, 512, 256, 2)] == [0, 0, 0, 3, 6, 19]
    specs = {s.name: s for s in load_compose(write(tmp_path, (
        "services:\n  loop: {command: a3cqp sim}\n  view: {command: a3cqp dashboard, cpu_shares: 256}\n")))}
    assert (specs["loop"].nice, specs["view"].nice) == (0, 6)
    assert resolve_command(["a3cqp", "dashboard"], 6)[:4] == ["nice", "-n", "6", sys.executable]
    assert resolve_command(["a3cqp", "sim"])[0] == sys.executable
    for bad in ("lots", 1, True, 0.5):
        with pytest.raises(ComposeError, match=r"services\.view\.cpu_shares"):
            load_compose(write(tmp_path, f"services:\n  view: {{command: x, cpu_shares: {bad}}}\n"))
