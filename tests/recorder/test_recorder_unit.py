"""The recorder, replayer and report without a bus: log times, drops, pacing, damaged files."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from a3cqp.v1 import control_pb2, health_pb2, job_pb2, state_pb2
from services.common.config import load_config
from services.common.keys import Keys
from services.common.sequence import Stamp, attachment
from services.common.stats import Counters
from services.recorder.mcapio import ReadResult, RecordingError, iter_records, message_class
from services.recorder.record import Recorder
from services.recorder.replay import Replayer, schedule

REPO = Path(__file__).resolve().parents[2]


class FakeBus:
    """What the Recorder uses of a Bus: keys, counters, levels, subscribe_raw."""

    def __init__(self):
        self.keys, self.counters, self.callback, self.levels = Keys("panda"), Counters(), None, {}

    def level(self, name, read):
        self.levels[name] = read

    def subscribe_raw(self, key, callback, attachment=False):
        self.callback = callback
        return type("Sub", (), {"undeclare": lambda self: None})()


def _joints(step: int) -> bytes:
    msg = state_pb2.JointState()
    msg.stamp.step, msg.stamp.sim_time = step, step * 0.001
    msg.q.extend([0.1 * step] * 7)
    return msg.SerializeToString()


def _status(step: int, phase: str, dominant: int) -> bytes:
    msg = control_pb2.ControllerStatus(phase=phase)
    msg.stamp.step, msg.stamp.sim_time = step, step * 0.001
    msg.weights_local.extend([0.6, 0.3, 0.1] * 6)
    msg.f_d.extend([1.0] * 6)
    msg.e_x_local.extend([0.01] * 6)
    msg.f_env_local.extend([2.0] * 6)
    msg.f_ope_local.extend([0.0] * 6)
    msg.dominant_task.extend([dominant] * 6)
    msg.pose.position.extend([0.3, 0.0, 0.4 - step * 1e-5])
    msg.target.position.extend([0.3, 0.0, 0.35])
    return msg.SerializeToString()


def write_file(path: Path, episodes: int = 2, steps: int = 3000, flush_period_s: float = 1.0,
               chunk_size: int = 1 << 20) -> FakeBus:
    rcfg = dataclasses.replace(load_config().recorder, flush_period_s=flush_period_s, chunk_size=chunk_size)
    bus = FakeBus()
    rec = Recorder(bus, str(path), rcfg).start()
    keys = bus.keys
    for _ in range(episodes):
        for k in range(steps):
            bus.callback(keys.joints, _joints(k))
            bus.callback(keys.controller_status, _status(k, "approach" if k < steps // 2 else "insert",
                                                         1 if k < steps // 2 else 3))
            if k % 1000 == 0:
                bus.callback(keys.health("sim"), health_pb2.Health(service="sim").SerializeToString())
        ev = job_pb2.JobEvent(kind=job_pb2.JobEvent.SUCCESS, phase="insert", duration_s=1.5)
        ev.stamp.step, ev.stamp.sim_time = steps - 1, (steps - 1) * 0.001
        bus.callback(keys.job_event, ev.SerializeToString())
    bus.callback("a3cqp/panda/not/a/key", b"x")
    bus.callback(keys.joints, b"\xff\xff\xff")
    rec.close()
    return rec


@pytest.fixture(scope="module")
def small_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "small.mcap"
    rec = write_file(path)
    assert rec.unknown == {"a3cqp/panda/not/a/key": 1}
    assert rec.rejected == {"a3cqp/panda/state/joints": 1}
    return path


def test_standard_reader_decodes_every_message(small_file):
    with open(small_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        for channel in summary.channels.values():
            assert channel.message_encoding == "protobuf"
            assert schemas[channel.schema_id].encoding == "protobuf"
            assert schemas[channel.schema_id].name == message_class(channel.topic).DESCRIPTOR.full_name
        n = sum(1 for _ in reader.iter_decoded_messages(log_time_order=False))
    assert n == 2 * (3000 + 3000 + 3 + 1) == summary.statistics.message_count


def test_log_time_continues_across_resets(small_file):
    per_topic: dict[str, list[int]] = {}
    for msg in iter_records(small_file):
        per_topic.setdefault(msg.topic, []).append(msg.log_time)
    joints = per_topic["a3cqp/panda/state/joints"]
    assert joints[:3] == [0, 1_000_000, 2_000_000]
    assert all(b > a for a, b in zip(joints, joints[1:], strict=False))  # monotonic across the reset
    assert joints[3000] == joints[2999] + 1_000_000                       # the next epoch follows on
    assert per_topic["a3cqp/panda/health/sim"] == sorted(per_topic["a3cqp/panda/health/sim"])
    for times in per_topic.values():
        assert times == sorted(times)


def _joint_steps(path) -> list[tuple[int, int]]:
    """(stamp step, log_time) of every joint state in a file, in file order."""
    return [(state_pb2.JointState.FromString(m.data).stamp.step, m.log_time) for m in iter_records(path)
            if m.topic == "a3cqp/panda/state/joints"]


def test_split_goes_on_in_the_next_file(tmp_path):
    bus = FakeBus()
    path = tmp_path / "run.mcap"
    rec = Recorder(bus, str(path), load_config().recorder).start()
    for k in range(500):
        bus.callback(bus.keys.joints, _joints(k))
    rec.split()
    for k in range(500, 1200):
        bus.callback(bus.keys.joints, _joints(k))
    rec.close()
    assert rec.paths == [str(path), str(tmp_path / "run.1.mcap")]
    first, second = (_joint_steps(p) for p in rec.paths)
    assert [s for s, _ in first] == list(range(500)) and [s for s, _ in second] == list(range(500, 1200))
    assert second[0][1] > first[-1][1]  # the log clock carries on from one file to the next
    with open(rec.paths[1], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 700 and len(summary.channels) == 1


def test_split_period_bounds_each_file(tmp_path):
    rcfg = dataclasses.replace(load_config().recorder, split_period_s=0.2)
    bus = FakeBus()
    rec = Recorder(bus, str(tmp_path / "run.mcap"), rcfg).start()
    k = 0
    deadline = time.monotonic() + 20
    while len(rec.paths) < 3 and time.monotonic() < deadline:  # messages go on until two splits
        bus.callback(bus.keys.joints, _joints(k))
        k += 1
    rec.close()
    assert len(rec.paths) >= 3
    steps = [s for p in rec.paths for s, _ in _joint_steps(p)]
    assert steps == list(range(k))  # nothing lost or doubled at the seams


def test_full_queue_counts_drops(tmp_path):
    rcfg = dataclasses.replace(load_config().recorder, queue_size=3)
    bus = FakeBus()
    rec = Recorder(bus, str(tmp_path / "x.mcap"), rcfg)   # not started: nothing drains the queue
    rec.bus.subscribe_raw("a3cqp/panda/**", rec._on_sample)
    for k in range(10):
        bus.callback(bus.keys.joints, _joints(k))
    assert rec.stats["a3cqp/panda/state/joints"].dropped == 7
    assert bus.counters.get("dropped/a3cqp/panda/state/joints") == 7


def test_gaps_follow_each_stream_across_a_split(tmp_path):
    bus = FakeBus()
    path = tmp_path / "run.mcap"
    rec = Recorder(bus, str(path), load_config().recorder).start()
    old = Stamp(stream=1, declared_ns=rec.gaps.started_ns - 1, sequence=0)   # declared before
    new = Stamp(stream=2, declared_ns=rec.gaps.started_ns + 1, sequence=0)   # declared after
    for seq in (500, 501, 503):          # joined in its middle: 500 is not a gap, 502 is
        bus.callback(bus.keys.joints, _joints(seq), attachment(old._replace(sequence=seq)))
    rec.split()
    for seq in (504, 510):               # the stream goes on in the next file: 505-509 missed
        bus.callback(bus.keys.joints, _joints(seq), attachment(old._replace(sequence=seq)))
    wrench = state_pb2.FtWrench().SerializeToString()
    for seq in (1, 2, 2, 3):             # declared after the start: 0 missed; the second 2 is late
        bus.callback(bus.keys.ft, wrench, attachment(new._replace(sequence=seq)))
    bus.callback(bus.keys.ft, state_pb2.FtWrench().SerializeToString())  # not sequenced: not followed
    rec.close()
    first, second = ReadResult(), ReadResult()
    list(iter_records(rec.paths[0], first))
    list(iter_records(rec.paths[1], second))
    assert [(g.first, g.last) for g in first.gaps] == [(502, 502)]
    assert sorted((g.topic.rsplit("/", 1)[-1], g.first, g.last) for g in second.gaps) == [
        ("ft", 0, 0), ("joints", 505, 509)]
    assert rec.gaps.lost == {bus.keys.joints: 6, bus.keys.ft: 1} and rec.gaps.late == {bus.keys.ft: 1}
    assert rec.gaps.verdict() == "7 samples lost on 2 channels"
    assert bus.counters.get(f"lost/{bus.keys.joints}") == 6 and bus.levels["lost"]() == 7
    table = {line.split()[0]: line.split()[1:] for line in rec.summary().splitlines()[1:]}
    assert table[bus.keys.joints][-1] == "6" and table["total"][-1] == "7"   # the "lost" column


def test_backlog_levels_show_a_writer_falling_behind(tmp_path):
    bus = FakeBus()
    rec = Recorder(bus, str(tmp_path / "x.mcap"), load_config().recorder).start()
    with rec._lock:  # the writer thread blocks on its first message's stats: the queue fills
        for k in range(50):
            bus.callback(bus.keys.joints, _joints(k))
        assert bus.levels["backlog_peak"]() >= 49
        assert bus.levels["backlog"]() >= 49
    rec.close()
    assert bus.levels["backlog"]() == 0 and bus.levels["backlog_peak"]() >= 49


def test_schedule_keeps_relative_timing():
    t = [1_000_000_000, 1_000_000_000, 1_500_000_000, 1_400_000_000, 3_000_000_000]
    assert schedule(t, 1.0) == [0.0, 0.0, 0.5, 0.5, 2.0]      # never backwards
    assert schedule(t, 2.0) == [0.0, 0.0, 0.25, 0.25, 1.0]
    assert schedule(t, float("inf")) == [0.0] * 5


def test_replayer_paces_with_its_clock():
    from services.recorder.mcapio import RawMessage

    now = [0.0]
    waits, sent = [], []

    def wait(seconds):
        waits.append(round(seconds, 6))
        now[0] += seconds
        return False

    msgs = [RawMessage(f"a3cqp/panda/t{i}", "", i, int(i * 0.25e9), i, bytes([i])) for i in range(5)]
    rep = Replayer(msgs, lambda key, data: sent.append((key, data, now[0])), 1.0, prefix="replay/",
                   clock=lambda: now[0], wait=wait)
    assert rep.run_once() == 5
    assert [s[0] for s in sent] == [f"replay/a3cqp/panda/t{i}" for i in range(5)]
    assert [s[2] for s in sent] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert waits == [0.25, 0.25, 0.25, 0.25]


def _cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "services.cli", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.system  # `a3cqp replay` as a process
def test_truncated_file_reads_up_to_the_last_chunk(tmp_path):
    path = tmp_path / "chunks.mcap"
    write_file(path, episodes=1, steps=4000, chunk_size=64 * 1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    result = ReadResult()
    got = list(iter_records(cut, result))
    assert result.truncated and not result.summary and 0 < len(got) < 8000
    assert "ends abruptly" in result.reason or "incomplete" in result.reason
    proc = _cli("replay", str(cut), "--topics", "none")
    assert "Traceback" not in proc.stderr
    assert "warning" in proc.stderr and "no message to replay" in proc.stderr and proc.returncode == 2


@pytest.mark.system  # `a3cqp report` as a process
@pytest.mark.parametrize("damage", ["garbage", "header_only", "flipped", "empty", "missing"])
def test_damaged_files_give_a_clear_error(tmp_path, small_file, damage):
    data = small_file.read_bytes()
    bad = tmp_path / f"{damage}.mcap"
    if damage == "garbage":
        bad.write_bytes(b"this is not an mcap file at all" * 10)
    elif damage == "header_only":
        bad.write_bytes(data[:12])
    elif damage == "flipped":
        at = 200  # inside the first chunk's compressed messages
        bad.write_bytes(data[:at] + bytes(b ^ 0x5A for b in data[at:at + 64]) + data[at + 64:])
    elif damage == "empty":
        bad.write_bytes(b"")
    with pytest.raises(RecordingError) as info:
        list(iter_records(bad))
    assert str(bad) in str(info.value)
    proc = _cli("report", str(bad), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and f"a3cqp report: {bad}" in proc.stderr


def test_report_writes_figures_and_summary(tmp_path, small_file):
    from services.recorder.report import write_report

    written = write_report(str(small_file), str(tmp_path / "out"), ["z", "x"])
    names = sorted(Path(p).name for p in written)
    assert names == ["axis_x.png", "axis_z.png", "summary.md"]
    for p in written[:2]:
        assert Path(p).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and Path(p).stat().st_size > 20_000
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "| successes | 2 (durations 1.50, 1.50 s) |" in md
    assert "controller statuses, 1 episode(s)" in md
    assert "approach" in md and "insert" in md
