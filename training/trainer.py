"""A2C training of the adaptation policy with TorchRL (``A2CLoss`` + ``GAE``), synchronous workers.

Presets:
- ``paper`` — Table IV as printed: 4 envs, n = 4, RMSProp (λ_α = 0.99, λ_ε, λ_η = 4.25e-6),
  gradient clip λ_ζ, entropy λ_β, value λ_v = 0.5, γ = 0.99, n-step returns (GAE λ = 1), one shared
  network on the 3 inputs of eq. 26.  Kept for reference: it learns nothing measurable here.
- ``default`` — what learns (docs/training.md): actor on eq. 26 + the agent's own law state, a
  privileged critic, a warm start by imitating the Fig. 5 rule (DAgger-style labels) except where
  contact and an operator meet, a critic warm-up on the frozen actor, then A2C fine-tuning (Adam,
  GAE 0.95, normalized advantages, reward scale 0.1) with selection of the best of ``--seeds`` on
  validation scenarios (never the held-out ones).
- ``a2c-only`` and ``scratch`` — A2C from the reward alone (no imitation); ``scratch`` is the best
  recipe found for it, and it does not reliably reach the rule (docs/training.md).

Each environment step is a 100 Hz agent step of all ``num_envs`` environments (one "step" each).
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
import time
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator
from torchrl.objectives import A2CLoss
from torchrl.objectives.value import GAE

from services.agents import law
from services.agents.policy import build, make_checkpoint, save_checkpoint
from training.env import PointMassEnv
from training.evaluate import actor_policy, evaluate
from training.pointmass import DTYPE
from training.rollout_loop import collect, explore, tensordict_policy


@dataclasses.dataclass
class Preset:
    obs_mode: str = "law"
    shared: bool = False
    privileged: bool = True
    hidden: tuple = (64, 64)
    num_envs: int = 64
    n_steps: int = 20
    total_steps: int = 1_500_000
    optimizer: str = "adam"
    lr: float = 2e-4            # actor (or all, for rmsprop)
    lr_critic: float = 1e-3
    rms_alpha: float = 0.99
    rms_eps: float = 1e-5
    max_grad: float = 1.0
    entropy: float = 0.0
    critic_coeff: float = 0.5
    gamma: float = 0.99
    lmbda: float = 0.95
    norm_adv: bool = True
    reward_scale: float = 0.1
    log_std0: float = -1.0
    bc_iters: int = 300         # imitation warm start (iterations of num_envs x n_steps states)
    bc_lr: float = 3e-3
    bc_epochs: int = 32         # gradient steps per imitation batch: 8 left the bang-bang rule
    #                             underfit (validation -123.9 vs the rule's -108.4), 32 reaches it (-108.7)
    critic_warmup_iters: int = 300
    bc_skip_contact_operator: bool = True   # imitate the rule only where it reads Fig. 5 unambiguously:
    #   not where contact and an operator's force meet (the rule presses on there; which task wins is
    #   left to A2C, which learns to yield: contact+operator return -158 against the rule's -168)
    lr_schedule: str = "constant"  # actor lr decay over the run: constant, linear, cosine (schedule_lr)
    lr_final: float = 0.1       # the decayed actor lr at the end, as a fraction of lr


log = logging.getLogger("a3cqp.train")

PRESETS = {
    "paper": Preset(obs_mode="paper", shared=True, privileged=False, num_envs=4, n_steps=4,
                    total_steps=1_000_000, optimizer="rmsprop", lr=4.25339846e-6, lr_critic=4.25339846e-6,
                    rms_eps=3.938214948e-5, max_grad=4.24498881, entropy=3.371768978e-4,
                    critic_coeff=0.5, gamma=0.99, lmbda=1.0, norm_adv=False, reward_scale=1.0,
                    log_std0=0.0, bc_iters=0, critic_warmup_iters=0),
    # 128 environments: a step's cost hardly depends on the batch (benchmarks/train_throughput.py,
    # steps_per_s_by_envs: 1.4x the env steps/s of 64), so each update averages twice the states for
    # 1.4x the time; 3 M steps keep the 64-environment run's 300 + 300 + 572 iterations
    "default": Preset(num_envs=128, total_steps=3_000_000),
    "a2c-only": Preset(bc_iters=0, critic_warmup_iters=0, lr=3e-4, log_std0=-0.5),
    # From scratch (no imitation, no rule anywhere), A2C alone: a2c-only with a high actor lr (2e-3),
    # cosine-decayed to 5 % over the run (Trainer.schedule_lr: steps or time budget, whichever is
    # further).  At 3e-4 every seed settles into always-IK; a high rate lets some seeds learn the
    # admittance switch under an operator's pull, constant 1e-3 then wrecks free/contact, and the
    # decay keeps it.  NOT reliable: at 120 s on one core, 1 of 3 seeds beat the Fig. 5 rule on the
    # held-out scenarios (1e-3: 0 of 5); always-IK is still the usual outcome.
    "scratch": Preset(bc_iters=0, critic_warmup_iters=0, lr=2e-3, log_std0=-0.5, total_steps=7_000_000,
                      lr_schedule="cosine", lr_final=0.05),
}


def actor_module(actor):
    """The TorchRL stochastic policy around an :class:`~services.agents.policy.Actor` (Gaussian)."""
    return ProbabilisticActor(
        TensorDictModule(actor, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], distribution_class=IndependentNormal, return_log_prob=True)


class Trainer:
    """One training run (one seed): build, ``run()``, then ``checkpoint()``."""

    def __init__(self, cfg, preset: Preset, seed: int = 0, out_dir=None, progress: bool = False,
                 log_every: int = 10):
        torch.manual_seed(seed)
        self.cfg, self.pre, self.seed = cfg, preset, int(seed)
        self.out = Path(out_dir) if out_dir else None
        self.progress, self.log_every = progress, log_every
        self.law = law.law_params(cfg, "x")
        n = preset.num_envs
        self.env = PointMassEnv(cfg, n, preset.obs_mode, seed_base=(seed + 1) * 10_000_019)
        self.actor, self.critic = build(preset.obs_mode, preset.hidden,
                                        self.env.critic_dim if preset.privileged else None,
                                        preset.shared)
        with torch.no_grad():
            self.actor.log_std.fill_(preset.log_std0)
        self.critic_key = "critic_obs" if preset.privileged and not preset.shared else "observation"
        self.actor_td = actor_module(self.actor)
        self.explore = explore(self.actor)      # the same draws as actor_td's, on plain tensors
        self.critic_td = ValueOperator(self.critic, in_keys=[self.critic_key])
        self.loss = A2CLoss(self.actor_td, self.critic_td, entropy_coeff=preset.entropy,
                            entropy_bonus=preset.entropy > 0, critic_coeff=preset.critic_coeff,
                            loss_critic_type="l2", functional=False)
        # the values it needs come from values_for_gae: one critic call on the rollout's states and
        # next states, as GAE's own (vmapped) call makes it, without its TensorDict stacking
        self.gae = GAE(gamma=preset.gamma, lmbda=preset.lmbda, value_network=None, average_gae=False)
        self.opt = self._optimizer()
        self.steps, self.iters, self.history = 0, 0, []
        self.pretrained_version = 0     # > 0: started from a checkpoint (no imitation warm start)
        self.teacher = None             # what the warm start imitates: None, the Fig. 5 rule; else
        self.td = self.env.reset()      # a policy on the actor's features (imitate_policy)

    def imitate_policy(self, path) -> None:
        """Warm start by imitating the policy in ``path`` (a mode policy found from the reward by
        ``a3cqp train --preset search``) instead of the Fig. 5 rule, everywhere: a pipeline that
        never sees the rule.  Its features must be the preset's, eq. 26's s̃ alone (``paper``) or s̃
        and the axis's kind (``axis``), which every state has."""
        from services.agents.policy_format import PolicyError
        from services.agents.runtime_policy import load_runtime_policy

        teacher, _law, _ckpt = load_runtime_policy(path, self.law)
        if teacher.obs_mode not in (self.pre.obs_mode, "paper", "axis"):
            raise PolicyError(f"{path}: a policy on {teacher.obs_mode!r} features; the preset's actor "
                              f"sees {self.pre.obs_mode!r}")
        self.teacher = teacher

    def _teacher_action(self, state) -> torch.Tensor:
        """The warm start's label of each state: the teacher's action, or the Fig. 5 rule's."""
        if self.teacher is None:
            return law.fig5_rule(state["s"])
        seen = {"paper": lambda: state["s"], "axis": lambda: torch.cat([state["s"], state["kind"]], -1),
                self.pre.obs_mode: lambda: state["observation"]}[self.teacher.obs_mode]()
        return torch.as_tensor(self.teacher.act(seen.double().numpy()), dtype=DTYPE)

    def init_from(self, path) -> int:
        """Start from a policy checkpoint (fine-tuning, e.g. the shipped policy on the full system):
        its actor (and critic when it has one of the same shape) replace the fresh ones, and the
        imitation warm start is skipped (the critic warm-up still runs). Returns its version."""
        from services.agents.policy import PolicyError, load_checkpoint

        actor, critic, _law, ckpt = load_checkpoint(path, self.law)
        if actor.obs_mode != self.pre.obs_mode or actor.hidden != tuple(self.pre.hidden):
            raise PolicyError(f"{path}: actor {actor.obs_mode} {actor.hidden} does not match the preset's "
                              f"{self.pre.obs_mode} {tuple(self.pre.hidden)}")
        self.actor.load_state_dict(actor.state_dict())
        if critic is not None:
            try:
                self.critic.load_state_dict(critic.state_dict())
            except RuntimeError:
                log.warning("%s: critic of another shape, trained from scratch", path)
        self.pretrained_version = int(ckpt.get("version", 1)) or 1
        return self.pretrained_version

    @property
    def fresh(self) -> bool:
        """True before the first iteration of a run that starts from scratch (imitation due)."""
        return self.iters == 0 and not self.pretrained_version

    def _optimizer(self):
        """Adam or RMSProp as the preset says; ``foreach``: one update over all the (small)
        parameters at once, the same bits as the per-parameter loop in half its time."""
        p = self.pre
        if p.optimizer == "rmsprop":
            params = list({id(q): q for q in [*self.actor.parameters(), *self.critic.parameters()]}.values())
            return torch.optim.RMSprop(params, lr=p.lr, alpha=p.rms_alpha, eps=p.rms_eps, foreach=True)
        actor_ids = {id(q) for q in self.actor.parameters()}
        critic_only = [q for q in self.critic.parameters() if id(q) not in actor_ids]
        return torch.optim.Adam([{"params": list(self.actor.parameters()), "lr": p.lr},
                                 {"params": critic_only, "lr": p.lr_critic}], foreach=True)

    # ------------------------------------------------------------------ rollouts
    def _rollout(self, policy):
        """``n_steps`` of every environment from where they stand, acting with ``policy`` (on plain
        tensors, as :func:`training.rollout_loop.collect` takes it, or a TensorDict module); resets
        them when their episode is over.  The rollout ``[envs, T]`` as ``EnvBase.rollout`` gives it."""
        if isinstance(policy, TensorDictModuleBase):
            policy = tensordict_policy(policy, self.env.batch_size)
        ro, last = collect(self.env, policy, self.pre.n_steps, self.td)
        self.td = self.env.reset() if bool(last["done"].any()) else last
        self.steps += ro.numel()
        return ro

    def _teacher_labelled_rollout(self, beta: float):
        """DAgger: act with the teacher (prob. beta per step) or the actor's mean; label with the
        teacher (the Fig. 5 rule unless :meth:`imitate_policy`)."""
        def policy(state):
            mine = self.actor(state["observation"])[0].double().clamp(-1, 1)
            taught = self._teacher_action(state)
            use_teacher = (torch.rand(taught.shape[0], 1) < beta)
            return {"action": torch.where(use_teacher, taught, mine)}
        return self._rollout(policy)

    # ------------------------------------------------------------------ phases
    def imitate(self) -> None:
        """Warm start: regress the actor's mean onto the teacher on visited states; the Fig. 5
        rule's but where contact and an operator meet (``bc_skip_contact_operator``), a learned
        teacher's everywhere."""
        p = self.pre
        if p.bc_iters <= 0:
            return
        opt = torch.optim.Adam(self.actor.parameters(), lr=p.bc_lr, foreach=True)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, p.bc_iters, eta_min=p.bc_lr / 20)
        for i in range(p.bc_iters):
            beta = max(0.0, 1.0 - i / max(1, p.bc_iters // 2))
            ro = self._teacher_labelled_rollout(beta).reshape(-1)
            if p.bc_skip_contact_operator and self.teacher is None:
                ro = ro[~law.fig5_rule_contested(ro["s"])]
            target = self._teacher_action(ro).float()
            for _ in range(p.bc_epochs):
                loc, _ = self.actor(ro["observation"])
                loss = torch.nn.functional.mse_loss(loc, target)
                opt.zero_grad()
                loss.backward()
                opt.step()
            sched.step()
            self._log({"phase": "imitate", "loss_bc": float(loss.detach())})

    def _a2c_iter(self, train_actor: bool = True) -> dict:
        return self.a2c_update(self._rollout(self.explore), train_actor)

    def a2c_update(self, ro, train_actor: bool = True) -> dict:
        """One A2C update (GAE + ``A2CLoss``) on a rollout ``[envs, T]`` from the current actor
        (gathered here or, over the bus, from the workers: :mod:`training.distributed`)."""
        p = self.pre
        ro["action"] = ro["action"].float()
        ro["next", "reward"] = ro["next", "reward"].float() * p.reward_scale
        ro.set("observation", ro["observation"].float())
        ro.set(("next", "observation"), ro["next", "observation"].float())
        ro.set("critic_obs", ro["critic_obs"].float())
        ro.set(("next", "critic_obs"), ro["next", "critic_obs"].float())
        with torch.no_grad():
            self.values_for_gae(ro)
            self.gae(ro)
        if p.norm_adv:
            adv = ro["advantage"]
            ro["advantage"] = (adv - adv.mean()) / (adv.std() + 1e-8)
        flat = ro.reshape(-1)
        losses = self.loss(flat)
        total = losses["loss_critic"] + (losses["loss_objective"] if train_actor else 0.0)
        if "loss_entropy" in losses.keys() and train_actor:
            total = total + losses["loss_entropy"]
        self.opt.zero_grad()
        total.backward()
        params = [q for g in self.opt.param_groups for q in g["params"]]
        torch.nn.utils.clip_grad_norm_(params, p.max_grad)
        if not train_actor:
            for q in self.actor.parameters():
                q.grad = None
        self.opt.step()
        out = {k: float(v.detach()) for k, v in losses.items() if k.startswith("loss_")}
        out["mean_reward"] = float(ro["next", "reward"].mean()) / p.reward_scale
        out["phase"] = "a2c" if train_actor else "critic"
        return out

    def values_for_gae(self, ro) -> None:
        """``state_value`` and ``("next", "state_value")`` of a rollout: the critic on both at once."""
        key = self.critic_key
        values = self.critic(torch.stack([ro[key], ro["next", key]]))
        ro.set("state_value", values[0])
        ro.set(("next", "state_value"), values[1])

    def schedule_lr(self, progress: float) -> None:
        """The actor's learning rate at ``progress`` ∈ [0, 1] of the run (env steps or time budget,
        whichever is further): the preset's ``lr`` decayed to ``lr * lr_final`` as ``lr_schedule``
        says (``constant``: no decay; ``linear``; ``cosine``). A high actor rate is what lets the
        policy condition on the operator force before the integrators saturate into always-IK, and
        the same rate later makes it jump between behaviours; the decay keeps the first and ends the
        second. The critic's rate is left alone (it tracks the moving policy to the end)."""
        p = self.pre
        if p.lr_schedule == "constant" or p.optimizer != "adam":
            return
        x = min(max(float(progress), 0.0), 1.0)
        if p.lr_schedule == "linear":
            f = 1.0 - x
        elif p.lr_schedule == "cosine":
            f = 0.5 * (1.0 + math.cos(math.pi * x))
        else:
            raise ValueError(f"unknown lr_schedule {p.lr_schedule!r} (constant, linear, cosine)")
        self.opt.param_groups[0]["lr"] = p.lr * (p.lr_final + (1.0 - p.lr_final) * f)

    def warmup_critic(self) -> None:
        for _ in range(self.pre.critic_warmup_iters):
            self._log(self._a2c_iter(train_actor=False))

    def start_run(self, total: int, desc: str) -> float:
        """Start the clock and the progress bar of a run of ``total`` env steps; the start time."""
        self._bar = None
        if self.progress:
            from tqdm import tqdm
            self._bar = tqdm(total=total, unit="step", unit_scale=True, desc=desc)
        self._t0 = time.perf_counter()
        return self._t0

    def run(self, total_steps: int | None = None, time_budget_s: float | None = None,
            callback=None) -> list[dict]:
        """All phases; A2C until ``total_steps`` env steps (all phases counted) or the time budget."""
        total = int(total_steps or self.pre.total_steps)
        t0 = self.start_run(total, f"seed {self.seed}")
        bar = self._bar
        if self.iters == 0:
            if self.fresh:
                self.imitate()
            self.warmup_critic()
        while self.steps < total:
            elapsed = time.perf_counter() - t0
            if time_budget_s is not None and elapsed > time_budget_s:
                break
            self.schedule_lr(max(self.steps / total, elapsed / time_budget_s if time_budget_s else 0.0))
            self._log(self._a2c_iter())
            if callback is not None:
                callback(self)
        if bar is not None:
            bar.close()
        return self.history

    def _log(self, row: dict) -> None:
        self.iters += 1
        row = {"iter": self.iters, "steps": self.steps,
               "wall_s": round(time.perf_counter() - getattr(self, "_t0", time.perf_counter()), 3), **row}
        self.history.append(row)
        bar = getattr(self, "_bar", None)
        if bar is not None:
            bar.n = min(self.steps, bar.total)
            if self.iters % self.log_every == 0:
                bar.set_postfix({k: f"{v:.3g}" for k, v in row.items() if k.startswith(("loss", "mean"))})
            bar.refresh()

    # ------------------------------------------------------------------ outputs
    def evaluate(self, seeds) -> dict:
        return evaluate(self.cfg, actor_policy(self.actor), seeds, self.pre.obs_mode)

    def checkpoint(self, meta: dict | None = None) -> dict:
        return make_checkpoint(self.actor, self.critic, self.law, version=self.iters, meta=meta)

    def save_policy(self, path, meta=None) -> dict:
        return save_checkpoint(path, self.actor, self.critic, self.law, self.iters, meta)

    def write_csv(self, path) -> None:
        keys = sorted({k for r in self.history for k in r}, key=lambda k: (k not in ("iter", "steps",
                                                                                       "wall_s", "phase"), k))
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.history)

    def save_state(self, path) -> None:
        """Everything to resume: modules, optimizer, counters, RNG, env episode counter."""
        torch.save({"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                    "opt": self.opt.state_dict(), "steps": self.steps, "iters": self.iters,
                    "episode": self.env.episode, "rng": torch.get_rng_state(),
                    "history": self.history, "seed": self.seed,
                    "preset": dataclasses.asdict(self.pre)}, path)

    def load_state(self, path) -> None:
        st = torch.load(path, map_location="cpu", weights_only=False)
        self.actor.load_state_dict(st["actor"])
        self.critic.load_state_dict(st["critic"])
        self.opt.load_state_dict(st["opt"])
        self.steps, self.iters, self.history = st["steps"], st["iters"], st["history"]
        self.env.episode = st["episode"]
        torch.set_rng_state(st["rng"])
        self.td = self.env.reset()
