"""Fixtures shared by every test folder: a real Zenoh router on a free loopback port, and a way
to start the project's services as real processes that are always cleaned up."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
sys.path.insert(0, str(TESTS.parent))

from stack_helpers import REPO, ServiceProcess  # noqa: E402, F401

from services.common.bus import ENV_LISTEN  # noqa: E402
from services.common.net import loopback_endpoint  # noqa: E402


@pytest.fixture
def services():
    """Start services with ``services.start(args, endpoint)``; all are stopped at the end."""

    class Starter:
        def __init__(self):
            self.started: list[ServiceProcess] = []

        def start(self, args, endpoint, env=None) -> ServiceProcess:
            proc = ServiceProcess(list(args), endpoint, env)
            self.started.append(proc)
            return proc

    starter = Starter()
    yield starter
    for proc in reversed(starter.started):
        proc.stop()


@pytest.fixture
def router(services):
    """A real `a3cqp router` on a free loopback port; yields its endpoint."""
    endpoint = loopback_endpoint()
    proc = services.start(["router"], endpoint, env={ENV_LISTEN: endpoint})
    proc.wait_for_line("listening on", timeout=30)
    return endpoint


@pytest.fixture
def cfg(router):
    from services.common.config import load_config

    return load_config(overrides={"bus": {"router_endpoint": router}})


@pytest.fixture
def stack_cfg(router):
    """The configuration pointing at the ``router`` fixture (folders may define their own ``cfg``)."""
    from services.common.config import load_config

    return load_config(overrides={"bus": {"router_endpoint": router}})
