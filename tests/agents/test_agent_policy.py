"""Policy checkpoints: round trip, rejection of corrupt or mismatched ones, parameter records, and
the shipped policy's Fig. 5 corner signs."""

import dataclasses
from pathlib import Path

import pytest
import torch

from services.agents import law
from services.agents.policy import (
    PolicyError,
    build,
    load_checkpoint,
    make_checkpoint,
    params_from_list,
    params_to_list,
    save_checkpoint,
    validate_checkpoint,
)
from services.common.config import load_config
from training.evaluate import corner_actions, corner_signs_ok

torch.set_num_threads(1)
SHIPPED = Path(__file__).resolve().parents[2] / "training" / "policies" / "default.pt"


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture()
def nets():
    torch.manual_seed(0)
    return build("law", (16, 16), critic_dim=16)


def test_round_trip(tmp_path, cfg, nets):
    actor, critic = nets
    p = law.law_params(cfg, "x")
    save_checkpoint(tmp_path / "p.pt", actor, critic, p, version=7, meta={"seed": 1})
    a2, c2, p2, ck = load_checkpoint(tmp_path / "p.pt", expected_law=p)
    x = torch.rand(5, 7, dtype=torch.float64)
    assert torch.equal(actor.act(x), a2.act(x)) and p2 == p and a2.version == 7
    assert torch.equal(critic(x.new_zeros(2, 16)), c2(x.new_zeros(2, 16)))
    assert ck["meta"]["seed"] == 1 and len(ck["sha256"]) == 64
    # rotational axes: normalized law only
    load_checkpoint(tmp_path / "p.pt", expected_law=law.law_params(cfg, "rx"), strict=False)


def test_shared_critic_round_trip(cfg):
    actor, critic = build("paper", (8,), shared=True)
    ck = make_checkpoint(actor, critic, law.law_params(cfg, "x"))
    a2, c2, _ = validate_checkpoint(ck)
    x = torch.rand(3, 3)
    assert torch.equal(critic(x), c2(x)) and c2.trunk is a2.trunk


def test_rejections(tmp_path, cfg, nets):
    actor, critic = nets
    p = law.law_params(cfg, "x")
    good = make_checkpoint(actor, critic, p)
    bad = dict(good, actor=dict(good["actor"]))
    bad["actor"]["head.bias"] = good["actor"]["head.bias"] + 1.0            # edited: hash
    with pytest.raises(PolicyError, match="hash"):
        validate_checkpoint(bad)
    nan = dict(good, actor=dict(good["actor"]))
    nan["actor"]["head.bias"] = torch.full_like(good["actor"]["head.bias"], float("nan"))
    with pytest.raises(PolicyError, match="non-finite"):
        validate_checkpoint(nan)
    other = make_checkpoint(actor, critic, dataclasses.replace(p, sigma_w=3.0))
    with pytest.raises(PolicyError, match="sigma_w"):
        validate_checkpoint(other, expected_law=p)
    with pytest.raises(PolicyError, match="format"):
        validate_checkpoint({"format": "something else"})
    small, _ = build("law", (8, 8), critic_dim=16)                           # shape mismatch
    ck = make_checkpoint(small, None, p)
    ck2 = dict(ck, hidden=[16, 16])
    from services.agents.policy_format import state_hash
    hdr = {k: ck2[k] for k in ("format", "format_version", "version", "obs_mode", "hidden",
                               "critic_dim", "shared", "law")}
    ck2["sha256"] = state_hash(ck2["actor"], ck2["critic"], hdr)
    with pytest.raises(PolicyError, match="shape"):
        validate_checkpoint(ck2)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(PolicyError, match="cannot read"):
        load_checkpoint(tmp_path / "junk.pt")


def test_param_records(nets):
    actor, _ = nets
    rec = params_to_list(actor)
    assert all(set(r) == {"name", "shape", "values"} for r in rec)
    other, _ = build("law", (16, 16))
    params_from_list(other, rec)
    x = torch.rand(4, 7)
    assert torch.equal(actor.act(x), other.act(x))
    rec[0]["values"][0] = float("inf")
    with pytest.raises(PolicyError, match="non-finite"):
        params_from_list(other, rec)
    with pytest.raises(PolicyError, match="shape"):
        params_from_list(other, [dict(r, shape=[1]) if i == 0 else r for i, r in enumerate(rec)])


@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped policy yet")
def test_shipped_policy_fig5_corner_signs(cfg):
    actor, _, _, _ = load_checkpoint(SHIPPED, expected_law=law.law_params(cfg, "x"))
    for wb in ((0.0, 0.0, 0.0), tuple(cfg.agents.w_breve0)):
        acts = corner_actions(actor, cfg, w_breve=wb, fd=0.0)
        ok = corner_signs_ok(acts, cfg)
        assert all(ok.values()), (wb, acts)
