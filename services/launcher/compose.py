"""Reading ``deploy/compose.yaml``: a docker-compose-style description of the stack.

The file keeps to the Compose specification so that Docker Compose reads it too; what only
``a3cqp up`` needs sits in ``x-a3cqp`` extension fields:

- ``x-a3cqp.replicas``: ``{VAR: [values]}`` starts one process per value (``agents`` → ``agents-x``,
  …) with ``${VAR}`` substituted in the command and set in the environment;
- ``x-a3cqp.liveliness``: the liveliness token that proves the service healthy (default: the
  service's own name), checked natively instead of running the healthcheck command;
- ``x-a3cqp.local_command``: the command to run without Docker, when it differs;
- ``x-a3cqp.host``: the host group (a name, or a list of names) the service runs on, for
  ``a3cqp up --hosts robot`` / ``--hosts edge``: see :func:`load_compose`;
- ``x-a3cqp.after``: services to start (and wait healthy) first *when they are enabled*, a
  ``depends_on`` on a service of a profile that may be off (deploy/compose.fr3.yaml: the controller
  after ``franka-sim``). Compose's own ``depends_on`` on it would fail without the profile, and its
  ``required: false`` is beyond Debian's docker-compose 1.29.

``restart`` (``no`` / ``on-failure`` / ``always``) and ``deploy.restart_policy`` (``delay``,
``max_attempts``) give the restart policy; ``depends_on`` (list or long form) the order.
``cpu_shares`` (Compose's relative CPU weight, 1024 by default) becomes the process's nice value,
the same weight ratio in Linux's scheduler (:func:`nice_for_shares`): Docker gives the container
that weight, ``a3cqp up`` starts the process with ``nice``.  Below 1024 only: an unprivileged user
cannot raise a priority, so the 1 kHz loop keeps the default and the rest yields to it.
"""

from __future__ import annotations

import math
import re
import shlex
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

DEFAULT_COMPOSE = Path(__file__).resolve().parents[2] / "deploy" / "compose.yaml"
_VAR = re.compile(r"\$\{(\w+)(?::?-([^}]*))?\}")
_HOST = re.compile(r"[a-z][a-z0-9_-]*")


class ComposeError(ValueError):
    """The compose file is invalid; the message names the service and the field."""


@dataclass
class ServiceSpec:
    name: str
    command: list[str]
    depends_on: list[str] = field(default_factory=list)
    environment: dict[str, str] = field(default_factory=dict)
    restart: str = "no"
    restart_delay_s: float = 1.0
    max_attempts: int = 5
    liveliness: str | None = None
    health_timeout_s: float = 60.0
    profiles: list[str] = field(default_factory=list)
    group: str = ""  # the compose entry it came from (replicas share one)
    hosts: list[str] = field(default_factory=list)  # x-a3cqp.host; empty: not declared
    remote: bool = False  # runs on another host: only waited for (liveliness), never started here
    nice: int = 0  # from cpu_shares
    after: list[str] = field(default_factory=list)  # x-a3cqp.after: depends_on when enabled


def _duration(value, where: str) -> float:
    if isinstance(value, (int, float)):
        return float(value)
    match = re.fullmatch(r"\s*([\d.]+)\s*(ms|s|m)?\s*", str(value))
    if not match:
        raise ComposeError(f"{where}: {value!r} is not a duration like 500ms, 2s or 1m")
    number, unit = float(match.group(1)), match.group(2) or "s"
    return number * {"ms": 1e-3, "s": 1.0, "m": 60.0}[unit]


def _substitute(text: str, env: dict[str, str]) -> str:
    return _VAR.sub(lambda m: env.get(m.group(1), m.group(2) or ""), text)


def _command(value, where: str) -> list[str]:
    if isinstance(value, str):
        return shlex.split(value)
    if isinstance(value, list) and value and all(isinstance(v, (str, int, float)) for v in value):
        return [str(v) for v in value]
    raise ComposeError(f"{where}: command must be a string or a non-empty list of strings")


def _depends(value, where: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, list):
        return [str(v) for v in value]
    if isinstance(value, dict):
        return list(value)
    raise ComposeError(f"{where}: depends_on must be a list or a mapping")


def _environment(value, where: str) -> dict[str, str]:
    if value is None:
        return {}
    if isinstance(value, dict):
        return {str(k): "" if v is None else str(v) for k, v in value.items()}
    if isinstance(value, list):
        env = {}
        for item in value:
            key, _, val = str(item).partition("=")
            env[key] = val
        return env
    raise ComposeError(f"{where}: environment must be a mapping or a list of KEY=VALUE")


DEFAULT_SHARES = 1024
NICE_WEIGHT_STEP = 1.25  # Linux CFS: each nice level is a ~1.25x smaller share of the CPU
MAX_NICE = 19


def nice_for_shares(value, where: str) -> int:
    """The nice value with the weight ratio ``cpu_shares / 1024`` (0 for the default or above)."""
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, int) or value < 2:
        raise ComposeError(f"{where}: {value!r} is not a CPU weight (an integer >= 2; default 1024)")
    if value >= DEFAULT_SHARES:
        return 0
    return min(MAX_NICE, round(math.log(DEFAULT_SHARES / value) / math.log(NICE_WEIGHT_STEP)))


def _hosts(value, where: str) -> list[str]:
    if value is None:
        return []
    names = [value] if isinstance(value, str) else value
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and _HOST.fullmatch(n)
                                                            for n in names):
        raise ComposeError(f"{where}: {value!r} is not a host name (lower case, e.g. robot) "
                           "or a non-empty list of them")
    return list(names)


def _expand(name: str, body: dict, base_env: dict[str, str]) -> list[ServiceSpec]:
    where = f"services.{name}"
    if not isinstance(body, dict):
        raise ComposeError(f"{where}: must be a mapping")
    ext = body.get("x-a3cqp") or {}
    raw_command = ext.get("local_command", body.get("command"))
    if raw_command is None:
        raise ComposeError(f"{where}.command: missing")
    command = _command(raw_command, f"{where}.command")
    restart = str(body.get("restart", "no"))
    if restart not in ("no", "on-failure", "always", "unless-stopped"):
        raise ComposeError(f"{where}.restart: {restart!r} is not no, on-failure, always or unless-stopped")
    policy = (body.get("deploy") or {}).get("restart_policy") or {}
    health = body.get("healthcheck") or {}
    replicas = ext.get("replicas") or {}
    hosts = _hosts(ext.get("host"), f"{where}.x-a3cqp.host")
    nice = nice_for_shares(body.get("cpu_shares"), f"{where}.cpu_shares")
    if len(replicas) > 1:
        raise ComposeError(f"{where}.x-a3cqp.replicas: one variable at most")
    values = [(None, None)]
    if replicas:
        ((var, items),) = replicas.items()
        if not isinstance(items, list) or not items:
            raise ComposeError(f"{where}.x-a3cqp.replicas.{var}: must be a non-empty list")
        values = [(var, str(v)) for v in items]
    specs = []
    for var, value in values:
        env = dict(_environment(body.get("environment"), f"{where}.environment"))
        if var:
            env[var] = value
        lookup = {**base_env, **env}
        instance = f"{name}-{value}" if var else name
        liveliness = ext.get("liveliness", instance)
        specs.append(ServiceSpec(
            name=instance,
            command=[_substitute(part, lookup) for part in command],
            depends_on=_depends(body.get("depends_on"), f"{where}.depends_on"),
            environment={k: _substitute(v, lookup) for k, v in env.items()},
            restart=restart,
            restart_delay_s=_duration(policy.get("delay", "1s"), f"{where}.deploy.restart_policy.delay"),
            max_attempts=int(policy.get("max_attempts", 5)),
            liveliness=_substitute(str(liveliness), lookup) if liveliness else None,
            health_timeout_s=_duration(health.get("start_period", "60s"),
                                       f"{where}.healthcheck.start_period"),
            profiles=[str(p) for p in body.get("profiles", [])],
            group=name,
            hosts=hosts,
            nice=nice,
            after=_depends(ext.get("after"), f"{where}.x-a3cqp.after"),
        ))
    return specs


def load_compose(path: str | Path | None = None, profiles: tuple[str, ...] = (),
                 only: tuple[str, ...] = (), base_env: dict[str, str] | None = None,
                 hosts: tuple[str, ...] = ()) -> list[ServiceSpec]:
    """The services to start, in dependency order (a service after all it depends on).

    ``profiles`` enables the services of those Compose profiles (services without a profile are
    always on); ``only`` keeps the named services (entry or instance names) and their dependencies.

    ``hosts`` keeps the services whose ``x-a3cqp.host`` is one of them (then every service must
    declare one).  A dependency on a service of another host is not followed further: it is
    returned with ``remote=True`` and no dependencies of its own, so that the launcher waits for
    its liveliness token on the bus instead of starting it.
    """
    path = Path(path or DEFAULT_COMPOSE)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ComposeError(f"{path}: no such file") from None
    except yaml.YAMLError as exc:
        raise ComposeError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("services"), dict):
        raise ComposeError(f"{path}: needs a top-level `services:` mapping")
    specs: dict[str, ServiceSpec] = {}
    declared: set[str] = set()
    entries = {str(name) for name in doc["services"]}
    for name, body in doc["services"].items():
        for spec in _expand(str(name), body, base_env or {}):
            for dep in spec.after:
                if dep not in entries:
                    raise ComposeError(f"services.{name}.x-a3cqp.after: unknown service {dep!r}")
            declared.update(spec.hosts)
            if spec.profiles and not set(spec.profiles) & set(profiles):
                continue
            specs[spec.name] = spec
    groups: dict[str, list[str]] = {}
    for spec in specs.values():
        groups.setdefault(spec.group, []).append(spec.name)
    for spec in specs.values():
        resolved = []
        for dep in spec.depends_on:
            if dep not in groups:
                raise ComposeError(f"services.{spec.group}.depends_on: unknown service {dep!r}")
            resolved += groups[dep]
        for dep in spec.after:  # only when enabled (its profile on)
            resolved += [n for n in groups.get(dep, []) if n not in resolved]
        spec.depends_on = resolved
    local = set(specs)
    if hosts:
        _check_hosts(path, hosts, declared, specs.values())
        local = {n for n, s in specs.items() if set(s.hosts) & set(hosts)}
    if not (only or hosts):
        return _topological(specs)
    todo = [n for o in only for n in groups.get(o, [o])] if only else [n for n in specs if n in local]
    for name in todo:
        if name not in specs:
            raise ComposeError(f"unknown service {name!r}; known: {sorted(specs)}")
        if name not in local:
            raise ComposeError(f"service {name!r} runs on host {', '.join(specs[name].hosts)}, "
                               f"not on {', '.join(hosts)}")
    wanted: dict[str, ServiceSpec] = {}
    while todo:
        name = todo.pop()
        if name in wanted:
            continue
        if name in local:
            wanted[name] = specs[name]
            todo += specs[name].depends_on
        else:
            wanted[name] = replace(specs[name], remote=True, depends_on=[])
    return _topological({n: wanted[n] for n in specs if n in wanted})


def _check_hosts(path: Path, hosts: tuple[str, ...], declared: set[str], specs) -> None:
    if not declared:
        raise ComposeError(f"{path}: no service declares a host (x-a3cqp.host), so --hosts "
                           f"{','.join(hosts)} cannot split it")
    for host in hosts:
        if host not in declared:
            raise ComposeError(f"unknown host {host!r}; the hosts of {path} are: "
                               f"{', '.join(sorted(declared))}")
    for spec in specs:
        if not spec.hosts:
            raise ComposeError(f"services.{spec.group}.x-a3cqp.host: missing; with --hosts every "
                               f"service needs one of: {', '.join(sorted(declared))}")


def _topological(specs: dict[str, ServiceSpec]) -> list[ServiceSpec]:
    order: list[ServiceSpec] = []
    state: dict[str, int] = {}

    def visit(name: str, chain: tuple[str, ...]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            raise ComposeError(f"depends_on cycle: {' -> '.join(chain + (name,))}")
        state[name] = 1
        for dep in specs[name].depends_on:
            visit(dep, chain + (name,))
        state[name] = 2
        order.append(specs[name])

    for name in specs:
        visit(name, ())
    return order
