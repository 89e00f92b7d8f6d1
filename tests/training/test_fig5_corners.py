"""The Fig. 5 regions the shipped policy is checked on (training.evaluate.fig5_corners)."""

import pytest
import torch

from services.agents import law
from services.common.config import load_config
from training.evaluate import corner_actions, corner_signs_ok, fig5_corners


class _Fixed:
    """An 'actor' acting with a function of s̃ (the first three features)."""
    obs_mode = "law"

    def __init__(self, fn):
        self.fn = fn

    def act(self, features):
        return self.fn(features[..., :3])


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_the_rule_presses_against_the_hand_and_nothing_else_is_wrong(cfg):
    ok = corner_signs_ok(corner_actions(_Fixed(law.fig5_rule), cfg), cfg)
    assert ok == {"operator": True, "contact": True, "free": True, "contact, large error": True,
                  "contact+operator": False}


def test_the_training_selection_names_the_regions_wrong_at_either_law_state(cfg):
    from training.evaluate import fig5_regions_wrong
    assert fig5_regions_wrong(_Fixed(law.fig5_rule), cfg) == ["contact+operator"]
    ac = torch.tensor([-1.0, 1.0, -1.0, -1.0], dtype=torch.float64)
    assert fig5_regions_wrong(_Fixed(lambda s: ac.expand(len(s), 4)), cfg) == [
        "contact", "free", "contact, large error"]


def test_a_fixed_behaviour_fails_the_regions_of_the_others(cfg):
    ac = torch.tensor([-1.0, 1.0, -1.0, -1.0], dtype=torch.float64)
    ok = corner_signs_ok(corner_actions(_Fixed(lambda s: ac.expand(len(s), 4)), cfg), cfg)
    assert ok == {"operator": True, "contact": False, "free": False, "contact, large error": False,
                  "contact+operator": True}


def test_the_contact_regions_keep_only_what_eq30_decides(cfg):
    a1, a2, a3, _ = law.law_params(cfg, "x").alpha
    corners = fig5_corners((a1, a2, a3, 0.1))
    assert all(a1 * e - a3 * fe >= 0.5 for e, fe, _ in corners["contact, large error"][0])
    assert all(a2 * fo - a3 * fe >= 0.5 for _, fe, fo in corners["contact+operator"][0])
    assert len(corners["contact, large error"][0]) >= 4 and len(corners["contact+operator"][0]) >= 9
    equal = fig5_corners((2.0, 2.0, 2.0, 0.1))       # equal weights: only the clear states remain
    assert (1.0, 1.0, 0.0) not in equal["contact, large error"][0]
