"""The one table of key expressions of the system (the README prints it).

Every key lives under ``a3cqp/<robot>/``; :class:`Keys` builds them for one robot, and
:data:`KEY_TABLE` documents each one (who publishes it, who reads it, at which rate, with
which message), for the README, the recorder and the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

from a3cqp.v1 import agent_pb2, control_pb2, health_pb2, job_pb2, robot_pb2, state_pb2, train_pb2

ROOT = "a3cqp"
AXES = ("x", "y", "z", "rx", "ry", "rz")


@dataclass(frozen=True)
class KeySpec:
    suffix: str        # under a3cqp/<robot>/; "{axis}", "{service}", "{worker}" are placeholders
    message: type
    route: str         # from -> to
    rate: str


KEY_TABLE: dict[str, KeySpec] = {
    "joints": KeySpec("state/joints", state_pb2.JointState, "sim -> controller (recorder)", "1 kHz"),
    "ft": KeySpec("state/ft", state_pb2.FtWrench, "sim -> controller", "1 kHz"),
    "scene": KeySpec("state/scene", state_pb2.ScenePoses, "sim -> dashboard", "30 Hz"),
    "truth": KeySpec("truth/{scene}", state_pb2.Truth, "sim -> evaluation only", "100 Hz"),
    "cmd_torque": KeySpec("cmd/torque", control_pb2.TorqueCommand, "controller -> sim", "1 kHz"),
    "agent_obs": KeySpec("agent/obs", agent_pb2.AgentObservation, "controller -> agents", "100 Hz"),
    "agent_out": KeySpec("agent/{axis}/out", agent_pb2.AgentOutput, "agent -> controller", "100 Hz"),
    "controller_status": KeySpec("controller/status", control_pb2.ControllerStatus,
                                 "controller -> job, operator, dashboard, eval", "100 Hz"),
    "operator_wrench": KeySpec("operator/wrench", control_pb2.OperatorWrench,
                               "operator, dashboard -> sim", "as needed"),
    "sim_control": KeySpec("sim/control", control_pb2.SimControl, "eval, dashboard -> sim", "on demand"),
    "job_target": KeySpec("job/target", job_pb2.JobTarget, "job -> controller", "100 Hz"),
    "job_event": KeySpec("job/event", job_pb2.JobEvent, "job -> all", "on change"),
    "job_control": KeySpec("job/control", job_pb2.JobControl, "eval, dashboard -> job", "on demand"),
    "robot_status": KeySpec("robot/status", robot_pb2.RobotStatus, "controller (real arm) -> all", "10 Hz"),
    "robot_fault": KeySpec("robot/fault", robot_pb2.RobotFault, "controller (real arm) -> all", "on change"),
    "robot_control": KeySpec("robot/control", robot_pb2.RobotControl,
                             "a3cqp recover, dashboard -> controller", "on demand"),
    "health": KeySpec("health/{service}", health_pb2.Health, "each service -> all", "1 Hz"),
    "rollouts": KeySpec("train/rollouts/{worker}", train_pb2.RolloutSegment,
                        "workers, agents -> trainer", "per segment"),
    "policy": KeySpec("train/policy", train_pb2.PolicyParameters, "trainer -> workers, agents",
                      "per update"),
}

ALIVE_SUFFIX = "alive/{service}"  # liveliness tokens (no payload)


class Keys:
    """Key expressions for one robot: ``Keys("panda").joints == "a3cqp/panda/state/joints"``."""

    def __init__(self, robot: str = "panda"):
        if not robot or any(c in robot for c in "/*$#?"):
            raise ValueError(f"robot name {robot!r} must be a single key chunk")
        self.robot = robot
        self.prefix = f"{ROOT}/{robot}"
        for name, spec in KEY_TABLE.items():
            if "{" not in spec.suffix:
                setattr(self, name, f"{self.prefix}/{spec.suffix}")

    def key(self, name: str, **fields: str) -> str:
        return f"{self.prefix}/{KEY_TABLE[name].suffix.format(**fields)}"

    def agent_out(self, axis: str) -> str:
        if axis not in AXES:
            raise ValueError(f"axis {axis!r} is not one of {AXES}")
        return self.key("agent_out", axis=axis)

    def health(self, service: str) -> str:
        return self.key("health", service=service)

    def truth(self, scene: str) -> str:
        return self.key("truth", scene=scene)

    def rollouts(self, worker: str) -> str:
        return self.key("rollouts", worker=worker)

    def alive(self, service: str) -> str:
        return f"{self.prefix}/{ALIVE_SUFFIX.format(service=service)}"

    @property
    def all(self) -> str:
        return f"{self.prefix}/**"

    def message_for(self, key: str) -> type | None:
        """The message type published on a concrete key, or None for an unknown key."""
        if not key.startswith(self.prefix + "/"):
            return None
        rest = key[len(self.prefix) + 1:].split("/")
        for spec in KEY_TABLE.values():
            parts = spec.suffix.split("/")
            if len(parts) != len(rest):
                continue
            if all(p.startswith("{") or p == r for p, r in zip(parts, rest, strict=True)):
                return spec.message
        return None
