"""`a3cqp up --robot franka-sim|franka --robot-ip ADDR [--ft-sensor HOST]`: deploy/compose.fr3.yaml.

The service graph and the command lines of each ``--robot`` choice, as the launcher would start them
(its ``Supervisor`` replaced by one that only records what it was given: nothing starts, franka-sim
least of all), the argument errors, and the file as Docker Compose reads it (Debian's
``docker-compose config``)."""

from __future__ import annotations

import pytest
import yaml
from stack_helpers import REPO
from test_compose_docker import compose_config, needs_compose

from services import cli
from services.common.keys import AXES
from services.launcher import supervisor as supervisor_module
from services.launcher.compose import ComposeError, load_compose

FR3 = REPO / "deploy" / "compose.fr3.yaml"
AGENTS = [f"agents-{a}" for a in AXES]
ROBOT_SIDE = ["router", "franka-sim", "ftsensor", "controller"]


class Started(Exception):
    """Raised by the recording Supervisor: what ``a3cqp up`` would have started."""

    def __init__(self, specs, env):
        super().__init__("would start")
        self.specs, self.env = {s.name: s for s in specs}, env
        self.order = [s.name for s in specs]


def would_start(monkeypatch, tmp_path, *argv: str) -> Started:
    def record(specs, _run_dir, env, **_kw):
        raise Started(specs, env)

    monkeypatch.setattr(supervisor_module, "Supervisor", record)
    with pytest.raises(Started) as caught:
        cli.main(["up", *argv, "--run-dir", str(tmp_path / "stack")])
    return caught.value


def test_robot_sim_is_todays_compose_yaml(monkeypatch, tmp_path):
    up = would_start(monkeypatch, tmp_path)
    assert up.order == [s.name for s in load_compose()]
    assert {"sim", "operator"} <= set(up.order) and not {"franka-sim", "ftsensor"} & set(up.order)
    assert up.specs["controller"].command == ["a3cqp", "controller"]
    assert "ROBOT_IP" not in up.env and "FT_SENSOR_HOST" not in up.env
    same = would_start(monkeypatch, tmp_path, "--robot", "sim")
    assert same.order == up.order and same.env == up.env


def test_robot_franka_sim_starts_franka_sim_before_the_controller(monkeypatch, tmp_path):
    up = would_start(monkeypatch, tmp_path, "--robot", "franka-sim")
    assert up.order == ["router", "franka-sim", "controller", *AGENTS, "job", "dashboard"]
    s = up.specs
    assert s["franka-sim"].command == ["a3cqp", "franka-sim"] and s["franka-sim"].liveliness == "franka-sim"
    assert s["franka-sim"].depends_on == ["router"]
    assert s["controller"].command == ["a3cqp", "controller", "--robot", "franka", "--robot-ip", "127.0.0.1"]
    assert s["controller"].depends_on == ["router", "franka-sim"]
    assert s["job"].command == ["a3cqp", "job", "peg-in-hole", "--cycles", "0"]
    assert s["agents-rz"].command == ["a3cqp", "agent", "--axis", "rz"] and s["agents-rz"].depends_on == [
        "controller"]
    assert s["dashboard"].command == ["a3cqp", "dashboard", "--robot", "franka", "--port", "8080"]
    assert up.env["ROBOT_IP"] == "127.0.0.1"
    for spec in s.values():
        assert spec.restart == "on-failure", spec.name


def test_robot_franka_drives_the_arm_at_its_address_without_franka_sim(monkeypatch, tmp_path):
    up = would_start(monkeypatch, tmp_path, "--robot", "franka", "--robot-ip", "172.16.0.2")
    assert up.order == ["router", "controller", *AGENTS, "job", "dashboard"]  # no F/T: force control off
    controller = up.specs["controller"]
    assert controller.command == ["a3cqp", "controller", "--robot", "franka", "--robot-ip", "172.16.0.2"]
    assert controller.depends_on == ["router"]


def test_robot_franka_with_the_ft_sensor_biases_it_before_the_controller(monkeypatch, tmp_path):
    up = would_start(monkeypatch, tmp_path, "--robot", "franka", "--robot-ip", "172.16.0.2",
                     "--ft-sensor", "192.168.1.1", "--profile", "record", "--set", "JOB=polishing")
    assert up.order == ["router", "ftsensor", "controller", *AGENTS, "job", "dashboard", "recorder"]
    s = up.specs
    assert s["ftsensor"].command == ["a3cqp", "ftsensor", "--sensor-host", "192.168.1.1"]
    assert s["controller"].depends_on == ["router", "ftsensor"]
    assert s["job"].command[:3] == ["a3cqp", "job", "polishing"]
    assert s["recorder"].command == ["a3cqp", "record", "runs/recording.mcap", "--keys", "a3cqp/panda/**"]
    assert up.env["FT_SENSOR_HOST"] == "192.168.1.1"


def test_the_ft_sensor_never_runs_beside_the_pybullet_sim():
    """Both publish state/ft: the sim's file has no ftsensor, the FR3's no sim, whatever the profiles."""
    sim_file = yaml.safe_load((REPO / "deploy" / "compose.yaml").read_text())["services"]
    fr3_file = yaml.safe_load(FR3.read_text())["services"]
    assert "ftsensor" not in sim_file and "sim" not in fr3_file and "operator" not in fr3_file
    for body in sim_file.values():
        assert "ftsensor" not in body["command"]


@pytest.mark.parametrize("argv, message", [
    (["--robot", "franka"], "--robot franka needs --robot-ip ADDR"),
    (["--robot", "franka", "--robot-ip", " "], "--robot franka needs --robot-ip ADDR"),
    (["--robot-ip", "172.16.0.2"], "--robot-ip is for a real FR3: add --robot franka"),
    (["--ft-sensor", "192.168.1.1"], "--ft-sensor is for a real FR3"),
    (["--robot", "franka-sim", "--ft-sensor", "192.168.1.1"], "franka-sim has no F/T sensor"),
    (["--robot", "franka-sim", "--robot-ip", "10.0.0.2"], "franka-sim runs on this machine"),
    (["--robot", "franka", "--robot-ip", "172.16.0.2", "--ft-sensor", ""], "--ft-sensor: give"),
])
def test_robot_errors_exit_2_before_starting_anything(tmp_path, capsys, monkeypatch, argv, message):
    def never(*_a, **_kw):
        raise AssertionError("a3cqp up started something")

    monkeypatch.setattr(supervisor_module, "Supervisor", never)
    assert cli.main(["up", *argv, "--run-dir", str(tmp_path / "stack")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("a3cqp up: ") and message in err, err
    assert not (tmp_path / "stack" / "state.json").exists()


def test_robot_franka_sim_splits_by_host_like_the_simulator(monkeypatch, tmp_path):
    robot = would_start(monkeypatch, tmp_path, "--robot", "franka-sim", "--hosts", "robot")
    assert robot.order == ["router", "franka-sim", "controller"]
    edge = would_start(monkeypatch, tmp_path, "--robot", "franka", "--robot-ip", "172.16.0.2",
                       "--ft-sensor", "192.168.1.1", "--hosts", "edge", "--connect", "tcp/10.0.0.5:7447")
    remote = sorted(n for n, s in edge.specs.items() if s.remote)
    assert remote == ["controller", "router"]
    entries = yaml.safe_load(FR3.read_text())["services"]
    sides = {name: body["x-a3cqp"]["host"] for name, body in entries.items()}
    assert set(sides.values()) == {"robot", "edge"}
    assert [n for n, h in sides.items() if h == "robot"] == ROBOT_SIDE


def test_fr3_file_keeps_the_launcher_endpoints():
    for profiles in ((), ("franka-sim", "ft", "record")):
        for spec in load_compose(FR3, profiles=profiles):
            assert not {"A3CQP_CONNECT", "A3CQP_LISTEN"} & set(spec.environment), spec.name
    assert "name" not in yaml.safe_load(FR3.read_text())  # docker-compose 1.29 rejects a top-level name


def write(tmp_path, text):
    path = tmp_path / "compose.yaml"
    path.write_text(text)
    return path


def test_after_orders_only_what_is_enabled_and_names_a_typo(tmp_path):
    text = ("services:\n"
            "  opt: {command: o, profiles: [opt]}\n"
            "  main: {command: m, x-a3cqp: {after: [opt]}}\n")
    path = write(tmp_path, text)
    assert [(s.name, s.depends_on) for s in load_compose(path)] == [("main", [])]
    assert [(s.name, s.depends_on) for s in load_compose(path, ("opt",))] == [("opt", []), ("main", ["opt"])]
    assert [s.name for s in load_compose(path, ("opt",), only=("main",))] == ["opt", "main"]
    with pytest.raises(ComposeError, match=r"services\.main\.x-a3cqp\.after: unknown service 'nope'"):
        load_compose(write(tmp_path, "services:\n  main: {command: m, x-a3cqp: {after: [nope]}}\n"))


@pytest.mark.system  # runs docker-compose
@needs_compose
def test_fr3_compose_is_valid_docker_compose():
    services = compose_config(FR3, profiles=("franka-sim", "ft", "record"))["services"]
    assert set(services) == {"router", "franka-sim", "ftsensor", "controller", "agents", "job", "dashboard",
                             "recorder"}
    for name, body in services.items():
        assert body["image"] == "a3cqp:latest" and body["entrypoint"] == ["env"], name
        assert body["restart"] == "on-failure", name
        assert body["healthcheck"]["test"][:3] == ["CMD", "a3cqp", "alive"], name
        assert body["command"][0] == "a3cqp", name
    assert services["franka-sim"]["profiles"] == ["franka-sim"] and services["ftsensor"]["profiles"] == ["ft"]
    assert services["controller"]["command"] == ["a3cqp", "controller", "--robot", "franka", "--robot-ip",
                                                 "127.0.0.1"]
    # no depends_on a service whose profile may be off: Compose would refuse to start without it
    assert set(services["controller"]["depends_on"]) == {"router"}
    assert services["franka-sim"]["healthcheck"]["test"] == ["CMD", "a3cqp", "alive", "franka-sim"]
