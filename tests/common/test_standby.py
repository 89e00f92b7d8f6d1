"""A warm standby (`A3CQP_STANDBY=1`): prepared, waiting on its stdin, then the service itself."""

from __future__ import annotations

import os
import subprocess
import sys

from stack_helpers import REPO

from services.common import standby
from services.common.bus import ENV_CONNECT


def _standby(args: list[str], router: str) -> subprocess.Popen:
    env = {**os.environ, standby.ENV: "1", ENV_CONNECT: router, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "services.cli", *args], cwd=REPO, env=env,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def test_a_standby_prepares_then_runs_on_the_start_word(router):
    proc = _standby(["alive", "router", "--timeout", "20"], router)
    try:
        assert proc.stdout.readline().decode().strip() == standby.READY_LINE
        proc.stdin.write(standby.START_WORD)
        proc.stdin.close()
        assert proc.wait(30) == 0
        assert b"router: alive" in proc.stdout.read()
    finally:
        proc.kill()
        proc.wait()


def test_a_standby_whose_stdin_closes_exits_without_running(router):
    proc = _standby(["record", "/nonexistent/never-written.mcap"], router)
    try:
        assert proc.stdout.readline().decode().strip() == standby.READY_LINE
        proc.stdin.close()     # its launcher is gone
        assert proc.wait(30) == 0
        assert b"recording" not in proc.stdout.read()
    finally:
        proc.kill()
        proc.wait()
