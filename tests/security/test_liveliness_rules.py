"""Liveliness as an attacker: a token under another service's name is refused by the router, so
the sim never sees a spoofed (or flapping) controller and `a3cqp alive` does not say alive."""

from __future__ import annotations

import subprocess
import sys

import pytest
from probes import Inbox, settle
from stack_helpers import REPO

from services.common.identity import ENV_IDENTITY

pytestmark = pytest.mark.system  # the secured router, `a3cqp alive` as a process

PANDA = "a3cqp/panda"


def test_spoofed_liveliness_token_is_refused(connect, secure_router):
    watcher = Inbox()
    connect("sim").liveliness().declare_subscriber(f"{PANDA}/alive/controller", watcher, history=True)
    dashboard = Inbox()
    connect("dashboard").liveliness().declare_subscriber(f"{PANDA}/alive/*", dashboard, history=True)
    spoofers = [connect("monitor"), connect("agent-x"), connect("dashboard"),
                connect("controller", "ur5")]
    tokens = [s.liveliness().declare_token(f"{PANDA}/alive/controller") for s in spoofers]
    own = spoofers[1].liveliness().declare_token(f"{PANDA}/alive/agent-x")  # the positive control
    # (a token lives as long as its handle: every one is kept until the end of the test)
    assert dashboard.wait_for(f"{PANDA}/alive/agent-x", 10), "agent-x's own token was not seen"
    settle(dashboard, f"{PANDA}/alive/agent-x")
    assert f"{PANDA}/alive/controller" not in dashboard.keys
    assert watcher.keys == []
    # a flapping spoof: undeclared and declared again, then a fresh genuine token as the marker
    for token in tokens:
        token.undeclare()
    tokens = [s.liveliness().declare_token(f"{PANDA}/alive/controller") for s in spoofers]
    marker = connect("job").liveliness().declare_token(f"{PANDA}/alive/job")
    assert dashboard.wait_for(f"{PANDA}/alive/job", 10), "the job's own token was not seen"
    settle(dashboard, f"{PANDA}/alive/job")
    assert watcher.keys == [] and f"{PANDA}/alive/controller" not in dashboard.keys

    alive = subprocess.run([sys.executable, "-m", "services.cli", "alive", "controller", "--timeout", "1"],
                           cwd=REPO, capture_output=True, text=True, timeout=60,
                           env={"PATH": "/usr/bin:/bin", "A3CQP_CONNECT": secure_router.endpoint,
                                "A3CQP_MODE": "client",
                                ENV_IDENTITY: str(secure_router.folder("monitor"))})
    assert alive.returncode == 1 and "not alive" in alive.stdout, alive.stdout + alive.stderr
    del own, marker, tokens


def test_genuine_token_is_seen_by_a3cqp_alive(connect, secure_router):
    """The positive control of the CLI: the controller's own token makes it say alive."""
    token = connect("controller").liveliness().declare_token(f"{PANDA}/alive/controller")
    alive = subprocess.run([sys.executable, "-m", "services.cli", "alive", "controller", "--timeout", "10"],
                           cwd=REPO, capture_output=True, text=True, timeout=60,
                           env={"PATH": "/usr/bin:/bin", "A3CQP_CONNECT": secure_router.endpoint,
                                "A3CQP_MODE": "client",
                                ENV_IDENTITY: str(secure_router.folder("monitor"))})
    assert alive.returncode == 0 and "controller: alive" in alive.stdout, alive.stdout + alive.stderr
    token.undeclare()
