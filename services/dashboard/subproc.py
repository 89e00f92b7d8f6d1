"""``a3cqp record`` / ``a3cqp replay`` started and stopped by the dashboard as child processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections import deque
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


class ChildCommand:
    """One ``python -m services.cli <args>`` child with its last output lines kept for the UI."""

    def __init__(self, name: str):
        self.name = name
        self.proc: subprocess.Popen | None = None
        self.tail: deque[str] = deque(maxlen=6)
        self.args: list[str] = []
        self._lock = threading.Lock()

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def start(self, args: list[str], env: dict | None = None) -> str:
        """Start it; the answer is a line for the UI (it says so when it could not start)."""
        with self._lock:
            if self.running():
                return f"{self.name} is already running (pid {self.proc.pid})"
            self.tail.clear()
            self.args = list(args)
            try:
                self.proc = subprocess.Popen(
                    [sys.executable, "-m", "services.cli", *args], cwd=REPO,
                    env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                    start_new_session=True)
            except OSError as exc:
                self.proc = None
                return f"{self.name} failed to start: {exc}"
            self._reader = threading.Thread(target=self._read, args=(self.proc,), daemon=True)
            self._reader.start()
            return f"{self.name} started (pid {self.proc.pid}): a3cqp {' '.join(args)}"

    def _read(self, proc: subprocess.Popen) -> None:
        for raw in proc.stdout:
            self.tail.append(raw.decode(errors="replace").rstrip())

    def stop(self, timeout: float = 5.0) -> str:
        with self._lock:
            proc = self.proc
            if proc is None or proc.poll() is not None:
                return f"{self.name} is not running"
            os.killpg(proc.pid, signal.SIGINT)      # the recorder closes its file on SIGINT
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout)
            return f"{self.name} stopped (exit {proc.returncode})"

    def describe(self) -> str:
        """One line: running, or how it ended and its last output (the reason when it failed)."""
        if self.proc is None:
            return f"{self.name}: idle"
        rc = self.proc.poll()
        if rc is None:
            return f"{self.name}: running (pid {self.proc.pid}) `a3cqp {' '.join(self.args)}`"
        last = " | ".join(list(self.tail)[-2:]) or "no output"
        verdict = "finished" if rc == 0 else f"FAILED (exit {rc})"
        return f"{self.name}: {verdict}: {last}"
