"""Who may do what on the bus: one identity per process, per robot.

Each running process has its own identity, never shared: ``sim``, ``controller``, one agent per
axis (``agent-x`` … ``agent-rz``), ``job``, ``operator``, ``dashboard``, ``recorder``, ``trainer``,
``eval`` (evaluation campaigns, the only reader of ``truth/*``) and ``monitor`` (the launcher and
``a3cqp alive``: watches, publishes nothing).  Its name is its certificate's common name (mutual
TLS) or its user name (the user/password fallback): ``<service>.<robot>.a3cqp``.

:func:`rights` is the one table of what an identity may do, every key under its own robot's
``a3cqp/<robot>/``: the keys it may ``publish`` (put), ``subscribe`` to (declare a subscriber),
``receive`` (the router forwards puts of these keys to it; default: what it subscribes to), the
services whose liveliness it may ``watch`` (subscribe to and query), and its own health key and
liveliness token.  Nobody may declare a queryable, reply or delete: no service serves queries.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from services.common.keys import AXES, ROOT

SUFFIX = "a3cqp"
ROBOT_NAME = re.compile(r"[A-Za-z0-9_-]{1,32}")

# The keys under a3cqp/<robot>/ that a whole-bus reader (the recorder) may receive: everything but
# the ground truth, which only evaluation reads.
EVERYTHING_BUT_TRUTH = ("state/**", "cmd/**", "agent/**", "controller/**", "operator/**", "sim/**",
                        "job/**", "health/**", "train/**")


@dataclass(frozen=True)
class Rights:
    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    receive: tuple[str, ...] | None = None  # None: the same as subscribe
    watch: tuple[str, ...] = ()             # liveliness of these services ("*": all)
    health: bool = True                     # publishes health/<own name>, announces alive/<own name>

    @property
    def received(self) -> tuple[str, ...]:
        return self.subscribe if self.receive is None else self.receive


def _agent(axis: str) -> Rights:
    return Rights(publish=(f"agent/{axis}/out", f"train/rollouts/agent-{axis}"),
                  subscribe=("agent/obs", "train/policy"))


RIGHTS: dict[str, Rights] = {
    "sim": Rights(publish=("state/joints", "state/ft", "state/scene", "truth/*"),
                  subscribe=("cmd/torque", "operator/wrench", "sim/control"), watch=("controller",)),
    "controller": Rights(publish=("cmd/torque", "agent/obs", "controller/status"),
                         subscribe=("state/joints", "state/ft", "job/target", "agent/*/out"),
                         watch=("*",)),
    **{f"agent-{axis}": _agent(axis) for axis in AXES},
    "job": Rights(publish=("job/target", "job/event"), subscribe=("controller/status", "job/control")),
    "operator": Rights(publish=("operator/wrench",), subscribe=("controller/status",)),
    "dashboard": Rights(publish=("operator/wrench", "sim/control", "job/control"),
                        subscribe=("state/scene", "controller/status", "health/*",
                                   "job/event"), watch=("*",)),
    "recorder": Rights(subscribe=("**",), receive=EVERYTHING_BUT_TRUTH),
    "trainer": Rights(publish=("train/policy",), subscribe=("train/rollouts/*",)),
    "eval": Rights(publish=("job/control", "sim/control"),
                   subscribe=("job/event", "truth/*", "controller/status"), watch=("*",), health=False),
    "monitor": Rights(subscribe=("health/*",), watch=("*",), health=False),
}


@dataclass(frozen=True)
class Identity:
    robot: str
    service: str
    rights: Rights = field(repr=False)

    @property
    def name(self) -> str:
        """Certificate common name and user name."""
        return f"{self.service}.{self.robot}.{SUFFIX}"

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.robot}"

    def keys(self, suffixes) -> list[str]:
        return [f"{self.prefix}/{s}" for s in suffixes]

    def publish_keys(self) -> list[str]:
        own = [f"health/{self.service}"] if self.rights.health else []
        return self.keys((*self.rights.publish, *own))

    def token_keys(self) -> list[str]:
        return self.keys([f"alive/{self.service}"]) if self.rights.health else []

    def watch_keys(self) -> list[str]:
        own = (self.service,) if self.rights.health and "*" not in self.rights.watch else ()
        return self.keys(f"alive/{s}" for s in (*self.rights.watch, *own))


def check_robot(robot: str) -> str:
    if not ROBOT_NAME.fullmatch(robot):
        raise ValueError(f"robot name {robot!r}: use 1-32 letters, digits, '-' or '_'")
    return robot


def identities(robot: str) -> list[Identity]:
    """Every identity of one robot, in the table's order."""
    check_robot(robot)
    return [Identity(robot, service, rights) for service, rights in RIGHTS.items()]


def identity(robot: str, service: str) -> Identity:
    if service not in RIGHTS:
        raise KeyError(f"no identity {service!r}; known: {', '.join(RIGHTS)}")
    return Identity(check_robot(robot), service, RIGHTS[service])
