"""Evaluation on seeded held-out scenarios: baselines (always-IK, zero action, the Fig. 5 rule)
and policies, with the same batched point mass as training."""

from __future__ import annotations

import torch

from services.agents import law
from training.pointmass import DTYPE, PointMassBatch
from training.scenario import SEGMENT_TYPES

IK_ACTION = (1.0, -1.0, -1.0, -1.0)


def baseline(name: str):
    """A policy ``core -> action [N, 4]`` by name: ``ik``, ``zero``, ``rule``."""
    if name == "ik":
        return lambda c: torch.tensor(IK_ACTION, dtype=DTYPE).expand(c.n, 4)
    if name == "zero":
        return lambda c: torch.zeros(c.n, 4, dtype=DTYPE)
    if name == "rule":
        return lambda c: law.fig5_rule(c.s)
    raise ValueError(f"unknown baseline {name!r} (ik, zero, rule)")


def actor_policy(actor):
    """The deterministic (mean) action of a trained actor, as a ``core -> action`` policy."""
    return lambda c: actor.act(c.actor_obs())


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


CORNERS = {  # (s_e, s_env, s_ope) and the Fig. 5 signs expected of (ẇ1, ẇ2, ẇ3, ḟ_d)
    "operator": ((0.2, 0.0, 0.8), {1: +1}),
    "contact": ((0.05, 0.8, 0.0), {2: +1, 3: +1}),
    "free": ((0.9, 0.0, 0.0), {0: +1}),
}


@torch.no_grad()
def corner_actions(actor, cfg, w_breve=(0.0, 0.0, 0.0), fd: float = 0.0) -> dict:
    """The actor's mean action at the Fig. 5 corner states (law state ``w_breve``, ``fd``)."""
    p = law.law_params(cfg, "x")
    out = {}
    for name, (s, _signs) in CORNERS.items():
        feat = law.actor_features(torch.tensor(s, dtype=DTYPE), torch.tensor(w_breve, dtype=DTYPE),
                                  torch.tensor(fd, dtype=DTYPE), p, actor.obs_mode)
        out[name] = [float(v) for v in actor.act(feat)]
    return out


def corner_signs_ok(actions: dict) -> dict:
    return {name: all((actions[name][i] > 0) == (sg > 0) for i, sg in CORNERS[name][1].items())
            for name in CORNERS}
