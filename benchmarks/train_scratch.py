"""The mode policy from the reward alone: CMA-ES (``a3cqp train --preset search``) on 5 seeds.

Each seed searches for ``--seconds`` (120) of one core (:class:`training.search.ModeSearch`: 15
parameters on s̃ and the axis's kind, all zero at the start, population 24, 8 common scenarios a
generation, IPOP restarts), nothing of the Fig. 5 rule.  Per seed: when its validation snapshot first beat the
rule's validation return (``seconds_to_beat_rule_per_seed``; null: never), its best snapshot's
return on the 64 held-out scenarios (``heldout_per_seed``, against ``heldout_rule``, the rule's
admittance part alone ``heldout_ac_only_rule`` and always-IK ``heldout_always_ik``), and which of
the Fig. 5 regions (:func:`training.evaluate.fig5_corners`) it gets right on its own
(``fig5_regions_right_per_seed``: measured, never used to pick).  ``seeds_beating_rule``: the
seeds that beat the rule on the held-out scenarios.  Goal: 5 of 5 within 120 s, every region right.

    .venv/bin/python benchmarks/train_scratch.py [--seeds 5] [--seconds 120] [--out runs/scratch]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import torch
from _common import REPO, report

from services.agents.law import OBS_MODES
from services.common.config import load_config
from training.cli import validation_seeds
from training.evaluate import (
    actor_policy,
    baseline,
    evaluate,
    fig5_corners,
    fig5_regions_wrong,
    heldout_seeds,
)
from training.search import ModeSearch, SearchPreset


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--seconds", type=float, default=SearchPreset.seconds)
    ap.add_argument("--obs-mode", default=SearchPreset.obs_mode, choices=sorted(OBS_MODES),
                    help="the mode policy's features")
    ap.add_argument("--lanes", type=int, default=SearchPreset.lanes, help="independent CMA-ES runs per seed")
    ap.add_argument("--out", type=Path, default=REPO / "runs" / "scratch")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_config()
    val, held = validation_seeds(cfg), heldout_seeds(cfg)
    rule_val = evaluate(cfg, baseline("rule"), val)["mean"]
    heldout_base = {name: evaluate(cfg, baseline(b), held)["mean"]
                    for name, b in (("rule", "rule"), ("rule-ac", "rule-ac"), ("ik", "ik"))}
    regions = list(fig5_corners(cfg.agents.alpha))
    rows = []
    for seed in range(args.seed, args.seed + args.seeds):
        beat: list[float] = []

        def on_row(search, row, beat=beat):
            if not beat and search.best.score > rule_val:
                beat.append(round(search.best.seconds, 1))

        t0 = time.perf_counter()
        preset = SearchPreset(seconds=args.seconds, obs_mode=args.obs_mode, lanes=args.lanes)
        search = ModeSearch(cfg, preset, seed, val, args.out / f"seed{seed}", progress=False)
        search.run(on_row=on_row)
        policy = search.policy()
        heldout = evaluate(cfg, actor_policy(policy), held)["mean"]
        wrong = fig5_regions_wrong(policy, cfg)
        rows.append({"seed": seed, "beat": beat[0] if beat else None, "heldout": heldout,
                     "regions_right": [r for r in regions if r not in wrong],
                     "generations": search.generation, "restarts": search.restart,
                     "wall_s": time.perf_counter() - t0})
        r = rows[-1]
        print(f"seed {seed}: held-out {heldout:.1f} (rule {heldout_base['rule']:.1f}), beat the rule on "
              f"validation after {r['beat']} s, {r['generations']} generations, {r['restarts']} restarts, "
              f"regions wrong: {', '.join(wrong) or 'none'} ({r['wall_s']:.0f} s)", flush=True)
    report({
        "seconds_to_beat_rule_per_seed": [r["beat"] for r in rows],
        "heldout_per_seed": [round(r["heldout"], 1) for r in rows],
        "heldout_rule": round(heldout_base["rule"], 1),
        "heldout_ac_only_rule": round(heldout_base["rule-ac"], 1),
        "heldout_always_ik": round(heldout_base["ik"], 1),
        "seeds_beating_rule": sum(r["heldout"] > heldout_base["rule"] and r["beat"] is not None
                                  for r in rows),
        "fig5_regions_right_per_seed": [len(r["regions_right"]) for r in rows],
        "fig5_regions": len(regions),
        "seconds_per_seed": args.seconds,
        "lanes": args.lanes,
        "cpus": os.cpu_count(),
    })
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
