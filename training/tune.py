"""``a3cqp tune``: genetic-algorithm tuning of the A2C hyper-parameters (paper section IV-C, Table V).

pygad with Table V's settings: 50 generations, population 8, 4 parents mating, steady-state
selection, 1 parent kept, single-point crossover, random mutation of 10 % of the genes.  A genome
holds Table IV's hyper-parameters (:data:`GENES`; learning rate, RMSProp ε and the coefficients in
log10).  Fitness (eq. 34): the mean return of the last ``--last-episodes`` training episodes of
one A2C run of ``--steps`` env steps (``--time-budget`` s at most) with the genome applied to
``--preset``; when a budget is too small to finish an episode, the mean return of the trained
(mean-action) policy on ``--val-n`` validation scenarios instead (column ``source``).

Resumable: ``OUT/state.json`` is written after every generation (population, every evaluation);
``--resume`` continues from it, reusing the evaluations of genomes already scored.  Results:
``OUT/results.csv`` and ``OUT/results.md`` (every evaluation, best first) and ``OUT/best.json``.

    a3cqp tune --generations 50 --steps 200000 --out runs/tune          # Table V
    a3cqp tune --generations 2 --population 4 --steps 160 --out runs/tune-smoke
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch

from services.common.config import load_config
from training.cli import validation_seeds
from training.trainer import PRESETS, Trainer

log = logging.getLogger("a3cqp.tune")
N_STEPS_CHOICES = [4, 5, 8, 10, 20, 25, 40, 50]     # divisors of the 1000-step horizon

# name -> (encoding, gene space): "log" genes hold log10 of the value
GENES: dict[str, tuple[str, object]] = {
    "lr": ("log", {"low": -6.5, "high": -3.0}),            # λ_η
    "rms_alpha": ("lin", {"low": 0.90, "high": 0.999}),    # λ_α
    "rms_eps": ("log", {"low": -7.0, "high": -3.0}),       # λ_ε
    "max_grad": ("lin", {"low": 0.1, "high": 5.0}),        # λ_ζ
    "entropy": ("log", {"low": -6.0, "high": -2.0}),       # λ_β
    "critic_coeff": ("lin", {"low": 0.1, "high": 1.0}),    # λ_v
    "gamma": ("lin", {"low": 0.90, "high": 0.999}),        # λ_γ
    "n_steps": ("int", N_STEPS_CHOICES),                   # n
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", choices=sorted(PRESETS), default="paper", help="what the genes modify")
    parser.add_argument("--genes", default=",".join(GENES),
                        help="comma-separated subset of " + ", ".join(GENES))
    parser.add_argument("--generations", type=int, default=50)
    parser.add_argument("--population", type=int, default=8)
    parser.add_argument("--parents", type=int, default=4, help="parents mating")
    parser.add_argument("--keep-parents", type=int, default=1)
    parser.add_argument("--mutation-percent", type=float, default=10.0)
    parser.add_argument("--steps", type=int, default=200_000, help="env steps of each candidate's run")
    parser.add_argument("--time-budget", type=float, default=None, help="seconds per candidate at most")
    parser.add_argument("--envs", type=int, default=0, help="override the preset's environments")
    parser.add_argument("--last-episodes", type=int, default=10, help="N of eq. 34")
    parser.add_argument("--val-n", type=int, default=8, help="validation scenarios of the fallback fitness")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/tune")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/state.json")
    parser.add_argument("--no-progress", action="store_true")


def decode(genome, names) -> dict:
    """Hyper-parameters (preset field -> value) of a genome."""
    out = {}
    for name, g in zip(names, genome, strict=True):
        enc = GENES[name][0]
        out[name] = 10.0 ** float(g) if enc == "log" else int(round(float(g))) if enc == "int" else float(g)
    return out


def apply(preset, hyper: dict):
    p = dataclasses.replace(preset, **hyper)
    if "lr" in hyper and p.optimizer == "rmsprop":
        p = dataclasses.replace(p, lr_critic=p.lr)        # one optimizer on the shared network
    return p


class EpisodeTrainer(Trainer):
    """A trainer that also records each environment's training-episode return (for eq. 34)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.episode_returns: list[float] = []
        self._acc = torch.zeros(self.pre.num_envs, dtype=torch.float64)

    def _rollout(self, policy):
        ro = super()._rollout(policy)
        self._acc += ro["next", "reward"][..., 0].sum(-1)
        if bool(ro["next", "done"][:, -1].all()):
            self.episode_returns.extend(self._acc.tolist())
            self._acc.zero_()
        return ro


def fitness_of(cfg, preset, hyper: dict, args) -> dict:
    """Run one candidate; ``{"fitness", "source", "episodes", "seconds", "steps"}``."""
    t0 = time.perf_counter()
    pre = apply(preset, hyper)
    if args.envs:
        pre = dataclasses.replace(pre, num_envs=args.envs)
    tr = EpisodeTrainer(cfg, pre, seed=args.seed)
    try:
        tr.run(total_steps=args.steps, time_budget_s=args.time_budget)
        ok = all(math.isfinite(r.get("loss_critic", 0.0)) for r in tr.history)
    except (RuntimeError, ValueError) as exc:          # a diverging candidate: NaN parameters
        log.info("candidate %s failed: %s", hyper, exc)
        ok = False
    eps = tr.episode_returns[-args.last_episodes:]            # eq. 34: the last N episodes
    if not ok:
        fit, source = -1e6, "diverged"
    elif eps:
        fit, source = float(np.mean(eps)), "train"
    else:
        fit, source = tr.evaluate(validation_seeds(cfg, args.val_n))["mean"], "validation"
    if not math.isfinite(fit):
        fit, source = -1e6, "diverged"
    return {"fitness": fit, "source": source, "episodes": len(tr.episode_returns),
            "seconds": round(time.perf_counter() - t0, 2), "steps": tr.steps}


def _key(genome) -> str:
    return json.dumps([round(float(g), 10) for g in genome])


def write_results(out: Path, names, evaluations: list[dict]) -> str:
    rows = sorted(evaluations, key=lambda e: -e["fitness"])
    cols = ["generation", *names, "fitness", "source", "episodes", "steps", "seconds"]
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for e in rows:
            w.writerow([e["generation"], *[e["hyper"][n] for n in names],
                        *[e[c] for c in cols[len(names) + 1:]]])
    lines = ["| rank | gen | " + " | ".join(names) + " | fitness (eq. 34) | source |",
             "|" + "---|" * (len(names) + 5)]
    for i, e in enumerate(rows):
        vals = " | ".join(f"{e['hyper'][n]:.4g}" for n in names)
        lines.append(f"| {i + 1} | {e['generation']} | {vals} | {e['fitness']:.1f} | {e['source']} |")
    table = "\n".join(lines)
    (out / "results.md").write_text(table + "\n")
    if rows:
        (out / "best.json").write_text(json.dumps(rows[0], indent=1) + "\n")
    return table


def main(args) -> int:
    import pygad

    torch.set_num_threads(1)
    cfg = load_config(args.config)
    names = [g.strip() for g in args.genes.split(",") if g.strip()]
    unknown = [n for n in names if n not in GENES]
    if unknown or not names:
        print(f"a3cqp tune: unknown genes {unknown} (choose from {list(GENES)})", flush=True)
        return 2
    preset = PRESETS[args.preset]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / "state.json"
    state = {"generation": 0, "population": None, "evaluations": [], "genes": names,
             "preset": args.preset, "seed": args.seed}
    if args.resume and state_path.exists():
        state = json.loads(state_path.read_text())
        if state["genes"] != names or state["preset"] != args.preset:
            print("a3cqp tune: --resume with other genes or preset than the saved state", flush=True)
            return 2
    cache = {e["key"]: e for e in state["evaluations"]}
    done = int(state["generation"])
    todo = max(0, args.generations - done)
    counter = {"new": 0}
    bar = None
    if not args.no_progress:
        from tqdm import tqdm
        bar = tqdm(total=args.generations, initial=done, unit="gen", desc="GA")

    def fitness_func(ga, solution, _idx):
        key = _key(solution)
        if key not in cache:
            hyper = decode(solution, names)
            rec = {"key": key, "genome": [float(g) for g in solution], "hyper": hyper,
                   "generation": done + ga.generations_completed, **fitness_of(cfg, preset, hyper, args)}
            cache[key] = rec
            state["evaluations"].append(rec)
            counter["new"] += 1
            log.info("gen %d: %s -> %.1f (%s)", rec["generation"], hyper, rec["fitness"], rec["source"])
        return cache[key]["fitness"]

    def save(ga) -> None:
        state["generation"] = done + ga.generations_completed
        state["population"] = ga.population.tolist()
        tmp = state_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state))
        tmp.replace(state_path)                      # atomic: a kill never leaves half a state
        write_results(out, names, state["evaluations"])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(best=f"{max(e['fitness'] for e in state['evaluations']):.1f}")

    if todo:
        ga = pygad.GA(num_generations=todo, num_parents_mating=args.parents, sol_per_pop=args.population,
                      num_genes=len(names), gene_space=[GENES[n][1] for n in names],
                      initial_population=state["population"], fitness_func=fitness_func,
                      parent_selection_type="sss", keep_parents=args.keep_parents, keep_elitism=0,
                      crossover_type="single_point", mutation_type="random",
                      mutation_percent_genes=args.mutation_percent, random_seed=args.seed + done,
                      on_generation=save, suppress_warnings=True)
        ga.run()
    if bar is not None:
        bar.close()
    table = write_results(out, names, state["evaluations"])
    print(table)
    best = max(state["evaluations"], key=lambda e: e["fitness"]) if state["evaluations"] else None
    print(f"tune: {state['generation']} generations, {len(state['evaluations'])} candidates "
          f"({counter['new']} run now); best fitness {best['fitness']:.1f} with {best['hyper']}"
          if best else "tune: nothing evaluated", flush=True)
    return 0
