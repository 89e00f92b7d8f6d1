"""Record a real lockstep peg-in-hole run of the whole stack; replay it; report it; SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from stack_helpers import REPO, ServiceProcess

from a3cqp.v1 import control_pb2, health_pb2, job_pb2, state_pb2
from services.common.bus import ENV_LISTEN, Bus
from services.common.config import load_config
from services.common.net import loopback_endpoint
from services.recorder.mcapio import ReadResult, RecordingError, iter_records

pytestmark = pytest.mark.system  # records, replays and reports a whole stack's run

AGENTS = ("x", "y", "z", "rx", "ry", "rz")


class HealthWatch:
    """Latest health messages per service, to wait until the publishers' counters stop moving."""

    def __init__(self, bus: Bus):
        self.history: dict[str, list[dict]] = {}
        self.cond = threading.Condition()
        bus.subscribe(bus.keys.health("*"), health_pb2.Health, self._on)

    def _on(self, msg, key):
        published = {k[len("published/"):]: v for k, v in msg.counters.items()
                     if k.startswith("published/") and "/health/" not in k}
        with self.cond:
            self.history.setdefault(msg.service, []).append(published)
            self.cond.notify_all()

    def wait_stable(self, services, since: dict[str, int], timeout: float) -> dict[str, int]:
        """Sum of published/<key> over ``services`` once two health messages of each agree."""

        def stable():
            return all(len(self.history.get(s, [])) >= since.get(s, 0) + 2
                       and self.history[s][-1] == self.history[s][-2] for s in services)

        with self.cond:
            assert self.cond.wait_for(stable, timeout), {s: self.history.get(s, [])[-2:] for s in services}
            total: dict[str, int] = {}
            for s in services:
                for k, v in self.history[s][-1].items():
                    total[k] = total.get(k, 0) + v
            return total


@pytest.fixture(scope="module")
def stack_recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stack")
    path = tmp / "run.mcap"
    endpoint = loopback_endpoint()
    procs: list[ServiceProcess] = []
    bus = None
    try:
        procs.append(ServiceProcess(["router"], endpoint, env={ENV_LISTEN: endpoint}))
        procs[0].wait_for_line("listening on", timeout=30)
        recorder = ServiceProcess(["record", str(path)], endpoint)
        procs.append(recorder)
        recorder.wait_for_line("recording", timeout=30)
        cfg = load_config(overrides={"bus": {"router_endpoint": endpoint}})
        bus = Bus("probe", cfg, health=False)
        health = HealthWatch(bus)
        success = threading.Event()
        bus.subscribe(bus.keys.job_event, job_pb2.JobEvent,
                      lambda m, k: success.set() if m.kind == job_pb2.JobEvent.SUCCESS else None)
        stack = [ServiceProcess(["controller"], endpoint)]
        stack += [ServiceProcess(["agent", "--axis", a], endpoint) for a in AGENTS]
        stack.append(ServiceProcess(["job", "peg-in-hole"], endpoint))
        procs += stack
        for p in stack:
            p.wait_for_line("policy" if "agent" in p.args else "waiting", timeout=90)
        procs.append(ServiceProcess(["sim", "--scene", "peg_in_hole"], endpoint))
        assert success.wait(120), "no SUCCESS event: " + procs[-1].output[-2000:]
        with health.cond:
            since = {s: len(h) for s, h in health.history.items()}
        pause = control_pb2.SimControl(command=control_pb2.SimControl.PAUSE)
        bus.publisher(bus.keys.sim_control).put(pause)
        with health.cond:
            names = set(health.history)
        publishers = [s for s in names if s not in ("recorder", "probe")]
        assert len(publishers) >= 9, names
        expected = health.wait_stable(publishers, since, timeout=20)
        for key, n in bus.counters.snapshot().items():   # the probe's PAUSE
            if key.startswith("published/"):
                expected[key[len("published/"):]] = expected.get(key[len("published/"):], 0) + n
        recorder.stop()
        recorder.wait_for_line("closed", timeout=5)
        for p in stack:
            p.stop()
        yield {"path": path, "expected": expected, "endpoint": endpoint, "cfg": cfg,
               "recorder": recorder, "tmp": tmp}
    finally:
        if bus is not None:
            bus.close()
        for p in reversed(procs):
            p.stop()


def test_counts_per_channel_equal_the_publishers_counters(stack_recording):
    counts: dict[str, int] = {}
    result = ReadResult()
    for msg in iter_records(stack_recording["path"], result):
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
    recorded = {k: v for k, v in counts.items() if "/health/" not in k}
    expected = {k: v for k, v in stack_recording["expected"].items() if v}
    missing = {k: (recorded.get(k, 0), n) for k, n in expected.items() if recorded.get(k, 0) != n}
    assert recorded == expected, (missing, result.gaps)
    assert recorded["a3cqp/panda/state/joints"] > 2000  # a whole trial: home, approach, insertion (>= 2 s)
    closed = stack_recording["recorder"].wait_for_line("closed", timeout=1)
    assert "0 dropped" in closed and closed.endswith("nothing lost"), closed
    assert result.gaps == []


def test_every_message_decodes_with_the_standard_reader(stack_recording):
    kinds = set()
    with open(stack_recording["path"], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        total = reader.get_summary().statistics.message_count
        n = 0
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            assert schema.name == type(decoded).DESCRIPTOR.full_name
            assert channel.message_encoding == "protobuf"
            kinds.add(schema.name)
            n += 1
    assert n == total
    assert {"a3cqp.v1.JointState", "a3cqp.v1.ControllerStatus", "a3cqp.v1.AgentOutput",
            "a3cqp.v1.JobEvent", "a3cqp.v1.Health"} <= kinds


def test_replay_rerecords_the_same_sequence(stack_recording, tmp_path):
    endpoint = stack_recording["endpoint"]
    again = tmp_path / "again.mcap"
    rec = ServiceProcess(["record", str(again), "--keys", "replay/**", "--service", "recorder2"], endpoint)
    replay = None
    try:
        rec.wait_for_line("recording", timeout=30)
        replay = ServiceProcess(["replay", str(stack_recording["path"]), "--speed", "max",
                                 "--prefix", "replay/"], endpoint)
        replay.wait_for_line("done:", timeout=120)
        assert replay.proc.wait(30) == 0, replay.output
    finally:
        if replay is not None:
            replay.stop()
        rec.stop()
    rec.wait_for_line("closed", timeout=5)
    original = [(m.topic, m.log_time, m.data) for m in iter_records(stack_recording["path"])]
    replayed = [(m.topic[len("replay/"):], m.log_time, m.data) for m in iter_records(again)]
    assert len(replayed) == len(original)
    assert replayed == original


def test_report_writes_its_figures(stack_recording):
    out = stack_recording["tmp"] / "report"
    proc = subprocess.run([sys.executable, "-m", "services.cli", "report", str(stack_recording["path"]),
                           "-o", str(out), "--axis", "z", "--axis", "x"], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    for name in ("axis_z.png", "axis_x.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    md = (out / "summary.md").read_text()
    assert "| successes | 1" in md and "insert" in md


def test_sigkill_leaves_a_readable_file(tmp_path, router, cfg):
    conf = tmp_path / "fast.yaml"
    conf.write_text(Path(os.environ.get("A3CQP_CONFIG") or REPO / "services/common/a3cqp.yaml").read_text()
                    .replace("flush_period_s: 1.0", "flush_period_s: 0.2"))
    path = tmp_path / "killed.mcap"
    rec = ServiceProcess(["--config", str(conf), "record", str(path)], router)
    try:
        rec.wait_for_line("recording", timeout=30)
        with Bus("probe", cfg, health=False) as bus:
            pub = bus.publisher(bus.keys.joints)
            matched = threading.Event()   # the route to the recorder exists: nothing is lost
            listener = pub._pub.declare_matching_listener(lambda status: status.matching and matched.set())
            if pub._pub.matching_status.matching:
                matched.set()
            assert matched.wait(10)
            listener.undeclare()
            for k in range(2000):
                msg = state_pb2.JointState()
                msg.stamp.step, msg.stamp.sim_time = k, k * 0.001
                msg.q.extend([0.0] * 7)
                pub.put(msg)
            flushed = threading.Event()

            def watch():   # the file holds the 2000 messages once a flush has happened
                while not flushed.is_set():
                    try:
                        if sum(1 for _ in iter_records(path, ReadResult())) == 2000:
                            flushed.set()
                            return
                    except RecordingError:   # nothing flushed yet
                        pass
                    if rec.proc.poll() is not None or flushed.wait(0.1):
                        return

            thread = threading.Thread(target=watch, daemon=True)
            thread.start()
            thread.join(15)
            flushed.set()
        os.killpg(rec.proc.pid, signal.SIGKILL)
        rec.proc.wait(10)
    finally:
        rec.stop()
    n = 0
    with open(path, "rb") as f:   # the standard reader, streaming, up to the last complete chunk
        reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
        try:
            for _schema, channel, _message, decoded in reader.iter_decoded_messages(log_time_order=False):
                if channel.topic.endswith("state/joints"):
                    assert decoded.stamp.step == n
                    n += 1
        except Exception as exc:  # noqa: BLE001 - the reader stops where the file was cut
            print("standard reader stopped at the cut:", repr(exc))
    assert n == 2000
