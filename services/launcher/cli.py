"""``a3cqp up`` / ``down`` / ``ps`` / ``logs``: the stack of ``deploy/compose.yaml`` without Docker.

``a3cqp up --robot franka-sim`` / ``--robot franka --robot-ip ADDR [--ft-sensor HOST]`` runs the stack
of ``deploy/compose.fr3.yaml`` instead (:func:`robot_stack`): the controller on an FR3 through
libfranka, franka-sim's or a real one.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

DEFAULT_RUN_DIR = Path("runs") / "stack"
ROBOTS = ("sim", "franka-sim", "franka")
FR3_COMPOSE = Path(__file__).resolve().parents[2] / "deploy" / "compose.fr3.yaml"
FRANKA_SIM_ADDRESS = "127.0.0.1"  # franka-sim listens on this machine's loopback (port 1337)


def _run_dir_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run-dir", type=Path, default=DEFAULT_RUN_DIR,
                        help=f"where logs and state live (default: {DEFAULT_RUN_DIR})")


def add_up_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("services", nargs="*", help="start only these (and what they depend on)")
    parser.add_argument("-f", "--file", type=Path, help="compose file (default: deploy/compose.yaml)")
    parser.add_argument("--profile", action="append", default=[], help="enable a compose profile")
    parser.add_argument("--robot", choices=ROBOTS, default="sim",
                        help="sim (default): the PyBullet simulator, deploy/compose.yaml; franka-sim: an "
                             "FR3 in franka-sim on this machine; franka: a real FR3 (--robot-ip); both "
                             "read deploy/compose.fr3.yaml (docs/robot.md)")
    parser.add_argument("--robot-ip", metavar="ADDR",
                        help="with --robot franka: the arm's FCI address (the Control's shop-floor network)")
    parser.add_argument("--ft-sensor", metavar="HOST",
                        help="with --robot franka: the ATI Net F/T's address; starts `a3cqp ftsensor` "
                             "(without it: no F/T, force control off)")
    parser.add_argument("--router", help="router endpoint (default: bus.router_endpoint), "
                                         "e.g. tcp/127.0.0.1:7447")
    parser.add_argument("--hosts", metavar="NAME[,NAME]",
                        help="start only the services of these host groups (x-a3cqp.host in the "
                             "compose file: robot, edge); a dependency on another host is waited "
                             "for on the bus (its liveliness token), not started")
    parser.add_argument("--connect", metavar="ENDPOINT[,ENDPOINT]",
                        help="the router the services (and the launcher) connect to (default: the "
                             "--router started here; with --hosts and no router here: $A3CQP_CONNECT)")
    parser.add_argument("--listen", metavar="ENDPOINT[,ENDPOINT]",
                        help="where the services started here listen (default: $A3CQP_LISTEN, else "
                             "loopback); across hosts an address the others reach, e.g. tcp/10.0.0.5:0")
    parser.add_argument("--remote-timeout", type=float, metavar="S",
                        help="seconds to wait for a dependency on another host (default: its "
                             "healthcheck start_period)")
    parser.add_argument("--set", action="append", default=[], metavar="VAR=VALUE",
                        help="a variable for ${VAR} in the compose file and the services' environment")
    parser.add_argument("--quiet", action="store_true", help="log to files only, not to the console")
    parser.add_argument("--no-standby", dest="standby", action="store_false",
                        help="restart a failed service as a fresh process, without the warm standby "
                             "kept beside it (one more idle process per service)")
    _run_dir_argument(parser)


def main_up(args) -> int:
    from services.common.bus import ENV_CONNECT, ENV_LISTEN, Bus, env_list
    from services.common.config import CONFIG_ENV_VAR, load_config
    from services.common.lifecycle import on_first_signal
    from services.launcher.compose import ComposeError, load_compose
    from services.launcher.supervisor import LaunchError, Supervisor

    cfg = load_config(args.config)
    router = args.router or cfg.bus.router_endpoint
    variables = dict(item.split("=", 1) for item in args.set)
    try:
        compose_file, profiles, robot_variables = robot_stack(args)
        variables.update(robot_variables)
        hosts = _names(args.hosts, "--hosts") if args.hosts is not None else ()
        specs = load_compose(compose_file, profiles, tuple(args.services), variables, hosts)
        connect = _connect(args, specs, hosts, router)
    except ComposeError as exc:
        print(f"a3cqp up: {exc}", file=sys.stderr)
        return 2
    env = {ENV_CONNECT: ",".join(connect), **variables}
    listen = _names(args.listen, "--listen") if args.listen else None
    if listen:
        env[ENV_LISTEN] = ",".join(listen)
    elif hosts and not (env_list(ENV_LISTEN) or cfg.bus.listen):
        print("a3cqp up: note: no --listen / A3CQP_LISTEN: the services listen on loopback only, "
              "so peers on other hosts cannot connect to them directly", file=sys.stderr)
    if args.config:
        env[CONFIG_ENV_VAR] = str(Path(args.config).resolve())
    starts_router = any(s.command[:2] == ["a3cqp", "router"] and not s.remote for s in specs)
    problem = already_running(args.run_dir, router if starts_router else None)
    if problem:
        print(f"a3cqp up: {problem}", file=sys.stderr)
        return 1
    args.run_dir.mkdir(parents=True, exist_ok=True)
    supervisor = Supervisor(specs, args.run_dir, env, console=not args.quiet, connect=connect,
                            remote_timeout_s=args.remote_timeout, standby=args.standby)
    # The router listens where the others connect.
    for spec in specs:
        if spec.command[:2] == ["a3cqp", "router"]:
            spec.environment.setdefault(ENV_LISTEN, router)

    on_first_signal(supervisor.stopping.set)
    bus = None
    code = 0
    try:
        first = specs[0] if specs and not specs[0].remote else None
        rest = specs[1:] if first is not None else specs
        if first is not None:
            # Start the first service (the router) before the launcher's own session connects to it.
            supervisor.start(supervisor.services[first.name])
        bus = Bus("launcher", cfg, health=False, connect=connect, listen=listen)
        bus.watch_alive(supervisor.on_alive)
        if first is not None:
            supervisor.wait_healthy(supervisor.services[first.name])
        for spec in rest:
            if supervisor.stopping.is_set():
                break
            supervisor.bring_up(supervisor.services[spec.name])
        if not supervisor.stopping.is_set():
            remote = sum(s.remote for s in specs)
            print(f"a3cqp up: {len(specs) - remote} services healthy"
                  + (f" ({remote} on other hosts alive)" if remote else "")
                  + f"; logs in {supervisor.log_dir}; Ctrl-C to stop", flush=True)
            supervisor.supervise()
    except LaunchError as exc:
        if not supervisor.stopping.is_set():
            print(f"a3cqp up: {exc}", file=sys.stderr, flush=True)
            code = 1
    finally:
        supervisor.down()
        if bus is not None:
            bus.close()
    return code


def already_running(run_dir: Path, router: str | None) -> str | None:
    """Why a new stack cannot start here, said at once: the stack of ``run_dir`` still runs (its
    launcher, or services a hard-killed launcher left), or ``router``'s port is taken."""
    state_file = run_dir / "state.json"
    if state_file.exists():
        try:
            state = json.loads(state_file.read_text())
        except (OSError, ValueError):
            state = {}
        launcher = state.get("launcher_pid")
        if launcher != os.getpid() and _is_a3cqp(launcher):
            return (f"a stack is already running from {run_dir} (launcher pid {launcher}); stop it with "
                    f"`a3cqp down --run-dir {run_dir}` (or Ctrl-C in its terminal), or start another "
                    "with its own --run-dir and --router")
        services = state.get("services", {})
        left = {name: s.get("pid") for name, s in services.items() if _is_a3cqp(s.get("pid"))}
        if left:
            listed = ", ".join(f"{name} (pid {pid})" for name, pid in left.items())
            return (f"services of an earlier stack in {run_dir} still run without their launcher: {listed}; "
                    f"`a3cqp down --run-dir {run_dir}` stops them")
    if router is not None:
        from services.common.net import endpoint_in_use

        if endpoint_in_use(router):
            return (f"the router's endpoint {router} is in use: another stack (`a3cqp ps` in its run "
                    "directory), a zenohd, or another program holds it; stop it, or give this stack "
                    "another --router")
    return None


def _is_a3cqp(pid) -> bool:
    """Whether ``pid`` is a live process of this project (not a recycled pid of something else)."""
    if not _pid_alive(pid):
        return False
    try:
        cmdline = Path(f"/proc/{int(pid)}/cmdline").read_bytes()
    except OSError:
        return True  # no /proc (not Linux): alive is all that can be known
    return b"services.cli" in cmdline or b"a3cqp" in cmdline


def robot_stack(args) -> tuple[Path | None, tuple[str, ...], dict[str, str]]:
    """The compose file, the profiles and the variables of ``--robot`` / ``--robot-ip`` /
    ``--ft-sensor`` (with ``-f``, that file).  ``--robot sim`` leaves ``deploy/compose.yaml`` as it is."""
    from services.launcher.compose import ComposeError

    robot = getattr(args, "robot", "sim") or "sim"
    ip, ft = getattr(args, "robot_ip", None), getattr(args, "ft_sensor", None)
    profiles = tuple(args.profile)
    if robot == "sim":
        if ip or ft:
            flag = "--robot-ip" if ip else "--ft-sensor"
            raise ComposeError(f"{flag} is for a real FR3: add --robot franka (the simulator has neither)")
        return args.file, profiles, {}
    if ft is not None and robot != "franka":
        raise ComposeError("--ft-sensor is for a real FR3 (--robot franka): franka-sim has no F/T sensor")
    if robot == "franka-sim":
        if ip:
            raise ComposeError(f"--robot-ip: franka-sim runs on this machine, at {FRANKA_SIM_ADDRESS}; "
                               "for an arm at another address use --robot franka --robot-ip ADDR")
        return args.file or FR3_COMPOSE, (*profiles, "franka-sim"), {"ROBOT_IP": FRANKA_SIM_ADDRESS}
    if not ip or not ip.strip():
        raise ComposeError("--robot franka needs --robot-ip ADDR, the arm's FCI address (docs/robot.md); "
                           "or --robot franka-sim for the simulated FR3")
    variables = {"ROBOT_IP": ip.strip()}
    if ft is not None:
        if not ft.strip():
            raise ComposeError("--ft-sensor: give the Net F/T's address, e.g. --ft-sensor 192.168.1.1")
        profiles += ("ft",)
        variables["FT_SENSOR_HOST"] = ft.strip()
    return args.file or FR3_COMPOSE, profiles, variables


def _names(value: str, flag: str) -> tuple[str, ...]:
    from services.launcher.compose import ComposeError

    names = tuple(n.strip() for n in value.split(",") if n.strip())
    if not names:
        raise ComposeError(f"{flag}: give at least one name, e.g. {flag} robot or {flag} robot,edge")
    return names


def _connect(args, specs, hosts: tuple[str, ...], router: str) -> list[str]:
    """Where the services connect: ``--connect``; else the router started here; else, when the
    router runs on another host (``--hosts`` without it), ``$A3CQP_CONNECT``."""
    from services.common.bus import ENV_CONNECT, env_list
    from services.launcher.compose import ComposeError

    if args.connect:
        return list(_names(args.connect, "--connect"))
    routers = [s for s in specs if s.command[:2] == ["a3cqp", "router"]]
    if not hosts or any(not s.remote for s in routers):
        return [router]
    found = env_list(ENV_CONNECT)
    if not found:
        where = f"host {'/'.join(routers[0].hosts)}" if routers else "another host"
        raise ComposeError(f"--hosts {','.join(hosts)} starts no router (it runs on {where}): "
                           f"give its endpoint with --connect tcp/<router-host>:7447 or "
                           f"{ENV_CONNECT}=tcp/<router-host>:7447")
    return found


def _state(run_dir: Path) -> dict:
    path = run_dir / "state.json"
    if not path.exists():
        raise SystemExit(f"no stack state in {run_dir} (is `a3cqp up` running there?)")
    return json.loads(path.read_text())


def _pid_alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def add_down_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the stop")
    _run_dir_argument(parser)


def main_down(args) -> int:
    state = _state(args.run_dir)
    launcher = state.get("launcher_pid")
    if _pid_alive(launcher):
        os.kill(launcher, signal.SIGTERM)
        deadline = time.monotonic() + args.timeout
        while _pid_alive(launcher) and time.monotonic() < deadline:
            time.sleep(0.05)
    # Whatever is left (a launcher killed hard): stop the services' process groups directly.
    for name, service in reversed(list(state["services"].items())):
        pid = service.get("pid")
        if _pid_alive(pid):
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(pid, sig)
                except ProcessLookupError:
                    break
                time.sleep(0.5)
            print(f"{name}: stopped")
    print("a3cqp down: stack stopped")
    return 0


def add_ps_arguments(parser: argparse.ArgumentParser) -> None:
    _run_dir_argument(parser)


def main_ps(args) -> int:
    state = _state(args.run_dir)
    print(f"{'SERVICE':<16} {'PID':>8} {'RUNNING':<8} {'STATUS':<14} {'RESTARTS':<8}  STANDBY")
    for name, service in state["services"].items():
        running = "yes" if _pid_alive(service.get("pid")) else "no"
        standby = service.get("standby_pid")
        print(f"{name:<16} {service.get('pid') or '-':>8} {running:<8} {service['status']:<14} "
              f"{service['restarts']:<8}  {standby if standby and _pid_alive(standby) else '-'}")
    return 0


def add_logs_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("name", help="service name, as `a3cqp ps` shows it")
    parser.add_argument("-n", "--lines", type=int, default=100, help="last N lines (0: all)")
    _run_dir_argument(parser)


def main_logs(args) -> int:
    state = _state(args.run_dir)
    service = state["services"].get(args.name)
    if service is None:
        print(f"a3cqp logs: no service {args.name!r}; known: {sorted(state['services'])}", file=sys.stderr)
        return 2
    lines = Path(service["log"]).read_text(errors="replace").splitlines()
    print("\n".join(lines[-args.lines:] if args.lines else lines))
    return 0
