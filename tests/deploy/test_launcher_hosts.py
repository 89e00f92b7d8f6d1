"""`a3cqp up --hosts`: the stack split by the host groups of deploy/compose.yaml (x-a3cqp.host).

Selection and errors are unit tests of ``load_compose`` and of the CLI's argument checks; the two
last tests run a real launcher on loopback whose dependency (the router) lives "on another host":
it waits for the router's liveliness token over the bus, and fails with a clear message when it
never comes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from stack_helpers import REPO, ServiceProcess

from services import cli
from services.common.bus import ENV_CONNECT, ENV_LISTEN
from services.common.keys import AXES
from services.common.net import loopback_endpoint
from services.launcher.compose import ComposeError, load_compose

AGENTS = [f"agents-{a}" for a in AXES]


def names(specs, remote: bool | None = None) -> list[str]:
    return [s.name for s in specs if remote is None or s.remote == remote]


def write(tmp_path, text):
    path = tmp_path / "compose.yaml"
    path.write_text(text)
    return path


def test_robot_host_runs_the_1khz_loop_only():
    specs = load_compose(hosts=("robot",))
    assert names(specs) == ["router", "sim", "controller"]
    assert not any(s.remote for s in specs)


def test_edge_host_waits_for_the_robot_side_instead_of_starting_it():
    specs = load_compose(hosts=("edge",), profiles=("record",))
    assert set(names(specs, remote=False)) == {*AGENTS, "job", "operator", "dashboard", "recorder"}
    remote = {s.name: s for s in specs if s.remote}
    assert set(remote) == {"router", "controller"}  # direct dependencies only: not the sim
    assert all(s.depends_on == [] and s.hosts == ["robot"] for s in remote.values())
    assert remote["controller"].liveliness == "controller"
    order = names(specs)
    for spec in specs:
        for dep in spec.depends_on:
            assert order.index(dep) < order.index(spec.name)
    assert "recorder" not in names(load_compose(hosts=("edge",)))  # profiles still apply


def test_all_hosts_is_the_whole_stack():
    whole = load_compose(profiles=("record",))
    both = load_compose(hosts=("robot", "edge"), profiles=("record",))
    assert names(both) == names(whole) and not any(s.remote for s in both)


def test_named_services_keep_local_dependencies_and_wait_for_remote_ones():
    specs = load_compose(hosts=("edge",), only=("job",))
    assert names(specs, remote=True) == ["controller"]
    assert set(names(specs, remote=False)) == {*AGENTS, "job"}


def test_sim_and_controller_share_a_host_and_every_service_has_one():
    specs = {s.name: s for s in load_compose(profiles=("record",))}
    assert all(s.hosts for s in specs.values())
    assert specs["sim"].hosts == specs["controller"].hosts == ["robot"]


@pytest.mark.parametrize(
    "hosts, only, message",
    [
        (("robo",), (), r"unknown host 'robo'; the hosts of .*compose.yaml are: edge, robot"),
        (("edge",), ("sim",), r"service 'sim' runs on host robot, not on edge"),
        (("edge", "nope"), (), r"unknown host 'nope'"),
    ],
)
def test_host_errors_on_the_shipped_file(hosts, only, message):
    with pytest.raises(ComposeError, match=message):
        load_compose(hosts=hosts, only=only)


@pytest.mark.parametrize(
    "text, message",
    [
        ("services:\n  a: {command: x}\n", r"no service declares a host \(x-a3cqp.host\)"),
        (
            "services:\n  a: {command: x, x-a3cqp: {host: robot}}\n  b: {command: y}\n",
            r"services\.b\.x-a3cqp\.host: missing; with --hosts every service needs one of: robot",
        ),
        ("services:\n  a: {command: x, x-a3cqp: {host: Robot PC}}\n", r"services\.a\.x-a3cqp\.host"),
        ("services:\n  a: {command: x, x-a3cqp: {host: []}}\n", r"services\.a\.x-a3cqp\.host"),
    ],
)
def test_host_errors_name_the_field(tmp_path, text, message):
    with pytest.raises(ComposeError, match=message):
        load_compose(write(tmp_path, text), hosts=("robot",))


def test_a_service_may_run_on_several_hosts(tmp_path):
    path = write(
        tmp_path,
        "services:\n"
        "  relay: {command: r, x-a3cqp: {host: [robot, edge]}}\n"
        "  a: {command: x, depends_on: [relay], x-a3cqp: {host: edge}}\n",
    )
    assert names(load_compose(path, hosts=("edge",)), remote=False) == ["relay", "a"]
    assert names(load_compose(path, hosts=("robot", "edge"))) == ["relay", "a"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--hosts", "robo"], "a3cqp up: unknown host 'robo'"),
        (["--hosts", " , "], "--hosts: give at least one name"),
        (["--hosts", "edge"], "--hosts edge starts no router (it runs on host robot): give its endpoint"),
    ],
)
def test_up_refuses_before_starting_anything(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.delenv(ENV_CONNECT, raising=False)
    assert cli.main(["up", *argv, "--run-dir", str(tmp_path / "stack")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "stack" / "state.json").exists()


def up(tmp_path, endpoint: str, *extra: str) -> ServiceProcess:
    args = ["up", "--hosts", "edge", "recorder", "--profile", "record", "--connect", endpoint]
    args += ["--set", f"RECORDING={tmp_path / 'rec.mcap'}", "--run-dir", str(tmp_path / "stack"), *extra]
    return ServiceProcess(args, endpoint, env={ENV_LISTEN: "tcp/127.0.0.1:0"})


@pytest.mark.system  # a launcher and a router as processes
def test_edge_launcher_waits_for_the_router_of_another_host(tmp_path, services):
    endpoint = loopback_endpoint()
    launcher = up(tmp_path, endpoint)
    try:
        launcher.wait_for_line("waiting for its liveliness token 'router'", timeout=60)
        state = json.loads((tmp_path / "stack" / "state.json").read_text())
        assert state["services"]["recorder"]["pid"] is None  # blocked on the other host, not started
        router = services.start(["router"], endpoint, env={ENV_LISTEN: endpoint})  # "the robot PC"
        launcher.wait_for_line("alive on host robot", timeout=60)
        launcher.wait_for_line("1 services healthy (1 on other hosts alive)", timeout=60)
        state = json.loads((tmp_path / "stack" / "state.json").read_text())
        router_state = state["services"]["router"]
        assert router_state["pid"] is None and router_state["remote"] and router_state["hosts"] == ["robot"]
        recorder = state["services"]["recorder"]["pid"]
        ps = subprocess.run(
            [sys.executable, "-m", "services.cli", "ps", "--run-dir", str(tmp_path / "stack")],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert "remote (alive)" in ps.stdout, ps.stdout
        os.killpg(launcher.proc.pid, signal.SIGTERM)
        assert launcher.proc.wait(30) == 0
        with pytest.raises(ProcessLookupError):
            os.kill(recorder, 0)
        assert router.proc.poll() is None, "the launcher stopped a service of another host"
    finally:
        launcher.stop()


@pytest.mark.system  # a launcher as a process
def test_edge_launcher_names_the_host_when_its_dependency_never_comes(tmp_path):
    launcher = up(tmp_path, loopback_endpoint(), "--remote-timeout", "1")
    try:
        assert launcher.proc.wait(60) == 1
        launcher._reader.join(10)  # all of its output read
        assert "router (host robot) not alive after 1 s" in launcher.output, launcher.output
        assert "is `a3cqp up --hosts robot` running there" in launcher.output
    finally:
        launcher.stop()
