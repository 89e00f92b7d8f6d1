"""Learning from scratch, measured: does a preset beat the Fig. 5 rule within a wall-time budget?

For each seed, :func:`quality_run` trains the preset for at most ``budget_s`` seconds of wall time
(every phase counted, the validation checks too), checks the policy's mean action on validation
scenarios every ``check_every`` iterations, keeps the best snapshot (validation only: the held-out
scenarios never steer the run), and records

- ``seconds_to_quality``: the wall time at which the validation return first beat the *bar*, the
  better of the Fig. 5 rule and always-IK on the same validation scenarios plus
  :data:`QUALITY_MARGIN` of its magnitude (a win, not a tie within noise); None if never;
- ``heldout``: the kept snapshot's mean return on the held-out scenarios against the rule's there,
  and whether it beats it — the verdict of the from-scratch goal.

``benchmarks/train_throughput.py`` prints these per seed.
"""

from __future__ import annotations

import time

from training.evaluate import BestOnValidation, baseline, evaluate, heldout_seeds

QUALITY_MARGIN = 0.02   # "beats": by 2 % of the best baseline's |return|, not a tie within noise


def quality_bar(cfg, val_seeds) -> tuple[float, dict]:
    """``(bar, {baseline: validation return})`` for the validation scenarios ``val_seeds``."""
    base = {b: evaluate(cfg, baseline(b), val_seeds)["mean"] for b in ("rule", "ik")}
    best = max(base.values())
    return best + QUALITY_MARGIN * abs(best), base


def quality_run(cfg, preset, seed: int, budget_s: float, val_seeds, bar: float, check_every: int = 50,
                heldout_n: int | None = None, progress: bool = False) -> dict:
    """One seed of ``preset`` from scratch (its own phases: no policy given to start from)."""
    from training.trainer import Trainer

    tr = Trainer(cfg, preset, seed=seed, progress=progress)
    best = BestOnValidation(cfg, val_seeds)
    first = None
    t0 = time.perf_counter()

    def check(t) -> None:
        nonlocal first
        if best.check(t) > bar and first is None:
            first = time.perf_counter() - t0

    def callback(t) -> None:
        if t.iters % check_every == 0:
            check(t)

    tr.run(total_steps=10**12, time_budget_s=budget_s, callback=callback)
    check(tr)
    wall = time.perf_counter() - t0
    tr.actor.load_state_dict(best.actor)
    held = heldout_seeds(cfg, heldout_n)
    mine = tr.evaluate(held)["mean"]
    rule = evaluate(cfg, baseline("rule"), held)["mean"]
    return {"seed": seed, "seconds_to_quality": None if first is None else round(first, 1),
            "validation_best": round(best.score, 1), "heldout_mean": round(mine, 1),
            "heldout_rule": round(rule, 1), "beats_rule_heldout": mine > rule,
            "env_steps": tr.steps, "wall_s": round(wall, 1), "trainer": tr}


def summary_line(row: dict) -> str:
    stq = row["seconds_to_quality"]
    return (f"seed {row['seed']}: validation beat the bar {'at ' + str(stq) + ' s' if stq else 'never'}; "
            f"held-out {row['heldout_mean']:.1f} vs the rule's {row['heldout_rule']:.1f} "
            f"({'beats' if row['beats_rule_heldout'] else 'does not beat'} it); "
            f"{row['env_steps'] / 1e6:.2f} M steps in {row['wall_s']:.0f} s")
