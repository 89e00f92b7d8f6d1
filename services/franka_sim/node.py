"""``a3cqp franka-sim``: franka-sim, a server that speaks the FR3's FCI protocol, on this machine.

franka-sim (PyPI, its own venv: it pins numpy 1.26.4; ``deploy/install.sh`` makes
``.venv/franka-sim``) simulates the arm in MuJoCo at 1 kHz and answers libfranka as the arm
would, communication constraints and motion limits enforced. It runs the repository's FR3
(:func:`services.common.robots.fr3_description.sim_mjcf_path`: the MJCF with the configured sensor and tool as
a load) and serves the FR3 URDF to libfranka's ``load_model``. libfranka always dials port 1337:
one server per machine (its gripper server is off).

This process starts the server, waits until it listens, then holds the liveliness token
``franka-sim`` (what ``a3cqp up`` waits for) until it is stopped or the server exits.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from services.common.bus import Bus
from services.common.config import load_config
from services.common.lifecycle import signal_on_parent_death, stop_on_signals
from services.common.net import endpoint_in_use
from services.common.robots.fr3_description import FR3_URDF, franka_config, sim_mjcf_path

log = logging.getLogger("a3cqp.franka-sim")
REPO = Path(__file__).resolve().parents[2]
SERVER = "run-franka-sim-server"
READY = "Server ready for new client connection"
FCI_PORT = 1337
ENV_SERVER = "FRANKA_SIM_SERVER"


def server_executable() -> str:
    """``$FRANKA_SIM_SERVER``, else the install's ``.venv/franka-sim``, else the PATH's."""
    for candidate in (os.environ.get(ENV_SERVER), str(REPO / ".venv" / "franka-sim" / "bin" / SERVER),
                      shutil.which(SERVER)):
        if candidate and Path(candidate).is_file():
            return candidate
    raise SystemExit(f"a3cqp franka-sim: {SERVER} not found: run deploy/install.sh (it makes "
                     f".venv/franka-sim) or set ${ENV_SERVER}")


def server_command(cfg) -> tuple[list[str], dict[str, str]]:
    """The server's command line and environment for the configured robot."""
    mjcf = sim_mjcf_path(franka_config(cfg).robot)
    command = [server_executable(), "--no-gripper", "--enforce-comm-constraints", "--enforce-motion-limits",
               "--urdf", str(FR3_URDF)]
    return command, {**os.environ, "FR3_MJCF": str(mjcf)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timeout", type=float, default=60.0,
                        help="seconds to wait for the server to listen")
    parser.add_argument("--priority", type=int, default=70,
                        help="SCHED_FIFO priority of the server (it stands for the arm's own controller, "
                             "which has its own computer: below the controller's loop; 0 = normal)")


def main(args) -> int:
    cfg = load_config(args.config)
    if endpoint_in_use(f"tcp/127.0.0.1:{FCI_PORT}"):
        log.error("franka-sim: port %d is in use: another franka-sim (or FCI server) runs on this machine; "
                  "stop it first (libfranka always dials %d, so there can be one)", FCI_PORT, FCI_PORT)
        return 1
    stop = stop_on_signals()
    command, env = server_command(cfg)
    priority = args.priority

    def realtime() -> None:  # in the child, before exec: every thread of the server inherits it
        signal_on_parent_death(signal.SIGTERM)  # and it stops with this node, however the node dies
        if priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except OSError:
                pass

    proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True, preexec_fn=realtime)
    ready = threading.Event()

    def relay() -> None:
        for raw in proc.stdout:
            line = raw.decode(errors="replace").rstrip()
            if READY in line:
                ready.set()
            print(line, file=sys.stderr, flush=True)
        stop.set()  # the server exited

    threading.Thread(target=relay, daemon=True).start()
    try:
        deadline = time.monotonic() + args.timeout
        while not ready.wait(0.1):
            if proc.poll() is not None or time.monotonic() > deadline:
                exited = proc.poll() is not None
                log.error("franka-sim: the server %s", "exited (its output is above)" if exited
                          else f"did not listen within {args.timeout:.0f} s")
                return 1
        with Bus("franka-sim", cfg):
            log.info("franka-sim: listening on port %d (FCI), model %s", FCI_PORT, env["FR3_MJCF"])
            stop.wait()
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return 0 if proc.returncode in (0, -15, None) else proc.returncode
