"""Bad input for the recorder: it takes every key raw (``a3cqp/<robot>/**``).  Whatever
comes, on known keys or unknown ones, each sample is recorded, refused (undecodable: counted
``rejected/<key>``) or set aside (outside the key table: ``unknown/<key>``), and the file closes
and reads back with the standard MCAP reader, every message decoding with its schema."""

from __future__ import annotations

import dataclasses

from bad_input import bad_payloads, isolated_bus
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from a3cqp.v1 import agent_pb2, control_pb2, job_pb2, state_pb2
from services.common.config import load_config
from services.recorder.record import Recorder

VALID = {  # key suffix (under a3cqp/panda/) -> a valid message
    "state/joints": state_pb2.JointState(q=[0.0] * 7, dq=[0.0] * 7, tau_ext=[0.0] * 7),
    "cmd/torque": control_pb2.TorqueCommand(tau=[0.0] * 7),
    "agent/z/out": agent_pb2.AgentOutput(axis="z", w1=1.0, action=[0.0] * 4),
    "job/event": job_pb2.JobEvent(job="peg-in-hole", kind=job_pb2.JobEvent.PHASE, phase="insert"),
    "nowhere/in/the/table": state_pb2.FtWrench(wrench=[0.0] * 6),
}


@settings(max_examples=15, deadline=None)
@given(samples=st.lists(st.tuples(st.sampled_from(list(VALID)), st.data()), min_size=1, max_size=30))
def test_any_sample_is_recorded_refused_or_set_aside_and_the_file_reads_back(tmp_path_factory, samples):
    cfg = load_config()
    path = tmp_path_factory.mktemp("rec") / "bad.mcap"
    bus = isolated_bus(cfg, "recorder")
    rcfg = dataclasses.replace(cfg.recorder, flush_period_s=0.05)
    recorder = Recorder(bus, str(path), rcfg).start()
    try:
        for suffix, data in samples:
            _kind, payload = data.draw(bad_payloads(VALID[suffix]))
            assert bus.inject(f"{bus.keys.prefix}/{suffix}", payload) == 1
    finally:
        recorder.close()
        bus.close()
    recorded, _bytes, dropped = recorder.totals()
    counters = bus.counters.snapshot()
    refused = sum(v for k, v in counters.items() if k.startswith(("rejected/", "unknown/")))
    assert recorded + refused + dropped == len(samples) and dropped == 0
    assert recorder.error is None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        n = sum(1 for _ in reader.iter_decoded_messages())
    assert n == recorded
