"""``a3cqp recover``: ask the controller of a real arm to recover from its fault.

It publishes ``robot/control`` {recover} and waits for the ``robot/fault`` that says the fault is
cleared (or for ``--timeout``): exit 0 when the arm runs again, 1 otherwise.
"""

from __future__ import annotations

import argparse
import threading

from a3cqp.v1 import robot_pb2
from services.common.bus import Bus
from services.common.config import load_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the recovery")


def main(args) -> int:
    cfg = load_config(args.config)
    cleared = threading.Event()

    def on_fault(msg, _key) -> None:
        if msg.cleared:
            cleared.set()

    with Bus("recover", cfg, health=False) as bus:
        bus.subscribe(bus.keys.robot_fault, robot_pb2.RobotFault, on_fault)
        publisher = bus.publisher(bus.keys.robot_control)
        if not publisher.wait_matched(args.timeout):
            print("a3cqp recover: no controller listens on robot/control", flush=True)
            return 1
        publisher.put(robot_pb2.RobotControl(command="recover"))
        if cleared.wait(args.timeout):
            print("a3cqp recover: the arm runs again", flush=True)
            return 0
    print(f"a3cqp recover: no recovery within {args.timeout:g} s (see the controller's log)", flush=True)
    return 1
