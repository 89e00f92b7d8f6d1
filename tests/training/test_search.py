"""The reward-only search of the mode policy: CMA-ES leaves always-IK, resumes bit for bit, and the
CLI exports a policy that an agent loads; the trainer's warm start can imitate it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from services.agents.mode_policy import ModePolicy
from services.agents.runtime_policy import load_runtime_policy
from services.common.config import load_config
from training.cli import train_main, validation_seeds
from training.evaluate import baseline, evaluate
from training.pointmass import PointMassBatch
from training.search import ModeSearch, SearchPreset
from training.trainer import PRESETS, Trainer

torch.set_num_threads(1)
SMALL = SearchPreset(popsize=12, scenarios=4, validate_every=4, seconds=5.0)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_the_search_leaves_always_ik_from_the_reward(cfg):
    val = validation_seeds(cfg, 8)
    search = ModeSearch(cfg, SMALL, seed=0, validation=val, progress=False)
    always_ik = evaluate(cfg, baseline("ik"), val)["mean"]
    assert search.validate(np.zeros(search.n_params)) == pytest.approx(always_ik)  # where it starts
    for _ in range(25):
        search.step()
    assert search.best.score > always_ik + 50, [r.get("val_return") for r in search.history]
    s = np.random.default_rng(0).random((500, 4))  # s̃ and the axis's kind ...
    s[:250, 2] = 0.0                               # ... half of it with no operator's force
    s[:, 3] = s[:, 3] < 0.5                        # half of it along the pressing axis
    modes = search.policy().modes(s)
    assert len(set(modes.tolist())) >= 2   # it switches between tasks


def test_a_resumed_search_goes_on_exactly(cfg, tmp_path):
    val = validation_seeds(cfg, 4)
    preset = dataclasses.replace(SMALL, seconds=600.0)   # both lanes throughout: no wall-clock choice
    straight = ModeSearch(cfg, preset, seed=3, validation=val, progress=False)
    for _ in range(6):
        straight.step()
    first = ModeSearch(cfg, preset, seed=3, validation=val, out_dir=tmp_path, progress=False)
    for _ in range(3):
        first.step()
    first.save_state(first.state_path())
    resumed = ModeSearch(cfg, preset, seed=3, validation=val, out_dir=tmp_path, progress=False)
    resumed.load_state(resumed.state_path())
    for _ in range(3):
        resumed.step()
    drop = ("seconds",)
    assert ([{k: v for k, v in r.items() if k not in drop} for r in resumed.history]
            == [{k: v for k, v in r.items() if k not in drop} for r in straight.history])
    with pytest.raises(ValueError, match="another search preset"):
        ModeSearch(cfg, dataclasses.replace(preset, popsize=8), seed=3, validation=val,
                   progress=False).load_state(first.state_path())


def test_the_cli_exports_a_mode_policy_and_the_trainer_imitates_it(cfg, tmp_path):
    out = tmp_path / "search"
    assert train_main(["--preset", "search", "--time-budget", "4", "--val-n", "4", "--heldout-n", "4",
                       "--out", str(out), "--no-progress"]) == 0
    policy, _law, ckpt = load_runtime_policy(out / "policy.npz")
    assert isinstance(policy, ModePolicy) and ckpt["meta"]["preset"] == "search"
    assert (out / "table.md").read_text().count("|") > 10 and (out / "fig5.png").exists()
    small = dataclasses.replace(PRESETS["default"], num_envs=8, n_steps=5, hidden=(16, 16), bc_iters=30)
    trainer = Trainer(cfg, small, seed=0)
    trainer.imitate_policy(out / "policy.npz")
    trainer.imitate()
    core = PointMassBatch(cfg, 8, "law")                    # states the teacher leads to
    core.reset(validation_seeds(cfg, 8))
    seen, teacher_seen = [], []
    for _ in range(300):
        seen.append(core.actor_obs())
        teacher_seen.append(core.actor_obs(policy.obs_mode))
        core.step(torch.as_tensor(policy.act(teacher_seen[-1].numpy())))
    taught = torch.as_tensor(policy.act(torch.cat(teacher_seen).numpy()))  # s̃ and the axis's kind
    learned = trainer.actor.act(torch.cat(seen))                          # the student's: the law's
    agree = ((learned > 0) == (taught > 0)).double().mean()
    assert agree > 0.8, float(agree)   # the actor's mean has the teacher's signs
