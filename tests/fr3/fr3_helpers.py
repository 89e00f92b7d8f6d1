"""What the tests of the real-arm backend share: franka-sim's address, a follower of the
controller's messages on the bus, and the controller started on franka-sim."""

from __future__ import annotations

import threading

import numpy as np
from stack_helpers import ServiceProcess

from a3cqp.v1 import control_pb2, robot_pb2
from services.common.bus import Bus

FRANKA_ADDRESS = "127.0.0.1"


class Follow:
    """robot/status, robot/fault and controller/status as they arrive, with waits on conditions."""

    def __init__(self, bus: Bus):
        self.robot: list = []
        self.faults: list = []
        self.status: list = []
        self._changed = threading.Condition()
        bus.subscribe(bus.keys.robot_status, robot_pb2.RobotStatus, self._add(self.robot))
        bus.subscribe(bus.keys.robot_fault, robot_pb2.RobotFault, self._add(self.faults))
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, self._add(self.status))

    def _add(self, into: list):
        def on(msg, _key) -> None:
            with self._changed:
                into.append(msg)
                self._changed.notify_all()
        return on

    def wait(self, condition, timeout: float, what: str) -> None:
        with self._changed:
            if not self._changed.wait_for(condition, timeout):
                raise AssertionError(f"no {what} within {timeout} s; last robot status: "
                                     f"{self.robot[-1] if self.robot else None}; faults: {self.faults}")

    def wait_statuses(self, n: int, timeout: float) -> list:
        """The next ``n`` controller statuses (100 Hz: n / 100 s of the loop)."""
        start = len(self.status)
        self.wait(lambda: len(self.status) >= start + n, timeout, f"{n} controller statuses")
        return self.status[start:start + n]

    @staticmethod
    def tcp(status) -> np.ndarray:
        return np.array(status.pose.position)


def start_controller(services, endpoint: str, *extra: str) -> ServiceProcess:
    proc = services.start(["controller", "--robot", "franka", "--robot-ip", FRANKA_ADDRESS, *extra], endpoint)
    proc.wait_for_line(f"connected to {FRANKA_ADDRESS}", timeout=120)
    return proc
