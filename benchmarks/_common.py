"""Shared by the benchmarks: a router subprocess on a free loopback port, and the JSON last line."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.common.bus import ENV_CONNECT  # noqa: E402
from services.common.net import loopback_endpoint  # noqa: E402


def start_service(args: list[str], endpoint: str, wrap: list[str] | None = None,
                  env: dict[str, str] | None = None) -> subprocess.Popen:
    """``a3cqp <args>`` connected to ``endpoint``, quiet, in its own process group; ``wrap`` runs
    it through a prefix (e.g. ``ip netns exec NS``), ``env`` adds to its environment."""
    full_env = {**os.environ, ENV_CONNECT: endpoint, "PYTHONUNBUFFERED": "1", **(env or {})}
    command = [sys.executable, "-m", "services.cli", "--log-level", "WARNING", *args]
    return subprocess.Popen([*(wrap or []), *command], cwd=REPO, env=full_env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def stop_services(procs: list[subprocess.Popen]) -> None:
    """SIGTERM in reverse order, SIGKILL what does not stop within 20 s."""
    for proc in reversed(procs):
        proc.terminate()
    for proc in procs:
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


@contextlib.contextmanager
def router_process():
    """Yield the endpoint of a fresh `a3cqp router` on loopback; stop it afterwards."""
    endpoint = loopback_endpoint()
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "--log-level", "WARNING", "router",
                             "--listen", endpoint], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    ready = threading.Event()

    def watch():
        for line in proc.stdout:
            if b"listening" in line:
                ready.set()

    threading.Thread(target=watch, daemon=True).start()
    if not ready.wait(30):
        proc.kill()
        raise RuntimeError("router did not start")
    try:
        yield endpoint
    finally:
        proc.terminate()
        proc.wait(10)


def report(figures: dict) -> None:
    """Print the figures, then one JSON object as the last line (docs/benchmarks.md)."""
    for key, value in figures.items():
        print(f"{key:>28}: {value}")
    print(json.dumps(figures))
