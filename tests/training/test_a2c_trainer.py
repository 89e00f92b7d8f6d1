"""The TorchRL A2C trainer: a short run lowers the value loss, is repeatable with a seed, resumes;
the CLI writes a valid policy and figures."""

import dataclasses

import pytest
import torch

from services.agents import law
from services.agents.policy import load_checkpoint
from services.common.config import load_config
from training.env import PointMassEnv
from training.trainer import PRESETS, Trainer

torch.set_num_threads(1)
SMALL = dataclasses.replace(PRESETS["a2c-only"], num_envs=16, n_steps=10, hidden=(32, 32))


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def _run(cfg, seed, steps=16 * 10 * 80):
    tr = Trainer(cfg, SMALL, seed=seed)
    tr.run(total_steps=steps)
    return tr


def test_value_loss_decreases_and_is_repeatable(cfg):
    crit = Trainer(cfg, dataclasses.replace(SMALL, critic_warmup_iters=300, log_std0=-5.0), seed=1)
    crit.env.seeds_fn = lambda episode: list(range(100, 116))   # the same 16 scenarios each episode
    crit.td = crit.env.reset()

    def value_error():      # critic vs Monte-Carlo discounted returns over one whole episode
        env = PointMassEnv(cfg, 16, seeds_fn=crit.env.seeds_fn)
        with torch.no_grad():
            ro = env.rollout(env.core.horizon, crit.actor_td, break_when_any_done=False)
            r = ro["next", "reward"][..., 0].float() * SMALL.reward_scale
            g, ret = torch.zeros(16), torch.zeros_like(r)
            for t in reversed(range(r.shape[1])):
                g = r[:, t] + SMALL.gamma * g
                ret[:, t] = g
            v = crit.critic(ro["critic_obs"])[..., 0]
        return float(((v - ret)[:, :500] ** 2).mean())     # far from the episode end
    before = value_error()
    crit.warmup_critic()                                    # fixed policy: only the critic learns
    assert value_error() < 0.85 * before
    a = _run(cfg, 3)
    vl = [r["loss_critic"] for r in a.history]
    b = _run(cfg, 3)
    assert [r["loss_critic"] for r in b.history] == vl
    assert [r["loss_objective"] for r in b.history] == [r["loss_objective"] for r in a.history]
    c = _run(cfg, 4, steps=16 * 10 * 5)
    assert [r["loss_critic"] for r in c.history] != vl[:5]


def test_imitation_and_resume(tmp_path, cfg):
    pre = dataclasses.replace(SMALL, bc_iters=30, critic_warmup_iters=5)
    tr = Trainer(cfg, pre, seed=0)
    ro = tr._teacher_labelled_rollout(1.0)       # states visited by the rule

    def bc_error():
        return float(((tr.actor.act(ro["observation"]) - law.fig5_rule(ro["s"])) ** 2).mean())
    before = bc_error()
    tr.imitate()
    assert bc_error() < 0.5 * before
    tr.run(total_steps=tr.steps + 160 * 10)
    tr.save_state(tmp_path / "s.pt")
    tr2 = Trainer(cfg, pre, seed=0)
    tr2.load_state(tmp_path / "s.pt")
    assert tr2.steps == tr.steps and tr2.iters == tr.iters
    x = torch.rand(3, 7)
    assert torch.equal(tr2.actor.act(x), tr.actor.act(x))
    tr2.run(total_steps=tr2.steps + 160 * 3)
    assert tr2.iters > tr.iters


def test_paper_preset_builds_shared(cfg):
    tr = Trainer(cfg, PRESETS["paper"], seed=0)
    assert tr.critic.trunk is tr.actor.trunk and isinstance(tr.opt, torch.optim.RMSprop)
    tr.run(total_steps=4 * 4 * 20)
    assert len(tr.history) == 20


def test_cli_train_writes_policy(tmp_path, cfg):
    from training.cli import train_main
    out = tmp_path / "run"
    rc = train_main(["--preset", "a2c-only", "--steps", "3000", "--out", str(out), "--no-progress",
                     "--eval-every", "0", "--val-n", "4"])
    assert rc == 0 and (out / "table.md").exists()
    for name in ("fig5.png", "fig5a_w1.png", "fig5b_w2.png", "fig5c_w3.png", "fig5d_fd.png"):
        assert (out / name).stat().st_size > 10_000, name
    actor, _, _, ck = load_checkpoint(out / "policy.pt", expected_law=law.law_params(cfg, "x"))
    assert ck["meta"]["seed"] == 0 and "a3cqp train" in ck["meta"]["command"]


def test_seed_selection_keeps_the_best_with_every_fig5_region_right():
    from training.cli import SeedRun, select_seed
    runs = [SeedRun(-120.0, 0, "a", ["contact+operator"]), SeedRun(-130.0, 1, "b", []),
            SeedRun(-125.0, 2, "c", []), SeedRun(-140.0, 3, "d", [])]
    assert select_seed(runs).seed == 2               # not seed 0: better on validation, a region wrong
    wrong = [SeedRun(-120.0, 0, "a", ["free"]), SeedRun(-110.0, 1, "b", ["contact"])]
    assert select_seed(wrong).seed == 1              # none right: validation alone


def test_cli_fig4_draws_the_learning_curve_over_runs(tmp_path):
    """``--fig4 N``: N runs, and Fig. 4 with a third panel, the validation return over training."""
    import matplotlib.image

    from training.cli import train_main
    out = tmp_path / "fig4"
    rc = train_main(["--preset", "a2c-only", "--fig4", "2", "--steps", "6400", "--out", str(out),
                     "--no-progress", "--eval-every", "1", "--val-n", "2"])
    assert rc == 0
    height, width = matplotlib.image.imread(out / "fig4.png").shape[:2]
    assert width > 3.5 * height                     # three panels: L1, L2 and the learning curve
