"""Rollouts over the bus: 2 `a3cqp rollout-worker`s + `a3cqp train --rollouts zenoh` on a loopback
router complete rounds; a segment with a bad shape, one with a NaN and one from a stale policy
version are each dropped and counted; the segment format round-trips a real rollout exactly."""

import dataclasses
import re
import threading

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from a3cqp.v1 import train_pb2
from services.common import codec
from services.common.bus import Bus
from training.distributed import BadSegment, decode_segment, encode_segment, segment_dims
from training.trainer import PRESETS, Trainer

torch.set_num_threads(1)
N_STEPS = PRESETS["a2c-only"].n_steps
F, C = segment_dims("law")


def _segment(version, round_, n=2, obs_shape=None, nan=False, worker="evil"):
    msg = train_pb2.RolloutSegment(worker=worker, policy_version=version, round=round_)
    shapes = {"observation": obs_shape or (n, N_STEPS + 1, F), "critic_obs": (n, N_STEPS + 1, C),
              "action": (n, N_STEPS, 4), "reward": (n, N_STEPS), "done": (n, N_STEPS),
              "terminated": (n, N_STEPS)}
    for name, shape in shapes.items():
        data = torch.zeros(shape).reshape(-1)
        if nan and name == "reward":
            data[3] = float("nan")
        msg.tensors.add(name=name, shape=list(shape), data=data.tolist())
    return msg


def test_segment_round_trip_and_checks():
    from services.common.config import load_config
    cfg = load_config()
    pre = dataclasses.replace(PRESETS["a2c-only"], num_envs=4)
    tr = Trainer(cfg, pre, seed=0)
    with set_exploration_type(ExplorationType.RANDOM):
        ro = tr._rollout(tr.actor_td)
    msg = codec.decode(train_pb2.RolloutSegment, encode_segment(ro, "w0", 3, 2).SerializeToString())
    td = decode_segment(msg, N_STEPS, F, C)
    for key in ("observation", "critic_obs", "action", ("next", "observation"), ("next", "reward"),
                ("next", "done")):
        assert torch.allclose(td[key].double(), ro[key].double(), atol=1e-6), key
    with pytest.raises(BadSegment) as bad:
        decode_segment(_segment(1, 0, obs_shape=(2, N_STEPS, F)), N_STEPS, F, C)
    assert bad.value.kind == "malformed"
    with pytest.raises(BadSegment) as bad:
        decode_segment(_segment(1, 0, nan=True), N_STEPS, F, C)
    assert bad.value.kind == "nonfinite"
    with pytest.raises(codec.Rejected):           # the bus refuses it even before our checks
        codec.decode(train_pb2.RolloutSegment, _segment(1, 0, nan=True).SerializeToString())


@pytest.mark.timeout(120)
def test_two_workers_and_trainer_drop_corrupt_segments(router, cfg, services, tmp_path):
    rounds = 8
    trainer = services.start(["train", "--rollouts", "zenoh", "--workers", "2", "--preset", "a2c-only",
                              "--steps", str(rounds * 2 * 4 * N_STEPS), "--out", str(tmp_path / "run"),
                              "--no-progress", "--eval-every", "0", "--val-n", "2", "--heldout-n", "2",
                              "--round-timeout", "30"], router)
    workers = [services.start(["rollout-worker", "--worker", f"w{i}", "--index", str(i), "--preset",
                               "a2c-only", "--envs", "4", "--idle-exit", "30"], router) for i in range(2)]
    seen = threading.Event()
    versions = []

    def on_policy(msg, _key):
        versions.append((msg.version, msg.stamp.step))
        if msg.version >= 2:
            seen.set()

    with Bus("evil", cfg, health=False) as bus:
        bus.subscribe(bus.keys.policy, train_pb2.PolicyParameters, on_policy)
        assert seen.wait(60), trainer.output
        version, round_ = versions[-1]
        pub = bus.publisher(bus.keys.rollouts("evil"))
        pub.put(_segment(version, round_, obs_shape=(2, N_STEPS, F)))      # malformed
        pub.put(_segment(version, round_, nan=True))                          # non-finite
        pub.put(_segment(version - 1, round_ - 1))                            # stale policy
        line = trainer.wait_for_line("distributed:", timeout=90)
    assert trainer.proc.wait(30) == 0, trainer.output
    fields = dict(re.findall(r"(\w+)=(\S+)", line))
    assert int(fields["rounds"]) >= rounds
    assert int(fields["stale"]) >= 1 and int(fields["malformed"]) >= 1, line
    assert int(fields["codec_rejected"]) >= 1, line                          # the NaN one
    per_worker = dict(item.split(":") for item in fields["segments"].split(","))
    assert set(per_worker) == {"w0", "w1"} and all(int(v) >= 2 for v in per_worker.values()), line
    assert "evil" not in per_worker
    assert (tmp_path / "run" / "policy.pt").exists()
    for w in workers:
        w.wait_for_line("round 0 published", timeout=10)
