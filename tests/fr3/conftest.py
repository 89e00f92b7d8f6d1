"""A franka-sim server per test module (libfranka always dials port 1337: the tests run one at a
time), a router beside it, and a follower of the controller's messages.

Every test here starts processes (franka-sim, the controller, agents): the folder is in the system
tier by SYSTEM_FIXTURES (``fr3_router``, ``franka_sim``)."""

from __future__ import annotations

import pytest
from fr3_helpers import Follow
from stack_helpers import ServiceProcess

from services.common.bus import ENV_LISTEN, Bus
from services.common.config import load_config
from services.common.net import loopback_endpoint


@pytest.fixture(scope="session")
def fr3_router():
    endpoint = loopback_endpoint()
    proc = ServiceProcess(["router"], endpoint, env={ENV_LISTEN: endpoint})
    try:
        proc.wait_for_line("listening on", timeout=30)
        yield endpoint
    finally:
        proc.stop()


@pytest.fixture(scope="module")
def franka_sim(fr3_router):
    """``a3cqp franka-sim``: the FCI server on 127.0.0.1:1337, communication constraints enforced;
    one per test module (a module that starts its own, as ``a3cqp up`` does, finds the port free)."""
    proc = ServiceProcess(["franka-sim"], fr3_router)
    try:
        proc.wait_for_line("listening on port 1337", timeout=120)
        yield proc
    finally:
        proc.stop()


@pytest.fixture
def fr3_cfg(fr3_router):
    return load_config(overrides={"bus": {"connect": [fr3_router]}})


@pytest.fixture
def follow(fr3_cfg):
    with Bus("fr3-test", fr3_cfg, health=False) as bus:
        yield Follow(bus)


