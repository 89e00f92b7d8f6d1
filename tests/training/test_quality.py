"""training.quality: the from-scratch measurement (bar, first time above it, held-out verdict)."""

import dataclasses

import pytest
import torch

from services.common.config import load_config
from training.cli import validation_seeds
from training.evaluate import baseline, evaluate, heldout_seeds
from training.quality import QUALITY_MARGIN, quality_bar, quality_run
from training.trainer import PRESETS

torch.set_num_threads(1)

TINY = dataclasses.replace(PRESETS["a2c-only"], num_envs=8, n_steps=5)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_the_bar_is_the_better_baseline_plus_the_margin(cfg):
    val = validation_seeds(cfg, 4)
    bar, base = quality_bar(cfg, val)
    best = max(evaluate(cfg, baseline(b), val)["mean"] for b in ("rule", "ik"))
    assert base["rule"] == evaluate(cfg, baseline("rule"), val)["mean"]
    assert bar == pytest.approx(best + QUALITY_MARGIN * abs(best))


@pytest.mark.parametrize("bar, reached", [(-float("inf"), True), (float("inf"), False)])
def test_a_run_records_when_it_first_beats_the_bar_and_its_heldout_verdict(cfg, bar, reached):
    row = quality_run(cfg, TINY, 0, 1.0, validation_seeds(cfg, 2), bar, check_every=5, heldout_n=2)
    assert (row["seconds_to_quality"] is not None) == reached
    if reached:
        assert 0 < row["seconds_to_quality"] <= row["wall_s"]
    rule = evaluate(cfg, baseline("rule"), heldout_seeds(cfg, 2))["mean"]
    assert row["heldout_rule"] == pytest.approx(rule, abs=0.05)
    assert row["beats_rule_heldout"] == (row["heldout_mean"] > row["heldout_rule"])
    assert row["env_steps"] > 0 and row["wall_s"] < 30
