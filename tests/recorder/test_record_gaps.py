"""Samples lost on the way are gaps in the publishers' sequence numbers: `a3cqp record` (a real
process, over a real router) writes each into the MCAP file and says how many were lost."""

from __future__ import annotations

from mcap.reader import make_reader
from stack_helpers import ServiceProcess

from a3cqp.v1 import state_pb2
from services.common.bus import Bus
from services.recorder.gaps import GAP_RECORD
from services.recorder.mcapio import ReadResult, iter_records


def _joints(step: int) -> state_pb2.JointState:
    msg = state_pb2.JointState()
    msg.stamp.step, msg.stamp.sim_time = step, step * 0.001
    msg.q.extend([0.0] * 7)
    return msg


def _skip(pub, n: int) -> None:
    """A publisher that skips ``n`` sequence numbers: what a sample lost on the way looks like."""
    for _ in range(n):
        pub.stream.next_attachment()


def _record(path, router, cfg, publish) -> ServiceProcess:
    rec = ServiceProcess(["record", str(path)], router)
    try:
        rec.wait_for_line("recording", timeout=30)
        with Bus("probe", cfg, health=False) as bus:
            publish(bus)
        rec.stop()
        rec.wait_for_line("closed", timeout=10)
    finally:
        rec.stop()
    return rec


def test_skipped_sequence_numbers_are_gap_records(tmp_path, router, cfg):
    path = tmp_path / "gaps.mcap"

    def publish(bus):
        joints, ft = bus.publisher(bus.keys.joints), bus.publisher(bus.keys.ft)
        assert joints.wait_matched(10) and ft.wait_matched(10)
        step = 0
        for burst, skipped in ((10, 3), (10, 1), (5, 0)):
            for _ in range(burst):
                joints.put(_joints(step))
                step += 1
            _skip(joints, skipped)
        _skip(ft, 2)        # the first two samples of a stream declared after the recorder started
        for _ in range(4):
            ft.put(state_pb2.FtWrench())

    rec = _record(path, router, cfg, publish)
    closed = rec.wait_for_line("closed", timeout=1)
    assert closed.endswith("6 samples lost on 2 channels"), closed
    assert rec.proc.returncode == 1, rec.output       # an incomplete recording is not a success

    result = ReadResult()
    topics = [m.topic for m in iter_records(path, result)]
    assert topics.count("a3cqp/panda/state/joints") == 25 and topics.count("a3cqp/panda/state/ft") == 4
    gaps = sorted((g.topic.rsplit("/", 1)[-1], g.first, g.last, g.count) for g in result.gaps)
    assert gaps == [("ft", 0, 1, 2), ("joints", 10, 12, 3), ("joints", 23, 23, 1)]

    with open(path, "rb") as f:   # the standard reader sees the same records, from the file's index
        reader = make_reader(f)
        records = [m.metadata for m in reader.iter_metadata() if m.name == GAP_RECORD]
        assert reader.get_summary().statistics.metadata_count == 3
    assert sorted((r["topic"].rsplit("/", 1)[-1], r["from"], r["to"], r["count"]) for r in records) == [
        ("ft", "0", "1", "2"), ("joints", "10", "12", "3"), ("joints", "23", "23", "1")]
    # MCAP's sequence field is the publisher's own counter, gaps included
    sequences = [m.sequence for m in iter_records(path) if m.topic.endswith("state/joints")]
    assert sequences == [*range(10), *range(13, 23), *range(24, 29)]


def test_a_complete_recording_says_nothing_lost(tmp_path, router, cfg):
    path = tmp_path / "complete.mcap"

    def publish(bus):
        joints = bus.publisher(bus.keys.joints)
        assert joints.wait_matched(10)
        for step in range(500):
            joints.put(_joints(step))

    rec = _record(path, router, cfg, publish)
    assert rec.wait_for_line("closed", timeout=1).endswith("nothing lost")
    assert rec.proc.returncode == 0, rec.output
    result = ReadResult()
    assert sum(1 for _ in iter_records(path, result)) >= 500 and result.gaps == []
