"""Command-line entries: ``train_main(argv)`` and ``evaluate_main(argv)`` (wired into ``a3cqp train``).

Train (default preset, 5 seeds, the best on validation with every Fig. 5 region right exported)::

    a3cqp train --seed 0 --seeds 5 --out runs/default --export training/policies/default.pt

The mode policy from the reward alone (CMA-ES, 120 s a seed; ``training.search``)::

    a3cqp train --preset search --seed 0 --seeds 5 --out runs/search --export runs/search/policy.npz

Fig. 4 (5 quick runs)::  a3cqp train --fig4 5 --steps 300000 --out runs/fig4
Evaluate::               a3cqp policy-eval --policy training/policies/default.pt   (or evaluate_main)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path
from typing import NamedTuple

import torch

from services.agents import law
from services.agents.policy import export_path, load_checkpoint
from services.common.config import load_config
from training.evaluate import (
    BestOnValidation,
    actor_policy,
    baseline,
    compare,
    evaluate,
    fig5_regions_wrong,
    fig5_signs,
    heldout_seeds,
    markdown_table,
)
from training.figures import fig4, fig5
from training.search import ModeSearch, SearchPreset
from training.trainer import PRESETS, Trainer

SEARCH = "search"


class SeedRun(NamedTuple):
    """One seed of a training command: its validation score, seed, trainer and wrong Fig. 5 regions."""
    score: float
    seed: int
    trainer: Trainer
    wrong: list[str]

VALIDATION_OFFSET = -500_000_000   # validation scenarios: never the held-out ones, never training's


def _common(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--config", default=None, help="configuration file (default: the shipped one)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")


def validation_seeds(cfg, n: int = 64) -> list[int]:
    return heldout_seeds(cfg, n, offset=VALIDATION_OFFSET)


def train_one(cfg, preset, seed: int, args, out: Path | None, make_runner=None) -> tuple[Trainer, float]:
    """One seed: train, keep the best snapshot on validation scenarios; returns (trainer, score).

    ``make_runner(trainer)`` gives what runs the rounds (default: the trainer itself, in-process;
    :class:`training.distributed.ZenohTrainer` for ``--rollouts zenoh``)."""
    tr = Trainer(cfg, preset, seed=seed, out_dir=out, progress=not args.no_progress)
    if getattr(args, "init_policy", None):
        tr.init_from(args.init_policy)
    if getattr(args, "imitate", None):
        tr.imitate_policy(args.imitate)
    state_path = out / f"state_seed{seed}.pt" if out else None
    if args.resume and state_path and state_path.exists():
        tr.load_state(state_path)
    best = BestOnValidation(cfg, validation_seeds(cfg, args.val_n))

    def callback(t: Trainer) -> None:
        if args.eval_every and t.iters % args.eval_every == 0:
            best.check(t)
            if state_path:
                t.save_state(state_path)

    runner = make_runner(tr) if make_runner else tr
    runner.run(total_steps=args.steps, time_budget_s=args.time_budget, callback=callback)
    best.check(tr)
    if args.select and best.actor is not None:
        tr.actor.load_state_dict(best.actor)
    if out:
        tr.write_csv(out / f"log_seed{seed}.csv")
        tr.save_state(state_path)
    return tr, best.score if args.select else tr.history[-1]["val_return"]


def train_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="a3cqp train", description="A2C training of the adaptation policy")
    _common(ap)
    ap.add_argument("--preset", choices=sorted([*PRESETS, SEARCH]), default="default",
                    help=f"an A2C preset, or {SEARCH!r}: the mode policy by CMA-ES from the reward alone")
    ap.add_argument("--seed", type=int, default=0, help="first seed")
    ap.add_argument("--seeds", type=int, default=1,
                    help="seeds to train; the best on validation among those with every Fig. 5 region "
                         "right is kept")
    ap.add_argument("--steps", type=int, default=None, help="env steps per seed (preset default)")
    ap.add_argument("--time-budget", type=float, default=None,
                    help=f"seconds per seed ({SEARCH!r}: default {SearchPreset.seconds:.0f})")
    ap.add_argument("--eval-every", type=int, default=150, help="validation every N iterations")
    ap.add_argument("--val-n", type=int, default=64, help="validation scenarios")
    ap.add_argument("--heldout-n", type=int, default=None, help="held-out scenarios of the final table "
                    "(default: training.heldout_n)")
    ap.add_argument("--no-select", dest="select", action="store_false",
                    help="keep the last parameters, not the best on validation")
    ap.add_argument("--out", default="runs/train", help="logs, states, figures")
    ap.add_argument("--export", default=None,
                    help="write the selected policy here (.pt; its torch-free runtime export, which the "
                         "agents load, goes next to it as .npz)")
    ap.add_argument("--resume", action="store_true", help="continue from the states in --out")
    ap.add_argument("--fig4", type=int, default=0, help="N repeated runs for Fig. 4 (quick: 5)")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--init-policy", default=None,
                    help="start from this checkpoint (e.g. training/policies/default.pt) instead of the "
                         "imitation warm start: fine-tuning, with versions numbered above its own")
    ap.add_argument("--imitate", default=None, metavar="POLICY",
                    help="the warm start imitates this policy (a mode policy of --preset search: the "
                         "whole pipeline from the reward alone) instead of the Fig. 5 rule")
    ap.add_argument("--lr", type=float, default=None, help="override the preset's actor lr")
    ap.add_argument("--rollouts", choices=("local", "zenoh"), default="local",
                    help="local: in-process environments; zenoh: segments of `a3cqp rollout-worker`s")
    ap.add_argument("--workers", type=int, default=4, help="zenoh: segments per round (one per worker)")
    ap.add_argument("--round-timeout", type=float, default=120.0,
                    help="zenoh: give up when a round's segments have not all come in this time [s]")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = load_config(args.config)
    command = "a3cqp train " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    if args.preset == SEARCH:
        return _search(cfg, args, command)
    preset = PRESETS[args.preset]
    if args.lr is not None:
        preset = dataclasses.replace(preset, lr=args.lr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.rollouts == "zenoh":
        return _train_zenoh(cfg, preset, args, out, command)
    return _train_local(cfg, preset, args, out, command)


def _train_zenoh(cfg, preset, args, out: Path, command: str) -> int:
    """``--rollouts zenoh``: the same training, with the rounds' segments from bus workers."""
    import logging

    from services.common.bus import Bus
    from training.distributed import RoundTimeout, ZenohTrainer

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    runners: list[ZenohTrainer] = []
    with Bus("trainer", cfg, announce=False) as bus:
        def make_runner(tr):            # one runner for all seeds: versions keep increasing
            if runners:
                runners[0].tr = tr
            else:
                runners.append(ZenohTrainer(tr, bus, args.workers, args.round_timeout,
                                           first_version=tr.pretrained_version + 1))
            return runners[0]
        bus.announce()
        print(f"trainer: waiting for {args.workers} workers on {bus.keys.rollouts('*')}", flush=True)
        try:
            rc = _train_local(cfg, preset, args, out, command, make_runner)
        except RoundTimeout as exc:
            print(f"a3cqp train: {exc}", flush=True)
            rc = 1
        for r in runners:
            print(r.summary(), flush=True)
    return rc


def _train_local(cfg, preset, args, out: Path, command: str, make_runner=None) -> int:
    if args.fig4:
        hist = []
        for k in range(args.fig4):
            tr, score = train_one(cfg, preset, args.seed + k, args, out, make_runner)
            hist.append(tr.history)
            print(f"seed {args.seed + k}: validation return {score:.1f}")
        val = validation_seeds(cfg, args.val_n)
        lines = {f"{name} (validation)": evaluate(cfg, baseline(b), val)["mean"]
                 for name, b in (("Fig. 5 rule", "rule"), ("always-IK", "ik"))}
        fig4(hist, out / "fig4.png", baselines=lines)
        print(f"wrote {out / 'fig4.png'}")
        return 0
    results = []
    t0 = time.perf_counter()
    for k in range(args.seeds):
        tr, score = train_one(cfg, preset, args.seed + k, args, out, make_runner)
        wrong = fig5_regions_wrong(tr.actor, cfg)
        results.append(SeedRun(score, args.seed + k, tr, wrong))
        print(f"seed {args.seed + k}: validation return {score:.1f}; Fig. 5 regions "
              f"{'wrong: ' + ', '.join(wrong) if wrong else 'all right'}")
    score, seed, best, wrong = select_seed(results)
    if wrong:
        print("no seed has every Fig. 5 region right: selected on validation alone")
    wall = time.perf_counter() - t0
    meta = {"command": command, "seed": seed, "preset": args.preset, "validation_return": score,
            "seeds_tried": [r.seed for r in results],
            "seeds_fig5_right": [r.seed for r in results if not r.wrong],
            "wall_s": round(wall, 1), "env_steps": best.steps,
            "torch": str(torch.__version__), "rollouts": args.rollouts}
    path = Path(args.export) if args.export else out / "policy.pt"
    best.save_policy(path, meta)
    fig5(best.actor, cfg, out)
    caveat = ", Fig. 5 regions wrong: " + ", ".join(wrong) if wrong else ""
    print(f"selected seed {seed} (validation {score:.1f}{caveat}); wrote {path} and {export_path(path)}")
    table = heldout_table(cfg, best.actor, args.heldout_n)
    (out / "table.md").write_text(table + "\n")
    print(table)
    return 0


def search_one(cfg, seed: int, args, out: Path | None) -> ModeSearch:
    """One seed of the mode-policy search (resumed from its checkpoint in ``out`` with --resume)."""
    preset = SearchPreset() if args.time_budget is None else SearchPreset(seconds=args.time_budget)
    search = ModeSearch(cfg, preset, seed, validation_seeds(cfg, args.val_n), out,
                        progress=not args.no_progress)
    if args.resume and out and search.state_path().exists():
        search.load_state(search.state_path())
    search.run()
    if out:
        search.write_log(out / f"search_seed{seed}.jsonl")
    return search


def _search(cfg, args, command: str) -> int:
    """``--preset search``: each seed's best snapshot on validation; the best seed is exported.
    The Fig. 5 regions are measured and printed, never used to pick."""
    from services.agents.mode_policy import save_mode_policy

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    for seed in range(args.seed, args.seed + args.seeds):
        search = search_one(cfg, seed, args, out)
        wrong = fig5_regions_wrong(search.policy(), cfg)
        runs.append((search.best.score, seed, search, wrong))
        print(f"seed {seed}: validation return {search.best.score:.1f} after {search.best.seconds:.0f} s "
              f"(generation {search.best.generation}, {search.generation} run, {search.restart} restarts); "
              f"Fig. 5 regions {'wrong: ' + ', '.join(wrong) if wrong else 'all right'}")
    score, seed, best, wrong = max(runs, key=lambda r: r[0])
    path = Path(args.export) if args.export else out / "policy.npz"
    meta = {"command": command, "seed": seed, "preset": SEARCH, "validation_return": score,
            "seeds_tried": [r[1] for r in runs], "fig5_regions_wrong": wrong,
            "generations": best.generation, "seconds": round(best.elapsed, 1)}
    save_mode_policy(path, best.policy(), law.law_params(cfg, "x"), meta=meta)
    fig5(best.policy(), cfg, out)
    print(f"selected seed {seed} (validation {score:.1f}); wrote {path}")
    table = heldout_table(cfg, best.policy(), args.heldout_n)
    (out / "table.md").write_text(table + "\n")
    print(table)
    return 0


def select_seed(results: list[SeedRun]) -> SeedRun:
    """The run kept: the best validation score among the runs with no Fig. 5 region wrong
    (:func:`training.evaluate.fig5_regions_wrong`, which says why), or among all when every run has
    one."""
    right = [r for r in results if not r.wrong]
    return max(right or results, key=lambda r: r.score)


def heldout_table(cfg, actor, n: int | None = None) -> str:
    seeds = heldout_seeds(cfg, n)
    pols = {"policy": (actor_policy(actor), actor.obs_mode), "rule": (baseline("rule"), "law"),
            "always-IK": (baseline("ik"), "law"), "zero": (baseline("zero"), "law")}
    return markdown_table(compare(cfg, pols, seeds))


def evaluate_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="a3cqp policy-eval",
                                 description="held-out comparison of a policy with the baselines")
    _common(ap)
    ap.add_argument("--policy", default=None,
                    help="checkpoint (.pt) or runtime export (.npz, a mode policy too; default: the "
                         "config's agents.policy)")
    ap.add_argument("--n", type=int, default=None, help="held-out scenarios (default: config)")
    ap.add_argument("--out", default=None, help="write the Fig. 5 PNGs and table.md here")
    ap.add_argument("--json", action="store_true", help="print one JSON line with the figures")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = load_config(args.config)
    path = args.policy or str(Path(__file__).resolve().parents[1] / cfg.agents.policy)
    if Path(path).suffix == ".npz":   # a runtime export: a trained actor's or a mode policy
        from services.agents.runtime_policy import load_runtime_policy

        actor, _, ckpt = load_runtime_policy(path, law.law_params(cfg, "x"))
    else:
        actor, _, _, ckpt = load_checkpoint(path, expected_law=law.law_params(cfg, "x"))
    table = heldout_table(cfg, actor, args.n)
    print(table)
    corners = fig5_signs(actor, cfg)
    print("Fig. 5 corner signs:", corners)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        fig5(actor, cfg, out)
        (out / "table.md").write_text(table + "\n")
    if args.json:
        print(json.dumps({"policy": path, "meta": ckpt.get("meta", {}), "corners": corners}))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(train_main())
