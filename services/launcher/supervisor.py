"""``a3cqp up``'s process supervisor: start in dependency order, wait healthy, restart, stop.

Every service runs in its own process group (so a stop reaches its children too) and gets a
SIGTERM from the kernel when the supervisor dies (:mod:`services.common.lifecycle`: call
:meth:`Supervisor.start` from a thread that outlives the service), its output is
prefixed and coloured on the console and written to ``<run_dir>/logs/<service>.log``, and the
state of the stack (pids, restarts) is kept in ``<run_dir>/state.json`` for ``ps``/``down``/``logs``.
Health is the service's liveliness token on the bus, watched through the launcher's own session.
A *remote* service (one of another host, ``a3cqp up --hosts``) is never started: :meth:`bring_up`
only waits for its token, and ``ps`` shows it as ``remote``.

Restarts are warm: once a service that restarts on failure is healthy, the supervisor starts a
*standby* of it (:mod:`services.common.standby`: the same command, imported and prepared, waiting on
its stdin), one standby preparing at a time so that they do not all compete with the running stack
for the CPU at once.  A restart hands the work to the standby (a fresh process when there is none)
and a new standby follows once the service is healthy again.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from services.common import standby as standby_protocol
from services.common.identity import ENV_IDENTITY
from services.common.lifecycle import child_environment
from services.launcher.compose import ServiceSpec

COLOURS = ("\033[36m", "\033[32m", "\033[33m", "\033[35m", "\033[34m", "\033[91m", "\033[92m", "\033[93m")
RESET = "\033[0m"
STOP_TIMEOUT_S = 8.0
MAX_BACKOFF_S = 30.0
STABLE_S = 60.0  # a service that ran this long before failing starts its restart backoff afresh
POLL_S = 0.05
STANDBY_FAILURES_MAX = 3  # a standby that keeps dying before its use is not started again


class LaunchError(RuntimeError):
    """A service did not start or did not become healthy in time."""


@dataclass
class Running:
    spec: ServiceSpec
    colour: str
    process: subprocess.Popen | None = None
    restarts: int = 0
    failures: int = 0
    next_restart: float | None = None
    started_at: float = 0.0
    status: str = "created"
    reader: threading.Thread | None = field(default=None, repr=False)
    standby: subprocess.Popen | None = None   # the next process of this service, waiting
    standby_reader: threading.Thread | None = field(default=None, repr=False)
    standby_ready: threading.Event = field(default_factory=threading.Event, repr=False)
    standby_failures: int = 0


def resolve_command(command: list[str], nice: int = 0) -> list[str]:
    """``a3cqp …`` runs with this interpreter, so the stack uses the environment it was started from;
    ``nice`` > 0 starts it through ``nice`` (every thread of the process inherits it)."""
    if command and command[0] == "a3cqp":
        command = [sys.executable, "-m", "services.cli", *command[1:]]
    return ["nice", "-n", str(nice), *command] if nice > 0 else list(command)


class Supervisor:
    def __init__(self, specs: list[ServiceSpec], run_dir: Path, env: dict[str, str], *,
                 console: bool = True, alive: set[str] | None = None,
                 connect: list[str] | None = None, remote_timeout_s: float | None = None,
                 standby: bool = True):
        self.specs = specs
        self.standby = standby  # keep a warm standby of each service that restarts on failure
        self.connect = list(connect or [])  # where the launcher's session reaches the router
        self.remote_timeout_s = remote_timeout_s  # None: a remote service's own start_period
        self.run_dir = Path(run_dir)
        self.log_dir = self.run_dir / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = env
        self.console = console
        self.services = {s.name: Running(s, COLOURS[i % len(COLOURS)]) for i, s in enumerate(specs)}
        self.alive = alive if alive is not None else set()
        self.alive_changed = threading.Condition()
        self.stopping = threading.Event()
        self._print_lock = threading.Lock()
        self._width = max((len(s.name) for s in specs), default=8)

    # -- liveliness, fed by the launcher's bus session ------------------------------------
    def on_alive(self, name: str, up: bool) -> None:
        with self.alive_changed:
            (self.alive.add if up else self.alive.discard)(name)
            self.alive_changed.notify_all()

    def wait_healthy(self, running: Running) -> None:
        spec = running.spec
        if spec.liveliness is None:
            return
        timeout = self.remote_timeout_s if spec.remote and self.remote_timeout_s else spec.health_timeout_s
        deadline = time.monotonic() + timeout
        with self.alive_changed:
            while spec.liveliness not in self.alive:
                if self.stopping.is_set():
                    raise LaunchError("stopping")
                if running.process is not None and running.process.poll() is not None:
                    raise LaunchError(f"{spec.name} exited with code {running.process.returncode} "
                                      f"before becoming healthy; see {self.log_dir / spec.name}.log")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise LaunchError(self._not_alive(spec, timeout))
                self.alive_changed.wait(min(remaining, 0.2))
        running.status = "remote (alive)" if spec.remote else "healthy"
        self._say(spec.name, f"alive on host {'/'.join(spec.hosts)}" if spec.remote else
                  f"healthy again (restart {running.restarts})" if running.restarts else "healthy",
                  running.colour)
        self.save_state()

    def _not_alive(self, spec: ServiceSpec, timeout: float) -> str:
        if not spec.remote:
            return f"{spec.name} not healthy after {timeout:.0f} s (no liveliness token {spec.liveliness!r})"
        host = "/".join(spec.hosts)
        return (f"{spec.name} (host {host}) not alive after {timeout:.0f} s: no liveliness token "
                f"{spec.liveliness!r} on the bus through {', '.join(self.connect) or 'the router'}; "
                f"is `a3cqp up --hosts {host}` running there, and is its router reachable "
                "(--connect / A3CQP_CONNECT)?")

    def bring_up(self, running: Running) -> None:
        """Start a local service and wait until it is healthy; only wait for a remote one."""
        if running.spec.remote:
            running.status = "remote (waiting)"
            self.save_state()
            self._say(running.spec.name, f"on host {'/'.join(running.spec.hosts)}: waiting for its "
                      f"liveliness token {running.spec.liveliness!r}", running.colour)
        else:
            self.start(running)
        self.wait_healthy(running)

    # -- processes ------------------------------------------------------------------------
    def _spawn(self, running: Running, standby: bool) -> tuple[subprocess.Popen, threading.Thread]:
        """A process of the service with its output pumped to the console and its log."""
        spec = running.spec
        # A service's identity (secured profile) comes from its own entry only, never from the
        # launcher's environment (the launcher's own identity) or --set.
        inherited = {k: v for k, v in {**os.environ, **self.env}.items() if k != ENV_IDENTITY}
        extra = {standby_protocol.ENV: "1"} if standby else {}
        # the service dies with this thread's process (services.common.lifecycle)
        env = child_environment({**inherited, **spec.environment, "PYTHONUNBUFFERED": "1", **extra})
        log_file = os.fdopen(os.open(self.log_dir / f"{spec.name}.log",  # private: a log may hold
                                     os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600), "ab")  # a token
        process = subprocess.Popen(
            resolve_command(spec.command, spec.nice), env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, stdin=subprocess.PIPE if standby else subprocess.DEVNULL,
            start_new_session=True)
        reader = threading.Thread(target=self._pump, args=(running, process, log_file), daemon=True)
        reader.start()
        return process, reader

    def start(self, running: Running) -> None:
        """Start the service: its standby takes over where there is one, else a fresh process."""
        spec = running.spec
        promoted = self._promote(running)
        if not promoted:
            running.process, running.reader = self._spawn(running, standby=False)
        running.started_at = time.monotonic()
        running.status = "starting"
        self._say(spec.name, f"started (pid {running.process.pid}){' from its standby' if promoted else ''}: "
                  f"{' '.join(spec.command)}", running.colour)
        self.save_state()

    def _promote(self, running: Running) -> bool:
        """Hand the service's work to its standby, if it has a live one."""
        standby, running.standby = running.standby, None
        if standby is None or standby.poll() is not None:
            return False
        try:
            standby.stdin.write(standby_protocol.START_WORD)
            standby.stdin.close()
        except OSError:  # it died just now
            return False
        running.process, running.reader = standby, running.standby_reader
        return True

    def _keep_standby(self, running: Running) -> None:
        """Start the service's next standby once it is healthy (one preparing at a time)."""
        spec = running.spec
        if running.standby is not None and running.standby.poll() is not None:
            code, running.standby = running.standby.returncode, None
            running.standby_failures += 1
            if running.standby_failures >= STANDBY_FAILURES_MAX:
                self._say(spec.name, f"its standby exited ({code}) {running.standby_failures} times; "
                          "restarts will start a fresh process", running.colour)
        if (not self.standby or spec.remote or spec.restart == "no" or running.standby is not None
                or running.status != "healthy" or running.standby_failures >= STANDBY_FAILURES_MAX
                or self.stopping.is_set()):
            return
        if any(r.standby is not None and not r.standby_ready.is_set() for r in self.services.values()):
            return  # another one is still preparing
        running.standby_ready.clear()
        running.standby, running.standby_reader = self._spawn(running, standby=True)
        self.save_state()

    def _pump(self, running: Running, process: subprocess.Popen, log_file) -> None:
        with log_file:
            for line in process.stdout:
                log_file.write(line)
                log_file.flush()
                text = line.decode(errors="replace").rstrip()
                if text == standby_protocol.READY_LINE and process is running.standby:
                    running.standby_ready.set()
                    text = f"standby ready (pid {process.pid})"
                if self.console:
                    self._say(running.spec.name, text, running.colour)

    def _say(self, name: str, text: str, colour: str) -> None:
        if not self.console:
            return
        with self._print_lock:
            sys.stdout.write(f"{colour}{name:<{self._width}} |{RESET} {text}\n")
            sys.stdout.flush()

    def supervise(self) -> None:
        """Restart failed services by their policy until :meth:`down`."""
        while not self.stopping.wait(POLL_S):
            for running in self.services.values():
                self._check(running)
                self._keep_standby(running)

    def _check(self, running: Running) -> None:
        proc, spec = running.process, running.spec
        now = time.monotonic()
        if running.next_restart is not None:
            if now >= running.next_restart:
                running.next_restart = None
                running.restarts += 1
                self.start(running)
                threading.Thread(target=self._wait_quietly, args=(running,), daemon=True).start()
            return
        if proc is None or proc.poll() is None:
            return
        code = proc.returncode
        failed = code != 0
        running.status = f"exited ({code})"
        wants = spec.restart == "always" or (spec.restart in ("on-failure", "unless-stopped") and failed)
        if not wants:
            self._say(spec.name, f"exited with code {code}; not restarted (restart: {spec.restart})",
                      running.colour)
            running.process = None
            self.save_state()
            return
        if now - running.started_at > STABLE_S:
            running.failures = 0  # it had run fine for a while: a fresh failure, not a crash loop
        running.failures += 1
        if running.failures > spec.max_attempts:
            self._say(spec.name, f"exited with code {code}; gave up after {spec.max_attempts} restarts",
                      running.colour)
            running.process = None
            running.status = "failed"
            self.save_state()
            return
        delay = min(spec.restart_delay_s * 2 ** (running.failures - 1), MAX_BACKOFF_S)
        self._say(spec.name, f"exited with code {code}; restarting in {delay:.1f} s", running.colour)
        running.next_restart = now + delay
        running.status = "restarting"
        self.save_state()

    def _wait_quietly(self, running: Running) -> None:
        try:
            self.wait_healthy(running)
        except LaunchError as exc:
            self._say(running.spec.name, str(exc), running.colour)

    def down(self) -> None:
        """Stop every service in reverse order: SIGTERM to its group, then SIGKILL."""
        self.stopping.set()
        for running in self.services.values():  # a standby exits at the end of its stdin
            standby, running.standby = running.standby, None
            if standby is not None:
                try:
                    standby.stdin.close()
                except OSError:
                    pass
                _signal_group(standby.pid, signal.SIGKILL)
                standby.wait()
        for running in reversed(list(self.services.values())):
            proc = running.process
            if proc is None:
                continue
            if proc.poll() is None:
                _signal_group(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(timeout=STOP_TIMEOUT_S)
                except subprocess.TimeoutExpired:
                    self._say(running.spec.name, "did not stop in time: SIGKILL", running.colour)
                    _signal_group(proc.pid, signal.SIGKILL)
                    proc.wait()
            _signal_group(proc.pid, signal.SIGKILL)  # leftovers of its group, if any
            running.status = "stopped"
            if running.reader is not None:
                running.reader.join(timeout=2.0)
            self._say(running.spec.name, f"stopped ({proc.returncode})", running.colour)
        self.save_state()

    # -- state for ps / down / logs -------------------------------------------------------
    def save_state(self) -> None:
        state = {
            "launcher_pid": os.getpid(),
            "services": {
                name: {
                    "pid": r.process.pid if r.process else None,
                    "standby_pid": r.standby.pid if r.standby else None,
                    "status": r.status,
                    "restarts": r.restarts,
                    "log": str(self.log_dir / f"{name}.log"),
                    "command": r.spec.command,
                    "hosts": r.spec.hosts,
                    "remote": r.spec.remote,
                }
                for name, r in self.services.items()
            },
        }
        tmp = self.run_dir / "state.json.tmp"
        tmp.write_text(json.dumps(state, indent=2))
        os.replace(tmp, self.run_dir / "state.json")


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass
