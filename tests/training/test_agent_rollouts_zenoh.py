"""Fine-tuning on the full system over Zenoh: six live agents in training mode
(`a3cqp agent --mode train`), driven in lockstep by this test standing in for the controller, feed
a :class:`ZenohTrainer` with ``workers=6`` (the runner of `a3cqp train --rollouts zenoh`): A2C rounds
complete on the agents' segments (their eq. 30 rewards are the update's), nothing is dropped, and
the agents swap to each new policy version."""

import math
import threading
import time

import pytest
import torch

from a3cqp.v1 import agent_pb2, train_pb2
from services.common.bus import Bus
from services.common.keys import AXES
from training.distributed import ZenohTrainer, decode_segment, segment_dims
from training.trainer import PRESETS, Trainer

torch.set_num_threads(1)
PRESET = "a2c-only"        # the rounds are plain A2C rounds over the bus
ROUNDS = 2
WORKERS = len(AXES)


def observation(step: int) -> agent_pb2.AgentObservation:
    t = step / 100
    msg = agent_pb2.AgentObservation(
        e_x=[0.04 * math.sin(t + k) for k in range(6)], f_env=[0, 0, 6.0 + 4.0 * math.sin(3 * t), 0, 0, 0],
        f_ope=[3.0 * max(0.0, math.sin(2 * t)), 0, 0, 0, 0, 0], xdot=[0.02 * math.cos(t)] * 6, episode=1)
    msg.stamp.step = step
    return msg


@pytest.mark.timeout(240)
def test_six_training_agents_feed_a2c_rounds(router, cfg, services):
    t0 = time.monotonic()
    pre = PRESETS[PRESET]
    agents = [services.start(["agent", "--axis", a, "--mode", "train", "--preset", PRESET], router)
              for a in AXES]
    trainer = Trainer(cfg, pre, seed=0)
    with Bus("test-trainer", cfg, health=False) as bus:
        cond = threading.Condition()
        answers: dict[int, dict[str, int]] = {}          # step -> axis -> policy version
        segments: dict[int, list] = {}                   # policy version -> decoded segments seen
        alive: set[str] = set()

        def on_answer(msg, _key):
            with cond:
                answers.setdefault(msg.stamp.step, {})[msg.axis] = msg.policy_version
                cond.notify_all()

        def on_segment(msg, _key):
            td = decode_segment(msg, pre.n_steps, *segment_dims(pre.obs_mode))
            with cond:
                segments.setdefault(msg.policy_version, []).append(td)

        def on_alive(name, up):
            with cond:
                (alive.add if up else alive.discard)(name)
                cond.notify_all()

        bus.subscribe("a3cqp/panda/agent/*/out", agent_pb2.AgentOutput, on_answer)
        bus.subscribe(bus.keys.rollouts("*"), train_pb2.RolloutSegment, on_segment)
        bus.watch_alive(on_alive)
        with cond:
            assert cond.wait_for(lambda: {f"agent-{a}" for a in AXES} <= alive, 120), \
                [a.output[-400:] for a in agents]
        runner = ZenohTrainer(trainer, bus, WORKERS, round_timeout=60)
        results, errors = [], []

        def rounds():
            try:
                results.extend(runner.step() for _ in range(ROUNDS))
            except Exception as exc:  # noqa: BLE001 - reported by the test
                errors.append(exc)

        thread = threading.Thread(target=rounds, daemon=True)
        thread.start()
        obs_pub = bus.publisher(bus.keys.agent_obs)
        step, versions = 0, {}
        t_ready = time.monotonic() - t0
        deadline = time.monotonic() + 90
        while thread.is_alive() and time.monotonic() < deadline:
            for _ in range(50):   # lockstep: re-sent until all six answered (first samples may be lost)
                obs_pub.put(observation(step))
                with cond:
                    if cond.wait_for(lambda s=step: len(answers.get(s, {})) == WORKERS, 0.2):
                        versions[step] = dict(answers[step])
                        break
            else:
                raise AssertionError(f"not all agents answered observation {step}: {answers.get(step)}")
            step += 10
        thread.join(30)
    assert not errors and len(results) == ROUNDS, (errors, runner.summary(),
                                                   [a.output[-400:] for a in agents])
    assert dict(runner.segments) == {f"agent-{a}": ROUNDS for a in AXES}, runner.summary()
    assert sum(runner.dropped.values()) == 0 and runner.codec_rejected() == 0, runner.summary()
    assert runner.round == ROUNDS and runner.version == ROUNDS
    for version, out in enumerate(results, start=1):
        assert out["phase"] == "a2c" and math.isfinite(out["loss_objective"]), out
        mean = torch.cat([td["next", "reward"] for td in segments[version]]).mean()
        assert len(segments[version]) == WORKERS and abs(float(mean) - out["mean_reward"]) < 1e-5
    # Each agent answered with its checkpoint's version, then the trainer's 1, then 2: in order.
    for axis in AXES:
        seen = [v[axis] for _, v in sorted(versions.items())]
        trainer_versions = [v for v in seen if v <= ROUNDS]
        assert set(trainer_versions) == set(range(1, ROUNDS + 1)), (axis, seen)
        assert seen[len(seen) - len(trainer_versions):] == sorted(trainer_versions), (axis, seen)
    assert all(a.proc.poll() is None for a in agents)
    print(f"agents ready {t_ready:.1f} s, {ROUNDS} rounds in {step // 10} lockstep ticks, "
          f"{time.monotonic() - t0:.1f} s")
