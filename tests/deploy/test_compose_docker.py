"""deploy/compose.yaml is also a Docker Compose file: Debian's ``docker-compose config`` (no Docker
engine needed) validates it, alone and with deploy/compose.docker.yaml, and ``a3cqp up``'s own
reading of it keeps the local path free of container endpoints."""

from __future__ import annotations

import shutil
import subprocess

import pytest
import yaml
from stack_helpers import REPO

from services.common.keys import AXES
from services.launcher.compose import load_compose

COMPOSE = REPO / "deploy" / "compose.yaml"
DOCKER = REPO / "deploy" / "compose.docker.yaml"
DOCKERFILE = REPO / "deploy" / "Dockerfile"

needs_compose = pytest.mark.skipif(
    shutil.which("docker-compose") is None,
    reason="docker-compose not installed (deploy/install.sh --test apt-gets Debian's docker-compose; "
           "without root or apt-get it cannot be installed here)")


def compose_config(*files, profiles=()) -> dict:
    args = ["docker-compose", "-p", "a3cqp"]
    for f in files:
        args += ["-f", str(f)]
    for p in profiles:
        args += ["--profile", p]
    result = subprocess.run([*args, "config"], cwd=REPO, capture_output=True, text=True, timeout=60,
                            env={"PATH": "/usr/bin:/bin:/usr/local/bin", "HOME": "/tmp"})
    assert result.returncode == 0, result.stderr
    assert "variable is not set" not in result.stderr, result.stderr
    return yaml.safe_load(result.stdout)


@pytest.mark.system  # runs docker-compose
@needs_compose
def test_compose_yaml_alone_is_valid_docker_compose():
    services = compose_config(COMPOSE, profiles=("record",))["services"]
    assert set(services) == {"router", "sim", "controller", "agents", "job", "operator", "dashboard",
                             "recorder"}
    ports = [(int(p["published"]), int(p["target"])) for p in services["router"]["ports"]]
    assert (7447, 7447) in ports
    for name, body in services.items():
        assert body["image"] == "a3cqp:latest", name
        assert body["build"]["dockerfile"] == "deploy/Dockerfile", name
        assert body["restart"] == "on-failure", name
        assert body["deploy"]["restart_policy"]["condition"] == "on-failure", name
        test = body["healthcheck"]["test"]
        assert test[:3] == ["CMD", "a3cqp", "alive"], (name, test)
        assert body["command"][0] == "a3cqp" and body["entrypoint"] == ["env"], name
    assert services["agents"]["command"] == ["a3cqp", "agent", "--axis", "x"]


@pytest.mark.system  # runs docker-compose
@needs_compose
def test_docker_override_sets_endpoints_and_all_six_agents():
    services = compose_config(COMPOSE, DOCKER, profiles=("record",))["services"]
    agents = {n: s for n, s in services.items() if n.startswith("agents")}
    assert sorted(s["command"][-1] for s in agents.values()) == sorted(AXES)
    for name, body in agents.items():
        assert body["healthcheck"]["test"] == ["CMD", "a3cqp", "alive", f"agent-{body['command'][-1]}"]
        assert body["depends_on"] == {"controller": {"condition": "service_healthy"}}, name
    assert set(services["job"]["depends_on"]) == {"agents", *(f"agents-{a}" for a in AXES if a != "x")}
    assert services["router"]["environment"]["A3CQP_LISTEN"] == "tcp/0.0.0.0:7447"
    assert "A3CQP_CONNECT" not in services["router"]["environment"]
    for name, body in services.items():
        assert body["restart"] == "on-failure" and body["healthcheck"]["test"][0] == "CMD", name
        if name != "router":
            env = body["environment"]
            assert env["A3CQP_CONNECT"] == "tcp/router:7447", name
            assert env["A3CQP_LISTEN"] == "tcp/0.0.0.0:0", name


def test_local_path_keeps_launcher_endpoints():
    """`a3cqp up` applies `environment` over its own A3CQP_CONNECT: the base file must not set it."""
    for spec in load_compose(COMPOSE, profiles=("record",)):
        assert not {"A3CQP_CONNECT", "A3CQP_LISTEN"} & set(spec.environment), spec.name
    raw = yaml.safe_load(COMPOSE.read_text())
    assert "name" not in raw  # docker-compose 1.29 rejects a top-level name


def test_dockerfile_runs_the_readme_install():
    text = DOCKERFILE.read_text()
    assert text.startswith("#") and "FROM python:3.11-slim" in text
    assert "deploy/install.sh" in [w for line in text.splitlines() if line.startswith("RUN")
                                   for w in line.split()]
    assert 'ENTRYPOINT ["/opt/a3cqp/.venv/bin/a3cqp"]' in text
    assert "docker-compose" in (REPO / "deploy" / "install.sh").read_text()
