"""Bad input for the trainer of ``a3cqp train --rollouts zenoh``: its key,
``train/rollouts/<worker>``, in process on an isolated bus.  Every segment is taken for the round or
refused (by the codec or the trainer's own checks) and counted in health; the trainer still takes
a good segment afterwards."""

from __future__ import annotations

import pytest
import torch
from bad_input import inject_accounted, isolated_bus
from hypothesis import given, settings
from hypothesis import strategies as st

from a3cqp.v1 import train_pb2
from services.common.config import load_config
from training.distributed import ZenohTrainer, segment_dims
from training.trainer import PRESETS, Trainer

torch.set_num_threads(1)
PRESET = "a2c-only"


@pytest.fixture(scope="module")
def runner():
    cfg = load_config()
    bus = isolated_bus(cfg, "trainer")
    runner = ZenohTrainer(Trainer(cfg, PRESETS[PRESET], seed=0), bus, workers=10**6)
    yield runner
    bus.close()


def segment(runner, worker: str) -> train_pb2.RolloutSegment:
    n, T = 2, PRESETS[PRESET].n_steps
    obs, critic = segment_dims(PRESETS[PRESET].obs_mode)
    msg = train_pb2.RolloutSegment(worker=worker, policy_version=runner.version, round=runner.round)
    for name, shape in (("observation", (n, T + 1, obs)), ("critic_obs", (n, T + 1, critic)),
                        ("action", (n, T, 4)), ("reward", (n, T)), ("done", (n, T)), ("terminated", (n, T))):
        size = 1
        for d in shape:
            size *= d
        msg.tensors.add(name=name, shape=list(shape), data=[0.0] * size)
    return msg


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_bad_segments_are_counted_and_good_ones_still_taken(runner, data):
    bus = runner.bus
    key = bus.keys.rollouts("w0")
    inject_accounted(data, bus, key, train_pb2.RolloutSegment, segment(runner, "w0"))
    assert not any(k.startswith("errors/") for k in bus.counters.snapshot()), bus.counters.snapshot()
    with runner.cond:
        runner.pending.clear()
    good = bus.keys.rollouts("good")
    bus.inject(good, segment(runner, "good").SerializeToString())
    assert "good" in runner.pending, "the trainer stopped taking segments"
