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

# The two test tiers (docs/testing.md). A test is marked ``system`` when it starts processes, a
# stack, a router or a browser; ``pytest -m "not system"`` is the quick tier of the edit-test loop.
# The marker is put on (1) every test under tests/system/, (2) every test that uses one of these
# fixtures, directly or through another fixture (each starts a process: a router, a service), and
# (3) by hand, ``pytestmark = pytest.mark.system`` or ``@pytest.mark.system``, on tests that start
# processes themselves (ServiceProcess, subprocess, a launcher, chromium).
SYSTEM_FIXTURES = frozenset({
    "services",        # tests/conftest.py: services.start(...) runs `a3cqp <args>` as a process
    "router",          # tests/conftest.py: a real `a3cqp router` (and through it the root cfg, stack_cfg)
    "stack_cfg",       # tests/conftest.py: the configuration pointing at `router`
    "secure_router",   # tests/security/conftest.py: the secured `a3cqp router`
    "connect",         # tests/security/conftest.py: Zenoh sessions on `secure_router`
    "fr3_router",      # tests/fr3/conftest.py: a router beside franka-sim
    "franka_sim",      # tests/fr3/conftest.py: `a3cqp franka-sim`, the FCI server on port 1337
})
SYSTEM_FOLDER = TESTS / "system"


@pytest.hookimpl(tryfirst=True)  # before -m deselects
def pytest_collection_modifyitems(config, items):
    for item in items:
        in_system_folder = SYSTEM_FOLDER in item.path.parents
        if in_system_folder or SYSTEM_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.system)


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
