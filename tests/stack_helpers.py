"""Helpers shared by the test folders (import as ``from stack_helpers import …``): the project's
services as real processes, always in their own process group so that they can be cleaned up."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from services.common.bus import ENV_CONNECT  # noqa: E402


class ServiceProcess:
    """A project service (``a3cqp <args>``) in its own process group, with its output captured."""

    def __init__(self, args: list[str], endpoint: str, env: dict | None = None, log: Path | None = None):
        self.args = args
        self.lines: list[str] = []
        self._line_event = threading.Condition()
        full_env = {**os.environ, ENV_CONNECT: endpoint, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc = subprocess.Popen([sys.executable, "-m", "services.cli", *args], cwd=REPO,
                                     env=full_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)
        self._log = log
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            line = raw.decode(errors="replace").rstrip()
            with self._line_event:
                self.lines.append(line)
                self._line_event.notify_all()

    def wait_for_line(self, text: str, timeout: float = 30.0, count: int = 1) -> str:
        """Block until ``count`` lines containing ``text`` are printed (or the process exits)."""

        def found() -> list[str]:
            return [ln for ln in self.lines if text in ln]

        with self._line_event:
            self._line_event.wait_for(lambda: len(found()) >= count or self.proc.poll() is not None, timeout)
            lines = found()
        if len(lines) < count:
            raise AssertionError(f"{self.args}: {len(lines)} lines with {text!r}, wanted {count}; "
                                 f"output:\n" + self.output)
        return lines[count - 1]

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout)
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._reader.join(timeout=2)
        return self.proc.returncode


def start_stack(services, endpoint: str, job: list[str] | None, scene: str, extra: tuple = ()) -> list:
    """Controller, six agents, the job (``None``: no job, the controller holds the first pose) and
    ``extra`` services, each ready, then the sim last (so that the lockstep run starts with everyone
    listening). Returns the processes."""
    from services.common.keys import AXES

    ready_line = {"controller": "controller: lockstep", "agent": "policy", "job": "waiting for",
                  "operator": "operator: scenario"}
    procs = [services.start(["controller"], endpoint)]
    procs += [services.start(["agent", "--axis", axis], endpoint) for axis in AXES]
    if job is not None:
        procs.append(services.start(["job", *job], endpoint))
    procs += [services.start(list(args), endpoint) for args in extra]
    for proc in procs:
        proc.wait_for_line(ready_line[proc.args[0]], timeout=120)
    procs.append(services.start(["sim", "--scene", scene], endpoint))
    return procs
