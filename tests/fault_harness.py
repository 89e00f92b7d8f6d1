"""Fault injection on the whole stack as ``a3cqp up`` runs it, shared by
``tests/system/test_faults_launcher.py`` (a representative subset, asserted) and
``benchmarks/faults.py`` (every service on both jobs, as a table).

The stack is deploy/compose.yaml itself (restart: on-failure, its backoff, liveliness health),
with one entry added for the scripted operator, every service connected to a router on a free
loopback port.  A fault is a SIGKILL of a service's process group (by default once the job is in
its busy phase: the insertion, the polishing); the :class:`~fault_watch.Watch` probe then times its
detection (the liveliness token gone), the launcher's restart, the rejoin (token back) and the
recovery (the service's output used again), and keeps the worst limits of the window.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from fault_watch import Watch, Worst
from stack_helpers import REPO, ServiceProcess

from services.common.bus import Bus
from services.common.config import load_config
from services.common.keys import AXES
from services.common.net import loopback_endpoint

JOBS = {  # job -> (scene, the phase in which faults strike, the operator's scenario)
    "peg-in-hole": ("peg_in_hole", "insert", "disengage"),  # the stack's own hand: the cycle goes on
    "polishing": ("polishing", "polish", "relocate"),
}
FAULTS = ("agent", "agents", "operator", "job", "dashboard", "recorder", "controller", "router")
TARGETS = {"agent": ("agents-z",), "agents": tuple(f"agents-{a}" for a in AXES)}  # else: the fault's name
REJOIN_S = 2.0  # target: a restarted service is healthy this long after the launcher started it again
_STARTED = re.compile(r"^(?:\x1b\[[0-9;]*m)?(\S+)\s+\|(?:\x1b\[0m)? started \(pid (\d+)\)")
_STANDBY_READY = re.compile(r"\|(?:\x1b\[0m)? standby ready \(pid (\d+)\)")


def token(service: str) -> str:
    """The liveliness token of a compose service (the replicas of ``agents`` are ``agent-<axis>``)."""
    return "agent-" + service.split("-", 1)[1] if service.startswith("agents-") else service


def compose_with_operator(path: Path) -> Path:
    """deploy/compose.yaml with its ``operator`` running the fault scenario in a loop (profile
    ``operator``, like any other service)."""
    doc = yaml.safe_load((REPO / "deploy" / "compose.yaml").read_text())
    doc["services"]["operator"] = {
        **doc["services"]["operator"], "command": ["a3cqp", "operator", "${SCENARIO:-relocate}", "--loop"],
        "profiles": ["operator"]}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


class TimedProcess(ServiceProcess):
    """A :class:`ServiceProcess` that also notes when the launcher (re)started each service."""

    def __init__(self, *args, **kwargs):
        self.started: list[tuple[float, str, int]] = []
        self.standbys_ready: set[int] = set()
        super().__init__(*args, **kwargs)

    def _read(self) -> None:
        for raw in self.proc.stdout:
            line = raw.decode(errors="replace").rstrip()
            match, ready = _STARTED.match(line), _STANDBY_READY.search(line)
            with self._line_event:
                if match:
                    self.started.append((time.monotonic(), match.group(1), int(match.group(2))))
                if ready:
                    self.standbys_ready.add(int(ready.group(1)))
                self.lines.append(line)
                self._line_event.notify_all()


class LauncherStack:
    """``a3cqp up`` for one job, with the recorder, the dashboard and the operator (its scenario
    looped: random pushes during peg-in-hole, a relocation during polishing);
    ``only`` starts just those services (and what they need), ``config`` overrides a3cqp.yaml."""

    def __init__(self, tmp: Path, job: str, only: tuple[str, ...] = (), config: dict | None = None):
        self.tmp, self.job, self.only = Path(tmp), job, only
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.scene, self.busy_phase, self.scenario = JOBS[job]
        if only and "job" not in only:
            self.busy_phase = None  # no job: strike once the robot is driven
        self.endpoint = loopback_endpoint()
        self.config_path = self.tmp / "a3cqp.yaml"
        doc = yaml.safe_load((REPO / "services" / "common" / "a3cqp.yaml").read_text())
        for section, values in (config or {}).items():
            doc.setdefault(section, {}).update(values)
        self.config_path.write_text(yaml.safe_dump(doc))
        self.cfg = load_config(self.config_path, overrides={"bus": {"router_endpoint": self.endpoint}})
        self.recording = self.tmp / "recording.mcap"
        self.run_dir = self.tmp / "stack"
        self.up: TimedProcess | None = None
        self.watch: Watch | None = None

    def up_args(self) -> list[str]:
        """The ``a3cqp`` arguments of this stack's ``up``."""
        profiles = ["record", "operator"]
        args = ["--config", str(self.config_path), "up", *self.only,
                "-f", str(compose_with_operator(self.tmp / "compose.yaml")), "--router", self.endpoint,
                "--run-dir", str(self.run_dir)]
        for var in (f"JOB={self.job}", f"SCENE={self.scene}", "CYCLES=0", "DASHBOARD_PORT=0",
                    f"RECORDING={self.recording}", f"SCENARIO={self.scenario}"):
            args += ["--set", var]
        for profile in profiles:
            args += ["--profile", profile]
        return args

    def start(self, timeout: float = 240.0) -> None:
        self.watch = Watch(self.cfg, self.scene)
        self.up = TimedProcess(self.up_args(), self.endpoint)
        self.up.wait_for_line("services healthy", timeout=timeout)
        # Driven: the controller commands the sim (not braking, past the first steps).
        if not self.watch.wait(lambda tl: any(not b[2] for b in tl.braking) and self.watch.last_step() > 200,
                               timeout):
            raise AssertionError("the controller never drove the sim:\n" + self.up.output[-3000:])

    def pids(self, key: str = "pid") -> dict[str, int]:
        """Each service's process (``key="standby_pid"``: its warm standby's)."""
        import json

        state = json.loads((self.run_dir / "state.json").read_text())
        return {name: s[key] for name, s in state["services"].items() if s.get(key)}

    def wait_standbys(self, timeout: float = 60.0) -> bool:
        """Until every service has its warm standby ready (``a3cqp up`` prepares them one at a time
        once the stack is up, and a new one after each restart): the steady state a fault meets."""
        import json

        def ready() -> bool:
            state = json.loads((self.run_dir / "state.json").read_text())
            pids = [s.get("standby_pid") for s in state["services"].values() if not s.get("remote")]
            return all(pid in self.up.standbys_ready for pid in pids)

        deadline = time.monotonic() + timeout
        with self.up._line_event:
            while not ready():
                left = deadline - time.monotonic()
                if left <= 0 or self.up.proc.poll() is not None:
                    return False
                self.up._line_event.wait(min(left, 0.5))
        return True

    def kill(self, service: str) -> None:
        os.killpg(self.pids()[service], signal.SIGKILL)

    def cold_start_s(self, service: str) -> float | None:
        """How long the service took from its first start to its token, when the stack came up: the
        yardstick of its restart on this machine, under this load."""
        with self.up._line_event:
            first = next((t for t, name, _pid in self.up.started if name == service), None)
        up = _alive_at(self.watch.timeline, token(service), True, first) if first is not None else None
        return None if up is None else up - first

    def restarted_at(self, service: str, after: float) -> float | None:
        with self.up._line_event:
            return next((t for t, name, _pid in self.up.started if name == service and t > after), None)

    def stop(self) -> None:
        """SIGTERM to the launcher (it stops the services), then SIGKILL whatever is left."""
        pids = self.pids() if (self.run_dir / "state.json").exists() else {}
        if self.up is not None:
            self.up.stop(timeout=60)
        for pid in pids.values():
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        if self.watch is not None:
            self.watch.close()

    def __enter__(self) -> LauncherStack:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


@dataclass
class FaultResult:
    job: str
    fault: str
    in_phase: bool = False          # the kill came in the busy phase
    detect_s: float | None = None   # kill -> every killed token gone (seen by the probe)
    clock: str = "lockstep"
    brake_steps: int | None = None  # controller: the first braked step, counted from its last command
    rejoin_s: float | None = None   # launcher restart -> token back (worst of the killed services)
    cold_s: float | None = None     # the same service's first start -> token, as the stack came up
    recover_s: float | None = None  # kill -> the service's output used again
    lost: str = ""
    job_after: str = ""
    worst: Worst = field(default_factory=Worst)
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        return (f"detect {self.detect_s}, brake {self.brake_steps}, "
                f"rejoin {self.rejoin_s}, recover {self.recover_s}, limits {self.worst.describe()}, "
                f"lost {self.lost}, job {self.job_after} {self.notes}")

    @property
    def name(self) -> str:
        return f"{self.job}/{self.fault}" + ("" if self.clock == "lockstep" else f"/{self.clock}")

    @property
    def ok(self) -> bool:
        """Noticed, restarted, rejoined, back at work, limits respected (how fast: the figures)."""
        return (self.worst.respected() and self.detect_s is not None and self.rejoin_s is not None
                and self.recover_s is not None)


def _first(items, after: float, test=lambda _item: True):
    return next((item for item in items if item[0] > after and test(item)), None)


def _steps_missing(outputs: list, t_kill: float, t_gone: float) -> int | None:
    """Sim steps between the last output before the kill and the first one after ``t_gone``."""
    before = [s for t, s in outputs if t <= t_kill]
    after = _first(outputs, t_gone)
    return after[1] - before[-1] if before and after else None


def _alive_at(timeline, name: str, up: bool, after: float) -> float | None:
    """When ``name``'s token first came (``up``) or went after ``after``, or None."""
    hit = _first(timeline.alive, after, lambda a: a[1] == name and a[2] == up)
    return hit[0] if hit else None


def _all_alive_at(timeline, names, up: bool, after: float) -> float | None:
    times = [_alive_at(timeline, n, up, after) for n in names]
    return None if None in times else max(times)


def run_fault(stack: LauncherStack, fault: str, timeout: float = 60.0, in_phase: bool = True) -> FaultResult:
    """Kill ``fault``'s service(s) (``in_phase``: once the job enters its busy phase again; else at
    once, wherever the run is); measure until it is back at work."""
    watch, res = stack.watch, FaultResult(stack.job, fault, clock=stack.cfg.clock.mode)
    services = TARGETS.get(fault, (fault,))
    tokens = [token(s) for s in services]
    tl = watch.timeline
    if not stack.wait_standbys():
        res.notes.append("struck before every standby was ready")
    t0 = time.monotonic()
    if stack.busy_phase is not None and in_phase:
        busy = ("PHASE", stack.busy_phase)
        res.in_phase = watch.wait(lambda t: bool(_first(t.events, t0, lambda e: e[1:3] == busy)), timeout)
        threading.Event().wait(0.3)  # into the phase, not at its first step
    watch.begin(res.name)
    watch.ramp_in = fault in ("agent", "agents")
    t_kill = time.monotonic()
    for service in services:
        stack.kill(service)
    if watch.wait(lambda t: _all_alive_at(t, tokens, False, t_kill) is not None, 10):
        res.detect_s = _all_alive_at(tl, tokens, False, t_kill) - t_kill
    if watch.wait(lambda t: _all_alive_at(t, tokens, True, t_kill) is not None, timeout):
        t_back = _all_alive_at(tl, tokens, True, t_kill)
        watch.ramp_in = False
        restarts = [stack.restarted_at(s, t_kill) for s in services]
        if None not in restarts:
            res.rejoin_s = max(_alive_at(tl, n, True, r) - r for n, r in zip(tokens, restarts, strict=True))
        colds = [stack.cold_start_s(s) for s in services]
        res.cold_s = None if None in colds else max(colds)
        t_gone = t_kill + (res.detect_s or 0.0)
        t_used = _recovered(stack, fault, t_kill, t_gone, t_back, timeout)
        if t_used is not None:
            res.recover_s = t_used - t_kill
        _data_lost(stack, fault, t_kill, t_gone, res)
    else:
        res.notes.append(f"not back within {timeout:.0f} s")
    settle = time.monotonic() + 1.0
    watch.wait(lambda _t: time.monotonic() > settle, 1.5)  # limits through the settling after it
    res.worst = watch.worst[res.name]
    res.job_after = _job_after(tl.events, t_kill)
    return res


def _outage(items, t_gone: float):
    """The (t, step, flag, ...) transition to True of the fallback the kill caused, and the first
    transition back after it.  The fallback is the one in force when the old service was gone (a
    realtime sim may have been braking for a late command already, or brake and release once more
    for a command still in flight just after the kill), else the first one after that."""
    before = [item for item in items if item[0] <= t_gone]
    on = before[-1] if before and before[-1][2] else _first(items, t_gone, lambda item: item[2])
    return on, (_first(items, on[0], lambda item: not item[2]) if on else None)


def _recovered(stack: LauncherStack, fault: str, t_kill: float, t_gone: float, t_back: float,
               timeout: float) -> float | None:
    """When the service's work reached the rest of the system again (wall clock), or None.  A
    service may work a little before the probe sees its token: what counts is the first output
    after the old process was gone (its token down), or the end of the fallback the kill caused."""
    watch, tl = stack.watch, stack.watch.timeline
    if fault in ("agent", "agents", "controller"):  # safe weights, then fresh ones; braked, then driven
        items = tl.braking if fault == "controller" else tl.safe
        watch.wait(lambda _t: _outage(items, t_gone)[1] is not None, timeout)
        back = _outage(items, t_gone)[1]
        return back[0] if back else None
    if fault in ("job", "operator"):
        stream = tl.outputs[fault]
        hit = watch.wait(lambda _t: bool(_first(stream, t_gone)), timeout)
        return _first(stream, t_gone)[0] if hit else None
    if fault == "router":  # every service reachable through the router alone (a client session)
        return _through_router(stack, timeout)
    return t_back  # dashboard, recorder: serving / recording once their token is declared


def _through_router(stack: LauncherStack, timeout: float) -> float | None:
    expected = {token(name) for name in stack.pids()}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with Bus("router-client-probe", stack.cfg, health=False, announce=False, mode="client",
                     connect=[stack.endpoint]) as client:
                while time.monotonic() < deadline:
                    if expected <= client.alive_services(timeout_s=0.5):
                        return time.monotonic()
        except Exception:  # noqa: BLE001 - the router is not listening yet
            threading.Event().wait(0.1)
    return None


def _data_lost(stack: LauncherStack, fault: str, t_kill: float, t_gone: float,
               res: FaultResult) -> None:
    tl, dt = stack.watch.timeline, stack.cfg.clock.dt
    if fault in ("agent", "agents", "job", "operator"):
        stream = "agent-z" if fault in ("agent", "agents") else fault
        missing = _steps_missing(tl.outputs[stream], t_kill, t_gone)
        what = {"job": "targets", "operator": "pushes"}.get(fault, "agent outputs (safe weights)")
        res.lost = f"{missing * dt:.2f} s of {what}" if missing is not None else "?"
    elif fault == "controller":
        on, off = _outage(tl.braking, t_gone)
        if on:  # the first braked step (the state after it carries the flag) after the last command
            res.brake_steps = on[1] - 1 - on[3]
        res.lost = f"{off[1] - on[1]} steps braked" if on and off else "?"
    elif fault == "router":
        lost = sum(b - a - 1 for t, a, b in tl.gaps if t > t_kill)
        res.lost = f"{lost} sim states"
    elif fault == "dashboard":
        res.lost = "none (view only)"


def _job_after(events: list, t_kill: float) -> str:
    after = [e for e in events if e[0] > t_kill]
    failure = next((e for e in after if e[1] == "FAILURE"), None)
    if failure:
        return f"failed: {failure[3] or '(no reason!)'}"
    phases = [e[2] for e in after if e[1] == "PHASE"]
    return "resumed" + (f" ({' > '.join(phases[:3])})" if phases else " (same phase)")


def realtime_controller_fault(tmp: Path) -> FaultResult:
    """The controller SIGKILLed in a realtime run (router, sim and controller under ``a3cqp up``)."""
    realtime = {"clock": {"mode": "realtime"}}
    with LauncherStack(tmp, "peg-in-hole", only=("controller",), config=realtime) as stack:
        stack.start()
        return run_fault(stack, "controller")


def recording_gap(stack: LauncherStack, results: list[FaultResult]) -> None:
    """After the stack stopped: what the recorder's kill cost, from the files it wrote (the one it
    was killed in, read up to its last complete chunk, and the one it restarted with; a recorder
    that split its file on the way wrote more, with no gap at a split): the largest gap between one
    file's last joint state and the next one's first."""
    from a3cqp.v1 import state_pb2
    from services.recorder.mcapio import ReadResult, RecordingError, iter_records

    res = next((r for r in results if r.job == stack.job and r.fault == "recorder"), None)
    if res is None:
        return
    stem = stack.recording.stem
    parts = sorted(stack.recording.parent.glob(f"{stem}.*.mcap"), key=lambda p: int(p.suffixes[-2][1:]))
    steps = []
    for path in (stack.recording, *parts):
        try:
            joints = [state_pb2.JointState.FromString(m.data).stamp.step
                      for m in iter_records(path, ReadResult()) if m.topic.endswith("/state/joints")]
        except RecordingError as exc:
            res.lost = f"unreadable: {exc}"
            return
        if joints:
            steps.append(joints)
    gaps = [after[0] - before[-1] for before, after in zip(steps, steps[1:], strict=False)]
    if gaps:
        res.lost = f"{max(gaps) * stack.cfg.clock.dt:.2f} s of sim time not recorded"


def markdown_table(results: list[FaultResult]) -> str:
    def ms(v):
        return "-" if v is None else f"{1e3 * v:.0f} ms"

    def s(v):
        return "-" if v is None else f"{v:.2f} s"

    lines = ["| job | fault | detection | rejoin (cold start) | recovery | limits respected | data lost "
             "| job after |", "|---|---|---|---|---|---|---|---|"]
    for r in results:
        detect = ms(r.detect_s)
        if r.brake_steps is not None:
            detect += f"; brakes step +{r.brake_steps}"
        limits = ("yes" if r.worst.respected() else "**NO**") + f" ({r.worst.describe()})"
        fault = r.fault if r.clock == "lockstep" else f"{r.fault} ({r.clock})"
        rejoin = f"{s(r.rejoin_s)} ({s(r.cold_s)})"
        lines.append(f"| {r.job} | {fault} | {detect} | {rejoin} | {s(r.recover_s)} | {limits} | "
                     f"{r.lost or '-'} | {r.job_after}{'; ' + '; '.join(r.notes) if r.notes else ''} |")
    return "\n".join(lines)
