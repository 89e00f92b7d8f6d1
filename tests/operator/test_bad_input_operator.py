"""Bad input for the operator: its one key, ``controller/status``, in process (every sample
received or rejected and counted, the next good status answered with a bounded push), and
scenario files of any shape (a :class:`ScenarioError` naming the field, never another exception)."""

from __future__ import annotations

import numpy as np
import pytest
from bad_input import Capture, inject_accounted, isolated_bus
from hypothesis import given, settings
from hypothesis import strategies as st

from a3cqp.v1 import control_pb2
from services.common.config import load_config
from services.operator.node import OperatorNode
from services.operator.scenario import Operator, ScenarioError, load, parse


class Op:
    def __init__(self, cfg):
        _name, segments = load("relocate")
        self.max_force = max(s.params.get("max_force", 0.0) for s in segments)
        self.bus = isolated_bus(cfg, "operator")
        self.node = OperatorNode(self.bus, Operator(segments), 10, cfg.clock.dt, loop=True)
        self.out = self.node.pub = Capture()
        self.k = 0

    def status(self, step=None):
        msg = control_pb2.ControllerStatus(episode=1)
        msg.stamp.step = self.k + 10 if step is None else step
        msg.stamp.sim_time = msg.stamp.step * 1e-3
        msg.pose.position.extend([0.3, 0.0, 0.4])
        msg.pose.quaternion.extend([1.0, 0.0, 0.0, 0.0])
        return msg

    def tick(self):
        self.k += 400  # 0.4 s a tick: the scenario's push comes and goes
        self.bus.inject(self.bus.keys.controller_status, self.status(self.k).SerializeToString())
        out = self.out.last
        assert out is not None and out.stamp.step == self.k, "the operator stopped answering"
        w = np.asarray(out.wrench)
        assert np.all(np.isfinite(w)) and np.linalg.norm(w[:3]) <= self.max_force + 1e-9, w


@pytest.fixture(scope="module")
def op():
    op = Op(load_config())
    op.tick()
    yield op
    op.bus.close()


@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_bad_status_is_counted_and_the_push_stays_bounded(op, data):
    key = op.bus.keys.controller_status
    inject_accounted(data, op.bus, key, control_pb2.ControllerStatus, op.status())
    op.tick()


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30), st.text(max_size=5),
                     st.floats(allow_nan=True, allow_infinity=True))
_values = st.recursive(_scalars, lambda inner: st.one_of(st.lists(inner, max_size=7),
                                                         st.dictionaries(st.text(max_size=10), inner,
                                                                         max_size=6)), max_leaves=20)
_fields = st.sampled_from(["kind", "start_s", "duration_s", "wrench", "offset", "stiffness", "max_force",
                           "period_s", "seed", "extra"])
_segment = st.one_of(st.dictionaries(_fields, _values, max_size=8),
                     st.fixed_dictionaries({"kind": st.sampled_from(["spring", "constant", "random"])},
                                           optional={f: _values for f in ("start_s", "duration_s", "wrench",
                                                                          "offset", "stiffness", "max_force",
                                                                          "period_s", "seed")}))
_docs = st.one_of(_values, st.fixed_dictionaries(
    {"segments": st.one_of(_values, st.lists(_segment, max_size=3))}, optional={"name": _values}))


@settings(max_examples=300, deadline=None)
@given(doc=_docs)
def test_any_scenario_document_parses_or_names_what_is_wrong(doc):
    try:
        _name, segments = parse(doc)
    except ScenarioError as exc:
        assert "segments" in str(exc), exc
        return
    assert segments
    op = Operator(segments)
    for t in np.linspace(0.0, op.end_s, 7):
        assert np.all(np.isfinite(op.wrench(t, [0.3, 0.0, 0.4])))


@pytest.mark.parametrize("content", [b"\xff\xfe\x00 not text", b"segments: [\n", b"- just\n- a list\n",
                                     b"segments:\n  - {kind: constant, start_s: 0, duration_s: 1, "
                                     b"wrench: [0, 0, .inf, 0, 0, 0]}\n"])
def test_damaged_scenario_files_are_clear_errors(tmp_path, content):
    path = tmp_path / "bad.yaml"
    path.write_bytes(content)
    with pytest.raises(ScenarioError, match=str(path)):
        load(str(path))


def test_a_folder_is_no_scenario(tmp_path):
    (tmp_path / "dir.yaml").mkdir()
    with pytest.raises(ScenarioError, match="dir.yaml"):
        load(str(tmp_path / "dir.yaml"))

