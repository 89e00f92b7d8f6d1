"""Training mode of the agents (full-system fine-tuning): the trainer's sampling distribution, segments in the
trainer's format with eq. 30 rewards, version and round bookkeeping, episode and policy boundaries,
and the node's handling of the trainer's policies (on a stand-in bus, no Zenoh)."""

import copy
import math

import pytest
import torch
from stack_helpers import REPO
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from a3cqp.v1 import agent_pb2, train_pb2
from services.agents import law
from services.agents.node import AgentNode
from services.agents.policy import build, load_checkpoint
from services.agents.policy_bus import to_message
from services.common import codec
from services.common.config import load_config
from services.common.keys import Keys
from services.common.stats import Counters
from training.agent_worker import Sampler, SegmentBuilder, TrainingMode, critic_features, train_preset_steps
from training.distributed import decode_segment, segment_dims
from training.pointmass import CRITIC_EXTRA, DTYPE
from training.trainer import PRESETS, actor_module

torch.set_num_threads(1)
T = 5


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def shipped(cfg):
    return load_checkpoint(REPO / cfg.agents.train_policy, law.law_params(cfg, "x"))[0]


def trainer_actor(actor, version):
    new = copy.deepcopy(actor)
    new.version = version
    return new


def obs_at(t):
    """A varied signed observation (e_x, f_env, f_ope, xdot) of one axis at tick ``t``."""
    return (0.05 * math.sin(0.3 * t), -4.0 * (t % 3 == 0), 2.0 * math.cos(0.2 * t), 0.1 * math.sin(t))


def run(tm, ticks, t0=0):
    segments = []
    for t in range(t0, t0 + ticks):
        _out, seg = tm.tick(*obs_at(t))
        if seg is not None:
            segments.append((t, seg))
    return segments


def test_sampler_draws_the_trainers_distribution(shipped):
    features = torch.tensor([0.3, 0.1, 0.0, 0.9, 0.05, 0.05, 0.2], dtype=DTYPE)
    module = actor_module(shipped)
    for seed in range(3):
        torch.manual_seed(seed)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            theirs = module(TensorDict({"observation": features}, []))["action"]
        torch.manual_seed(seed)
        mine = Sampler(shipped)(features)
        assert mine.dtype == DTYPE and torch.equal(mine.float(), theirs.float())
    draws = torch.stack([Sampler(shipped)(features) for _ in range(400)])
    with torch.no_grad():
        loc, scale = shipped(features)
    assert torch.allclose(draws.mean(0).float(), loc, atol=4 * float(scale.max()) / 20)
    assert torch.allclose(draws.std(0).float(), scale, rtol=0.2)


def test_segment_format_rewards_and_actions(cfg, shipped):
    tm = TrainingMode(cfg, "x", shipped, T)
    assert run(tm, 3 * T) == [], "no trainer policy yet: nothing is recorded"
    assert tm.swap(trainer_actor(shipped, 3), 2, Counters())
    start = (tm.adapter.w_breve.clone(), tm.adapter.fd.clone())
    (t, seg), = run(tm, T + 1, 100)
    assert t == 100 + T and (seg.version, seg.round) == (3, 2)
    F, C = segment_dims(shipped.obs_mode)
    assert seg.observation.shape == (T + 1, F) and seg.critic_obs.shape == (T + 1, C)
    assert seg.action.shape == (T, 4) and seg.reward.shape == (T,)
    p = tm.adapter.params
    replay = law.AxisAdapter(cfg, "x", shipped)
    replay.w_breve, replay.fd = start
    for k in range(T):
        e_x, f_env, f_ope, xdot = obs_at(100 + k + 1)
        replay.apply(seg.action[k])                                 # the recorded action was the applied one
        s = law.normalize(e_x, f_env, f_ope, p)
        assert torch.equal(seg.observation[k + 1], replay.features(s))
        assert torch.equal(seg.critic_obs[k + 1], critic_features(s, replay.w_breve, replay.fd, e_x, xdot, p))
        assert float(seg.reward[k]) == float(law.reward(s, replay.fd, p))    # eq. 30 on the next state
    msg = codec.decode(train_pb2.RolloutSegment, seg.encode("agent-x").SerializeToString())
    assert (msg.worker, msg.policy_version, msg.round) == ("agent-x", 3, 2)
    td = decode_segment(msg, T, F, C)
    assert td.batch_size == torch.Size([1, T])
    assert torch.allclose(td["next", "reward"][0, :, 0], seg.reward, atol=1e-5)
    assert torch.allclose(td["action"][0], seg.action, atol=1e-6)
    assert torch.allclose(td["next", "observation"][0], seg.observation[1:].double(), atol=1e-6)
    assert not td["next", "done"].any() and not td["next", "terminated"].any()


def test_one_segment_per_round_and_fresh_segments_on_swap(cfg, shipped):
    tm, counts = TrainingMode(cfg, "z", shipped, T), Counters()
    tm.swap(trainer_actor(shipped, 1), 0, counts)
    assert [t for t, _ in run(tm, 4 * T)] == [T], "one segment per version and round"
    assert tm.builder.drop() == 0
    run(tm, 2, 50)
    assert tm.swap(trainer_actor(shipped, 2), 1, counts)
    assert counts.get("segments_dropped/policy") == 0, "nothing was being recorded"
    run(tm, 3, 60)                                     # a partial segment of the new version ...
    assert tm.swap(trainer_actor(shipped, 3), 2, counts)
    assert counts.get("segments_dropped/policy") == 1  # ... dropped by the next one
    assert not tm.swap(trainer_actor(shipped, 3), 4, counts), "not newer than the one in use"
    (t, seg), = run(tm, 2 * T, 70)
    assert t == 70 + T and (seg.version, seg.round) == (3, 2)


def test_episode_change_drops_the_partial_segment(cfg, shipped):
    tm, counts = TrainingMode(cfg, "rx", shipped, T), Counters()
    tm.swap(trainer_actor(shipped, 4), 7, counts)
    run(tm, T - 1)
    tm.reset("episode", counts)          # the actions drawn (the last one still waits for its reward)
    assert counts.get("segments_dropped/episode") == 1
    tm.reset("episode", counts)          # nothing left to drop
    assert counts.get("segments_dropped/episode") == 1
    (t, seg), = run(tm, T + 1, 10)
    assert t == 10 + T and (seg.version, seg.round) == (4, 7)
    initial = law.actor_features(law.normalize(*obs_at(10)[:3], tm.adapter.params),
                                 torch.tensor(tm.adapter.params.w_breve0, dtype=DTYPE),
                                 torch.tensor(tm.adapter.params.fd0, dtype=DTYPE), tm.adapter.params)
    assert torch.equal(seg.observation[0], initial), "the new episode's segment starts from the reset law"


def test_builder_needs_a_version_and_counts():
    b = SegmentBuilder(2)
    assert not b.recording and b.observe(torch.zeros(7), torch.zeros(16), 0.0) is None
    b.start(1, 0)
    for k in range(2):
        assert b.observe(torch.zeros(7), torch.zeros(16), float(k)) is None
        b.act(torch.ones(4))
    seg = b.observe(torch.zeros(7), torch.zeros(16), 2.0)
    assert seg.reward.tolist() == [1.0, 2.0] and not b.recording
    with pytest.raises(ValueError):
        SegmentBuilder(0)


def test_critic_features_honest_extras(cfg):
    assert CRITIC_EXTRA == 9, "the point mass's privileged critic layout changed: update critic_features"
    p = law.law_params(cfg, "ry")
    s = law.normalize(0.1, 1.0, 0.0, p)
    c = critic_features(s, torch.zeros(3, dtype=DTYPE), torch.tensor(1.0, dtype=DTYPE), 0.1, -20.0, p)
    assert c.shape == (segment_dims("law")[1],)
    assert torch.equal(c[:7], law.actor_features(s, torch.zeros(3), torch.tensor(1.0), p, "law"))
    extra = c[7:]
    assert math.isclose(float(extra[3]), 0.1 / p.e_max) and float(extra[4]) == -3.0
    assert extra[[0, 1, 2, 5, 6, 7, 8]].abs().sum() == 0, "what the 3-D system does not know is 0"


def test_presets_match_the_shipped_policy(shipped, cfg):
    path = REPO / cfg.agents.train_policy
    assert train_preset_steps("default", shipped, path) == PRESETS["default"].n_steps
    assert segment_dims(PRESETS["default"].obs_mode) == segment_dims(shipped.obs_mode)
    assert train_preset_steps("paper", shipped, path) == 0
    assert train_preset_steps("nope", shipped, path) == 0


class StandInBus:
    """What :class:`AgentNode` uses of a :class:`~services.common.bus.Bus`, recording the puts."""

    class _Pub:
        def __init__(self, bus, key):
            self.bus, self.key = bus, key

        def put(self, msg):
            self.bus.puts.append((self.key, msg))

    class _Loop:
        def record(self, _dt):
            pass

    def __init__(self):
        self.keys, self.counters, self.loop = Keys("panda"), Counters(), self._Loop()
        self.puts, self.rejected, self.subs = [], [], {}

    def publisher(self, key):
        return self._Pub(self, key)

    def subscribe(self, key, _cls, callback):
        self.subs[key] = callback

    def reject(self, key, reason):
        self.rejected.append((key, reason))

    def set_step(self, *_):
        pass


def test_node_takes_the_trainers_versions_and_answers_first(cfg, shipped):
    bus = StandInBus()
    worker = TrainingMode(cfg, "y", shipped, T)
    node = AgentNode(cfg, bus, "y", shipped, law.law_params(cfg, "y"), "train", worker)
    assert shipped.version > 1

    def policy(version, round_):
        msg = to_message(shipped, version, law.law_params(cfg, "x"))
        msg.stamp.step = round_
        node._on_policy(msg, bus.keys.policy)

    def obs(step, episode=1):
        msg = agent_pb2.AgentObservation(e_x=[0.01] * 6, f_env=[0.0, 3.0, 0, 0, 0, 0], f_ope=[0.0] * 6,
                                         xdot=[0.0] * 6, episode=episode)
        msg.stamp.step = step
        node._on_obs(msg, bus.keys.agent_obs)

    policy(1, 0)                       # lower than the checkpoint's version: the trainer's first
    assert node.run.version == 1 and bus.rejected == []
    policy(1, 0)                       # re-published while the trainer waits
    assert bus.counters.get("policy_repeats") == 1 and bus.rejected == []
    for k in range(T + 1):
        obs(10 * k)
    keys = [key for key, _ in bus.puts]
    rollout_key = bus.keys.rollouts("agent-y")
    assert keys.count(rollout_key) == 1 and keys[-2:] == [bus.keys.agent_out("y"), rollout_key]
    seg = bus.puts[-1][1]
    assert (seg.worker, seg.policy_version, seg.round) == ("agent-y", 1, 0)
    decode_segment(seg, T, *segment_dims("law"))
    assert all(m.policy_version == 1 for key, m in bus.puts if key == bus.keys.agent_out("y"))
    policy(2, 1)
    for k in range(T - 2):
        obs(100 + 10 * k)
    obs(200, episode=2)                # partial segment of version 2 dropped
    assert bus.counters.get("segments_dropped/episode") == 1
    policy(1, 5)                       # older than the one in use: refused
    assert len(bus.rejected) == 1 and "not newer" in bus.rejected[0][1]
    for k in range(1, T + 1):
        obs(200 + 10 * k, episode=2)
    seg = bus.puts[-1][1]
    assert bus.puts[-1][0] == rollout_key and (seg.policy_version, seg.round) == (2, 1)
    assert bus.counters.get("segments") == 2 and bus.counters.get("policy_swaps") == 2


def test_learned_mode_is_unchanged(cfg, shipped):
    bus = StandInBus()
    AgentNode(cfg, bus, "x", shipped, law.law_params(cfg, "x"), "learned")
    msg = to_message(shipped, 1, law.law_params(cfg, "x"))
    bus.subs[bus.keys.policy](msg, bus.keys.policy)
    assert len(bus.rejected) == 1, "at run time a version older than the checkpoint's is refused"
    actor, _ = build()
    assert actor.obs_mode == shipped.obs_mode
