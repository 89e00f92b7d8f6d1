"""`a3cqp train --init-policy`: fine-tuning starts from a checkpoint, not from the imitation warm start."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from services.agents.policy import PolicyError, load_checkpoint
from training.trainer import PRESETS, Trainer

SHIPPED = "training/policies/default.pt"


def test_init_from_loads_the_checkpoint_and_skips_imitation(cfg, monkeypatch):
    pre = dataclasses.replace(PRESETS["default"], num_envs=4, n_steps=5, critic_warmup_iters=2)
    tr = Trainer(cfg, pre, seed=0)
    assert tr.fresh
    version = tr.init_from(SHIPPED)
    shipped = load_checkpoint(SHIPPED, tr.law)[0]
    x = torch.rand(8, 7, dtype=torch.float64)
    assert version > 1 and not tr.fresh
    assert torch.equal(tr.actor(x)[0], shipped(x)[0])
    monkeypatch.setattr(tr, "imitate", lambda: pytest.fail("imitation must not run after init_from"))
    tr.run(total_steps=3 * 4 * 5)
    assert tr.iters == 3 and tr.steps == 60


def test_init_from_refuses_a_policy_of_another_shape(cfg):
    tr = Trainer(cfg, PRESETS["paper"], seed=0)       # paper preset: 3 inputs, the shipped policy has 7
    with pytest.raises(PolicyError, match="does not match"):
        tr.init_from(SHIPPED)
