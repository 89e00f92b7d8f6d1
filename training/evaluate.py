"""Evaluation on seeded held-out scenarios: baselines (always-IK, zero action, the Fig. 5 rule)
and policies, with the same batched point mass as training."""

from __future__ import annotations

import copy

import torch

from services.agents import law
from training.pointmass import DTYPE, PointMassBatch
from training.scenario import SEGMENT_TYPES

IK_ACTION = (1.0, -1.0, -1.0, -1.0)


def baseline(name: str):
    """A policy ``core -> action [N, 4]`` by name: ``ik``, ``zero``, ``rule``, ``rule-ac`` (the
    rule's admittance part alone, IK everywhere else)."""
    if name == "ik":
        return lambda c: torch.tensor(IK_ACTION, dtype=DTYPE).expand(c.n, 4)
    if name == "zero":
        return lambda c: torch.zeros(c.n, 4, dtype=DTYPE)
    if name == "rule":
        return lambda c: law.fig5_rule(c.s)
    if name == "rule-ac":
        ik = torch.tensor(IK_ACTION, dtype=DTYPE)

        def ac_only(c):
            rule = law.fig5_rule(c.s)
            return torch.where(rule[..., 1:2] > 0, rule, ik)   # the rule where it raises w2
        return ac_only
    raise ValueError(f"unknown baseline {name!r} (ik, zero, rule, rule-ac)")


def actor_policy(actor):
    """The deterministic action of a trained actor (its mean) or of a mode policy, as a
    ``core -> action`` policy."""
    return lambda c: torch.as_tensor(actor.act(c.actor_obs(actor.obs_mode)), dtype=DTYPE)


def heldout_seeds(cfg, n: int | None = None, offset: int = 0) -> list[int]:
    n = n or cfg.training.heldout_n
    start = cfg.training.heldout_seed + offset
    return list(range(start, start + n))


@torch.no_grad()
def evaluate(cfg, policy, seeds, obs_mode: str = "law") -> dict:
    """Episode returns on the scenarios ``seeds``; also the return per segment type."""
    core = PointMassBatch(cfg, len(seeds), obs_mode)
    core.reset(seeds)
    ret = torch.zeros(core.n, dtype=DTYPE)
    by_type = torch.zeros(len(SEGMENT_TYPES), dtype=DTYPE)
    done = False
    while not done:
        typ = core.seg_type.clone()
        r, done = core.step(policy(core))
        ret += r
        by_type += torch.stack([r[typ == k].sum() for k in SEGMENT_TYPES])
    return {"returns": ret, "mean": float(ret.mean()), "std": float(ret.std()),
            "median": float(ret.median()),
            "per_type": {name: float(by_type[k]) / core.n for k, name in SEGMENT_TYPES.items()}}


class BestOnValidation:
    """The best snapshot of a run on validation scenarios: :meth:`check` scores the trainer's actor
    (its mean action) on ``seeds``, writes the score as ``val_return`` into the trainer's last
    history row and keeps the actor's state when it is the best so far (``score``, ``actor``)."""

    def __init__(self, cfg, seeds):
        self.cfg, self.seeds = cfg, seeds
        self.score, self.actor = -float("inf"), None

    def check(self, trainer) -> float:
        score = trainer.evaluate(self.seeds)["mean"]
        trainer.history[-1]["val_return"] = score
        if score > self.score:
            self.score, self.actor = score, copy.deepcopy(trainer.actor.state_dict())
        return score


def compare(cfg, policies: dict, seeds) -> dict:
    """``{name: evaluate(...)}`` for ``{name: (policy, obs_mode)}`` on the same scenarios."""
    return {name: evaluate(cfg, pol, seeds, mode) for name, (pol, mode) in policies.items()}


def markdown_table(results: dict, ref: str = "rule") -> str:
    names = list(SEGMENT_TYPES.values())
    lines = [f"| policy | mean return | std | median | {' | '.join(names)} | wins vs rule |",
             "|---|---|---|---|" + "---|" * len(names) + "---|"]
    ref_r = results[ref]["returns"] if ref in results else None
    for name, r in results.items():
        wins = "" if ref_r is None or name == ref else f"{int((r['returns'] > ref_r).sum())}/{len(ref_r)}"
        pt = r["per_type"]
        per_type = " | ".join(f"{pt[k]:.1f}" for k in names)
        lines.append(f"| {name} | {r['mean']:.1f} | {r['std']:.1f} | {r['median']:.1f} | {per_type} "
                     f"| {wins} |")
    return "\n".join(lines)


def _grid(e, f_env, f_ope) -> tuple:
    """The states ``(s_e, s_env, s_ope)`` of a grid over the given values of each."""
    return tuple((a, b, c) for a in e for b in f_env for c in f_ope)


CORNER_MARGIN = 0.5     # [reward per step] a region's winner leads eq. 30's other term by this much


def fig5_corners(alpha) -> dict:
    """The Fig. 5 regions ``{name: (states (s_e, s_env, s_ope), {action index: expected sign})}``
    (actions ẇ1, ẇ2, ẇ3, ḟ_d) with eq. 30's weights ``alpha`` = (α1, α2, α3, α4).  The two regions
    where contact meets something else keep only the states where eq. 30 itself decides, by
    :data:`CORNER_MARGIN`: the target's error over the contact's reward (α1 s_e > α3 s_env) and the
    operator's force over it (α2 s_ope > α3 s_env)."""
    a1, a2, a3, _a4 = alpha
    large_error = [s for s in _grid((0.9, 1.0), (0.4, 0.6, 0.8, 1.0), (0.0,))
                   if a1 * s[0] - a3 * s[1] >= CORNER_MARGIN]
    pulled_off = [s for s in _grid((0.0, 0.1, 0.2), (0.6, 0.8, 1.0), (0.6, 0.8, 1.0))
                  if a2 * s[2] - a3 * s[1] >= CORNER_MARGIN]
    return {
        "operator": (((0.2, 0.0, 0.8),), {1: +1}),                       # AC: follow the hand
        "contact": (((0.05, 0.8, 0.0),), {2: +1, 3: +1}),                # FC, and press harder
        "free": (((0.9, 0.0, 0.0),), {0: +1}),                           # IK: reach the target
        # IK can rise in contact when the error is large (section V: "the robot can cease
        # interaction"): the peg leaving the hole for its approach pose
        "contact, large error": (tuple(large_error), {0: +1}),
        # the operator pulls the pressing tool off (Fig. 7 D, the peg disengaged by hand): AC rises
        # and FC does not press against the hand
        "contact+operator": (tuple(pulled_off), {1: +1, 2: -1}),
    }


@torch.no_grad()
def corner_actions(actor, cfg, w_breve=(0.0, 0.0, 0.0), fd: float = 0.0, kind: float = 1.0) -> dict:
    """The actor's mean actions ``[states, 4]`` in each Fig. 5 region (law state ``w_breve``, ``fd``;
    ``kind``: the axis's, for a policy on "axis" features; Fig. 5 is the pressing axis's, 1.0)."""
    p = law.law_params(cfg, "x")
    out = {}
    for name, (states, _signs) in fig5_corners(p.alpha).items():
        s = torch.tensor(states, dtype=DTYPE)
        feat = law.actor_features(s, torch.tensor(w_breve, dtype=DTYPE).expand(len(s), 3),
                                  torch.full((len(s),), float(fd), dtype=DTYPE), p, actor.obs_mode,
                                  kind=kind)
        out[name] = actor.act(feat).tolist()
    return out


def corner_signs_ok(actions: dict, cfg) -> dict:
    """Per region: whether every state's action has the expected signs."""
    corners = fig5_corners(law.law_params(cfg, "x").alpha)
    return {name: all((a[i] > 0) == (sg > 0) for a in actions[name] for i, sg in corners[name][1].items())
            for name in corners}


def fig5_regions_wrong(actor, cfg) -> list[str]:
    """The Fig. 5 regions (:func:`fig5_corners`) where ``actor``'s mean action has a wrong sign, at
    the uniform or the initial law state; empty when all are right.

    ``a3cqp train`` selects a seed on validation among those with every region right
    (:func:`training.cli.select_seed`): the regions where contact
    meets a large error or an operator's pull are a few states of an episode, so the point-mass
    return hardly sees them, and they are where the whole-stack jobs hand the tool to IK (the peg
    leaving the hole) and to AC (the operator pulling it out)."""
    wrong = []
    for ok in fig5_signs(actor, cfg).values():
        wrong += [name for name, good in ok.items() if not good and name not in wrong]
    return wrong


def fig5_signs(actor, cfg) -> dict:
    """``{law state: {Fig. 5 region: signs right}}`` at the uniform and the initial law state."""
    return {name: corner_signs_ok(corner_actions(actor, cfg, w_breve=wb), cfg)
            for name, wb in (("uniform w", (0.0, 0.0, 0.0)), ("initial w", tuple(cfg.agents.w_breve0)))}
