"""The agents' torch-free runtime policy: the same actions as the torch actor, the same file checks
(the export carries the checkpoint's sha256), and policies from the bus swapped in on numpy."""

import dataclasses

import numpy as np
import pytest
import torch
from stack_helpers import REPO

from services.agents import law
from services.agents.policy import build, export_path, load_checkpoint, save_checkpoint
from services.agents.policy_bus import from_message, to_message
from services.agents.policy_format import PolicyError, read_export
from services.agents.runtime_policy import RuntimeActor, load_runtime_policy
from services.common.config import load_config

torch.set_num_threads(1)
SHIPPED = REPO / "training" / "policies" / "default.pt"   # a trainer's actor and its export
SHIPPED_NPZ = SHIPPED.with_suffix(".npz")


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def features(n, seed=0):
    g = np.random.default_rng(seed)
    s, wb, fd = g.uniform(0, 1, (n, 3)), g.uniform(-3, 3, (n, 3)), g.uniform(0, 20, n)
    return law.actor_features(s, wb, fd, law.law_params(load_config(), "x"))


def test_shipped_export_is_the_shipped_checkpoint(cfg):
    """The .npz the agents load is the .pt the trainer wrote: same hash, same actions to 1e-5."""
    p = law.law_params(cfg, "x")
    torch_actor, _, _, ckpt = load_checkpoint(SHIPPED, p)
    actor, law_p, exported = load_runtime_policy(SHIPPED_NPZ, p)
    assert exported["sha256"] == ckpt["sha256"] and law_p == p and actor.version == torch_actor.version
    x = features(2000)
    assert np.abs(actor.act(x) - torch_actor.act(x).numpy()).max() < 1e-5   # float32, other sum order
    assert actor.act(x[0]).shape == (4,) and actor.act(x[0]).dtype == np.float64


def test_save_writes_an_export_that_both_sides_read(tmp_path, cfg):
    torch.manual_seed(3)
    actor, critic = build("law", (16, 8), critic_dim=16)
    p = law.law_params(cfg, "x")
    save_checkpoint(tmp_path / "p.pt", actor, critic, p, version=4)
    assert export_path(tmp_path / "p.pt").exists()
    runtime, _, _ = load_runtime_policy(tmp_path / "p.npz", p)
    via_pt, _, _ = load_runtime_policy(tmp_path / "p.pt", p)      # through torch
    back, critic2, _, _ = load_checkpoint(tmp_path / "p.npz", p)    # the trainer reads the export
    x = features(100, seed=1)
    assert np.array_equal(runtime.act(x), via_pt.act(x)) and runtime.version == 4
    assert torch.equal(back.act(x), actor.act(x))
    c_in = torch.rand(3, 16)
    assert torch.equal(critic2(c_in), critic(c_in))
    with pytest.raises(PolicyError, match=r"\.pt path"):
        save_checkpoint(tmp_path / "q.npz", actor, critic, p)


def test_bad_exports_are_refused_with_a_reason(tmp_path, cfg):
    p = law.law_params(cfg, "x")
    (tmp_path / "junk.npz").write_bytes(b"not an export")
    with pytest.raises(PolicyError, match="cannot read"):
        load_runtime_policy(tmp_path / "junk.npz", p)
    with pytest.raises(FileNotFoundError):
        load_runtime_policy(tmp_path / "missing.npz", p)
    ckpt = read_export(SHIPPED_NPZ)
    arrays = {f"{part}/{k}": v for part in ("actor", "critic") for k, v in ckpt[part].items()}
    header = np.load(SHIPPED_NPZ)["header"]
    edited = dict(arrays)
    edited["actor/head.bias"] = arrays["actor/head.bias"] + 0.01
    np.savez(tmp_path / "edited.npz", header=header, **edited)
    with pytest.raises(PolicyError, match="hash"):
        load_runtime_policy(tmp_path / "edited.npz", p)
    nan = dict(arrays)
    nan["actor/log_std"] = np.full(4, np.nan, dtype=np.float32)
    np.savez(tmp_path / "nan.npz", header=header, **nan)
    with pytest.raises(PolicyError, match="non-finite"):
        load_runtime_policy(tmp_path / "nan.npz", p)
    with pytest.raises(PolicyError, match="sigma_w"):
        load_runtime_policy(SHIPPED_NPZ, dataclasses.replace(p, sigma_w=3.0))


def test_policies_from_the_bus_swap_in_on_numpy(cfg):
    p = law.law_params(cfg, "x")
    runtime, _, _ = load_runtime_policy(SHIPPED_NPZ, p)
    torch.manual_seed(5)
    trained, _ = build("law", runtime.hidden)
    new = from_message(to_message(trained, runtime.version + 1, p), runtime, p)
    assert isinstance(new, RuntimeActor) and new.version == runtime.version + 1
    x = features(50, seed=2)
    assert np.abs(new.act(x) - trained.act(x).numpy()).max() < 1e-5   # float32, other sum order
    records = [{"name": k, "shape": list(v.shape), "values": v.ravel().tolist()}
               for k, v in new.state_dict().items()]
    records[0]["values"][0] = float("inf")
    with pytest.raises(PolicyError, match="non-finite"):
        runtime.with_records(records, 9)
    with pytest.raises(PolicyError, match="names"):
        runtime.with_records(records[1:], 9)
